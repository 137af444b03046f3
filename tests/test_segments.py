"""Composed paths (mpfc.paths.segments): lines, arcs, compose, polylines with rounded corners."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.paths import splines
from mpfc.paths.segments import Arc, Line, compose, polyline


def speed_deviation(path: mpfc.Path, count: int = 4001) -> float:
    th = path.samples(count)
    return float(np.abs(np.linalg.norm(path.tangent(th), axis=1) - 1.0).max())


def test_line_and_arc_geometry():
    line = Line([0.0, 0.0], [3.0, 4.0])
    assert line.length == pytest.approx(5.0)
    np.testing.assert_allclose(line.end_point, [3.0, 4.0])
    arc = Arc([1.0, 1.0], 2.0, -math.pi / 2, math.pi / 2)
    assert arc.length == pytest.approx(math.pi)
    np.testing.assert_allclose(arc.start_point, [1.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(arc.end_point, [3.0, 1.0], atol=1e-15)
    cw = Arc([0.0, 0.0], 1.0, math.pi / 2, -math.pi / 2)  # clockwise quarter from (0, 1) to (1, 0)
    np.testing.assert_allclose(cw.end_point, [1.0, 0.0], atol=1e-15)


def test_composed_path_is_one_arc_length_path():
    segs = [Line([0, 0], [1, 0]), Arc([1, 1], 1.0, -math.pi / 2, math.pi / 2), Line([2, 1], [2, 3])]
    path = compose(segs, name="hook")
    assert (path.theta_start, path.theta_end) == (0.0, pytest.approx(3 + math.pi / 2))
    assert path.name == "hook" and path.dim == 2
    assert speed_deviation(path) <= 1e-12
    np.testing.assert_allclose(path(1.0 + math.pi / 4), [1 + math.sin(math.pi / 4), 1 - math.cos(math.pi / 4)])
    np.testing.assert_allclose(path(path.theta_end), [2.0, 3.0], atol=1e-12)
    # tangent continuous at the joints (the arc is tangent to both lines)
    for t in (1.0, 1.0 + math.pi / 2):
        np.testing.assert_allclose(path.tangent(t - 1e-9), path.tangent(t + 1e-9), atol=1e-8)


def test_curvature_of_an_arc_path_is_one_over_r():
    path = compose([Arc([0.0, 0.0], 2.5, 0.3, 4.0)])
    k = path.curvature(path.samples(1001))
    np.testing.assert_allclose(k, 1 / 2.5, rtol=1e-9)
    assert splines.max_curvature(path)[0] == pytest.approx(0.4, rel=0.01)
    # the heading turns at 1/R along a counter-clockwise arc
    h = splines.with_heading(path)
    np.testing.assert_allclose(h.tangent(h.samples(101))[:, 2], 0.4, rtol=1e-9)


def test_compose_names_the_segment_that_does_not_meet():
    segs = [Line([0, 0], [1, 0]), Line([1, 0], [2, 0]), Line([2, 0.1], [3, 0])]
    with pytest.raises(mpfc.ConfigurationError, match=r"segments\[2\]: starts at .* segments\[1\] ends at"):
        compose(segs)
    with pytest.raises(mpfc.ConfigurationError, match=r"segments\[1\]: expected a 2-D segment"):
        compose([Line([0, 0], [1, 0]), Line([1, 0, 0], [2, 0, 0])])
    with pytest.raises(mpfc.ConfigurationError, match=r"segments\[0\]: expected a Line, an Arc or a SpatialArc"):
        compose([(0, 1)])
    with pytest.raises(mpfc.ConfigurationError, match="segments: expected a non-empty sequence"):
        compose([])


def test_segment_argument_errors():
    with pytest.raises(mpfc.ConfigurationError, match="end: expected a point different from start"):
        Line([1, 1], [1, 1])
    with pytest.raises(mpfc.ConfigurationError, match="end: expected a point with 2"):
        Line([1, 1], [1, 1, 1])
    with pytest.raises(mpfc.ConfigurationError, match="radius"):
        Arc([0, 0], 0.0, 0.0, 1.0)
    with pytest.raises(mpfc.ConfigurationError, match="sweep"):
        Arc([0, 0], 1.0, 0.0, 0.0)
    with pytest.raises(mpfc.ConfigurationError, match="center"):
        Arc([0, 0, 0], 1.0, 0.0, 1.0)


def test_sharp_polyline_goes_through_its_corners():
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 3.0]])
    path = polyline(pts)
    lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert path.theta_end == pytest.approx(lengths.sum())
    np.testing.assert_allclose(path(np.concatenate([[0.0], np.cumsum(lengths)])), pts, atol=1e-12)
    assert speed_deviation(path) <= 1e-12


def test_rounded_polyline_has_tangent_arcs_of_the_radius():
    pts = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])
    R = 0.5
    path = polyline(pts, corner_radius=R, name="table")
    # each 90 deg corner saves 2 R and adds a quarter circle
    assert path.theta_end == pytest.approx(11.0 - 2 * 2 * R + 2 * (math.pi / 2) * R)
    k = path.curvature(path.samples(4001))
    assert k.max() == pytest.approx(1 / R, rel=1e-9)
    assert set(np.round(k[(k > 1e-9) & (k < 1 / R - 1e-9)], 6)) == set()  # only 0 (lines) and 1/R (arcs)
    th = path.samples(4001)
    t = path.tangent(th)
    assert np.abs(np.diff(t, axis=0)).max() < 0.01  # C1: no kinks
    assert speed_deviation(path) <= 1e-12


def test_closed_rounded_polyline_starts_after_corner_0_and_closes():
    pts = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]
    path = polyline(pts, corner_radius=0.5, closed=True)
    np.testing.assert_allclose(path(0.0), [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(path(path.theta_end), path(0.0), atol=1e-12)
    np.testing.assert_allclose(path.tangent(path.theta_end), path.tangent(0.0), atol=1e-12)
    assert path.theta_end == pytest.approx(14.0 - 8 * 0.5 + 2 * math.pi * 0.5)
    sharp = polyline(pts, closed=True)
    assert sharp.theta_end == pytest.approx(14.0)
    np.testing.assert_allclose(sharp(sharp.theta_end), [0.0, 0.0], atol=1e-12)


def test_rounded_3d_polyline():
    path = polyline([[0, 0, 0], [1, 0, 0], [1, 1, 1]], corner_radius=0.2)
    assert path.dim == 3
    assert splines.max_curvature(path)[0] == pytest.approx(5.0, rel=1e-6)
    assert speed_deviation(path) <= 1e-12


def test_corner_radius_that_does_not_fit_names_the_corner():
    with pytest.raises(
        mpfc.ConfigurationError,
        match=r"corner_radius: 1 does not fit at corner 1 .*largest radius that fits there is 0.5",
    ):
        polyline([[0, 0], [1, 0], [1, 1], [2, 1]], corner_radius=1.0)
    with pytest.raises(mpfc.ConfigurationError, match=r"corner_radius: corner 1 .* turns back by 180 deg"):
        polyline([[0, 0], [1, 0], [0, 0]], corner_radius=0.1)
    with pytest.raises(mpfc.ConfigurationError, match="corner_radius"):
        polyline([[0, 0], [1, 0]], corner_radius=-1.0)
    with pytest.raises(mpfc.ConfigurationError, match="points: expected at least 2"):
        polyline([[0, 0]])


def test_composed_path_derivatives_in_casadi():
    path = polyline([[0, 0], [2, 0], [2, 2]], corner_radius=0.5)
    th = ca.SX.sym("theta")
    f = ca.Function("f", [th], [ca.hessian(ca.sumsqr(path.r(th)), th)[0]])
    # on the arc: |r|^2'' = 2 (|r'|^2 + r . r'') with |r'| = 1, r'' = -(r - c) / R^2
    t = 1.5 + 0.5 * math.pi / 4
    r, c = path(t), np.array([1.5, 0.5])
    expected = 2 * (1 + r @ (-(r - c) / 0.25))
    assert float(f(t)) == pytest.approx(expected, rel=1e-10)


def test_with_heading_rejects_a_sharp_corner():
    with pytest.raises(
        mpfc.PathError, match=r"heading jumps by 90\.0 deg at theta = 1\.99\d* \(point \(1\.99\d*, 0\)\)"
    ):
        splines.with_heading(polyline([[0, 0], [2, 0], [2, 2]]))
    rounded = splines.with_heading(polyline([[0, 0], [2, 0], [2, 2]], corner_radius=0.3))
    heading = rounded(rounded.samples(2001))[:, 2]
    assert heading[0] == pytest.approx(0.0, abs=1e-12) and heading[-1] == pytest.approx(math.pi / 2, abs=1e-12)
