"""Samples of the terminal region (rays from the path to its boundary) and of the region of interest."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpfc.analysis.stability._helpers import _cols
from mpfc.analysis.stability._setup import _Setup

__all__: list[str] = []


@dataclass(frozen=True)
class _Samples:
    x: np.ndarray
    theta: np.ndarray
    boundary: np.ndarray
    unbounded: bool
    base_inside: np.ndarray
    theta_base: np.ndarray


def _random_directions(rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
    d = rng.standard_normal((n, dim))
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)


def _sample_region(s: _Setup, count: int, rng: np.random.Generator, *, cap: float = 1e4,
                   boundary_fraction: float = 0.25) -> _Samples:
    """Samples of the effective terminal set: rays from the path state at random theta.

    theta is drawn uniformly on [theta_start, theta_end] (a tenth exactly at theta_end, a
    twentieth at theta_start);
    from the path state x_path(theta) a random direction (in the null space of dh/dx when the
    end is constrained onto the path) is followed to the set's boundary (doubling, then
    bisection), and a point is taken uniformly along the ray, or on the boundary for a
    ``boundary_fraction`` of the samples.
    """
    n_end = max(1, count // 10)
    n_start = count // 20
    theta = np.r_[np.full(n_end, s.te), np.full(n_start, s.ts), rng.uniform(s.ts, s.te, count - n_end - n_start)]
    base = s.path_states(theta)
    base_in = s.inside(base, theta)
    if s.ce_eq is not None:  # x - x_path must keep h(x) = r(theta): directions in the null space of H
        J = _cols(s.Jh, base)[0].reshape(count, s.nx, -1).transpose(0, 2, 1)
        d = _random_directions(rng, count, s.nx)
        Pn = np.eye(s.nx)[None] - np.einsum("nij,njk->nik", np.linalg.pinv(J), J)
        d = np.einsum("nij,nj->ni", Pn, d)
        nrm = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.where(nrm > 1e-9, d / np.maximum(nrm, 1e-300), 0.0)
        dim = max(1, s.nx - s.model.ny)
    else:
        d = _random_directions(rng, count, s.nx)
        dim = s.nx
    lo = np.zeros(count)
    hi = np.full(count, 1e-3)
    active = base_in & (np.linalg.norm(d, axis=1) > 0)
    grow = active.copy()
    while grow.any():
        ins = s.inside(base + hi[:, None] * d, theta)
        move = grow & ins
        lo = np.where(move, hi, lo)
        hi = np.where(move, hi * 4.0, hi)
        grow = move & (hi <= cap)
    unbounded = bool(np.any(active & (hi > cap)))
    if s.ce_ineq is None and s.ce_eq is None and s.level is None:  # the region is X itself: bounded iff X is
        unbounded = unbounded or not (np.isfinite(s.x_lb).all() and np.isfinite(s.x_ub).all())
    hi = np.minimum(hi, cap)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ins = s.inside(base + mid[:, None] * d, theta)
        lo = np.where(active & ins, mid, lo)
        hi = np.where(active & ~ins, mid, hi)
    boundary = rng.uniform(size=count) < boundary_fraction
    frac = np.where(boundary, 1.0, rng.uniform(size=count) ** (1.0 / dim))
    x = base + (lo * frac)[:, None] * d
    keep = base_in
    return _Samples(x[keep], theta[keep], boundary[keep] & (lo[keep] > 0), unbounded, base_in, theta)


def _roi(s: _Setup, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the region of interest: a box around the path, inputs in U."""
    th = np.linspace(s.ts, s.te, 101)
    xs = s.path_states(th)
    lo, hi = xs.min(axis=0), xs.max(axis=0)
    pad = 0.2 * (hi - lo) + 0.5
    lo = np.maximum(lo - pad, s.x_lb)
    hi = np.minimum(hi + pad, s.x_ub)
    X = lo + (hi - lo) * rng.uniform(size=(n, s.nx))
    ulo = np.where(np.isfinite(s.w_lb), s.w_lb, -10.0)
    uhi = np.where(np.isfinite(s.w_ub), s.w_ub, 10.0)
    W = ulo + (uhi - ulo) * rng.uniform(size=(n, s.nw))
    return np.column_stack([X, rng.uniform(s.ts, s.te, n)]), W
