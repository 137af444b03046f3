"""Paths from waypoints and measured samples: C2 cubic splines parametrized by arc length.

The fit is done with SciPy, the path handed to the OCP is a CasADi B-spline:

1. the points (consecutive duplicates removed) get the chord-length parameter ``u``;
2. a parametric cubic spline ``c(u)`` passes through them (``scipy.interpolate.CubicSpline``,
   not-a-knot or periodic) or, with ``smoothing > 0``, near them (FITPACK's ``splprep`` with
   ``s = n * smoothing**2``, refitted once with ``u`` = the arc length of each point's foot on a
   three times smoother first fit, so that ``smoothing`` is the RMS distance of the points from
   the curve and noisy, unevenly spaced points do not make the fit stall and turn sharply);
3. ``c`` is resampled at points equally spaced in arc length ``s`` (at least four per spline
   piece, more where it bends; the waypoints themselves are samples), by Gauss-Legendre
   quadrature of ``|c'(u)|`` and Newton's method for ``u(s)``;
4. a clamped cubic B-spline in ``s`` interpolates those samples (``make_interp_spline``; a
   periodic one, converted exactly to clamped form, for closed paths) and becomes a
   ``casadi.Function.bspline``: evaluated and differentiated (jacobian, hessian) by CasADi
   inside the SX graph of the OCP as a call node.

The resampling is refined until ``| |dr/ds| - 1 | <= 1e-4`` on a check grid, so theta is
the distance travelled along the path. Outside ``[0, L]`` the path continues along its end
tangents (C1), so OCP iterates that step slightly past an end see a well-defined path.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError, PathError
from mpfc.paths import polynomial as _pp
from mpfc.paths.path import Path
from mpfc.paths.points_file import read_points_csv

__all__ = ["waypoint_path", "sample_path", "with_heading", "max_curvature"]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_SPEED_TOL = 1e-4  # accepted deviation of |dr/ds| from 1
_TURN_STEP = 0.05  # rad: largest tangent turn between two arc-length samples
_MIN_PER_PIECE = 4


# -- input checks ------------------------------------------------------------------------------


def _clean_points(name: str, value: Any, *, closed: bool) -> np.ndarray:
    """(n, 2|3) finite array with consecutive duplicates (and a repeated closing point) removed."""
    try:
        pts = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name}: expected an (n, 2) or (n, 3) array of numbers, got {value!r}") from exc
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ConfigurationError(
            f"{name}: expected an (n, 2) or (n, 3) array of 2-D or 3-D points, got shape {pts.shape}"
        )
    bad = ~np.isfinite(pts)
    if bad.any():
        i, j = np.unravel_index(int(np.argmax(bad)), pts.shape)
        raise ConfigurationError(f"{name}: expected finite numbers, got {pts[i, j]} in point {i} (column {j})")
    if pts.shape[0]:
        scale = max(1.0, float(np.abs(pts).max()))
        keep = np.ones(pts.shape[0], dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12 * scale
        pts = pts[keep]
        if closed and pts.shape[0] > 1 and np.linalg.norm(pts[-1] - pts[0]) <= 1e-12 * scale:
            pts = pts[:-1]
    need = 3 if closed else 2
    if pts.shape[0] < need:
        kind = "a closed" if closed else "an open"
        raise ConfigurationError(
            f"{name}: expected at least {need} distinct points for {kind} path, got {pts.shape[0]} "
            "(after removing consecutive duplicates)"
        )
    return pts


def _chord_parameter(name: str, pts: np.ndarray) -> np.ndarray:
    """Cumulative chord length; must be strictly increasing (the monotone-parameter check)."""
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(steps)])
    dead = np.diff(u) <= 0
    if dead.any():  # unreachable after duplicate removal; kept as the stated invariant
        k = int(np.argmax(dead))
        raise ConfigurationError(
            f"{name}: the arc length does not increase from point {k} to point {k + 1} ({pts[k].tolist()})"
        )
    return u


def _smoothing(value: Any) -> float:
    return val.scalar("smoothing", value, nonnegative=True)


def _parametric_options(parametric: Any, pieces: Any) -> dict[str, Any]:
    if not isinstance(parametric, bool):
        raise ConfigurationError(f"parametric: expected True or False, got {parametric!r}")
    if pieces is not None and not parametric:
        raise ConfigurationError("pieces: only a parametric path (parametric=True) has pieces")
    return {"parametric": parametric, "pieces": None if pieces is None else val.integer("pieces", pieces, minimum=1)}


# -- the parametric fit c(u) ---------------------------------------------------------------------


Curve = Callable[[np.ndarray, int], np.ndarray]


def _parametric_fit(
    name: str, pts: np.ndarray, *, closed: bool, smoothing: float, label: str
) -> tuple[Curve, np.ndarray]:
    """``c(u, nu)`` (rows = points) and its breakpoints (the waypoints' u, or the spline knots)."""
    from scipy.interpolate import CubicSpline

    data = np.vstack([pts, pts[:1]]) if closed else pts
    u = _chord_parameter(name, data)
    if smoothing == 0.0:
        bc = "periodic" if closed else "not-a-knot"
        cs = CubicSpline(u, data, bc_type=bc)
        return (lambda x, nu: cs(x, nu)), u
    if data.shape[0] < 4 + int(closed):
        raise ConfigurationError(f"{name}: smoothing > 0 needs at least 4 distinct points, got {pts.shape[0]}")
    # parameter correction: the chord lengths of noisy points overstate the progress between
    # close points, which makes a fit slow down and turn sharply there; so fit first with a
    # three times larger smoothing, then refit with the arc length of each point's foot on it
    rough, knots = _smoothing_fit(data, u, 3.0 * smoothing, closed)
    # samples out of order make even the smoother fit turn back within a few noise widths
    _check_reversal(
        label,
        rough,
        knots,
        data,
        20.0 * smoothing,
        f"the {name} must be ordered along the path (a turn back this tight, within {20 * smoothing:.3g}, "
        "cannot be told from samples out of order)",
    )
    u = _foot_parameter(name, rough, data, u, 3.0 * smoothing, closed)
    return _smoothing_fit(data, u, smoothing, closed)


def _smoothing_fit(data: np.ndarray, u: np.ndarray, smoothing: float, closed: bool) -> tuple[Curve, np.ndarray]:
    from scipy.interpolate import splev, splprep

    # smoothing is the RMS distance of the points from the curve: FITPACK's s is the sum of squares
    s = data.shape[0] * smoothing**2
    (tck, _), _, ier, msg = splprep(list(data.T), u=u, s=s, k=3, per=int(closed), full_output=1, quiet=1)
    if ier > 0:
        raise ConfigurationError(
            f"smoothing: no smoothing spline fits with smoothing = {smoothing:g}, probably below the noise of the "
            f"points; try a larger value (FITPACK: {' '.join(str(msg).split())})"
        )
    knots = np.unique(tck[0][(tck[0] >= u[0]) & (tck[0] <= u[-1])])
    return (lambda x, nu: np.asarray(splev(x, tck, der=nu)).T.reshape(np.size(x), -1)), knots


def _foot_parameter(
    name: str, curve: Curve, data: np.ndarray, u: np.ndarray, smoothing: float, closed: bool
) -> np.ndarray:
    """Arc length along ``curve`` of each point's closest point (Newton from its parameter u).

    The monotone-parameter check: a point whose foot lies behind the previous point's by more
    than the noise allows (3 * smoothing) is out of order, and rejected.
    """
    t = u.copy()
    for _ in range(12):
        diff = curve(t, 0) - data
        d1, d2 = curve(t, 1), curve(t, 2)
        g = np.sum(diff * d1, axis=1)
        h = np.sum(d1 * d1, axis=1) + np.sum(diff * d2, axis=1)
        h = np.where(h > 0, h, np.sum(d1 * d1, axis=1) + 1e-300)
        t = np.clip(t - g / h, u[0], u[-1])
    if closed:
        t[0], t[-1] = u[0], u[-1]
    lengths = np.concatenate([[0.0], _integral(curve, np.minimum(t[:-1], t[1:]), np.maximum(t[:-1], t[1:]))])
    step = np.sign(np.diff(t, prepend=t[0])) * lengths
    s = np.cumsum(step)
    back = np.maximum.accumulate(s) - s
    k = int(np.argmax(back))
    if back[k] > 3 * smoothing:
        point = ", ".join(f"{v:.6g}" for v in data[k])
        raise PathError(
            f"{name}: the arc length does not increase at point {k} ({point}): it lies {back[k]:.3g} behind an "
            "earlier point along the smoothed curve; the samples must be ordered along the path"
        )
    s = np.maximum.accumulate(s)
    tiny = 1e-9 * max(float(s[-1]), 1e-300)
    return s + tiny * np.arange(s.size)  # strictly increasing


def _speed(curve: Curve, u: np.ndarray) -> np.ndarray:
    return np.linalg.norm(curve(u, 1), axis=1)


def _integral(curve: Curve, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Arc length of c on each [a_i, b_i] (8-point Gauss-Legendre)."""
    mid, half = (a + b) / 2, (b - a) / 2
    nodes = mid[:, None] + half[:, None] * _GL_X
    return half * (_speed(curve, nodes.ravel()).reshape(nodes.shape) @ _GL_W)


class _ArcLength:
    """Arc length s(u) of a curve and its inverse u(s) (quadrature and safeguarded Newton)."""

    def __init__(self, curve: Curve, breaks: np.ndarray) -> None:
        self.curve = curve
        self.breaks = breaks
        q = 4  # sub-intervals per piece of the fine grid, then bisected where quadrature needs it
        fine = np.concatenate(
            [np.linspace(breaks[i], breaks[i + 1], q + 1)[:-1] for i in range(breaks.size - 1)] + [breaks[-1:]]
        )
        for _ in range(40):
            a, b = fine[:-1], fine[1:]
            mid = (a + b) / 2
            whole = _integral(curve, a, b)
            halves = _integral(curve, a, mid) + _integral(curve, mid, b)
            bad = np.abs(whole - halves) > 1e-13 * max(float(halves.sum()), 1e-300) + 1e-15
            if not bad.any():
                break
            fine = np.sort(np.concatenate([fine, mid[bad]]))
        self.fine = fine
        self.S = np.concatenate([[0.0], np.cumsum(_integral(curve, fine[:-1], fine[1:]))])
        self.at_breaks = self.S[np.searchsorted(fine, breaks)]
        self.length = float(self.S[-1])

    def initial_grid(self) -> np.ndarray:
        """Arc lengths to sample: the breaks, and per piece enough points for length and bending."""
        f, sb = self.fine, self.at_breaks
        nodes = (f[:-1, None] + (f[1:] - f[:-1])[:, None] * (_GL_X + 1) / 2).ravel()
        d1, d2 = self.curve(nodes, 1), self.curve(nodes, 2)
        sp = np.linalg.norm(d1, axis=1)
        cross = np.sqrt(np.maximum(np.sum(d1 * d1, 1) * np.sum(d2 * d2, 1) - np.sum(d1 * d2, 1) ** 2, 0.0))
        first = np.searchsorted(f, self.breaks[:-1]) * _GL_X.size  # first node of each piece
        kappa = np.maximum.reduceat(cross / np.maximum(sp, 1e-300) ** 3, first)
        pieces = np.diff(sb)
        h = self.length / max(400, 8 * pieces.size)
        m = np.maximum.reduce(
            [
                np.full(pieces.size, _MIN_PER_PIECE),
                np.ceil(pieces / h).astype(int),
                np.ceil(pieces * np.minimum(kappa, 1e12) / _TURN_STEP).astype(int),
            ]
        )
        m = np.minimum(m, 10_000)
        return np.concatenate([sb[i] + pieces[i] * np.arange(m[i]) / m[i] for i in range(pieces.size)] + [sb[-1:]])

    def invert(self, s: np.ndarray) -> np.ndarray:
        """u(s) for an array of arc lengths in [0, L]; exact at the breaks."""
        S, fine, curve = self.S, self.fine, self.curve
        j = np.clip(np.searchsorted(S, s, side="right") - 1, 0, fine.size - 2)
        a0 = fine[j]
        lo, hi = fine[j].copy(), fine[j + 1].copy()
        span = S[j + 1] - S[j]
        uu = lo + np.where(span > 0, (s - S[j]) / np.where(span > 0, span, 1.0), 0.0) * (hi - lo)
        tol = 1e-13 * max(self.length, 1.0)
        for _ in range(60):
            f = S[j] + _integral(curve, a0, uu) - s
            done = np.abs(f) <= tol
            if done.all():
                break
            lo = np.where(f < 0, uu, lo)
            hi = np.where(f > 0, uu, hi)
            new = uu - f / np.maximum(_speed(curve, uu), 1e-300)
            new = np.where((new <= lo) | (new >= hi), (lo + hi) / 2, new)
            uu = np.where(done, uu, new)
        k = np.searchsorted(s, self.at_breaks)  # pin the breaks (the waypoints) exactly
        k = np.clip(k, 0, s.size - 1)
        hit = np.abs(s[k] - self.at_breaks) <= tol
        uu[k[hit]] = self.breaks[hit]
        return uu


def _arc_length_bspline(curve: Curve, breaks: np.ndarray, *, closed: bool, name: str) -> tuple[Any, np.ndarray]:
    """A clamped cubic scipy BSpline b(s), s in [0, L], with ``|b'(s)|`` = 1 within _SPEED_TOL.

    Also returns the arc lengths of the breaks (where the waypoints are, for an interpolation).

    Samples equally spaced in arc length are interpolated; intervals where the speed of the
    interpolant is off by more than the tolerance are split in four, until none is.
    """
    from scipy.interpolate import make_interp_spline

    arc = _ArcLength(curve, breaks)
    s = arc.initial_grid()
    fractions = np.array([0.25, 0.5, 0.75])
    for _ in range(8):
        uu = arc.invert(s)
        pts = curve(uu, 0)
        d = curve(uu, 1)
        tang = d / np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
        if closed:
            pts[-1] = pts[0]
            per = make_interp_spline(s, pts, k=3, bc_type="periodic")
            d0 = per(s[0], 1)
            b = make_interp_spline(s, pts, k=3, bc_type=([(1, d0)], [(1, d0)]))
        else:
            b = make_interp_spline(s, pts, k=3, bc_type=([(1, tang[0])], [(1, tang[-1])]))
        check = s[:-1, None] + np.diff(s)[:, None] * fractions
        err = np.abs(np.linalg.norm(b(check.ravel(), 1), axis=1) - 1.0).reshape(check.shape).max(axis=1)
        err = np.maximum(err, np.abs(np.linalg.norm(b(s[:-1], 1), axis=1) - 1.0))
        bad = err > _SPEED_TOL
        if not bad.any():
            return b, arc.at_breaks
        if s.size > 2_000_000:
            break
        s = np.sort(np.concatenate([s, check[bad].ravel()]))
    k = int(np.argmax(err))
    point = ", ".join(f"{v:.6g}" for v in b(s[k]))
    raise PathError(
        f"path {name!r}: could not parametrize the spline by arc length near theta = {s[k]:.6g} (point ({point})): "
        f"| |dr/dtheta| - 1 | = {err[k]:.2g}; the curve turns too sharply there (curvature "
        f"{float(np.max(_curvature(b, s[max(k - 2, 0) : k + 3]))):.3g}); the points probably run back over themselves"
    )


def _curvature(b: Any, s: np.ndarray) -> np.ndarray:
    d1, d2 = b(s, 1), b(s, 2)
    cross = np.sqrt(np.maximum(np.sum(d1 * d1, 1) * np.sum(d2 * d2, 1) - np.sum(d1 * d2, 1) ** 2, 0.0))
    return cross / np.maximum(np.linalg.norm(d1, axis=1), 1e-300) ** 3


def _check_reversal(label: str, curve: Curve, breaks: np.ndarray, pts: np.ndarray, window: float, hint: str) -> None:
    """Reject a fitted c(u) that runs back over itself: the arc length stalls and reverses.

    On a fine grid, the unit tangent must not turn by more than 150 deg between neighbours
    nor within any stretch of arc length ``window`` (0: neighbours only), and the speed
    ``|c'(u)|`` must not vanish.
    """
    lengths = _integral(curve, breaks[:-1], breaks[1:])
    step = window / 4 if window > 0 else math.inf
    per = np.clip(np.ceil(lengths / step), 32, 20_000).astype(int) if window > 0 else np.full(lengths.size, 32)
    u = np.concatenate(
        [np.linspace(breaks[i], breaks[i + 1], per[i] + 1)[:-1] for i in range(breaks.size - 1)] + [breaks[-1:]]
    )
    d = curve(u, 1)
    sp = np.linalg.norm(d, axis=1)
    t = d / np.maximum(sp, 1e-300)[:, None]
    s = np.concatenate([[0.0], np.cumsum(_integral(curve, u[:-1], u[1:]))])
    limit = math.cos(math.radians(150.0))
    bad = np.zeros(u.size, dtype=bool)
    bad[:-1] = (sp[:-1] <= 1e-9 * max(sp.max(), 1e-300)) | (np.sum(t[:-1] * t[1:], axis=1) < limit)
    if window > 0:
        for shift in (1.0, 0.5):  # the tangent at s + window and s + window / 2
            jj = np.clip(np.searchsorted(s, s + shift * window, side="right") - 1, 0, u.size - 1)
            bad |= np.sum(t * t[jj], axis=1) < limit
    if bad.any():
        k = int(np.argmax(bad))
        p = curve(u[k : k + 1], 0)[0]
        near = int(np.argmin(np.linalg.norm(pts - p, axis=1)))
        point = ", ".join(f"{v:.6g}" for v in p)
        raise PathError(
            f"points: expected points ordered along the path, got a curve whose arc length does not increase "
            f"near theta = {s[k]:.6g} (point ({point}), near point {near} of the input of path {label!r}): it "
            f"turns back on itself there; {hint}"
        )


# -- CasADi ----------------------------------------------------------------------------------


def _casadi_path(b: Any, *, name: str) -> Path:
    """The scipy BSpline b(s), s in [0, L], as an mpfc Path differentiable by CasADi."""
    knots = np.asarray(b.t, dtype=float)
    coeffs = np.asarray(b.c, dtype=float)
    dim = coeffs.shape[1]
    length = float(knots[-1])
    raw = ca.Function.bspline(f"{_safe(name)}_bspline", [knots.tolist()], coeffs.ravel().tolist(), [3], dim)
    th_mx = ca.MX.sym("theta")
    # a call node in SX graphs (the B-spline node has no SX form); derivatives by CasADi
    spline = ca.Function(_safe(name), [th_mx], [raw(th_mx)], ["theta"], ["r"], {"never_inline": True})
    p0, t0 = b(0.0), b(0.0, 1)
    p1, t1 = b(length), b(length, 1)

    def r(theta: Any) -> Any:
        before = ca.DM(p0) + ca.DM(t0) * theta
        after = ca.DM(p1) + ca.DM(t1) * (theta - length)
        return ca.if_else(theta < 0, before, ca.if_else(theta > length, after, spline(theta)))

    return Path(r, 0.0, length, name=name)


def _safe(name: str) -> str:
    """A valid CasADi function name made from ``name`` (letters, digits, single underscores)."""
    out = re.sub(r"[^0-9A-Za-z]+", "_", name).strip("_")
    return f"path_{out}".rstrip("_") if not out or not out[0].isalpha() or out in ("null", "jac", "hess") else out


def _build(
    name: str, pts: np.ndarray, *, closed: bool, smoothing: float, label: str, tolerance: float | None,
    parametric: bool = False, pieces: int | None = None,
) -> Path:
    curve, breaks = _parametric_fit(name, pts, closed=closed, smoothing=smoothing, label=label)
    hint = "the points must be ordered along the path"
    if smoothing > 0:
        hint += f", and smoothing = {smoothing:g} not below their noise (try a larger one)"
    _check_reversal(label, curve, breaks, pts, 0.0, hint)
    if parametric:
        base = _pp.base_pieces(pts.shape[0] + int(closed), smoothing) if pieces is None else pieces
        b, at_breaks = _pp.arc_length_pieces(curve, _ArcLength(curve, breaks), breaks, closed=closed, name=label,
                                             pieces=base, fixed=pieces is not None, pin=smoothing == 0.0)
        path = _pp.casadi_path(b, name=label)
        grid = int(min(max(2001, 16 * b.t.size), 200_001))
    else:
        b, at_breaks = _arc_length_bspline(curve, breaks, closed=closed, name=label)
        path = _casadi_path(b, name=label)
        grid = int(min(max(2001, 4 * b.t.size), 200_001))  # resolve every spline piece
    path.check_regular(samples=grid)
    path.check_monotone(samples=grid)
    if tolerance is not None:
        _check_through(path, b, pts, tolerance, at_breaks[: pts.shape[0]] if smoothing == 0.0 else None)
    return path


def _check_through(path: Path, b: Any, pts: np.ndarray, tolerance: float, theta: np.ndarray | None) -> None:
    """Every input point within ``tolerance`` of the path (distance to a dense sampling, refined)."""
    from scipy.spatial import cKDTree

    if theta is not None:  # an interpolation: the points' own theta
        t = theta
    else:
        s = np.linspace(0.0, path.theta_end, max(4001, 20 * pts.shape[0]))
        tree = cKDTree(b(s))
        _, idx = tree.query(pts)
        t = s[idx]
    # refine by Newton steps on |b(s) - p|^2
    for _ in range(8):
        diff = b(t) - pts
        d1, d2 = b(t, 1), b(t, 2)
        g = np.sum(diff * d1, axis=1)
        h = np.sum(d1 * d1, axis=1) + np.sum(diff * d2, axis=1)
        t = np.clip(t - g / np.where(h > 0, h, 1.0), 0.0, path.theta_end)
    dist = np.linalg.norm(b(t) - pts, axis=1)
    k = int(np.argmax(dist))
    if dist[k] > tolerance:
        raise PathError(
            f"path {path.name!r}: point {k} ({', '.join(f'{v:.6g}' for v in pts[k])}) is {dist[k]:.3g} from the "
            f"path, more than tolerance = {tolerance:g} (nearest at {path._where(float(t[k]))})"
        )


# -- public constructors ---------------------------------------------------------------------


def waypoint_path(
    points: Sequence[Sequence[float]] | np.ndarray,
    *,
    closed: bool = False,
    smoothing: float = 0.0,
    name: str = "waypoints",
    tolerance: float | None = None,
    parametric: bool = False,
    pieces: int | None = None,
) -> Path:
    """A C2 cubic spline through (or near) 2-D or 3-D waypoints, theta = arc length.

    Parameters
    ----------
    points
        ``(n, 2)`` or ``(n, 3)`` array, in path order. Consecutive duplicates are removed (and,
        for ``closed``, a last point repeating the first); at least 2 distinct points (3 for a
        closed path) remain.
    closed
        A loop: the spline is periodic, continuous with its first and second derivatives
        where theta = L meets theta = 0 (at the first point).
    smoothing
        0 (default): the spline passes through every point (not-a-knot end conditions for an
        open path). ``> 0``: the smoothest cubic spline (FITPACK ``splprep``) whose
        root-mean-square distance from the points is ``smoothing`` (same unit as the points).
        For measurement noise of standard deviation ``sigma`` per coordinate, about
        ``1.1 * sigma * sqrt(d - 1)`` in ``d`` dimensions (the noise across the path); smaller
        values follow the noise, larger ones cut the corners.
    name
        Label of the path.
    tolerance
        Largest allowed distance from any point to the path; a point farther away raises
        :class:`~mpfc.PathError` naming it. Default: 1e-6 times max(1, the points' largest
        coordinate) when ``smoothing == 0``, unchecked otherwise.
    parametric
        False (default): one B-spline, its numbers constants of the generated code (a new path
        recompiles a compiled controller). True: C2 polynomial pieces (degree 7 in arc length)
        whose breaks and coefficients are :class:`~mpfc.PathData`, parameters of the code: a
        path with as many pieces reuses it (``Controller.update(path=...)``, a cache hit for a
        new controller). Each evaluation of such a path costs about 40 operations per piece
        in the OCP, so its code is larger and slower than a B-spline's.
    pieces
        With ``parametric``: the number of polynomial pieces, the size of the path's data in the
        code. Default: four per waypoint interval (``4 (n - 1)`` for ``n`` points, ``4 n`` for
        a closed path), or ``max(8, (n - 1) // 4)`` of equal arc length with smoothing; doubled
        until ``|r'(theta)|`` is within 1e-4 of 1. Given: exactly that many (for an
        interpolation a multiple of the waypoint intervals), or a :class:`~mpfc.PathError`.

    Returns
    -------
    Path
        ``r(theta)`` on ``[0, L]`` with ``L`` the arc length, ``|r'(theta)| = 1`` within 1e-4,
        made of a CasADi B-spline (differentiable inside the OCP).
    """
    pts = _clean_points("points", points, closed=bool(closed))
    smooth = _smoothing(smoothing)
    if tolerance is None:
        tol = 1e-6 * max(1.0, float(np.abs(pts).max())) if smooth == 0.0 else None
    else:
        tol = val.scalar("tolerance", tolerance, positive=True)
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"name: expected a non-empty string, got {name!r}")
    return _build("points", pts, closed=bool(closed), smoothing=smooth, label=name, tolerance=tol,
                  **_parametric_options(parametric, pieces))


def sample_path(
    samples: Sequence[Sequence[float]] | np.ndarray | str | os.PathLike[str],
    *,
    smoothing: float,
    closed: bool = False,
    name: str = "samples",
    parametric: bool = False,
    pieces: int | None = None,
) -> Path:
    """A smooth arc-length path from measured points (noisy, unevenly spaced, with duplicates).

    Parameters
    ----------
    samples
        ``(n, 2)`` or ``(n, 3)`` array in path order, or the name of a CSV file with columns
        ``x, y[, z]`` (a header row is optional; with one, the columns named x, y, z are used).
    smoothing
        Root-mean-square distance (same unit as the samples) of the samples from the
        smoothest spline that is fitted: about ``1.1 * sigma * sqrt(d - 1)`` for noise of
        standard deviation ``sigma`` per coordinate in ``d`` dimensions; 0 interpolates.
        See :func:`waypoint_path`.
    closed, name, parametric, pieces
        As in :func:`waypoint_path`.

    The parameter must advance: samples that run back over the path (out of order) are
    rejected with a :class:`~mpfc.PathError` naming the place. Use :func:`max_curvature` for
    the curvature of the result.
    """
    if isinstance(samples, (str, os.PathLike)):
        samples = read_points_csv("samples", samples)
    pts = _clean_points("samples", samples, closed=bool(closed))
    smooth = _smoothing(smoothing)
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"name: expected a non-empty string, got {name!r}")
    return _build("samples", pts, closed=bool(closed), smoothing=smooth, label=name, tolerance=None,
                  **_parametric_options(parametric, pieces))


def max_curvature(path: Path, samples: int = 2001) -> tuple[float, float]:
    """Largest curvature of ``path`` (1/m) and the theta where it occurs.

    Searched on ``samples`` equally spaced theta values and refined near the largest.
    """
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")
    val.integer("samples", samples, minimum=3)
    return path._peak(path.curvature, samples)


def with_heading(path2d: Path, name: str | None = None) -> Path:
    """The 3-D path (x, y, heading) of a planar path, for states like a unicycle's or a car's.

    The heading is ``atan2(y', x')`` made continuous along the whole path (no 2 pi jumps):
    it is computed as ``phi_k + atan2(t x e_k, t . e_k)`` with a piecewise-constant
    reference direction ``e_k = (cos phi_k, sin phi_k)`` that stays within 3 pi / 8 of the
    tangent, which is exact and keeps the CasADi derivatives exact (d heading / dtheta is
    the signed curvature times ``|r'|``).
    """
    if not isinstance(path2d, Path) or path2d.dim != 2:
        what = f"dimension {path2d.dim}" if isinstance(path2d, Path) else type(path2d).__name__
        raise ConfigurationError(f"path2d: expected a 2-D mpfc.Path, got {what}")
    label = f"{path2d.name}_heading" if name is None else name
    if not isinstance(label, str) or not label:
        raise ConfigurationError(f"name: expected a non-empty string, got {name!r}")
    path2d.check_regular()
    if path2d.data is not None and path2d.data.kind.startswith(_pp.kind(2, 0).rsplit("-", 1)[0] + "-"):
        return _pp.with_heading(path2d, label)
    count, previous = 2001, math.inf
    while True:
        th = path2d.samples(count)
        phi = np.unwrap(np.asarray(path2d.heading(th)))
        steps = np.abs(np.diff(phi))
        k = int(np.argmax(steps))
        if steps[k] <= math.pi / 8:
            break
        if steps[k] > 0.5 * previous or count > 500_000:  # does not shrink with the grid: a jump
            raise PathError(
                f"path {path2d.name!r}: the heading jumps by {math.degrees(steps[k]):.1f} deg at "
                f"{path2d._where(float(th[k]))}: a sharp corner has no continuous heading; round it "
                "first (e.g. mpfc.paths.segments.polyline(..., corner_radius=...))"
            )
        count, previous = 4 * count - 3, float(steps[k])
    level = np.round(phi / (math.pi / 2))
    change = np.flatnonzero(np.diff(level))
    tval = ((th[change] + th[change + 1]) / 2).tolist()
    ref = [float(level[0])] + [float(level[i + 1]) for i in change]
    ref = [v * math.pi / 2 for v in ref]

    def r(theta: Any) -> Any:
        d = path2d.dr(theta)
        phi_ref = ca.pw_const(theta, ca.DM(tval), ca.DM(ref)) if tval else ca.DM(ref[0])
        c, s = ca.cos(phi_ref), ca.sin(phi_ref)
        rel = ca.atan2(c * d[1] - s * d[0], c * d[0] + s * d[1])
        return ca.vertcat(path2d.r(theta), phi_ref + rel)

    return Path(r, path2d.theta_start, path2d.theta_end, name=label)
