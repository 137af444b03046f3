"""Timing laws (evaluation, A7 check) and paths (evaluation shapes, AD derivatives)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import mpfc

# -- timing laws --------------------------------------------------------------------------


def test_first_order_timing_evaluates_the_formula():
    tl = mpfc.FirstOrderTiming(lam=0.3, c=1.7, v_min=-0.2, v_max=0.9)
    for theta, v in [(0.0, 0.0), (-6.0, 0.6), (2.5, -0.2), (1e3, 0.9)]:
        assert tl(theta, v) == pytest.approx(-0.3 * theta + 1.7 - v, rel=1e-14, abs=1e-14)
    assert isinstance(tl(1.0, 0.1), float)


def test_timing_law_broadcasts():
    tl = mpfc.FirstOrderTiming(lam=0.3, c=1.7)
    theta = np.linspace(-1.0, 1.0, 5)
    out = tl(theta, 0.25)
    assert out.shape == (5,)
    np.testing.assert_allclose(out, -0.3 * theta + 1.7 - 0.25, rtol=1e-14)
    T, V = np.meshgrid(theta, [0.0, 0.1, 0.2], indexing="ij")
    out2 = tl(T, V)
    assert out2.shape == (5, 3)
    np.testing.assert_allclose(out2, -0.3 * T + 1.7 - V, rtol=1e-14)


def test_defaults_are_the_papers():
    tl = mpfc.FirstOrderTiming()
    assert (tl.lam, tl.c, tl.v_min, tl.v_max) == (1e-3, 0.6, 0.0, 0.6)
    it = mpfc.IntegratorTiming(v_min=0.1, v_max=2.0)
    assert it(3.0, 0.7) == pytest.approx(0.7)


def test_user_timing_law():
    tl = mpfc.TimingLaw(lambda th, v: (1 + th**2) * v, v_min=0.5, v_max=1.0)
    assert tl(2.0, 0.5) == pytest.approx(2.5)


def test_check_forward_returns_the_sampled_minimum():
    # g = -lam theta + c - v is smallest at v = v_max and the largest sampled theta < theta_end
    lam, c, vmax = 1e-3, 0.6, 0.6
    tl = mpfc.FirstOrderTiming(lam=lam, c=c, v_min=0.0, v_max=vmax)
    a, b = -6.0, 0.0
    theta_last = b - (b - a) / 200  # the check samples 201 points and leaves out theta_end
    assert tl.check_forward(a, b) == pytest.approx(-lam * theta_last + c - vmax, rel=1e-9)
    assert tl.check_forward(a, b) == pytest.approx(3e-5, rel=1e-9)
    # with lam < 0 the minimum moves to the start of the interval
    tl2 = mpfc.FirstOrderTiming(lam=-0.1, c=2.0, v_min=0.0, v_max=1.0)
    assert tl2.check_forward(0.0, 5.0) == pytest.approx(0.1 * 0.0 + 2.0 - 1.0, rel=1e-12)
    # the integrator: the minimum is v_min everywhere
    assert mpfc.IntegratorTiming(v_min=0.25, v_max=1.0).check_forward(0.0, 1.0) == pytest.approx(0.25)


def test_check_forward_raises_at_the_worst_point():
    tl = mpfc.FirstOrderTiming(lam=1.0, c=1.0, v_min=0.0, v_max=0.5)
    # g = 1 - theta - v <= 0 from theta = 0.5 (v = 0.5); worst sampled point theta = 1.99, v = 0.5
    with pytest.raises(mpfc.TimingLawError, match="theta = 1.99, v = 0.5"):
        tl.check_forward(0.0, 2.0)


# -- paths ------------------------------------------------------------------------------


def test_path_call_shapes(robot_path, line_path):
    assert robot_path.dim == 3
    assert robot_path(-1.0).shape == (3,)
    assert robot_path(np.float64(-1.0)).shape == (3,)
    assert robot_path(np.array(-1.0)).shape == (3,)
    assert robot_path(np.array([-1.0])).shape == (1, 3)
    assert robot_path(np.linspace(-6, 0, 7)).shape == (7, 3)
    assert robot_path([-6.0, -3.0]).shape == (2, 3)
    assert robot_path.tangent(np.linspace(-6, 0, 4)).shape == (4, 3)
    assert robot_path.tangent(-2.0).shape == (3,)
    np.testing.assert_allclose(line_path(np.array([0.0, 1.5, 5.0])), [[0, 0, 0], [1.5, 0, 0], [5, 0, 0]])


def test_path_values_match_the_formula(robot_path):
    th = np.linspace(-6.0, 0.0, 13)
    pts = robot_path(th)
    np.testing.assert_allclose(pts[:, 0], th / 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pts[:, 1], 0.3 * np.sin(2 * np.pi * ((th + 6) / 6) ** 2), rtol=0, atol=1e-14)
    # the third component is the heading of the position curve
    dy = 0.3 * np.cos(2 * np.pi * ((th + 6) / 6) ** 2) * 2 * np.pi * 2 * (th + 6) / 36
    np.testing.assert_allclose(pts[:, 2], np.arctan2(dy, 0.5), rtol=0, atol=1e-14)
    # vectorized and scalar evaluation agree
    for k, t in enumerate(th):
        np.testing.assert_array_equal(robot_path(float(t)), pts[k])


def test_path_derivatives_match_finite_differences(robot_path):
    h = 1e-5
    for th in np.linspace(-5.9, -0.1, 17):
        fd1 = (robot_path(th + h) - robot_path(th - h)) / (2 * h)
        np.testing.assert_allclose(robot_path.tangent(th), fd1, rtol=1e-7, atol=1e-7)
        fd2 = (robot_path(th + h) - 2 * robot_path(th) + robot_path(th - h)) / h**2
        ddr = np.asarray(robot_path.ddr(th)).ravel()
        np.testing.assert_allclose(ddr, fd2, rtol=1e-4, atol=1e-4)
        fd2t = (robot_path.tangent(th + h) - robot_path.tangent(th - h)) / (2 * h)
        np.testing.assert_allclose(ddr, fd2t, rtol=1e-7, atol=1e-7)


def test_path_properties_and_samples(robot_path):
    assert robot_path.theta_start == -6.0 and robot_path.theta_end == 0.0
    assert robot_path.length_parameter == 6.0
    s = robot_path.samples(7)
    np.testing.assert_allclose(s, np.linspace(-6, 0, 7))
    with pytest.raises(mpfc.ConfigurationError, match="count"):
        robot_path.samples(1)


def test_path_rejects_non_finite_theta(robot_path):
    with pytest.raises(mpfc.ConfigurationError, match="theta"):
        robot_path(math.nan)
    with pytest.raises(mpfc.ConfigurationError, match="theta"):
        robot_path.tangent(np.array([0.0, math.inf]))


def test_path_from_casadi_function():
    th = ca.SX.sym("t")
    fn = ca.Function("r", [th], [ca.vertcat(ca.cos(th), ca.sin(th))])
    path = mpfc.Path(fn, 0.0, math.pi)
    np.testing.assert_allclose(path(math.pi / 2), [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(path.tangent(0.0), [0.0, 1.0], atol=1e-15)
    assert path.check_regular() == pytest.approx(1.0)
