"""The real-time API: prepare() before the measurement, feedback(x, t) from measurement to input.

Also the defects of the solver layer that the split exposed: a second closed loop that
inherited the previous one's state, and an RTI that reported no cost (so the value-decrease
certificate checked no step).
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.solvers import RtiSettings

RTI_VARIANTS = {
    "riccati": {"backend": "riccati"},
    "rti": {"backend": "rti"},  # the Riccati interior-point QP
    "rti-active-set": {"backend": "rti", "rti": RtiSettings(qp_solver="hpipm")},
}


def test_the_feedback_timer_covers_the_projection():
    """Regression: feedback_time once timed the QP call alone; the projection (8a) was outside every timer."""
    delay = 0.2
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"))
    c.step(ROBOT_X0)
    project = c.projector.project
    calls: list[str] = []

    def slow_project(*args, **kwargs):
        calls.append("project")
        time.sleep(delay)
        return project(*args, **kwargs)

    c.projector.project = slow_project  # type: ignore[method-assign]
    c.prepare()  # after the input was sent: needs no measurement
    # (the QP the preparation solves is for theta projected from the predicted state, once)
    assert calls == ["project"]
    calls.clear()
    s = c.feedback(ROBOT_X0 + np.array([0.01, 0.0, 0.0]))
    assert s.success and calls == ["project"]
    assert s.feedback_time >= delay, s.feedback_time  # the sleep lies inside the feedback's timer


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
    from mpfc.control.projection import CompiledProjection, _projection_function
    from mpfc.ocp.codegen import InPlaceCall

    problem = robot_problem(horizon=6)
    opts = mpfc.SolverOptions(backend="rti")
    python, fused = mpfc.Controller(problem, options=opts), mpfc.Controller(problem, options=opts)
    fused._compiled = CompiledProjection(fused.projector, InPlaceCall(_projection_function(problem.model, fused.projector)),
                                         None, None)
    a = mpfc.simulate(python, ROBOT_X0, duration=3.0, stop_at_end=False)
    b = mpfc.simulate(fused, ROBOT_X0, duration=3.0, stop_at_end=False)
    assert a.success and b.success
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-12)  # measured: 0.0
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("size", [mpfc.paths.projection.LOCAL_MAX, 8])
@pytest.mark.parametrize("plant", ["nominal", "mismatched"])
def test_the_local_search_of_a_compiled_controller_gives_the_same_closed_loop(plant, size):
    """A compiled controller (no output function) prepares a LocalSearch around the predicted
    output and projects a measurement near it in one call of Projector.local_function (or,
    for a search of more grid points than that takes, LocalSearch.cell and the compiled
    Newton refinement; size 8 makes most searches that); farther away, the whole grid. Here
    all three, uncompiled, against the Python projector: the same thetas and inputs, with the
    local search taken at most steps (nominal: every warm step) and the whole grid where the
    plant (speed x0.5) leaves the radius."""
    from mpfc.control.projection import CompiledProjection, _projection_function
    from mpfc.ocp.codegen import InPlaceCall

    problem = robot_problem(horizon=6)
    opts = mpfc.SolverOptions(backend="rti")
    python, fused = mpfc.Controller(problem, options=opts), mpfc.Controller(problem, options=opts)
    local = InPlaceCall(fused.projector.local_function(size))
    fused._compiled = CompiledProjection(fused.projector, InPlaceCall(_projection_function(problem.model, fused.projector)),
                                         local, InPlaceCall(fused.projector._solve))
    answered: list[bool] = []
    by_cell: list[bool] = []
    cell, call = mpfc.paths.projection.LocalSearch.cell, local.call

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
    mpfc.paths.projection.LocalSearch.cell = spy_cell
    try:
        b = mpfc.simulate(fused, ROBOT_X0, duration=3.0, stop_at_end=False, **kw)
    finally:
        mpfc.paths.projection.LocalSearch.cell = cell
    assert a.success and b.success
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-12)  # measured: 0.0
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
    hits = sum(answered)
    if plant == "nominal":
        # every search answered: the measurement's at every step after the first (cold) one, and
        # the predicted state's for the QP the preparation solves
        assert hits == len(answered) >= b.steps - 1, (hits, len(answered))
    else:
        assert 0 < hits < len(answered), (hits, len(answered))
    if size == 8:  # no search fits: LocalSearch.cell every time
        assert all(by_cell)
    elif plant == "nominal":  # near the path the search fits (~110 grid points here), at the start not (212-342)
        assert by_cell.count(False) >= b.steps // 2, by_cell


# -- the lean feedback: lazy predictions, a deferred clip of the plan, one fused guard ------
def test_positional_builds_the_frozen_record_its_constructor_builds():
    """mpfc._positional.positional: the same fields in the same instance dictionary, equally
    frozen; ``omit`` leaves fields out (for a descriptor to make), ``extra`` adds entries."""
    import dataclasses

    from mpfc._positional import positional
    from mpfc.solvers.base import SolveOutput

    values = tuple(range(len(dataclasses.fields(mpfc.ControlStep))))
    names = [f.name for f in dataclasses.fields(mpfc.ControlStep)]
    eager, fast = mpfc.ControlStep(*values), positional(mpfc.ControlStep)(*values)
    assert vars(fast) == vars(eager) == dict(zip(names, values, strict=True))
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.u = 1  # type: ignore[misc]
    assert dataclasses.replace(fast, u=-1).u == -1
    out = positional(SolveOutput)(*range(9))
    assert vars(out) == vars(SolveOutput(*range(9)))
    lean = positional(SolveOutput, omit=("f",), extra=("_note",))(*range(9))
    assert "f" not in vars(lean) and vars(lean)["_note"] == 8 and lean.feedback_time == 7
    with pytest.raises(TypeError):
        positional(SolveOutput)(*range(8))  # a field missing
    with pytest.raises(TypeError, match="not fields"):
        positional(SolveOutput, omit=("nope",))


def _eager_predictions(c: mpfc.Controller, x: np.ndarray, t: float) -> dict[str, np.ndarray]:
    """The predictions as the eager record made them from the solution ``x``: unpacked, the
    plan clipped to the OCP's input bounds."""
    tr = c.transcription
    z, w = tr.unpack(x)
    plan = np.clip(w, tr.ocp.w_lb, tr.ocp.w_ub)
    nx, nu = c.problem.model.nx, c.problem.model.nu
    return {"t_pred": t + c.problem.dt * np.arange(tr.horizon + 1), "x_pred": z[:, :nx], "theta_pred": z[:, nx],
            "u_pred": plan[:, :nu], "v_pred": plan[:, nu]}


@pytest.mark.parametrize("feedback", ["qp", "sensitivity"])
def test_the_predictions_made_on_first_access_equal_the_eager_ones(feedback):
    """A nominal feedback's record makes its five predictions when first read: equal to the
    eager record's (the plan clipped to the bounds, read-only views), read right away or
    after later steps (whose prepare clips the kept plan first); the applied input is the
    clipped plan's first row."""
    import dataclasses

    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(feedback=feedback)))
    x = np.asarray(ROBOT_X0, dtype=float)
    kept: list[tuple[mpfc.ControlStep, dict[str, np.ndarray]]] = []
    for k in range(12):
        s = c.feedback(x, k * c.problem.dt)
        if k > 0:  # a warm (RTI) step: the lean record
            assert s.success and not set(vars(s)) & {"t_pred", "x_pred", "u_pred", "theta_pred", "v_pred"}
            assert c._good is not None
            kept.append((s, _eager_predictions(c, c._good[0].copy(), k * c.problem.dt)))
            if k % 2:  # read now (before the next prepare clips the policy's plan)
                assert s.u_pred is not None
        c.prepare()
        x = np.asarray(s.x_pred[1]) + np.array([2e-3, -1e-3, 0.0])  # off the prediction: dz0 != 0
    for s, want in kept:
        for name, value in want.items():
            got = getattr(s, name)
            np.testing.assert_array_equal(got, value, err_msg=name)
            assert not got.flags.writeable
        np.testing.assert_array_equal(s.u, s.u_pred[0])
        assert s.v == s.v_pred[0]
        copy = dataclasses.replace(s)  # the dataclass's own constructor: every field eager
        assert all(np.array_equal(getattr(copy, n), getattr(s, n)) for n in want)


def test_the_plan_a_feedback_keeps_is_clipped_before_new_bounds_apply():
    """Controller.update clips the plan the last feedback kept (PolicyState.settle) before
    the new input bounds are written: the record and the fallback show the plan clipped to
    the bounds it was solved with."""
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"))
    s = c.step(ROBOT_X0)
    s = c.feedback(np.asarray(s.x_pred[1]))
    m = c.problem.model
    want = np.clip(c.transcription.unpack(c._good[0])[1][:, : m.nu], m.u_lb, m.u_ub)
    assert c.update(input_bounds=(m.u_lb / 2, m.u_ub / 2))
    np.testing.assert_array_equal(s.u_pred, want)  # not the halved bounds
    assert c._policy.plan is not None and np.array_equal(c._policy.plan[:, : m.nu], want)


def test_policy_accept_keeps_the_plan_and_clips_it_at_its_first_use():
    from mpfc.control.policy import FailurePolicy, PolicyAction, PolicyState, clip_plan

    lb, ub = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
    state = PolicyState(FailurePolicy(), 4, lb, ub, 1)
    raw = np.array([[1.5, -0.1], [0.5, 1.0], [-2.0, 3.0], [np.nan, 1.0]])
    plan = raw.copy()
    state.accept(plan)
    assert (state.age, state.failures, state.cold_start) == (0, 0, False)
    assert plan.flags.writeable and np.array_equal(plan, raw, equal_nan=True)  # not clipped yet
    kept = state.plan
    assert kept is plan and not plan.flags.writeable
    np.testing.assert_array_equal(plan, np.clip(raw, lb, ub))  # NaN stays NaN, as with numpy.clip
    assert clip_plan(plan, lb - 9, ub + 9) is plan  # read-only: taken as clipped, unchanged
    state.accept(raw.copy())
    d = state.failed(np.zeros(3))  # the shifted plan of a kept (unclipped) plan: clipped
    assert d.action is PolicyAction.PLAN
    np.testing.assert_array_equal(d.w, np.clip(raw[1], lb, ub))
    other = raw.copy()
    state.accept(other)
    state.settle()
    assert not other.flags.writeable and np.array_equal(other, np.clip(raw, lb, ub), equal_nan=True)


@pytest.mark.parametrize("projection", ["closest", "carry"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_measurement_is_refused_before_the_back_end(projection, bad, monkeypatch):
    """The feedback's guard is one fused test over (x, theta, d) after the projection; with
    ``projection="carry"`` nothing tests x before it, and the measurement is still refused
    (INVALID_INPUT naming x, theta NaN) before any back-end call; the failure policy applies
    the shifted plan."""
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"), projection=projection)
    s = c.step(ROBOT_X0)
    c.prepare()

    def called(*_a, **_k):
        raise AssertionError("the back-end was called")

    for name in ("feedback", "solve", "solve_first"):
        monkeypatch.setattr(c.backend, name, called)
    x = np.array(s.x_pred[1])
    x[1] = bad
    r = c.feedback(x)
    assert r.status is mpfc.SolverStatus.INVALID_INPUT
    assert r.message.startswith(f"x[1]: expected a finite number, got {bad}")
    assert math.isnan(r.theta) and r.action is mpfc.control.policy.PolicyAction.PLAN and np.isfinite(r.u).all()


@pytest.mark.parametrize(("backend", "compiled"), [("ipopt", False), ("fatrop", False), ("sqp", False),
                                                   ("riccati", False), ("rti", False),
                                                   ("riccati", True), ("rti", True)])  # compiled: in-place calls
@pytest.mark.slow
def test_no_backend_rewrites_the_arrays_a_lazy_record_reads_later(backend, compiled):
    """A nominal record reads its predictions from the back-end's solution arrays when first
    read, possibly after later steps: every registered back-end must hand back arrays it does
    not rewrite. The predictions of records read only at the end of the loop equal those of
    an identical loop that reads each record at once."""
    from mpfc.solvers.registry import backend_names

    assert backend in backend_names()
    names = ("t_pred", "x_pred", "u_pred", "theta_pred", "v_pred")

    def loop(read_at_once: bool) -> list[dict[str, np.ndarray]]:
        c = mpfc.Controller(robot_problem(horizon=6),
                            options=mpfc.SolverOptions(backend=backend, compiled=compiled))
        plant = mpfc.Plant(c.problem.model, c.problem.dt)
        x = np.asarray(ROBOT_X0, dtype=float)
        steps, now = [], []
        for k in range(6):
            s = c.step(x, k * c.problem.dt)
            steps.append(s)
            if read_at_once:
                now.append({n: np.array(getattr(s, n)) for n in names})
            x = plant.advance(x, s.u, k * c.problem.dt)
        if read_at_once:
            return now
        return [{n: np.array(getattr(s, n)) for n in names} for s in steps]

    late, early = loop(False), loop(True)
    for k, (a, b) in enumerate(zip(late, early, strict=True)):
        for n in names:
            np.testing.assert_array_equal(a[n], b[n], err_msg=f"step {k}: {n}")
