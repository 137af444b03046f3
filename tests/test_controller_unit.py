"""Fast controller tests: a unicycle following a straight line it starts on.

Problem: unicycle, r(theta) = (theta, 0, 0) on [0, 10], timing law
theta' = -lam theta + c - v with lam = 1e-3, c = 0.51, v in [0, 0.5] (so g > 0 before the end
and g(10, 0.5) = 0: theta can stop at the end), N = 10, dt = 0.1.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import mpfc
import mpfc.models

LAM, C, V_MAX = 1e-3, 0.51, 0.5
DT, N = 0.1, 10
U_LB = np.array([0.0, -math.pi / 4])
U_UB = np.array([12.5, math.pi / 4])


def exact_theta_increment(theta: np.ndarray, v: np.ndarray, dt: float = DT) -> np.ndarray:
    """theta(t + dt) - theta(t) under theta' = -lam theta + c - v with v held constant."""
    th_inf = (C - v) / LAM
    return th_inf + (theta - th_inf) * np.exp(-LAM * dt) - theta


@pytest.fixture(scope="module")
def problem(line10) -> mpfc.PathFollowingProblem:
    return line10(N)  # lam = LAM, c = C, v_max = V_MAX, dt = DT


@pytest.fixture(scope="module")
def run(problem) -> mpfc.SimulationResult:
    return mpfc.simulate(mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), x0=(0.0, 0.0, 0.0), duration=3.0, stop_at_end=False)


FAILING_WARM = mpfc.SolverOptions(backend="ipopt", max_iter=1)  # the cold first solve has its own cap (first_max_iter)
FAILING_ALWAYS = mpfc.SolverOptions(backend="ipopt", max_iter=1, first_max_iter=1)


def assert_within_bounds(u: np.ndarray) -> None:
    assert np.all(u >= U_LB) and np.all(u <= U_UB), u


# -- closed loop ------------------------------------------------------------------------


def test_closed_loop_runs_every_step(run):
    assert run.steps == 30
    np.testing.assert_allclose(run.t, DT * np.arange(30), atol=1e-12)
    assert run.success
    assert set(run.status) == {"success"}
    assert not run.fallback.any()


def test_path_error_stays_tiny(run):
    assert run.path_error.shape == (30,)
    # on the line with heading 0, x2' = u1 sin(x3) = 0 and x3' = u2 = 0 exactly: measured 0.0 for both
    assert run.path_error.max() <= 1e-12
    assert np.abs(run.x[:, 1:]).max() <= 1e-12  # never leaves the line (x2 = x3 = 0)


def test_theta_advances_as_the_timing_law_allows(run):
    theta, v = run.theta, run.v
    assert theta[0] == pytest.approx(0.0, abs=1e-12)
    inc = np.diff(theta)
    assert np.all(inc > 0.04)  # strictly forward, about c * dt = 0.051 per step
    assert run.theta_monotone
    # g(theta, v) * dt with the recorded v: equal up to the variation of g within a step
    g_dt = np.asarray(mpfc.FirstOrderTiming(lam=LAM, c=C, v_min=0.0, v_max=V_MAX)(theta[:-1], v[:-1])) * DT
    np.testing.assert_allclose(inc, g_dt, rtol=0, atol=1e-5)
    # ... and the exact increment of the timing law much more closely
    np.testing.assert_allclose(inc, exact_theta_increment(theta[:-1], v[:-1]), rtol=0, atol=2e-6)
    # nothing slows the robot down here: the path speed is the largest allowed (v = v_min = 0)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)
    np.testing.assert_allclose(theta[-1], 29 * DT * C, rtol=1e-2)  # t[-1] = 2.9 s


def test_inputs_within_bounds(run):
    assert run.input_violation_max == 0.0
    assert_within_bounds(run.u)
    # driving straight: the speed matches the path speed, the yaw rate is zero
    np.testing.assert_allclose(run.u[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(run.u[:, 0], C, atol=2e-3)


# -- single steps -----------------------------------------------------------------------


@pytest.fixture
def step(problem) -> mpfc.ControlStep:
    return mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")).step((0.0, 0.0, 0.0))


def test_step_result(step):
    assert step.status is mpfc.SolverStatus.SUCCESS
    assert step.success and not step.fallback
    assert step.iterations >= 1 and step.solve_time > 0
    assert math.isfinite(step.cost) and step.cost > 0
    assert step.message == "Solve_Succeeded"
    assert_within_bounds(step.u)
    assert step.u.shape == (2,)
    assert step.t_pred.shape == (N + 1,) and step.theta_pred.shape == (N + 1,)
    assert step.x_pred.shape == (N + 1, 3)
    assert step.u_pred.shape == (N, 2) and step.v_pred.shape == (N,)
    np.testing.assert_allclose(step.t_pred, DT * np.arange(N + 1), atol=1e-12)
    np.testing.assert_allclose(step.x_pred[0], 0.0, atol=1e-12)
    assert step.theta_pred[0] == pytest.approx(step.theta, abs=1e-12)
    np.testing.assert_array_equal(step.u, step.u_pred[0])
    assert step.v == step.v_pred[0]


def test_step_prediction_obeys_the_timing_law(step):
    np.testing.assert_allclose(
        np.diff(step.theta_pred), exact_theta_increment(step.theta_pred[:-1], step.v_pred), rtol=0, atol=1e-8
    )
    # the predicted state stays on the line: x1 = theta, x2 = x3 = 0
    np.testing.assert_allclose(step.x_pred[:, 0], step.theta_pred, atol=1e-4)
    np.testing.assert_allclose(step.x_pred[:, 1:], 0.0, atol=1e-6)


def test_step_is_immutable(step):
    with pytest.raises(dataclasses.FrozenInstanceError):
        step.u = np.zeros(2)  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        step.status = mpfc.SolverStatus.FAILED  # type: ignore[misc]
    for name in ("u", "t_pred", "x_pred", "u_pred", "theta_pred", "v_pred"):
        arr = getattr(step, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0


# -- solver failures ----------------------------------------------------------------------


def test_strict_step_raises_on_iteration_cap(problem):
    controller = mpfc.Controller(problem, options=FAILING_ALWAYS, strict=True)
    with pytest.raises(mpfc.SolverError, match="max_iter") as info:
        controller.step((0.0, 0.0, 0.0))
    assert info.value.partial_result is None


def test_first_step_fallback_is_the_clipped_iterate(problem):
    controller = mpfc.Controller(problem, options=FAILING_ALWAYS)
    s = controller.step((0.0, 0.0, 0.0))
    assert s.status is mpfc.SolverStatus.MAX_ITER
    assert s.fallback and not s.success
    assert s.iterations == 1
    assert math.isnan(s.cost)
    assert np.isfinite(s.u).all()
    assert_within_bounds(s.u)
    assert_within_bounds(s.u_pred)
    assert np.all((s.v_pred >= 0.0) & (s.v_pred <= V_MAX))


def test_warm_step_fallback_applies_the_shifted_plan(problem):
    controller = mpfc.Controller(problem, options=FAILING_WARM)
    x0 = np.array([0.0, 0.05, 0.0])  # off the line: the next OCPs are not solved in one iteration
    s0 = controller.step(x0)
    assert s0.success
    x1 = x0 + DT * problem.model.rhs(x0, s0.u)
    s1 = controller.step(x1)
    assert s1.status is mpfc.SolverStatus.MAX_ITER and s1.fallback
    np.testing.assert_allclose(s1.u, s0.u_pred[1], rtol=0, atol=1e-12)  # the plan, one step on
    s2 = controller.step(x1)
    assert s2.fallback
    np.testing.assert_allclose(s2.u, s0.u_pred[2], rtol=0, atol=1e-12)  # and one more
    for s in (s1, s2):
        assert_within_bounds(s.u)


def test_strict_simulate_keeps_the_partial_result(problem):
    controller = mpfc.Controller(problem, options=FAILING_WARM, strict=True)
    x0 = (0.0, 0.05, 0.0)
    with pytest.raises(mpfc.SolverError) as info:
        mpfc.simulate(controller, x0=x0, duration=1.0, stop_at_end=False)
    partial = info.value.partial_result
    assert isinstance(partial, mpfc.SimulationResult)
    assert partial.steps == 1  # the cold first solve succeeded, the first warm one did not
    np.testing.assert_array_equal(partial.x[0], x0)
    assert partial.status == ("success",)
    assert partial.x_final.shape == (3,) and not np.allclose(partial.x_final, x0)


def test_strict_simulate_failing_at_once(problem):
    controller = mpfc.Controller(problem, options=FAILING_ALWAYS, strict=True)
    with pytest.raises(mpfc.SolverError) as info:
        mpfc.simulate(controller, x0=(0.0, 0.0, 0.0), duration=1.0)
    partial = info.value.partial_result
    assert isinstance(partial, mpfc.SimulationResult)
    assert partial.steps == 0
    np.testing.assert_array_equal(partial.x_final, [0.0, 0.0, 0.0])


def test_non_strict_simulate_records_fallbacks(problem):
    controller = mpfc.Controller(problem, options=FAILING_ALWAYS)
    res = mpfc.simulate(controller, x0=(0.0, 0.0, 0.0), duration=0.5, stop_at_end=False)
    assert res.steps == 5
    assert res.fallback.all() and not res.success
    assert set(res.status) == {"max_iter"}
    assert res.input_violation_max == 0.0


def test_carry_mode_takes_theta_from_the_previous_prediction(problem):
    """projection='carry': theta(t_k) is the previous plan's theta at t_k, not the projection (8a)."""
    carry = mpfc.Controller(problem, projection="carry", options=mpfc.SolverOptions(backend="ipopt"))
    closest = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))
    x0 = np.array([0.0, 0.05, 0.0])
    s0 = carry.step(x0)
    closest.step(x0)
    x1 = x0 + np.array([0.3, 0.0, 0.0])  # a jump along the line the prediction does not know of
    s1 = carry.step(x1)
    assert s1.theta == pytest.approx(s0.theta_pred[1], abs=1e-12)
    projected = closest.step(x1).theta
    assert projected == pytest.approx(0.3, abs=1e-6)  # the line's closest point to x1
    assert abs(s1.theta - projected) > 0.1
    with pytest.raises(mpfc.ConfigurationError, match="projection"):
        mpfc.Controller(problem, projection="nearest", options=mpfc.SolverOptions(backend="ipopt"))
