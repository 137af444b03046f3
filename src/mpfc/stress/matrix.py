"""The rows of ``mpfc stress`` (see :mod:`mpfc.stress`): closed loops on a process pool, figures vs targets."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.stress.outcomes import OUTCOMES

__all__ = ["OUTCOMES", "StressConfig", "path_in_plane", "run_stress", "stress_table"]

ROWS = ("R2", "R3", "R4", "R5", "R6", "R7")
KINDS = ("max_iter", "infeasible", "nan", "nan_success", "timeout", "exception", "overrun")


@dataclass(frozen=True)
class StressConfig:
    """What ``mpfc stress`` runs.

    Parameters
    ----------
    problem
        ``"robot"`` (the paper's robot, N = 20) or the path of a problem file (its path-following
        problem, x0, duration and end tolerance).
    backends
        Back-ends to run (default ipopt, riccati, rti).
    quick
        The CI tier: a few runs per row, short loops.
    runs
        Starts of R2 and plants of R3 per back-end (default: 1000, quick: 3).
    workers
        Processes of the pool, or Dask workers (1 with ``executor="process"``: run in this process).
    executor
        Where the closed loops run: ``"process"`` (a local pool of child processes of
        :mod:`mpfc.studies.study`'s engine: a run that crashes its process or passes ``deadline`` is
        a recorded crash, the matrix goes on), ``"dask"`` (``scheduler`` or a LocalCluster)
        or ``"serial"``.
    deadline
        Seconds one closed loop may take before it is killed and counted as a crash.
    approach
        R2 on a problem the approach mode applies to (:mod:`mpfc.control.approach`; the robot): run
        the starts ``"both"`` with and without it, only ``"on"``, or only ``"off"``.
    seed
        Seed of the random starts and plants.
    rows
        Which rows to run.
    command_line
        The ``mpfc`` entry point (``argv -> exit code``) that R6 feeds its malformed files to;
        the command line passes its own. Required when R6 runs.
    """

    problem: str = "robot"
    backends: tuple[str, ...] = ("ipopt", "riccati", "rti")
    quick: bool = False
    runs: int | None = None
    workers: int = 2
    seed: int = 0
    rows: tuple[str, ...] = ROWS
    max_seconds: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    executor: str = "process"
    scheduler: str | None = None
    deadline: float | None = 900.0
    approach: str = "both"
    command_line: Callable[[list[str]], int] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        bad = [r for r in self.rows if r not in ROWS]
        if bad:
            raise ConfigurationError(f"rows: expected a subset of {list(ROWS)}, got {bad}")
        if self.runs is not None and (isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1):
            raise ConfigurationError(f"runs: expected an integer >= 1, got {self.runs!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigurationError(f"workers: expected an integer >= 1, got {self.workers!r}")
        if self.executor not in ("process", "dask", "serial"):
            raise ConfigurationError(f"executor: expected 'process', 'dask' or 'serial', got {self.executor!r}")
        if self.approach not in ("both", "on", "off"):
            raise ConfigurationError(f"approach: expected 'both', 'on' or 'off', got {self.approach!r}")
        if "R6" in self.rows and self.command_line is None:
            raise ConfigurationError("command_line: expected the mpfc entry point (argv -> exit code) for row R6, "
                                     "got None (pass mpfc.cli.main, or leave R6 out of rows)")

    @property
    def n_runs(self) -> int:
        """Runs of R2 and R3 per back-end."""
        return self.runs if self.runs is not None else (3 if self.quick else 1000)


# -- per process: the problem and its controllers, built once ----------------------------------------
_CACHE: dict[Any, Any] = {}


@dataclass(frozen=True)
class _Setup:
    problem: Any
    x0: np.ndarray
    duration: float
    end_tolerance: float
    settle_time: float
    name: str
    policy: Any = None  # the problem file's failure policy (None: the default)


def _setup(key: str) -> _Setup:
    if ("setup", key) not in _CACHE:
        if key == "robot":
            from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem

            _CACHE["setup", key] = _Setup(robot_problem(), ROBOT_X0.copy(), ROBOT_DURATION, 0.02, 2.0, "robot")
        else:
            from mpfc.files import problem_file as config

            pf = config.load(key)
            _CACHE["setup", key] = _Setup(pf.path_following, np.asarray(pf.x0, dtype=float), pf.duration,
                                          pf.end_tolerance, pf.settle_time, FilePath(key).stem, pf.policy)
    out: _Setup = _CACHE["setup", key]
    return out


def _controller(key: str, backend: str, slot: str = "main", max_time: float | None = None, input_delay: int = 0) -> Any:
    """A cached controller (reset before use); ``slot`` separates the fresh-controller twin."""
    from mpfc.control.controller import Controller
    from mpfc.solvers import SolverOptions

    ck = ("ctl", key, backend, slot, max_time, input_delay)
    if ck not in _CACHE:
        s = _setup(key)
        _CACHE[ck] = Controller(s.problem, options=SolverOptions(backend=backend, max_time=max_time), policy=s.policy,
                                input_delay=input_delay)
    ctl = _CACHE[ck]
    base = getattr(ctl.backend, "backend", ctl.backend)  # unwrap a FaultyBackend of an earlier run
    ctl.backend = base
    ctl.reset()
    return ctl


def _approach(key: str, backend: str) -> Any:
    """The cached :class:`~mpfc.Approach` around the main controller, or None where it does not apply."""
    from mpfc.control.approach import Approach, ApproachMode

    ak = ("approach", key, backend)
    if ak not in _CACHE:
        ctl = _controller(key, backend)
        mode = ApproachMode(angles=(2,)) if key == "robot" else ApproachMode()  # the robot's heading is an angle
        try:
            mode.problem(ctl.problem)
        except ConfigurationError:
            _CACHE[ak] = None
        else:
            _CACHE[ak] = Approach(ctl, mode)
    out = _CACHE[ak]
    if out is not None:
        _controller(key, backend)  # unwrap and reset the nominal one
        out.reset()
    return out


def applies_approach(key: str) -> bool:
    """Whether the approach mode applies to the problem (its projection leaves an output unmeasured)."""
    from mpfc.control.approach import ApproachMode

    try:
        ApproachMode().problem(_setup(key).problem)
    except ConfigurationError:
        return False
    return True


def _simulate(ctl: Any, s: _Setup, x0: np.ndarray, duration: float, **kw: Any) -> Any:
    from mpfc.sim.simulate import simulate

    return simulate(ctl, x0, duration=duration, end_tolerance=s.end_tolerance, settle_time=s.settle_time, **kw)


# -- R2: random starts ---------------------------------------------------------------------------------
def _r2_starts(key: str, n: int, seed: int, quick: bool = False) -> list[tuple[str, np.ndarray]]:
    s = _setup(key)
    model = s.problem.model
    has_bounds = bool(np.isfinite(model.x_lb).any() or np.isfinite(model.x_ub).any())
    # start i is far when i % 10 == 8, outside the state bounds when i % 10 == 9 (near on a problem
    # without them), else near; each start has its own random stream, so the first n starts of
    # a larger run are the n starts of a smaller one (a stopped full run reports any prefix)
    cats = ["far" if i % 10 == 8 else "outside" if i % 10 == 9 and has_bounds else "near" for i in range(n)]
    starts = []
    path = s.problem.path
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

    s = _setup(key)
    m = s.problem.model
    rows = np.nonzero(np.isfinite(m.x_lb) | np.isfinite(m.x_ub))[0]
    if rows.size == 0:
        return None
    dt = float(s.problem.dt)
    K = max(1, int(round(duration / dt)))
    ck = ("viability", key, K)
    if ck not in _CACHE:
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
        _CACHE[ck] = (solver, lbw, ubw, np.concatenate(glo), np.concatenate(ghi))
    solver, lbw, ubw, lbg, ubg = _CACHE[ck]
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
    from mpfc.control.controller import SolverStatus

    s = _setup(key)
    typed = {st.value for st in SolverStatus}
    try:
        ap = _approach(key, backend) if approach else None
        r = _simulate(_controller(key, backend) if ap is None else ap.nominal, s, x0, duration, approach=ap)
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
    s = _setup(cfg.problem)
    duration = (10.0 if cfg.quick else 30.0) if cfg.problem == "robot" else (min(s.duration, 6.0) if cfg.quick else s.duration)
    out: dict[str, Any] = {}
    modes = [False]
    if applies_approach(cfg.problem):
        modes = {"both": [True, False], "on": [True], "off": [False]}[cfg.approach]
    for b in cfg.backends:
        starts = _r2_starts(cfg.problem, cfg.n_runs, cfg.seed, cfg.quick)
        for mode in modes:
            name = b if len(modes) == 1 and not mode else f"{b}+approach" if mode else f"{b}-approach"
            # a start outside the state bounds is judged at step 0; its loop runs OUTSIDE_STEPS steps
            # (the failure policy's cold restarts and safe stop included), not the whole duration
            short = min(duration, OUTSIDE_STEPS * s.problem.dt)
            jobs = [(cfg.problem, b, cat, x, short if cat == "outside" else duration, mode) for cat, x in starts]
            out[name] = _r2_figures(jobs, pool, duration)
            out[name]["outside_duration_s"] = short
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
        "typed_statuses": _frac(sum(r["typed"] for r in ok), len(ok)),
        "feasible_starts": len(feas),
        "feasible_reached_end": _frac(n["reached"], len(feas)),
        "inside_bounds_reached_end": _frac(sum(r["reached"] for r in inside), len(inside)),
        "nonviable_near_far": [len([r for r in nonviable if r["cat"] == c]) for c in ("near", "far")],
        "nonviable_failed_at_step_0": _frac(sum(r["status0"] not in ("success", "acceptable") for r in nonviable),
                                            len(nonviable)),
        "nonviable_reached_end": sum(r["reached"] for r in nonviable),
        "near_reached_end": _frac(sum(r["reached"] for r in near), len(near)),
        "far_reached_end": _frac(sum(r["reached"] for r in far), len(far)),
        "not_reached_reported_stalled_or_failed": _frac(n["reported"], len(not_reached)),
        "outside_classified_at_step_0": _frac(n["classified"], len(outside)),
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
    p = _setup(key).problem
    # the projection's first two components, else the path's others; a path of one dimension
    # has only its one component (the starts then lie on the diagonal)
    order = [*p.projection_indices, *(k for k in range(p.path.dim) if k not in p.projection_indices)]
    i, j = (order * 2)[:2]
    return _Plane((int(i), int(j)), p.model.h)


def path_in_plane(key: str, n: int = 200) -> dict[str, Any]:
    """The problem's path in its plane: ``{"indices": [i, j], "path": [[y_i, y_j], ...]}`` (n points)."""
    p = _setup(key).problem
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


# -- R3: perturbed plants --------------------------------------------------------------------------------
def _r3_run(key: str, backend: str, seed: int, duration: float, compensate: bool = False) -> dict[str, Any]:
    """One perturbed plant of R3 (``compensate``: the controller is told the plant's input delay,
    ``Controller(input_delay=...)``; R3 itself runs without, benchmarks/delay_compensation.py with)."""
    import casadi as ca

    from mpfc.problem.model import Model

    s = _setup(key)
    m = s.problem.model
    rng = np.random.default_rng([seed, 3])
    gain = rng.uniform(0.8, 1.2, m.nu)
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    plant = Model(dynamics=ca.Function("f_plant", [x, u], [m.f(x, ca.DM(gain) * u)]), states=m.state_names,
                  inputs=m.input_names, state_bounds=(m.x_lb, m.x_ub), input_bounds=(m.u_lb, m.u_ub), name="perturbed")
    d = rng.normal(0.0, 0.02, m.nx)
    noise = 0.002
    nrng = np.random.default_rng([seed, 33])
    delay = seed % 2
    try:
        ctl = _controller(key, backend, input_delay=delay if compensate else 0)
        r = _simulate(ctl, s, s.x0, duration, plant=plant, stop_at_end=False,
                      disturbance=lambda t, xx: ca.DM(d), input_delay=delay,
                      measurement=lambda t, xx: xx + nrng.normal(0.0, noise, xx.size))
    except Exception as exc:
        return {"crash": f"{type(exc).__name__}: {exc}"[:300]}
    # an independent recount of the true plant's violations (plain NumPy, not ViolationCheck)
    xs = np.vstack([r.x, r.x_final])
    tol_hi, tol_lo = 1e-9 * (1 + np.abs(m.x_ub)), 1e-9 * (1 + np.abs(m.x_lb))
    found = {(k, f"x_ub[{i}]") for k, i in zip(*np.nonzero(xs - m.x_ub > tol_hi), strict=True)}
    found |= {(k, f"x_lb[{i}]") for k, i in zip(*np.nonzero(m.x_lb - xs > tol_lo), strict=True)}
    found |= {(k, f"u_ub[{i}]") for k, i in zip(*np.nonzero(r.u - m.u_ub > 1e-9 * (1 + np.abs(m.u_ub))), strict=True)}
    found |= {(k, f"u_lb[{i}]") for k, i in zip(*np.nonzero(m.u_lb - r.u > 1e-9 * (1 + np.abs(m.u_lb))), strict=True)}
    recorded = {(v.step, v.name.split(" ")[0]) for v in r.violations}
    return {"crash": None, "reached": r.time_to_end is not None or bool(r.end_error.min() <= s.end_tolerance),
            "path_error_max": r.path_error_max, "silent": len(found - recorded), "violations": len(found),
            "delay": delay, "gain": gain.tolist()}


def _row_r3(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    s = _setup(cfg.problem)
    duration = min(s.duration, 6.0) if cfg.quick else s.duration
    out: dict[str, Any] = {}
    for b in cfg.backends:
        res = list(pool(_r3_run, [(cfg.problem, b, cfg.seed * 100_000 + i, duration) for i in range(cfg.n_runs)]))
        ok = [r for r in res if r["crash"] is None]
        out[b] = {"runs": len(res), "duration_s": duration, "crashes": len(res) - len(ok),
                  "silent_violations": sum(r["silent"] for r in ok), "violations": sum(r["violations"] for r in ok),
                  **_r3_outcome(ok),
                  # every 2nd plant has the one-step input delay: its outcome apart from the others'
                  "delay_0": _r3_outcome([r for r in ok if r["delay"] == 0]),
                  "delay_1": _r3_outcome([r for r in ok if r["delay"] == 1]),
                  # every plant's largest path error with its delay (mpfc.stress.figure)
                  "path_errors": [[r["delay"], r["path_error_max"]] for r in ok]}
    return out


def _r3_outcome(runs: list[dict[str, Any]]) -> dict[str, Any]:
    pe = np.array([r["path_error_max"] for r in runs], dtype=float)
    pe = pe[np.isfinite(pe)]
    return {"plants": len(runs), "success_rate": _frac(sum(r["reached"] for r in runs), len(runs)),
            "path_error_p50": _q(pe, 50), "path_error_p95": _q(pe, 95), "path_error_max": _q(pe, 100)}


# -- R4: fault injection -----------------------------------------------------------------------------------
def _r4_run(key: str, backend: str, kind: str, period: int, burst: int, start: int, steps: int,
            cap: float = 0.5) -> dict[str, Any]:
    from mpfc.control.faults import Fault, FaultyBackend

    s = _setup(key)
    dt = s.problem.dt
    # overrun: max_time = cap (wide enough for a cold solve on a loaded machine), sleep cap + 0.1 s
    ctl = _controller(key, backend, max_time=cap if kind == "overrun" else None)
    base = ctl.backend
    faulty = FaultyBackend(base, [Fault(kind, start=start, burst=burst, period=period, overrun=cap + 0.1)])
    clock = _CpuClock(faulty)  # this process's CPU time per step: computation, not preemption
    ctl.backend = clock
    try:
        r = _simulate(ctl, s, s.x0, steps * dt, stop_at_end=False)
    except Exception as exc:
        return {"crash": f"{type(exc).__name__}: {exc}"[:300]}
    finally:
        ctl.backend = base
    injected = sorted(n for n, _ in faulty.injected)  # solve index == step index (no guard refusals here)
    ok = np.array([v in ("success", "acceptable") for v in r.status])
    failed = ~ok
    cpu = np.asarray(clock.cpu, dtype=float)
    # a step reported over time (past the cap by the wall clock, or stopped before an iteration
    # that would pass it) whose own CPU time stayed under the cap waited for a core: the
    # machine's load, not the controller (its back-end calls computed within the cap)
    preempted = np.zeros(r.steps, dtype=bool)
    if cpu.size == r.steps and ctl.options.max_time is not None:
        preempted = (np.asarray(r.status) == "time_limit") & (cpu <= ctl.options.max_time)
    recovered = recovered_wall = total = load_steps = 0
    k_cold = ctl.policy.cold_start_after
    poison_checked = poison_bad = 0
    bursts = _bursts(injected)
    for first, last in bursts:
        nxt = [j for j in range(last + 1, r.steps) if r.action[j] == "nominal"]
        if last + 2 >= r.steps:
            continue  # the run ended before recovery could be seen
        total += 1
        # the solves succeed again after the burst and after any step the load pushed over the cap
        end = last
        while end + 1 < r.steps and preempted[end + 1]:
            end += 1
        load_steps += end - last
        if nxt and nxt[0] - last <= 2:
            recovered_wall += 1
        if nxt and nxt[0] - end <= 2:
            recovered += 1
        if nxt and last - first + 1 >= k_cold and r.cold_start[nxt[0]] and poison_checked < 2:
            j = nxt[0]
            fresh = _controller(key, backend, slot="fresh").step(r.x[j], r.t[j])
            poison_checked += 1
            diff = max(float(np.max(np.abs(fresh.u - r.u[j]))), abs(fresh.v - r.v[j]) if np.isfinite(r.v[j]) else 0.0)
            poison_bad += diff > 1e-9
    return {"crash": None, "nonfinite_inputs": int((~np.isfinite(r.u)).any(axis=1).sum()),
            "failed_steps": int(failed.sum()), "failed_with_fallback": int((failed & r.fallback).sum()),
            "bursts": total, "recovered": recovered, "recovered_wall": recovered_wall, "load_steps": load_steps,
            "poison_checked": poison_checked, "poison_bad": poison_bad,
            "kind": kind, "period": period, "burst": burst}


def _bursts(steps: list[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for n in steps:
        if out and n == out[-1][1] + 1:
            out[-1] = (out[-1][0], n)
        else:
            out.append((n, n))
    return out


def _row_r4(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    N = _setup(cfg.problem).problem.horizon
    periods, bursts = ((2,), (1, 3)) if cfg.quick else ((1, 2, 5, 10), (1, 3, N, 2 * N))
    kinds = KINDS
    out: dict[str, Any] = {}
    for b in cfg.backends:
        jobs = []
        for kind in kinds:
            for period in periods:
                for burst in bursts:
                    steps = 5 + burst + period + 4 if cfg.quick else 5 + 3 * (burst + period) + 6
                    jobs.append((cfg.problem, b, kind, period, burst, 5, steps, 2.0 if cfg.quick else 0.5))
        res = list(pool(_r4_run, jobs))
        ok = [r for r in res if r["crash"] is None]
        fs = sum(r["failed_steps"] for r in ok)
        out[b] = {"runs": len(res), "crashes": len(res) - len(ok), "crash_messages": [r["crash"] for r in res if r["crash"]][:5],
                  "nonfinite_inputs_applied": sum(r["nonfinite_inputs"] for r in ok),
                  "failed_steps": fs, "fallback_in_failed_steps": _frac(sum(r["failed_with_fallback"] for r in ok), fs),
                  "bursts": sum(r["bursts"] for r in ok),
                  "recovered_within_2_steps": _frac(sum(r["recovered"] for r in ok), sum(r["bursts"] for r in ok)),
                  # the same, counted from the burst's end even where the machine's load then kept
                  # a solve over the cap (records journaled before this figure: as above)
                  "recovered_within_2_steps_wall": _frac(sum(r.get("recovered_wall", r["recovered"]) for r in ok),
                                                         sum(r["bursts"] for r in ok)),
                  "steps_over_cap_by_load": sum(r.get("load_steps", 0) for r in ok),
                  "poisoning_checks": sum(r["poison_checked"] for r in ok), "poisoned": sum(r["poison_bad"] for r in ok),
                  # per fault kind: [bursts recovered within 2 steps, bursts] (mpfc.stress.figure)
                  "recovered_by_kind": {k: [sum(r["recovered"] for r in ok if r["kind"] == k),
                                            sum(r["bursts"] for r in ok if r["kind"] == k)] for k in kinds}}
    return out


# -- R5: NaN / Inf sites -------------------------------------------------------------------------------------
def _row_r5(cfg: StressConfig) -> dict[str, Any]:
    from mpfc.stress.nan_sites import run_sites

    return {b: run_sites(_setup(cfg.problem), _controller(cfg.problem, b)) for b in cfg.backends}


# -- R6: malformed problem files ----------------------------------------------------------------------------
def _row_r6(cfg: StressConfig) -> dict[str, Any]:
    import re

    from mpfc.stress.malformed import CASES, case_text

    assert cfg.command_line is not None  # checked by StressConfig

    line = re.compile(r"^mpfc run: error: [A-Za-z_][\w.\[\]]*: .*expected.*got.*$")
    cases = CASES[::5] if cfg.quick else CASES
    good, bad = 0, []
    with tempfile.TemporaryDirectory() as d:
        for case in cases:
            f = FilePath(d) / f"{case.name}.toml"
            f.write_text(case_text(case))
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = cfg.command_line(["run", str(f), "--check"])
            text = err.getvalue()
            if code == 2 and text.count("\n") == 1 and line.match(text.rstrip("\n")):
                good += 1
            else:
                bad.append(case.name)
    return {"files": {"cases": len(cases), "exit_2_one_line": _frac(good, len(cases)), "failed_cases": bad}}


# -- R7: time budgets ----------------------------------------------------------------------------------------
class _CpuClock:
    """Wraps a back-end: this process's CPU time in each step's back-end calls (its prepare and its
    feedback or cold solve), to tell computation from preemption in R7."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.cpu: list[float] = []
        self._pending = 0.0

    def prepare(self, *args: Any, **kwargs: Any) -> Any:
        c0 = time.process_time()
        try:
            return self.backend.prepare(*args, **kwargs)
        finally:
            self._pending += time.process_time() - c0

    def _timed(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        c0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            self.cpu.append(self._pending + time.process_time() - c0)
            self._pending = 0.0

    def feedback(self, *args: Any, **kwargs: Any) -> Any:
        return self._timed(self.backend.feedback, *args, **kwargs)

    def solve_first(self, *args: Any, **kwargs: Any) -> Any:
        return self._timed(self.backend.solve_first, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["backend"], name)


def _r7_run(key: str, backend: str, cap: float, duration: float) -> dict[str, Any]:
    s = _setup(key)
    ctl = _controller(key, backend, max_time=cap)
    clock = _CpuClock(ctl.backend)
    ctl.backend = clock
    try:
        r = _simulate(ctl, s, s.x0, duration, stop_at_end=False)
    except Exception as exc:
        return {"crash": f"{type(exc).__name__}: {exc}"[:300]}
    finally:
        ctl.backend = clock.backend
    cpu = np.asarray(clock.cpu, dtype=float)
    # step 0 is the cold first solve, run before the loop starts and not capped (mpfc.Controller)
    first = np.arange(r.steps) == 0
    over = (r.wall_time > cap) & ~first
    flagged = np.array([st != "success" for st in r.status]) & over
    # one iteration of this step: its solve time over its iteration count (a solve that ended
    # before its first iteration, IPOPT's set-up past a 5 ms cap, counts as one)
    per_it = r.solve_time / np.maximum(r.iterations, 1)
    excess = r.wall_time - cap
    within = excess <= per_it + 1e-3
    cold = np.asarray(r.cold_start, dtype=bool)

    def part(mask: np.ndarray) -> dict[str, Any]:
        m = over & mask
        return {"over_budget": int(m.sum()), "overshoot_max_ms": float(excess[m].max() * 1e3) if m.any() else 0.0,
                "overshoot_p50_ms": float(np.median(excess[m]) * 1e3) if m.any() else 0.0,
                "within_one_iteration_plus_1ms": int((within & m).sum())}

    return {"crash": None, "steps": r.steps, "over": int(over.sum()), "flagged": int(flagged.sum()),
            "overshoot_max_ms": float(excess[over].max() * 1e3) if over.any() else 0.0,
            "overshoot_within_one_iteration_plus_1ms": int((within & over).sum()),
            "success_steps": int(sum(st == "success" for st in r.status)),
            "warm": part(~cold), "cold": part(cold), "wall_ms_p50": float(np.median(r.wall_time) * 1e3),
            "cold_steps": int(cold.sum()),
            # the same test on this process's CPU time: what is left when preemption is taken out
            "cpu_over": int(((cpu > cap) & ~first).sum()) if cpu.size == r.steps else None,
            "cpu_within": int(((cpu > cap) & ~first & (cpu - cap <= per_it + 1e-3)).sum()) if cpu.size == r.steps else None,
            "cpu_overshoot_max_ms": float((cpu - cap)[1:].max() * 1e3) if cpu.size == r.steps > 1 else None}


def _row_r7(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    caps = (0.005, 0.02, 0.1)
    duration = 2.0 if cfg.quick else _setup(cfg.problem).duration
    out: dict[str, Any] = {}
    for b in cfg.backends:
        res = list(pool(_r7_run, [(cfg.problem, b, c, duration) for c in caps]))
        out[b] = {}
        for cap, r in zip(caps, res, strict=True):
            if r["crash"] is not None:
                out[b][f"{cap * 1e3:g}ms"] = {"crash": r["crash"]}
                continue
            out[b][f"{cap * 1e3:g}ms"] = {
                "steps": r["steps"], "over_budget": r["over"], "flagged": _frac(r["flagged"], r["over"]),
                "overshoot_max_ms": r["overshoot_max_ms"],
                "overshoot_within_one_iteration_plus_1ms": _frac(r["overshoot_within_one_iteration_plus_1ms"], r["over"]),
                "nominal_steps": r["success_steps"], "cold_steps": r["cold_steps"], "wall_ms_p50": r["wall_ms_p50"],
                "cpu_over_budget": r["cpu_over"], "cpu_overshoot_max_ms": r["cpu_overshoot_max_ms"],
                "cpu_within_one_iteration_plus_1ms": None if r["cpu_over"] is None else _frac(r["cpu_within"], r["cpu_over"]),
                **{f"{w}.{k}": (_frac(v, r[w]["over_budget"]) if k.startswith("within") else v)
                   for w in ("warm", "cold") for k, v in r[w].items()}}
    return out


# -- the matrix ----------------------------------------------------------------------------------------------
def _frac(a: int, b: int) -> float | None:
    return None if b == 0 else float(a) / float(b)


def _q(a: np.ndarray, p: float) -> float | None:
    return float(np.percentile(a, p)) if a.size else None


def study_run(spec: dict[str, Any], case: dict[str, Any], notify: Any = None) -> dict[str, Any]:
    """The runner of :mod:`mpfc.studies.study`'s executors: one closed loop of a row (``case["fn"]`` of this module)."""
    if notify is not None:
        notify(0.0)  # the run's deadline starts now (the controllers are built inside the run)
    fn = globals()[case["fn"]]
    return {"id": case["id"], "status": "ok", "result": fn(*case["args"])}


RUNNER = "mpfc.stress.matrix:study_run"


class _Journal:
    """``runs.jsonl`` in the output directory: every closed loop's result as it finishes, so that a
    run that is stopped (Ctrl-C, a killed job) keeps its loops and ``resume`` runs only the rest.

    A loop is keyed by its row function and arguments (start, plant seed, fault, cap, back-end):
    the same configuration resumes the same loops; another seed or size adds new ones."""

    NAME = "runs.jsonl"

    def __init__(self, out: str | FilePath | None, resume: bool) -> None:
        self.path = None if out is None else FilePath(out) / self.NAME
        self.done: dict[str, Any] = {}
        if self.path is None:
            return
        if self.path.exists() and self.path.stat().st_size > 0:
            if not resume:
                raise ConfigurationError(
                    f"out: expected a directory without an earlier stress run, got {str(self.path.parent)!r} holding "
                    f"{self.NAME}; resume it (--resume) or choose another directory")
            kept = []
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:  # the last line of a killed run may be cut short
                    continue
                self.done[rec["key"]] = rec["result"]
                kept.append(line + "\n")
            self.path.write_text("".join(kept))  # without the cut line, so that new lines start on their own
        self.path.parent.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(fn: Callable[..., Any], job: tuple[Any, ...]) -> str:
        return json.dumps([fn.__name__, *(a.tolist() if isinstance(a, np.ndarray) else a for a in job)], default=float)

    def add(self, key: str, result: Any) -> Any:
        self.done[key] = result
        if self.path is not None:
            with self.path.open("a") as f:
                f.write(json.dumps({"key": key, "result": result}, default=float) + "\n")
        return result


def run_stress(cfg: StressConfig, out: str | FilePath | None = None, *, progress: Callable[[str], None] | None = None,
               resume: bool = False, bar: bool | None = False) -> dict[str, Any]:
    """Run the rows of ``cfg`` and return (and, with ``out``, write ``reliability.json`` into) the report.

    With ``out``, every closed loop's result is also appended to ``out/runs.jsonl`` as it
    finishes; ``resume=True`` takes the loops already there from it and runs only the rest (an
    ``out`` holding an earlier run is refused without it).

    ``progress`` is given a line as each row starts and ends. ``bar``: a progress bar on stderr
    over each row's loops, with the time left and loops per minute (``True``); ``None``: a bar
    when stderr is a terminal; without one, ``progress`` is also given a line every 100 loops.
    """
    from mpfc._version import __version__

    say = progress or (lambda _m: None)
    report: dict[str, Any] = {
        "problem": cfg.problem, "backends": list(cfg.backends), "tier": "quick" if cfg.quick else "full",
        "runs_per_backend": cfg.n_runs, "workers": cfg.workers, "seed": cfg.seed, "mpfc": __version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores (shared), Python {platform.python_version()}",
        **cfg.meta, "rows": {}, "seconds": {},
    }
    from mpfc.studies.executors import make

    journal = _Journal(out, resume)  # before any process starts: a refused directory starts none
    inline = cfg.executor == "serial" or (cfg.executor == "process" and cfg.workers == 1)
    executor = None if inline else make(cfg.executor, cfg.workers, scheduler=cfg.scheduler, deadline=cfg.deadline,
                                        runner=RUNNER)
    report["executor"] = "in-process" if executor is None else f"{executor.name} ({executor.workers} workers)"

    report["resumed_runs"] = 0
    if "R2" in cfg.rows:
        report["plane"] = path_in_plane(cfg.problem)  # the figure's R2 panels draw the starts over it

    def pool(fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterable[Any]:
        jobs = list(jobs)
        keys = [journal.key(fn, j) for j in jobs]
        got: dict[int, Any] = {i: journal.done[k] for i, k in enumerate(keys) if k in journal.done}
        report["resumed_runs"] += len(got)
        todo = [i for i in range(len(jobs)) if i not in got]
        ticker = _Ticker(fn.__name__[1:3].upper(), len(todo), bar, say)
        try:
            if executor is None:
                for i in todo:
                    got[i] = journal.add(keys[i], fn(*jobs[i]))
                    ticker.tick()
                return [got[i] for i in range(len(jobs))]
            cases = [{"id": i, "fn": fn.__name__, "args": list(jobs[i])} for i in todo]
            for rec in executor.map({}, cases):
                i = rec["id"]
                if rec.get("status") == "ok":
                    got[i] = journal.add(keys[i], rec["result"])
                else:  # the run's process died or passed its deadline: a crash of that run, recorded
                    got[i] = journal.add(keys[i], {"crash": f"{rec.get('status')}: {rec.get('message', '')}"[:300],
                                                   **_identity(fn, jobs[i])})
                ticker.tick()
        finally:
            ticker.close()
        return [got[i] for i in range(len(jobs))]

    try:
        for row in cfg.rows:
            t0 = time.perf_counter()
            say(f"{row} ...")
            if row == "R2":
                report["rows"][row] = _row_r2(cfg, pool)
            elif row == "R3":
                report["rows"][row] = _row_r3(cfg, pool)
            elif row == "R4":
                report["rows"][row] = _row_r4(cfg, pool)
            elif row == "R5":
                report["rows"][row] = _row_r5(cfg)
            elif row == "R6":
                report["rows"][row] = _row_r6(cfg)
            else:
                report["rows"][row] = _row_r7(cfg, pool)
            report["seconds"][row] = time.perf_counter() - t0
            say(f"{row} done in {report['seconds'][row]:.0f} s")
            _write(report, out)  # after every row: an interrupted run keeps the rows it finished
    finally:
        if executor is not None:
            executor.close()
    return report


class _Ticker:
    """Progress over one batch of a row's loops: a tqdm bar (the time left, loops per minute) or,
    without one, a line to ``say`` every 100 loops (see :func:`run_stress`'s ``bar``)."""

    def __init__(self, row: str, total: int, bar: bool | None, say: Callable[[str], None]) -> None:
        self.row, self.total, self.say, self.n = row, total, say, 0
        self.t0 = time.perf_counter()
        self.bar = None
        if bar is not False and total:
            from tqdm import tqdm

            made = tqdm(total=total, unit="loop", desc=row, dynamic_ncols=True, leave=False,
                        disable=None if bar is None else False)  # None: tqdm shows it on a terminal only
            self.bar = None if made.disable else made

    def tick(self) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
            # tqdm redraws at most every 0.1 s, so the last loop's frame could be skipped: the row's
            # final frame (n = total, with its rate) is drawn here, whatever the loops' speed
            self.bar.set_postfix_str(f"{60 * self.n / (time.perf_counter() - self.t0):.1f} loops/min",
                                     refresh=self.n >= self.total)
        elif self.n % 100 == 0:
            self.say(f"  {self.row} {self.n} of {self.total} loops")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _identity(fn: Callable[..., Any], job: tuple[Any, ...]) -> dict[str, Any]:
    """What a row needs of a crashed run to classify it (its start category, fault kind, ...)."""
    if fn is _r2_run:
        return {"cat": job[2]}
    if fn is _r4_run:
        return {"kind": job[2], "period": job[3], "burst": job[4]}
    return {}


def _write(report: dict[str, Any], out: str | FilePath | None) -> None:
    if out is None:
        return
    d = FilePath(out)
    d.mkdir(parents=True, exist_ok=True)
    (d / "reliability.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (d / "reliability.txt").write_text(stress_table(report) + "\n")
    from mpfc.stress.figure import drawable, plot_reliability

    if drawable(report):
        plot_reliability(report).savefig(d / "reliability.png", dpi=110)


def stress_table(report: dict[str, Any]) -> str:
    """The report as plain text: one line per row, back-end and figure."""
    lines = [f"mpfc stress: {report['problem']} ({report['tier']} tier, {report['runs_per_backend']} runs per back-end)"]
    for row, per in report["rows"].items():
        for who, figures in per.items():
            flat = _flatten(figures)
            text = ", ".join(f"{k} {_fmt(v)}" for k, v in flat.items() if not isinstance(v, list))
            lines.append(f"{row:3s} {who:8s} {text}")
    return "\n".join(lines)


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
