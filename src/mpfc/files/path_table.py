"""The ``[path]`` table of a problem file: a path as expressions, through points, or joined from segments.

::

    [path]  kind = "expression": start, end, components = ["expr in theta", ...], parameter? = "theta"
            kind = "waypoints": points | file, closed?, smoothing?, tolerance?
            kind = "samples": points | file, smoothing, closed?
            kind = "polyline": points | file, corner_radius?, closed?
            (file: columns? = [i, j] picks x, y by position, 0-based; blank-separated tables too)
            kind = "segments": segments = [{type = "line", start, end} |
                                           {type = "arc", center, radius, start_angle, sweep} |
                                           {type = "arc", center (3-D), radius, start_direction, normal, sweep}, ...]
            all: heading? = false (append the heading of the first two components), name?,
                 laps? (a closed path driven this many times, or "open": laps without an end; mpfc.Path.laps),
                 plane? = {origin, normal, x_axis} (a planar path placed on a plane in 3-D),
                 tool_z_axis?, tool_x_axis? (the tool's orientation along a 3-D path; no x axis: the tangent),
                 posture_rows? = 0 (zeros for a robot model's posture rows)   (mpfc.paths.task)

Points given with ``file = "track.csv"`` are read relative to the problem file (columns x,
y[, z], an optional header).
"""

from __future__ import annotations

import functools
from pathlib import Path as FilePath
from typing import Any

import casadi as ca

from mpfc.errors import ConfigurationError
from mpfc.files import expressions as expr
from mpfc.files.tables import _points, _Table, _wrap
from mpfc.paths.path import Path
from mpfc.paths.points_file import read_points_csv

__all__ = ["PATH_COMMON", "PATH_KEYS", "path"]

#: The keys of every kind of path.
PATH_COMMON = ("kind", "name", "heading", "laps", "plane", "tool_z_axis", "tool_x_axis", "posture_rows")
#: Each kind of path -> its own keys.
PATH_KEYS = {
    "expression": ("start", "end", "components", "parameter"),
    "waypoints": ("points", "file", "columns", "closed", "smoothing", "tolerance"),
    "samples": ("points", "file", "columns", "smoothing", "closed"),
    "polyline": ("points", "file", "columns", "corner_radius", "closed"),
    "segments": ("segments",),
}


def path(t: _Table, base: FilePath) -> Path:
    """The path of the ``[path]`` table ``t``; ``base`` is where ``file = ...`` is read from."""
    kind = t.string("kind", choices=tuple(PATH_KEYS))
    t.allow(PATH_COMMON + PATH_KEYS[kind])
    name = t.string("name", kind)
    heading = t.boolean("heading", False)
    laps = "open" if t.raw("laps", None) == "open" else t.integer("laps", None)
    if kind == "expression":
        p2 = _expression_path(t, name, heading)
    else:
        p2 = _segments_path(t, name) if kind == "segments" else _points_path(t, kind, name, base)
        if heading:
            from mpfc.paths import splines

            p2 = _wrap("path.heading", lambda: splines.with_heading(p2, name=name))
    p = _task_path(t, p2)
    return p if laps is None else _wrap("path.laps", lambda: p.laps(laps))


def _task_path(t: _Table, p: Path) -> Path:
    """``p`` placed on ``path.plane`` and given the tool's orientation and posture rows (mpfc.paths.task)."""
    from mpfc.paths import task

    if t.has("plane"):
        pt = _Table(t.raw("plane"), "path.plane", ("origin", "normal", "x_axis"), t.consts)
        plane = {k: pt.numbers(k, 3) for k in ("origin", "normal", "x_axis")}
        p = _wrap("path.plane", lambda: task.on_plane(p, **plane))
    z, x = (t.numbers(k, 3, None) for k in ("tool_z_axis", "tool_x_axis"))
    rows = t.integer("posture_rows", 0, minimum=0)
    if z is None and x is None and rows == 0:
        return p
    if x is not None and z is None:
        raise ConfigurationError("path.tool_x_axis: only together with path.tool_z_axis")
    return _wrap("path", lambda: task.tool_path(p, z_axis=z, x_axis=x, posture_rows=rows))


def _expression_path(t: _Table, name: str, heading: bool) -> Path:
    consts = t.consts
    par = t.string("parameter", "theta")
    if not par.isidentifier() or par in consts:
        raise ConfigurationError(f"path.parameter: expected an identifier that is not a parameter, got {par!r}")
    th = ca.SX.sym(par)
    comps = expr.parse_vector(t.raw("components"), {**consts, par: th}, name="path.components")
    if heading:
        if comps.numel() < 2:
            raise ConfigurationError(f"path.heading: expected at least 2 path components, got {comps.numel()}")
        d = ca.jacobian(comps, th)
        comps = ca.vertcat(comps, ca.atan2(d[1], d[0]))
    fn = ca.Function("r", [th], [comps])
    start, end = t.number("start"), t.number("end")
    return _wrap("path", lambda: Path(fn, start, end, name=name))


def _segments_path(t: _Table, name: str) -> Path:
    from mpfc.paths import segments as seg

    items = t.raw("segments")
    if not isinstance(items, list) or not items:
        raise ConfigurationError(f"path.segments: expected a non-empty array of tables, got {items!r}")
    parts = []
    for i, item in enumerate(items):
        st = _Table(item, f"path.segments[{i}]", ("type", "start", "end", "center", "radius", "start_angle", "sweep",
                                                   "start_direction", "normal"), t.consts)
        typ = st.string("type", choices=("line", "arc"))
        if typ == "line":
            st.allow(("type", "start", "end"))
            parts.append(_wrap(st.key, functools.partial(_line, st)))
        elif st.has("normal") or st.has("start_direction"):
            st.allow(("type", "center", "radius", "start_direction", "normal", "sweep"))
            parts.append(_wrap(st.key, functools.partial(_spatial_arc, st)))
        else:
            st.allow(("type", "center", "radius", "start_angle", "sweep"))
            parts.append(_wrap(st.key, functools.partial(_arc, st)))
    return _wrap("path", lambda: seg.compose(parts, name=name))


def _points_path(t: _Table, kind: str, name: str, base: FilePath) -> Path:
    """A waypoint, sample or polyline path through ``points`` or the points of ``file``."""
    if t.has("points") == t.has("file"):
        raise ConfigurationError(
            "path.points: missing key (give exactly one of path.points = [[x, y], ...] or path.file = \"points.csv\")"
            if not t.has("points") else "path.file: not allowed together with path.points (give one of them)"
        )
    if t.has("points"):
        pts = _points("path.points", t.raw("points"), t.consts)
    else:
        file = t.string("file")
        cols = None
        if t.has("columns"):
            cols = [int(c) for c in t.numbers("columns")]
            if len(cols) not in (2, 3) or min(cols) < 0 or any(c != int(c) for c in t.numbers("columns")):
                raise ConfigurationError(f"path.columns: expected 2 or 3 column positions (0-based), got {t.raw('columns')!r}")
        pts = read_points_csv("path.file", (base / file) if not FilePath(file).is_absolute() else FilePath(file), cols)
    if kind == "waypoints":
        from mpfc.paths import splines

        closed, smooth = t.boolean("closed", False), t.number("smoothing", 0.0)
        tol = t.number("tolerance", None, positive=True)
        return _wrap("path", lambda: splines.waypoint_path(pts, closed=closed, smoothing=smooth, name=name, tolerance=tol))
    if kind == "samples":
        from mpfc.paths import splines

        closed, smooth = t.boolean("closed", False), t.number("smoothing")
        return _wrap("path", lambda: splines.sample_path(pts, smoothing=smooth, closed=closed, name=name))
    from mpfc.paths import segments as seg

    radius, closed = t.number("corner_radius", 0.0), t.boolean("closed", False)
    return _wrap("path", lambda: seg.polyline(pts, corner_radius=radius, closed=closed, name=name))


def _line(st: _Table) -> Any:
    """A ``path.segments[i]`` table of type "line" as a :class:`~mpfc.paths.segments.Line`."""
    from mpfc.paths import segments as seg

    return seg.Line(st.numbers("start"), st.numbers("end"))


def _arc(st: _Table) -> Any:
    """A ``path.segments[i]`` table of type "arc" as a :class:`~mpfc.paths.segments.Arc`."""
    from mpfc.paths import segments as seg

    return seg.Arc(st.numbers("center", 2), st.number("radius", positive=True), st.number("start_angle"), st.number("sweep"))


def _spatial_arc(st: _Table) -> Any:
    """A ``path.segments[i]`` table of type "arc" with a normal as a :class:`~mpfc.paths.segments.SpatialArc`."""
    from mpfc.paths import segments as seg

    return seg.SpatialArc(st.numbers("center", 3), st.number("radius", positive=True), st.numbers("start_direction", 3),
                          st.numbers("normal", 3), st.number("sweep"))
