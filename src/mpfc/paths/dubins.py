"""Dubins paths: the shortest planar curve from one pose to another with a bounded curvature.

A car (or any vehicle that cannot turn tighter than a radius rho) that has to get from where it
stands, facing where it faces, onto a path, arriving along the path's tangent, can follow the
shortest such curve: an arc of radius rho, a straight segment and another arc (Dubins, 1957; the
"CSC" words LSL, RSR, LSR and RSL, L a left turn, R a right turn, S straight). The approach mode
(:mod:`mpfc.control.approach`) joins the path along one. The curve is a data path
(:class:`~mpfc.paths.path.PathData`): its numbers are parameters of the generated code, so a new
curve is a value update of a controller built once; theta is its arc length.

The CCC words (three arcs) are left out: they are shorter only when the two poses are closer
than about 4 rho, and the CSC words reach every pose.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path, PathData

__all__ = ["dubins_path", "WORDS"]

#: The CSC words: the turn of the first and of the last arc (+1 left, counter-clockwise; -1 right).
WORDS = {"LSL": (1, 1), "RSR": (-1, -1), "LSR": (1, -1), "RSL": (-1, 1)}
_TWO_PI = 2.0 * math.pi


def _centre(p: np.ndarray, heading: float, turn: int, radius: float) -> np.ndarray:
    """The centre of the circle of radius ``radius`` a vehicle at ``p`` facing ``heading`` turns on."""
    return p + turn * radius * np.array([-math.sin(heading), math.cos(heading)])


def _word(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, radius: float, turns: tuple[int, int]
          ) -> tuple[float, dict[str, np.ndarray]] | None:
    """The length and the numbers of one CSC word, or None where it does not exist."""
    t1, t2 = turns
    c0, c1 = _centre(p0, h0, t1, radius), _centre(p1, h1, t2, radius)
    d = c1 - c0
    dist = float(np.hypot(*d))
    if t1 == t2:  # an outer tangent: the segment is parallel to the centres' line
        if dist < 1e-12:
            phi, straight = h0, 0.0
        else:
            phi, straight = math.atan2(d[1], d[0]), dist
    else:  # an inner tangent: the segment crosses the centres' line
        if dist < 2.0 * radius:
            return None
        straight = math.sqrt(max(dist * dist - 4.0 * radius * radius, 0.0))
        phi = math.atan2(d[1], d[0]) + t1 * math.atan2(2.0 * radius, straight)
    sweep1 = ((phi - h0) * t1) % _TWO_PI
    sweep2 = ((h1 - phi) * t2) % _TWO_PI
    # where the first arc ends and the segment starts: the point of circle 0 with tangent phi
    a = c0 + t1 * radius * np.array([math.sin(phi), -math.cos(phi)])
    length1, length2 = radius * sweep1, radius * sweep2
    values = {
        "centre1": c0, "angle1": np.array([math.atan2(p0[1] - c0[1], p0[0] - c0[0])]), "turn1": np.array([float(t1)]),
        "length1": np.array([length1]), "line_start": a, "line_heading": np.array([phi]),
        "line_length": np.array([straight]), "centre2": c1,
        "angle2": np.array([math.atan2(a[1] + straight * math.sin(phi) - c1[1], a[0] + straight * math.cos(phi) - c1[0])]),
        "turn2": np.array([float(t2)]), "length2": np.array([length2]), "radius": np.array([radius]),
    }
    return length1 + straight + length2, values


def _point(theta: Any, v: dict[str, Any]) -> Any:
    """The curve at arc length ``theta`` (numbers or CasADi symbols)."""
    symbolic = isinstance(theta, (ca.SX, ca.MX, ca.DM)) or any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in v.values())
    cos, sin = (ca.cos, ca.sin) if symbolic else (np.cos, np.sin)
    rho = v["radius"][0]
    l1, ls = v["length1"][0], v["line_length"][0]
    s2 = theta - l1 - ls
    a1 = v["angle1"][0] + v["turn1"][0] * theta / rho
    a2 = v["angle2"][0] + v["turn2"][0] * s2 / rho
    arc1 = [v["centre1"][0] + rho * cos(a1), v["centre1"][1] + rho * sin(a1)]
    line = [v["line_start"][0] + (theta - l1) * cos(v["line_heading"][0]),
            v["line_start"][1] + (theta - l1) * sin(v["line_heading"][0])]
    arc2 = [v["centre2"][0] + rho * cos(a2), v["centre2"][1] + rho * sin(a2)]
    if symbolic:
        pick = [ca.if_else(theta < l1, arc1[i], ca.if_else(theta < l1 + ls, line[i], arc2[i])) for i in range(2)]
        return ca.vertcat(*pick)
    return np.array([np.where(theta < l1, arc1[i], np.where(theta < l1 + ls, line[i], arc2[i])) for i in range(2)])


def dubins_path(start: Any, heading: float, end: Any, end_heading: float, radius: float, *,
                name: str = "dubins") -> Path:
    """The shortest CSC curve from ``start`` facing ``heading`` to ``end`` facing ``end_heading``
    (planar points, angles in rad) with turns of radius ``radius`` (> 0); theta its arc length."""
    p0 = val.vector("start", start, 2)
    p1 = val.vector("end", end, 2)
    h0, h1 = val.scalar("heading", heading), val.scalar("end_heading", end_heading)
    rho = val.scalar("radius", radius, positive=True)
    best: tuple[float, dict[str, np.ndarray]] | None = None
    for turns in WORDS.values():
        found = _word(p0, h0, p1, h1, rho, turns)
        if found is not None and (best is None or found[0] < best[0] - 1e-12):
            best = found
    assert best is not None  # LSL and RSR always exist
    length, values = best
    if not length > 1e-9:
        raise ConfigurationError(f"end: expected a pose other than the start's {p0.tolist()}, got {p1.tolist()}")
    return Path(lambda th: _point(th, values), 0.0, length, name=name, data=PathData("dubins-2d", values, _point))
