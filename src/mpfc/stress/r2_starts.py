"""R2 of ``mpfc stress``: random starts near, far from and outside the state bounds of the path.

A start counts as feasible only when an admissible input can keep it inside the state bounds
(:func:`_viability`, an optimal control problem of its own); the outcome of each start
(:data:`mpfc.stress.outcomes.OUTCOMES`) is what the row counts and the figure colours by.
Where the approach mode applies (the robot) the starts run with and without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpfc.stress import loops
from mpfc.stress.config import StressConfig
from mpfc.stress.durations import loop_duration
from mpfc.stress.loops import frac
from mpfc.stress.outcomes import OUTCOMES

__all__ = ["VIABLE_TOLERANCE", "OUTSIDE_STEPS", "path_in_plane"]

_VIABILITY_SOLVERS: dict[Any, Any] = {}  # per process: the viability problem of each (problem, K)


def _r2_starts(key: str, n: int, seed: int, quick: bool = False) -> list[tuple[str, np.ndarray]]:
    s = loops.problem_file(key)
    model = s.path_following.model
    has_bounds = bool(np.isfinite(model.x_lb).any() or np.isfinite(model.x_ub).any())
    # start i is far when i % 10 == 8, outside the state bounds when i % 10 == 9 (near on a problem
    # without them), else near; each start has its own random stream, so the first n starts of
    # a larger run are the n starts of a smaller one (a stopped full run reports any prefix)
    cats = ["far" if i % 10 == 8 else "outside" if i % 10 == 9 and has_bounds else "near" for i in range(n)]
    starts = []
    path = s.path_following.path
    for i, cat in enumerate(cats):
        rng = np.random.default_rng([seed, 2, i])
        if key == "robot":
            # the quick tier starts within ~2 m of the end so that its short loops can reach it
            th = rng.uniform(path.theta_end - 2.5 if quick else path.theta_start, path.theta_end - 1.5)
            p = np.asarray(path(th), dtype=float).ravel()
            ang = rng.uniform(-math.pi, math.pi)
            if cat == "near":
                r = rng.uniform(0.0, 0.5)
                x = np.r_[p[:2] + r * np.array([math.cos(ang), math.sin(ang)]), p[2] + rng.uniform(-0.5, 0.5)]
            else:
                r = rng.uniform(2.0, 6.0)
                x = np.r_[p[:2] + r * np.array([math.cos(ang), math.sin(ang)]), rng.uniform(-math.pi, math.pi)]
        else:
            lo, hi = model.x_lb, model.x_ub
            span = np.where(np.isfinite(hi - lo), hi - lo, 2.0)
            scale = {"near": 0.03, "far": 0.3, "outside": 0.03}[cat]
            x = s.x0 + rng.normal(0.0, scale * span)
            x = np.clip(x, lo + 1e-3 * span, hi - 1e-3 * span)
            if cat == "outside":
                i = int(rng.choice(np.nonzero(np.isfinite(hi) | np.isfinite(lo))[0]))
                side_hi = np.isfinite(hi[i]) and (not np.isfinite(lo[i]) or rng.random() < 0.5)
                x[i] = hi[i] + rng.uniform(0.05, 0.3) * span[i] if side_hi else lo[i] - rng.uniform(0.05, 0.3) * span[i]
        starts.append((cat, x))
    return starts


#: Least scaled bound excess below which R2's viability check calls a start viable.
VIABLE_TOLERANCE = 1e-6


def _viability(key: str, x0: Any, duration: float) -> float | None:
    """The least state-bound excess any admissible input sequence reaches from ``x0`` in ``duration``.

    A start inside the state bounds can still be lost: a joint moving towards its limit faster
    than its acceleration bound can brake. R2 counts a start as feasible only when this is
    (nearly) 0. The check is an optimal control problem of its own, not the controller's: the
    model's dynamics (RK4, 4 substeps per ``dt``), the input bounds and ``c(x, u) <= s_k``
    hard, the state bounds of stages 1..K relaxed by slacks ``s_k >= 0``; it returns IPOPT's
    least sum of the slacks, each over its bound's span (or 1), over the K = duration / dt
    stages. On linear dynamics (the examples' chains of integrators, which RK4 integrates
    exactly) the problem is a linear program, so its verdict is global; on a nonlinear model
    it is a local one. None: the model has no finite state bound (every start is viable).
    """
    import casadi as ca

    from mpfc.problem.model import model_step

    s = loops.problem_file(key)
    m = s.path_following.model
    rows = np.nonzero(np.isfinite(m.x_lb) | np.isfinite(m.x_ub))[0]
    if rows.size == 0:
        return None
    dt = float(s.path_following.dt)
    K = max(1, int(round(duration / dt)))
    ck = ("viability", key, K)
    if ck not in _VIABILITY_SOLVERS:
        nx, nu, nr = m.nx, m.nu, rows.size
        X, U, S, P = ca.MX.sym("X", nx, K + 1), ca.MX.sym("U", nu, K), ca.MX.sym("S", nr, K), ca.MX.sym("P", nx)
        F = model_step(m, dt, 4, "F").map(K)
        lo, hi = m.x_lb[rows], m.x_ub[rows]
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        big = 1e20
        g = [ca.vec(X[:, 0] - P), ca.vec(X[:, 1:] - F(X[:, :-1], U))]
        glo, ghi = [np.zeros(nx * (K + 1))], [np.zeros(nx * (K + 1))]
        Xr = X[rows.tolist(), 1:]
        g += [ca.vec(Xr - S), ca.vec(Xr + S)]  # x - s <= ub and x + s >= lb
        glo += [np.full(nr * K, -big), np.tile(np.where(np.isfinite(lo), lo, -big), K)]
        ghi += [np.tile(np.where(np.isfinite(hi), hi, big), K), np.full(nr * K, big)]
        if m.c is not None:
            cs = ca.vertcat(*[m.c(X[:, k], U[:, k]) for k in range(K)])
            g.append(cs)
            glo.append(np.full(cs.shape[0], -big))
            ghi.append(np.zeros(cs.shape[0]))
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(S))
        cost = ca.sum1(ca.vec(S / ca.DM(span)))
        solver = ca.nlpsol("viability", "ipopt", {"x": w, "p": P, "f": cost, "g": ca.vertcat(*g)},
                           {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10,
                                                           "max_iter": 500}})
        ulo = np.where(np.isfinite(m.u_lb), m.u_lb, -big)
        uhi = np.where(np.isfinite(m.u_ub), m.u_ub, big)
        lbw = np.r_[np.full(nx * (K + 1), -big), np.tile(ulo, K), np.zeros(nr * K)]
        ubw = np.r_[np.full(nx * (K + 1), big), np.tile(uhi, K), np.full(nr * K, big)]
        _VIABILITY_SOLVERS[ck] = (solver, lbw, ubw, np.concatenate(glo), np.concatenate(ghi))
    solver, lbw, ubw, lbg, ubg = _VIABILITY_SOLVERS[ck]
    x0 = np.asarray(x0, dtype=float)
    guess = np.r_[np.tile(x0, K + 1), np.zeros(lbw.size - x0.size * (K + 1))]
    sol = solver(x0=guess, p=x0, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
    return max(0.0, float(sol["f"]))


def _viable(key: str, cat: str, x0: Any, duration: float) -> bool | None:
    """Whether an R2 start inside the bounds can be kept inside them (None for ``outside`` starts)."""
    if cat == "outside":
        return None
    excess = _viability(key, x0, duration)
    return excess is None or excess <= VIABLE_TOLERANCE


def _r2_run(key: str, backend: str, cat: str, x0: np.ndarray, duration: float, approach: bool = False
            ) -> dict[str, Any]:
    from mpfc.solvers.status import SolverStatus

    typed = {st.value for st in SolverStatus}
    try:
        ap = loops.approach(key, backend) if approach else None
        r = loops.run_loop(key, loops.controller(key, backend) if ap is None else ap.nominal, x0, duration, approach=ap)
    except Exception as exc:  # a crash is a finding, not the end of the matrix
        return {"cat": cat, "crash": f"{type(exc).__name__}: {exc}"[:300]}
    return {"cat": cat, "crash": None, "viable": _viable(key, cat, x0, duration), "approach_steps": int(r.approach.sum()), "typed": all(v in typed for v in r.status), "status0": r.status[0],
            "reached": r.time_to_end is not None, "stalled": r.stalled_at is not None,
            "failed_steps": int(sum(v not in ("success", "acceptable") for v in r.status)),
            "steps": r.steps, "slack_max": r.slack_max, "x0": x0.tolist(),
            "statuses": {v: int(n) for v, n in zip(*np.unique(np.asarray(r.status, dtype=str), return_counts=True),
                                                   strict=True)}}


#: Steps of R2's loops from a start outside the state bounds (classified at step 0).
OUTSIDE_STEPS = 10


def _row_r2(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    s = loops.problem_file(cfg.problem)
    # the robot's quick starts lie within 2.5 of the path's end (_r2_starts), the others near x0
    theta_from = s.path_following.path.theta_end - 2.5 if cfg.problem == "robot" and cfg.quick else None
    timing = loop_duration(cfg.problem, theta_from, cfg.duration)
    duration = timing.seconds
    out: dict[str, Any] = {}
    modes = [False]
    if loops.applies_approach(cfg.problem):
        modes = {"both": [True, False], "on": [True], "off": [False]}[cfg.approach]
    for b in cfg.backends:
        starts = _r2_starts(cfg.problem, cfg.n_runs, cfg.seed, cfg.quick)
        for mode in modes:
            name = b if len(modes) == 1 and not mode else f"{b}+approach" if mode else f"{b}-approach"
            # a start outside the state bounds is judged at step 0; its loop runs OUTSIDE_STEPS steps
            # (the failure policy's cold restarts and safe stop included), not the whole duration
            short = min(duration, OUTSIDE_STEPS * s.path_following.dt)
            jobs = [(cfg.problem, b, cat, x, short if cat == "outside" else duration, mode) for cat, x in starts]
            out[name] = _r2_figures(jobs, pool, duration)
            out[name]["outside_duration_s"] = short
            out[name]["duration"] = timing.record()
            out[name]["approach_mode"] = mode
    return out


def _r2_figures(jobs: list[tuple[Any, ...]], pool: Any, duration: float) -> dict[str, Any]:
    res = list(pool(_r2_run, jobs))
    for job, r in zip(jobs, res, strict=True):
        if r["crash"] is None and "viable" not in r:  # journaled before the check existed
            r["viable"] = _viable(job[0], job[2], job[3], job[4])
    # every count below is of the records' outcomes (_outcome), the labels the figure colours by
    labels = [_outcome(r) for r in res]

    def of(*outcomes: str) -> list[dict[str, Any]]:
        return [r for r, o in zip(res, labels, strict=True) if o in outcomes]

    ok = [r for r in res if r["crash"] is None]
    feas = of("reached", "reported", "silent")
    # a start inside the bounds that no admissible input keeps inside them is an infeasible start
    nonviable = of("nonviable")
    inside = feas + nonviable
    outside = of("classified", "solved", "unclassified")
    near = [r for r in feas if r["cat"] == "near"]
    far = [r for r in feas if r["cat"] == "far"]
    not_reached = of("reported", "silent")
    n = {o: labels.count(o) for o in OUTCOMES}
    plane = _plane(jobs[0][0]) if jobs else None
    return {
        "runs": len(res), "duration_s": duration,
        "crashes": n["crash"], "crash_messages": [r["crash"] for r in res if r["crash"]][:5],
        "typed_statuses": frac(sum(r["typed"] for r in ok), len(ok)),
        "feasible_starts": len(feas),
        "feasible_reached_end": frac(n["reached"], len(feas)),
        "inside_bounds_reached_end": frac(sum(r["reached"] for r in inside), len(inside)),
        "nonviable_near_far": [len([r for r in nonviable if r["cat"] == c]) for c in ("near", "far")],
        "nonviable_failed_at_step_0": frac(sum(r["status0"] not in ("success", "acceptable") for r in nonviable),
                                            len(nonviable)),
        "nonviable_reached_end": sum(r["reached"] for r in nonviable),
        "near_reached_end": frac(sum(r["reached"] for r in near), len(near)),
        "far_reached_end": frac(sum(r["reached"] for r in far), len(far)),
        "not_reached_reported_stalled_or_failed": frac(n["reported"], len(not_reached)),
        "near_starts": len(near), "far_starts": len(far), "outside_starts": len(outside), "not_reached": len(not_reached),
        "outside_classified_at_step_0": frac(n["classified"], len(outside)),
        # classified infeasible_initial_state or solved (a soft problem's start): judged at step 0
        "outside_judged_at_step_0": frac(n["classified"] + n["solved"], len(outside)),
        "outside_solved_step_0": n["solved"],
        "stalled_runs": sum(r["stalled"] for r in ok),
        "not_reached_near_far": [len([r for r in not_reached if r["cat"] == c]) for c in ("near", "far")],
        "not_reached_x0": [r["x0"] for r in not_reached][:10],
        "step_statuses": _count_statuses(ok),
        # every start where it lies in the path's plane, with its outcome (mpfc.stress.figure)
        "starts": [[job[2], o, *plane.point(job[3])] for job, o in zip(jobs, labels, strict=True)]
        if plane is not None else [],
    }




def _outcome(r: dict[str, Any]) -> str:
    if r["crash"] is not None:
        return "crash"
    if r["cat"] == "outside":
        if r["status0"] == "infeasible_initial_state":
            return "classified"
        return "solved" if r["status0"] in ("success", "acceptable") else "unclassified"
    if r["viable"] is False:
        return "nonviable"
    if r["reached"]:
        return "reached"
    return "reported" if r["stalled"] or r["failed_steps"] > 0 else "silent"


@dataclass(frozen=True)
class _Plane:
    """The path's plane (the projection's two outputs): where a start x0 lies, and the path in it."""

    indices: tuple[int, int]
    h: Any

    def point(self, x0: Any) -> list[float]:
        y = np.asarray(self.h(np.asarray(x0, dtype=float)), dtype=float).ravel()
        return [round(float(y[self.indices[0]]), 6), round(float(y[self.indices[1]]), 6)]


def _plane(key: str) -> _Plane:
    p = loops.problem_file(key).path_following
    # the projection's first two components, else the path's others; a path of one dimension
    # has only its one component (the starts then lie on the diagonal)
    proj = tuple(p.projection_indices or ())  # resolved by the problem: never None
    order = [*proj, *(k for k in range(p.path.dim) if k not in proj)]
    i, j = (order * 2)[:2]
    return _Plane((int(i), int(j)), p.model.h)


def path_in_plane(key: str, n: int = 200) -> dict[str, Any]:
    """The problem's path in its plane: ``{"indices": [i, j], "path": [[y_i, y_j], ...]}`` (n points)."""
    p = loops.problem_file(key).path_following
    pl = _plane(key)
    pts = np.asarray(p.path(p.path.samples(n)), dtype=float)
    return {"indices": list(pl.indices), "path": np.round(pts[:, list(pl.indices)], 6).tolist()}


def _count_statuses(runs: list[dict[str, Any]]) -> dict[str, int]:
    """Steps per status over the runs (runs journaled before the count was recorded add nothing)."""
    total: dict[str, int] = {}
    for r in runs:
        for k, n in r.get("statuses", {}).items():
            total[k] = total.get(k, 0) + int(n)
    return dict(sorted(total.items()))
