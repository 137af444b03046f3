"""theta(t_k) by the constrained projection of paper eq. (8a).

``theta(t_k) = argmin_{theta >= theta(t_{k-1})} || y(t_k) - r(theta) ||`` where y is the
measured output restricted to the coordinates the path is compared in. The minimum is found
globally on a grid (so paths that come close to themselves are handled) and then refined
locally by a safeguarded Newton iteration inside the grid cell.

A closed path (its start and end points coincide in the projection coordinates) has a seam
where a lap ends and the next begins. A point near the seam is as close to the path's start as
to its end, and the last stretch before the seam is where a lap finishes. While theta is still on the lap's
first stretch (the first projection of a loop, no previous theta, included), a projection that
lands on the last stretch keeps the lower limit instead (theta_start for the first one): a
start near the seam follows the whole lap rather than its last few percent, and a loop that
started just behind the seam is not sent to the end by its next measurement
(:data:`SEAM_WINDOW`).

A path that passes over itself (several laps of a track, or a run-up, a lap and an overrun)
has points where a later stretch is as close as the current one. With ``reach`` (the
controller's default on such a path, :func:`passes_over_itself`: what the timing law allows in
one step, :func:`projection_reach`) a
projection after ``theta_prev`` searches only ``[theta_prev, theta_prev + reach]``, and with
``lap`` the first projection only the first lap: theta continues along the stretch it is on and
never jumps ahead to a later one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path

__all__ = ["Projector", "LocalSearch", "LOCAL_MAX", "SEAM_WINDOW", "CLOSED_TOLERANCE", "REACH_MARGIN", "OVERLAP_RATIO",
           "projection_reach", "passes_over_itself"]

_NEWTON_STEPS = 8
GRID_MIN = 2001
"""Smallest automatic grid of the global search."""
GRID_MAX = 200_001
"""Largest automatic grid of the global search."""
LOCAL_MAX = 128
"""Grid points :meth:`Projector.local_function` takes (a larger :class:`LocalSearch` is not compiled)."""
SEAM_WINDOW = 0.05
"""The first and the last stretch of a closed path, as fractions of its length (in the projection
coordinates): from the first, a projection does not jump onto the last."""
CLOSED_TOLERANCE = 1e-6
"""A path is closed when its end is within this fraction of its extent from its start (in the
projection coordinates)."""
_FAR = 1e150  # the coordinate of a padding point of the compiled local search (never the closest)
REACH_MARGIN = 2.0
""":func:`projection_reach` is this multiple of the largest advance of theta in one step (the
plant may run ahead of the prediction by as much again)."""


OVERLAP_RATIO = 10.0
"""A path passes over (or close by) itself where two of its points are this many times farther
apart along the path than in space (a closed path's seam, the two sides of a long hairpin, a
track driven twice)."""


def passes_over_itself(path: Path, indices: Sequence[int], samples: int = 1001) -> bool:
    """Whether ``path`` (in the coordinates ``indices``) passes over or close by itself: two of
    ``samples`` points farther apart along it than :data:`OVERLAP_RATIO` times their distance,
    beyond the first two spacings."""
    th = path.samples(samples)
    pts = path(th)[:, list(indices)]
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(step)]
    far = 4.0 * float(step.max(initial=0.0))
    for i in range(0, th.size, 256):  # blocks of rows: at most 256 x samples distances at once
        d = np.linalg.norm(pts[i:i + 256, None, :] - pts[None, :, :], axis=2)
        sep = np.abs(arc[i:i + 256, None] - arc[None, :])
        if np.any((sep > far) & (sep > OVERLAP_RATIO * d)):
            return True
    return False


def projection_reach(timing: Any, theta_start: float, theta_end: float, dt: float) -> float:
    """How far theta may advance between two projections: :data:`REACH_MARGIN` times the largest
    theta' = g(theta, v) over the path and V (``timing.max_rate``) times ``dt`` (s)."""
    return REACH_MARGIN * timing.max_rate(theta_start, theta_end) * float(dt)


def _auto_grid(path: Path, idx: tuple[int, ...]) -> int:
    """Grid size with spacing <= a tenth of the smallest radius of curvature (sampled)."""
    th = path.samples(GRID_MIN)
    d1 = path.tangent(th)[:, idx]
    d2 = path.second_derivative(th)[:, idx]
    speed = np.linalg.norm(d1, axis=1)
    cross = np.sqrt(np.maximum(speed**2 * np.sum(d2 * d2, axis=1) - np.sum(d1 * d2, axis=1) ** 2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(speed > 0, cross / speed**3, 0.0)
    length = float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(th)))
    kmax = float(np.nanmax(kappa)) if np.isfinite(kappa).any() else 0.0
    if not (length > 0 and kmax > 0):
        return GRID_MIN
    spacing = 0.1 / kmax
    return int(min(max(np.ceil(length / spacing) + 1, GRID_MIN), GRID_MAX))


def _seam(theta: np.ndarray, points: np.ndarray) -> tuple[bool, float, float]:
    """Whether the grid's path is closed, the theta at which the first :data:`SEAM_WINDOW` of its
    length ends and that at which the last begins (``-inf`` and ``inf`` on an open path)."""
    extent = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    gap = float(np.linalg.norm(points[-1] - points[0]))
    if not (extent > 0 and gap <= CLOSED_TOLERANCE * extent):
        return False, -math.inf, math.inf
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    head, tail = np.interp([SEAM_WINDOW * arc[-1], (1.0 - SEAM_WINDOW) * arc[-1]], arc, theta)
    return True, float(head), float(tail)


class Projector:
    """Closest-point search on a path, optionally restricted to some of its coordinates.

    Parameters
    ----------
    path
        The path r(theta).
    indices
        The components of r (and of the point) the distance is measured in; default all.
    grid
        Number of grid points of the global search (at least 3), or ``None`` to choose it
        from the path: at least :data:`GRID_MIN`, and fine enough that neighbouring grid
        points are at most a tenth of the smallest radius of curvature apart (in the
        projection coordinates), capped at :data:`GRID_MAX`. Long winding paths (a spline
        through 1,000+ waypoints) need that; a fixed coarse grid may pick a neighbouring bend.
    reach
        The farthest a projection after ``theta_min`` goes: it searches ``[theta_min,
        theta_min + reach]`` (at least two grid cells; ``None``: to the path's end).
    lap
        The theta length of one lap of a path of several laps (:func:`mpfc.laps`): the first
        projection (no ``theta_min``) searches the first lap only (``None``: the whole path).

    Attributes
    ----------
    closed
        Whether the path is closed in the projection coordinates (its end within
        :data:`CLOSED_TOLERANCE` of its extent from its start). On a closed path a projection
        whose lower limit is on the first :data:`SEAM_WINDOW` of the length (``theta_min =
        None`` included) and whose closest theta is on the last returns the lower limit
        (:meth:`keep_lap`): a point near the seam starts, and continues, the lap.
    """

    def __init__(self, path: Path, *, indices: Sequence[int] | None = None, grid: int | None = None,
                 reach: float | None = None, lap: float | None = None) -> None:
        self.path = path
        if indices is None:
            idx = tuple(range(path.dim))
        else:
            idx = tuple(int(i) for i in indices)
            if not idx or any(i < 0 or i >= path.dim for i in idx) or len(set(idx)) != len(idx):
                raise ConfigurationError(
                    f"indices: expected distinct path components in 0..{path.dim - 1}, got {list(indices)}"
                )
        self.indices = idx
        n = _auto_grid(path, idx) if grid is None else val.integer("grid", grid, minimum=3)
        self.grid = n
        self._theta = path.samples(n)
        self._points = path(self._theta)[:, idx]
        self.closed, self._lap_head, self._lap_tail = _seam(self._theta, self._points)
        cell = float(np.max(np.diff(self._theta)))
        self.reach = None if reach is None else max(val.scalar("reach", reach, positive=True), 2.0 * cell)
        self.lap = None if lap is None else max(val.scalar("lap", lap, positive=True), 2.0 * cell)
        th = ca.SX.sym("theta")
        p = ca.SX.sym("p", len(idx))
        r = path.r(th)[list(idx)]
        d2 = ca.sumsqr(r - p)
        g = ca.jacobian(d2, th)
        h = ca.jacobian(g, th)
        self._newton = ca.Function("proj_newton", [th, p], [d2, g, h])
        # projected Newton on [lo, hi], unrolled: one Python-to-CasADi call per projection
        t0, lo, hi = ca.SX.sym("t0"), ca.SX.sym("lo"), ca.SX.sym("hi")
        t = t0
        for _ in range(_NEWTON_STEPS):
            _, gk, hk = self._newton(t, p)
            step = ca.if_else(hk > 0, -gk / ca.fmax(hk, 1e-300), -ca.sign(gk) * (hi - lo) / 4)
            t = ca.fmin(ca.fmax(t + step, lo), hi)
        # outputs: the refined theta, its squared distance and that of the point theta_min
        tmin = ca.SX.sym("theta_min")
        self._solve = ca.Function("proj_solve", [t0, lo, hi, p, tmin], [t, self._newton(t, p)[0], self._newton(tmin, p)[0]])

    @property
    def dim(self) -> int:
        """Number of coordinates the distance is measured in."""
        return len(self.indices)

    def project(self, point: Sequence[float] | np.ndarray, theta_min: float | None = None) -> float:
        """Return the theta >= ``theta_min`` whose path point is closest to ``point``.

        ``point`` has :attr:`dim` entries (the path coordinates in :attr:`indices`).
        ``theta_min`` defaults to the path's start (unconstrained search). On a
        :attr:`closed` path the answer is :meth:`keep_lap`'s.
        """
        theta = self._closest(point, theta_min)[0]
        return self.keep_lap(theta, self._lower(theta_min))

    def keep_lap(self, theta: float, lower: float) -> float:
        """``lower`` instead of the closest ``theta`` when a :attr:`closed` path's lap would jump
        across its seam: ``lower`` on the first :data:`SEAM_WINDOW` of the path's length and
        ``theta`` on the last (the point is behind the lap's start, near the seam); else
        ``theta``."""
        return lower if lower <= self._lap_head and theta > self._lap_tail else theta

    def _closest(self, point: Sequence[float] | np.ndarray, theta_min: float | None) -> tuple[float, float]:
        p = np.asarray(point, dtype=float).ravel()
        if p.size != self.dim or not np.isfinite(p).all():
            raise ConfigurationError(
                f"point: expected {self.dim} finite numbers (path coordinates {list(self.indices)}), got {point!r}"
            )
        lo, hi = self._lower(theta_min), self._upper(theta_min)
        start = int(np.searchsorted(self._theta, lo, side="left"))
        stop = int(np.searchsorted(self._theta, hi, side="right"))
        d = np.sum((self._points[start:stop] - p) ** 2, axis=1)
        cand = start + int(np.argmin(d)) if d.size else len(self._theta) - 1
        t0, left, right = self._cell(cand, lo)
        t, d2, d2_lo = (float(v) for v in self._solve(t0, left, min(right, max(hi, left)), p, lo))
        # with a lower limit, the (off-grid) constraint point itself may be closer than the
        # cell's minimum
        if theta_min is not None and d2_lo <= d2:
            return lo, d2_lo
        return t, d2

    def _lower(self, theta_min: float | None) -> float:
        """The search's lower limit: ``theta_min`` clipped to the path, or its start."""
        a, b = self.path.theta_start, self.path.theta_end
        return a if theta_min is None else min(max(float(theta_min), a), b)

    def _upper(self, theta_min: float | None) -> float:
        """The search's upper limit: ``theta_min + reach`` (the first lap's end without
        ``theta_min``), at most the path's end."""
        b = self.path.theta_end
        if theta_min is None:
            return b if self.lap is None else min(self.path.theta_start + self.lap, b)
        return b if self.reach is None else min(self._lower(theta_min) + self.reach, b)

    def _cell(self, cand: int, lo: float) -> tuple[float, float, float]:
        """Grid point ``cand``'s theta and the ends of the cell the Newton refinement searches
        around it, each at least ``lo``."""
        th = self._theta
        left = max(lo, th[cand - 1]) if cand > 0 else lo
        right = th[cand + 1] if cand + 1 < len(th) else self.path.theta_end
        return float(th[cand]), float(max(left, lo)), float(max(right, lo))

    def closest_function(self) -> ca.Function:
        """:meth:`project` as one CasADi Function ``(point, theta_min, has_min) -> theta``.

        The same computation — the grid search over the grid points at or after
        ``theta_min`` (the first smallest squared distance, as ``numpy.argmin``), the Newton
        refinement in that cell, the constraint point when it is closer — written with the
        grid as constants, so that it can be generated as C and called with no Python in
        between. ``has_min = 0`` is the unconstrained search (``theta_min`` ignored); on a closed
        path, :meth:`keep_lap`.
        """
        th = self._theta
        pts = self._points
        n = th.size
        a, b = self.path.theta_start, self.path.theta_end
        p = ca.MX.sym("point", self.dim)
        tmin, has = ca.MX.sym("theta_min"), ca.MX.sym("has_min")
        lo = ca.if_else(has, ca.fmin(ca.fmax(tmin, a), b), a)
        first = b if self.lap is None else min(a + self.lap, b)
        hi = ca.if_else(has, b if self.reach is None else ca.fmin(lo + self.reach, b), first)
        d = ca.MX(ca.DM.zeros(n))
        for j in range(self.dim):
            e = ca.DM(pts[:, j]) - p[j]
            d = d + e * e
        grid = ca.DM(th)
        # grid points before theta_min are out of the search (lo <= b = th[-1]: one is always in)
        d = d + 1e300 * ((grid < lo) + (grid > hi))
        best = ca.mmin(d)
        index = ca.DM(np.arange(n, dtype=float))
        cand = ca.mmin(index + n * (d > best))  # the first index of the smallest distance
        onehot = index == cand
        t0 = ca.dot(onehot, grid)
        left = ca.fmax(lo, ca.dot(onehot, ca.DM(np.r_[a, th[:-1]])))  # th[cand - 1], or lo at cand = 0
        right = ca.dot(onehot, ca.DM(np.r_[th[1:], b]))  # th[cand + 1], or b at the last point
        left = ca.fmax(left, lo)
        t, d2, d2_lo = self._solve(t0, left, ca.fmax(ca.fmin(ca.fmax(right, lo), hi), left), p, lo)
        theta = self._keep_lap_expr(ca.if_else(ca.logic_and(has, d2_lo <= d2), lo, t), lo)
        return ca.Function("mpfc_project", [p, tmin, has], [theta], ["point", "theta_min", "has_min"], ["theta"])

    def local_function(self, size: int = LOCAL_MAX) -> ca.Function:
        """:meth:`LocalSearch.cell` and the Newton refinement as one CasADi Function (the
        compiled controller's projection of a measurement near the prediction, one call).

        ``(point, center, radius, coords, cells, lo, has_min) -> (theta, inside)``: ``coords``
        and ``cells`` are what :meth:`LocalSearch.fill` writes for up to ``size`` grid points
        (the rest padded far away); ``inside`` is 1 when ``|point - center| <= radius``, and
        ``theta`` then :meth:`project`'s answer (the first smallest squared distance among the
        kept grid points, as :meth:`LocalSearch.cell`, refined in its cell, or ``lo`` with
        ``has_min`` when that constraint point is closer; :meth:`keep_lap` of it on a closed
        path); 0 (theta meaningless) otherwise.
        """
        n = val.integer("size", size, minimum=1)
        p, c = ca.SX.sym("point", self.dim), ca.SX.sym("center", self.dim)
        radius, lo, has = ca.SX.sym("radius"), ca.SX.sym("lo"), ca.SX.sym("has_min")
        coords, cells = ca.SX.sym("coords", self.dim * n), ca.SX.sym("cells", 3 * n)
        d = ca.SX.zeros(n)
        for j in range(self.dim):
            e = coords[j * n:(j + 1) * n] - p[j]
            d = d + e * e
        best = ca.mmin(d)
        index = ca.DM(np.arange(n, dtype=float))
        cand = ca.mmin(index + n * (d > best))  # the first index of the smallest distance
        onehot = index == cand
        t0, left, right = (ca.dot(onehot, cells[k * n:(k + 1) * n]) for k in range(3))
        t, d2, d2_lo = self._solve(t0, left, right, p, lo)
        theta = self._keep_lap_expr(ca.if_else(ca.logic_and(has, d2_lo <= d2), lo, t), lo)
        inside = ca.sumsqr(p - c) <= radius * radius
        return ca.Function("mpfc_local_project", [p, c, radius, coords, cells, lo, has], [theta, inside],
                           ["point", "center", "radius", "coords", "cells", "lo", "has_min"], ["theta", "inside"])

    def _keep_lap_expr(self, t: Any, lower: Any) -> Any:
        """:meth:`keep_lap` of CasADi scalars (``t`` itself on an open path)."""
        if not self.closed:
            return t
        return ca.if_else(ca.logic_and(lower <= self._lap_head, t > self._lap_tail), lower, t)

    def distance(self, point: Sequence[float] | np.ndarray) -> float:
        """Distance from ``point`` to the whole path curve (unconstrained projection)."""
        return float(np.sqrt(max(self._closest(point, None)[1], 0.0)))

    def distances(self, points: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """:meth:`distance` of each row of ``points`` (K, :attr:`dim`), the same numbers, (K,).

        The grid search of all rows at once (in blocks of about a million grid distances)
        and one call of the Newton refinement for all of them: the analysis of a whole closed
        loop in two CasADi calls instead of one per step.
        """
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim or not np.isfinite(pts).all():
            raise ConfigurationError(
                f"points: expected rows of {self.dim} finite numbers (path coordinates {list(self.indices)}), "
                f"got an array of shape {pts.shape}"
            )
        K = pts.shape[0]
        if K == 0:
            return np.zeros(0)
        th, grid = self._theta, self._points
        a, b = self.path.theta_start, self.path.theta_end
        cand = np.empty(K, dtype=int)
        block = max(1, 1_000_000 // th.size)
        for i in range(0, K, block):
            d = np.sum((grid[None, :, :] - pts[i:i + block, None, :]) ** 2, axis=2)  # as _closest, row by row
            cand[i:i + block] = np.argmin(d, axis=1)
        left = np.where(cand > 0, th[np.maximum(cand - 1, 0)], a)
        right = np.where(cand + 1 < th.size, th[np.minimum(cand + 1, th.size - 1)], b)
        # _closest's max(left, lo), max(right, lo) with lo = a (grid values are >= a)
        _, d2, _ = self._solve(th[cand][None, :], np.maximum(left, a)[None, :], np.maximum(right, a)[None, :], pts.T, a)
        return np.sqrt(np.maximum(np.asarray(d2, dtype=float).ravel(), 0.0))

    def local_search(self, center: Sequence[float] | np.ndarray, theta_min: float | None, radius: float) -> LocalSearch:
        """The grid search of :meth:`project` for every point within ``radius`` of ``center``,
        restricted to the grid points that can win it (see :class:`LocalSearch`)."""
        return LocalSearch(self, center, theta_min, radius)


class LocalSearch:
    """The grid points that can be the closest one to any point within ``radius`` of ``center``.

    A real-time controller knows, before the measurement, the output it predicts; the
    measurement lands near it. For a point ``y`` with ``|y - center| <= radius`` the triangle
    inequality gives ``dist_i(y) >= dist_i(center) - radius`` for every grid point i, and the
    grid point nearest ``center`` is within ``dist*(center) + radius`` of y; so no grid point
    with ``dist_i(center) > dist*(center) + 2 radius`` can be nearest y. Those are left out
    (with a margin of 1e-9 for rounding), and the search over the rest, in grid order with
    the same squared distances, picks the same first smallest grid point as the whole grid
    (:meth:`Projector.project`). Points farther than ``radius`` from ``center`` are not
    answered (:meth:`cell` returns ``None``): the caller searches the whole grid then.

    Parameters
    ----------
    projector
        The projector whose grid is searched.
    center
        The predicted point (path coordinates, :attr:`Projector.dim` entries).
    theta_min
        The constraint theta >= theta_min of the search (``None``: unconstrained).
    radius
        How far from ``center`` a point may be (same units as the path).
    """

    def __init__(self, projector: Projector, center: Sequence[float] | np.ndarray, theta_min: float | None,
                 radius: float) -> None:
        self.center = np.asarray(center, dtype=float).ravel()
        if self.center.size != projector.dim or not np.isfinite(self.center).all():
            raise ConfigurationError(f"center: expected {projector.dim} finite numbers, got {center!r}")
        self.radius = val.scalar("radius", radius, positive=True)
        self.projector = projector
        self.theta_min = theta_min
        self.lo = projector._lower(theta_min)
        hi = projector._upper(theta_min)
        start = int(np.searchsorted(projector._theta, self.lo, side="left"))  # the grid points project() searches
        stop = int(np.searchsorted(projector._theta, hi, side="right"))
        dist = np.sqrt(np.sum((projector._points[start:stop] - self.center) ** 2, axis=1))
        nearest = float(dist.min())
        keep = dist <= nearest + 2.0 * self.radius + 1e-9 * (1.0 + nearest + self.radius)
        self.index = start + np.flatnonzero(keep)  # ascending: the grid order
        # by coordinate, (dim, size) contiguous: the squared distances as a few whole-array operations
        self._coords = np.ascontiguousarray(projector._points[self.index].T)
        self._center = self.center.tolist()
        # each kept grid point's cell, as Projector._cell(i, lo) gives it (the work of the
        # feedback's projection that needs no measurement, done here once)
        # (3, size): theta, left end, right end (as one array: LocalSearch.fill copies it at once)
        th, i, n = projector._theta, self.index, projector._theta.size
        self._cell_ends = np.empty((3, i.size))
        self._cell_ends[0] = th[i]
        left = self._cell_ends[1]
        left[:] = th[np.maximum(i - 1, 0)]
        left[i == 0] = self.lo
        right = self._cell_ends[2]
        right[:] = th[np.minimum(i + 1, n - 1)]
        right[i + 1 >= n] = projector.path.theta_end
        np.maximum(self._cell_ends[1:], self.lo, out=self._cell_ends[1:])
        np.minimum(right, np.maximum(hi, left), out=right)
        self._cells: list[tuple[float, float, float]] | None = None  # as tuples, made by the first cell()

    @property
    def points(self) -> np.ndarray:
        """The grid points searched, (:attr:`size`, :attr:`Projector.dim`)."""
        return self._coords.T.copy()

    @property
    def size(self) -> int:
        """Number of grid points searched (of :attr:`Projector.grid`)."""
        return int(self.index.size)

    def fill(self, args: Sequence[np.ndarray]) -> bool:
        """Write this search into the inputs of :meth:`Projector.local_function` (``args``,
        e.g. an :class:`~mpfc.ocp.codegen.InPlaceCall`'s, of the function's size): center, radius,
        coords and cells (padded far away), lo and has_min; all but the point, which the
        measurement gives. False (nothing written) when the search has more grid points than
        the function takes."""
        n = args[4].size // 3
        size = self.index.size
        if size > n:
            return False
        args[1][:] = self.center
        args[2][0] = self.radius
        coords = args[3].reshape(self.projector.dim, n)
        coords[:, :size] = self._coords
        coords[:, size:] = _FAR
        cells = args[4].reshape(3, n)
        cells[:, :size] = self._cell_ends
        cells[:, size:] = 0.0
        args[5][0] = self.lo
        args[6][0] = 0.0 if self.theta_min is None else 1.0
        return True

    def cell(self, point: np.ndarray) -> tuple[float, float, float] | None:
        """The grid cell :meth:`Projector.project` refines for ``point`` — (the grid point's
        theta, the cell's lower and upper end, each at least the constraint theta_min) — or
        ``None`` when ``point`` is farther than ``radius`` from ``center`` (or not finite)."""
        y = point.tolist()
        if not math.dist(y, self._center) <= self.radius:  # NaN: not <= (math.dist: ~0.4 us, NumPy ~2 us)
            return None
        # sum_j (p_j - y_j)^2 accumulated over j in order, as numpy.sum over a row does it
        # (bitwise the squared distances project() compares)
        first, *rest = self._coords
        e = first - y[0]
        d = e * e
        for j, col in enumerate(rest, start=1):
            e = col - y[j]
            e *= e
            d += e
        if self._cells is None:
            self._cells = list(zip(*self._cell_ends.tolist(), strict=True))
        return self._cells[int(d.argmin())]

