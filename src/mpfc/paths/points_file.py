"""Reading a path's points from a CSV file: the one reader for sample paths and problem files.

A file has two or three numeric columns x, y[, z], separated by commas or, in a table without
commas, by blanks. A first row that is not numeric is a header; when it names the columns x and
y (and z), those columns are read and the others ignored; ``columns`` picks them by position
instead. Errors name the caller's key (``samples``, ``path.file``) and the file's line.
"""

from __future__ import annotations

import csv
import os

import numpy as np

from mpfc.errors import ConfigurationError

__all__ = ["read_points_csv"]


def read_points_csv(key: str, file: str | os.PathLike[str], columns: list[int] | None = None) -> np.ndarray:
    """The points of ``file`` as an array of shape (rows, 2 or 3); errors are prefixed with ``key``.
    ``columns``: the x, y[, z] columns by position (0-based)."""
    name = os.fspath(file)
    try:
        with open(file, newline="") as fh:
            reader = csv.reader(fh)
            rows = [(reader.line_num, r[0].split() if len(r) == 1 and len(r[0].split()) > 1 else r)
                    for r in reader if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise ConfigurationError(f"{key}: cannot read the CSV file {name!r} ({exc.strerror or exc})") from exc
    if not rows:
        raise ConfigurationError(f"{key}: the CSV file {name!r} has no rows")
    cols: list[int] | None = None
    try:
        [float(c) for c in rows[0][1]]
    except ValueError:
        head = [c.strip().lower() for c in rows[0][1]]
        rows = rows[1:]
        if "x" in head and "y" in head:
            cols = [head.index("x"), head.index("y")] + ([head.index("z")] if "z" in head else [])
    if columns is not None:
        cols = list(columns)
    out = []
    for line, row in rows:
        use = cols if cols is not None else range(len(row))
        try:
            out.append([float(row[c]) for c in use])
        except (ValueError, IndexError) as exc:
            raise ConfigurationError(
                f"{key}: line {line} of {name!r} is not a row of numbers x, y[, z]: {row!r}"
            ) from exc
    if not out or len({len(r) for r in out}) != 1 or len(out[0]) not in (2, 3):
        raise ConfigurationError(
            f"{key}: {name!r} must have 2 or 3 numeric columns (x, y[, z]) in every row, "
            "or a header naming the columns x and y"
        )
    return np.array(out, dtype=float)
