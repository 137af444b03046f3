"""The closed-loop simulation: plant accuracy, model mismatch, disturbances, stopping."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models import unicycle
from mpfc.robot import ROBOT_X0, robot_problem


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


def test_path_following_absorbs_a_model_mismatch():
    controller = mpfc.Controller(robot_problem())
    r = mpfc.simulate(controller, ROBOT_X0, duration=15.0, plant=_slow_unicycle(), stop_at_end=False)
    assert r.success
    assert r.path_error_max < 0.01  # feedback keeps it on the path although the model is wrong
    assert r.theta_monotone
    assert r.input_violation_max <= 1e-6


def test_a_gust_is_rejected():
    """A yaw gust of 0.2 rad/s for t in [3, 4] s: turned off course, then back onto the path.

    (A sideways push of 0.1 m/s is not rejected with the paper's weights: 1e5 on the heading
    error makes every plan "turn first, drive later", re-planned each step, and the robot
    stays 0.1 off the path; see the closing note of the core issue.)
    """

    def gust(t, x):
        return ca.vertcat(0.0, 0.0, ca.if_else(ca.logic_and(t >= 3.0, t < 4.0), 0.2, 0.0))

    controller = mpfc.Controller(robot_problem())
    r = mpfc.simulate(controller, ROBOT_X0, duration=9.0, disturbance=gust, stop_at_end=False)
    calm = mpfc.simulate(controller, ROBOT_X0, duration=9.0, stop_at_end=False)
    assert r.success
    during = (r.t >= 3.0) & (r.t <= 5.0)
    assert r.path_error[during].max() > 5 * calm.path_error[during].max()  # the gust is felt
    assert r.path_error[r.t >= 6.0].max() < 0.01  # and rejected
    assert r.theta_monotone


def test_stop_at_end_and_duration():
    controller = mpfc.Controller(robot_problem())
    r = mpfc.simulate(controller, ROBOT_X0, duration=30.0, stop_at_end=True)
    assert r.t[-1] < 15.0  # stopped at the path end, well before 30 s
    assert r.time_to_end is not None
    short = mpfc.simulate(controller, ROBOT_X0, duration=0.5)
    assert short.steps == 5


def test_plant_arguments_are_checked():
    controller = mpfc.Controller(robot_problem(horizon=5))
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
    controller = mpfc.Controller(robot_problem(horizon=5))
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
