"""A kinematic car (single-track "bicycle" model) with steering-angle and steering-rate limits."""

from __future__ import annotations

import math

import casadi as ca

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.problem.model import Model

__all__ = ['bicycle']


def bicycle(
    *,
    wheelbase: float = 2.5,
    speed_min: float = 0.0,
    speed_max: float = 2.0,
    steer_max: float = 0.6,
    steer_rate_max: float = 0.5,
) -> Model:
    """The kinematic bicycle model of a car, referred to the rear axle.

    States ``(px, py, psi, delta)``: position (m), heading (rad) and steering angle (rad);
    inputs ``(speed, steer_rate)``::

        px'    = speed cos(psi)
        py'    = speed sin(psi)
        psi'   = speed tan(delta) / wheelbase
        delta' = steer_rate

    The output is the pose h(x) = (px, py, psi), so a path r(theta) = (x, y, heading)
    (e.g. :func:`mpfc.paths.splines.with_heading` of a waypoint path) is compared with it and
    the steering angle stays free.

    Parameters
    ----------
    wheelbase
        Distance between the axles (m).
    speed_min, speed_max
        Bounds of the speed input (m/s); ``speed_min = 0`` drives forward only.
    steer_max
        Bound of ``|delta|`` (rad), a state bound; must be below pi/2.
    steer_rate_max
        Bound of ``|steer_rate|`` (rad/s).
    """
    lw = val.scalar("wheelbase", wheelbase, positive=True)
    vlo = val.scalar("speed_min", speed_min)
    vhi = val.scalar("speed_max", speed_max, positive=True)
    if vlo > vhi:
        raise ConfigurationError(f"speed_min, speed_max: lower bound above upper bound: {vlo} > {vhi}")
    dmax = val.scalar("steer_max", steer_max, positive=True)
    if dmax >= math.pi / 2:
        raise ConfigurationError(f"steer_max: expected a steering limit below pi/2, got {dmax}")
    rmax = val.scalar("steer_rate_max", steer_rate_max, positive=True)
    inf = math.inf
    return Model(
        dynamics=lambda x, u: ca.vertcat(
            u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[0] * ca.tan(x[3]) / lw, u[1]
        ),
        states=("px", "py", "psi", "delta"),
        inputs=("speed", "steer_rate"),
        state_bounds=((-inf, -inf, -inf, -dmax), (inf, inf, inf, dmax)),
        input_bounds=((vlo, -rmax), (vhi, rmax)),
        output=lambda x: ca.vertcat(x[0], x[1], x[2]),
        name="bicycle",
        params={"wheelbase": lw, "speed_min": vlo, "speed_max": vhi, "steer_max": dmax, "steer_rate_max": rmax},
    )
