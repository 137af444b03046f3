"""rti's sensitivity feedback (rti_feedback="sensitivity"): the prepared QP moved along its gains."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.solvers.riccati_qp import FeedbackOut, WarmStart, build_sqp_iteration


def test_the_gains_move_the_solution_as_the_qp_for_a_perturbed_initial_state():
    """correct(x*, K, dz0) equals the QP re-solved with dz0 added to its initial state, to
    first order: exactly while no bound changes activity (the barrier QP is linear in dz0)."""
    c = mpfc.Controller(robot_problem(horizon=8), options=mpfc.SolverOptions(backend="rti"))
    mpfc.simulate(c, ROBOT_X0, duration=3.0, stop_at_end=False)  # a plan with active input bounds
    tr = c.transcription
    it = build_sqp_iteration(tr, 50)
    x0, _, _ = c._warm_start()
    xd, pp = ca.DM(x0), ca.DM(np.r_[x0[tr.z_index[0]], tr.d])  # p = [z_init, d]
    data = it.rti_preparation(xd, pp)
    cold = ca.DM.zeros(it.rti_feedback.size1_in(3))
    out = FeedbackOut(*it.rti_feedback(xd, pp, data, cold, int(WarmStart.COLD)))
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
        c = mpfc.Controller(robot_problem(horizon=20), options=mpfc.SolverOptions(backend="rti", rti_feedback=feedback))
        out[feedback] = mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    return out


def test_on_the_nominal_robot_the_sensitivity_feedback_gives_the_qps_inputs(loops):
    """With theta predicted by the projection of the predicted state, dz0 is the (tiny)
    prediction error alone, and the inputs are the QP feedback's."""
    qp, sens = loops["qp"], loops["sensitivity"]
    assert sens.status_counts["success"] == sens.steps == 150
    np.testing.assert_allclose(sens.u, qp.u, rtol=0, atol=2e-8)  # measured 4.3e-9
    assert sens.path_error_max < 1.01 * qp.path_error_max  # measured: equal (2.66e-4)


def test_rti_feedback_is_checked():
    with pytest.raises(mpfc.ConfigurationError, match="rti_feedback: expected 'qp' or 'sensitivity', got 'fast'"):
        mpfc.SolverOptions(backend="rti", rti_feedback="fast")
    with pytest.raises(mpfc.ConfigurationError, match="rti_feedback: 'sensitivity' is one real-time iteration"):
        mpfc.SolverOptions(backend="rti", rti_feedback="sensitivity", rti_iterations=2)
    with pytest.raises(mpfc.ConfigurationError, match="rti_feedback: 'sensitivity' needs the Riccati QP"):
        mpfc.Controller(robot_problem(horizon=4),
                        options=mpfc.SolverOptions(backend="rti", rti_feedback="sensitivity", qp_solver="hpipm"))
