"""R3 of ``mpfc stress``: perturbed plants (input gains, a one-step input delay, noise, a disturbance).

Every violation of the true plant that an independent recount (plain NumPy) finds must be in the
closed loop's own ``violations``: a silent violation is a finding.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpfc.files.problem_file import PlantSettings
from mpfc.stress import loops
from mpfc.stress.config import StressConfig
from mpfc.stress.durations import loop_duration
from mpfc.stress.loops import frac, quantile

__all__: list[str] = []


def _r3_run(key: str, backend: str, seed: int, duration: float, compensate: bool = False,
            estimate: bool = False) -> dict[str, Any]:
    """One perturbed plant of R3 (``compensate``: the controller is told the plant's input delay,
    ``Controller(input_delay=...)``; R3 itself runs without, benchmarks/delay_compensation.py with).

    ``estimate``: the same plant (gains, disturbance, delay) measured only at the outputs of
    :func:`mpfc.stress.loops.estimation` (the positions, with R3's noise on them) and run with
    its estimator: the controller is given the estimate and predicts with the disturbance
    estimate. Without, the controller is given the whole state with R3's noise on every state.
    """
    import casadi as ca

    from mpfc.problem.model import Model

    s = loops.problem_file(key)
    m = s.path_following.model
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
        ctl = loops.controller(key, backend, input_delay=delay if compensate else 0, estimated=estimate)
        perturbed = PlantSettings(model=plant, disturbance=lambda t, xx: ca.DM(d), input_delay=delay)
        if estimate:
            r = loops.run_loop(key, ctl, s.x0, duration, plant=perturbed, stop_at_end=False,
                               estimator=loops.estimator(key), seed=seed)
        else:
            r = loops.run_loop(key, ctl, s.x0, duration, plant=perturbed, stop_at_end=False,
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
            "delay": delay, "gain": gain.tolist(), "time_to_end": r.time_to_end,
            "feedback_ms": float(np.median(r.feedback_time) * 1e3),
            "estimator_ms": float(np.median(r.estimator_time) * 1e3) if r.estimator_time.size else 0.0,
            "estimator_fallbacks": sum(st != "corrected" for st in r.estimator_status)}


ESTIMATED = "+estimation"
"""The suffix of R3's lines with estimation (``"ipopt+estimation"``): the same plants measured at their
positions only, the controller given the EKF's estimate and told the delay (:func:`_r3_run`'s ``estimate``)."""


def _row_r3(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    timing = loop_duration(cfg.problem, None, cfg.duration)  # every plant starts at the file's x0
    duration = timing.seconds
    out: dict[str, Any] = {}
    for b in cfg.backends:
        for who, extra in ((b, ()), (b + ESTIMATED, (True, True))):  # the same plants (seeds) without and with
            res = list(pool(_r3_run, [(cfg.problem, b, cfg.seed * 100_000 + i, duration, *extra)
                                      for i in range(cfg.n_runs)]))
            out[who] = _r3_line(res, duration, timing)
    return out


def _r3_line(res: list[dict[str, Any]], duration: float, timing: Any) -> dict[str, Any]:
    """One line of R3 (a back-end, with or without estimation) from its plants' records."""
    ok = [r for r in res if r["crash"] is None]
    return {"runs": len(res), "duration_s": duration, "duration": timing.record(), "crashes": len(res) - len(ok),
            "silent_violations": sum(r["silent"] for r in ok), "violations": sum(r["violations"] for r in ok),
            **_r3_outcome(ok),
            # every 2nd plant has the one-step input delay: its outcome apart from the others'
            "delay_0": _r3_outcome([r for r in ok if r["delay"] == 0]),
            "delay_1": _r3_outcome([r for r in ok if r["delay"] == 1]),
            # every plant's largest path error with its delay (mpfc.stress.figure)
            "path_errors": [[r["delay"], r["path_error_max"]] for r in ok]}


def _r3_outcome(runs: list[dict[str, Any]]) -> dict[str, Any]:
    pe = np.array([r["path_error_max"] for r in runs], dtype=float)
    pe = pe[np.isfinite(pe)]
    return {"plants": len(runs), "success_rate": frac(sum(r["reached"] for r in runs), len(runs)),
            "path_error_p50": quantile(pe, 50), "path_error_p95": quantile(pe, 95), "path_error_max": quantile(pe, 100)}
