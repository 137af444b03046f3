"""rti's default QP feedback: the QP solved for the predicted state in the preparation, its
solution moved to the measured state along the gains where that solves the QP there."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.solvers import RtiSettings
from mpfc.solvers.riccati_qp import TAU, FastOut, FeedbackOut, WarmStart, build_sqp_iteration


def _solved_qp(horizon: int):
    c = mpfc.Controller(robot_problem(horizon=horizon), options=mpfc.SolverOptions(backend="rti"))
    mpfc.simulate(c, ROBOT_X0, duration=3.0, stop_at_end=False)  # a plan with active input bounds
    tr = c.transcription
    it = build_sqp_iteration(tr, 50)
    x0, _, _ = c._warm_start()
    xd, pp = ca.DM(x0), ca.DM(np.r_[x0[tr.z_index[0]], tr.d])  # p = [z_init, d]
    data = it.rti_preparation(xd, pp)
    cold = ca.DM.zeros(it.rti_feedback.size1_in(3))
    out = FeedbackOut(*it.rti_feedback(xd, pp, data, cold, int(WarmStart.COLD)))
    return tr, it, xd, pp, data, cold, out


def test_the_forward_pass_is_the_qps_solution_for_a_nearby_state_and_says_when_it_is_not():
    tr, it, xd, pp, data, cold, out = _solved_qp(8)
    assert float(out.mu) < 1e-6
    K = it.parts["gains"](data, out.ipm_state)
    nz = tr.ocp.nz
    for j in range(nz):
        d = np.zeros(nz)
        d[j] = 1e-3
        dp = ca.DM(np.r_[d, np.zeros(tr.d.size)])
        fast = FastOut(*it.parts["fast"](xd, pp + dp, data, out.ipm_state, K, out.x_next, d))
        again = FeedbackOut(*it.rti_feedback(xd, pp + dp, data, cold, int(WarmStart.COLD)))
        assert float(fast.ratio) <= TAU and float(fast.mu) <= float(out.mu) * (1 + 1e-9)  # accepted
        assert np.all(np.asarray(fast.ipm_next) >= 0)
        step = float(np.abs(np.asarray(again.x_next) - np.asarray(out.x_next)).max())
        assert step > 1e-4  # the initial state moves the plan ...
        assert float(np.abs(np.asarray(fast.x_next) - np.asarray(again.x_next)).max()) < 1e-9 + 1e-6 * step  # measured 6e-12 to 9e-11
    # a start 1 m off the prediction saturates inputs the prepared plan had free: refused
    d = np.zeros(nz)
    d[1] = 1.0
    dp = ca.DM(np.r_[d, np.zeros(tr.d.size)])
    fast = FastOut(*it.parts["fast"](xd, pp + dp, data, out.ipm_state, K, out.x_next, d))
    assert float(fast.ratio) > 1.0  # measured 25


@pytest.fixture(scope="module")
def loops():
    out = {}
    settings = {"fast": RtiSettings(), "interior point": RtiSettings(iterations=2, tolerance=1e9)}
    for name, rti in settings.items():  # (two iterations with an infinite tolerance: one QP by the interior point)
        c = mpfc.Controller(robot_problem(horizon=20), options=mpfc.SolverOptions(backend="rti", rti=rti))
        out[name] = (mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False), c.backend)
    return out


@pytest.mark.slow
def test_on_the_nominal_robot_the_forward_pass_gives_the_interior_points_inputs(loops):
    (fast, backend), (ipm, ipm_backend) = loops["fast"], loops["interior point"]
    assert fast.status_counts["success"] == fast.steps == 150
    assert backend.forward_passes >= 100  # measured 138 of the 149 warm steps
    assert ipm_backend.forward_passes == 0
    np.testing.assert_allclose(fast.u, ipm.u, rtol=0, atol=2e-8)  # measured 5.0e-9
    assert fast.path_error_max < 1.01 * ipm.path_error_max  # measured: equal to 4e-11 (2.657e-4)
