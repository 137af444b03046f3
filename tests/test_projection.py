"""The closest-point projection (paper eq. 8a) against a brute-force search.

Two paths:

* the robot benchmark path, measured in its position coordinates (0, 1);
* a planar spiral r(theta) = rho(theta) (cos theta, sin theta), rho = 1 + 0.05 theta / (2 pi),
  on [0, 2 pi + 1]: after one turn the curve passes its own start at a distance of only 0.05
  (for theta in [0, 1] the branches theta and theta + 2 pi are 0.05 apart), so points in that
  region have two competing local minima, often nearly tied.

The brute force evaluates |r(theta) - p| on 200001 thetas, refines every local minimum of the
grid (and the constraint point theta_min) by a bounded scalar minimization, and takes the best.
Since ties are possible, the achieved *distance* is compared, not theta itself.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

import mpfc
from mpfc.models.paper_robot import robot_path as make_robot_path

SPIRAL_GAP = 0.05
BRUTE_N = 200_001
TOL = 1e-7


def make_spiral() -> mpfc.Path:
    a = SPIRAL_GAP / (2 * math.pi)
    return mpfc.Path(
        lambda th: ca.vertcat((1 + a * th) * ca.cos(th), (1 + a * th) * ca.sin(th)),
        0.0,
        2 * math.pi + 1.0,
        name="spiral",
    )


class Brute:
    """Brute-force closest point on a path in the coordinates ``idx``."""

    def __init__(self, path: mpfc.Path, idx: tuple[int, ...]) -> None:
        self.path = path
        self.idx = list(idx)
        self.theta = np.linspace(path.theta_start, path.theta_end, BRUTE_N)
        self.points = path(self.theta)[:, self.idx]

    def dist(self, theta: float, p: np.ndarray) -> float:
        return float(np.linalg.norm(self.path(float(theta))[self.idx] - p))

    def closest(self, p: np.ndarray, theta_min: float | None = None) -> tuple[float, float]:
        """(theta, distance) of the global minimum over theta >= theta_min."""
        th = self.theta
        lo = th[0] if theta_min is None else min(max(theta_min, th[0]), th[-1])
        start = int(np.searchsorted(th, lo, side="left"))
        d2 = np.sum((self.points[start:] - p) ** 2, axis=1)
        n = d2.size
        # local minima of the sampled squared distance (end points included)
        left = np.r_[np.inf, d2[:-1]]
        right = np.r_[d2[1:], np.inf]
        minima = np.nonzero((d2 <= left) & (d2 <= right))[0]
        best_t, best_d = lo, self.dist(lo, p)
        for i in minima:
            a = max(lo, th[start + max(i - 1, 0)])
            b = th[start + min(i + 1, n - 1)]
            if b <= a:
                cand = a
            else:
                res = minimize_scalar(
                    lambda t: self.dist(t, p), bounds=(a, b), method="bounded", options={"xatol": 1e-13}
                )
                cand = float(res.x)
            for t in (cand, th[start + i]):
                dt = self.dist(t, p)
                if dt < best_d:
                    best_t, best_d = t, dt
        return best_t, best_d


ROBOT = make_robot_path()
SPIRAL = make_spiral()
CASES = {
    "robot": (ROBOT, (0, 1), Brute(ROBOT, (0, 1)), mpfc.Projector(ROBOT, indices=(0, 1))),
    "spiral": (SPIRAL, (0, 1), Brute(SPIRAL, (0, 1)), mpfc.Projector(SPIRAL)),
}


def near_point(path: mpfc.Path, idx: tuple[int, ...], s: float, offset: float) -> np.ndarray:
    """The point at parameter fraction ``s`` moved by ``offset`` along the (planar) normal."""
    th = path.theta_start + s * path.length_parameter
    r = path(th)[list(idx)]
    t = path.tangent(th)[list(idx)]
    nrm = np.array([-t[1], t[0]]) / np.linalg.norm(t)
    return r + offset * nrm


fractions = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
offsets = {
    "robot": st.floats(min_value=-0.25, max_value=0.25, allow_nan=False),
    # up to a bit more than the gap: points between and beyond the two branches
    "spiral": st.floats(min_value=-0.08, max_value=0.08, allow_nan=False),
}


def check_unconstrained(name: str, s: float, offset: float) -> None:
    path, idx, brute, proj = CASES[name]
    p = near_point(path, idx, s, offset)
    theta = proj.project(p)
    assert path.theta_start <= theta <= path.theta_end
    _, d_best = brute.closest(p)
    d = brute.dist(theta, p)
    assert d <= d_best + TOL, (p.tolist(), theta, d, d_best)
    assert proj.distance(p) == pytest.approx(d_best, abs=TOL)


def check_constrained(name: str, s: float, offset: float, m: float) -> None:
    path, idx, brute, proj = CASES[name]
    p = near_point(path, idx, s, offset)
    theta_min = path.theta_start + m * path.length_parameter
    theta = proj.project(p, theta_min)
    assert theta >= theta_min
    assert theta <= path.theta_end
    _, d_best = brute.closest(p, theta_min)
    d = brute.dist(theta, p)
    assert d <= d_best + TOL, (p.tolist(), theta_min, theta, d, d_best)


@settings(max_examples=60, deadline=None)
@given(s=fractions, offset=offsets["robot"])
def test_robot_path_matches_brute_force(s, offset):
    check_unconstrained("robot", s, offset)


@settings(max_examples=60, deadline=None)
@given(s=fractions, offset=offsets["spiral"])
def test_nearly_self_touching_path_matches_brute_force(s, offset):
    check_unconstrained("spiral", s, offset)


@settings(max_examples=60, deadline=None)
@given(s=fractions, offset=offsets["robot"], m=fractions)
def test_robot_path_forward_constraint(s, offset, m):
    check_constrained("robot", s, offset, m)


@settings(max_examples=60, deadline=None)
@given(s=fractions, offset=offsets["spiral"], m=fractions)
def test_nearly_self_touching_path_forward_constraint(s, offset, m):
    check_constrained("spiral", s, offset, m)


# -- deterministic cases ------------------------------------------------------------------


@pytest.mark.parametrize("theta0", [-6.0, -4.3, -2.0, -0.7, 0.0])
def test_point_on_robot_path_projects_to_its_theta(theta0):
    proj = CASES["robot"][3]
    p = ROBOT(theta0)[:2]
    assert proj.project(p) == pytest.approx(theta0, abs=1e-6)
    assert proj.distance(p) < 1e-9


def test_spiral_picks_the_nearer_branch():
    _, _, brute, proj = CASES["spiral"]
    # (1.04, 0) lies 0.04 outside the inner branch (theta = 0, radius 1) and about 0.01 inside
    # the outer one (theta near 2 pi, radius about 1.05)
    p = np.array([1.04, 0.0])
    theta = proj.project(p)
    assert abs(theta - 2 * math.pi) < 1e-3
    t_best, d_best = brute.closest(p)
    assert theta == pytest.approx(t_best, abs=1e-6)
    assert proj.distance(p) == pytest.approx(d_best, abs=1e-9)
    assert 0.009 < d_best < 0.0101
    # (1.01, 0): the inner branch is nearer, but theta >= 1 excludes it
    q = np.array([1.01, 0.0])
    assert proj.project(q) < 1e-3
    theta_c = proj.project(q, theta_min=1.0)
    assert abs(theta_c - 2 * math.pi) < 1e-3
    assert brute.dist(theta_c, q) == pytest.approx(brute.closest(q, 1.0)[1], abs=1e-9)


def test_off_grid_theta_min_itself_is_a_candidate():
    """Regression: the constrained minimum sits at an off-grid theta_min (the point lies behind it).

    Here |r(theta_min) - p| = 1.94595 but the grid scan starts at the next grid point (farther
    away, distance growing) and its minimum is the path end (1.94677), which must not win.
    """
    _, _, brute, proj = CASES["spiral"]
    p = np.array([-1.0666923164163808, -0.16136487699771188])
    theta_min = 5.609600442885391
    t_best, d_best = brute.closest(p, theta_min)
    assert t_best == theta_min and d_best == pytest.approx(1.945946, abs=1e-6)
    theta = proj.project(p, theta_min)
    assert brute.dist(theta, p) <= d_best + TOL
    assert theta == pytest.approx(theta_min, abs=1e-9)


def test_theta_min_outside_the_interval_is_clamped():
    path, _, _, proj = CASES["robot"]
    p = path(-3.0)[:2]
    assert proj.project(p, theta_min=-100.0) == pytest.approx(-3.0, abs=1e-6)
    assert proj.project(p, theta_min=5.0) == path.theta_end
    # a point behind theta_min projects onto theta_min itself
    assert proj.project(p, theta_min=-1.234) == pytest.approx(-1.234, abs=1e-12)


def test_projector_dim_and_indices():
    proj = CASES["robot"][3]
    assert proj.dim == 2 and proj.indices == (0, 1)
    assert mpfc.Projector(ROBOT, grid=101).dim == 3


@pytest.mark.parametrize("point", [[0.0], [0.0, 0.0, 0.0], [0.0, math.nan], [math.inf, 0.0]])
def test_bad_point(point):
    proj = CASES["robot"][3]
    with pytest.raises(mpfc.ConfigurationError, match="point"):
        proj.project(point)
    with pytest.raises(mpfc.ConfigurationError, match="point"):
        proj.distance(point)


@pytest.mark.parametrize("indices", [(), (0, 0), (3,), (-1, 1)])
def test_bad_indices(indices):
    with pytest.raises(mpfc.ConfigurationError, match="indices"):
        mpfc.Projector(ROBOT, indices=indices)


def test_bad_grid():
    with pytest.raises(mpfc.ConfigurationError, match="grid"):
        mpfc.Projector(ROBOT, grid=2)


@pytest.mark.slow
def test_automatic_grid_follows_long_winding_paths():
    """A spline through 600 waypoints: the automatic grid refines where a fixed one picks a wrong bend."""
    from scipy.spatial import cKDTree

    from mpfc.paths import splines

    rng = np.random.default_rng(3)
    turn = np.convolve(rng.normal(0.0, 0.35, 600), np.ones(5) / 5, mode="same")
    steps = np.c_[np.cos(np.cumsum(turn)), np.sin(np.cumsum(turn))] * rng.uniform(0.7, 1.3, 600)[:, None]
    path = splines.waypoint_path(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])[:600])
    theta = rng.uniform(0.0, path.theta_end, 400)
    normal = path.tangent(theta) @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    points = path(theta) + normal * rng.uniform(-0.2, 0.2, 400)[:, None]
    exact, _ = cKDTree(path(path.samples(600_001))).query(points)

    def misses(projector: mpfc.Projector) -> int:
        found = np.array([projector.distance(p) for p in points])
        return int(np.sum(found - exact > 1e-3))

    auto = mpfc.Projector(path)
    assert auto.grid > 2001
    assert misses(auto) <= 2  # near-ties between two bends may remain
    assert misses(mpfc.Projector(path, grid=2001)) > misses(auto)


@pytest.mark.parametrize("case", ["robot", "spiral"])
def test_the_projection_as_one_casadi_function_equals_project(case):
    """Projector.closest_function (what a compiled controller calls) is project() itself:
    the same grid cell (first smallest distance), Newton refinement and constraint point,
    unconstrained and constrained, the spiral's nearer-branch and off-grid cases included."""
    from mpfc.ocp.codegen import InPlaceCall

    path, _, _, proj = CASES[case]
    call = InPlaceCall(proj.closest_function())
    rng = np.random.default_rng(3)
    lo, hi = path.theta_start, path.theta_end
    points = path(rng.uniform(lo, hi, 60))[:, list(proj.indices)] + rng.normal(0.0, 0.05, (60, proj.dim))
    mins = [None, *rng.uniform(lo - 0.5, hi + 0.5, 59)]
    extra = [(np.array([1.04, 0.0]), None), (np.array([1.01, 0.0]), 1.0),
             (np.array([-1.0666923164163808, -0.16136487699771188]), 5.609600442885391)] if case == "spiral" else []
    worst = 0.0
    for p, m in [*zip(points, mins, strict=True), *extra]:
        call.args[0][:] = p
        call.args[1][0], call.args[2][0] = (0.0, 0.0) if m is None else (m, 1.0)
        call.call()
        worst = max(worst, abs(call.res[0][0] - proj.project(p, m)))
    assert worst <= 1e-12, worst  # measured: 0.0 (the same operations in the same order)


@pytest.mark.parametrize("which", ["robot", "robot, fine grid", "spiral"])
def test_distances_of_many_points_are_distance_of_each(which):
    """The batched analysis (one grid search for all rows, one Newton call) gives the same numbers;
    the fine grid (200,001 points) takes the grid search in blocks of 4 rows."""
    if which.startswith("robot"):
        projector = mpfc.Projector(make_robot_path(), indices=(0, 1), grid=200_001 if "fine" in which else None)
        centre, spread = np.array([-3.0, 0.0]), np.array([3.5, 1.0])
    else:
        projector = mpfc.Projector(make_spiral())
        centre, spread = np.zeros(2), np.array([1.3, 1.3])
    rng = np.random.default_rng(7)
    points = centre + spread * rng.uniform(-1, 1, size=(300, 2))
    # on the path, at its ends and beyond them, and far away
    ends = projector.path(np.array([projector.path.theta_start, projector.path.theta_end]))[:, list(projector.indices)]
    points = np.vstack([points, ends, ends + 0.3, [[40.0, -25.0]]])
    one_by_one = np.array([projector.distance(p) for p in points])
    np.testing.assert_allclose(projector.distances(points), one_by_one, rtol=1e-12, atol=1e-15)
    assert projector.distances(np.zeros((0, 2))).shape == (0,)


def test_distances_name_a_bad_argument():
    projector = mpfc.Projector(make_robot_path(), indices=(0, 1))
    for bad in (np.zeros((3, 3)), np.zeros(2), [[0.0, np.nan]]):
        with pytest.raises(mpfc.ConfigurationError, match="points: expected rows of 2 finite numbers"):
            projector.distances(bad)


def _local_theta(proj: mpfc.Projector, search: mpfc.paths.projection.LocalSearch, p: np.ndarray) -> float | None:
    """theta by the local search's cell and the projector's own Newton refinement (as the
    compiled controller composes them), or None when the point is out of its radius."""
    cell = search.cell(p)
    if cell is None:
        return None
    t, d2, d2_lo = (float(v) for v in proj._solve(*cell, p, search.lo))
    return search.lo if search.theta_min is not None and d2_lo <= d2 else t


# a point near the path (s, offset), a theta_min (m), and a point at reach x radius from it
_around_a_prediction = given(
    s=fractions, offset=st.floats(min_value=-0.08, max_value=0.08, allow_nan=False),
    m=st.one_of(st.none(), fractions), angle=st.floats(min_value=0.0, max_value=2 * np.pi),
    reach=st.floats(min_value=0.0, max_value=1.5), radius=st.sampled_from([0.005, 0.03, 0.1]))


@pytest.mark.parametrize("name", ["robot", "spiral"])
@settings(max_examples=60, deadline=None)
@_around_a_prediction
def test_the_local_search_near_a_prediction_gives_projects_theta(name, s, offset, m, angle, reach, radius):
    """LocalSearch(center, theta_min, radius): for a point within the radius of the center, the
    same theta as project() (the same grid cell: first smallest squared distance, bitwise);
    beyond it, no answer (reach > 1). The spiral's branches are 0.05 apart: a radius of 0.03
    or 0.1 keeps the other branch's points in."""
    path, idx, _, proj = CASES[name]
    center = near_point(path, idx, s, offset)
    theta_min = None if m is None else path.theta_start + m * path.length_parameter
    search = proj.local_search(center, theta_min, radius)
    assert 1 <= search.size <= proj.grid
    p = center + reach * radius * np.array([np.cos(angle), np.sin(angle)])
    theta = _local_theta(proj, search, p)
    if reach > 1.0 + 1e-9:
        assert theta is None
    elif reach < 1.0 - 1e-9:
        assert theta is not None
        assert theta == proj.project(p, theta_min)  # measured: equal, every example


_LOCAL_CALLS: dict[str, object] = {}


@pytest.mark.parametrize("name", ["robot", "spiral"])
@settings(max_examples=60, deadline=None)
@_around_a_prediction
def test_the_local_function_is_the_local_search_in_one_call(name, s, offset, m, angle, reach, radius):
    """Projector.local_function, filled by LocalSearch.fill (what a compiled controller calls
    at the feedback): inside the radius project()'s theta (bitwise, uncompiled), outside
    ``inside`` = 0; a search of more grid points than the function takes is not filled."""
    from mpfc.ocp.codegen import InPlaceCall

    path, idx, _, proj = CASES[name]
    call = _LOCAL_CALLS.get(name)
    if call is None:
        call = _LOCAL_CALLS[name] = InPlaceCall(proj.local_function(400))
    assert isinstance(call, InPlaceCall)
    center = near_point(path, idx, s, offset)
    theta_min = None if m is None else path.theta_start + m * path.length_parameter
    search = proj.local_search(center, theta_min, radius)
    if not search.fill(call.args):
        assert search.size > 400
        return
    p = center + reach * radius * np.array([np.cos(angle), np.sin(angle)])
    call.args[0][:] = p
    call.call()
    theta, inside = float(call.res[0][0]), bool(call.res[1][0])
    if reach > 1.0 + 1e-9:
        assert not inside
    elif reach < 1.0 - 1e-9:
        assert inside
        assert theta == proj.project(p, theta_min)  # measured: equal, every example


def test_a_local_search_larger_than_the_local_function_is_not_filled():
    from mpfc.ocp.codegen import InPlaceCall

    proj = CASES["robot"][3]
    call = InPlaceCall(proj.local_function(16))
    before = [a.copy() for a in call.args]
    search = proj.local_search(proj._points[1000] + 0.01, None, 0.06)  # ~80 grid points
    assert search.size > 16 and not search.fill(call.args)
    assert all(np.array_equal(a, b) for a, b in zip(call.args, before, strict=True))  # nothing written
    with pytest.raises(mpfc.ConfigurationError, match="size"):
        proj.local_function(0)


def test_the_local_search_keeps_few_grid_points_on_the_robot_path():
    """What makes it fast: at the controller's radius (2 % of the path's extent, 6 cm) about
    80 of the robot path's 2001 grid points can win (measured 78 at the grid's middle)."""
    proj = CASES["robot"][3]
    search = proj.local_search(proj._points[1000] + 0.01, None, 0.06)
    assert 20 <= search.size <= 200
    np.testing.assert_array_equal(search.points, proj._points[search.index])
    with pytest.raises(mpfc.ConfigurationError, match="center: expected 2 finite numbers"):
        proj.local_search([0.0, np.nan], None, 0.06)
    with pytest.raises(mpfc.ConfigurationError, match="radius"):
        proj.local_search([0.0, 0.0], None, 0.0)
