"""Path checks on every path kind: regular, curvature bound, inside the box, monotone parameter.

Each check rejects a path built to violate it, and its message names where (theta and point).
"""

from __future__ import annotations

import math
import re
import warnings

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.paths import splines
from mpfc.paths.segments import Arc, Line, compose, polyline

WHERE = r"at theta = (\S+) \(point \(([^)]*)\)\)"


def where(message: str) -> tuple[float, np.ndarray]:
    m = re.search(WHERE, message)
    assert m is not None, message
    return float(m.group(1)), np.array([float(v) for v in m.group(2).split(",")])


def circle(radius: float = 2.0) -> mpfc.Path:
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    return splines.waypoint_path(np.c_[radius * np.cos(a), radius * np.sin(a)], closed=True)


def kinds() -> dict[str, mpfc.Path]:
    return {
        "analytic": mpfc.Path(lambda th: ca.vertcat(th, ca.sin(th)), 0.0, 3.0),
        "waypoints": circle(),
        "samples": splines.sample_path(np.c_[np.linspace(0, 3, 50), np.linspace(0, 3, 50) ** 2 / 3], smoothing=1e-3),
        "composed": polyline([[0, 0], [2, 0], [2, 2]], corner_radius=0.5),
    }


# -- regular ----------------------------------------------------------------------------------


def test_check_regular_names_theta_and_point():
    path = mpfc.Path(lambda th: ca.vertcat(th**2, 1 + th**3), -1.0, 1.0, name="cusp")
    with pytest.raises(mpfc.PathError, match="path 'cusp' is not regular") as info:
        path.check_regular()
    theta, point = where(str(info.value))
    assert abs(theta) < 1e-12
    np.testing.assert_allclose(point, [0.0, 1.0], atol=1e-12)


def test_every_path_kind_passes_the_checks():
    for name, path in kinds().items():
        assert path.check_regular() > 0.5, name
        assert path.check_monotone() < math.radians(10), name
        kmax, at = path.check_curvature(10.0)
        assert 0 < kmax <= 10.0 and path.theta_start <= at <= path.theta_end, name
        lo, hi = path(path.samples(2001)).min(axis=0), path(path.samples(2001)).max(axis=0)
        path.check_inside(lo - 1e-9, hi + 1e-9)


# -- curvature ----------------------------------------------------------------------------------


def test_check_curvature_rejects_a_too_tight_circle():
    path = circle(2.0)
    with pytest.raises(
        mpfc.PathError, match=r"curvature 0\.50\d* \(radius [\d.]+\) exceeds max_curvature = 0\.4 \(radius 2\.5\)"
    ) as info:
        path.check_curvature(0.4)
    theta, point = where(str(info.value))
    # on the circle up to the 40-point spline's own radial error (measured 1.4e-6 relative)
    assert np.linalg.norm(point) == pytest.approx(2.0, rel=5e-6)
    np.testing.assert_allclose(point, path(theta), atol=1e-5)
    assert "curvature > 0.4 for theta in [0, 12.5" in str(info.value)


def test_check_curvature_finds_the_corner_arc_of_a_composed_path():
    path = compose([Line([0, 0], [1, 0]), Arc([1, 0.25], 0.25, -math.pi / 2, math.pi), Line([1, 0.5], [0, 0.5])])
    with pytest.raises(mpfc.PathError, match=r"curvature 4 \(radius 0\.25\) exceeds max_curvature = 2") as info:
        path.check_curvature(2.0)
    theta, point = where(str(info.value))
    assert 1.0 <= theta <= 1.0 + 0.25 * math.pi
    assert np.linalg.norm(point - [1.0, 0.25]) == pytest.approx(0.25, rel=1e-9)


def test_check_curvature_can_warn_instead():
    path = circle(2.0)
    with pytest.warns(mpfc.errors.PathWarning, match="exceeds max_curvature = 0.4"):
        kmax, _ = path.check_curvature(0.4, warn=True)
    assert kmax == pytest.approx(0.5, rel=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path.check_curvature(0.6, warn=True)  # within the bound: silent


def test_check_curvature_rejects_bad_bounds():
    with pytest.raises(mpfc.ConfigurationError, match="max_curvature"):
        circle().check_curvature(0.0)


# -- inside ------------------------------------------------------------------------------------


def test_check_inside_names_the_component_theta_and_point():
    path = polyline([[0, 0], [2, 0], [2, 2]], corner_radius=0.5)
    with pytest.raises(mpfc.PathError, match=r"leaves the state bounds: py = 2 outside \[-1, 1.5\]") as info:
        path.check_inside([-1, -1], [3, 1.5], names=["px", "py"])
    theta, point = where(str(info.value))
    assert theta == pytest.approx(path.theta_end)
    np.testing.assert_allclose(point, [2.0, 2.0], atol=1e-9)


# -- monotone parameter -----------------------------------------------------------------------


def test_check_monotone_rejects_a_path_that_runs_back():
    # (theta^2, theta^3) on [-1, 1.1]: regular on the grid, but it reverses at theta = 0
    path = mpfc.Path(lambda th: ca.vertcat(th**2, th**3), -1.0, 1.1, name="cusp")
    path.check_regular()
    with pytest.raises(mpfc.PathError, match=r"does not advance monotonically .* turns by 17\d\.\d deg") as info:
        path.check_monotone()
    m = re.search(r"between theta = (\S+) and (\S+),", str(info.value))
    assert m is not None and float(m.group(1)) < 0 < float(m.group(2))
    where(str(info.value))


def test_check_monotone_rejects_a_standing_parameter():
    path = mpfc.Path(lambda th: ca.vertcat(ca.fmax(th, 0.5), 0), 0.0, 1.0, name="flat")
    with pytest.raises(mpfc.PathError, match="does not advance along the curve: r\\(theta\\) is the same"):
        path.check_monotone()


def test_samples_out_of_order_are_rejected():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 6, 200)
    noisy = np.c_[x, np.sin(x)] + rng.normal(0, 0.01, (200, 2))
    swapped = noisy.copy()
    swapped[[60, 120]] = swapped[[120, 60]]
    for bad in (swapped, np.r_[noisy[:120], noisy[80:100]], noisy[rng.permutation(200)]):
        with pytest.raises(mpfc.PathError, match=r"arc length does not increase near theta = \S+ \(point"):
            splines.sample_path(bad, smoothing=0.012)


def test_waypoints_that_run_back_are_rejected():
    with pytest.raises(mpfc.PathError, match=r"arc length does not increase near theta = 3 \(point \(3, 0\)"):
        splines.waypoint_path([[0, 0], [1, 0], [2, 0], [3, 0], [2, 0], [1, 0]])


# -- used by the problem ------------------------------------------------------------------------


def test_problem_checks_an_output_space_path():
    model = mpfc.Model(
        dynamics=lambda x, u: ca.vertcat(x[2], x[3], u[0], u[1]),
        states=4,
        inputs=2,
        output=lambda x: x[:2],
    )
    bad = mpfc.Path(lambda th: ca.vertcat(th**2, 0), -1.0, 1.0)
    timing = mpfc.FirstOrderTiming(lam=0.01, c=0.61, v_min=0.0, v_max=0.6)
    with pytest.raises(mpfc.PathError, match="not regular"):
        mpfc.PathFollowingProblem(model=model, path=bad, timing=timing, Q=[1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1)
