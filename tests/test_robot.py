"""The paper's robot benchmark (benchmarks/robot_paper.md) in closed loop, with its thresholds."""

from __future__ import annotations

import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem, robot_tracking_problem


@pytest.fixture(scope="module")
def runs() -> dict[str, mpfc.SimulationResult]:
    out = {}
    for name, problem in (("path_following", robot_problem()), ("tracking", robot_tracking_problem())):
        out[name] = mpfc.simulate(mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    return out


@pytest.mark.slow
def test_benchmark_is_150_steps(runs):
    for r in runs.values():
        assert r.steps == 150
        np.testing.assert_allclose(r.t, 0.1 * np.arange(150), atol=1e-12)


@pytest.mark.slow
def test_path_following_stays_on_the_path(runs):
    pf = runs["path_following"]
    assert pf.path_error_max <= 6e-4  # measured 2.5e-4 m


@pytest.mark.slow
def test_tracking_misses_the_path_by_far_more(runs):
    # measured 0.116 m against 2.5e-4 m: 460 times
    assert runs["tracking"].path_error_max >= 200 * runs["path_following"].path_error_max
    # the qualitative result of the paper's Figure 1: tracking cuts the last, sharp turns
    assert runs["tracking"].path_error_max > 0.05  # measured 0.116 m


@pytest.mark.slow
def test_inputs_within_bounds_and_forward_motion(runs):
    for r in runs.values():
        assert r.input_violation_max <= 1e-6
        assert r.theta_monotone
        assert np.all(np.diff(r.theta) >= 0)


@pytest.mark.slow
def test_path_end_reached(runs):
    for r in runs.values():
        assert r.time_to_end is not None and r.time_to_end < 15.0
        end = robot_problem().path(0.0)[:2]
        k = int(round(r.time_to_end / 0.1))
        pos = r.x[k, :2] if k < r.steps else r.x_final[:2]
        assert np.linalg.norm(pos - end) <= 0.02  # the end tolerance; measured 0.0195 m (path following), 6e-4 m (tracking)


@pytest.mark.slow
def test_every_solve_successful(runs):
    for r in runs.values():
        assert r.success
        assert set(r.status) <= {"success", "acceptable"}
        assert not r.fallback.any()


@pytest.mark.slow
def test_path_following_slows_down_in_the_sharp_turns(runs):
    """The paper: 'path-following slows down the path evolution in the turns'."""
    pf = runs["path_following"]
    speed = np.diff(pf.theta) / 0.1
    early = speed[(pf.t[:-1] > 2) & (pf.theta[:-1] < -3)].mean()
    late = speed[(pf.theta[:-1] > -1) & (pf.theta[:-1] < -0.5)].mean()
    assert late < 0.7 * early  # measured 0.60


@pytest.mark.slow
def test_theta_follows_the_timing_law(runs):
    pf = runs["path_following"]
    timing = robot_problem().timing
    # once on the path (t >= 2 s), the re-projected theta(t_{k+1}) agrees with the
    # prediction theta + dt * g(theta, v) (an Euler step, hence the loose tolerance)
    on = pf.t[:-1] >= 2.0
    pred = pf.theta[:-1] + 0.1 * np.asarray(timing(pf.theta[:-1], pf.v[:-1]))
    assert np.max(np.abs(pred - pf.theta[1:])[on]) < 1.5e-3  # measured 5.3e-4


@pytest.mark.slow
def test_save_load_round_trip(runs, tmp_path):
    r = runs["path_following"]
    f = tmp_path / "pf.npz"
    r.save(f)
    back = mpfc.SimulationResult.load(f)
    np.testing.assert_array_equal(back.x, r.x)
    np.testing.assert_array_equal(back.theta, r.theta)
    assert back.status == r.status
    assert back.summary()["path_error_max"] == r.summary()["path_error_max"]
    assert back.meta["casadi"] == r.meta["casadi"]


def test_load_rejects_other_files(tmp_path):
    f = tmp_path / "bad.npz"
    f.write_bytes(b"not a result")
    with pytest.raises(mpfc.ConfigurationError, match="path"):
        mpfc.SimulationResult.load(f)


@pytest.mark.slow
def test_result_is_immutable(runs):
    r = runs["tracking"]
    with pytest.raises(ValueError):
        r.x[0, 0] = 1.0
    assert np.isnan(r.v).all()
