"""Timing laws that can be used: a setting of each law that passes A7 and stops at the end (or the
reason none exists), and the warning of a law that cannot stop, given once and on one line."""

from __future__ import annotations

import warnings

import casadi as ca
import pytest

import mpfc
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario
from mpfc.stress.malformed import BASE as _R6_BASE

# a unicycle on a 2 m line (the R6 base file): its timing law replaced below
BASE = _R6_BASE.split("[solver]")[0].replace("duration = 3.0\n", "duration = 4.0\nend_tolerance = 0.05\n")
LAW = 'kind = "expression"\nexpression = "0.1*(theta_end - theta) + 1.0 - v"\nv_min = 0.0\nv_max = 1.0\n'
INTEGRATOR = 'kind = "integrator"\nv_min = 0.2\nv_max = 1.0\n'
CANNOT_STOP = "timing law 'integrator' cannot stop at the path end"


def _file(law: str) -> str:
    assert BASE.count(LAW) == 1
    return BASE.replace(LAW, law)


def _caught(fn):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = fn()
    return value, [w for w in caught if issubclass(w.category, mpfc.MPFCWarning)]


def test_a_problem_file_with_a_law_that_cannot_stop_warns_once():
    problem, caught = _caught(lambda: config.loads(_file(INTEGRATOR)))
    assert [str(w.message).split(":")[0] for w in caught] == [CANNOT_STOP]
    # a problem built again with the same law does not repeat it
    _, again = _caught(lambda: mpfc.PathFollowingProblem(
        model=problem.model, path=problem.path, timing=problem.timing, Q=[1e3, 1e3, 1e2, 1.0], R=[0.1, 0.1, 1.0],
        horizon=8, dt=0.1, projection_indices=(0, 1)))
    assert again == []


def test_a_new_law_warns_again():
    path = mpfc.Path(lambda th: ca.vertcat(th, 0.0), 0.0, 2.0)
    for _ in range(2):
        law = mpfc.IntegratorTiming(v_min=0.2, v_max=1.0)
        assert law.check_forward(0.0, 2.0) == pytest.approx(0.2)
        _, caught = _caught(lambda law=law: [law.check_stop(path.theta_end) for _ in range(3)])
        assert len(caught) == 1 and str(caught[0].message).startswith(CANNOT_STOP)


def test_the_command_line_prints_the_warning_once_on_one_line(tmp_path, capsys):
    f = tmp_path / "integrator.toml"
    f.write_text(_file(INTEGRATOR))
    assert main(["run", str(f), "--check"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"mpfc: warning: {CANNOT_STOP}: g(theta_end=2, v) >= 0.2 > 0 for every v in [0.2, 1]")
    assert "MPFCWarning" not in err[0] and "check_stop" not in err[0]


def test_the_integrator_has_no_setting_that_passes_a7_and_stops():
    # v_min = 0: theta' = 0 at v = 0, A7 fails; v_min > 0: it cannot stop (the warning above)
    with pytest.raises(mpfc.TimingLawError, match=r"g\(theta, v\) = 0 <= 0 at theta = 0, v = 0"):
        mpfc.IntegratorTiming(v_min=0.0, v_max=1.0).check_forward(0.0, 2.0)


@pytest.mark.parametrize("law", [
    # the paper's law on its own path [-6, 0] (the robot's setting): v = v_max = c is the stop at 0
    'kind = "first_order"\nlam = 1e-3\nc = 1.0\nv_min = 0.0\nv_max = 1.0\n',
    # the paper's law shifted to end at theta_end (the examples' setting)
    LAW,
    # the integrator with a creep that vanishes at the end: v is the speed, v = 0 stops at the end
    'kind = "expression"\nexpression = "v + 0.01*(theta_end - theta)"\nv_min = 0.0\nv_max = 1.0\n',
])
def test_each_law_has_a_setting_that_passes_a7_and_stops_at_the_end(law):
    text = _file(law)
    if "v + 0.01" in law:  # v is the speed: v_ref the speed wanted (v = 0 is the stop)
        text = text.replace("R = [0.1, 0.1, 1.0]\n", "R = [0.1, 0.1, 1.0]\nv_ref = 1.0\n")
    if "first_order" in law:
        text = text.replace("start = 0.0\nend = 2.0", "start = -2.0\nend = 0.0").replace("x0 = [0.0", "x0 = [-2.0")
    problem, caught = _caught(lambda: config.loads(text))
    assert caught == []
    path = problem.path
    assert problem.timing.check_forward(path.theta_start, path.theta_end) > 0
    assert problem.timing.check_stop(path.theta_end) <= 1e-12
    result = Scenario(problem, "path_following").run()
    # it reaches the end and the loop stops there: at 3.0, 2.7 and 3.0 s of the 4 s measured
    assert result.time_to_end is not None and result.time_to_end < 3.6
    assert result.steps < 40
    assert result.verdict.passed, result.verdict
