"""The paper's robot benchmark, exactly as in ``benchmarks/robot_paper.md``.

Unicycle (paper eq. 12), path r(theta) on [-6, 0], timing law theta' = -1e-3 theta + 0.6 - v,
Q = diag(1e5, 1e5, 1e5, 10), R = diag(0.1, 0.01, 1e3), dt = 0.1 s, N = 20, RK4 with 2 steps,
x0 = (-3, 0.3, 0), 150 steps; tracking of r(theta_ref(t)), theta_ref(t) = min(-6 + 0.5 t, 0).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from mpfc.models import unicycle
from mpfc.paths.path import Path
from mpfc.problem.problems import LinearSchedule, PathFollowingProblem, TrackingProblem
from mpfc.problem.timing import FirstOrderTiming

__all__ = ["robot_path", "robot_problem", "robot_tracking_problem", "ROBOT_X0", "ROBOT_DURATION"]

ROBOT_X0 = np.array([-3.0, 0.3, 0.0])
"""Initial state of the benchmark (0.3 off the path's start)."""
ROBOT_DURATION = 15.0
"""Simulated time of the benchmark (150 steps of 0.1 s)."""


def _position(theta: ca.SX) -> ca.SX:
    return ca.vertcat(theta / 2, 0.3 * ca.sin(2 * math.pi * ((theta + 6) / 6) ** 2))


def robot_path() -> Path:
    """r(theta) = (theta/2, 0.3 sin(2 pi ((theta+6)/6)^2), heading) on [-6, 0]."""

    def r(theta: ca.SX) -> ca.SX:
        pos = _position(theta)
        d = ca.jacobian(pos, theta)
        return ca.vertcat(pos, ca.atan2(d[1], d[0]))

    return Path(r, -6.0, 0.0, name="robot_paper")


def robot_problem(*, horizon: int = 20, dt: float = 0.1) -> PathFollowingProblem:
    """The MPFC problem of the benchmark."""
    return PathFollowingProblem(
        model=unicycle(),
        path=robot_path(),
        timing=FirstOrderTiming(lam=1e-3, c=0.6, v_min=0.0, v_max=0.6),
        Q=[1e5, 1e5, 1e5, 10.0],
        R=[0.1, 0.01, 1e3],
        horizon=horizon,
        dt=dt,
        substeps=2,
        projection_indices=(0, 1),
    )


def robot_tracking_problem(*, horizon: int = 20, dt: float = 0.1) -> TrackingProblem:
    """The trajectory-tracking baseline of the benchmark (theta_ref(t) = min(-6 + 0.5 t, 0))."""
    return TrackingProblem(
        model=unicycle(),
        path=robot_path(),
        schedule=LinearSchedule(speed=0.5),
        Q=[1e5, 1e5, 1e5],
        R=[0.1, 0.01],
        horizon=horizon,
        dt=dt,
        substeps=2,
        projection_indices=(0, 1),
    )
