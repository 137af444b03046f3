"""Decoupled double integrators: a point mass per axis driven by its acceleration."""

from __future__ import annotations

import casadi as ca

from mpfc import _validate as val
from mpfc.problem.model import Model

__all__ = ['double_integrator']


def double_integrator(*, axes: int = 2, v_max: float | None = None, a_max: float = 1.0) -> Model:
    """``axes`` decoupled double integrators p' = v, v' = a (an X-Y table with acceleration inputs).

    States ``(p1, ..., pk, v1, ..., vk)`` (positions in m, velocities in m/s), inputs
    ``(a1, ..., ak)`` (m/s^2). The output is the position h(x) = (p1, ..., pk), so a path
    r(theta) lives in the k-dimensional position space (an output-space path). At rest
    (v = 0, a = 0) every position is an equilibrium and the linearization is controllable,
    which makes it the library's example of a system whose path end admits designed
    terminal ingredients (:func:`mpfc.design_terminal`).

    Parameters
    ----------
    axes
        Number of axes k (>= 1).
    v_max
        Bound of ``|v|`` of each axis (state bound, m/s), or ``None`` for none.
    a_max
        Bound of ``|a|`` of each axis (input bound, m/s^2).
    """
    k = val.integer("axes", axes)
    am = val.scalar("a_max", a_max, positive=True)
    vm = float("inf") if v_max is None else val.scalar("v_max", v_max, positive=True)
    inf = float("inf")
    return Model(
        dynamics=lambda x, u: ca.vertcat(x[k:], u),
        states=tuple(f"p{i + 1}" for i in range(k)) + tuple(f"v{i + 1}" for i in range(k)),
        inputs=tuple(f"a{i + 1}" for i in range(k)),
        state_bounds=((-inf,) * k + (-vm,) * k, (inf,) * k + (vm,) * k),
        input_bounds=((-am,) * k, (am,) * k),
        output=lambda x: x[:k],
        name="double_integrator" if k != 2 else "xy_double_integrator",
        params={"axes": k, "v_max": None if v_max is None else vm, "a_max": am},
    )
