"""The joint-space approach mode (``ApproachMode(joints=...)``) on the two-link arm of ``examples/``.

The start is R2's far start 508 (``mpfc stress``, seed 0): q1 at its limit pi, the end effector
1.2 m from the path. Measured with IPOPT: without the approach the arm folds against
both joint limits and comes to rest (stalled at 4.7 s, path error 0.76 m); with the joint-space
approach the paper's MPFC runs until it stalls (2.3 s), then the arm swings the long way round
and reaches the path's end at 9.8 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc.control.approach import Approach, ApproachMode
from mpfc.files import problem_file as config
from mpfc.paths.segments import polyline

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
STALLS = np.array([3.135, 1.994, -0.363, 0.475])  # R2's far start 508


@pytest.fixture(scope="module")
def arm():
    return config.load(EXAMPLES / "two_link_arm.toml")


@pytest.fixture(scope="module")
def nominal(arm) -> mpfc.Controller:
    return mpfc.Controller(arm.path_following, options=arm.solver, policy=arm.policy)


@pytest.fixture(scope="module")
def joint_approach(nominal) -> Approach:
    return Approach(nominal, ApproachMode(joints=(0, 1)))


def _loop(arm, nominal, x0, approach=None, duration=None):
    return mpfc.simulate(nominal, x0, duration=duration or arm.duration, approach=approach, options=mpfc.SimulationOptions(end_tolerance=arm.end_tolerance, settle_time=arm.settle_time))


@pytest.mark.slow
def test_a_start_that_stalls_against_the_joint_limits_reaches_the_end_in_joint_space(arm, nominal, joint_approach):
    off = _loop(arm, nominal, STALLS, duration=15.0)
    assert off.stalled_at is not None and off.time_to_end is None  # measured: stalled at 4.7 s
    assert off.path_error[-1] > 0.5  # measured 0.758 m
    on = _loop(arm, nominal, STALLS, joint_approach, duration=15.0)
    assert on.stalled_at is None
    assert on.time_to_end is not None and on.time_to_end < 12.0  # measured 9.8 s
    first = int(np.argmax(on.approach))
    assert 12 <= first <= 40  # the paper's MPFC first, until it stalled: measured step 23 (2.3 s)
    assert 50 <= on.approach.sum() <= 90  # measured 72 steps in joint space, then the paper's MPFC again
    assert not on.approach[-1]  # the paper's MPFC finished
    assert joint_approach.approach.rebuilds == 0  # a new line is a value update of the same code


@pytest.mark.slow
def test_a_start_the_paper_mpfc_brings_to_the_end_is_left_to_it(arm, nominal, joint_approach):
    x0 = np.asarray(arm.x0) + np.array([0.1, -0.1, 0.0, 0.0])
    off, on = _loop(arm, nominal, x0), _loop(arm, nominal, x0, joint_approach)
    assert off.time_to_end is not None and on.approach.sum() == 0
    np.testing.assert_array_equal(on.u, off.u)


@pytest.mark.slow
def test_a_measurement_that_is_not_finite_is_refused_without_leaving_the_approach(arm, nominal, joint_approach):
    def sensor(t, x):
        return np.full_like(x, np.nan) if abs(t - 4.0) < 1e-9 else x  # step 40, in the approach (from step 23)

    r = mpfc.simulate(nominal, STALLS, duration=arm.duration, approach=joint_approach, options=mpfc.SimulationOptions(end_tolerance=arm.end_tolerance, settle_time=arm.settle_time, measurement=sensor))
    assert r.status[40] == "invalid_input" and r.action[40] == "plan" and r.approach[39:42].all()
    assert r.time_to_end is not None  # measured 9.8 s, as without the NaN
    assert np.isfinite(r.u).all()


@pytest.mark.slow
def test_the_approach_steps_report_the_nominal_paths_theta(arm, nominal, joint_approach):
    on = _loop(arm, nominal, STALLS, joint_approach)
    assert on.approach.any()
    path = arm.path_following.path
    assert np.isfinite(on.theta).all()
    assert (on.theta >= path.theta_start).all() and (on.theta <= path.theta_end).all()


@pytest.mark.slow
def test_the_configuration_puts_the_output_on_the_path_inside_the_joint_limits(arm, joint_approach):
    m, path = arm.path_following.model, arm.path_following.path
    for theta in np.linspace(path.theta_start, path.theta_end, 7):
        q = joint_approach.configuration(STALLS, theta)
        assert (q > m.x_lb[:2]).all() and (q < m.x_ub[:2]).all()
        y = m.output_of(np.r_[q, 0.0, 0.0])
        assert np.linalg.norm(y - np.asarray(path(theta)).ravel()) < 1e-9  # measured: ~1e-16


@pytest.mark.slow
def test_an_unreachable_target_gives_the_nearest_configuration(arm, nominal):
    # a path 3 m from the base, beyond the arm's reach (l1 = 1, l2 = 0.8): the arm stretches towards
    # it, q2 at its lower limit 0.05 (plus the search's margin of 1e-3 of its range)
    far = polyline([[3.0, -0.2], [3.0, 0.2]])
    import dataclasses

    p = dataclasses.replace(arm.path_following, path=far, validate=False)
    a = Approach(mpfc.Controller(p, options=arm.solver), ApproachMode(joints=(0, 1)))
    q = a.configuration(STALLS, far.theta_start)
    y = p.model.output_of(np.r_[q, 0.0, 0.0])
    target = np.asarray(far(far.theta_start)).ravel()
    reach = abs(1.0 + 0.8 * np.exp(1j * (0.05 + 1e-3 * (2.8 - 0.05))))
    # 1.2073 m; measured 4e-7 m above the exact nearest (the clipped Gauss-Newton steps)
    assert np.linalg.norm(y - target) == pytest.approx(np.linalg.norm(target) - reach, abs=2e-6)


@pytest.mark.slow
def test_the_joint_line_problem_follows_the_joints_with_the_arms_inputs_and_braking(arm):
    p = arm.path_following
    q = ApproachMode(joints=(0, 1)).problem(p)
    assert q.model.ny == 2 and q.horizon == p.horizon and q.dt == p.dt
    assert q.terminal_braking == p.terminal_braking
    assert np.diag(q.Qm) == pytest.approx([100.0, 100.0, 1.0])
    assert np.diag(q.Rm)[:2] == pytest.approx(np.diag(p.Rm)[:2])
    x = np.array([0.3, 1.1, 0.2, -0.1])
    np.testing.assert_array_equal(q.model.output_of(x), x[:2])
    # its path runs from the joints' lower to their upper bounds until an approach gives it a line
    np.testing.assert_allclose(np.asarray(q.path(q.path.theta_start)).ravel(), p.model.x_lb[:2])
    np.testing.assert_allclose(np.asarray(q.path(q.path.theta_end)).ravel(), p.model.x_ub[:2])


@pytest.mark.parametrize("kwargs, match", [
    ({"joints": (0, 0)}, "joints: expected distinct state indices"),
    ({"joints": (-1,)}, "joints: expected distinct state indices"),
    ({"joints": (0, 1), "angles": (0,)}, "angles: expected none with joints"),
    ({"joints": (0,), "joint_speed": 0.0}, "joint_speed"),
    ({"joints": (0,), "stall_window": -1.0}, "stall_window"),
])
def test_bad_joint_modes_are_refused_by_name(kwargs, match):
    with pytest.raises(mpfc.ConfigurationError, match=match):
        ApproachMode(**kwargs)


@pytest.mark.slow
def test_joints_must_be_bounded_states_of_the_model(arm):
    p = arm.path_following
    with pytest.raises(mpfc.ConfigurationError, match=r"joints: expected indices of the model's 4 states, got \[0, 7\]"):
        ApproachMode(joints=(0, 7)).problem(p)
    from mpfc.models.paper_robot import robot_problem

    with pytest.raises(mpfc.ConfigurationError, match="joints: expected states with finite bounds"):
        ApproachMode(joints=(0, 1)).problem(robot_problem())


def test_a_joint_line_needs_two_configurations_and_a_length_its_timing_law_can_stop_on():
    mode = ApproachMode(joints=(0, 1))
    path, timing = mode.joint_line([0.0, 1.0], [3.0, 5.0])
    assert path.theta_end == pytest.approx(5.0)  # theta is the line's length
    assert float(timing.g(path.theta_end, timing.v_max)) == pytest.approx(0.0, abs=1e-12)  # it stops at the end
    with pytest.raises(mpfc.ConfigurationError, match=r"end: expected a configuration other than start \[0.0, 1.0\]"):
        mode.joint_line([0.0, 1.0], [0.0, 1.0])
    with pytest.raises(mpfc.ConfigurationError, match="joints: expected a line shorter than 50"):
        mode.joint_line([0.0, 0.0], [60.0, 0.0])


@pytest.mark.slow
def test_a_configuration_search_needs_a_joint_mode(nominal):
    with pytest.raises(mpfc.ConfigurationError, match=r"mode: expected ApproachMode\(joints=...\)"):
        Approach(nominal, ApproachMode(weights=[1e6, 1e6, 10.0])).configuration(STALLS, 0.0)
