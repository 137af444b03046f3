"""Checked reading of TOML tables for :mod:`mpfc.files.problem_file` (internal).

:class:`_Table` wraps one table: every key read is checked for presence, type and size, and
unknown keys are rejected, with errors naming the key (``path.points: ...``). The helpers
read numbers (or constant expressions such as ``"pi/4"``), arrays of numbers, points, weights
(diagonal or matrix) and CSV point files; :func:`_wrap` prefixes a library constructor's
:class:`~mpfc.ConfigurationError` with the config key.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.files import expressions as expr

__all__: list[str] = []

_MISSING = object()


def _type_name(value: Any) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean", int: "an integer",
            float: "a number"}.get(type(value), type(value).__name__)


class _Table:
    """A TOML table with key-named errors: every key read is checked, unknown keys rejected."""

    def __init__(self, data: Any, key: str, allowed: tuple[str, ...], consts: Mapping[str, Any]) -> None:
        if not isinstance(data, dict):
            raise ConfigurationError(f"{key or 'file'}: expected a table, got {_type_name(data)} {data!r}")
        self.data = data
        self.key = key
        self.consts = consts
        self.allow(allowed)

    def allow(self, allowed: tuple[str, ...]) -> None:
        for k in self.data:
            if k not in allowed:
                raise ConfigurationError(f"{self.k(k)}: unknown key (expected one of: {', '.join(allowed)}; got {k!r})")

    def k(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING, hint: str = "") -> Any:
        if name not in self.data:
            if default is _MISSING:
                raise ConfigurationError(f"{self.k(name)}: missing key (expected {hint or 'a value'}, got nothing)")
            return default
        return self.data[name]

    def string(self, name: str, default: Any = _MISSING, choices: tuple[str, ...] | None = None) -> Any:
        v = self.raw(name, default, hint=f"one of {', '.join(map(repr, choices))}" if choices else "")
        if v is default and default is not _MISSING:
            return v
        if not isinstance(v, str):
            raise ConfigurationError(f"{self.k(name)}: expected a string, got {_type_name(v)} {v!r}")
        if choices is not None and v not in choices:
            raise ConfigurationError(f"{self.k(name)}: expected one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def boolean(self, name: str, default: Any = _MISSING) -> Any:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise ConfigurationError(f"{self.k(name)}: expected true or false, got {_type_name(v)} {v!r}")
        return v

    def integer(self, name: str, default: Any = _MISSING, minimum: int = 1, maximum: int | None = None) -> Any:
        v = self.raw(name, default)
        if v is None and default is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ConfigurationError(f"{self.k(name)}: expected an integer >= {minimum}, got {v!r}")
        if maximum is not None and v > maximum:
            raise ConfigurationError(f"{self.k(name)}: expected an integer in {minimum}..{maximum}, got {v!r}")
        return v

    def number(self, name: str, default: Any = _MISSING, *, positive: bool = False) -> Any:
        v = self.raw(name, default)
        if v is None and default is None:
            return None
        x = _number(self.k(name), v, self.consts)
        if positive and not (x > 0 and math.isfinite(x)):
            raise ConfigurationError(f"{self.k(name)}: expected a positive finite number, got {x}")
        return x

    def numbers(self, name: str, size: int | None = None, default: Any = _MISSING, what: str = "") -> Any:
        v = self.raw(name, default)
        if v is None and default is None:
            return None
        return _numbers(self.k(name), v, size, self.consts, what)

    def table(self, name: str, allowed: tuple[str, ...]) -> _Table:
        return _Table(self.raw(name), self.k(name), allowed, self.consts)

    def optional_table(self, name: str, allowed: tuple[str, ...]) -> _Table | None:
        return self.table(name, allowed) if name in self.data else None


def _number(key: str, value: Any, consts: Mapping[str, Any]) -> float:
    """A number, or a constant expression such as ``"pi/4"`` (parameters allowed); inf allowed."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ConfigurationError(f"{key}: expected a number, got {_type_name(value)} {value!r}")
    if isinstance(value, str):
        e = expr.parse(value, consts, name=key)
        if not e.is_constant():
            raise ConfigurationError(f"{key}: expected a number or a constant expression, got {value!r}")
        value = float(ca.evalf(e))
    x = float(value)
    if math.isnan(x):
        raise ConfigurationError(f"{key}: expected a number, got nan")
    return x


def _numbers(key: str, value: Any, size: int | None, consts: Mapping[str, Any], what: str = "") -> np.ndarray:
    if not isinstance(value, list):
        raise ConfigurationError(f"{key}: expected an array of numbers, got {_type_name(value)} {value!r}")
    if size is not None and len(value) != size:
        raise ConfigurationError(f"{key}: expected {size} entries{' (' + what + ')' if what else ''}, got {len(value)}")
    return np.array([_number(f"{key}[{i}]", v, consts) for i, v in enumerate(value)], dtype=float)


def _points(key: str, value: Any, consts: Mapping[str, Any], dims: tuple[int, ...] = (2, 3)) -> np.ndarray:
    want = " or ".join(f"[{', '.join('xyz'[:d])}]" for d in dims)
    if not isinstance(value, list) or not value:
        raise ConfigurationError(f"{key}: expected a non-empty array of points {want}, got {_type_name(value)} {value!r}")
    rows = []
    for i, p in enumerate(value):
        if not isinstance(p, list) or len(p) not in dims:
            raise ConfigurationError(f"{key}[{i}]: expected a point {want}, got {p!r}")
        rows.append([_number(f"{key}[{i}][{j}]", c, consts) for j, c in enumerate(p)])
    if len({len(r) for r in rows}) != 1:
        raise ConfigurationError(f"{key}: expected points of one dimension, got {sorted({len(r) for r in rows})}")
    arr = np.array(rows, dtype=float)
    if not np.isfinite(arr).all():
        raise ConfigurationError(f"{key}: expected finite coordinates, got {arr[~np.isfinite(arr).all(axis=1)][0].tolist()} "
                                 f"at point {int(np.argmin(np.isfinite(arr).all(axis=1)))}")
    return arr


def _weight(key: str, value: Any, size: int, consts: Mapping[str, Any]) -> np.ndarray:
    """A weight: an array of ``size`` numbers (the diagonal) or ``size`` rows of ``size`` numbers."""
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        if len(value) != size:
            raise ConfigurationError(f"{key}: expected a {size}x{size} matrix or {size} numbers, got {len(value)} rows")
        return np.vstack([_numbers(f"{key}[{i}]", r, size, consts) for i, r in enumerate(value)])
    return _numbers(key, value, size, consts)


def _read_points_csv(key: str, file: FilePath, columns: list[int] | None = None) -> np.ndarray:
    """Rows x, y[, z] of a CSV file; a first row that is not numeric is a header (columns named x, y, z).
    Rows of one field with blanks in it are split at the blanks (a whitespace-separated table);
    ``columns`` picks the x, y[, z] columns by position (0-based)."""
    try:
        with open(file, newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
            rows = [r[0].split() if len(r) == 1 and len(r[0].split()) > 1 else r for r in rows]
    except OSError as exc:
        raise ConfigurationError(f"{key}: cannot read {str(file)!r} ({exc.strerror or exc})") from exc
    if not rows:
        raise ConfigurationError(f"{key}: {str(file)!r} has no rows")
    cols: list[int] | None = None
    try:
        [float(c) for c in rows[0]]
    except ValueError:
        head = [c.strip().lower() for c in rows[0]]
        rows = rows[1:]
        if "x" in head and "y" in head:
            cols = [head.index("x"), head.index("y")] + ([head.index("z")] if "z" in head else [])
    if columns is not None:
        cols = list(columns)
    out = []
    for n, r in enumerate(rows, start=1):
        use = cols if cols is not None else list(range(len(r)))
        try:
            out.append([float(r[c]) for c in use])
        except (ValueError, IndexError) as exc:
            raise ConfigurationError(f"{key}: row {n} of {str(file)!r} is not x, y[, z] numbers: {r!r}") from exc
    if len({len(r) for r in out}) != 1 or len(out[0]) not in (2, 3):
        raise ConfigurationError(f"{key}: {str(file)!r} must have 2 or 3 numeric columns (x, y[, z]) in every row")
    return np.array(out, dtype=float)


_ARGUMENT = re.compile(r"[A-Za-z_]\w*(\[\d+\])*:")


def _wrap(key: str, fn: Callable[[], Any]) -> Any:
    """Run a library constructor; prefix its ConfigurationError with the config key.

    A message naming an argument (``"radius: expected ..."``) becomes ``"key.radius: ..."``.
    """
    try:
        return fn()
    except ConfigurationError as exc:
        msg = str(exc)
        if msg.startswith((f"{key}.", f"{key}:", f"{key}[")):
            new = msg
        elif _ARGUMENT.match(msg):
            new = f"{key}.{msg}"
        else:
            new = f"{key}: {msg}"
        raise type(exc)(new) from exc
