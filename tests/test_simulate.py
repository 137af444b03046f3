"""The closed-loop simulation: plant accuracy, model mismatch, disturbances, stopping."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpfc
from mpfc.models import unicycle
from mpfc.models.paper_robot import ROBOT_X0, robot_problem


def test_plant_integrates_to_the_exact_solution():
    plant = mpfc.Plant(unicycle(), 0.1)
    u = np.array([1.0, 0.5])
    x = plant.advance(np.zeros(3), u, 0.0)
    exact = [math.sin(0.05) / 0.5, (1 - math.cos(0.05)) / 0.5, 0.05]
    np.testing.assert_allclose(x, exact, atol=1e-10)


def test_disturbance_enters_the_state_derivative():
    drift = lambda t, x: ca.vertcat(0.0, 0.2 * t, 0.0)  # noqa: E731 - d(t, x) written inline
    plant = mpfc.Plant(unicycle(), 0.1, disturbance=drift)
    x = plant.advance(np.zeros(3), np.zeros(2), 1.0)  # from t = 1 to 1.1: x2 = 0.1 (1.1^2 - 1)
    np.testing.assert_allclose(x, [0.0, 0.1 * (1.1**2 - 1.0), 0.0], atol=1e-10)


def _slow_unicycle() -> mpfc.Model:
    """The robot, but its wheels deliver only 90 % of the commanded speed (model mismatch)."""
    return mpfc.Model(
        dynamics=lambda x, u: ca.vertcat(0.9 * u[0] * ca.cos(x[2]), 0.9 * u[0] * ca.sin(x[2]), u[1]),
        states=("x1", "x2", "x3"),
        inputs=("u1", "u2"),
        input_bounds=((0.0, -math.pi / 4), (12.5, math.pi / 4)),
    )


@pytest.mark.slow
def test_path_following_absorbs_a_model_mismatch():
    controller = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="ipopt"))
    r = mpfc.simulate(controller, ROBOT_X0, duration=15.0, plant=_slow_unicycle(), stop_at_end=False)
    assert r.success
    assert r.path_error_max < 5e-3  # feedback keeps it on the path although the model is wrong: measured 1.9e-3 m
    assert r.theta_monotone
    assert r.input_violation_max <= 1e-6


@pytest.mark.slow
def test_a_gust_is_rejected():
    """A yaw gust of 0.2 rad/s for t in [3, 4] s: turned off course, then back onto the path.

    (A sideways push of 0.1 m/s is not rejected with the paper's weights: 1e5 on the heading
    error makes every plan "turn first, drive later", re-planned each step, and the robot
    stays 0.1 off the path; see the closing note of the core issue.)
    """

    def gust(t, x):
        return ca.vertcat(0.0, 0.0, ca.if_else(ca.logic_and(t >= 3.0, t < 4.0), 0.2, 0.0))

    controller = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="ipopt"))
    r = mpfc.simulate(controller, ROBOT_X0, duration=9.0, stop_at_end=False, options=mpfc.SimulationOptions(disturbance=gust))
    calm = mpfc.simulate(controller, ROBOT_X0, duration=9.0, stop_at_end=False)
    assert r.success
    during = (r.t >= 3.0) & (r.t <= 5.0)
    assert r.path_error[during].max() > 5 * calm.path_error[during].max()  # the gust is felt: measured 18 times
    assert r.path_error[r.t >= 6.0].max() < 4e-3  # and rejected: measured 1.7e-3 m
    assert r.theta_monotone


@pytest.mark.slow
def test_stop_at_end_and_duration():
    controller = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="ipopt"))
    r = mpfc.simulate(controller, ROBOT_X0, duration=30.0, stop_at_end=True)
    assert r.t[-1] < 15.0  # stopped at the path end, well before 30 s (measured 14.3 s)
    assert r.time_to_end is not None
    short = mpfc.simulate(controller, ROBOT_X0, duration=0.5)
    assert short.steps == 5


def test_plant_arguments_are_checked():
    controller = mpfc.Controller(robot_problem(horizon=5), options=mpfc.SolverOptions(backend="ipopt"))
    two_states = mpfc.Model(lambda x, u: ca.vertcat(u[0], u[1]), 2, 2)
    with pytest.raises(mpfc.ConfigurationError, match="plant"):
        mpfc.simulate(controller, ROBOT_X0, duration=0.2, plant=two_states)
    with pytest.raises(mpfc.ConfigurationError, match="plant"):
        mpfc.simulate(controller, ROBOT_X0, duration=0.2, plant=mpfc.Plant(unicycle(), 0.05))
    with pytest.raises(mpfc.ConfigurationError, match="disturbance"):
        mpfc.Plant(unicycle(), 0.1, disturbance=lambda t, x: ca.vertcat(t, t))
    with pytest.raises(mpfc.ConfigurationError, match="x0"):
        mpfc.simulate(controller, [0.0, np.nan, 0.0], duration=0.2)


class _FailingPlant(mpfc.Plant):
    """The nominal plant, until step ``at``: then it raises ``error``."""

    def __init__(self, model: mpfc.Model, dt: float, at: int, error: BaseException) -> None:
        super().__init__(model, dt)
        self.calls, self.at, self.error = 0, at, error

    def advance(self, x, u, t):
        self.calls += 1
        if self.calls > self.at:
            raise self.error
        return super().advance(x, u, t)


@pytest.mark.parametrize(
    ("error", "caught"),
    [(RuntimeError("CVODES: too much work"), mpfc.SolverError), (KeyboardInterrupt(), KeyboardInterrupt)],
)
def test_a_crashing_plant_or_ctrl_c_keeps_the_data(error, caught):
    controller = mpfc.Controller(robot_problem(horizon=5), options=mpfc.SolverOptions(backend="ipopt"))
    plant = _FailingPlant(controller.problem.model, 0.1, at=4, error=error)
    with pytest.raises(caught) as info:
        mpfc.simulate(controller, ROBOT_X0, duration=2.0, plant=plant, stop_at_end=False)
    partial = info.value.partial_result
    assert isinstance(partial, mpfc.SimulationResult)
    assert partial.steps == 5  # steps 0..4 were solved; the 5th advance failed
    np.testing.assert_array_equal(partial.x[0], ROBOT_X0)
    assert len(partial.status) == partial.steps == partial.u.shape[0]
    if caught is mpfc.SolverError:
        assert "plant integration failed at step 4" in str(info.value)


# -- the plant's checked explicit step ------------------------------------------------------------
def test_the_explicit_plant_step_matches_cvodes_and_the_exact_solution():
    rk4, cvodes = mpfc.Plant(unicycle(), 0.1), mpfc.Plant(unicycle(), 0.1, integrator="cvodes")
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = rng.normal(size=3)
        u = np.array([rng.uniform(0.0, 12.5), rng.uniform(0.1, math.pi / 4)])
        w, th = u[1], x[2]
        exact = [x[0] + u[0] / w * (math.sin(th + 0.1 * w) - math.sin(th)),
                 x[1] - u[0] / w * (math.cos(th + 0.1 * w) - math.cos(th)), th + 0.1 * w]
        # measured: rk4 within 2e-13 of a 512-substep reference over the robot's whole input range,
        # CVODES (tol 1e-11) within 4e-10; the closed form itself loses ~1e-12 to cancellation
        np.testing.assert_allclose(rk4.advance(x, u, 0.0), exact, rtol=0, atol=1e-10)
        np.testing.assert_allclose(rk4.advance(x, u, 0.0), cvodes.advance(x, u, 0.0), rtol=0, atol=1e-9)
    assert rk4.cvodes_intervals == 0  # a smooth plant never needs the fallback
    assert cvodes.cvodes_intervals == 50


def test_a_discontinuous_or_stiff_plant_falls_back_to_cvodes():
    # a step in the disturbance inside the interval (at t = 1.03, off every substep): RK4's two
    # step sizes disagree, so CVODES integrates it; x2(1.1) = 0.07 exactly
    step = mpfc.Plant(unicycle(), 0.1, disturbance=lambda t, x: ca.vertcat(0.0, ca.if_else(t >= 1.03, 1.0, 0.0), 0.0))
    x = step.advance(np.zeros(3), np.zeros(2), 1.0)
    assert step.cvodes_intervals == 1
    np.testing.assert_allclose(x, [0.0, 0.07, 0.0], atol=1e-8)
    # x' = 1e4 (u - x): explicit RK4 is unstable at h = dt / 16 (h * 1e4 = 62), CVODES is not
    stiff = mpfc.Model(dynamics=lambda x, u: 1e4 * (u - x), states=1, inputs=1)
    plant = mpfc.Plant(stiff, 0.1)
    np.testing.assert_allclose(plant.advance(np.zeros(1), np.ones(1), 0.0), [1.0], atol=1e-9)
    assert plant.cvodes_intervals == 1


def test_the_plant_integrator_arguments_are_checked():
    with pytest.raises(mpfc.ConfigurationError, match="integrator: expected one of 'rk4', 'cvodes', got 'euler'"):
        mpfc.Plant(unicycle(), 0.1, integrator="euler")
    with pytest.raises(mpfc.ConfigurationError, match="substeps: expected an even number"):
        mpfc.Plant(unicycle(), 0.1, substeps=7)
    with pytest.raises(mpfc.ConfigurationError, match="substeps"):
        mpfc.Plant(unicycle(), 0.1, substeps=0)


@pytest.mark.slow
def test_the_closed_loop_is_the_same_on_either_integrator():
    controller = mpfc.Controller(robot_problem(horizon=10), options=mpfc.SolverOptions(backend="ipopt"))
    rk4 = mpfc.simulate(controller, ROBOT_X0, duration=6.0, stop_at_end=False)
    cvodes = mpfc.simulate(controller, ROBOT_X0, duration=6.0, stop_at_end=False,
                           plant=mpfc.Plant(controller.problem.model, 0.1, integrator="cvodes"))
    assert rk4.status == cvodes.status
    assert rk4.meta["plant_cvodes_intervals"] == 0 and cvodes.meta["plant_cvodes_intervals"] == 60
    # CVODES' own error (up to ~4e-10 per interval) is what differs: measured 4.5e-9 in x, 4.6e-10 in the
    # path error (the RK4 step is within 2e-13 of the exact interval)
    np.testing.assert_allclose(rk4.x, cvodes.x, rtol=0, atol=2e-8)
    np.testing.assert_allclose(rk4.path_error, cvodes.path_error, rtol=0, atol=2e-9)


# -- the post-loop analysis in one call for all steps -----------------------------------------------
def _recorded_steps(controller: mpfc.Controller, x0, steps: int) -> list:
    plant = mpfc.Plant(controller.problem.model, controller.problem.dt)
    controller.reset()
    x, out = np.asarray(x0, dtype=float), []
    for k in range(steps):
        s = controller.step(x, k * controller.problem.dt)
        out.append(s)
        x = plant.advance(x, s.u, k * controller.problem.dt)
    return out


def _arc(**changes) -> mpfc.PathFollowingProblem:
    from mpfc.models.double_integrator import double_integrator

    return mpfc.PathFollowingProblem(
        model=double_integrator(axes=2, a_max=2.0, v_max=2.0),
        path=mpfc.Path(lambda th: ca.vertcat(ca.sin(th), 1 - ca.cos(th)), 0.0, 2.0, name="arc"),
        timing=mpfc.TimingLaw(lambda th, v: (2.0 - th) * (1 + v), -0.5, 1.0, name="proportional"),
        Q=[10.0, 10.0, 0.01], R=[1.0, 1.0, 0.1], horizon=10, dt=0.1, **changes)


@pytest.mark.parametrize("which", ["path following", "tracking", "terminal inequality", "terminal equality"])
def test_the_batched_interval_costs_equal_the_per_step_ones(which):
    import dataclasses

    from mpfc.models.paper_robot import robot_tracking_problem
    from mpfc.sim.simulate import _IntervalCost

    x0 = ROBOT_X0
    if which == "path following":
        problem = robot_problem(horizon=10)
    elif which == "tracking":
        problem = robot_tracking_problem(horizon=10)
    else:
        x0 = [0.0, 0.1, 0.0, 0.0]
        problem = _arc(terminal_level=0.05) if which == "terminal inequality" else _arc(
            terminal_level=2.5, terminal_on_path=True, terminal_constraint=lambda x, th: x[2] ** 2 + x[3] ** 2 - 1.0)
    controller = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))
    steps = _recorded_steps(controller, x0, 12)
    # a step without a plan (NaN) keeps its NaN cost and an inactive terminal constraint
    steps.append(dataclasses.replace(steps[-1], x_pred=np.full_like(steps[-1].x_pred, np.nan)))
    cost = _IntervalCost(controller.transcription, tracking=which == "tracking")
    per_step = [cost(s) for s in steps]
    ell, active = cost.batch(steps)
    np.testing.assert_allclose(ell, [c[0] for c in per_step], rtol=1e-12, atol=0)  # measured: bitwise equal
    np.testing.assert_array_equal(active, [c[1] for c in per_step])
    assert np.isnan(ell[-1]) and not active[-1] and np.isfinite(ell[:-1]).all()
    if which.startswith("terminal"):
        assert cost.has_terminal and active[:-1].any()
    assert cost.batch([])[0].shape == (0,)


# -- the independent violation check's quick test -------------------------------------------------
_VALUES = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([np.nan, np.inf, -np.inf, 1.0, -1.0, 1.0 + 1e-9, 2.0 + 3e-9]))


@settings(max_examples=300, deadline=None)
@given(x=st.lists(_VALUES, min_size=3, max_size=3), u=st.lists(_VALUES, min_size=2, max_size=2))
@pytest.mark.slow
def test_the_quick_violation_test_finds_what_the_full_check_finds(x, u):
    """ViolationCheck.state / input (a quick test, the named findings only when it fails) find
    exactly what the element-by-element check finds, at the bounds' tolerance and for NaN / inf."""
    from mpfc.sim.result import Violation, ViolationCheck

    m = mpfc.Model(dynamics=lambda x, u: ca.vertcat(u[0], u[1], 0.0), states=3, inputs=2,
                   state_bounds=((-1.0, -np.inf, -2.0), (1.0, np.inf, 2.0)), input_bounds=((-1.0, 0.0), (1.0, np.inf)),
                   constraints=lambda x, u: ca.vertcat(u[0] + x[0] - 1.0))
    check = ViolationCheck(m)
    xv, uv = np.array(x), np.array(u)
    assert check.state(4, xv) == check._bounds(4, xv, m.x_lb, m.x_ub, "x", m.state_names)
    full = check._bounds(4, uv, m.u_lb, m.u_ub, "u", m.input_names)
    if np.isfinite(xv).all() and np.isfinite(uv).all():
        c = uv[0] + xv[0] - 1.0
        full += [Violation(4, "c[0]", float(c))] if c > 1e-9 else []
    assert check.input(4, xv, uv) == full


# -- the options record ------------------------------------------------------------------------------
def test_simulate_takes_what_is_simulated_and_one_options_record():
    import inspect

    params = inspect.signature(mpfc.simulate).parameters
    # the estimator is part of what is simulated (a built object with its own state, like the approach's twin)
    assert list(params) == ["controller", "x0", "duration", "plant", "stop_at_end", "approach", "options", "estimator"]
    assert all(p.kind is not inspect.Parameter.VAR_KEYWORD for p in params.values())
    o = mpfc.SimulationOptions()
    assert (o.settle_time, o.end_tolerance, o.stall_time, o.input_delay, o.progress) == (2.0, 0.02, 3.0, 0, False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.settle_time = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(("changes", "message"), [
    ({"settle_time": -1.0}, r"^settle_time: expected a non-negative number"),
    ({"end_tolerance": 0.0}, r"^end_tolerance: expected a positive number"),
    ({"stall_time": 0.0}, r"^stall_time: expected a positive number"),
    ({"stall_tolerance": "small"}, r"^stall_tolerance: expected a number, got 'small'"),
    ({"input_delay": -1}, r"^input_delay: expected an integer >= 0, got -1"),
    ({"measurement": 3}, r"^measurement: expected a function measurement\(t, x\) -> x, got 3"),
    ({"disturbance": "gust"}, r"^disturbance: expected a function d\(t, x\), got 'gust'"),
    ({"rng": 7}, r"^rng: expected a numpy.random.Generator, got int"),
    ({"measurement_noise": [0.1, 0.1, 0.0]}, r"^measurement_noise: expected rng = a numpy.random.Generator"),
    ({"progress": "yes"}, r"^progress: expected True or False, got 'yes'"),
])
def test_bad_options_are_refused_by_name(changes, message):
    with pytest.raises(mpfc.ConfigurationError, match=message):
        mpfc.SimulationOptions(**changes)


def test_options_are_checked_against_the_loop():
    c = mpfc.Controller(robot_problem(horizon=5), options=mpfc.SolverOptions(backend="ipopt"))
    rng = np.random.default_rng(0)
    cases = [
        ({"options": {"settle_time": 1.0}}, r"^options: expected an mpfc.sim.options.SimulationOptions or None, got dict"),
        ({"options": mpfc.SimulationOptions(measurement_noise=[0.1, 0.1], rng=rng)}, r"^measurement_noise: expected 3"),
        ({"options": mpfc.SimulationOptions(measurement_noise=[0.1, -0.1, 0.0], rng=rng)},
         r"^measurement_noise: expected non-negative standard deviations, got \[0.1, -0.1, 0.0\]"),
        ({"plant": mpfc.Plant(unicycle(), 0.1), "options": mpfc.SimulationOptions(disturbance=lambda t, x: ca.DM.zeros(3))},
         r"^options.disturbance: expected None with a Plant as plant"),
    ]
    for kwargs, message in cases:
        with pytest.raises(mpfc.ConfigurationError, match=message):
            mpfc.simulate(c, ROBOT_X0, duration=0.2, **kwargs)


def test_the_options_reach_the_loop():
    c = mpfc.Controller(robot_problem(horizon=5), options=mpfc.SolverOptions(backend="rti"))
    base = mpfc.simulate(c, ROBOT_X0, duration=1.0, stop_at_end=False)
    late = mpfc.simulate(c, ROBOT_X0, duration=1.0, stop_at_end=False,
                         options=mpfc.SimulationOptions(input_delay=2, settle_time=0.5, stall_time=None))
    assert late.settle_time == 0.5 and late.stall_time is None and base.settle_time == 2.0 and base.stall_time == 3.0
    assert np.array_equal(late.u[:2], np.zeros((2, 2))) and np.array_equal(late.u[2], base.u[0])
    noisy = mpfc.simulate(c, ROBOT_X0, duration=1.0, stop_at_end=False, options=mpfc.SimulationOptions(
        measurement_noise=[0.01, 0.01, 0.0], rng=np.random.default_rng(3)))
    # the controller saw noise, the record is the true plant: its first state is x0, its inputs differ
    assert np.array_equal(noisy.x[0], ROBOT_X0) and not np.array_equal(noisy.u, base.u)
