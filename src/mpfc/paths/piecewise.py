"""Piecewise functions of theta whose breaks and values are symbols (parameters of generated code).

SX has no indexing by a symbolic value, so the piece that holds theta is picked by a sum
weighted with 0/1 indicators of comparisons: CasADi differentiates comparisons to zero, so
the derivatives of a piecewise function cost one piece, and its cost grows with the number
of pieces only through the selection.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca

__all__ = ["select_piece", "linear_table"]


def select_piece(theta: Any, breaks: Any, values: Sequence[Any]) -> Any:
    """``values[i]`` for the piece i with ``breaks[i] <= theta < breaks[i + 1]``; the first
    piece below ``breaks[1]``, the last from ``breaks[K - 1]`` on (K = ``len(values)``)."""
    K = len(values)
    if K == 1:
        return values[0]
    ge = [breaks[i] <= theta for i in range(1, K)]
    ind = [1 - ge[0]] + [ge[i - 1] - ge[i] for i in range(1, K - 1)] + [ge[K - 2]]
    return sum((w * v for w, v in zip(ind, values, strict=True)), 0 * values[0])


def linear_table(theta: Any, grid: Any, values: Any) -> Any:
    """Linear interpolation of the table (``grid``, ``values``) at theta, constant beyond its
    ends, with ``grid`` and ``values`` CasADi columns (symbols or numbers) of one size."""
    n = grid.numel()
    t = ca.fmin(ca.fmax(theta, grid[0]), grid[n - 1])
    seg = select_piece(t, grid, [ca.vertcat(grid[i], grid[i + 1], values[i], values[i + 1]) for i in range(n - 1)])
    return seg[2] + (seg[3] - seg[2]) * (t - seg[0]) / (seg[1] - seg[0])
