"""Output-space path following: a waypoint path for y = h(x), in closed loop with mpfc.simulate."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.paths import splines

WAYPOINTS = [[0.0, 0.0], [1.0, 0.3], [2.0, 1.0], [3.0, 1.2], [4.0, 0.8], [5.0, 1.0]]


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


def forward_timing(length: float, speed: float = 0.8, lam: float = 0.01) -> mpfc.FirstOrderTiming:
    """theta' = -lam theta + c - v with g(theta, v_max) = lam (L - theta) > 0 before the end."""
    return mpfc.FirstOrderTiming(lam=lam, c=speed + lam * length, v_min=0.0, v_max=speed)


@pytest.fixture(scope="module")
def run() -> tuple[mpfc.PathFollowingProblem, mpfc.SimulationResult]:
    path = splines.waypoint_path(WAYPOINTS, name="s_curve")
    problem = mpfc.PathFollowingProblem(
        model=point_mass(),
        path=path,
        timing=forward_timing(path.theta_end),
        Q=[1e4, 1e4, 1.0],
        R=[1e-2, 1e-2, 1e-1],
        horizon=20,
        dt=0.1,
    )
    result = mpfc.simulate(mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.1, 0.0, 0.0], duration=12.0)
    return problem, result


@pytest.mark.slow
def test_the_path_lives_in_output_space(run):
    problem, _ = run
    assert problem.model.nx == 4 and problem.model.ny == 2 and problem.path.dim == 2
    assert problem.projection_indices == (0, 1)


@pytest.mark.slow
def test_small_path_error_measured_in_output_space(run):
    problem, result = run
    assert result.success
    assert result.path_error_max <= 1e-4  # after the 2 s settle time, starting 0.1 off the path: measured 2.7e-5
    # the recorded path error is the distance of y = h(x) from the path curve
    path = problem.path
    dense = path(path.samples(200001))
    y = np.array([np.asarray(problem.model.h(x)).ravel() for x in result.x])
    dist = np.min(np.linalg.norm(y[:, None, :] - dense[None, ::10, :], axis=2), axis=1)
    np.testing.assert_allclose(result.path_error, dist, atol=4e-4)  # measured 1.3e-4 (the dense grid's spacing)
    assert dist[result.t >= 2.0].max() <= 4e-4  # measured 1.3e-4


@pytest.mark.slow
def test_reaches_the_end_moving_forward_within_the_input_bounds(run):
    problem, result = run
    assert result.theta_monotone
    assert result.input_violation_max <= 1e-6
    assert result.time_to_end is not None and result.time_to_end < 12.0
    np.testing.assert_allclose(result.x_final[:2], problem.path(problem.path.theta_end), atol=0.02)  # measured 6.8e-3


@pytest.mark.slow
def test_the_same_waypoints_as_a_state_path_with_heading_for_a_unicycle():
    """with_heading turns the planar spline into (x, y, heading) for the unicycle's full state."""
    from mpfc.models import unicycle

    path = splines.with_heading(splines.waypoint_path(WAYPOINTS, name="s_curve"))
    problem = mpfc.PathFollowingProblem(
        model=unicycle(),
        path=path,
        timing=forward_timing(path.theta_end, speed=0.6),
        Q=[1e5, 1e5, 1e3, 10.0],
        R=[0.1, 0.01, 1e3],
        horizon=20,
        dt=0.1,
        projection_indices=(0, 1),
    )
    result = mpfc.simulate(mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.1, 0.0], duration=6.0, stop_at_end=False)
    assert result.success and result.theta_monotone
    assert result.path_error_max <= 2e-4  # measured 6.2e-5
    # the heading state follows the path's heading
    theta = result.theta[result.t >= 2.0]
    np.testing.assert_allclose(result.x[result.t >= 2.0, 2], path(theta)[:, 2], atol=0.05)
