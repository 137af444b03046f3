"""Closed paths: a loop that starts near the seam starts the lap at theta_start.

A closed path's start and end points coincide. A point just before that seam is closest to
the last stretch of the path, and a point on the seam is as close to the start as to the end;
a first projection that took the end would leave the loop almost no path to follow (the OCP's
theta <= theta_end makes most of its steps infeasible). The first projection of a loop starts
the lap instead; later projections (theta >= the previous theta) are the plain eq. (8a).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.paths import splines
from mpfc.paths.projection import SEAM_WINDOW, Projector

SCALE = 6.0  # a lemniscate of Bernoulli of half-width 6: about 31.5 long


def lemniscate(count: int = 40) -> np.ndarray:
    t = 2 * np.pi * np.arange(count) / count
    s = 1 + np.sin(t) ** 2
    return np.c_[SCALE * np.cos(t) / s, SCALE * np.sin(t) * np.cos(t) / s]


@pytest.fixture(scope="module")
def path() -> mpfc.Path:
    return splines.waypoint_path(lemniscate(), closed=True, name="lemniscate")


def point_mass() -> mpfc.Model:
    """A planar point mass: states (px, py, vx, vy), inputs (ax, ay), output its position."""
    return mpfc.Model(
        dynamics=lambda x, u: ca.vertcat(x[2], x[3], u[0], u[1]),
        states=("px", "py", "vx", "vy"),
        inputs=("ax", "ay"),
        input_bounds=((-2.0, -2.0), (2.0, 2.0)),
        output=lambda x: x[:2],
        name="point_mass",
    )


def test_a_closed_path_knows_it_is_closed(path):
    assert Projector(path).closed
    open_path = splines.waypoint_path(lemniscate()[:30], name="open")
    assert not Projector(open_path).closed


def test_a_point_just_before_the_seam_starts_the_lap(path):
    proj = Projector(path)
    L = path.theta_end
    assert L == pytest.approx(31.46, abs=0.05)
    before = path(L - 0.2)  # 0.2 before the seam, on the path
    assert proj.project(before) == path.theta_start
    # while the lap is on its first stretch, the next projections keep their lower limit too (the
    # point is behind the lap's start) ...
    assert proj.project(before, 0.1) == 0.1
    # ... and near the lap's end they are eq. (8a) itself: after theta = L - 1, the point's own theta
    assert proj.project(before, L - 1.0) == pytest.approx(L - 0.2, abs=1e-6)
    # its distance to the whole curve is still the geometric one
    assert proj.distance(before) == pytest.approx(0.0, abs=1e-9)


def test_a_point_on_the_seam_or_off_it_starts_at_theta_start(path):
    proj = Projector(path)
    seam = path(path.theta_start)
    assert proj.project(seam) == path.theta_start
    assert proj.project(seam + np.array([0.05, 0.0])) == path.theta_start  # outside the loop's tip
    assert proj.project(seam + np.array([-0.05, 0.02])) == pytest.approx(0.0, abs=0.1)


def test_just_after_the_seam_and_before_the_window_the_closest_theta_is_kept(path):
    proj = Projector(path)
    L = path.theta_end
    assert proj.project(path(0.5)) == pytest.approx(0.5, abs=1e-6)
    mid = (1 - 2 * SEAM_WINDOW) * L  # before the seam's window: a start there follows the rest of the lap
    assert proj.project(path(mid)) == pytest.approx(mid, abs=1e-6)


def test_an_open_path_ending_near_its_start_is_unchanged():
    pts = lemniscate()[:-1]  # ends one waypoint (0.8 m) before its start: not closed
    open_path = splines.waypoint_path(pts, name="almost_closed")
    proj = Projector(open_path)
    end = open_path.theta_end
    assert proj.project(open_path(end - 0.2)) == pytest.approx(end - 0.2, abs=1e-6)


def test_the_generated_projection_makes_the_same_choice(path):
    """The compiled controller's and the C export's projection: Projector.closest_function and
    Projector.local_function, the same rule as Projector.project."""
    proj = Projector(path)
    L = path.theta_end
    fn = proj.closest_function()
    for point in (path(L - 0.2), path(path.theta_start), path(0.5), path(0.6 * L)):
        expected = proj.project(point)
        assert float(fn(point, 0.0, 0.0)) == pytest.approx(expected, abs=1e-9)
    assert float(fn(path(L - 0.2), L - 1.0, 1.0)) == pytest.approx(L - 0.2, abs=1e-6)
    # the local search near a prediction, without a previous theta (the first step)
    search = proj.local_search(path(L - 0.2), None, 0.05)
    local = proj.local_function()
    args = [np.zeros(local.size1_in(i)) for i in range(local.n_in())]
    assert search.fill(args)
    args[0] = path(L - 0.22)
    theta, inside = (float(v) for v in local(*args))
    assert inside == 1.0 and theta == path.theta_start


@pytest.mark.parametrize("backend", ["ipopt", "rti"])
def test_a_loop_started_just_before_the_seam_runs_the_lap(path, backend):
    L = path.theta_end
    speed = 1.0
    problem = mpfc.PathFollowingProblem(
        model=point_mass(),
        path=path,
        timing=mpfc.TimingLaw(lambda th, v: 0.01 * (L - th) + speed - v, v_min=0.0, v_max=speed),
        Q=[1e3, 1e3, 1.0],
        R=[1e-2, 1e-2, 1e-1],
        v_ref=0.0,
        horizon=15,
        dt=0.1,
    )
    start = path(L - 0.2)
    tangent = path.tangent(L - 0.2)
    x0 = np.r_[start, speed * tangent / np.linalg.norm(tangent)]
    ctl = mpfc.Controller(problem, options=mpfc.SolverOptions(backend=backend))
    assert ctl.initial_theta(x0, 0.0) == path.theta_start
    result = mpfc.simulate(ctl, x0, duration=6.0, options=mpfc.SimulationOptions(settle_time=1.0))
    assert result.theta[0] == path.theta_start
    # along the lap after 6 s at about 1.3 m/s: theta = 7.32 measured (ipopt and rti)
    assert result.theta[-1] > 3.5
    assert result.theta_monotone
    # every step nominal (60 of 60 measured), and on the path: 1.6e-5 m after the first second
    assert result.success and int(result.fallback.sum()) == 0
    assert result.path_error_max < 5e-5


def test_a_loop_started_on_the_seam_is_at_the_lap_start_not_at_its_end(path):
    """On the seam the output is at the path's end point too; the lap has not ended there."""
    L = path.theta_end
    problem = mpfc.PathFollowingProblem(
        model=point_mass(),
        path=path,
        timing=mpfc.TimingLaw(lambda th, v: 0.01 * (L - th) + 1.0 - v, v_min=0.0, v_max=1.0),
        Q=[1e3, 1e3, 1.0],
        R=[1e-2, 1e-2, 1e-1],
        horizon=15,
        dt=0.1,
    )
    tangent = path.tangent(0.0)
    x0 = np.r_[path(0.0), tangent / np.linalg.norm(tangent)]
    result = mpfc.simulate(mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), x0, duration=1.5, options=mpfc.SimulationOptions(settle_time=0.5))
    assert result.end_error[0] < result.end_tolerance  # at the end point ...
    assert result.theta[0] == path.theta_start and result.time_to_end is None  # ... but at the lap's start
    assert result.steps == 15  # the loop did not stop there
    # 1.5 s along the lap: theta = 1.80 measured
    assert result.theta[-1] > 0.9
    # and the loop that was to stop at the end has not reached it (before the fix: "at t = 0")
    assert result.verdict.reason.startswith("did not reach the path's end in 1.5 s")
