"""Errors in the path frame, corridors, speed limits, progress and the contouring model.

The closed-loop checks recompute what they assert from the plant's states against a dense
sampling of the path (a k-d tree of 200,000 points, the sign from the local chord), never from
mpfc's own record; the plant is re-integrated between the sampling instants (5 points per
interval) with the applied inputs.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path as FilePath

import casadi as ca
import numpy as np
import pytest
from scipy.spatial import cKDTree

import mpfc
from mpfc import deploy
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.paths.corridor import Corridor, SpeedLimit
from mpfc.paths.frame import frame_errors, frame_expressions
from mpfc.solvers import BACKENDS, RtiSettings, SqpSettings

EXAMPLES = FilePath(__file__).resolve().parent.parent / "examples"


# -- helpers: an independent reference ------------------------------------------------------------------
class DenseReference:
    """Signed distance of planar points and the path's curvature, from a dense sampling of the path."""

    def __init__(self, path: mpfc.Path, count: int = 200_001) -> None:
        self.theta = path.samples(count)
        self.points = path(self.theta)[:, :2]
        self.tree = cKDTree(self.points)
        d1 = np.gradient(self.points, self.theta, axis=0)  # finite differences, not mpfc's curvature
        d2 = np.gradient(d1, self.theta, axis=0)
        self.curvature = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3

    def nearest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance, positive left of travel; theta of the nearest sample)."""
        d, k = self.tree.query(p)
        k = np.clip(k, 1, self.points.shape[0] - 2)
        chord = self.points[k + 1] - self.points[k - 1]
        rel = p - self.points[k]
        side = np.sign(chord[:, 0] * rel[:, 1] - chord[:, 1] * rel[:, 0])
        return side * d, self.theta[k]


def plant_between_samples(result: mpfc.SimulationResult, model: mpfc.Model, points: int = 5) -> np.ndarray:
    """States at ``points`` instants per interval (both ends included), re-integrated with the applied inputs."""
    plant = mpfc.Plant(model, result.dt / points)
    out = []
    for k in range(result.steps):
        x = result.x[k]
        out.append(x)
        for j in range(points):
            x = plant.advance(x, result.u[k], result.t[k] + j * result.dt / points)
            out.append(x)
    return np.asarray(out)


# -- frame errors ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def circle() -> mpfc.Path:
    return mpfc.Path(lambda th: ca.vertcat(2 * ca.cos(th / 2), 2 * ca.sin(th / 2)), 0.0, 6.0, name="circle")


def test_frame_errors_split_the_error_along_tangent_and_normal(circle):
    rng = np.random.default_rng(3)
    th = rng.uniform(0.0, 6.0, 50)
    lag, lat = rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.5, 0.5, 50)
    t = np.column_stack([-np.sin(th / 2), np.cos(th / 2)])  # unit tangent, counter-clockwise travel
    n = np.column_stack([-t[:, 1], t[:, 0]])  # left normal: towards the centre
    p = circle(th) + lag[:, None] * t + lat[:, None] * n
    e_lat, e_lag = frame_errors(circle, p, th)
    np.testing.assert_allclose(e_lat, lat, atol=1e-12)
    np.testing.assert_allclose(e_lag, lag, atol=1e-12)
    # inside the circle (towards its centre) is left of the counter-clockwise direction of travel
    assert frame_errors(circle, [[0.0, 1.5]], [np.pi])[0][0] == pytest.approx(0.5)


def test_at_the_projection_the_lag_vanishes_and_the_lateral_is_the_distance(circle):
    proj = mpfc.Projector(circle)
    rng = np.random.default_rng(5)
    pts = circle(rng.uniform(0.5, 5.5, 20)) * rng.uniform(0.8, 1.2, (20, 1))
    th = np.array([proj.project(p) for p in pts])
    e_lat, e_lag = frame_errors(circle, pts, th)
    np.testing.assert_allclose(e_lag, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(e_lat), [proj.distance(p) for p in pts], atol=1e-9)


def test_symbolic_and_numeric_frame_errors_agree(circle):
    p, th = ca.SX.sym("p", 2), ca.SX.sym("theta")
    fn = ca.Function("e", [p, th], list(frame_expressions(circle, p, th)))
    lat, lag = fn([0.3, 1.9], 1.2)
    e_lat, e_lag = frame_errors(circle, [0.3, 1.9], 1.2)
    assert (float(lat), float(lag)) == pytest.approx((e_lat[0], e_lag[0]), abs=1e-12)


def test_results_record_the_frame_errors(tmp_path, unicycle_model, line_path):
    prob = mpfc.PathFollowingProblem(model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55,
                                     v_max=0.5), Q=[100, 100, 1, 1], R=[0.1, 0.1, 1], horizon=8, dt=0.1)
    r = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.2, 0.0], duration=0.5, options=mpfc.SimulationOptions(settle_time=0.0))
    assert r.lateral_error.shape == r.lag_error.shape == (r.steps,)
    # the line runs along x1: the lateral error is x2 (left of travel is +x2) at the projection
    np.testing.assert_allclose(r.lateral_error, r.x[:, 1], atol=1e-9)
    np.testing.assert_allclose(r.lag_error, 0.0, atol=1e-9)
    r.save(tmp_path / "r.npz")
    back = mpfc.SimulationResult.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.lateral_error, r.lateral_error)
    r.to_csv(tmp_path / "r.csv")
    head, first = (tmp_path / "r.csv").read_text().splitlines()[:2]
    col = head.split(",").index("lateral_error")
    assert float(first.split(",")[col]) == pytest.approx(0.2)


# -- malformed input ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"left": ([0.0, 1.0, 1.0], [0.1, 0.1, 0.1]), "right": 0.1}, "corridor.left.theta"),
        ({"left": 0.1, "right": ([0.0, 1.0], [0.1])}, "corridor.right.values"),
        ({"left": 0.1, "right": ([0.0], [0.1])}, "corridor.right.theta"),
        ({"left": "wide", "right": 0.1}, "corridor.left"),
        ({"left": 0.1, "right": lambda th: [th, th]}, "corridor.right"),
    ],
)
def test_malformed_corridors_are_rejected_naming_the_key(kwargs, key):
    with pytest.raises(mpfc.ConfigurationError, match=rf"^{key}"):
        Corridor(**kwargs)


def test_an_empty_corridor_and_a_speed_limit_without_a_limit_are_rejected(unicycle_model, line_path):
    kw = dict(model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
              Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1)
    with pytest.raises(mpfc.ConfigurationError, match=r"^corridor: .*non-empty.*theta = 0"):
        mpfc.PathFollowingProblem(**kw, corridor=Corridor(left=-0.2, right=0.1))
    with pytest.raises(mpfc.ConfigurationError, match="^speed_limit: expected at least one"):
        SpeedLimit()
    with pytest.raises(mpfc.ConfigurationError, match="^speed_limit.lateral_acceleration: expected a positive"):
        SpeedLimit(lateral_acceleration=-1.0)
    with pytest.raises(mpfc.ConfigurationError, match="^speed_limit.maximum: expected positive values"):
        SpeedLimit(maximum=([0.0, 1.0], [1.0, 0.0]))
    with pytest.raises(mpfc.ConfigurationError, match="^error_model: expected one of"):
        mpfc.PathFollowingProblem(**kw, error_model="mpcc")
    with pytest.raises(mpfc.ConfigurationError, match="^lag_weight: only with error_model"):
        mpfc.PathFollowingProblem(**kw, lag_weight=10.0)
    with pytest.raises(mpfc.ConfigurationError, match="^speed_weight: expected a positive weight"):
        mpfc.PathFollowingProblem(**kw, speed_reference=0.3)


def test_corridor_files_are_checked(tmp_path, line_path):
    f = tmp_path / "w.csv"
    f.write_text("theta,left\n0,0.1\n5,0.1\n")
    with pytest.raises(mpfc.ConfigurationError, match="^corridor.file: .*no column 'right'"):
        Corridor.from_csv(f)
    f.write_text("theta,left,right\n0,0.1,0.1\n5,oops,0.1\n")
    with pytest.raises(mpfc.ConfigurationError, match="^corridor.file: line 3 .* not a row of numbers"):
        Corridor.from_csv(f)
    f.write_text("x,y,left,right\n0,0.05,0.1,0.2\n2.5,0.0,0.3,0.2\n5,0,0.1,0.4\n")
    planar = mpfc.Path(lambda th: ca.vertcat(th, 0), 0.0, 5.0)
    c = Corridor.from_csv(f, planar)  # the points projected onto the path: theta 0, 2.5, 5
    assert c.widths(np.array([1.25, 2.5]))[0] == pytest.approx([0.2, 0.3])


BASE = (EXAMPLES / "race_track.toml").read_text()


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (("left = 0.35", "left = [0.3, 0.4]"), "corridor.left: an array of values needs corridor.theta"),
        (("left = 0.35", "width = 0.35"), "corridor.width: unknown key"),
        (("left = 0.35", "left = 0.35\ntheta = [1.0, 0.0]"), "corridor.theta: expected at least 2 strictly"),
        (("left = 0.35", 'left = "0.3 + q"'), "corridor.left"),
        (("left = 0.35", "left = 0.35\nsoft = -1.0"), "corridor.soft: expected a positive"),
        (("left = 0.35", 'left = 0.35\nsoft = "hard"'), "corridor.soft"),
        (("lateral_acceleration = 4.0", "lateral_acceleration = -4.0"), "speed_limit.lateral_acceleration"),
        (("lateral_acceleration = 4.0", "maximum = [1.0, 2.0]\ntheta = [0.0]"), "speed_limit.theta"),
        (("lateral_acceleration = 4.0", "feed = 4.0"), "speed_limit.feed: unknown key"),
        (("progress_weight = 20.0", 'error_model = "mpcc"'), "path_following.error_model"),
    ],
)
def test_malformed_corridor_and_speed_tables_in_files_name_the_key(edit, key):
    text = BASE.replace(*edit)
    assert text != BASE
    with pytest.raises(mpfc.ConfigurationError, match="^" + key.replace(".", r"\.").replace("[", r"\[")):
        config.loads(text, base_dir=EXAMPLES)


# -- every back-end takes a corridor (as general path constraints) -------------------------------------
def _sine_problem(unicycle_model, corridor):
    path = mpfc.Path(lambda th: ca.vertcat(th, 0.3 * ca.sin(th), ca.atan2(0.3 * ca.cos(th), 1)), 0.0, 4.0)
    prob = mpfc.PathFollowingProblem(
        model=unicycle_model, path=path, timing=mpfc.TimingLaw(lambda th, v: 0.01 * (4 - th) + 1.0 - v, 0.0, 1.0),
        Q=[0.3, 0.3, 0.1, 1], R=[0.1, 0.1, 0.1], horizon=8, dt=0.1, projection_indices=(0, 1), v_ref=1.0,
        corridor=corridor,
    )
    return prob


def _first_plan_lateral(prob, backend):
    step = mpfc.Controller(prob, options=mpfc.SolverOptions(backend=backend)).step([0.0, 0.04, 0.0])
    lat, _ = frame_errors(prob.path, step.x_pred[1:, :2], step.theta_pred[1:], (0, 1))
    return step, np.abs(lat).max()


def test_without_a_corridor_the_plan_leaves_it(unicycle_model):
    _, lat = _first_plan_lateral(_sine_problem(unicycle_model, None), "ipopt")
    assert lat > 0.06  # the weak Q lets the plan drift off by 0.077 (measured)


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_keeps_the_prediction_in_the_corridor(backend, unicycle_model):
    step, lat = _first_plan_lateral(_sine_problem(unicycle_model, Corridor(left=0.045, right=0.045)), backend)
    assert step.status.ok
    assert lat <= 0.045 + 1e-4  # IPOPT: 0.044999


def test_every_backend_takes_the_progress_reward(unicycle_model, line_path):
    prob = mpfc.PathFollowingProblem(model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55,
                                     v_max=0.5), Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1, progress_weight=1.0)
    # the Gauss-Newton back-ends take its gradient and no curvature (tests/test_progress.py), the others its Hessian
    for opts in ({"backend": "riccati"}, {"backend": "sqp"}, {"backend": "rti"}, {"backend": "ipopt"}, {"backend": "fatrop"},
                 {"backend": "rti", "rti": RtiSettings(qp_solver="riccati")}, {"backend": "sqp", "sqp": SqpSettings(hessian="exact")}):
        assert mpfc.Controller(prob, options=mpfc.SolverOptions(**opts)).step([0.0, 0.1, 0.0]).status.ok, opts
    # a user stage cost is still named as such
    user = dataclasses.replace(prob, progress_weight=0.0, stage_cost=lambda x, u, th, v: ca.sumsqr(x) + ca.sumsqr(u))
    with pytest.raises(mpfc.ConfigurationError, match=r"this problem has a user stage_cost: use"):
        mpfc.Controller(user, options=mpfc.SolverOptions(backend="sqp"))


# -- soft corridors (mpfc.problem.soft) ------------------------------------------------------------------------
SOFT_WEIGHT = 100.0


def test_a_soft_corridor_is_rejected_with_a_bad_weight_and_by_the_backends_without_slacks(unicycle_model):
    with pytest.raises(mpfc.ConfigurationError, match="^corridor.soft: expected a positive"):
        Corridor(left=0.1, right=0.1, soft=0.0)
    prob = _sine_problem(unicycle_model, Corridor(left=0.045, right=0.045, soft=SOFT_WEIGHT))
    for backend in ("fatrop", "sqp"):
        with pytest.raises(mpfc.ConfigurationError,
                           match=rf"^backend: '{backend}' cannot take soft constraints \(the groups \['corridor'\] of "
                                 r"problem.corridor.soft\); expected one of \['ipopt', 'riccati', 'rti'\]"):
            mpfc.Controller(prob, options=mpfc.SolverOptions(backend=backend))
    # the active-set RTI (a CasADi QP plugin) has no slacks either: rti takes them on the Riccati QP
    with pytest.raises(mpfc.ConfigurationError, match=r"^rti.qp_solver: soft constraints \(the groups \['corridor'\]\) "
                                                      r"need the Riccati QP"):
        mpfc.Controller(prob, options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="hpipm")))


def test_a_soft_corridor_inside_is_the_hard_one(unicycle_model):
    hard = _sine_problem(unicycle_model, Corridor(left=0.045, right=0.045))
    soft = _sine_problem(unicycle_model, Corridor(left=0.045, right=0.045, soft=SOFT_WEIGHT))
    sh, lat_h = _first_plan_lateral(hard, "ipopt")
    ss, lat_s = _first_plan_lateral(soft, "ipopt")
    assert sh.status.ok and ss.status.ok
    assert sh.slack == {} and set(ss.slack) == {"corridor"}
    # the exact penalty: the corridor binds (0.045) and the slack is 0 (measured 1e-9; inputs 1e-7 apart)
    assert lat_h == pytest.approx(0.045, abs=1e-4) and lat_s == pytest.approx(0.045, abs=1e-4)
    assert ss.slack["corridor"] <= 1e-6
    np.testing.assert_allclose(ss.u, sh.u, atol=1e-4)


@pytest.fixture(scope="module")
def soft_race():
    """The race file with its corridor soft, from the file: ``[corridor] soft = 100``."""
    text = BASE.replace("right = 0.35", f"right = 0.35\nsoft = {SOFT_WEIGHT}")
    assert text != BASE
    return config.loads(text, base_dir=EXAMPLES)


_HARD_FIRST_STEPS: dict[float, str] = {}


def _hard_first_step(soft_race, progress_weight: float) -> str:
    """IPOPT's status at the soft-corridor start with the corridor made hard, per progress weight."""
    if progress_weight not in _HARD_FIRST_STEPS:
        prob = dataclasses.replace(soft_race.path_following, progress_weight=progress_weight,
                                   corridor=Corridor(left=0.35, right=0.35))
        _HARD_FIRST_STEPS[progress_weight] = mpfc.Controller(
            prob, options=mpfc.SolverOptions(backend="ipopt")).step([6.0, 0.6, 0.0, 0.0]).status.name
    return _HARD_FIRST_STEPS[progress_weight]


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["ipopt", "riccati", "rti"])
def test_a_start_outside_a_soft_corridor_is_solved_and_the_slack_vanishes_inside(soft_race, backend):
    """On ipopt, and on riccati and rti with their slacks inside the Riccati interior point (their
    step 0 their own Gauss-Newton SQP, as the exported package's: deploy.python_twin). Their
    Gauss-Newton Hessian needs a least-squares cost: for them the race runs without its progress
    reward (the corridor and the rest of the file as they are)."""
    prob = soft_race.path_following
    if backend != "ipopt":
        prob = dataclasses.replace(prob, progress_weight=0.0)
    assert prob.corridor.soft == SOFT_WEIGHT
    x0 = [6.0, 0.6, 0.0, 0.0]  # 0.6 m left of the centre line: 0.25 m outside the 0.35 m track
    # a hard corridor cannot be entered within the first interval (riccati and rti share the problem)
    assert _hard_first_step(soft_race, prob.progress_weight) == "INFEASIBLE"
    options = mpfc.SolverOptions(backend=backend)
    ctl = mpfc.Controller(prob, options=options) if backend == "ipopt" else deploy.python_twin(prob, options)
    r = mpfc.simulate(ctl, x0, duration=2.0, options=mpfc.SimulationOptions(settle_time=0.0))
    assert r.slack_names == ("corridor",)
    assert r.status_counts["success"] == r.steps
    slack = r.slack[:, 0]
    lat, _ = DenseReference(prob.path).nearest(plant_between_samples(r, prob.model)[:, :2])
    lat_at = lat[::6][: r.steps]  # the plant at the sampling instants (5 points in between)
    # the first plan is as far out as the car after half an interval: measured slack 0.246 m
    assert 0.15 <= slack[0] <= 0.25 + 1e-3
    inside = np.flatnonzero(np.abs(lat_at) <= 0.35)
    assert inside.size and inside[0] <= 6  # the plant is back inside at t_3 = 0.45 s (measured)
    k_in = inside[0]
    # once inside, every plan stays inside (slack measured 0 from t_2 on) ...
    assert slack[k_in:].max() <= 1e-5
    # ... and so does the plant, checked from its states (measured max 0.21 m after t_3)
    assert np.abs(lat[6 * k_in:]).max() <= 0.35 + 2e-3


# -- the race example on the plant ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def race():
    return config.load(EXAMPLES / "race_track.toml")


@pytest.fixture(scope="module")
def reference(race):
    return DenseReference(race.path)


@pytest.fixture(scope="module")
def race_run(race, tmp_path_factory):
    """The race example as a user runs it: ``mpfc run examples/race_track.toml``."""
    out = tmp_path_factory.mktemp("race")
    assert main(["run", str(EXAMPLES / "race_track.toml"), "--out", str(out), "--quiet"]) == 0
    return out


def _csv(file: FilePath) -> dict[str, np.ndarray]:
    with open(file) as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[j]) if r[j] else np.nan for r in rows[1:]]) for j, name in enumerate(rows[0])
            if name != "status"}


def _from_csv(race, cols) -> mpfc.SimulationResult:
    """The states and inputs of a run's CSV as a result, for the independent checks."""
    m = race.model
    x = np.column_stack([cols[n] for n in m.state_names])
    u = np.column_stack([cols[n] for n in m.input_names])
    k = x.shape[0]
    return mpfc.SimulationResult(
        kind="path_following", t=cols["t"], x=x, u=u, theta=cols["theta"], v=cols["v"], path_error=cols["path_error"],
        solve_time=np.zeros(k), feedback_time=np.zeros(k), iterations=np.zeros(k, dtype=int), cost=np.zeros(k),
        status=("success",) * k, fallback=np.zeros(k, dtype=bool), x_final=x[-1], end_error=np.zeros(k + 1),
        state_names=m.state_names, input_names=m.input_names, dt=race.path_following.dt, settle_time=0.0,
        end_tolerance=race.end_tolerance, u_lb=m.u_lb, u_ub=m.u_ub, x_lb=m.x_lb, x_ub=m.x_ub, loop_time=0.0,
    )


@pytest.mark.slow
def test_the_race_car_laps_inside_its_corridor_and_under_its_speed_limit(race, race_run, reference):
    summary = json.loads((race_run / "summary.json").read_text())["path_following"]
    assert summary["success"] and summary["time_to_end"] is not None  # one lap (measured 14.25 s)
    r = _from_csv(race, _csv(race_run / "path_following.csv"))
    states = plant_between_samples(r, race.model)
    lat, _ = reference.nearest(states[:, :2])
    # the corridor is 0.35 m each side; measured |e_lat| <= 0.10 (the start offset)
    assert np.abs(lat).max() <= 0.35 + 2e-3
    # the car's speed on each interval against the path's curvature at every point it passes
    # (5 per interval): speed^2 kappa <= a_lat = 4, measured at most 1.012 * a_lat (the OCP
    # holds it at the prediction's theta, which differs slightly from the plant's projection)
    _, th = reference.nearest(states[:, :2])
    kappa = np.interp(th, reference.theta, reference.curvature)
    speed = np.repeat(r.u[:, 0], 6)
    assert np.all(speed**2 * kappa <= 4.0 * 1.05)
    assert speed.max() > 5.0  # not slow everywhere: 6 m/s on the straights (measured)
    assert (race_run / "corridor.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_the_progress_reward_laps_faster_than_the_default_cost(race, race_run):
    with_reward = json.loads((race_run / "summary.json").read_text())["path_following"]["time_to_end"]
    prob = dataclasses.replace(race.path_following, progress_weight=0.0)
    default = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), race.x0, duration=race.duration, options=mpfc.SimulationOptions(settle_time=0.0, end_tolerance=race.end_tolerance))
    assert default.success and default.time_to_end is not None
    # measured 14.25 s with the reward against 14.85 s without: a factor 0.960 (the paper's
    # theta term already pulls hard, and the corners'
    # speed limit binds for both)
    assert with_reward <= 0.985 * default.time_to_end


@pytest.mark.slow
def test_a_hard_corridor_is_never_left_on_the_plant(race, reference):
    narrow = Corridor(left=0.12, right=0.12)

    def first_corners(corridor):
        prob = dataclasses.replace(race.path_following, corridor=corridor, speed_limit=None)
        return mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), race.x0, duration=3.5, options=mpfc.SimulationOptions(settle_time=0.0))

    free, held = first_corners(None), first_corners(narrow)
    lat_free, _ = reference.nearest(plant_between_samples(free, race.model)[:, :2])
    lat_held, _ = reference.nearest(plant_between_samples(held, race.model)[:, :2])
    assert held.success
    # the progress reward takes the first corner 0.27 m wide without a corridor (measured 0.268)
    assert np.abs(lat_free).max() > 0.2
    # with it, the car stays inside at every sampling instant and in between (measured 0.120)
    assert np.abs(lat_held).max() <= 0.12 + 2e-3


# -- the AGV and the X-Y table on the plant ------------------------------------------------------------
def _run_file(stem: str) -> tuple[config.ProblemFile, mpfc.SimulationResult]:
    pf = config.load(EXAMPLES / f"{stem}.toml")
    r = mpfc.simulate(mpfc.Controller(pf.path_following, options=mpfc.SolverOptions(backend="ipopt")), pf.x0, duration=pf.duration, options=mpfc.SimulationOptions(settle_time=0.0, end_tolerance=pf.end_tolerance))
    return pf, r


@pytest.mark.slow
def test_the_agv_keeps_to_its_aisle_and_slows_down_in_the_zone():
    pf, r = _run_file("agv_aisle")
    ref = DenseReference(pf.path)
    states = plant_between_samples(r, pf.model)
    lat, th = ref.nearest(states[:, :2])
    speed = np.repeat(r.u[:, 0], 6)
    assert r.success and r.time_to_end is not None  # measured 14.8 s
    assert np.abs(lat).max() <= 0.15 + 2e-3  # the aisle: 0.15 m each side (measured 0.05, the start offset)
    zone = (th >= 5.0) & (th <= 8.0)
    assert zone.sum() > 30  # it spends a while there (measured 7.5 s)
    assert speed[zone].max() <= 0.4 * 1.02  # measured 0.400
    assert speed[~zone].max() > 1.4  # and drives at full speed elsewhere (measured 1.5)


@pytest.mark.slow
def test_the_table_holds_its_feed_rate_and_slows_for_the_corners():
    pf, r = _run_file("xy_table_feed")
    ref = DenseReference(pf.path)
    states = plant_between_samples(r, pf.model)
    _, th = ref.nearest(states[:, [0, 3]])
    feed = np.hypot(states[:, 1], states[:, 4])  # the tool speed from the plant's own velocities
    kappa = np.interp(th, ref.theta, ref.curvature)
    assert r.time_to_end is not None  # measured 15.9 s
    assert r.path_error_max <= 5e-4  # cm (measured 1.7e-4)
    assert feed.max() <= 0.6 * 1.02  # measured 0.600
    # through the corners (kappa = 20 / cm): measured at most 1.022 * a_lat (see the race test)
    assert np.all(feed**2 * kappa <= 0.5 * 1.05)
    assert feed.max() > 0.55  # at the feed rate on the straight edges


# -- the speed reference s_ref(theta) on the plant -----------------------------------------------------
def _speed_profile_run(unicycle_model, speed_weight):
    """A sine path at s_ref(theta) = 1 + 0.5 sin(0.8 theta) m/s; the plant's path speed against it."""
    path = mpfc.Path(lambda th: ca.vertcat(th, 0.3 * ca.sin(th), ca.atan2(0.3 * ca.cos(th), 1)), 0.0, 10.0)
    prob = mpfc.PathFollowingProblem(
        model=unicycle_model, path=path, timing=mpfc.TimingLaw(lambda th, v: 0.01 * (10 - th) + v, 0.0, 3.0),
        Q=[10, 10, 1, 0.01], R=[0.1, 0.1, 0.001], horizon=10, dt=0.1, projection_indices=(0, 1),
        speed_reference=(lambda th: 1.0 + 0.5 * ca.sin(0.8 * th)) if speed_weight else None, speed_weight=speed_weight,
    )
    r = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.0, 0.29], duration=8.0, options=mpfc.SimulationOptions(settle_time=0.0))
    assert r.status_counts["success"] == r.steps
    # independently: the plant's states 5 times per interval, projected on a dense sampling of
    # the path; the speed along it is the arc length gained over each interval / dt, against the
    # profile's mean over the interval's points
    ref = DenseReference(path)
    _, th = ref.nearest(plant_between_samples(r, prob.model)[:, :2])
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(ref.points, axis=0), axis=1))]
    s = np.interp(th, ref.theta, arc).reshape(r.steps, 6)
    th = th.reshape(r.steps, 6)
    speed = (s[:, -1] - s[:, 0]) / r.dt
    target = (1.0 + 0.5 * np.sin(0.8 * th)).mean(axis=1)
    window = (r.t >= 1.0) & (th[:, -1] <= path.theta_end - 1.5)  # after the start, before the end's braking
    assert window.sum() >= 50
    return np.abs(speed - target)[window], speed[window]


@pytest.mark.slow
def test_the_closed_loop_follows_the_speed_reference(unicycle_model):
    err, speed = _speed_profile_run(unicycle_model, speed_weight=10.0)
    # the profile spans 0.5..1.5 m/s; the plant keeps to it within 0.028 m/s (measured; median 0.008)
    assert err.max() <= 0.06
    assert speed.max() - speed.min() >= 0.8  # it does speed up and slow down (measured 0.5 -> 1.5)
    # without the reference the same problem drives at its own pace (measured max deviation
    # 0.31 m/s: the profile is what makes it follow)
    err_free, _ = _speed_profile_run(unicycle_model, speed_weight=0.0)
    assert err_free.max() >= 0.15


# -- the two error models --------------------------------------------------------------------------------
@pytest.mark.slow
def test_contouring_and_projection_agree_on_a_smooth_path():
    pf = config.load(EXAMPLES / "robot.toml")
    x0 = pf.path(pf.path.theta_start)  # on the path: no transient (from the file's 0.3 m offset they differ,
    errors, theta = {}, {}               # 0.105 m against 0.00025 m: see the README's side-by-side table)
    for model in ("projection", "contouring"):
        prob = dataclasses.replace(pf.path_following, error_model=model)
        r = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), x0, duration=3.0, stop_at_end=False, options=mpfc.SimulationOptions(settle_time=0.0))
        assert r.success
        errors[model], theta[model] = r.path_error_max, r.theta[-1]
    # measured: both 2.2e-7 m, 3e-12 to 2e-10 apart (round-off); theta after 3 s 2.9e-4 apart
    assert max(errors.values()) <= 6e-7
    assert abs(errors["contouring"] - errors["projection"]) <= 1e-9
    assert abs(theta["contouring"] - theta["projection"]) <= 1e-3


@pytest.mark.slow
def test_contouring_and_projection_agree_on_a_point_mass_that_lags():
    """Where the lag matters: the robot's heading row ties theta to the position by itself (the
    test above passes without the lag row); the point mass on the designed arc (output = position,
    weak Q = 10) starts at rest on the path and falls behind the fast timing law."""
    pf = config.load(EXAMPLES / "designed_arc.toml")
    errors = {}
    for model in ("projection", "contouring"):
        prob = dataclasses.replace(pf.path_following, error_model=model)
        r = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.0, 0.0, 0.0], duration=4.0, stop_at_end=False, options=mpfc.SimulationOptions(settle_time=0.0))
        assert r.status_counts["success"] == r.steps
        errors[model] = r.path_error_max
    # measured 0.085 m (projection) and 0.112 m (contouring); without the lag row contouring's is 1.32 m
    assert max(errors.values()) <= 0.2
    assert errors["contouring"] <= 1.5 * errors["projection"]
