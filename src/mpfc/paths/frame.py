"""Errors in the path's frame: the signed lateral (contour) and the lag component.

For a planar path (or the position part of a pose path: the first two projection
components), the path error ``e = p - r(theta)`` at a point ``p`` splits along the unit
tangent ``t(theta) = r'(theta) / |r'(theta)|`` and the left normal ``n = (-t_2, t_1)``::

    e_lag = t(theta) . (p - r(theta))     positive: the point is ahead of r(theta)
    e_lat = n(theta) . (p - r(theta))     positive: left of the direction of travel

At the projection theta of eq. (8a) (the closest point, inside the interval), ``e_lag = 0``
and ``|e_lat|`` is the distance from the path; at any other theta (the contouring model's
free theta, a prediction's theta) both are non-zero. The same formulas serve CasADi symbols
(the OCP's corridor and contouring terms) and NumPy arrays (the recorded results).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path

__all__ = ["frame_components", "frame_errors", "frame_expressions", "normal_offset"]


def frame_components(path: Path, indices: Sequence[int] | None = None) -> tuple[int, int]:
    """The two path components spanning the plane of the frame errors.

    The first two of ``indices`` (the projection components; default all of the path's).
    Raises :class:`~mpfc.ConfigurationError` when there are fewer than two.
    """
    idx = tuple(range(path.dim)) if indices is None else tuple(int(i) for i in indices)
    if len(idx) < 2 or any(i < 0 or i >= path.dim for i in idx[:2]):
        raise ConfigurationError(
            f"projection_indices: lateral and lag errors need two planar path components, got {list(idx)} "
            f"for a path of dimension {path.dim}"
        )
    return idx[0], idx[1]


def frame_expressions(path: Path, point: Any, theta: Any, indices: Sequence[int] | None = None) -> tuple[Any, Any]:
    """``(e_lat, e_lag)`` of ``point`` (two planar coordinates) at ``theta`` as CasADi expressions.

    Parameters
    ----------
    path
        The path r(theta).
    point
        The two coordinates (components :func:`frame_components`) of the output, a CasADi column.
    theta
        The path parameter, a CasADi scalar.
    indices
        The projection components (default: all of the path's).
    """
    i, j = frame_components(path, indices)
    r = path.r(theta)
    d = path.dr(theta)
    speed = ca.sqrt(d[i] ** 2 + d[j] ** 2)
    tx, ty = d[i] / speed, d[j] / speed
    ex, ey = point[0] - r[i], point[1] - r[j]
    return -ty * ex + tx * ey, tx * ex + ty * ey


def frame_errors(
    path: Path, points: Any, theta: Any, indices: Sequence[int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Signed lateral and lag errors of ``points`` at ``theta`` (NumPy).

    Parameters
    ----------
    path
        The path r(theta).
    points
        ``(K, 2)`` planar coordinates (the path components :func:`frame_components`), or ``(2,)``.
    theta
        ``(K,)`` path parameters (one per point), or a scalar.
    indices
        The projection components (default: all of the path's).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``e_lat`` (positive left of the direction of travel) and ``e_lag`` (positive ahead), ``(K,)``.
    """
    i, j = frame_components(path, indices)
    p = np.atleast_2d(np.asarray(points, dtype=float))
    th = np.atleast_1d(np.asarray(theta, dtype=float)).ravel()
    if p.shape != (th.size, 2):
        raise ConfigurationError(
            f"points: expected {th.size} planar points (one per theta), shape ({th.size}, 2), got {p.shape}"
        )
    if th.size == 0:
        return np.zeros(0), np.zeros(0)
    r = path(th).reshape(th.size, path.dim)
    d = path.tangent(th).reshape(th.size, path.dim)
    t = d[:, [i, j]] / np.linalg.norm(d[:, [i, j]], axis=1)[:, None]
    e = p - r[:, [i, j]]
    lag = np.sum(t * e, axis=1)
    lat = -t[:, 1] * e[:, 0] + t[:, 0] * e[:, 1]
    return lat, lag


def normal_offset(path: Path, theta: Any, offset: Any, indices: Sequence[int] | None = None) -> np.ndarray:
    """Points ``r(theta) + offset * n(theta)`` (planar, ``(K, 2)``): the corridor's edges for plots.

    ``offset`` is positive to the left of the direction of travel (a scalar or one per theta).
    """
    i, j = frame_components(path, indices)
    th = np.atleast_1d(np.asarray(theta, dtype=float)).ravel()
    off = np.broadcast_to(np.asarray(offset, dtype=float), th.shape)
    r = path(th).reshape(th.size, path.dim)[:, [i, j]]
    d = path.tangent(th).reshape(th.size, path.dim)[:, [i, j]]
    t = d / np.linalg.norm(d, axis=1)[:, None]
    n = np.column_stack([-t[:, 1], t[:, 0]])
    return r + off[:, None] * n
