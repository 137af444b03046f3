"""Soft constraints in the Riccati interior point (riccati, rti and the exported C package).

The slacks of soft state bounds and soft corridors live inside the interior point
(mpfc.solvers.riccati_qp); these tests check the exact penalty (slack 0 and the hard solution
wherever the hard problem is feasible), starts outside the bounds solved and left, the converged
riccati solution against IPOPT's, a soft corridor on rti and the C package against Python.
The riccati and rti controllers are deploy.python_twin's: their step 0 is their own Gauss-Newton
SQP (as the C package's), not IPOPT, so every step of these loops is the back-end's own.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mpfc
import mpfc.models
from mpfc import deploy
from mpfc.control.soft_weight import suggest_soft_weights
from mpfc.files import problem_file as config
from mpfc.paths.corridor import Corridor
from mpfc.problem.model import model_step
from mpfc.problem.soft import SoftConstraints

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
FAST = ("riccati", "rti")


def _twin(problem, backend, **kw):
    return deploy.python_twin(problem, mpfc.SolverOptions(backend=backend, **kw))


# -- the xy table: two triple integrators with |v|, |a| <= 1 (soft state bounds) ------------------------------
# the corners of the region the hypothesis test draws its starts from (positions on the path)
CORNERS = [np.array([0.0, vx, ax, 0.0, vy, ay]) for vx in (-0.6, 0.6) for vy in (-0.6, 0.6) for ax in (-0.5, 0.5)
           for ay in (-0.5, 0.5)]


@pytest.fixture(scope="module")
def table():
    pf = config.load(EXAMPLES / "xy_table.toml")
    hard = dataclasses.replace(pf.path_following, horizon=8)
    probe = dataclasses.replace(hard, soft=SoftConstraints(state_bounds=1.0))
    w = suggest_soft_weights(probe, [pf.x0, *CORNERS])  # the default rule over the region's corners
    return hard, dataclasses.replace(hard, soft=SoftConstraints(state_bounds=w["state_bounds"])), np.array(pf.x0), w


@pytest.mark.slow
def test_the_default_weight_is_ten_times_the_hard_problems_largest_multiplier(table):
    hard, soft, x0, w = table
    assert set(w) == {"state_bounds"}
    # measured 4.35e5: the largest state-bound multiplier over the corners is 4.35e4 (at rest on
    # the path it is 1.09: the nominal start alone gives 10.9, too small for moving starts)
    assert 2e5 < w["state_bounds"] < 1e6
    nominal = suggest_soft_weights(soft, x0)["state_bounds"]
    assert 4.0 < nominal < 25.0  # measured 10.9
    with pytest.raises(mpfc.ConfigurationError, match=r"^problem: expected soft constraints"):
        suggest_soft_weights(hard, x0)
    out = x0.copy()
    out[1] = 1.5  # vx 0.5 over its bound: no admissible input brings it back by t_1
    with pytest.raises(mpfc.ConfigurationError, match=r"^starts\[1\]: expected a start where the hard problem is feasible"):
        suggest_soft_weights(soft, [x0, out])
    with pytest.raises(mpfc.ConfigurationError, match=r"^factor: expected a positive"):
        suggest_soft_weights(soft, x0, factor=0.0)


@pytest.fixture(scope="module")
def table_controllers(table):
    hard, soft, _, _ = table
    return {b: (_twin(hard, b), _twin(soft, b)) for b in FAST}


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pos=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
       vel=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6)),
       acc=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)))
def test_where_the_hard_problem_is_feasible_the_slack_is_zero_and_the_plan_the_hard_one(table_controllers, pos, vel, acc):
    x = np.array([pos[0], vel[0], acc[0], pos[1], vel[1], acc[1]])
    for backend, (hard, soft) in table_controllers.items():
        hard.reset()
        soft.reset()
        sh, ss = hard.step(x), soft.step(x)
        if not sh.status.ok:  # hard infeasible (a speed that cannot be braked in time): nothing to compare
            continue
        assert ss.status.ok, (backend, ss.message)
        assert ss.slack["state_bounds"] <= 1e-9, backend  # measured 0.0 (30 random starts)
        # the same input to the SQP's tolerance: measured 2.1e-6 (riccati), 8.5e-9 (rti); the plan's
        # last stages are weakly determined (a flat cost there): measured up to 1.05e-4 apart
        np.testing.assert_allclose(ss.u, sh.u, rtol=0, atol=5e-6)
        np.testing.assert_allclose(ss.x_pred, sh.x_pred, rtol=0, atol=3e-4)


@pytest.mark.slow
@pytest.mark.parametrize("backend", FAST)
def test_a_start_outside_the_state_bounds_is_solved_and_the_loop_goes_back_inside(table, backend):
    hard, soft, x0, _ = table
    x = x0.copy()
    x[1] = 1.3  # vx 0.3 above its bound (R2's outside starts exceed one bound by 5-30 % of its span)
    refused = mpfc.Controller(hard, options=mpfc.SolverOptions(backend=backend)).step(x)
    assert refused.status is mpfc.SolverStatus.INFEASIBLE_INITIAL_STATE
    r = mpfc.simulate(_twin(soft, backend), x, duration=1.5, stop_at_end=False,
                      options=mpfc.SimulationOptions(settle_time=0.0))
    assert r.status[0] == "success" and r.status_counts["success"] == r.steps
    slack = r.slack[:, r.slack_names.index("state_bounds")]
    # the first plan's largest excess, after the first interval: measured 0.275 (riccati and rti)
    assert 0.15 < slack[0] < 0.3
    back = int(np.flatnonzero(slack <= 1e-9)[0])
    assert back <= 6  # measured: step 3 (riccati and rti)
    assert slack[back:].max() <= 1e-9
    states = np.vstack([r.x, r.x_final])
    m = soft.model
    assert np.all(states[back + 1:] <= m.x_ub + 1e-6) and np.all(states[back + 1:] >= m.x_lb - 1e-6)


@pytest.mark.slow
def test_the_converged_riccati_soft_solution_is_ipopts(table):
    _, soft, x0, _ = table
    x = x0.copy()
    x[1], x[4] = 1.2, -0.4  # outside vx's bound, moving in y
    tight = mpfc.SolverOptions(backend="riccati", tol=1e-10, tol_du=1e-10)
    s_ric = deploy.python_twin(soft, tight).step(x)
    # IPOPT's barrier leaves its plan ~1e-10 / tol off the optimum: at tol 1e-10 the plans differ by
    # 5e-5, at 1e-12 by 3.7e-6 (riccati's is converged to du 6.5e-11 either way)
    s_ip = mpfc.Controller(soft, options=mpfc.SolverOptions(backend="ipopt", tol=1e-12)).step(x)
    assert s_ric.status.ok and s_ip.status.ok
    np.testing.assert_allclose(s_ric.u, s_ip.u, rtol=0, atol=1e-6)  # the first input: measured 4e-13
    # the whole plan, whose later inputs are inside their bounds: a comparison of the optimum, not of the clipping
    assert np.sum(np.abs(s_ip.u_pred) < 0.99 * soft.model.u_ub) >= 4
    np.testing.assert_allclose(s_ric.u_pred, s_ip.u_pred, rtol=0, atol=1e-5)  # measured 3.7e-6
    np.testing.assert_allclose(s_ric.x_pred, s_ip.x_pred, rtol=0, atol=1e-6)  # measured 3.7e-7
    assert s_ric.slack["state_bounds"] == pytest.approx(s_ip.slack["state_bounds"], abs=1e-6)  # 0.175 (measured)


# -- soft general constraints c(x, u) <= 0 (next to hard terminal rows) ------------------------------------------
@pytest.mark.slow
def test_soft_general_constraints_exact_above_the_multipliers_and_ipopts_below(constrained_problem):
    x0 = np.array([0.0, 0.2, 0.0])
    probe = dataclasses.replace(constrained_problem, soft=SoftConstraints(constraints=1.0))
    w = suggest_soft_weights(probe, x0)["constraints"]
    assert 2.0 < w < 12.0  # measured 5.33: the yaw-rate rows' largest multiplier is 0.533
    hard_u = _twin(constrained_problem, "riccati").step(x0).u
    exact = dataclasses.replace(constrained_problem, soft=SoftConstraints(constraints=w))
    for backend in FAST:
        s = _twin(exact, backend).step(x0)
        assert s.status.ok and s.slack["constraints"] <= 1e-9, backend  # measured 0.0
        np.testing.assert_allclose(s.u, hard_u, rtol=0, atol=1e-6)
    # below the multipliers the penalty trades violation for cost: the yaw rate goes to its bound
    # -1 where the hard rows allow -0.4, the same on riccati and IPOPT
    cheap = dataclasses.replace(constrained_problem, soft=SoftConstraints(constraints=0.05))
    s_ric = _twin(cheap, "riccati", tol=1e-10, tol_du=1e-10).step(x0)
    s_ip = mpfc.Controller(cheap, options=mpfc.SolverOptions(backend="ipopt", tol=1e-12)).step(x0)
    assert s_ric.status.ok and s_ip.status.ok
    assert s_ric.slack["constraints"] == pytest.approx(0.6, abs=1e-6)  # measured 0.6 (ipopt 0.6 as well)
    np.testing.assert_allclose(s_ric.u, s_ip.u, rtol=0, atol=1e-6)  # measured 3.5e-9
    np.testing.assert_allclose(s_ric.u_pred, s_ip.u_pred, rtol=0, atol=5e-6)  # measured 1.5e-6


# -- a soft corridor on rti -------------------------------------------------------------------------------------
def _sine(corridor):
    path = mpfc.Path(lambda th: ca.vertcat(th, 0.3 * ca.sin(th), ca.atan2(0.3 * ca.cos(th), 1)), 0.0, 4.0)
    return mpfc.PathFollowingProblem(
        model=mpfc.models.unicycle(), path=path,
        timing=mpfc.TimingLaw(lambda th, v: 0.01 * (4 - th) + 1.0 - v, 0.0, 1.0),
        Q=[0.3, 0.3, 0.1, 1], R=[0.1, 0.1, 0.1], horizon=8, dt=0.1, projection_indices=(0, 1), v_ref=1.0,
        corridor=corridor)


def _corridor_rows(ctl, step):
    """The corridor rows h(z_k, w_k) of a step's plan (N x rows), from the OCP's own soft group."""
    grp = next(g for g in ctl.transcription.ocp.soft if g.name == "corridor")
    d = ctl.transcription.d
    return np.array([np.asarray(grp.fn(np.r_[step.x_pred[k], step.theta_pred[k]],
                                       np.r_[step.u_pred[k], step.v_pred[k]], d), dtype=float).ravel()
                     for k in range(ctl.problem.horizon)])


@pytest.mark.slow
def test_a_soft_corridor_on_rti_is_exceeded_only_by_its_recorded_slack():
    soft = _sine(Corridor(left=0.045, right=0.045, soft=100.0))
    ctl = _twin(soft, "rti")
    plant = model_step(soft.model, soft.dt, 10)  # RK4 of the nominal model over one interval
    x = np.array([0.0, 0.4, 0.0])  # 0.355 m outside the corridor
    slacks, excess = [], []
    for _ in range(12):
        s = ctl.step(x)
        assert s.status.ok, s.message
        slacks.append(s.slack["corridor"])
        # every row of the plan, nonlinear, is within the slack recorded for it
        excess.append(float(_corridor_rows(ctl, s).max() - s.slack["corridor"]))
        x = np.asarray(plant(x, s.u), dtype=float).ravel()
    assert max(excess) <= 1e-7  # measured 0.0 (the recorded slack is the plan's own violation)
    # the first plan starts at the measured state, 0.355 m out: measured slack 0.149 after the first interval
    assert 0.1 < slacks[0] < 0.2
    assert max(slacks[2:]) <= 1e-9  # back inside from step 2 on (measured: 0.0)


# -- the exported C package against Python -------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make")
@pytest.mark.parametrize("case", ["table-riccati", "table-rti", "corridor-rti"])
def test_the_c_package_equals_python_with_soft_constraints(case, table, tmp_path):
    what, backend = case.split("-")
    if what == "table":
        problem, x = table[1], table[2].copy()
        x[1] = 1.3
    else:
        problem, x = _sine(Corridor(left=0.045, right=0.045, soft=100.0)), np.array([0.0, 0.4, 0.0])
    options = mpfc.SolverOptions(backend=backend)
    py = deploy.python_twin(problem, options)
    deploy.export(py, tmp_path)
    cc = deploy.load(tmp_path, problem, options=options, gen_cflags="-O0")
    rp = mpfc.simulate(py, x, duration=1.5, stop_at_end=False)
    rc = mpfc.simulate(cc, x, duration=1.5, stop_at_end=False)
    assert rc.slack_names == rp.slack_names and rc.status == rp.status
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(rc.slack, rp.slack, rtol=0, atol=1e-9)
    assert rc.slack[0].max() > 0.1  # the start is outside: the slack is recorded in C too
