"""Waypoint and sample paths (mpfc.paths.splines): arc length, interpolation, seams, curvature, noise."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.paths import splines

WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.2], [2.0, 1.0], [2.5, 2.5], [2.0, 4.0], [0.0, 4.5]])


def circle_points(n: int = 40, radius: float = 2.0, center=(1.0, -0.5)) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.c_[center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)]


def speed_deviation(path: mpfc.Path, count: int = 5001) -> float:
    th = path.samples(count)
    return float(np.abs(np.linalg.norm(path.tangent(th), axis=1) - 1.0).max())


@pytest.fixture(scope="module")
def open_path() -> mpfc.Path:
    return splines.waypoint_path(WAYPOINTS, name="open")


@pytest.fixture(scope="module")
def circle() -> mpfc.Path:
    return splines.waypoint_path(circle_points(), closed=True, name="circle")


# -- arc length -----------------------------------------------------------------------------


def test_open_spline_is_parametrized_by_arc_length(open_path):
    assert open_path.theta_start == 0.0
    assert speed_deviation(open_path) <= 1e-3
    # theta is the distance travelled: the length of a fine polyline through the path
    pts = open_path(open_path.samples(20001))
    assert open_path.theta_end == pytest.approx(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum(), rel=1e-6)


def test_closed_and_3d_splines_are_parametrized_by_arc_length(circle):
    assert speed_deviation(circle) <= 1e-3
    t = np.linspace(0, 4 * np.pi, 30)
    helix = splines.waypoint_path(np.c_[np.cos(t), np.sin(t), 0.3 * t], name="helix")
    assert helix.dim == 3
    assert speed_deviation(helix) <= 1e-3


def test_collinear_waypoints_give_the_straight_line():
    path = splines.waypoint_path([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    assert path.theta_end == pytest.approx(3.0, abs=1e-9)
    th = path.samples(101)
    np.testing.assert_allclose(path(th), np.c_[th, np.zeros_like(th)], atol=1e-9)


# -- through the points -----------------------------------------------------------------------


@pytest.mark.parametrize("closed", [False, True])
def test_spline_passes_through_its_waypoints(closed):
    pts = WAYPOINTS if not closed else circle_points(12) + 0.1 * np.sin(np.arange(12))[:, None]
    path = splines.waypoint_path(pts, closed=closed)
    proj = mpfc.Projector(path, grid=4001)
    assert max(proj.distance(p) for p in pts) <= 1e-6
    np.testing.assert_allclose(path(0.0), pts[0], atol=1e-12)
    if not closed:
        np.testing.assert_allclose(path(path.theta_end), pts[-1], atol=1e-9)


def test_consecutive_duplicates_are_removed():
    doubled = np.repeat(WAYPOINTS, [1, 2, 1, 3, 1, 1], axis=0)
    a = splines.waypoint_path(WAYPOINTS)
    b = splines.waypoint_path(doubled)
    assert b.theta_end == pytest.approx(a.theta_end, rel=1e-12)
    th = a.samples(201)
    np.testing.assert_allclose(b(th), a(th), atol=1e-12)


def test_smoothing_spline_stays_near_its_waypoints_within_tolerance():
    rng = np.random.default_rng(3)
    pts = WAYPOINTS + rng.normal(0.0, 0.02, WAYPOINTS.shape)
    dense = splines.waypoint_path(
        np.vstack([pts[i] + (pts[i + 1] - pts[i]) * f for i in range(5) for f in (0, 0.5)] + [pts[-1:]]),
        smoothing=0.05,
        tolerance=0.2,
    )
    assert speed_deviation(dense) <= 1e-3
    with pytest.raises(mpfc.PathError, match=r"point \d+ .* more than tolerance = 0.001"):
        splines.waypoint_path(pts, smoothing=0.05, tolerance=1e-3)


# -- closed seam --------------------------------------------------------------------------------


def test_closed_path_is_c2_at_the_seam(circle):
    a, b = circle.theta_start, circle.theta_end
    np.testing.assert_allclose(circle(a), circle(b), atol=1e-12)
    np.testing.assert_allclose(circle.tangent(a), circle.tangent(b), atol=1e-9)
    np.testing.assert_allclose(circle.second_derivative(a), circle.second_derivative(b), atol=1e-7)
    # and across it: one-sided values just inside both ends agree to first order
    h = 1e-6
    np.testing.assert_allclose(circle(b - h), circle(a) - h * circle.tangent(a), atol=1e-10)


def test_closed_path_needs_three_points():
    with pytest.raises(mpfc.ConfigurationError, match="points: expected at least 3 distinct points"):
        splines.waypoint_path([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], closed=True)


# -- curvature and heading ------------------------------------------------------------------


def test_curvature_of_a_waypoint_circle_is_one_over_r(circle):
    k = circle.curvature(circle.samples(4001))
    np.testing.assert_allclose(k, 0.5, rtol=0.01)
    kmax, where = splines.max_curvature(circle)
    assert kmax == pytest.approx(0.5, rel=0.01)
    assert circle.theta_start <= where <= circle.theta_end
    assert circle.theta_end == pytest.approx(4 * math.pi, rel=1e-3)


def test_heading_and_curvature_methods_on_an_analytic_path():
    # parabola y = x^2: curvature 2 at the vertex, heading atan(2x)
    path = mpfc.Path(lambda th: ca.vertcat(th, th**2), -1.0, 1.0)
    assert path.curvature(0.0) == pytest.approx(2.0, rel=1e-12)
    x = np.linspace(-1, 1, 7)
    np.testing.assert_allclose(path.curvature(x), 2 / (1 + 4 * x**2) ** 1.5, rtol=1e-12)
    np.testing.assert_allclose(path.heading(x), np.arctan(2 * x), atol=1e-12)
    # 3-D helix (cos t, sin t, c t): curvature 1 / (1 + c^2)
    helix = mpfc.Path(lambda t: ca.vertcat(ca.cos(t), ca.sin(t), 0.5 * t), 0.0, 5.0)
    np.testing.assert_allclose(helix.curvature(helix.samples(11)), 1 / 1.25, rtol=1e-12)


def test_with_heading_is_continuous_around_a_loop(circle):
    path = splines.with_heading(circle)
    assert path.dim == 3 and path.name == "circle_heading"
    th = path.samples(4001)
    heading = path(th)[:, 2]
    # counter-clockwise circle from angle 0: heading pi/2 + theta / R, one full turn, no jumps
    np.testing.assert_allclose(heading, np.pi / 2 + th / 2.0, atol=2e-3)
    assert np.abs(np.diff(heading)).max() < 0.01
    np.testing.assert_allclose(np.cos(heading), np.cos(circle.heading(th)), atol=1e-12)
    # CasADi derivative of the heading = signed curvature (|r'| = 1)
    np.testing.assert_allclose(path.tangent(th)[:, 2], 0.5, rtol=0.01)
    np.testing.assert_allclose(path(th)[:, :2], circle(th), atol=0)


def test_with_heading_rejects_non_planar_paths(circle):
    with pytest.raises(mpfc.ConfigurationError, match="path2d: expected a 2-D"):
        splines.with_heading(splines.with_heading(circle))


# -- CasADi differentiability ---------------------------------------------------------------


def test_derivatives_through_sx_and_mx_graphs(open_path):
    p = np.array([1.0, 1.0])
    for sym in (ca.SX, ca.MX):
        th = sym.sym("theta")
        d2 = ca.sumsqr(open_path.r(th) - p)
        g = ca.gradient(d2, th)
        h = ca.hessian(d2, th)[0]
        f = ca.Function("f", [th], [d2, g, h])
        for t0 in (0.3, 2.0, 4.1):
            val, grad, hess = (float(v) for v in f(t0))
            eps = 1e-5
            fp, fm = float(f(t0 + eps)[0]), float(f(t0 - eps)[0])
            assert grad == pytest.approx((fp - fm) / (2 * eps), rel=1e-6, abs=1e-8)
            gp, gm = float(f(t0 + eps)[1]), float(f(t0 - eps)[1])
            assert hess == pytest.approx((gp - gm) / (2 * eps), rel=1e-5, abs=1e-6)


def test_path_continues_along_its_end_tangents(open_path):
    L = open_path.theta_end
    np.testing.assert_allclose(open_path(-0.2), open_path(0.0) - 0.2 * open_path.tangent(0.0), atol=1e-12)
    np.testing.assert_allclose(open_path(L + 0.3), open_path(L) + 0.3 * open_path.tangent(L), atol=1e-12)


# -- samples ----------------------------------------------------------------------------------


def noisy_sine(seed: int = 0, sigma: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0.0, 6.0, 300))  # unevenly spaced
    clean = np.c_[x, np.sin(x)]
    noisy = clean + rng.normal(0.0, sigma, clean.shape)
    noisy = np.insert(noisy, [10, 50, 50], noisy[[10, 50, 50]], axis=0)  # duplicates
    return noisy, clean


def distance_to_sine(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    xs = np.linspace(-0.5, 6.5, 400001)
    return cKDTree(np.c_[xs, np.sin(xs)]).query(points)[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_samples_give_a_smooth_path_near_the_clean_curve(seed):
    noisy, _ = noisy_sine(seed)
    path = splines.sample_path(noisy, smoothing=0.012)
    # stated distance: within 0.02 (2 sigma) of the clean curve everywhere
    assert distance_to_sine(path(path.samples(4001))).max() <= 0.02
    assert speed_deviation(path) <= 1e-3
    kmax, _ = splines.max_curvature(path)
    assert 0.9 <= kmax <= 1.3  # the sine's maximum curvature is 1


def test_samples_from_a_csv_file_with_and_without_header(tmp_path):
    noisy, _ = noisy_sine(0)
    ref = splines.sample_path(noisy, smoothing=0.012)
    plain = tmp_path / "plain.csv"
    np.savetxt(plain, noisy, delimiter=",")
    named = tmp_path / "named.csv"
    with open(named, "w") as fh:
        fh.write("t,y,x\n")
        for k, (x, y) in enumerate(noisy):
            fh.write(f"{k},{float(y)!r},{float(x)!r}\n")
    th = ref.samples(101)
    for f in (plain, str(named)):
        path = splines.sample_path(f, smoothing=0.012)
        np.testing.assert_allclose(path(th), ref(th), atol=1e-9)


def test_bad_csv_rows_are_named(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("x,y\n0,0\n1,abc\n")
    with pytest.raises(mpfc.ConfigurationError, match=r"samples: line 3"):
        splines.sample_path(f, smoothing=0.01)
    with pytest.raises(mpfc.ConfigurationError, match="samples: cannot read"):
        splines.sample_path(tmp_path / "missing.csv", smoothing=0.01)


def test_closed_noisy_samples():
    rng = np.random.default_rng(7)
    a = np.sort(rng.uniform(0, 2 * np.pi, 300))
    noisy = np.c_[2 * np.cos(a), 2 * np.sin(a)] + rng.normal(0, 0.01, (300, 2))
    path = splines.sample_path(noisy, smoothing=0.011, closed=True)
    r = np.linalg.norm(path(path.samples(2001)), axis=1)
    assert np.abs(r - 2.0).max() <= 0.02
    np.testing.assert_allclose(path.tangent(0.0), path.tangent(path.theta_end), atol=1e-9)
    assert splines.max_curvature(path)[0] == pytest.approx(0.5, rel=0.2)


# -- argument errors ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("points", "match"),
    [
        ([[0.0, 0.0]], "points: expected at least 2"),
        ([[0.0, 0.0], [0.0, 0.0]], "points: expected at least 2"),
        ([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]], r"points: expected an \(n, 2\) or \(n, 3\)"),
        ([0.0, 1.0, 2.0], r"points: expected an \(n, 2\) or \(n, 3\)"),
        ([[0.0, 0.0], [1.0, math.nan]], "points: expected finite numbers"),
        ([[0.0, 0.0], [1.0, math.inf]], "points: expected finite numbers"),
        ("abc", "points: expected"),
    ],
)
def test_waypoint_errors_name_the_argument(points, match):
    with pytest.raises(mpfc.ConfigurationError, match=match):
        splines.waypoint_path(points)


def test_other_argument_errors():
    with pytest.raises(mpfc.ConfigurationError, match="smoothing"):
        splines.waypoint_path(WAYPOINTS, smoothing=-1.0)
    with pytest.raises(mpfc.ConfigurationError, match="tolerance"):
        splines.waypoint_path(WAYPOINTS, tolerance=0.0)
    with pytest.raises(mpfc.ConfigurationError, match="samples: expected at least 2"):
        splines.sample_path([[1.0, 2.0]], smoothing=0.1)
    with pytest.raises(mpfc.ConfigurationError, match="samples: smoothing > 0 needs at least 4"):
        splines.sample_path(WAYPOINTS[:3], smoothing=0.1)
    with pytest.raises(mpfc.ConfigurationError, match="path: expected an mpfc.Path"):
        splines.max_curvature(WAYPOINTS)
    with pytest.raises(TypeError):
        splines.sample_path(WAYPOINTS)  # smoothing is required  # type: ignore[call-arg]


def test_any_name_is_accepted():
    path = splines.waypoint_path(WAYPOINTS, name="track #1 (measured)")
    assert path.name == "track #1 (measured)"
    assert speed_deviation(path, 501) <= 1e-3
