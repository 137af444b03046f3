"""Projection speed on a long spline path. A script, not a test.

Builds a waypoint path with 1,000+ spline segments, then times ``Projector.project`` (the
projection of paper eq. 8a: grid search + one call of the unrolled Newton refinement) on
random points near the path, unconstrained and with a ``theta_min`` just behind the answer
as in the closed loop, and checks the answers against a brute-force search on a very fine
grid. Run::

    .venv/bin/python benchmarks/projection_speed.py [--waypoints 1200] [--points 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

import mpfc
from mpfc.paths import splines


def track(count: int, rng: np.random.Generator) -> np.ndarray:
    """A winding planar track: waypoints about 1 m apart whose heading wanders smoothly."""
    turn = np.convolve(rng.normal(0.0, 0.35, count), np.ones(5) / 5, mode="same")
    heading = np.cumsum(turn)
    steps = np.c_[np.cos(heading), np.sin(heading)] * rng.uniform(0.7, 1.3, count)[:, None]
    return np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])[:count]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--waypoints", type=int, default=1200)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    t0 = time.perf_counter()
    path = splines.waypoint_path(track(args.waypoints, rng), name="track")
    t_path = time.perf_counter() - t0
    theta_true = rng.uniform(0.0, path.theta_end, args.points)
    normal = path.tangent(theta_true) @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    points = path(theta_true) + normal * rng.uniform(-0.2, 0.2, args.points)[:, None]
    fine = path.samples(2_000_001)
    d_true, _ = cKDTree(path(fine)).query(points)
    print(
        f"path: {args.waypoints} waypoints ({args.waypoints - 1} spline segments), length {path.theta_end:.1f} m, "
        f"built in {t_path * 1e3:.0f} ms"
    )
    print(
        f"Projector.project over {args.points} random points within 0.2 m of the path "
        f"(checked against a brute-force search with spacing {fine[1] - fine[0]:.2g} m):"
    )
    for grid in (2001, 8 * (args.waypoints - 1) + 1, None):
        t0 = time.perf_counter()
        proj = mpfc.Projector(path, grid=grid)
        grid = proj.grid
        t_proj = time.perf_counter() - t0
        for p in points[:20]:  # warm-up
            proj.project(p)
        times, answers = [], []
        for p in points:
            t0 = time.perf_counter()
            answers.append(proj.project(p))
            times.append(time.perf_counter() - t0)
        times_c = []
        for p, th in zip(points, answers, strict=True):
            t0 = time.perf_counter()
            proj.project(p, theta_min=th - 0.5)
            times_c.append(time.perf_counter() - t0)
        d_found = np.linalg.norm(path(np.array(answers)) - points, axis=1)
        excess = d_found - d_true  # > 0: not the closest point
        us, us_c = np.array(times) * 1e6, np.array(times_c) * 1e6
        print(
            f"  grid {grid:5d} (built in {t_proj * 1e3:4.1f} ms): median {np.median(us):.0f} us "
            f"(p90 {np.percentile(us, 90):.0f}, max {us.max():.0f}); with theta_min: median "
            f"{np.median(us_c):.0f} us; not the closest point (> 1 mm): {int(np.sum(excess > 1e-3))}, "
            f"worst excess distance {max(excess.max(), 0.0):.2g} m"
        )


if __name__ == "__main__":
    main()
