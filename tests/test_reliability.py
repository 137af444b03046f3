"""Reliability mechanisms, each with a test that fails without it: the input guard, the failure
policy, no poisoning, soft starts, the independent violation check, the fault hook, stalls.

Problem: the unicycle on the line r(theta) = (theta, 0, 0), N = 8 (fast); the two-link arm of
``examples/two_link_arm.toml`` for state bounds.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import mpfc
import mpfc.models
from mpfc.control.faults import FAULT_KINDS, Fault, FaultyBackend, InjectedFault
from mpfc.control.policy import FailurePolicy, PolicyAction, PolicyState, nearest_zero
from mpfc.files import problem_file as config
from mpfc.problem.soft import SoftConstraints
from mpfc.sim.result import ViolationCheck

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
N, DT = 8, 0.1
X0 = np.array([0.0, 0.05, 0.0])


@pytest.fixture(scope="module")
def problem(line10) -> mpfc.PathFollowingProblem:
    return line10(N)


def _advance(problem, x, u):
    return x + DT * problem.model.rhs(x, u)


@pytest.fixture(scope="module")
def shared(problem) -> mpfc.Controller:
    """One controller for the guard's tests (reset by each)."""
    return mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))


@pytest.fixture
def ctl(shared, monkeypatch) -> mpfc.Controller:
    shared.reset()
    yield shared
    shared.reset()


def _no_solver(controller, monkeypatch):
    """Make every back-end call fail the test: the guard must refuse before the solver."""

    def called(*_a, **_k):
        raise AssertionError("the solver was called")

    monkeypatch.setattr(controller.backend, "solve", called)
    monkeypatch.setattr(controller.backend, "solve_first", called)
    monkeypatch.setattr(controller.backend, "feedback", called)  # a warm step solves in the back-end's feedback


# -- the input guard ---------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [0, 1, 2])
def test_guard_refuses_a_non_finite_state_naming_the_index(ctl, monkeypatch, bad, index):
    c = ctl
    c.step(X0)
    _no_solver(c, monkeypatch)
    x = X0.copy()
    x[index] = bad
    s = c.step(x)
    assert s.status is mpfc.SolverStatus.INVALID_INPUT
    assert s.message == f"x[{index}]: expected a finite number, got {bad}"
    assert s.action is PolicyAction.PLAN and np.isfinite(s.u).all()


def test_guard_refuses_a_non_finite_time(ctl, problem, monkeypatch):
    c = ctl
    _no_solver(c, monkeypatch)
    s = c.step(X0, t=math.nan)
    assert s.status is mpfc.SolverStatus.INVALID_INPUT and s.message.startswith("t[0]: expected a finite number")
    assert s.action is PolicyAction.SAFE_STOP  # no plan yet: the input nearest zero
    np.testing.assert_array_equal(s.u, nearest_zero(problem.model.u_lb, problem.model.u_ub))


_SITES = [("x_opt", "warm_start"), ("lam_x", "warm_start.lam_x"), ("lam_g", "warm_start.lam_g"), ("theta", "theta")]


@pytest.mark.parametrize(
    ("site", "field", "bad"),
    [(s, f, b) for s, f in _SITES for b in (math.nan, math.inf, -math.inf)]
    + [("lower", "bounds.lower", math.nan), ("upper", "bounds.upper", math.nan)],  # +-inf is a valid bound
)
def test_guard_checks_the_warm_start_theta_and_bounds(ctl, monkeypatch, site, field, bad):
    c = ctl
    c.step(X0)
    tr = c.transcription
    if site in ("x_opt", "lam_x", "lam_g"):
        x, lx, lg = c._good
        arr = {"x_opt": x, "lam_x": lx, "lam_g": lg}[site]
        arr[-1 if site == "lam_g" else -5] = bad  # entries the shift keeps (the last stage's)
    elif site == "theta":
        monkeypatch.setattr(c, "initial_theta", lambda x, t: bad)
    else:
        lbx, ubx = tr.bounds(np.r_[X0, 0.0])
        arr = (lbx if site == "lower" else ubx).copy()
        arr[9] = bad
        bounds = (arr, ubx) if site == "lower" else (lbx, arr)
        monkeypatch.setattr(type(tr), "bounds", lambda self, params: bounds)
    _no_solver(c, monkeypatch)
    s = c.step(X0)
    assert s.status is mpfc.SolverStatus.INVALID_INPUT, s.message
    assert s.message.startswith(f"{field}["), s.message
    assert np.isfinite(s.u).all()


# -- the failure policy (the rules of mpfc.control.policy, without a solver) -----------------------------
def test_policy_shifted_plan_then_safe_stop_then_cold_start():
    lb, ub = np.array([0.0, -1.0, 0.0]), np.array([2.0, 1.0, 0.5])
    st = PolicyState(FailurePolicy(cold_start_after=3), horizon=4, w_lb=lb, w_ub=ub, nu=2)
    assert st.cold_start  # nothing solved yet
    plan = np.array([[1.0, 0.1, 0.2], [1.1, 0.2, 0.3], [1.2, 0.3, 0.4], [1.3, 0.4, 0.5]])
    d = st.succeeded(plan)
    assert d.action is PolicyAction.NOMINAL and not st.cold_start
    np.testing.assert_array_equal(d.w, plan[0])
    actions = [st.failed(np.zeros(3)) for _ in range(5)]
    for age in (1, 2, 3):  # N - 1 = 3 steps of the shifted plan
        np.testing.assert_array_equal(actions[age - 1].w, plan[age])
        assert actions[age - 1].action is PolicyAction.PLAN
    assert [a.cold_start for a in actions] == [False, False, True, True, True]  # after k = 3 failures
    assert actions[3].action is PolicyAction.SAFE_STOP
    np.testing.assert_array_equal(actions[3].w, [0.0, 0.0, 0.0])  # the admissible input nearest zero
    back = st.succeeded(plan * 0.5)
    assert back.action is PolicyAction.NOMINAL and back.failures == 0 and not st.cold_start


def test_policy_safe_input_is_used_clipped_and_replaced_when_it_fails():
    lb, ub = np.array([0.5, -1.0]), np.array([2.0, 1.0])
    st = PolicyState(FailurePolicy(safe_input=lambda x: [5.0, -x[0]]), horizon=3, w_lb=lb, w_ub=ub, nu=2)
    d = st.failed(np.array([0.25, 0.0]))
    assert d.action is PolicyAction.SAFE_STOP
    np.testing.assert_array_equal(d.w, [2.0, -0.25])  # clipped to the bounds
    broken = PolicyState(FailurePolicy(safe_input=lambda x: [math.nan, 0.0]), horizon=3, w_lb=lb, w_ub=ub, nu=2)
    d = broken.failed(np.zeros(2))
    np.testing.assert_array_equal(d.w, [0.5, 0.0])  # nearest zero instead
    assert "safe_input returned" in d.note
    with pytest.raises(mpfc.ConfigurationError, match="cold_start_after"):
        FailurePolicy(cold_start_after=0)


def test_first_failed_step_applies_the_safe_input_not_the_failed_iterate(problem):
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt", max_iter=1, first_max_iter=1))
    s = c.step(X0)
    assert s.status is mpfc.SolverStatus.MAX_ITER and s.action is PolicyAction.SAFE_STOP
    np.testing.assert_array_equal(s.u, nearest_zero(problem.model.u_lb, problem.model.u_ub))


# -- the fault-injection hook -------------------------------------------------------------------
EXPECTED = {"max_iter": "max_iter", "infeasible": "infeasible", "nan": "numerical_error",
            "nan_success": "numerical_error", "timeout": "time_limit", "exception": "solver_internal",
            "overrun": "time_limit"}


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_each_fault_kind_gives_its_status_and_the_plan(problem, kind):
    opts = mpfc.SolverOptions(backend="ipopt", max_time=1.0 if kind == "overrun" else None)  # a generous cap on a shared machine
    c = mpfc.Controller(problem, options=opts, faults=[Fault(kind, start=1, overrun=1.2)])
    assert isinstance(c.backend, FaultyBackend)
    s0 = c.step(X0)
    s1 = c.step(_advance(problem, X0, s0.u))
    assert s1.status.value == EXPECTED[kind], s1.message
    assert s1.action is PolicyAction.PLAN
    np.testing.assert_allclose(s1.u, s0.u_pred[1], atol=1e-12)
    assert np.isfinite(s1.u).all()
    s2 = c.step(_advance(problem, X0, s1.u))
    assert s2.success  # the burst is over: nominal at once
    assert c.backend.injected == [(1, kind)]


def test_fault_schedule_and_exception_type():
    f = Fault("max_iter", start=2, burst=3, period=2)
    assert [n for n in range(14) if f.hits(n)] == [2, 3, 4, 7, 8, 9, 12, 13]
    assert [n for n in range(6) if Fault("nan", steps=[1, 4]).hits(n)] == [1, 4]
    assert issubclass(InjectedFault, RuntimeError)
    with pytest.raises(mpfc.ConfigurationError, match="kind: expected one of"):
        Fault("gremlins")


@pytest.mark.parametrize("backend", ["fatrop", "sqp", "riccati", "rti"])
def test_the_hook_wraps_every_backend(problem, backend):
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend=backend), faults=[Fault("nan_success", start=1)])
    s0 = c.step(X0)
    s1 = c.step(_advance(problem, X0, s0.u))
    assert s0.success and s1.status is mpfc.SolverStatus.NUMERICAL_ERROR and s1.action is PolicyAction.PLAN
    assert c.step(_advance(problem, X0, s1.u)).success


# -- no poisoning -------------------------------------------------------------------------------
def _states(problem, steps, faults=None):
    """Closed loop on the Euler model; returns the steps and the controller."""
    c = mpfc.Controller(problem, faults=faults, options=mpfc.SolverOptions(backend="ipopt"))
    x, out = X0.copy(), []
    for _ in range(steps):
        s = c.step(x)
        out.append((x.copy(), s))
        x = _advance(problem, x, s.u)
    return out, c


def test_after_k_failures_the_next_solve_equals_a_fresh_controllers(problem):
    run, c = _states(problem, 6, faults=[Fault("nan", start=2, burst=3)])
    assert [s.action.value for _, s in run[:5]] == ["nominal", "nominal", "plan", "plan", "plan"]
    x5, s5 = run[5]
    assert s5.success and s5.cold_start
    fresh = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")).step(x5)
    np.testing.assert_allclose(s5.u_pred, fresh.u_pred, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s5.x_pred, fresh.x_pred, rtol=0, atol=1e-9)
    assert s5.theta == pytest.approx(fresh.theta, abs=1e-12)


def test_what_a_failed_solve_returned_never_reaches_later_solves(problem):
    # one failure of each kind at step 2: the following solves warm-start from the last good
    # solution, so they agree to rounding whatever garbage (NaN, max_iter iterate, exception) it was
    runs = {kind: _states(problem, 5, faults=[Fault(kind, start=2)])[0] for kind in ("nan", "max_iter", "exception")}
    ref = runs["nan"]
    for kind, run in runs.items():
        assert run[2][1].fallback, kind
        for (xa, sa), (xb, sb) in zip(run[3:], ref[3:], strict=True):
            np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-12)
            np.testing.assert_allclose(sa.u_pred, sb.u_pred, rtol=0, atol=1e-9)


# -- soft constraints and infeasible starts -------------------------------------------------------
@pytest.fixture(scope="module")
def arm():
    pf = config.load(EXAMPLES / "two_link_arm.toml")
    prob = dataclasses.replace(pf.path_following, horizon=8)
    x0 = np.array(pf.x0, dtype=float)
    x0[2] = prob.model.x_ub[2] + 1.0  # a joint speed 1 rad/s above its bound
    return prob, x0


def test_hard_infeasible_start_is_classified_at_step_0_naming_the_bound(arm):
    prob, x0 = arm
    s = mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")).step(x0)
    assert s.status is mpfc.SolverStatus.INFEASIBLE_INITIAL_STATE
    assert s.message.startswith("x_ub[2] (") and "got" in s.message
    assert s.action is PolicyAction.SAFE_STOP


def test_soft_start_outside_the_bounds_is_solved_with_its_slack(arm):
    prob, x0 = arm
    soft = dataclasses.replace(prob, soft=SoftConstraints(state_bounds=1e4))
    c = mpfc.Controller(soft, options=mpfc.SolverOptions(backend="ipopt"))
    # the example's terminal braking rows are derived from the state bounds: soft with them
    assert [name for name, _ in c.transcription.slack_index] == ["state_bounds", "terminal_braking"]
    s = c.step(x0)
    assert s.success, s.message
    assert 0.5 < s.slack["state_bounds"] < 1.0  # measured 0.95: the first interval cannot shed all of it
    inside = c.step(np.array(config.load(EXAMPLES / "two_link_arm.toml").x0, dtype=float))
    assert inside.success


def test_a_backend_without_slacks_refuses_soft_constraints_by_name(arm):
    prob, _ = arm
    soft = dataclasses.replace(prob, soft=SoftConstraints(state_bounds=1e4))
    with pytest.raises(mpfc.ConfigurationError, match=r"backend: 'sqp' cannot take soft constraints .*expected one of "
                                                      r"\['ipopt', 'riccati', 'rti'\]"):
        mpfc.Controller(soft, options=mpfc.SolverOptions(backend="sqp"))


def test_no_state_bound_on_stage_0(arm):
    prob, _ = arm
    tr = mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")).transcription
    z0 = tr.z_index[0]
    assert np.all(np.isinf(tr.lbx[z0])) and np.all(np.isinf(tr.ubx[z0]))
    assert np.isfinite(tr.ubx[tr.z_index[1]][2])  # stage 1 carries them


# -- the independent violation check -------------------------------------------------------------
def test_violations_are_found_by_mpfc_not_the_solver(arm):
    prob, _ = arm
    x0 = np.array(config.load(EXAMPLES / "two_link_arm.toml").x0, dtype=float)
    # a disturbance the controller's model does not know pushes joint speed 1 over its bound
    res = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), x0, duration=0.6, stop_at_end=False, options=mpfc.SimulationOptions(disturbance=lambda t, x: ca.vertcat(0, 0, 40.0, 0)))
    ub = prob.model.x_ub[2]
    over = [(k, x[2] - ub) for k, x in enumerate(np.vstack([res.x, res.x_final])) if x[2] - ub > 1e-9 * (1 + ub)]
    assert over, "the disturbance should push q1' over its bound"
    recorded = {(v.step, v.name): v.magnitude for v in res.violations}
    for k, mag in over:
        assert recorded[(k, f"x_ub[2] ({prob.model.state_names[2]} <= {ub:.6g})")] == pytest.approx(mag, rel=1e-12)
    check = ViolationCheck(prob.model)
    assert check.input(0, x0, prob.model.u_ub + 0.5)[0].name.startswith("u_ub[0]")


def test_the_independent_check_counts_c_x_u_and_a_non_finite_constraint_value():
    # c(x, u) = (u1 - 1, sqrt(x1) - 1): at x1 = -1 the second is NaN, which "NaN > tol" would pass
    m = mpfc.Model(dynamics=lambda x, u: ca.vertcat(u[0], u[1]), states=2, inputs=2,
                   constraints=lambda x, u: ca.vertcat(u[0] - 1.0, ca.sqrt(x[0]) - 1.0))
    check = ViolationCheck(m)
    assert check.input(3, np.array([0.25, 0.0]), np.array([0.5, 0.0])) == []
    names = {v.name: v.magnitude for v in check.input(3, np.array([-1.0, 0.0]), np.array([1.5, 0.0]))}
    assert names == {"c[0]": pytest.approx(0.5), "c[1]": float("inf")}


# -- the status vocabulary ----------------------------------------------------------------------
def test_every_native_outcome_maps_and_unknown_codes_keep_their_raw_value():
    from mpfc.solvers.base import nlpsol_status
    from mpfc.solvers.status import STATUS_TABLES, hpipm_status, ipopt_status

    assert len(STATUS_TABLES["ipopt"]) == 20 and len(STATUS_TABLES["fatrop"]) == 11
    for table in STATUS_TABLES.values():
        assert all(isinstance(s, mpfc.SolverStatus) for s in table.values())
    for text, status in STATUS_TABLES["ipopt"].items():
        assert nlpsol_status({"return_status": text}, "ipopt") == (status, text)
    assert nlpsol_status({"return_status": "3", "success": True}, "fatrop")[0] is mpfc.SolverStatus.ACCEPTABLE
    assert ipopt_status("Brand_New_Code") is mpfc.SolverStatus.SOLVER_INTERNAL
    for stats, plugin in (({"return_status": "Brand_New_Code"}, "ipopt"), ({"return_status": "77"}, "fatrop"),
                          ({"return_status": "qp went away"}, "sqpmethod"), ({}, "fatrop"),
                          ({"return_status": None}, "ipopt")):
        status, message = nlpsol_status(stats, plugin)
        assert status is mpfc.SolverStatus.SOLVER_INTERNAL, (stats, plugin)
        assert repr(stats.get("return_status", "unknown"))[:8] in message or "77" in message
    assert hpipm_status(3)[0] is mpfc.SolverStatus.NUMERICAL_ERROR
    assert hpipm_status("weird") == (mpfc.SolverStatus.SOLVER_INTERNAL, "hpipm 'weird' (unknown)")


# -- stalls -------------------------------------------------------------------------------------
def test_a_loop_that_makes_no_progress_is_reported_stalled(problem):
    # a plant that does not move (its actuators dead): theta (projected) and the path error freeze
    frozen = mpfc.Model(dynamics=lambda x, u: ca.DM.zeros(3), states=3, inputs=2,
                        input_bounds=(problem.model.u_lb, problem.model.u_ub))
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))
    res = mpfc.simulate(c, X0, duration=1.5, plant=frozen, stop_at_end=False, options=mpfc.SimulationOptions(stall_time=1.0))
    assert res.stalled_at == pytest.approx(1.0, abs=1e-9)
    assert res.summary()["stalled_at"] == res.stalled_at
    moving = mpfc.simulate(c, X0, duration=1.5, stop_at_end=False, options=mpfc.SimulationOptions(stall_time=1.0))
    assert moving.stalled_at is None


# -- time budgets -------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["ipopt", "riccati"])
def test_a_cold_start_inside_the_loop_has_the_time_cap(problem, backend):
    # 3 failed solves (steps 1-3) make step 4 a cold start; only the loop's first solve is
    # uncapped, so step 4's IPOPT has max_time = 0.1 ms as its wall-time limit and stops after
    # its first iteration (before: it ran uncapped to convergence, ~10 iterations, and every
    # later cold start after an over-budget step did too: R7's overshoot of hundreds of ms)
    opts = mpfc.SolverOptions(backend=backend, max_time=1e-4)
    if backend == "riccati":  # the SQP's own cold start (the default is IPOPT's, the ipopt case)
        opts = dataclasses.replace(opts, riccati=dataclasses.replace(opts.riccati, cold_start="sqp"))
    c = mpfc.Controller(problem, options=opts, faults=[Fault("max_iter", start=1, burst=3)])
    x = X0
    steps = []
    for _ in range(5):
        steps.append(c.step(x))
        x = _advance(problem, x, steps[-1].u)
    assert steps[0].success and steps[4].cold_start
    assert steps[4].status is mpfc.SolverStatus.TIME_LIMIT
    if backend == "riccati":  # its SQP cold start: stopped after its first iteration
        assert steps[4].message.startswith("max_time") and steps[4].iterations == 1, steps[4].message
        return
    # stopped by mpfc's iteration callback at iteration 0 (the set-up alone passed 0.1 ms), not
    # after IPOPT's next iteration by its own max_wall_time (the message said "WallTime")
    assert "next IPOPT iteration" in steps[4].message and steps[4].iterations == 0, steps[4].message


def test_a_capped_warm_ipopt_solve_stops_before_an_iteration_that_would_pass_the_cap(problem):
    # the ipopt back-end's warm solve has the cold start's rule too (before: only IPOPT's
    # max_wall_time, checked after an iteration, so R7's warm steps at a 20 ms cap overshot
    # it by more than one iteration + 1 ms)
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt", max_time=10.0))
    x = X0
    steps = [c.step(x)]  # the cold first solve, uncapped
    x = _advance(problem, x, steps[-1].u)
    steps.append(c.step(x))  # a warm solve well inside its generous cap: the callback lets it converge
    assert steps[1].success and not steps[1].cold_start, steps[1].message
    x = _advance(problem, x, steps[-1].u)
    # the warm solve's cap reads a clock that moves 6 s per reading: at iteration 0 the set-up
    # took 6 s, so the next iteration could end at 12 s > 10 s and the solve stops there
    ticks = iter(np.arange(0.0, 6000.0, 6.0))
    c.backend._warm_cap.clock = lambda: float(next(ticks))
    steps.append(c.step(x))
    s = steps[2]
    assert not s.cold_start and s.status is mpfc.SolverStatus.TIME_LIMIT, (s.status, s.message)
    assert "next IPOPT iteration" in s.message and s.iterations == 0, s.message
    assert s.fallback and not s.success


def test_a_capped_cold_ipopt_solve_stops_before_an_iteration_that_would_pass_the_cap():
    from mpfc.solvers import base

    x = ca.MX.sym("x")
    cap = base._WallCap({"x": x, "g": ca.vertcat(x, x), "p": ca.MX.sym("p", 3)}, cap=0.010)
    clock = iter([0.0, 0.004, 0.005, 0.0055, 0.0065])
    cap.clock = lambda: next(clock)
    cap.start()  # t = 0
    args = [np.zeros(n) for n in (1, 1, 2, 1, 2, 3)]  # x, f, g, lam_x, lam_g, lam_p
    assert float(cap(*args)) == 0  # iteration 0 at 4 ms (the set-up): 4 + 4 <= 10, go on
    assert float(cap(*args)) == 0  # 5 ms: 5 + 4 (the longest so far) <= 10
    assert float(cap(*args)) == 0 and not cap.stopped  # 5.5 ms: 9.5 ms
    assert float(cap(*args)) == 1 and cap.stopped  # 6.5 ms: the next one could end at 10.5 ms: stop
    assert cap.longest == pytest.approx(0.004)
