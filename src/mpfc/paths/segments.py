"""Composed paths: straight lines and circular arcs joined into one arc-length path.

A :class:`SpatialArc` is an arc in 3-D (its plane given by a normal). Each segment knows its length and its point as a CasADi expression of the distance ``s``
travelled along it. :func:`compose` joins segments whose ends meet into one
:class:`~mpfc.Path` on ``[0, total length]``: a piecewise expression of theta selected by
``casadi.if_else``, so the OCP differentiates it exactly (the first segment continues
before theta = 0, the last after the end). :func:`polyline` makes the segments of a
polygonal line, optionally with its corners rounded by tangent arcs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path

__all__ = ["Line", "Arc", "SpatialArc", "compose", "polyline", "unit"]

_JOIN_TOL = 1e-9


def _point(name: str, value: Any, dims: tuple[int, ...] = (2, 3)) -> np.ndarray:
    arr = val.vector(name, value)
    if arr.size not in dims:
        allowed = " or ".join(str(d) for d in dims)
        raise ConfigurationError(f"{name}: expected a point with {allowed} coordinates, got {arr.size}")
    return arr


@dataclass(frozen=True, eq=False)
class Line:
    """The straight segment from ``start`` to ``end`` (2-D or 3-D points, distinct)."""

    start: Sequence[float] | np.ndarray
    end: Sequence[float] | np.ndarray

    def __post_init__(self) -> None:
        a = _point("start", self.start)
        b = _point("end", self.end, (a.size,))
        if np.linalg.norm(b - a) <= 1e-12 * max(1.0, float(np.abs(a).max())):
            raise ConfigurationError(f"end: expected a point different from start {a.tolist()}, got {b.tolist()}")
        object.__setattr__(self, "start", a)
        object.__setattr__(self, "end", b)

    @property
    def dim(self) -> int:
        """Number of coordinates."""
        return int(np.asarray(self.start).size)

    @property
    def length(self) -> float:
        """Length (m)."""
        return float(np.linalg.norm(np.asarray(self.end) - np.asarray(self.start)))

    @property
    def start_point(self) -> np.ndarray:
        """The point at s = 0."""
        return np.asarray(self.start, dtype=float).copy()

    @property
    def end_point(self) -> np.ndarray:
        """The point at s = length."""
        return np.asarray(self.end, dtype=float).copy()

    def expression(self, s: Any) -> Any:
        """The point at distance ``s`` from the start (CasADi or numbers); extends beyond the ends."""
        a = np.asarray(self.start, dtype=float)
        d = (np.asarray(self.end, dtype=float) - a) / self.length
        return ca.DM(a) + ca.DM(d) * s


@dataclass(frozen=True, eq=False)
class _CircleArc:
    """An arc of radius ``radius`` about ``center``: c + R (cos(s/R) e1 + sin(s/R) e2), s in [0, R angle]."""

    center: np.ndarray
    radius: float
    e1: np.ndarray
    e2: np.ndarray
    angle: float

    @property
    def dim(self) -> int:
        return int(self.center.size)

    @property
    def length(self) -> float:
        return self.radius * self.angle

    @property
    def start_point(self) -> np.ndarray:
        return self.center + self.radius * self.e1

    @property
    def end_point(self) -> np.ndarray:
        return self.center + self.radius * (math.cos(self.angle) * self.e1 + math.sin(self.angle) * self.e2)

    def expression(self, s: Any) -> Any:
        a = s / self.radius
        return ca.DM(self.center) + self.radius * (ca.cos(a) * ca.DM(self.e1) + ca.sin(a) * ca.DM(self.e2))


@dataclass(frozen=True, eq=False)
class Arc:
    """A planar circular arc.

    Parameters
    ----------
    center
        Centre (2-D point).
    radius
        Radius (m), positive.
    start_angle
        Polar angle of the start point about the centre (rad).
    sweep
        Signed angle swept (rad): positive counter-clockwise, negative clockwise; nonzero.
        The arc ends at polar angle ``start_angle + sweep``; its length is ``radius * |sweep|``.
    """

    center: Sequence[float] | np.ndarray
    radius: float
    start_angle: float
    sweep: float
    _arc: _CircleArc = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c = _point("center", self.center, (2,))
        r = val.scalar("radius", self.radius, positive=True)
        a0 = val.scalar("start_angle", self.start_angle)
        sw = val.scalar("sweep", self.sweep)
        if sw == 0.0:
            raise ConfigurationError("sweep: expected a nonzero angle (rad), got 0")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "start_angle", a0)
        object.__setattr__(self, "sweep", sw)
        sign = 1.0 if sw > 0 else -1.0
        e1 = np.array([math.cos(a0), math.sin(a0)])
        e2 = sign * np.array([-math.sin(a0), math.cos(a0)])
        object.__setattr__(self, "_arc", _CircleArc(c, r, e1, e2, abs(sw)))

    @property
    def dim(self) -> int:
        """Number of coordinates (2)."""
        return 2

    @property
    def length(self) -> float:
        """Length radius * ``|sweep|`` (m)."""
        return self._arc.length

    @property
    def start_point(self) -> np.ndarray:
        """The point at polar angle ``start_angle``."""
        return self._arc.start_point

    @property
    def end_point(self) -> np.ndarray:
        """The point at polar angle ``start_angle + sweep``."""
        return self._arc.end_point

    def expression(self, s: Any) -> Any:
        """The point at arc length ``s`` from the start (CasADi or numbers); continues on the circle."""
        return self._arc.expression(s)


@dataclass(frozen=True, eq=False)
class SpatialArc:
    """A circular arc in 3-D: about ``center`` in the plane normal to ``normal``.

    Parameters
    ----------
    center
        Centre (3-D point).
    radius
        Radius (m), positive.
    start_direction
        Direction from the centre to the start point (its component along ``normal`` is removed).
    normal
        The plane's normal; the arc turns about it by the right-hand rule.
    sweep
        Angle swept (rad), nonzero; negative turns the other way. Length ``radius * |sweep|``.
    """

    center: Sequence[float] | np.ndarray
    radius: float
    start_direction: Sequence[float] | np.ndarray
    normal: Sequence[float] | np.ndarray
    sweep: float
    _arc: _CircleArc = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c = _point("center", self.center, (3,))
        r = val.scalar("radius", self.radius, positive=True)
        n = unit("normal", self.normal)
        d = _point("start_direction", self.start_direction, (3,))
        d = d - (d @ n) * n
        if np.linalg.norm(d) <= 1e-9:
            raise ConfigurationError(f"start_direction: expected a direction not parallel to normal {n.tolist()}, "
                                     f"got {np.asarray(self.start_direction).tolist()}")
        sw = val.scalar("sweep", self.sweep)
        if sw == 0.0:
            raise ConfigurationError("sweep: expected a nonzero angle (rad), got 0")
        e1 = d / np.linalg.norm(d)
        e2 = np.cross(n, e1) * (1.0 if sw > 0 else -1.0)
        for k, v in (("center", c), ("radius", r), ("start_direction", e1), ("normal", n), ("sweep", sw),
                     ("_arc", _CircleArc(c, r, e1, e2, abs(sw)))):
            object.__setattr__(self, k, v)

    @property
    def dim(self) -> int:
        """Number of coordinates (3)."""
        return 3

    @property
    def length(self) -> float:
        """Length radius * ``|sweep|`` (m)."""
        return self._arc.length

    @property
    def start_point(self) -> np.ndarray:
        """The point ``center + radius * start_direction``."""
        return self._arc.start_point

    @property
    def end_point(self) -> np.ndarray:
        """The point after the sweep."""
        return self._arc.end_point

    def expression(self, s: Any) -> Any:
        """The point at arc length ``s`` from the start (CasADi or numbers); continues on the circle."""
        return self._arc.expression(s)


def unit(name: str, value: Any) -> np.ndarray:
    """``value`` as a unit 3-vector (a nonzero, finite one required)."""
    v = _point(name, value, (3,))
    norm = float(np.linalg.norm(v))
    if norm <= 1e-12:
        raise ConfigurationError(f"{name}: expected a nonzero direction, got {v.tolist()}")
    return v / norm


Segment = Line | Arc | SpatialArc | _CircleArc


def compose(segments: Sequence[Line | Arc | SpatialArc], *, name: str = "composed") -> Path:
    """Join segments end to start into one regular path, theta = arc length on [0, total].

    Consecutive segments must meet: the end of ``segments[i-1]`` and the start of
    ``segments[i]`` within 1e-9 (times max(1, ``|point|``)); the tangent may turn there (a
    sharp corner). Raises :class:`~mpfc.ConfigurationError` naming the first segment that
    does not fit.
    """
    if isinstance(segments, (Line, Arc, SpatialArc)) or not isinstance(segments, Sequence) or len(segments) == 0:
        raise ConfigurationError(f"segments: expected a non-empty sequence of Line/Arc segments, got {segments!r}")
    segs = list(segments)
    for i, seg in enumerate(segs):
        if not isinstance(seg, (Line, Arc, SpatialArc, _CircleArc)):
            raise ConfigurationError(f"segments[{i}]: expected a Line, an Arc or a SpatialArc, got {type(seg).__name__}")
        if seg.dim != segs[0].dim:
            raise ConfigurationError(
                f"segments[{i}]: expected a {segs[0].dim}-D segment like segments[0], got a {seg.dim}-D one"
            )
        if i:
            prev, here = segs[i - 1].end_point, seg.start_point
            gap = float(np.linalg.norm(here - prev))
            if gap > _JOIN_TOL * max(1.0, float(np.abs(prev).max())):
                raise ConfigurationError(
                    f"segments[{i}]: starts at {here.tolist()} but segments[{i - 1}] ends at {prev.tolist()} "
                    f"(gap {gap:.3g} > {_JOIN_TOL:g}); consecutive segments must meet"
                )
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"name: expected a non-empty string, got {name!r}")
    starts = np.concatenate([[0.0], np.cumsum([s.length for s in segs])])

    def r(theta: Any) -> Any:
        out = segs[-1].expression(theta - starts[-2])
        for i in range(len(segs) - 2, -1, -1):
            out = ca.if_else(theta < starts[i + 1], segs[i].expression(theta - starts[i]), out)
        return out

    path = Path(r, 0.0, float(starts[-1]), name=name)
    path.check_regular()
    return path


def polyline(
    points: Sequence[Sequence[float]] | np.ndarray,
    *,
    corner_radius: float = 0.0,
    closed: bool = False,
    name: str = "polyline",
) -> Path:
    """Straight segments through 2-D or 3-D points, corners optionally rounded by tangent arcs.

    Parameters
    ----------
    points
        ``(n, 2)`` or ``(n, 3)`` array of corner points; consecutive duplicates are removed.
        Points on a straight line (no turn) are passed straight through.
    corner_radius
        Radius (m) of the arcs replacing the corners; 0 keeps sharp corners. Each arc is
        tangent to both edges of its corner at distance ``R tan(turn / 2)`` from the corner
        point; it must fit: the two tangent distances on an edge may not exceed its length
        (a :class:`~mpfc.ConfigurationError` names the corner and the largest radius that fits).
    closed
        Return to the first point; with a corner radius, that corner is rounded too and the
        path starts where the arc of corner 0 ends (on the edge from point 0 to point 1).
    name
        Label of the path.
    """
    pts, scale = _corner_points(points, closed)
    radius = val.scalar("corner_radius", corner_radius, nonnegative=True)
    poly = _rounded_corners(pts, radius, closed)
    segs: list[Line | Arc | _CircleArc] = []

    def add_line(p: np.ndarray, q: np.ndarray) -> None:
        if np.linalg.norm(q - p) > 1e-12 * scale:
            segs.append(Line(p, q))

    n, units, tan_dist = pts.shape[0], poly.units, poly.tan_dist
    rounded = [i for i in poly.corners if tan_dist[i] > 0]
    ring = np.vstack([pts, pts[:1]]) if closed else pts
    # a closed polyline starts where the arc of corner 0 ends; an open one at its first point
    cur = pts[0] + tan_dist[0] * units[0] if closed else pts[0]
    for e in range(n if closed else n - 1):
        b = (e + 1) % n
        stop = ring[e + 1] - tan_dist[b] * units[e] if (closed or b < n - 1) else pts[b]
        add_line(cur, stop)
        if b in rounded:
            arc_b = poly.arc(b)
            segs.append(arc_b)
            cur = arc_b.end_point
        else:
            cur = ring[e + 1]
    return compose(segs, name=name)  # type: ignore[arg-type]


def _corner_points(points: Sequence[Sequence[float]] | np.ndarray, closed: bool) -> tuple[np.ndarray, float]:
    """The checked corner points without consecutive duplicates (nor a closing copy of the first), and their scale."""
    try:
        pts = np.array(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"points: expected an (n, 2) or (n, 3) array of numbers, got {points!r}") from exc
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ConfigurationError(f"points: expected an (n, 2) or (n, 3) array of points, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ConfigurationError("points: expected finite numbers")
    scale = max(1.0, float(np.abs(pts).max())) if pts.size else 1.0
    if pts.shape[0]:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12 * scale])
        pts = pts[keep]
        if closed and pts.shape[0] > 1 and np.linalg.norm(pts[-1] - pts[0]) <= 1e-12 * scale:
            pts = pts[:-1]
    need = 3 if closed else 2
    if pts.shape[0] < need:
        raise ConfigurationError(
            f"points: expected at least {need} distinct points, got {pts.shape[0]} (after removing duplicates)"
        )
    return pts, scale


@dataclass(frozen=True)
class _Corners:
    """A polyline's edges (unit directions) and corners: each corner's turn and the tangent distance of its arc."""

    pts: np.ndarray
    units: np.ndarray
    corners: range
    turns: np.ndarray
    tan_dist: np.ndarray
    radius: float

    def arc(self, i: int) -> _CircleArc:
        """The arc of corner ``i``, tangent to its incoming and outgoing edges."""
        d_in, d_out = self.units[i - 1], self.units[i % len(self.units)]
        a = self.pts[i] - self.tan_dist[i] * d_in
        bis = d_out - d_in
        c = self.pts[i] + self.radius / math.cos(self.turns[i] / 2) * bis / np.linalg.norm(bis)
        e1 = (a - c) / np.linalg.norm(a - c)
        return _CircleArc(c, self.radius, e1, d_in.copy(), self.turns[i])


def _rounded_corners(pts: np.ndarray, radius: float, closed: bool) -> _Corners:
    """Turns and tangent distances of the corners of ``pts``; an arc that cannot round its corner or fit its edges is refused."""
    n = pts.shape[0]
    ring = np.vstack([pts, pts[:1]]) if closed else pts
    edges = np.diff(ring, axis=0)
    lengths = np.linalg.norm(edges, axis=1)
    units = edges / lengths[:, None]
    corners = range(n) if closed else range(1, n - 1)
    # corner i lies between edge i-1 (incoming) and edge i (outgoing)
    tan_dist = np.zeros(n)
    turns = np.zeros(n)
    for i in corners:
        d_in, d_out = units[i - 1], units[i % len(units)]
        turn = math.acos(float(np.clip(d_in @ d_out, -1.0, 1.0)))
        turns[i] = turn
        if radius > 0 and turn > 1e-12:
            if turn > math.pi - 1e-9:
                raise ConfigurationError(
                    f"corner_radius: corner {i} at point {pts[i].tolist()} turns back by 180 deg; no arc can round it"
                )
            tan_dist[i] = radius * math.tan(turn / 2)
    if radius > 0:
        for e in range(len(units)):
            a, b = e, (e + 1) % n
            need_len = tan_dist[a] + tan_dist[b]
            if need_len > lengths[e] * (1 + 1e-12):
                worst = a if tan_dist[a] >= tan_dist[b] else b
                k = (tan_dist[a] + tan_dist[b]) / radius
                raise ConfigurationError(
                    f"corner_radius: {radius:g} does not fit at corner {worst} (point {pts[worst].tolist()}): "
                    f"the arcs of corners {a} and {b} need {need_len:.4g} of the edge between them, which is "
                    f"{lengths[e]:.4g} long; the largest radius that fits there is {lengths[e] / k:.4g}"
                )
    return _Corners(pts, units, corners, turns, tan_dist, radius)
