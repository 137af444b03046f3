"""Dead-time compensation (``Controller(input_delay=d)``): the controller predicts the state d
steps ahead under the inputs in flight and solves from there.

The unicycle on a line (N = 8, fast) for the mechanism; the xy table of ``examples/`` for the
figure that motivated it (R3 of ``mpfc stress``: its delayed plants limit-cycle at a few cm).
"""

from __future__ import annotations

import math
import types
from pathlib import Path

import numpy as np
import pytest

import mpfc
import mpfc.models
from mpfc.control.policy import FailurePolicy
from mpfc.deploy._export import check_exportable
from mpfc.files import problem_file as config
from mpfc.models.paper_robot import robot_problem

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
X0 = np.array([0.0, 0.05, 0.0])


@pytest.fixture(scope="module")
def line(line10) -> mpfc.PathFollowingProblem:
    return line10(8)


@pytest.mark.parametrize("delay", [1, 2])
def test_a_compensated_delayed_loop_is_the_undelayed_loop_delay_steps_later(line, delay):
    # the exact model and a start at rest (the input nearest zero keeps it there): the plant
    # under the compensated controller passes through the undelayed loop's states d steps late
    plain = mpfc.simulate(mpfc.Controller(line, options=mpfc.SolverOptions(backend="ipopt")), X0, duration=3.0, stop_at_end=False)
    late = mpfc.simulate(mpfc.Controller(line, input_delay=delay, options=mpfc.SolverOptions(backend="ipopt")), X0, duration=3.0, stop_at_end=False, options=mpfc.SimulationOptions(input_delay=delay))
    n = plain.x.shape[0] - delay
    # measured: equal to ~1e-12 (the same solves from the same states)
    assert np.max(np.abs(late.x[delay:] - plain.x[:n])) < 1e-8
    assert np.allclose(late.u[delay:], plain.u[:n], atol=1e-8)
    assert np.all(late.u[:delay] == 0.0)  # the inputs before the first arrive: nearest zero


def test_without_compensation_the_same_delay_costs_path_error(line):
    late = mpfc.simulate(mpfc.Controller(line, input_delay=1, options=mpfc.SolverOptions(backend="ipopt")), X0, duration=3.0, stop_at_end=False, options=mpfc.SimulationOptions(input_delay=1))
    blind = mpfc.simulate(mpfc.Controller(line, options=mpfc.SolverOptions(backend="ipopt")), X0, duration=3.0, stop_at_end=False, options=mpfc.SimulationOptions(input_delay=1))
    # measured: 0.101 m blind against 0.0292 m compensated (3.5x)
    assert blind.path_error_max > 1.5 * late.path_error_max


@pytest.mark.slow
def test_the_delayed_xy_table_stops_limit_cycling_with_compensation():
    pf = config.load(EXAMPLES / "xy_table.toml")
    runs = {}
    # without the compensation the first 5 s suffice (its path error passes 0.5 cm at 2.8 s; its
    # failed solves made the file's full 15 s cost 7 s of CPU); with it, the loop runs to the end
    for d, duration, stop in ((0, 5.0, False), (1, pf.duration, True)):
        ctl = mpfc.Controller(pf.path_following, options=pf.solver, policy=pf.policy, input_delay=d)
        runs[d] = mpfc.simulate(ctl, pf.x0, duration=duration, stop_at_end=stop,
                                options=mpfc.SimulationOptions(input_delay=1))
    # measured (IPOPT): path error max 2.15 cm over 15 s and 71 failed steps without the
    # compensation, 7.9e-4 cm and none with it, which reaches the end at 10.4 s
    assert runs[0].path_error_max > 0.5
    assert runs[1].path_error_max < 3e-3
    assert sum(s not in ("success", "acceptable") for s in runs[1].status) == 0
    assert runs[1].time_to_end is not None and runs[1].time_to_end < 11.5


def test_the_prediction_uses_the_inputs_in_flight(line):
    c = mpfc.Controller(line, input_delay=2, options=mpfc.SolverOptions(backend="ipopt"))
    c.reset(in_flight=[[0.3, 0.0], [0.3, 0.1]])
    seen = []
    c.initial_theta = lambda x, t: seen.append((np.array(x), t)) or 0.0  # type: ignore[method-assign]
    s = c.step(X0)
    F = mpfc.problem.model.model_step(line.model, line.dt, line.substeps)
    want = np.asarray(F(F(X0, [0.3, 0.0]), [0.3, 0.1])).ravel()
    assert np.allclose(seen[0][0], want, atol=1e-14) and seen[0][1] == pytest.approx(2 * line.dt)
    flight = c.in_flight
    assert np.allclose(flight[0], [0.3, 0.1]) and np.allclose(flight[1], s.u)  # the oldest left, this one joined


def test_a_prediction_that_is_not_finite_is_refused_before_the_solver(line, monkeypatch):
    c = mpfc.Controller(line, input_delay=1, options=mpfc.SolverOptions(backend="ipopt"))
    c.step(X0)
    c.reset(in_flight=[[1e308, 0.0]])  # finite, but the RK4 step overflows

    def called(*_a, **_k):
        raise AssertionError("the solver was called")

    for name in ("solve", "solve_first", "feedback"):
        monkeypatch.setattr(c.backend, name, called)
    s = c.step(X0)
    assert s.status is mpfc.SolverStatus.INVALID_INPUT
    assert s.message.startswith("x (predicted over input_delay)[0]: expected a finite number")
    assert np.isfinite(s.u).all()


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1"])
def test_a_bad_input_delay_is_refused_by_name(line, bad):
    with pytest.raises(mpfc.ConfigurationError, match=r"^input_delay: expected a whole number of steps >= 0, got"):
        mpfc.Controller(line, input_delay=bad, options=mpfc.SolverOptions(backend="ipopt"))


@pytest.mark.parametrize("flight", [[], [[0.1, 0.0], [0.1, 0.0]], [[0.1]], [[math.nan, 0.0]]])
def test_inputs_in_flight_of_the_wrong_number_size_or_value_are_refused(line, flight):
    c = mpfc.Controller(line, input_delay=1, options=mpfc.SolverOptions(backend="ipopt"))
    with pytest.raises(mpfc.ConfigurationError, match=r"^in_flight: expected 1 finite inputs of 2 entries"):
        c.reset(in_flight=flight)


def test_the_approach_mode_hands_the_inputs_in_flight_to_the_controller_taking_over(monkeypatch):
    ctl = mpfc.Controller(robot_problem(horizon=10), input_delay=1, options=mpfc.SolverOptions(backend="ipopt"))
    ap = mpfc.Approach(ctl, mpfc.ApproachMode())
    handed = []
    for c in (ap.nominal, ap.approach):
        orig = c.reset
        monkeypatch.setattr(c, "reset", lambda in_flight=None, _o=orig: (handed.append(in_flight), _o(in_flight))[1])
    handed.clear()
    x = np.array([-3.0, -1.0, 0.0])  # 1 m off the path's start, held there: the paper's MPFC stalls
    s0 = ap.step(x)
    assert not ap.approaching and handed == [None]  # the first step: nothing was sent before
    for _ in range(40):  # until the approach controller takes over (a 2 s stall window)
        ap.prepare()
        before = ap.nominal.in_flight
        ap.feedback(x)
        if ap.approaching:
            assert np.allclose(handed[-1][0], before[0])  # the paper's MPFC's last input, in flight
            break
    else:
        pytest.fail("the approach mode never started")
    for _ in range(200):  # until the nominal controller takes over
        ap.prepare()
        before = ap.approach.in_flight
        s = ap.feedback(x)
        if not ap.approaching:
            assert np.allclose(handed[-1][0], before[0])  # the approach controller's last input, in flight
            break
        x = x + 0.1 * np.asarray(ctl.problem.model.rhs(x, before[0])).ravel()
    else:
        pytest.fail("the approach mode never handed over")
    assert np.isfinite(s0.u).all() and np.isfinite(s.u).all()


def test_the_c_export_takes_a_controller_with_an_input_delay():
    fake = types.SimpleNamespace(problem=robot_problem(horizon=10), options=mpfc.SolverOptions(backend="riccati"),
                                 backend=None, policy=FailurePolicy(), input_delay=1)
    check_exportable(fake)  # the package predicts over the inputs in flight (tests/test_deploy_parity.py)
    fake.policy = FailurePolicy(safe_input=lambda x: np.zeros(2))
    with pytest.raises(mpfc.ConfigurationError, match=r"^policy.safe_input: a Python function cannot be exported"):
        check_exportable(fake)


@pytest.mark.slow
def test_problem_files_set_the_controllers_and_the_plants_delay():
    text = (EXAMPLES / "robot.toml").read_text()
    assert "[plant]" not in text
    text = text.replace("[controller]\n", "[controller]\ninput_delay = 1\n") + "\n[plant]\ninput_delay = 2\n"
    pf = config.loads(text)
    assert pf.input_delay == 1 and pf.plant.input_delay == 2
    assert pf.controller().input_delay == 1 and pf.controller("tracking").input_delay == 1
    with pytest.raises(mpfc.ConfigurationError, match=r"^which: expected 'path_following' or 'tracking', got 'plant'"):
        pf.controller("plant")
    for table, value, got in (("controller", "-1", "-1"), ("plant", '"one"', "'one'")):
        bad = text.replace("[controller]\ninput_delay = 1", f"[controller]\ninput_delay = {value}") if table == "controller" \
            else text.replace("[plant]\ninput_delay = 2", f"[plant]\ninput_delay = {value}")
        with pytest.raises(mpfc.ConfigurationError, match=rf"^{table}\.input_delay: expected .*got {got}"):
            config.loads(bad)
