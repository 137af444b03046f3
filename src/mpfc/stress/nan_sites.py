"""R5 of the reliability matrix: NaN, +Inf and -Inf put into every site a solve depends on.

Runtime sites (the input guard, :mod:`mpfc.control.guard`): each state entry, the time, theta, the
warm start's primal and both duals, the variable bounds (NaN only: +-inf is a valid bound) and
a measurement inside :func:`mpfc.simulate`. A site counts as caught when the step reports
``invalid_input`` naming the field and the back-end was not called. Construction sites (the
problem's weights, references, path points, timing law, the initial state of
:func:`mpfc.simulate`): caught when construction raises a ``ConfigurationError`` naming the
argument, before any controller (and so any solver) exists.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.files.problem_file import ProblemFile
from mpfc.stress import loops
from mpfc.stress.config import StressConfig

__all__ = ["row_r5", "run_sites"]

VALUES = (math.nan, math.inf, -math.inf)


class _Spy:
    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, *_a: Any, **_k: Any) -> Any:
        self.calls += 1
        raise RuntimeError("the solver was called")


def _runtime(ctl: Any, field: str, prepare: Callable[[Any, float], Any], value: float) -> bool:
    """One runtime site: ``prepare(ctl, value)`` corrupts it and returns the state to step from."""
    ctl.reset()
    spy = _Spy()
    try:
        x = prepare(ctl, value)
        ctl.backend.solve = spy
        ctl.backend.solve_first = spy
        ctl.backend.feedback = spy
        s = ctl.step(x, getattr(ctl, "_stress_t", None))
    finally:
        for name in ("solve", "solve_first", "feedback"):
            ctl.backend.__dict__.pop(name, None)
        for name in ("initial_theta", "_stress_t"):
            ctl.__dict__.pop(name, None)
        ctl.__dict__.pop("_stress_bounds", None)
        ctl.reset()
    return bool(spy.calls == 0 and s.status.value == "invalid_input" and s.message.startswith(f"{field}[")
                and np.isfinite(s.u).all())


def row_r5(cfg: StressConfig) -> dict[str, Any]:
    """R5 on every back-end of ``cfg``: :func:`run_sites` of the problem's controller."""
    return {b: run_sites(loops.problem_file(cfg.problem), loops.controller(cfg.problem, b)) for b in cfg.backends}


def run_sites(pf: ProblemFile, ctl: Any) -> dict[str, Any]:
    """Every site x {NaN, +Inf, -Inf} of the problem file's path following; returns the counts and the sites missed."""
    x0 = np.asarray(pf.x0, dtype=float)
    results = _guard_sites(ctl, x0) + _loop_sites(pf, ctl, x0) + _construction_sites(pf, ctl, x0)
    sites = sorted({s for s, _, _ in results})
    missed = [f"{s}={v}" for s, v, ok in results if not ok]
    return {"sites": len(sites), "checks": len(results), "caught": len(results) - len(missed),
            "caught_fraction": (len(results) - len(missed)) / len(results), "missed": missed, "site_names": sites}


def _guard_sites(ctl: Any, x0: np.ndarray) -> list[tuple[str, float, bool]]:
    """The input guard's sites: each state entry, the time, theta, the warm start, the variable bounds."""
    results: list[tuple[str, float, bool]] = []
    tr = ctl.transcription

    def warmed(ctl: Any) -> None:
        ctl.reset()
        ctl.step(x0)

    for i in range(x0.size):
        def bad_x(c: Any, v: float, i: int = i) -> np.ndarray:
            warmed(c)
            x = x0.copy()
            x[i] = v
            return x
        results += [(f"x[{i}]", v, _runtime(ctl, "x", bad_x, v)) for v in VALUES]

    def bad_t(c: Any, v: float) -> np.ndarray:
        c._stress_t = v
        return x0
    results += [("t", v, _runtime(ctl, "t", bad_t, v)) for v in VALUES]

    def bad_theta(c: Any, v: float) -> np.ndarray:
        c.initial_theta = lambda x, t: v
        return x0
    results += [("theta", v, _runtime(ctl, "theta", bad_theta, v)) for v in VALUES]

    for field, which in (("warm_start", 0), ("warm_start.lam_x", 1), ("warm_start.lam_g", 2)):
        def bad_warm(c: Any, v: float, which: int = which) -> np.ndarray:
            warmed(c)
            c._good[which][-1 if which == 2 else -5] = v  # entries the shift keeps
            return x0
        results += [(field, v, _runtime(ctl, field, bad_warm, v)) for v in VALUES]

    cls = type(tr)
    original = cls.bounds
    for field, side in (("bounds.lower", 0), ("bounds.upper", 1)):
        def patched(self: Any, params: np.ndarray, side: int = side) -> tuple[np.ndarray, np.ndarray]:
            lb, ub = original(self, params)
            pair = [lb.copy(), ub.copy()]
            pair[side][tr.z_index[1][0]] = math.nan
            return pair[0], pair[1]
        try:
            cls.bounds = patched
            results.append((field, math.nan, _runtime(ctl, field, lambda c, v: x0, math.nan)))
        finally:
            cls.bounds = original
    return results


def _loop_sites(pf: ProblemFile, ctl: Any, x0: np.ndarray) -> list[tuple[str, float, bool]]:
    """A faulty sensor inside a closed loop: the loop goes on, the step is refused and reported."""
    results: list[tuple[str, float, bool]] = []
    from mpfc.sim.options import SimulationOptions
    from mpfc.sim.simulate import simulate

    def sensor(v: float) -> Callable[[float, np.ndarray], np.ndarray]:
        def measure(t: float, x: np.ndarray) -> np.ndarray:
            return np.r_[v, x[1:]] if abs(t - 2 * pf.path_following.dt) < 1e-9 else x
        return measure

    for v in VALUES:
        ctl.reset()
        r = simulate(ctl, x0, duration=5 * pf.path_following.dt, stop_at_end=False,
                     options=SimulationOptions(measurement=sensor(v)))
        results.append(("simulate.measurement", v, r.status[2] == "invalid_input" and r.steps == 5
                        and bool(np.isfinite(r.u).all())))
    return results


def _construction_sites(pf: ProblemFile, ctl: Any, x0: np.ndarray) -> list[tuple[str, float, bool]]:
    """Construction sites: refused before a controller (or a solver) exists."""
    from mpfc.sim.simulate import simulate

    results: list[tuple[str, float, bool]] = []
    prob = pf.path_following
    nq, nr = prob.Qm.shape[0], prob.Rm.shape[0]

    def construct(name: str, build: Callable[[float], Any], key: str) -> None:
        for v in VALUES:
            try:
                build(v)
                caught = False
            except ConfigurationError as exc:
                caught = key in str(exc)
            results.append((name, v, caught))

    def vec(n: int, v: float) -> np.ndarray:
        a = np.ones(n)
        a[0] = v
        return a

    construct("Q", lambda v: dataclasses.replace(prob, Q=vec(nq, v)), "Q")
    construct("R", lambda v: dataclasses.replace(prob, R=vec(nr, v)), "R")
    construct("terminal_weight", lambda v: dataclasses.replace(prob, terminal_weight=vec(nq, v)), "terminal_weight")
    construct("u_ref", lambda v: dataclasses.replace(prob, u_ref=vec(prob.model.nu, v)), "u_ref")

    def waypoints(v: float) -> Any:
        from mpfc.paths.splines import waypoint_path

        return waypoint_path([[0.0, 0.0], [1.0, v], [2.0, 0.0]])
    construct("path.points", waypoints, "points")

    def timing(v: float) -> Any:
        from mpfc.problem.timing import FirstOrderTiming

        return FirstOrderTiming(lam=1e-3, c=0.6, v_min=0.0, v_max=v)
    construct("timing.v_max", timing, "v_max")
    construct("simulate.x0", lambda v: simulate(ctl, vec(x0.size, v), duration=prob.dt), "x0")
    ctl.reset()
    return results
