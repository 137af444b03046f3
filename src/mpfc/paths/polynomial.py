"""Parametric data paths: r(theta) as C2 polynomial pieces whose numbers are parameters of the code.

:func:`mpfc.waypoint_path` and :func:`mpfc.sample_path` with ``parametric=True`` build their
arc-length curve this way instead of as one B-spline: on each piece a polynomial of degree 7
in the arc length matches the arc-length parametrization's value, first and second
derivative at both ends (so the pieces join C2, and pass through the waypoints) and fits it
between them (least squares at 24 Chebyshev points). The breaks and coefficients are the
path's :class:`~mpfc.PathData`: a path with as many pieces gives the same generated code,
and ``Controller.update(path=...)`` swaps it without a rebuild.

The price: SX cannot index by a symbol, so each evaluation of r in the OCP picks its piece by
a sum over all pieces (:func:`mpfc.paths.piecewise.select_piece`), about 40 operations per piece; the
B-spline of a baked path is one call node.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import PathError
from mpfc.paths.path import Path, PathData
from mpfc.paths.piecewise import select_piece

__all__ = ['base_pieces', 'arc_length_pieces', 'kind', 'casadi_path', 'with_heading']

_SPEED_TOL = 1e-4  # accepted deviation of |dr/ds| from 1 (as in mpfc.paths.splines)


_DEGREE = 7  # of each piece's polynomial in arc length (C2 at both ends, 2 degrees of freedom left)


class _Pieces:
    """r(s) on [0, L]: K polynomials of degree _DEGREE in the local variable
    ``sigma = (s - b_i) / (b_{i+1} - b_i)``, ``coefficients[i, j]`` of ``sigma**j``; the end
    tangents continue it outside. Callable like a scipy spline: ``self(s, nu)``."""

    def __init__(self, breaks: np.ndarray, coefficients: np.ndarray) -> None:
        self.breaks = breaks
        self.coefficients = coefficients
        self.t = breaks  # (the grid of the regularity checks)

    @property
    def length(self) -> float:
        return float(self.breaks[-1])

    def __call__(self, s: Any, nu: int = 0) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        scalar = s.ndim == 0
        s = np.atleast_1d(s)
        b, c = self.breaks, self.coefficients
        i = np.clip(np.searchsorted(b, s, side="right") - 1, 0, b.size - 2)
        h = (b[i + 1] - b[i])[:, None]
        sig = np.clip((s - b[i]) / h[:, 0], 0.0, 1.0)
        out = np.zeros((s.size, c.shape[2]))
        powers = np.arange(c.shape[1])
        for j in range(nu, c.shape[1]):
            fac = np.prod(powers[j - nu + 1 : j + 1]) if nu else 1.0
            out += fac * c[i, j] * (sig ** (j - nu))[:, None]
        out /= h**nu
        # outside [0, L]: the end tangents
        lo, hi = s < 0, s > self.length
        if lo.any() or hi.any():
            for mask, k, sig0, edge in ((lo, 0, 0.0, 0.0), (hi, b.size - 2, 1.0, self.length)):
                if mask.any():
                    hk = b[k + 1] - b[k]
                    p = sum(c[k, j] * sig0**j for j in range(c.shape[1]))
                    t = sum(j * c[k, j] * sig0 ** (j - 1) for j in range(1, c.shape[1])) / hk
                    out[mask] = (p + t * (s[mask] - edge)[:, None]) if nu == 0 else (t if nu == 1 else 0.0)
        return out[0] if scalar else out


def _hermite_fit(sig: np.ndarray, pts: np.ndarray, ends: list[np.ndarray]) -> np.ndarray:
    """Degree-_DEGREE polynomial in sigma in [0, 1]: value, first and second derivative given at
    both ends (``ends`` = p0, d0, dd0, p1, d1, dd1 in sigma), least squares on the samples."""
    D = _DEGREE
    j = np.arange(D + 1)
    A_eq = np.array([
        (j == 0).astype(float), (j == 1).astype(float), 2.0 * (j == 2),
        np.ones(D + 1), j.astype(float), (j * (j - 1)).astype(float),
    ])
    V = sig[:, None] ** j
    # minimize |V c - pts|^2 subject to A_eq c = ends: KKT system, per coordinate
    K = np.block([[2 * V.T @ V, A_eq.T], [A_eq, np.zeros((6, 6))]])
    rhs = np.vstack([2 * V.T @ pts, np.array(ends)])
    return np.linalg.solve(K, rhs)[: D + 1]


def base_pieces(points: int, smoothing: float) -> int:
    """The default number of polynomial pieces: a function of the number of points only, so
    that paths with as many points have the same size (the same generated code)."""
    if smoothing == 0.0:
        return 4 * (points - 1)  # four per waypoint interval
    return max(8, (points - 1) // 4)


def arc_length_pieces(
    curve: Any, arc: Any, breaks: np.ndarray, *, closed: bool, name: str, pieces: int, fixed: bool, pin: bool
) -> tuple[_Pieces, np.ndarray]:
    """r(s), s in [0, L], as ``pieces`` polynomials (C2) with ``|r'(s)|`` = 1 within _SPEED_TOL;
    also the arc lengths of the breaks.

    With ``pin`` (an interpolation) the pieces are the waypoint intervals, each split into
    ``pieces / (n - 1)`` of equal arc length; otherwise ``pieces`` of equal arc length. Each
    polynomial matches r, r' and r'' of the arc-length parametrization at its ends (so the
    pieces join C2 and pass through the waypoints) and fits it in between; the count is
    doubled (unless ``fixed``) until the speed is within the tolerance.
    """
    L = arc.length
    m = pieces
    nodes = (1 - np.cos(np.pi * (np.arange(24) + 0.5) / 24)) / 2  # Chebyshev points in (0, 1)
    err = np.zeros(1)
    pp: _Pieces | None = None
    for _ in range(12):
        if pin:
            per = m // (breaks.size - 1)
            if per < 1 or per * (breaks.size - 1) != m:
                if fixed:
                    raise PathError(f"path {name!r}: pieces = {m} is not a multiple of the {breaks.size - 1} "
                                    "waypoint intervals")
                per = max(1, -(-m // (breaks.size - 1)))
                m = per * (breaks.size - 1)
            sb = arc.at_breaks
            S = np.concatenate([sb[i] + (sb[i + 1] - sb[i]) * np.arange(per) / per for i in range(sb.size - 1)]
                               + [sb[-1:]])
        else:
            S = np.linspace(0.0, L, m + 1)
        uS = arc.invert(S)
        if pin:
            uS[::per] = breaks  # exactly the waypoints
        c1, c2, c0 = curve(uS, 1), curve(uS, 2), curve(uS, 0)
        sp2 = np.sum(c1 * c1, axis=1)[:, None]
        t = c1 / np.sqrt(sp2)
        dd = (c2 - np.sum(c2 * t, axis=1)[:, None] * t) / sp2  # d2r/ds2 = (c'' - (c'' . t) t) / |c'|^2
        if closed:
            c0[-1], t[-1], dd[-1] = c0[0], t[0], dd[0]
        coef = np.zeros((m, _DEGREE + 1, c0.shape[1]))
        for i in range(m):
            h = S[i + 1] - S[i]
            ss = S[i] + h * nodes
            pts = curve(arc.invert(ss), 0)
            coef[i] = _hermite_fit(nodes, pts, [c0[i], h * t[i], h * h * dd[i], c0[i + 1], h * t[i + 1],
                                                h * h * dd[i + 1]])
        pp = _Pieces(S, coef)
        check = np.linspace(0.0, 1.0, 9)[:-1]
        grid = (S[:-1, None] + np.diff(S)[:, None] * check).ravel()
        err = np.abs(np.linalg.norm(pp(grid, 1), axis=1) - 1.0)
        if err.max() <= _SPEED_TOL:
            return pp, arc.at_breaks
        if fixed or m > 100_000:
            break
        m *= 2
    assert pp is not None
    k = int(np.argmax(err))
    s_k = float(grid[k])
    point = ", ".join(f"{v:.6g}" for v in pp(s_k))
    more = f"; give more than pieces = {m}" if fixed else ""
    raise PathError(
        f"path {name!r}: could not parametrize the spline by arc length near theta = {s_k:.6g} (point ({point})): "
        f"| |dr/dtheta| - 1 | = {err[k]:.2g}; the curve turns too sharply there; the points probably run back "
        f"over themselves{more}"
    )


@functools.lru_cache(maxsize=32)
def _pieces_function(dim: int, pieces: int) -> ca.Function:
    """``r(theta, breaks, coefficients)`` of :class:`_Pieces` as a CasADi SX function: one
    per size, so that every path of that size gives the same code (its numbers are inputs)."""
    D = _DEGREE
    th, b = ca.SX.sym("theta"), ca.SX.sym("breaks", pieces + 1)
    c = ca.SX.sym("c", pieces * (D + 1) * dim)
    per = (D + 1) * dim
    block = [c[i * per : (i + 1) * per] for i in range(pieces)]  # piece i: coefficient j of output k at j dim + k
    sel = select_piece(th, b, [ca.vertcat(blk, b[i], b[i + 1] - b[i]) for i, blk in enumerate(block)])
    coef = [sel[j * dim : (j + 1) * dim] for j in range(D + 1)]
    sig = (th - sel[per]) / sel[per + 1]
    p = coef[D]
    for j in reversed(range(D)):  # Horner
        p = p * sig + coef[j]
    first, last = block[0], block[pieces - 1]
    p1 = sum((last[j * dim : (j + 1) * dim] for j in range(D + 1)), ca.SX.zeros(dim))
    t1 = sum((j * last[j * dim : (j + 1) * dim] for j in range(1, D + 1)), ca.SX.zeros(dim)) / (b[pieces] - b[pieces - 1])
    t0 = first[dim : 2 * dim] / (b[1] - b[0])
    r = ca.if_else(th < b[0], first[:dim] + t0 * (th - b[0]), ca.if_else(th > b[pieces], p1 + t1 * (th - b[pieces]), p))
    return ca.Function(f"mpfc_pieces{dim}_{pieces}", [th, b, c], [r], ["theta", "breaks", "coefficients"], ["r"])


def kind(dim: int, pieces: int) -> str:
    """The path kind of ``pieces`` polynomial pieces in ``dim`` dimensions: paths of one kind share generated code."""
    return f"arc-length-poly{_DEGREE}-{dim}d-{pieces}"


def casadi_path(pp: _Pieces, *, name: str) -> Path:
    """:class:`_Pieces` as an mpfc Path whose numbers (the breaks and coefficients) are its
    :class:`~mpfc.PathData`: parameters of generated code, the same code for the same size."""
    pieces, dim = pp.coefficients.shape[0], pp.coefficients.shape[2]
    fn = _pieces_function(dim, pieces)

    def evaluate(theta: Any, values: dict[str, Any]) -> Any:
        return fn(theta, _column(values["breaks"]), _column(values["coefficients"]))

    values = {"breaks": pp.breaks.copy(), "coefficients": pp.coefficients.ravel()}
    data = PathData(kind(dim, pieces), values, evaluate)
    return Path(lambda th: data.r(th), 0.0, pp.length, name=name, data=data)


def _column(v: Any) -> Any:
    """A CasADi column of a parameter slice (symbols) or of stored values (an array)."""
    return ca.DM(np.asarray(v, dtype=float).ravel()) if isinstance(v, np.ndarray) else v


@functools.lru_cache(maxsize=32)
def _heading_function(pieces: int) -> ca.Function:
    """``(theta, breaks, coefficients, reference) -> (x, y, heading)`` for the planar paths of
    :func:`_pieces_function`: the heading ``phi_i + atan2(e_i x r', e_i . r')`` with a constant
    reference angle ``phi_i`` per piece (exact and continuous while ``phi_i`` is within pi of
    the tangent angle; derivatives exact, as ``phi_i`` does not depend on theta)."""
    r_fn = _pieces_function(2, pieces)
    th, b = ca.SX.sym("theta"), ca.SX.sym("breaks", pieces + 1)
    c = ca.SX.sym("c", pieces * (_DEGREE + 1) * 2)
    phi = ca.SX.sym("phi", pieces)
    r = r_fn(th, b, c)
    d = ca.jacobian(r, th)
    ref = select_piece(th, b, [phi[i] for i in range(pieces)])
    co, si = ca.cos(ref), ca.sin(ref)
    heading = ref + ca.atan2(co * d[1] - si * d[0], co * d[0] + si * d[1])
    return ca.Function(f"mpfc_pieces_heading_{pieces}", [th, b, c, phi], [ca.vertcat(r, heading)],
                       ["theta", "breaks", "coefficients", "heading_reference"], ["r"])


def with_heading(path2d: Path, label: str) -> Path:
    """:func:`mpfc.with_heading` of a planar parametric path: the reference angles are data too (the
    unwrapped tangent angle at each piece's middle), so that the 3-D path keeps its size."""
    assert path2d.data is not None
    b = np.asarray(path2d.data.values["breaks"], dtype=float)
    pieces = b.size - 1
    fine = (b[:-1, None] + np.diff(b)[:, None] * np.linspace(0.0, 1.0, 33)).ravel()
    phi = np.unwrap(np.asarray(path2d.heading(fine), dtype=float)).reshape(pieces, 33)
    ref = phi[:, 16]
    off = np.abs(phi - ref[:, None])
    worst = int(np.argmax(off.max(axis=1)))
    if off[worst].max() > math.pi / 2:
        raise PathError(
            f"path {path2d.name!r}: the heading turns by more than 90 deg from the middle of piece {worst} "
            f"(theta in [{b[worst]:.6g}, {b[worst + 1]:.6g}]); give the path more pieces"
        )
    fn = _heading_function(pieces)

    def evaluate(theta: Any, values: dict[str, Any]) -> Any:
        return fn(theta, _column(values["breaks"]), _column(values["coefficients"]),
                  _column(values["heading_reference"]))

    values = {**path2d.data.values, "heading_reference": ref}
    data = PathData(f"{path2d.data.kind}-heading", values, evaluate)
    return Path(lambda th: data.r(th), path2d.theta_start, path2d.theta_end, name=label, data=data)
