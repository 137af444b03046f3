"""Task-space paths for robot arms: 3-D curves, placed on tilted planes, with the tool's orientation along them.

A robot arm's output (:func:`mpfc.models.from_urdf`) is the tool's position, optionally followed by
the nine entries of its rotation matrix (column by column: the tool's x, y and z axes) and by
posture rows ``q - posture``. A path for it has the same layout:

- :func:`on_plane` places a planar path (any 2-D :class:`~mpfc.Path`: segments, waypoints,
  expressions) on a plane in space (a tilted board, a workpiece's face);
- :func:`tool_path` appends the tool's prescribed orientation, fixed or from the path's frame
  (the tool's z axis given, e.g. normal to the board, and its x axis either given or along the
  path's tangent), and zeros for the posture rows.

3-D lines, arcs (:class:`~mpfc.paths.segments.SpatialArc`) and splines through 3-D waypoints
(:func:`~mpfc.paths.splines.waypoint_path`) are paths of :mod:`mpfc.paths.segments` and
:mod:`mpfc.paths.splines`. The projection (8a) of such a path works on its position: give the
problem ``projection_indices=(0, 1, 2)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path
from mpfc.paths.segments import unit

__all__ = ["on_plane", "tool_path", "plane_axes", "rotation_error"]


def plane_axes(normal: Any, x_axis: Any) -> np.ndarray:
    """The orthonormal frame ``[e1, e2, n]`` (columns) of a plane: ``e1`` along ``x_axis`` in the plane."""
    n = unit("normal", normal)
    x = unit("x_axis", x_axis)
    e1 = x - (x @ n) * n
    if np.linalg.norm(e1) <= 1e-9:
        raise ConfigurationError(f"x_axis: expected a direction not parallel to normal {n.tolist()}, got {x.tolist()}")
    e1 = e1 / np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(n, e1), n])


def on_plane(path: Path, *, origin: Sequence[float], normal: Sequence[float], x_axis: Sequence[float],
             name: str | None = None) -> Path:
    """The planar ``path`` (its first two components) placed on a plane in 3-D.

    The point ``(a, b)`` of the path goes to ``origin + a e1 + b e2``, where ``e1`` is ``x_axis``
    made orthogonal to ``normal`` and ``e2 = normal x e1`` (a right-handed frame: the path turns
    counter-clockwise seen from the side ``normal`` points to). Lengths and theta are kept.
    """
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")
    if path.dim != 2:
        raise ConfigurationError(f"path: expected a planar (2-D) path, got {path.dim} components")
    o = val.vector("origin", origin, 3)
    axes = plane_axes(normal, x_axis)
    e1, e2 = ca.DM(axes[:, 0]), ca.DM(axes[:, 1])

    def r(theta: Any) -> Any:
        p = path.r(theta)
        return ca.DM(o) + e1 * p[0] + e2 * p[1]

    return Path(r, path.theta_start, path.theta_end, name=name or path.name)


def tool_path(
    path: Path,
    *,
    z_axis: Sequence[float] | None = None,
    x_axis: Sequence[float] | None = None,
    posture_rows: int = 0,
    name: str | None = None,
) -> Path:
    """A 3-D path of the tool's position with the tool's orientation along it and the posture rows' zeros.

    Parameters
    ----------
    path
        The position path (3 components).
    z_axis
        The tool's z axis (the approach direction), constant: e.g. minus a board's normal, the tool
        pointing into it. ``None``: no orientation rows (a model without ``orientation``).
    x_axis
        The tool's x axis, constant (a fixed orientation), made orthogonal to ``z_axis``; ``None``:
        along the path's tangent (made orthogonal to ``z_axis``), the path's own frame. The
        tangent must not be parallel to ``z_axis`` anywhere.
    posture_rows
        Zeros appended for the model's posture rows ``q - posture`` (its number of joints, when
        the model has a posture).
    name
        Label (default: the path's).

    The rotation rows are ``vec(R)`` with ``R = [x, y, z]``, ``y = z x x``: the layout of
    :func:`mpfc.models.from_urdf` with ``orientation="rotation"``.
    """
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")
    if path.dim != 3:
        raise ConfigurationError(f"path: expected a 3-D position path, got {path.dim} components")
    rows = val.integer("posture_rows", posture_rows, minimum=0)
    if z_axis is None and x_axis is not None:
        raise ConfigurationError("x_axis: expected None without z_axis (an orientation needs the tool's z axis)")
    z = None if z_axis is None else unit("z_axis", z_axis)
    fixed = None if z is None or x_axis is None else plane_axes(z, x_axis)
    if z is not None and fixed is None:
        _check_tangent(path, z)

    def r(theta: Any) -> Any:
        parts = [path.r(theta)]
        if fixed is not None:
            parts.append(ca.DM(np.r_[fixed[:, 0], fixed[:, 1], fixed[:, 2]]))
        elif z is not None:
            t = path.dr(theta)
            zz = ca.DM(z)
            x = t - ca.dot(t, zz) * zz
            x = x / ca.norm_2(x)
            parts += [x, ca.cross(zz, x), zz]
        if rows:
            parts.append(ca.DM.zeros(rows))
        return ca.vertcat(*parts)

    return Path(r, path.theta_start, path.theta_end, name=name or path.name)


def _check_tangent(path: Path, z: np.ndarray) -> None:
    th = path.samples(2001)
    t = path.tangent(th)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    along = np.abs(t @ z)
    i = int(np.argmax(along))
    if along[i] > 1 - 1e-6:
        raise ConfigurationError(f"x_axis: the path's tangent is parallel to z_axis {z.tolist()} at theta = {th[i]:.6g}; "
                                 "give a fixed x_axis")


def rotation_error(rows: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The angle (rad) between the rotations of rows ``(..., 9)`` of ``vec(R)`` and of ``vec(R_d)`` (the log map's norm).

    The rows need not be exactly orthonormal (a path's rows are, a prediction's may drift by
    rounding); the angle comes from ``trace(R_d^T R) = 1 + 2 cos(angle)``, clipped to [-1, 1].
    """
    a = np.asarray(rows, dtype=float).reshape(-1, 9)
    b = np.asarray(target, dtype=float).reshape(-1, 9)
    cos = (np.sum(a * b, axis=1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))
