"""The real-time API: prepare() before the measurement, feedback(x, t) from measurement to input.

Also the defects of the solver layer that the split exposed: a second closed loop that
inherited the previous one's state, and an RTI that reported no cost (so the value-decrease
certificate checked no step).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.robot import ROBOT_X0, robot_problem

RTI_VARIANTS = {
    "riccati": {"backend": "riccati"},
    "rti": {"backend": "rti"},  # the Riccati interior-point QP
    "rti-active-set": {"backend": "rti", "qp_solver": "hpipm"},
}


def test_the_feedback_timer_covers_the_projection():
    """Regression: feedback_time once timed the QP call alone; the projection (8a) was outside every timer."""
    delay = 0.2
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"))
    c.step(ROBOT_X0)
    project = c.projector.project

    def slow_project(*args, **kwargs):
        time.sleep(delay)
        return project(*args, **kwargs)

    c.projector.project = slow_project  # type: ignore[method-assign]
    c.prepare()  # after the input was sent: needs no measurement, so no projection
    s = c.feedback(ROBOT_X0 + np.array([0.01, 0.0, 0.0]))
    assert s.success
    assert s.feedback_time >= delay, s.feedback_time
    assert s.preparation_time < delay, s.preparation_time  # the projection is not preparation


def test_step_is_prepare_then_feedback():
    problem = robot_problem(horizon=6)
    opts = mpfc.SolverOptions(backend="rti")
    a, b = mpfc.Controller(problem, options=opts), mpfc.Controller(problem, options=opts)
    x = np.asarray(ROBOT_X0, dtype=float)
    for _ in range(4):
        sa = a.step(x)
        b.prepare()
        b.prepare()  # a second prepare before the feedback does nothing
        sb = b.feedback(x)
        np.testing.assert_array_equal(sa.u, sb.u)
        np.testing.assert_array_equal(sa.x_pred, sb.x_pred)
        assert sa.preparation_time > 0 and sa.feedback_time > 0
        x = sa.x_pred[1] + np.array([0.002, -0.001, 0.0])


def test_a_simulation_records_preparation_and_feedback():
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"))
    r = mpfc.simulate(c, ROBOT_X0, duration=1.0, stop_at_end=False)
    assert r.preparation_time.shape == r.feedback_time.shape == (r.steps,)
    assert np.all(r.preparation_time[1:] > 0) and np.all(r.feedback_time > 0)
    summary = r.summary()
    assert summary["preparation_ms_median"] > 0 and summary["feedback_ms_median"] > 0


@pytest.mark.parametrize("name", list(RTI_VARIANTS))
def test_a_second_closed_loop_equals_a_fresh_controllers(name):
    """Regression: the active-set RTI kept the previous loop's active set (and, before, the
    Riccati back-ends their interior point's warm start) into the next closed loop."""
    problem = robot_problem(horizon=10)
    opts = mpfc.SolverOptions(**RTI_VARIANTS[name])
    used = mpfc.Controller(problem, options=opts)
    mpfc.simulate(used, ROBOT_X0, duration=3.0, stop_at_end=False)
    counts = (getattr(used.backend, "predictor_hits", 0), getattr(used.backend, "predictor_misses", 0))
    again = mpfc.simulate(used, ROBOT_X0, duration=3.0, stop_at_end=False)
    fresh_controller = mpfc.Controller(problem, options=opts)
    fresh = mpfc.simulate(fresh_controller, ROBOT_X0, duration=3.0, stop_at_end=False)
    assert again.success and fresh.success
    np.testing.assert_array_equal(again.u, fresh.u)  # bitwise: the same computation
    np.testing.assert_array_equal(again.iterations, fresh.iterations)
    if name == "rti-active-set":  # and the same predictor decisions
        second = (used.backend.predictor_hits - counts[0], used.backend.predictor_misses - counts[1])
        assert second == (fresh_controller.backend.predictor_hits, fresh_controller.backend.predictor_misses)
        # the new loop's cold first step forgets the previous loop's active set, as a fresh one has none
        used.reset()
        used.step(ROBOT_X0)
        assert used.backend.active_set is None


@pytest.mark.parametrize("name", ["rti", "rti-active-set"])
def test_the_certificate_checks_every_step_of_an_rti_run(name):
    """Regression: the default RTI reported cost NaN, so the certificate checked 0 steps.

    The cost is the value of the returned plan, checked here against the NLP's own objective.
    """
    problem = robot_problem(horizon=10)
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(**RTI_VARIANTS[name]))
    r = mpfc.simulate(c, ROBOT_X0, duration=2.0, stop_at_end=False)
    assert r.success
    assert np.isfinite(r.cost).all()
    assert r.certificate()["steps_checked"] == r.steps - 1
    # the last step's cost against the transcription's objective at its plan
    tr = c.transcription
    s = c.feedback(r.x_final)
    z = np.c_[s.x_pred, s.theta_pred]
    w = np.c_[s.u_pred, s.v_pred]
    objective = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
    expected = float(objective(tr.pack(z, w), np.r_[r.x_final, s.theta, tr.d]))  # p = [z_init, d]
    assert s.cost == pytest.approx(expected, rel=1e-9)


def test_the_projection_of_a_compiled_controller_gives_the_same_closed_loop():
    """A compiled controller projects with one generated function of the measured state
    (h(x) and Projector.closest_function); here that function, uncompiled, in place of the
    Python projector: the same thetas and inputs over a closed loop."""
    from mpfc.codegen import InPlaceCall

    problem = robot_problem(horizon=6)
    opts = mpfc.SolverOptions(backend="rti")
    python, fused = mpfc.Controller(problem, options=opts), mpfc.Controller(problem, options=opts)
    fused._theta_call = InPlaceCall(fused._projection_function())
    a = mpfc.simulate(python, ROBOT_X0, duration=3.0, stop_at_end=False)
    b = mpfc.simulate(fused, ROBOT_X0, duration=3.0, stop_at_end=False)
    assert a.success and b.success
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-12)  # measured: 0.0
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("size", [mpfc.projection.LOCAL_MAX, 8])
@pytest.mark.parametrize("plant", ["nominal", "mismatched"])
def test_the_local_search_of_a_compiled_controller_gives_the_same_closed_loop(plant, size):
    """A compiled controller (no output function) prepares a LocalSearch around the predicted
    output and projects a measurement near it in one call of Projector.local_function (or,
    for a search of more grid points than that takes, LocalSearch.cell and the compiled
    Newton refinement; size 8 makes most searches that); farther away, the whole grid. Here
    all three, uncompiled, against the Python projector: the same thetas and inputs, with the
    local search taken at most steps (nominal: every warm step) and the whole grid where the
    plant (speed x0.5) leaves the radius."""
    from mpfc.codegen import InPlaceCall

    problem = robot_problem(horizon=6)
    opts = mpfc.SolverOptions(backend="rti")
    python, fused = mpfc.Controller(problem, options=opts), mpfc.Controller(problem, options=opts)
    fused._theta_call = InPlaceCall(fused._projection_function())
    fused._local_call = local = InPlaceCall(fused.projector.local_function(size))
    fused._newton_call = InPlaceCall(fused.projector._solve)
    answered: list[bool] = []
    by_cell: list[bool] = []
    cell, call = mpfc.projection.LocalSearch.cell, local.call

    def spy_cell(self, point):
        out = cell(self, point)
        answered.append(out is not None)
        by_cell.append(True)
        return out

    def spy_call():
        call()
        answered.append(bool(local.res[1][0]))
        by_cell.append(False)

    local.call = spy_call
    model = problem.model
    slow = mpfc.Model(dynamics=lambda x, u: ca.vertcat(0.5 * u[0] * ca.cos(x[2]), 0.5 * u[0] * ca.sin(x[2]), u[1]),
                      states=model.state_names, inputs=model.input_names, input_bounds=(model.u_lb, model.u_ub))
    kw = {"plant": slow} if plant == "mismatched" else {}
    a = mpfc.simulate(python, ROBOT_X0, duration=3.0, stop_at_end=False, **kw)
    mpfc.projection.LocalSearch.cell = spy_cell
    try:
        b = mpfc.simulate(fused, ROBOT_X0, duration=3.0, stop_at_end=False, **kw)
    finally:
        mpfc.projection.LocalSearch.cell = cell
    assert a.success and b.success
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-12)  # measured: 0.0
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
    hits = sum(answered)
    if plant == "nominal":
        assert hits == b.steps - 1  # every step after the first (cold) one
    else:
        assert 0 < hits < b.steps - 1, (hits, len(answered))
    if size == 8:  # no search fits: LocalSearch.cell every time
        assert all(by_cell)
    elif plant == "nominal":  # near the path the search fits (~110 grid points here), at the start not (212-342)
        assert by_cell.count(False) >= b.steps // 2, by_cell
