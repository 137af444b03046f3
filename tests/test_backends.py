"""Solver back-ends: each closes the robot benchmark's loop; compiled code; per-step caps."""

from __future__ import annotations

import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.ocp import codegen
from mpfc.solvers import BACKENDS, RtiSettings, SqpSettings, layout_of


@pytest.fixture(scope="module", params=BACKENDS)
def closed_loop(request) -> tuple[str, mpfc.SimulationResult]:
    controller = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend=request.param))
    return request.param, mpfc.simulate(controller, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)


@pytest.mark.slow
def test_every_backend_meets_the_benchmark_thresholds(closed_loop):
    name, r = closed_loop
    assert r.meta["backend"] == name
    # measured 2.5e-4 m (ipopt, fatrop, sqp, riccati), 2.7e-4 m (rti)
    assert r.path_error_max <= 6e-4, name
    assert r.input_violation_max <= 1e-6, name
    assert r.theta_monotone, name
    assert r.time_to_end is not None and r.time_to_end < 15.0, name
    assert r.success, (name, r.status_counts)


def test_rti_reports_its_preparation_apart():
    controller = mpfc.Controller(robot_problem(horizon=10), options=mpfc.SolverOptions(backend="rti"))
    first = controller.step(ROBOT_X0)
    assert first.preparation_time < first.feedback_time  # nothing to prepare before the cold first solve
    s = controller.step(ROBOT_X0 + np.array([0.01, 0.0, 0.0]))
    assert s.iterations == 1
    assert s.preparation_time > 0 and s.feedback_time > 0 and s.solve_time > 0


def test_rti_extra_iterations_only_when_the_step_is_large():
    opts = mpfc.SolverOptions(backend="rti", rti=RtiSettings(iterations=3, tolerance=1e-6))
    controller = mpfc.Controller(robot_problem(horizon=10), options=opts)
    controller.step(ROBOT_X0)
    far = controller.step(ROBOT_X0 + np.array([0.05, -0.05, 0.1]))  # a big jump: iterate
    assert far.iterations > 1


def test_layouts():
    assert layout_of("ipopt") == "constraint" and layout_of("fatrop") == "constraint"
    assert layout_of("sqp") == "bounds" and layout_of("rti") == "bounds"
    with pytest.raises(mpfc.ConfigurationError, match="backend"):
        mpfc.SolverOptions(backend="acados")
    with pytest.raises(mpfc.ConfigurationError, match="qp_solver"):
        mpfc.SolverOptions(backend="sqp", sqp=SqpSettings(qp_solver="no_such_qp"))


def test_gauss_newton_needs_a_least_squares_cost(user_cost_problem):
    problem = user_cost_problem
    with pytest.raises(mpfc.ConfigurationError, match="hessian"):
        mpfc.Controller(problem, options=mpfc.SolverOptions(backend="sqp"))
    exact = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="sqp", sqp=SqpSettings(hessian="exact")))
    exact.step((0.0, 0.0, 0.0))
    assert exact.step((0.01, 0.0, 0.0)).success


# -- per-step caps ---------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["ipopt", "fatrop", "sqp", "riccati"])
def test_iteration_cap_gives_max_iter_and_the_fallback(backend):
    controller = mpfc.Controller(robot_problem(horizon=10), options=mpfc.SolverOptions(backend=backend, max_iter=1))
    first = controller.step(ROBOT_X0)  # the cold first solve has its own cap
    assert first.success
    s = controller.step(ROBOT_X0 + np.array([0.05, -0.05, 0.05]))
    assert s.status is mpfc.SolverStatus.MAX_ITER
    assert s.fallback
    np.testing.assert_allclose(s.u, first.u_pred[1], atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_time_cap_gives_time_limit_and_the_fallback(backend):
    """The cap applies in the loop; the cold first solve before it is not capped.

    Regression: the test once stopped at step 0, where every back-end runs IPOPT, so the
    riccati SQP loop's own time check was never reached.
    """
    opts = mpfc.SolverOptions(backend=backend, max_time=1e-7)
    controller = mpfc.Controller(robot_problem(horizon=10), options=opts)
    first = controller.step(ROBOT_X0)
    assert first.success, first.message
    s = controller.step(ROBOT_X0 + np.array([0.05, -0.05, 0.05]))  # far enough that one iteration is not enough
    assert s.status is mpfc.SolverStatus.TIME_LIMIT, s.message
    assert s.fallback and not s.success
    np.testing.assert_allclose(s.u, first.u_pred[1], atol=1e-12)  # the shifted plan
    if backend == "riccati":  # stopped by the SQP loop itself, after its first iteration
        assert s.iterations == 1 and "own check" in s.message, (s.iterations, s.message)


# -- compiled evaluation ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("mpfc_cache"))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.slow
def test_compiled_and_interpreted_agree(backend, cache_dir):
    problem = robot_problem(horizon=4)
    steps = []
    for compiled in (False, True):
        opts = mpfc.SolverOptions(backend=backend, compiled=compiled, cache_dir=cache_dir)
        c = mpfc.Controller(problem, options=opts)
        assert c.build.compiled is compiled
        c.step(ROBOT_X0)  # the cold IPOPT initialization, then the back-end itself
        steps.append(c.step(ROBOT_X0 + np.array([0.01, -0.01, 0.02])))
    a, b = steps
    np.testing.assert_allclose(a.u_pred, b.u_pred, atol=1e-8)
    np.testing.assert_allclose(a.x_pred, b.x_pred, atol=1e-8)
    np.testing.assert_allclose(a.theta_pred, b.theta_pred, atol=1e-8)


@pytest.mark.slow
def test_code_cache_is_reused_and_rebuilt_on_change(cache_dir):
    opts = mpfc.SolverOptions(backend="rti", compiled=True, cache_dir=cache_dir)
    first = mpfc.Controller(robot_problem(horizon=6), options=opts).build
    built = codegen.build_count()
    again = mpfc.Controller(robot_problem(horizon=6), options=opts).build
    assert codegen.build_count() == built  # the hit compiled nothing
    changed = mpfc.Controller(robot_problem(horizon=7), options=opts).build
    assert first.compiled and not first.cache_hit
    assert first.code_bytes > 0 and first.compile_seconds > 0
    # the step's two phases, and the gains and forward pass of the QP feedback from the prepared solution
    assert set(first.functions) == {"mpfc_rti_preparation", "mpfc_rti_feedback", "mpfc_rc_gains", "mpfc_rti_fast"}
    assert again.code_bytes == 0 and again.compile_seconds == 0
    assert again.cache_hit and again.path == first.path
    assert not changed.cache_hit and changed.path != first.path
    assert codegen.build_count() > built  # the change compiled anew


@pytest.mark.slow
def test_compiled_nlpsol_cache(cache_dir):
    opts = mpfc.SolverOptions(backend="fatrop", compiled=True, cache_dir=cache_dir)
    first = mpfc.Controller(robot_problem(horizon=2), options=opts).build  # a horizon no other test builds
    built = codegen.build_count()
    again = mpfc.Controller(robot_problem(horizon=2), options=opts).build
    assert not first.cache_hit
    assert again.cache_hit and again.path == first.path
    assert codegen.build_count() == built  # the hit compiled nothing


def test_no_compiler_falls_back_with_a_warning(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    opts = mpfc.SolverOptions(backend="rti", compiled=True, cache_dir=str(tmp_path))
    with pytest.warns(mpfc.MPFCWarning, match="compiler"):
        c = mpfc.Controller(robot_problem(horizon=4), options=opts)
    assert not c.build.compiled
    assert c.step(ROBOT_X0).success


@pytest.mark.slow
def test_every_backend_handles_path_and_terminal_constraints(constrained_problem):
    """Rows c(x, u) <= 0 at every stage and E <= alpha at the end: same first plan, same closed loop."""
    x0 = np.array([0.0, 0.3, 0.0])
    plans, errors = {}, {}
    for backend in BACKENDS:
        controller = mpfc.Controller(constrained_problem, options=mpfc.SolverOptions(backend=backend))
        r = mpfc.simulate(controller, x0, duration=3.0, stop_at_end=False)
        if backend == "fatrop":
            # known: this FATROP build needs > 200 iterations on a few steps where the yaw
            # constraint becomes active; the failure is reported and the shifted plan applied
            assert set(r.status) <= {"success", "max_iter"} and r.fallback.sum() <= 3, r.status_counts
            assert np.array_equal(r.fallback, np.array([s != "success" for s in r.status]))
        else:
            assert r.success, (backend, r.status_counts)
        margin = np.abs(r.u[:, 1]) - 0.1 - 0.3 * r.u[:, 0]
        assert margin.max() <= 1e-6, backend  # c(x, u) <= 0 holds for the applied inputs
        assert np.sum(margin > -1e-6) >= 5, backend  # and is active on several steps
        errors[backend] = r.path_error_max
        plans[backend] = r.u[:2]  # before the constraint activates
    for backend in ("fatrop", "sqp", "riccati"):
        np.testing.assert_allclose(plans[backend], plans["ipopt"], atol=5e-8, err_msg=backend)  # measured 1.3e-8
    assert max(errors.values()) < 3e-3  # measured 1.07e-3 m (fatrop 8.6e-4)


def test_riccati_sqp_does_not_start_an_iteration_that_would_pass_max_time(monkeypatch):
    # a fake clock of the SQP loop: every reading advances 10 ms, so each iteration "takes" 10 ms;
    # with max_time = 35 ms the second iteration would end at 50 ms: it is not started (checking
    # only after it, the loop overshot max_time by up to one iteration: R7 of mpfc stress)
    import mpfc.solvers.riccati_sqp as rs

    controller = mpfc.Controller(robot_problem(horizon=10), options=mpfc.SolverOptions(backend="riccati"))
    assert controller.step(ROBOT_X0).success  # the cold first solve (IPOPT), uncapped
    controller.backend.options = mpfc.SolverOptions(backend="riccati", max_time=0.035)  # the SQP's cap from now on

    class Clock:
        now = 0.0

        @classmethod
        def perf_counter(cls) -> float:
            cls.now += 0.01
            return cls.now

    monkeypatch.setattr(rs, "time", Clock)
    s = controller.step(ROBOT_X0 + np.array([0.3, -0.3, 0.4]))  # far from the plan: more than one iteration needed
    assert s.status is mpfc.SolverStatus.TIME_LIMIT and "next iteration would pass it" in s.message
    assert s.iterations == 1
