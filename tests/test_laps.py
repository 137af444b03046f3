"""Laps: a closed path started on its line, several laps of it, and the projection on a path that
passes over itself (it continues from the last theta, no farther than the timing law allows)."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.control.projection import problem_projector
from mpfc.files import problem_file
from mpfc.models import unicycle
from mpfc.paths.projection import passes_over_itself

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

R = 1.75  # the circle's radius: one lap is 2 pi R = 11.0 m


@pytest.fixture(scope="module")
def oval() -> mpfc.Path:
    """A closed circle by arc length, with its heading (which grows by 2 pi a lap)."""
    return mpfc.Path(lambda s: ca.vertcat(R * ca.cos(s / R), R * ca.sin(s / R), s / R + np.pi / 2), 0.0, 2 * np.pi * R,
                     name="circle")


def _problem(path: mpfc.Path) -> mpfc.PathFollowingProblem:
    end = path.theta_end
    return mpfc.PathFollowingProblem(
        model=unicycle(), path=path, timing=mpfc.TimingLaw(lambda th, v: v + 0.01 * (end - th), v_min=0.0, v_max=1.0),
        Q=[10.0, 10.0, 1.0, 1e-3], R=[0.1, 0.1, 1.0], v_ref=1.0, horizon=10, dt=0.1, projection_indices=(0, 1))


def test_laps_repeat_the_path_with_the_heading_growing_by_a_turn_per_lap(oval):
    two = oval.laps(2)
    L = oval.theta_end
    assert (two.theta_start, two.theta_end, two.lap) == (0.0, pytest.approx(2 * L), pytest.approx(L))
    th = np.linspace(0.0, L, 7)
    np.testing.assert_allclose(two(th + L)[:, :2], oval(th)[:, :2], atol=1e-12)
    np.testing.assert_allclose(two(th + L)[:, 2], oval(th)[:, 2] + 2 * np.pi, atol=1e-12)
    np.testing.assert_allclose(two.tangent(th[1:-1] + L), oval.tangent(th[1:-1]), atol=1e-12)
    with pytest.raises(mpfc.ConfigurationError, match=r"laps: expected an integer >= 1, got 0"):
        oval.laps(0)


@pytest.mark.slow
@pytest.mark.parametrize("laps", [1, 2])
def test_a_closed_path_started_on_its_line_runs_its_laps(oval, laps):
    path = oval if laps == 1 else oval.laps(laps)
    x0 = oval(0.0)  # on the start line, heading along the path
    r = mpfc.simulate(mpfc.Controller(_problem(path), options=mpfc.SolverOptions(backend="riccati")), x0,
                      duration=laps * 15.0)
    assert r.success and r.summary()["passed"]
    lap_time = r.time_to_end
    # 14.2 s for one lap of 11.0 m, 24.6 s for two (measured): not "at the end" at t = 0 or after lap 1
    assert lap_time == pytest.approx(laps * 12.5, rel=0.2)
    assert r.theta[-1] > path.theta_end - 0.1
    assert np.all(np.diff(r.theta) >= 0) and np.max(np.diff(r.theta)) < 0.2  # measured 0.11: continuous
    assert r.path_error.max() < 0.02  # measured 0.0073 (one lap), 0.0088 (two)


def test_the_projection_does_not_jump_on_a_path_that_passes_over_itself(oval):
    two = oval.laps(2)
    prob = _problem(two)
    assert passes_over_itself(oval, (0, 1)) and not passes_over_itself(mpfc.Path(lambda s: [s, 0 * s, 0 * s], 0, 1), (0, 1))
    proj = problem_projector(prob, None)
    assert proj.reach == pytest.approx(2 * (1.0 + 0.01 * two.theta_end) * 0.1, rel=1e-6)  # 2 max g dt
    L = oval.theta_end
    y = oval(3.0)[:2]
    # the first projection is on the first lap, the next ones continue from the last theta
    assert proj.project(y) == pytest.approx(3.0, abs=1e-6)
    assert proj.project(y, theta_min=2.9) == pytest.approx(3.0, abs=1e-6)
    assert proj.project(oval(3.15)[:2], theta_min=3.0) == pytest.approx(3.15, abs=1e-6)
    # a lap later the same point is theta + L, never theta + L from the first lap's theta
    assert proj.project(y, theta_min=L + 2.9) == pytest.approx(L + 3.0, abs=1e-6)
    # without the reach, the closest point ahead of theta_min may be a lap ahead: a point just
    # behind theta_min (the plant lags) projects to theta_min, not to the next lap
    free = mpfc.Projector(two, indices=(0, 1))
    behind = oval(2.95)[:2]
    assert free.project(behind, theta_min=3.0) == pytest.approx(L + 2.95, abs=1e-6)
    assert proj.project(behind, theta_min=3.0) == pytest.approx(3.0, abs=1e-9)
    # the compiled form (the controller's) agrees
    fn = proj.closest_function()
    for pt, lo in ((behind, 3.0), (y, L + 2.9), (y, None)):
        expect = proj.project(pt, theta_min=lo)
        got = float(fn(pt, 0.0 if lo is None else lo, 0.0 if lo is None else 1.0))
        assert got == pytest.approx(expect, abs=1e-9)


@pytest.mark.slow
def test_a_problem_file_drives_laps(tmp_path):
    text = """
name = "laps"
[model]
catalogue = "unicycle"
[path]
kind = "waypoints"
points = [[2.0, 0.0], [0.0, 1.5], [-2.0, 0.0], [0.0, -1.5]]
closed = true
heading = true
laps = 3
[timing]
kind = "expression"
expression = "v + 0.01*(theta_end - theta)"
v_min = 0.0
v_max = 1.0
[controller]
horizon = 5
dt = 0.1
projection_indices = [0, 1]
[path_following]
Q = [10.0, 10.0, 1.0, 1e-3]
R = [0.1, 0.1, 1.0]
[tracking]
speed = 0.5
[simulation]
x0 = [2.0, 0.0, 1.5708]
duration = 1.0
"""
    (tmp_path / "laps.toml").write_text(text)
    pf = problem_file.load(tmp_path / "laps.toml")
    path = pf.path_following.path
    assert path.lap is not None and path.theta_end == pytest.approx(3 * path.lap)
    with pytest.raises(mpfc.ConfigurationError, match=r"path.laps: expected an integer >= 1, got 0"):
        (tmp_path / "bad.toml").write_text(text.replace("laps = 3", "laps = 0"))
        problem_file.load(tmp_path / "bad.toml")


# -- the lap timing law -----------------------------------------------------------------------------------
def test_the_lap_timing_law_is_accepted_by_a7_and_never_warns_that_it_cannot_stop(oval, recwarn):
    law = mpfc.LapTiming(v_min=0.2, v_max=1.0)
    assert law.check_forward(0.0, 10.0) == pytest.approx(0.2)
    assert law.check_stop(10.0) == pytest.approx(0.2)  # g > 0 at the end, by design: no warning
    assert not recwarn.list
    with pytest.raises(mpfc.ConfigurationError, match=r"v_min: expected a positive speed for a lap timing law"):
        mpfc.LapTiming(v_min=0.0, v_max=1.0)
    prob = mpfc.PathFollowingProblem(model=unicycle(), path=oval.laps(2), timing=law, Q=[10.0, 10.0, 1.0, 0.0],
                                     R=[0.1, 0.1, 1.0], v_ref=1.0, horizon=10, dt=0.1, projection_indices=(0, 1))
    # theta may run a horizon at v_max past the end: the OCP stays feasible there
    assert prob.theta_bound == pytest.approx(prob.theta_end + 10 * 0.1 * 1.0)


@pytest.mark.slow
def test_the_stability_check_names_the_rows_a_lap_timing_law_gives_up(oval):
    prob = mpfc.PathFollowingProblem(model=unicycle(), path=oval, timing=mpfc.LapTiming(v_min=0.2, v_max=1.0),
                                     Q=[10.0, 10.0, 1.0, 0.0], R=[0.1, 0.1, 1.0], v_ref=1.0, horizon=10, dt=0.1,
                                     projection_indices=(0, 1))
    rows = {row.condition: row for row in mpfc.check_stability(prob, samples=50, invariance_samples=2).rows}
    for name in mpfc.problem.timing.LAP_GIVES_UP:
        assert rows[name].result.value == "not_checkable", name
        assert "given up by the timing law 'lap'" in rows[name].detail
    for name in ("A7", "A6", "A3/A4 Lipschitz", "(iii)"):
        assert rows[name].result.value == "pass", (name, rows[name].detail)


@pytest.mark.slow
def test_laps_under_the_lap_timing_law_run_through_the_end(oval):
    prob = mpfc.PathFollowingProblem(model=unicycle(), path=oval.laps(2), timing=mpfc.LapTiming(v_min=0.2, v_max=1.0),
                                     Q=[10.0, 10.0, 1.0, 0.0], R=[0.1, 0.1, 1.0], v_ref=1.0, horizon=10, dt=0.1,
                                     projection_indices=(0, 1))
    r = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="riccati")), oval(0.0), duration=30.0)
    assert r.summary()["passed"] and set(r.status) == {"success"}
    assert r.time_to_end == pytest.approx(24.9, abs=2.5)  # measured 24.9 s for 22.0 m, never slowing for the end
    assert r.v.min() > 0.5  # measured 0.88: the speed stays near v_ref to the end


# -- open-ended laps (Path.laps("open")) --------------------------------------------------------------
@pytest.fixture(scope="module")
def ring() -> mpfc.Path:
    """The circle of radius R by arc length in the plane (every component comes back a lap later)."""
    return mpfc.Path(lambda s: ca.vertcat(R * ca.cos(s / R), R * ca.sin(s / R)), 0.0, 2 * np.pi * R, name="ring")


def _planar_unicycle() -> mpfc.Model:
    """The unicycle with its position as the output."""
    return mpfc.Model(dynamics=lambda x, u: ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1]),
                      states=("x1", "x2", "x3"), inputs=("u1", "u2"), input_bounds=((0.0, -1.0), (2.0, 1.0)),
                      output=lambda x: x[:2], name="planar_unicycle")


def test_open_laps_are_two_laps_of_a_closed_path_marked_open(ring, oval):
    open_laps = ring.laps("open")
    L = ring.theta_end
    assert open_laps.open_ended and not ring.laps(2).open_ended and not ring.open_ended
    assert (open_laps.theta_start, open_laps.theta_end, open_laps.lap) == (0.0, pytest.approx(2 * L), pytest.approx(L))
    th = np.linspace(0.0, L, 7)
    np.testing.assert_allclose(open_laps(th + L), ring(th), atol=1e-12)
    # a heading grows by 2 pi a lap: theta modulo the lap would not come back to the same point
    with pytest.raises(mpfc.ConfigurationError, match=r"^laps: 'open' needs a closed path .* got a gap of 6\.28"):
        oval.laps("open")
    with pytest.raises(mpfc.ConfigurationError, match=r"^open_ended: expected True \(with lap"):
        mpfc.Path(lambda s: ca.vertcat(s, s), 0.0, 1.0, open_ended=True)


def _ring_loop(path: mpfc.Path, ring: mpfc.Path) -> mpfc.SimulationResult:
    prob = mpfc.PathFollowingProblem(model=_planar_unicycle(), path=path, timing=mpfc.LapTiming(v_min=0.2, v_max=1.5),
                                     Q=[10.0, 10.0, 0.0], R=[0.1, 0.1, 1.0], v_ref=1.0, horizon=10, dt=0.1)
    x0 = np.r_[ring(0.0), np.pi / 2]  # on the start line, heading along the path
    return mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="riccati")), x0, duration=40.0,
                         stop_at_end=False)


@pytest.mark.slow
def test_open_laps_run_without_an_end_theta_taken_modulo_the_lap(ring):
    """Three laps and more of an open-ended lap path: theta stays on the first lap (plus a step),
    falls by one lap length at each lap's end, and the closed loop is the one on four laps of
    the path (theta unwrapped): the plan moved by a lap is the same plan."""
    L = ring.theta_end
    r = _ring_loop(ring.laps("open"), ring)
    assert r.steps == 400 and set(r.status) == {"success"} and r.summary()["passed"]
    th = np.asarray(r.theta)
    assert th.min() >= 0.0 and th.max() < L + 0.2  # measured max L + 0.054 (the step before the wrap)
    wraps = np.diff(th) < -L / 2
    assert wraps.sum() == 3  # 3 lap ends in 40 s at ~1 m/s on 11.0 m laps
    unwrapped = th + L * np.r_[0, np.cumsum(wraps)]
    four = _ring_loop(ring.laps(4), ring)
    assert np.abs(unwrapped - four.theta).max() < 1e-6  # measured 2.8e-8
    assert np.abs(r.x - four.x).max() < 1e-6 and np.abs(r.u - four.u).max() < 1e-6  # measured 2.7e-8, 8.2e-9
    assert r.path_error.max() < 0.05  # measured 0.0213 (the circle's steady inward offset, as on four laps)


def test_a_problem_file_takes_open_laps(tmp_path):
    data = problem_file.read(EXAMPLES / "race_cars.toml")
    pf = problem_file.from_dict(problem_file.with_overrides(data, {"path.laps": "open"}), base_dir=EXAMPLES)
    assert pf.path_following.path.open_ended and pf.stop_at_end is False
    with pytest.raises(mpfc.ConfigurationError, match=r'^simulation.stop_at_end: expected false with path.laps = "open"'):
        problem_file.from_dict(problem_file.with_overrides(data, {"path.laps": "open", "simulation.stop_at_end": True}),
                               base_dir=EXAMPLES)
    with pytest.raises(mpfc.ConfigurationError, match=r"^path.laps: expected an integer >= 1, got 'forever'"):
        problem_file.from_dict(problem_file.with_overrides(data, {"path.laps": "forever"}), base_dir=EXAMPLES)


def test_open_laps_are_refused_by_the_export_by_name(ring, tmp_path):
    from mpfc.deploy import export

    prob = mpfc.PathFollowingProblem(model=_planar_unicycle(), path=ring.laps("open"),
                                     timing=mpfc.LapTiming(v_min=0.2, v_max=1.5), Q=[10.0, 10.0, 0.0], R=[0.1, 0.1, 1.0],
                                     v_ref=1.0, horizon=5, dt=0.1)
    with pytest.raises(mpfc.ConfigurationError, match=r"^path: open-ended laps \(Path.laps\('open'\)\) cannot be exported"):
        export(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="riccati")), tmp_path)
