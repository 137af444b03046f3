"""The paper's mobile robot (eq. 12): a unicycle with speed and yaw-rate inputs."""

from __future__ import annotations

import math

import casadi as ca

from mpfc import _validate as val
from mpfc.problem.model import Model

__all__ = ['unicycle']


def unicycle(*, speed_max: float = 12.5, yaw_rate_max: float = math.pi / 4) -> Model:
    """The unicycle x1' = u1 cos x3, x2' = u1 sin x3, x3' = u2.

    Parameters
    ----------
    speed_max
        Upper bound of the speed u1 (m/s); the lower bound is 0 (forward only).
    yaw_rate_max
        Bound of ``|u2|`` (rad/s).
    """
    vmax = val.scalar("speed_max", speed_max, positive=True)
    wmax = val.scalar("yaw_rate_max", yaw_rate_max, positive=True)
    return Model(
        dynamics=lambda x, u: ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1]),
        states=("x1", "x2", "x3"),
        inputs=("u1", "u2"),
        input_bounds=((0.0, -wmax), (vmax, wmax)),
        name="unicycle",
        params={"speed_max": vmax, "yaw_rate_max": wmax},
    )
