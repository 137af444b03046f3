"""The ``[corridor]`` and ``[speed_limit]`` tables of problem files (internal; see :mod:`mpfc.paths.corridor`).

::

    [corridor]      left, right: a number or an expression in theta (m), or arrays with theta = [...];
                    or file = "widths.csv" (columns theta, left, right; or x, y, left, right,
                    projected onto the path: e.g. the path's own samples file);
                    soft?: the L1 weight of its slacks (a soft corridor; absent: hard)
    [speed_limit]   maximum?: a number or an expression in theta, or an array with theta = [...];
                    lateral_acceleration?: a_lat (s^2 kappa <= a_lat); curvature_of? = "path" (the centre
                    line's kappa, default) | "motion" (the output's own: its lateral acceleration);
                    feed_rate?: a constant limit
    [path_following] speed_reference?: a number or an expression in theta; speed_weight? (0 with a
                    speed_reference: the reference is off);
                    progress_weight?; error_model? = "projection" | "contouring"; lag_weight?
"""

from __future__ import annotations

from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.files import expressions as expr
from mpfc.files.tables import _number, _numbers, _Table, _type_name, _wrap
from mpfc.paths.corridor import CURVATURES, Corridor, SpeedLimit
from mpfc.paths.path import Path

__all__ = ['CORRIDOR_KEYS', 'SPEED_LIMIT_KEYS', 'PATH_FOLLOWING_KEYS', 'profile', 'corridor', 'speed_limit', 'path_following_options']

#: The keys of the ``[corridor]`` table.
CORRIDOR_KEYS = ("left", "right", "theta", "file", "soft")
#: The keys of the ``[speed_limit]`` table.
SPEED_LIMIT_KEYS = ("maximum", "theta", "lateral_acceleration", "curvature_of", "feed_rate")
#: The keys of ``[path_following]`` that shape the path speed, the progress and the error model.
PATH_FOLLOWING_KEYS = ("speed_reference", "speed_weight", "progress_weight", "error_model", "lag_weight")


def profile(t: _Table, name: str, grid: np.ndarray | None) -> Any:
    """A number, an expression in theta (a callable), or an array sampled at ``grid`` (a table)."""
    v = t.raw(name)
    key = t.k(name)
    if isinstance(v, list):
        if grid is None:
            raise ConfigurationError(f"{key}: an array of values needs {t.k('theta')} = [...] (the theta of each value)")
        return (grid, _numbers(key, v, grid.size, t.consts, f"one per {t.k('theta')} entry"))
    if isinstance(v, str):
        th = ca.SX.sym("theta")
        e = expr.parse(v, {**t.consts, "theta": th}, name=key)
        if e.is_constant():
            return float(ca.evalf(e))
        fn = ca.Function("profile", [th], [e])
        return lambda theta: fn(theta)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigurationError(f"{key}: expected a number, an expression in theta or an array, got {_type_name(v)} {v!r}")
    return _number(key, v, t.consts)


def _grid(t: _Table) -> np.ndarray | None:
    if not t.has("theta"):
        return None
    th = t.numbers("theta")
    if th.size < 2 or not (np.diff(th) > 0).all() or not np.isfinite(th).all():
        raise ConfigurationError(f"{t.k('theta')}: expected at least 2 strictly increasing finite numbers, got {th.tolist()}")
    return th


def corridor(t: _Table | None, path: Path, base: FilePath) -> Corridor | None:
    """The :class:`~mpfc.Corridor` of a ``[corridor]`` table, or None without one."""
    if t is None:
        return None
    soft = t.number("soft", None, positive=True)
    if t.has("file"):
        for k in ("left", "right", "theta"):
            if t.has(k):
                raise ConfigurationError(f"{t.k(k)}: not allowed together with corridor.file (the file has the widths)")
        file = t.string("file")
        f = FilePath(file) if FilePath(file).is_absolute() else base / file
        return _wrap("corridor", lambda: Corridor.from_csv(f, path, key="corridor.file", soft=soft))
    grid = _grid(t)
    left, right = profile(t, "left", grid), profile(t, "right", grid)
    return _wrap("corridor", lambda: Corridor(left=left, right=right, soft=soft))


def speed_limit(t: _Table | None) -> SpeedLimit | None:
    """The :class:`~mpfc.SpeedLimit` of a ``[speed_limit]`` table, or None without one."""
    if t is None:
        return None
    grid = _grid(t)
    if grid is not None and not t.has("maximum"):
        raise ConfigurationError("speed_limit.theta: only with speed_limit.maximum = [...]")
    maximum = profile(t, "maximum", grid) if t.has("maximum") else None
    lat = t.number("lateral_acceleration", None, positive=True)
    feed = t.number("feed_rate", None, positive=True)
    curvature = t.string("curvature_of", "path", choices=CURVATURES)
    return _wrap("speed_limit", lambda: SpeedLimit(maximum=maximum, lateral_acceleration=lat, feed_rate=feed,
                                                   curvature_of=curvature))


def path_following_options(t: _Table) -> dict[str, Any]:
    """The speed, progress and error-model keys of ``[path_following]`` as PathFollowingProblem arguments."""
    out: dict[str, Any] = {}
    for k in ("speed_weight", "progress_weight"):
        if t.has(k):
            out[k] = t.number(k)
    # speed_weight = 0 written beside a speed_reference turns the reference off (e.g. in an override)
    if t.has("speed_reference") and not (t.has("speed_weight") and out["speed_weight"] == 0):
        out["speed_reference"] = profile(t, "speed_reference", None)
    if t.has("lag_weight"):
        out["lag_weight"] = t.number("lag_weight", positive=True)
    out["error_model"] = t.string("error_model", "projection", choices=("projection", "contouring"))
    return out
