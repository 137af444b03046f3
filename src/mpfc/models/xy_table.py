"""An X-Y machine table: two decoupled axes, each a triple integrator driven by its jerk."""

from __future__ import annotations

import casadi as ca

from mpfc import _validate as val
from mpfc.problem.model import Model

__all__ = ['xy_table']


def xy_table(*, v_max: float = 0.1, a_max: float = 1.0, j_max: float = 20.0) -> Model:
    """Two axes of a machine table (a CNC cross table) with velocity, acceleration and jerk limits.

    States ``(px, vx, ax, py, vy, ay)``: position, velocity and acceleration of each axis;
    inputs ``(jx, jy)``, the jerks. Any length unit works (m, m/s, m/s^2, m/s^3; the
    example ``examples/xy_table.toml`` uses cm)::

        px' = vx,  vx' = ax,  ax' = jx     (and the same for y)

    The output is the tool position h(x) = (px, py): a contour r(theta) in the plane is
    compared with it (an output-space path).

    Parameters
    ----------
    v_max, a_max
        Bounds of ``|v|`` and ``|a|`` of each axis (state bounds).
    j_max
        Bound of ``|j|`` of each axis (input bound).
    """
    vm = val.scalar("v_max", v_max, positive=True)
    am = val.scalar("a_max", a_max, positive=True)
    jm = val.scalar("j_max", j_max, positive=True)
    inf = float("inf")
    return Model(
        dynamics=lambda x, u: ca.vertcat(x[1], x[2], u[0], x[4], x[5], u[1]),
        states=("px", "vx", "ax", "py", "vy", "ay"),
        inputs=("jx", "jy"),
        state_bounds=((-inf, -vm, -am, -inf, -vm, -am), (inf, vm, am, inf, vm, am)),
        input_bounds=((-jm, -jm), (jm, jm)),
        output=lambda x: ca.vertcat(x[0], x[3]),
        name="xy_table",
        params={"v_max": vm, "a_max": am, "j_max": jm},
    )
