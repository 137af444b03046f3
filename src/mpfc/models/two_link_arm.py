"""A planar two-link arm whose end effector follows a Cartesian path (an output-space path)."""

from __future__ import annotations

import math

import casadi as ca

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.problem.model import Model

__all__ = ['two_link_arm']


def two_link_arm(
    *,
    l1: float = 1.0,
    l2: float = 0.8,
    q1_limits: tuple[float, float] = (-math.pi, math.pi),
    q2_limits: tuple[float, float] = (0.05, 2.8),
    rate_max: float = 1.5,
    accel_max: float = 4.0,
) -> Model:
    """Two revolute joints in a plane, driven by their joint accelerations.

    States ``(q1, q2, dq1, dq2)``: joint angles (rad; q2 relative to link 1) and rates
    (rad/s); inputs ``(ddq1, ddq2)``, the joint accelerations (rad/s^2), i.e. the arm
    under an inner computed-torque loop. The output is the end-effector position
    (forward kinematics)::

        h(q) = (l1 cos q1 + l2 cos(q1 + q2),  l1 sin q1 + l2 sin(q1 + q2))

    Parameters
    ----------
    l1, l2
        Link lengths (m).
    q1_limits, q2_limits
        Joint limits (rad), state bounds. The default q2 > 0 keeps the elbow on one side
        (away from the singular stretched pose q2 = 0).
    rate_max
        Bound of ``|dq_i|`` (rad/s).
    accel_max
        Bound of ``|ddq_i|`` (rad/s^2), input bound.
    """
    a = val.scalar("l1", l1, positive=True)
    b = val.scalar("l2", l2, positive=True)
    lims = []
    for nm, lim in (("q1_limits", q1_limits), ("q2_limits", q2_limits)):
        lo, hi = val.vector(nm, lim, 2)
        if not lo < hi:
            raise ConfigurationError(f"{nm}: expected lower < upper, got {list(lim)}")
        lims.append((float(lo), float(hi)))
    wm = val.scalar("rate_max", rate_max, positive=True)
    am = val.scalar("accel_max", accel_max, positive=True)
    return Model(
        dynamics=lambda x, u: ca.vertcat(x[2], x[3], u[0], u[1]),
        states=("q1", "q2", "dq1", "dq2"),
        inputs=("ddq1", "ddq2"),
        state_bounds=((lims[0][0], lims[1][0], -wm, -wm), (lims[0][1], lims[1][1], wm, wm)),
        input_bounds=((-am, -am), (am, am)),
        output=lambda x: ca.vertcat(a * ca.cos(x[0]) + b * ca.cos(x[0] + x[1]), a * ca.sin(x[0]) + b * ca.sin(x[0] + x[1])),
        name="two_link_arm",
        params={"l1": a, "l2": b, "q1_limits": lims[0], "q2_limits": lims[1], "rate_max": wm, "accel_max": am},
    )
