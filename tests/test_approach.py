"""The approach mode (mpfc.control.approach) on the paper's robot: starts that stall without it reach the end with it.

The starts are R2's (``mpfc stress``): the paper's robot, N = 20, IPOPT, 30 s runs. Measured:
without the approach mode 2 of the first 4 far starts came to rest from
t = 0 (reported ``stalled_at = 3.0``); with it, 4 of 4 reached the end in 8-12 s. The
paper's MPFC runs first and the approach only once its loop stalls, so a start the paper's
MPFC brings to the end is the same loop with the mode.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mpfc
from mpfc.control.approach import Approach, ApproachMode
from mpfc.models.paper_robot import robot_problem
from mpfc.stress.r2_starts import _r2_starts

# a far start (3.4 m from the path, facing away from it) from R2's seed 0
FAR = np.array([2.94, 1.70, -0.30])


@pytest.fixture(scope="module")
def controller() -> mpfc.Controller:
    return mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="ipopt"))


@pytest.fixture(scope="module")
def approach(controller) -> Approach:
    return Approach(controller, ApproachMode(angles=(2,)))


def test_the_approach_problem_relaxes_only_the_unprojected_outputs():
    p = robot_problem()
    q = ApproachMode(relax=1e-4).problem(p)
    # the heading (output 2, outside projection_indices (0, 1)) is relaxed, the position and theta are not
    assert np.diag(q.Qm) == pytest.approx([1e5, 1e5, 10.0, 10.0])
    assert np.diag(q.Pm) == pytest.approx([1e5, 1e5, 10.0, 10.0])
    assert ApproachMode(weights=[1.0, 1.0, 0.0, 1.0]).problem(p).Qm[2, 2] == 0.0


@pytest.mark.parametrize("kwargs, match", [
    ({"relax": 2.0}, "relax: expected a factor in"),
    ({"relax": 0.0}, "relax"),
    ({"switch_error": 0.0}, "switch_error"),
    ({"stall_window": -1.0}, "stall_window"),
    ({"angles": (-1,)}, "angles: expected state indices"),
])
def test_bad_modes_are_refused_by_name(kwargs, match):
    with pytest.raises(mpfc.ConfigurationError, match=match):
        ApproachMode(**kwargs)


def test_a_problem_whose_projection_measures_every_output_connects_instead_of_relaxing():
    p = robot_problem()
    every = dataclasses.replace(p, projection_indices=(0, 1, 2))
    assert ApproachMode().kind_for(every) == "connect" and ApproachMode().kind_for(p) == "relax"
    assert ApproachMode().problem(every).path.data.kind == "connecting-line-3"  # no heading: a straight line
    with pytest.raises(mpfc.ConfigurationError, match="kind: the projection measures every output, so 'relax'"):
        ApproachMode(kind="relax").problem(every)
    with pytest.raises(mpfc.ConfigurationError, match="heading: expected a path in a plane"):
        ApproachMode(heading=2).problem(every)


@pytest.mark.slow
def test_a_stalled_far_start_is_reported_without_the_mode_and_reaches_the_end_with_it(controller, approach):
    without = mpfc.simulate(controller, FAR, duration=12.0)
    # measured: stalled_at 3.0 (at rest from the start), 3.39 m from the path after 30 s
    assert without.time_to_end is None
    assert without.stalled_at is not None and without.stalled_at <= 4.0
    assert all(s == "success" for s in without.status)  # the solver says success: only the stall check tells
    assert without.approach.size == without.steps and not without.approach.any()
    with_mode = mpfc.simulate(controller, FAR, duration=20.0, approach=approach)
    # measured: the end at 11.2 s (this start lies beyond the path's end: it is reached approaching)
    assert with_mode.time_to_end is not None and with_mode.time_to_end <= 15.0
    # the paper's MPFC first: it turned on the spot for 1.5 s and came to rest; the approach
    # started once theta and the path error had stood still for the 2 s window (measured at
    # 2.0 s) and made every step from there
    first = int(np.argmax(with_mode.approach))
    assert not with_mode.approach[0] and 1.0 <= with_mode.t[first] <= 3.0
    assert with_mode.approach[first:].all()


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["ipopt", "riccati", "rti"])
def test_a_near_start_the_paper_mpfc_brings_to_the_end_is_the_same_loop_with_the_mode(backend):
    # the 2nd near start of `mpfc stress --robot --quick` (R2's seed 0, 10 s loops), 0.2 m beside
    # the path: the paper's MPFC reaches the end at 8.2 s. Approached from its first step (the
    # rule before the paper's MPFC ran first) it missed the 10 s run on all three back-ends.
    x0 = _r2_starts("robot", 3, 0, quick=True)[1][1]
    ctl = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend=backend))
    without = mpfc.simulate(ctl, x0, duration=10.0)
    with_mode = mpfc.simulate(ctl, x0, duration=10.0, approach=ApproachMode(angles=(2,)))
    assert without.time_to_end is not None and without.time_to_end <= 9.0  # measured 8.2 s
    assert with_mode.time_to_end == without.time_to_end and not with_mode.approach.any()
    assert np.array_equal(with_mode.u, without.u)  # not one input differs


@pytest.mark.slow
def test_the_paper_mpfc_runs_first_and_takes_over_again_once_on_the_path():
    # an R2 near start (seed 0) 4.3 cm beside the path, on rti: the paper's MPFC drives along the
    # path and comes to rest 4 cm beside it (reported stalled at 12 s without the mode). With it,
    # the approach starts once that loop stalls (measured at 10.4 s), brings the robot onto the
    # path in 6 steps and hands back: the paper's MPFC reaches the end at 21.1 s
    x0 = np.array([-1.63223750531452, 0.332781145709779, 0.15166234846744672])
    ctl = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="rti"))
    without = mpfc.simulate(ctl, x0, duration=30.0)
    assert without.time_to_end is None and without.stalled_at is not None
    r = mpfc.simulate(ctl, x0, duration=30.0, approach=ApproachMode(angles=(2,)))
    assert r.time_to_end is not None  # measured 21.1 s of the 30 s run
    assert r.stalled_at is None
    steps = np.nonzero(r.approach)[0]
    assert steps.size and not r.approach[:steps[0]].any() and r.t[steps[0]] >= 2.0  # measured: from 10.4 s
    assert 1 <= steps.size <= 20 and not r.approach[steps[-1] + 1:].any()  # measured 6 steps, then handed back
    assert r.path_error[steps[-1] + 1:].max() <= 0.01  # measured 5.5 mm: the paper's MPFC keeps it on the path
    assert all(s == "success" for s in r.status)


@pytest.mark.slow
def test_the_mode_never_approaches_a_loop_that_turns_on_the_spot():
    # the first near start of R2's full tier (seed 0): the paper's MPFC turns on the spot for
    # 0.5 s and then drives to the end (13.1 s on rti). A 0.5 s stall window took it into the
    # approach (to the end at 14.9 s); the robot's 2 s window leaves it to the paper's MPFC
    x0 = _r2_starts("robot", 1, 0)[0][1]
    ctl = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="rti"))
    without = mpfc.simulate(ctl, x0, duration=20.0)
    assert without.time_to_end is not None  # measured 13.1 s
    r = mpfc.simulate(ctl, x0, duration=20.0, approach=ApproachMode(angles=(2,)))
    assert not r.approach.any() and r.time_to_end == without.time_to_end


def test_a_plan_the_paper_mpfc_reports_infeasible_starts_the_approach_at_the_next_step(controller, monkeypatch):
    ap = Approach(controller, ApproachMode(angles=(2,)))
    nominal = ap.nominal.feedback
    calls = []

    def feedback(x, t=None):  # the paper's MPFC's 3rd step reports its plan infeasible
        s = nominal(x, t)
        calls.append(t)
        return dataclasses.replace(s, status=mpfc.SolverStatus.INFEASIBLE) if len(calls) == 3 else s

    monkeypatch.setattr(ap.nominal, "feedback", feedback)
    x = FAR.copy()  # at rest, but a stall takes 2 s: 21 steps
    modes = [ap.step(x, 0.1 * k) is not None and ap.approaching for k in range(5)]
    assert modes == [False, False, False, True, True]


def test_a_start_on_the_path_is_the_paper_mpfc_throughout(controller):
    on_path = np.asarray(robot_problem().path(-5.0), dtype=float).ravel()
    r2 = mpfc.simulate(controller, on_path, duration=2.0, approach=ApproachMode())
    assert not r2.approach.any()  # on the path from the start: the paper's MPFC throughout


@pytest.mark.slow
def test_a_measurement_that_is_not_finite_switches_nothing(controller, approach):
    # on the path, the paper's MPFC: a NaN at step 10 is refused by its guard and its plan applied,
    # not taken for a path error of inf (which would reset both controllers into the approach)
    on_path = np.asarray(robot_problem().path(-5.0), dtype=float).ravel()

    def sensor(t, x):
        return np.full_like(x, np.nan) if abs(t - 1.0) < 1e-9 else x

    r = mpfc.simulate(controller, on_path, duration=2.0, approach=approach, options=mpfc.SimulationOptions(measurement=sensor))
    assert not r.approach.any()
    assert r.status[10] == "invalid_input" and r.action[10] == "plan" and r.action[11] == "nominal"


@pytest.mark.slow
def test_an_approach_of_another_controller_is_refused(controller):
    other = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="ipopt"))
    with pytest.raises(mpfc.ConfigurationError, match="approach: expected an Approach built on this controller"):
        mpfc.simulate(other, FAR, duration=1.0, approach=Approach(controller))
    with pytest.raises(mpfc.ConfigurationError, match="approach: expected an ApproachMode"):
        mpfc.simulate(other, FAR, duration=1.0, approach="on")  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_result_keeps_the_approach_steps_when_saved(controller, approach, tmp_path):
    r = mpfc.simulate(controller, FAR, duration=1.0, approach=approach)
    r.save(tmp_path / "r.npz")
    assert mpfc.SimulationResult.load(tmp_path / "r.npz").approach.tolist() == r.approach.tolist()


@pytest.mark.slow
def test_the_riccati_sqp_stops_at_round_off_on_the_approach_problem():
    # R2's first far start on riccati (seed 0, start 8). From step 6 the relaxed problem's
    # active set is degenerate (theta_N at theta_end while every v_k is at its bound): the
    # interior point's multipliers grow to 1e11-1e16 and the Lagrangian's gradient keeps their
    # round-off (du 2e-4 .. 28, against tol_du = 1e-4) while the QP step is 1e-14. Without the
    # round-off test each such step spun to max_iter (200 SQP iterations, ~1 s): steps 6 and 11
    # of the first 1.2 s were max_iter; with it 2-10 iterations, acceptable. The approach
    # controller runs alone here, from the start (in the mode it takes over once the paper's
    # MPFC has stalled).
    ctl = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="riccati"))
    twin = Approach(ctl, ApproachMode(angles=(2,))).approach
    r = mpfc.simulate(twin, np.array([1.18351906205845, 2.3059237571720956, 0.44803217137898255]), duration=1.2,
                      stop_at_end=False)
    assert "max_iter" not in r.status, list(r.status)
    assert "acceptable" in r.status  # the round-off stops, reported as acceptable, not success
    assert int(np.max(r.iterations[1:])) <= 20, r.iterations  # measured 2-10


@pytest.mark.slow
def test_a_start_that_joins_the_path_at_its_end_is_finished_by_the_approach_controller():
    # R2's first far start on rti: the paper's MPFC comes to rest, the approach takes it to the
    # path at theta_end. Handed over there (end_margin=0 and the old switch_error 0.05) at 1.1 cm
    # of path error, the paper's MPFC came to rest 2.8 cm from the end (tolerance 2 cm), reported
    # stalled; with the default end_margin the approach controller finishes: measured, reached
    # in 11.1 s (the approach from 2.0 s).
    x0 = np.array([1.18351906205845, 2.3059237571720956, 0.44803217137898255])
    ctl = mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="rti"))
    old = mpfc.simulate(ctl, x0, duration=30.0, approach=ApproachMode(angles=(2,), end_margin=0.0, switch_error=0.05))
    assert old.time_to_end is None and old.stalled_at is not None
    new = mpfc.simulate(ctl, x0, duration=30.0, approach=ApproachMode(angles=(2,)))
    assert new.time_to_end is not None and new.time_to_end < 20.0  # measured 11.1 s
    assert new.approach[-1]  # the approach controller made the last step


def test_end_margin_is_a_fraction_of_the_path():
    with pytest.raises(mpfc.ConfigurationError, match=r"end_margin: expected a fraction of the path's length in \[0, 1\)"):
        ApproachMode(end_margin=1.5)
