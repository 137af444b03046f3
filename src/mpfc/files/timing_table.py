"""The ``[timing]`` table of a problem file: the timing law theta' = g(theta, v) and the checks of A7.

::

    [timing]  kind = "first_order": lam, c, v_min, v_max    (theta' = -lam*theta + c - v)
              kind = "expression": expression (in theta, v, theta_start, theta_end), v_min, v_max
              kind = "integrator": v_min, v_max              (theta' = v)
              kind = "lap": v_min > 0, v_max                  (theta' = v, never stops: laps)
"""

from __future__ import annotations

import casadi as ca

from mpfc.files import expressions as expr
from mpfc.files.tables import _Table, _wrap
from mpfc.paths.path import Path
from mpfc.problem.timing import FirstOrderTiming, IntegratorTiming, LapTiming, TimingLaw

__all__ = ["timing", "check_timing"]


def timing(t: _Table, path: Path) -> TimingLaw:
    """The timing law of the ``[timing]`` table ``t``; an expression law sees ``path``'s theta_start and theta_end."""
    kind = t.string("kind", choices=("first_order", "expression", "integrator", "lap"))
    t.allow({"first_order": ("kind", "name", "lam", "c", "v_min", "v_max"),
             "expression": ("kind", "name", "expression", "v_min", "v_max"),
             "integrator": ("kind", "name", "v_min", "v_max"),
             "lap": ("kind", "name", "v_min", "v_max")}[kind])
    name = t.string("name", kind)
    lo, hi = t.number("v_min"), t.number("v_max")
    if kind == "first_order":
        lam, c = t.number("lam"), t.number("c")
        return _wrap("timing", lambda: FirstOrderTiming(lam=lam, c=c, v_min=lo, v_max=hi, name=name))
    if kind == "integrator":
        return _wrap("timing", lambda: IntegratorTiming(v_min=lo, v_max=hi, name=name))
    if kind == "lap":
        return _wrap("timing", lambda: LapTiming(v_min=lo, v_max=hi, name=name))
    th, v = ca.SX.sym("theta"), ca.SX.sym("v")
    env = {**t.consts, "theta_start": ca.SX(path.theta_start), "theta_end": ca.SX(path.theta_end), "theta": th, "v": v}
    g = expr.parse(t.raw("expression"), env, name="timing.expression")
    fn = ca.Function("g", [th, v], [g])
    return _wrap("timing", lambda: TimingLaw(lambda a, b: fn(a, b), lo, hi, name=name))


def check_timing(law: TimingLaw, path: Path) -> None:
    """A7 (forward motion before the end) and stopping at the end, reported under ``timing``."""
    _wrap("timing", lambda: law.check_forward(path.theta_start, path.theta_end))
    _wrap("timing", lambda: law.check_stop(path.theta_end))
