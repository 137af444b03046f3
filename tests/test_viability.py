"""mpfc.problem.viability: integrator chains, the terminal braking set (recursive feasibility of the arm)
and the braking stop of the failure policy (the xy table no longer runs away)."""

from __future__ import annotations

import functools
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpfc
from mpfc.control.faults import Fault
from mpfc.files import problem_file as config
from mpfc.models import two_link_arm, unicycle, xy_table
from mpfc.problem.model import model_step
from mpfc.problem.viability import BrakingStop, IntegratorChain, braking_rows, integrator_chains
from mpfc.sim.options import SimulationOptions
from mpfc.sim.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ARM = two_link_arm(rate_max=1.0, accel_max=0.5)  # the example's joints: braking from the rate bound takes 2 s
TABLE = xy_table(v_max=1.0, a_max=1.0, j_max=5.0)
DT = 0.1


def test_chains_are_found_from_the_dynamics():
    assert integrator_chains(ARM) == (IntegratorChain((0, 2), 0), IntegratorChain((1, 3), 1))
    assert integrator_chains(TABLE) == (IntegratorChain((0, 1, 2), 0), IntegratorChain((3, 4, 5), 1))
    assert integrator_chains(unicycle()) == ()
    # x0' = 2 x1 is no integrator, x1' = u0 + 1 has an offset: no chain either
    m = mpfc.Model(dynamics=lambda x, u: ca.vertcat(2 * x[1], u[0] + 1), states=("a", "b"), inputs=("u",))
    assert integrator_chains(m) == ()


def test_braking_rows_refuse_a_model_without_chains_and_a_bad_ratio():
    x = ca.SX.sym("x", 3)
    with pytest.raises(mpfc.ConfigurationError, match=r"terminal_braking: model 'unicycle' has no chain"):
        braking_rows(unicycle(), x)
    for bad in (0.0, 1.5, True, float("nan")):
        with pytest.raises(mpfc.ConfigurationError, match=r"terminal_braking: expected a ratio in \(0, 1\]"):
            braking_rows(ARM, ca.SX.sym("x", 4), ratio=bad)


@functools.cache
def _rows(model: mpfc.Model, ratio: float = 0.8) -> ca.Function:
    x = ca.SX.sym("x", model.nx)
    return ca.Function("g", [x], [braking_rows(model, x, ratio=ratio)])


@functools.cache
def _step(model: mpfc.Model) -> tuple[ca.Function, BrakingStop]:
    """The model's exact sampled step (RK4 of a chain of integrators) and its braking stop."""
    return model_step(model, DT, 4, "F"), BrakingStop(model, DT)


def test_the_rows_are_the_braking_distance():
    g = _rows(ARM, ratio=1.0)
    # q2 = 2.0 moving up at 0.8 rad/s: braking at 0.5 rad/s^2 takes 0.8^2 / (2 * 0.5) = 0.64 rad
    x = np.array([0.0, 2.0, 0.0, 0.8])
    rows = np.asarray(g(x)).ravel()
    # rows: q1 upper, q1 lower, q2 upper, q2 lower; the smoothing adds at most (0.05)^2 / 4 / (2 * 0.5) here
    assert rows[2] == pytest.approx(2.0 + 0.64 - 2.8, abs=2e-3)
    assert rows[3] == pytest.approx(0.05 - 2.0, abs=2e-3)  # moving away from the lower limit: the bound alone
    assert np.all(rows[:2] < 0)


@settings(max_examples=300, deadline=None)
@given(q=st.floats(0.05, 2.8), v=st.floats(-1.0, 1.0))
def test_a_joint_in_the_braking_set_stops_inside_its_limits(q, v):
    # the set is control invariant: from any state that satisfies the rows, the braking stop
    # brings the joint to rest without leaving the limits (every state, not only the samples' bound)
    g = _rows(ARM)
    x = np.array([0.0, q, 0.0, v])
    if np.any(np.asarray(g(x)).ravel() > 0):
        return
    F, stop = _step(ARM)
    for _ in range(30):
        x = np.asarray(F(x, stop(x))).ravel()
        assert ARM.x_lb[1] - 1e-12 <= x[1] <= ARM.x_ub[1] + 1e-12
        assert abs(x[3]) <= 1.0 + 1e-12
    assert abs(x[3]) < 1e-12  # at rest


@settings(max_examples=150, deadline=None)
@given(v=st.floats(-1.0, 1.0), a=st.floats(-1.0, 1.0), w=st.floats(-1.0, 1.0), b=st.floats(-1.0, 1.0))
@pytest.mark.slow
def test_the_table_brakes_to_rest_inside_its_velocity_and_acceleration_bounds(v, a, w, b):
    x = np.array([0.0, v, a, 0.0, w, b])
    if np.any(np.asarray(_rows(TABLE, ratio=1.0)(x)).ravel() > 0):
        return  # not viable for its jerk bound: no input could keep it inside
    F, stop = _step(TABLE)
    for _ in range(60):  # at rest (1e-9) within 36 steps in 3,000 random viable starts (measured)
        x = np.asarray(F(x, stop(x))).ravel()
        assert np.all(np.abs(x[[1, 2, 4, 5]]) <= 1.0 + 1e-12)
    np.testing.assert_allclose(x[[1, 2, 4, 5]], 0.0, atol=1e-9)


def test_braking_stop_refuses_a_model_without_chains():
    with pytest.raises(mpfc.ConfigurationError, match="safe_input: 'brake' needs chains"):
        BrakingStop(unicycle(), DT)


# -- the arm: a far start lost by a loss of recursive feasibility ---------------------------------
# from a full-tier run (rti, start 468 of seed 0): q1 and q2 both moving up at 0.43-0.44 rad/s;
# without the braking set it was infeasible from step 12 to the end (85 of 100 steps)
LOST_START = np.array([0.6685947732258285, 1.2212306151127086, 0.4429277606554606, 0.4283340220659851])


@pytest.fixture(scope="module")
def arm_file():
    return config.load(EXAMPLES / "two_link_arm.toml")


def _arm_run(pf, problem, policy, x0):
    ctl = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="rti"), policy=policy)
    return simulate(ctl, x0, duration=pf.duration, options=SimulationOptions(end_tolerance=pf.end_tolerance, settle_time=pf.settle_time))


@pytest.mark.slow
def test_the_braking_set_keeps_the_arm_feasible_to_the_end(arm_file):
    pf = arm_file
    assert pf.path_following.terminal_braking == 0.8 and isinstance(pf.policy.safe_input, BrakingStop)
    r = _arm_run(pf, pf.path_following, pf.policy, LOST_START)
    # measured: reached at 6.0 s, 59 of 60 steps success (1 numerical_error, handled), no violation
    assert r.time_to_end is not None and r.time_to_end < 8.0
    assert sum(s != "success" for s in r.status) <= 3
    assert not r.violations
    # without the terminal set the same start loses feasibility for good (measured: 85 of 100
    # steps infeasible, the end not reached), with either safe input
    for policy in (pf.policy, mpfc.FailurePolicy()):
        r0 = _arm_run(pf, pf.path_following.replace(terminal_braking=None), policy, LOST_START)
        assert r0.time_to_end is None
        assert sum(s == "infeasible" for s in r0.status) >= 40


@pytest.mark.slow
def test_the_braking_set_leaves_the_nominal_run_unchanged(arm_file):
    pf = arm_file
    r = _arm_run(pf, pf.path_following, pf.policy, pf.x0)
    r0 = _arm_run(pf, pf.path_following.replace(terminal_braking=None), mpfc.FailurePolicy(), pf.x0)
    # measured (rti): both reach the end at 6.9 s, path error max 4.387e-3 m, mean 4.41e-4 m
    assert r.time_to_end == r0.time_to_end
    assert r.path_error_max == pytest.approx(r0.path_error_max, rel=1e-6)


# -- the table: the safe stop brakes instead of holding the acceleration ---------------------------
def _table_after_failures(policy):
    pf = config.load(EXAMPLES / "xy_table.toml")
    ctl = mpfc.Controller(pf.path_following, options=mpfc.SolverOptions(backend="rti"), policy=policy,
                          faults=[Fault("infeasible", start=8, burst=10_000)])  # every solve from step 8 fails
    return pf, simulate(ctl, pf.x0, duration=4.0, stop_at_end=False, options=SimulationOptions(stall_time=None))


@pytest.mark.slow
def test_the_braking_stop_brings_the_table_to_rest_where_zero_jerk_runs_away():
    pf, r = _table_after_failures(pf_policy := config.load(EXAMPLES / "xy_table.toml").policy)
    assert isinstance(pf_policy.safe_input, BrakingStop)
    actions = list(r.action)
    assert actions[:8] == ["nominal"] * 8 and actions[8:22] == ["plan"] * 14 and set(actions[22:]) == {"safe_stop"}
    xs = np.vstack([r.x, r.x_final])
    # the plan leaves the table moving; the braking stop then stops both axes inside the bounds
    # (measured: at rest to 1e-15 within 1.2 s of the plan's end, |v| <= 1, |a| <= 1 throughout)
    np.testing.assert_allclose(r.x_final[[1, 2, 4, 5]], 0.0, atol=1e-9)
    assert np.all(np.abs(xs[:, [1, 2, 4, 5]]) <= 1.0 + 1e-9)
    assert not any(v.name.startswith("x_") for v in r.violations)
    # the default (zero jerk) holds whatever acceleration the plan ended with
    _, r0 = _table_after_failures(mpfc.FailurePolicy())
    a_end = r0.x[22, [2, 5]]
    np.testing.assert_allclose(r0.x_final[[2, 5]], a_end, atol=1e-12)
    assert np.linalg.norm(r0.x_final[[1, 4]]) > 0.1


# -- problem files ---------------------------------------------------------------------------------
def test_the_example_files_use_the_remedies():
    arm = (EXAMPLES / "two_link_arm.toml").read_text()
    assert "terminal_braking = 0.8" in arm and 'safe_input = "brake"' in arm
    assert 'safe_input = "brake"' in (EXAMPLES / "xy_table.toml").read_text()


@pytest.mark.parametrize(("old", "new", "message"), [
    ("terminal_braking = 0.8", "terminal_braking = 1.5", r"path_following\.terminal_braking: expected a ratio in \(0, 1\], got 1\.5"),
    ("terminal_braking = 0.8", "terminal_braking = -1", r"path_following\.terminal_braking: expected a positive finite number"),
    ('safe_input = "brake"', 'safe_input = "zero"', r"failure_policy\.safe_input: expected one of 'nearest_zero', 'brake', got 'zero'"),
    ('safe_input = "brake"', 'safe_input = "brake"\nplan_steps = -1', r"failure_policy\.plan_steps: expected an integer >= 0"),
    ('safe_input = "brake"', 'safe_input = "brake"\nretries = 2', r"failure_policy\.retries: unknown key"),
])
def test_problem_file_errors_name_the_key(old, new, message):
    text = (EXAMPLES / "two_link_arm.toml").read_text()
    assert old in text
    with pytest.raises(mpfc.ConfigurationError, match=message):
        config.loads(text.replace(old, new, 1), base_dir=EXAMPLES)


def test_brake_on_a_model_without_chains_is_refused_by_name():
    text = (EXAMPLES / "robot.toml").read_text() + '\n[failure_policy]\nsafe_input = "brake"\n'
    with pytest.raises(mpfc.ConfigurationError, match=r"failure_policy\.safe_input: 'brake' needs chains of integrators"):
        config.loads(text, base_dir=EXAMPLES)


def test_problem_file_policy_fields_reach_the_policy():
    text = (EXAMPLES / "xy_table.toml").read_text().replace('safe_input = "brake"', 'safe_input = "nearest_zero"\n'
                                                             'cold_start_after = 5\nplan_steps = 4')
    pf = config.loads(text, base_dir=EXAMPLES)
    assert pf.policy.safe_input is None and pf.policy.cold_start_after == 5 and pf.policy.plan_steps == 4
    assert config.loads((EXAMPLES / "robot.toml").read_text(), base_dir=EXAMPLES).policy == mpfc.FailurePolicy()
