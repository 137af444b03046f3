"""rti's sensitivity feedback (RtiSettings(feedback="sensitivity")): the prepared QP moved along its gains."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models import unicycle
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.solvers import RtiSettings
from mpfc.solvers.riccati_qp import FeedbackOut, WarmStart
from test_rti_fast import _solved_qp  # the QP solved on the robot's plan with active input bounds


def test_the_gains_move_the_solution_as_the_qp_for_a_perturbed_initial_state():
    """correct(x*, K, dz0) equals the QP re-solved with dz0 added to its initial state, to
    first order: exactly while no bound changes activity (the barrier QP is linear in dz0)."""
    tr, it, xd, pp, data, cold, out = _solved_qp(8)  # a plan with active input bounds
    assert float(out.mu) < 1e-6
    xn = out.x_next
    K = it.parts["gains"](data, out.ipm_state)
    assert K.shape == (tr.ocp.nw * tr.ocp.nz, tr.horizon)
    for j in range(tr.ocp.nz):
        d = np.zeros(tr.ocp.nz)
        d[j] = 1e-3
        moved = np.asarray(it.parts["correct"](xn, data, K, d)).ravel()
        dp = ca.DM(np.r_[d, np.zeros(tr.d.size)])
        again = np.asarray(FeedbackOut(*it.rti_feedback(xd, pp + dp, data, cold, int(WarmStart.COLD))).x_next).ravel()
        step = np.abs(again - np.asarray(xn).ravel()).max()
        assert step > 1e-4  # the initial state moves the plan ...
        assert np.abs(moved - again).max() < 1e-9 + 1e-6 * step  # ... as the gains say (measured 5e-11)


@pytest.fixture(scope="module")
def loops():
    out = {}
    for feedback in ("qp", "sensitivity"):
        c = mpfc.Controller(robot_problem(horizon=20), options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(feedback=feedback)))
        out[feedback] = mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    return out


@pytest.mark.slow
def test_on_the_nominal_robot_the_sensitivity_feedback_gives_the_qps_inputs(loops):
    """With theta predicted by the projection of the predicted state, dz0 is the (tiny)
    prediction error alone, and the inputs are the QP feedback's."""
    qp, sens = loops["qp"], loops["sensitivity"]
    assert sens.status_counts["success"] == sens.steps == 150
    np.testing.assert_allclose(sens.u, qp.u, rtol=0, atol=2e-8)  # measured 4.3e-9
    assert sens.path_error_max < 1.01 * qp.path_error_max  # measured: equal (2.66e-4)


def test_rti_feedback_is_checked():
    with pytest.raises(mpfc.ConfigurationError, match="rti.feedback: expected 'qp' or 'sensitivity', got 'fast'"):
        RtiSettings(feedback="fast")
    with pytest.raises(mpfc.ConfigurationError, match="rti.feedback: 'sensitivity' is one real-time iteration"):
        RtiSettings(feedback="sensitivity", iterations=2)
    with pytest.raises(mpfc.ConfigurationError, match="rti.feedback: 'sensitivity' needs the Riccati QP"):
        mpfc.Controller(robot_problem(horizon=4),
                        options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(feedback="sensitivity", qp_solver="hpipm")))


def _mismatched_unicycle(speed_gain: float, yaw_gain: float) -> mpfc.Model:
    """The robot's unicycle with its speed and yaw rate delivered times the given gains."""
    base = unicycle()
    return mpfc.Model(
        dynamics=lambda x, u: ca.vertcat(speed_gain * u[0] * ca.cos(x[2]), speed_gain * u[0] * ca.sin(x[2]),
                                         yaw_gain * u[1]),
        states=base.state_names, inputs=base.input_names, input_bounds=(base.u_lb, base.u_ub), name="mismatched")


# (plant options, the sensitivity feedback's path error max threshold); measured at N = 20,
# path error for t >= 2 s, QP feedback / sensitivity feedback (max; mean):
#   speed x0.8:               7.41e-3 / 6.71e-3; 2.74e-3 / 2.79e-3
#   yaw rate x0.8:            2.92e-3 / 3.22e-3; 2.00e-3 / 2.44e-3
#   speed x0.8, yaw x1.2:     9.81e-3 / 1.08e-2; 4.24e-3 / 5.28e-3
#   noise 1e-3 on the state:  4.98e-4 / 4.98e-4; 2.87e-4 / 3.04e-4
# Without the correction (dz0 = 0: the plan for the predicted state applied) the same runs give
# 0.23, 0.16, 0.33 and 7.9e-4 (max).
MISMATCHES = {
    "speed-0.8": (lambda: {"plant": _mismatched_unicycle(0.8, 1.0)}, 0.015),
    "yaw-0.8": (lambda: {"plant": _mismatched_unicycle(1.0, 0.8)}, 0.0065),
    "speed-0.8-yaw-1.2": (lambda: {"plant": _mismatched_unicycle(0.8, 1.2)}, 0.022),
    "noise-1e-3": (lambda: {"options": mpfc.SimulationOptions(measurement_noise=[1e-3] * 3, rng=np.random.default_rng(7))},
                   1e-3),
}


@pytest.fixture(scope="module")
def controllers():
    return {feedback: mpfc.Controller(robot_problem(horizon=20), options=mpfc.SolverOptions(
        backend="rti", rti=RtiSettings(feedback=feedback))) for feedback in ("qp", "sensitivity")}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(MISMATCHES))
def test_with_a_mismatched_plant_the_sensitivity_feedback_follows_the_path_as_the_qp_feedback(controllers, case):
    """A plant whose gains are 20 % off the model's, or a noisy measurement: the measured state
    is then far from the predicted one (dz0 is not tiny), the sensitivity feedback's inputs
    differ from the QP feedback's, and its path errors stay near the QP feedback's."""
    plant_options, threshold = MISMATCHES[case]
    runs = {feedback: mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False, **plant_options())
            for feedback, c in controllers.items()}
    qp, sens = runs["qp"], runs["sensitivity"]
    assert qp.status_counts["success"] == sens.status_counts["success"] == 150
    assert np.abs(sens.u - qp.u).max() > 1e-3  # the mismatch matters (measured 0.07-0.7) ...
    assert sens.path_error_max <= threshold  # ... and the path is followed (thresholds ~2x the measured)
    assert sens.path_error_max <= 1.3 * qp.path_error_max  # measured ratios 0.91-1.10
    assert sens.path_error_mean <= 1.5 * qp.path_error_mean  # measured ratios 1.02-1.25
