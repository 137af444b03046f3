"""Every example under examples/ runs from its problem file and meets its closed-loop thresholds.

Each TOML file is run once through the command line (``mpfc run FILE --out DIR``); the
thresholds are checked on the files it writes (summary.json, the CSVs). The measured values
(path error max after the settle time, path following / tracking) at the time of writing:

    robot         0.00025 / 0.117      (benchmarks/robot_paper.md: about 0.004 / 0.15)
    car_parking   0.034   / 0.76       (tracking never reaches the bay)
    xy_table      0.00079 / 0.035      (cm; tracking rounds the corners)
    two_link_arm  0.0014  / 0.016      (m, end-effector; tracking cuts the corner)
"""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.models.paper_robot import ROBOT_X0, robot_problem, robot_tracking_problem

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TOML_FILES = ("robot", "car_parking", "xy_table", "two_link_arm", "custom_model", "designed_arc",
              "race_track", "agv_aisle", "xy_table_feed",  # corridor and speed examples: tests/test_corridor.py
              "unicycle_output", "bicycle_output",  # the approach's connecting curve: tests/test_connect_approach.py
              "robot_estimation",  # tests/test_estimation.py
              "panda_board", "ur5_seam",  # the arms from their URDF against MuJoCo: tests/test_arm_loop.py
              "race_cars")  # the LMS race car: tests/test_racing.py


class Run:
    """The files one ``mpfc run`` wrote."""

    def __init__(self, out: Path, stem: str) -> None:
        self.out = out
        self.problem = config.load(EXAMPLES / f"{stem}.toml")
        self.summary = json.loads((out / "summary.json").read_text())
        self.pf = self.summary["path_following"]
        self.tr = self.summary["tracking"]
        self.csv = {k: _read_csv(out / f"{k}.csv") for k in ("path_following", "tracking")}


def _read_csv(file: Path) -> dict[str, np.ndarray]:
    with open(file) as fh:
        rows = list(csv.reader(fh))
    cols = {}
    for j, name in enumerate(rows[0]):
        values = [r[j] for r in rows[1:]]
        cols[name] = np.array(values) if name == "status" else np.array([float(v) if v else np.nan for v in values])
    return cols


def _run(tmp_path_factory, stem: str) -> Run:
    out = tmp_path_factory.mktemp(stem)
    assert main(["run", str(EXAMPLES / f"{stem}.toml"), "--out", str(out), "--quiet"]) == 0
    return Run(out, stem)


@pytest.fixture(scope="module")
def robot(tmp_path_factory) -> Run:
    return _run(tmp_path_factory, "robot")


@pytest.fixture(scope="module")
def car(tmp_path_factory) -> Run:
    return _run(tmp_path_factory, "car_parking")


@pytest.fixture(scope="module")
def table(tmp_path_factory) -> Run:
    return _run(tmp_path_factory, "xy_table")


@pytest.fixture(scope="module")
def arm(tmp_path_factory) -> Run:
    return _run(tmp_path_factory, "two_link_arm")


def _common(run: Run, *, pf_max: float, tr_min: float, ratio: float) -> None:
    pf, tr = run.pf, run.tr
    assert pf["path_error_max"] <= pf_max, pf["path_error_max"]
    assert tr["path_error_max"] >= tr_min, tr["path_error_max"]
    assert tr["path_error_max"] >= ratio * pf["path_error_max"]
    for s in (pf, tr):
        assert s["input_violation_max"] <= 1e-6
        assert s["state_violation_max"] <= 1e-6
        assert s["theta_monotone"]
        assert s["success"]
    theta = run.csv["path_following"]["theta"]
    assert np.all(np.diff(theta) >= 0)
    # path following reaches the end of the path within the simulated time
    assert pf["time_to_end"] is not None and pf["time_to_end"] <= run.problem.duration
    assert theta[-1] >= run.problem.path.theta_end - run.problem.end_tolerance
    assert (run.out / run.problem.plot.file).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_example_file_is_tested():
    assert {f.stem for f in EXAMPLES.glob("*.toml")} == set(TOML_FILES)


# -- the robot: exactly benchmarks/robot_paper.md ------------------------------------------------
@pytest.mark.slow
def test_robot_file_is_the_benchmark(robot):
    p = robot.problem
    ref = robot_problem()
    th = ref.path.samples(301)
    np.testing.assert_allclose(p.path(th), ref.path(th), atol=1e-14)
    np.testing.assert_allclose(p.timing(th, 0.3 + 0 * th), ref.timing(th, 0.3 + 0 * th), atol=1e-15)
    for a, b in ((p.path_following, ref), (p.tracking, robot_tracking_problem())):
        np.testing.assert_array_equal(a.Qm, b.Qm)
        np.testing.assert_array_equal(a.Rm, b.Rm)
        assert (a.horizon, a.dt, a.substeps, a.projection_indices) == (b.horizon, b.dt, b.substeps, b.projection_indices)
        np.testing.assert_array_equal(a.model.u_lb, b.model.u_lb)
        np.testing.assert_array_equal(a.model.u_ub, b.model.u_ub)
    assert p.tracking.schedule.speed == 0.5
    np.testing.assert_array_equal(p.x0, ROBOT_X0)
    assert (p.duration, p.settle_time, p.stop_at_end) == (15.0, 2.0, False)


@pytest.mark.slow
def test_robot_closed_loop(robot):
    assert robot.pf["steps"] == robot.tr["steps"] == 150
    _common(robot, pf_max=0.01, tr_min=0.05, ratio=10.0)
    assert (robot.out / "figure1.png").exists()


# -- the car: a sharp turn into a parking bay ------------------------------------------------------
@pytest.mark.slow
def test_car_closed_loop(car):
    _common(car, pf_max=0.05, tr_min=0.3, ratio=10.0)
    assert car.tr["time_to_end"] is None  # tracking at constant speed runs wide and misses the bay


@pytest.mark.slow
def test_car_takes_the_sharp_turn_slowly(car):
    pf = car.csv["path_following"]
    assert list(pf)[:7] == ["t", "px", "py", "psi", "delta", "speed", "steer_rate"]
    path = car.problem.path
    kappa = path.curvature(pf["theta"])
    turn = kappa > 0.5 * path.curvature(path.samples(2001)).max()
    lane = pf["px"] < 5.0
    assert pf["speed"][lane].max() >= 2.9  # full speed down the lane
    assert pf["speed"][turn].min() <= 1.0  # slow in the turn
    assert np.abs(pf["delta"]).max() <= 0.8 + 1e-6 and np.abs(pf["steer_rate"]).max() <= 0.3 + 1e-9


# -- the X-Y table: contour error at sharp corners -------------------------------------------------
@pytest.mark.slow
def test_table_closed_loop(table):
    _common(table, pf_max=2e-3, tr_min=0.02, ratio=10.0)
    assert table.tr["time_to_end"] is not None
    # tracking is not faster: the contour error is not bought with speed
    assert table.tr["time_to_end"] >= table.pf["time_to_end"] - 0.2


@pytest.mark.slow
def test_table_slows_down_in_the_corners(table):
    pf = table.csv["path_following"]
    path = table.problem.path
    th = path.samples(4001)
    pts = path(th)
    corners = [th[np.argmin(np.linalg.norm(pts - c, axis=1))] for c in ([2.5, 0.0], [2.5, 1.5], [1.0, 1.5])]
    speed = np.diff(pf["theta"]) / table.problem.path_following.dt
    mid = pf["theta"][:-1]
    top = speed.max()
    assert top >= 0.9  # close to v_max = 1 on the straight edges
    for c in corners:
        near = np.abs(mid - c) <= 0.1
        assert near.any() and speed[near].min() <= 0.5 * top


# -- the arm: an output-space path for the end effector --------------------------------------------
@pytest.mark.slow
def test_arm_closed_loop(arm):
    _common(arm, pf_max=3e-3, tr_min=0.01, ratio=5.0)


@pytest.mark.slow
def test_arm_path_error_is_measured_in_output_space(arm):
    pf = arm.csv["path_following"]
    q1, q2 = pf["q1"], pf["q2"]
    ee = np.c_[np.cos(q1) + 0.8 * np.cos(q1 + q2), np.sin(q1) + 0.8 * np.sin(q1 + q2)]
    path = arm.problem.path
    dense = path(path.samples(20001))
    dist = np.min(np.linalg.norm(ee[:, None, :] - dense[None, :, :], axis=2), axis=1)
    np.testing.assert_allclose(pf["path_error"], dist, atol=2e-4)
    lo, hi = arm.problem.model.x_lb, arm.problem.model.x_ub
    x = np.c_[q1, q2, pf["dq1"], pf["dq2"]]
    assert np.all(x >= lo - 1e-6) and np.all(x <= hi + 1e-6)


# -- the expression model from the Python example script -------------------------------------------
@pytest.mark.slow
def test_python_example_runs_the_expression_model(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("run_problem_file", EXAMPLES / "run_problem_file.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(EXAMPLES / "custom_model.toml"), str(tmp_path)]) == 0
    assert "path_following" in capsys.readouterr().out
    run = Run(tmp_path, "custom_model")
    assert run.pf["path_error_max"] <= 6e-4 and run.pf["time_to_end"] is not None  # measured 2.4e-4 m
    pf = run.csv["path_following"]
    assert list(pf)[:6] == ["t", "x", "y", "psi", "speed", "yaw_rate"]
    # the general constraints |yaw_rate| <= pi/4 + 0.5 speed hold for the applied inputs
    assert np.all(np.abs(pf["yaw_rate"]) <= np.pi / 4 + 0.5 * pf["speed"] + 1e-6)


@pytest.mark.slow
def test_comparison_figure_in_output_space():
    """plot_comparison(output=model.h) draws h(x) (the end effector), not the joint angles."""
    import mpfc
    from mpfc.analysis.plot import plot_comparison

    p = config.load(EXAMPLES / "two_link_arm.toml")
    runs = [mpfc.simulate(mpfc.Controller(q, options=mpfc.SolverOptions(backend="ipopt")), p.x0, duration=0.3) for q in (p.path_following, p.tracking)]
    fig = plot_comparison(*runs, p.path, output=p.model.h, output_names=("x_ee", "y_ee"), heading_index=None)
    labels = [a.get_label() for a in fig.axes]
    assert labels == ["plane", "input:ddq1", "input:ddq2", "input:v", "tracking:x_ee", "tracking:y_ee",
                      "path_following:x_ee", "path_following:y_ee"]
    plane = fig.axes[0]
    traj = [ln for ln in plane.get_lines() if ln.get_gid() == "trajectory"]
    ee = np.asarray(p.model.h.map(runs[1].steps)(runs[1].x.T)).T
    np.testing.assert_allclose(traj[1].get_xdata(), ee[:, 0])
    np.testing.assert_allclose(traj[1].get_ydata(), ee[:, 1])
    assert plane.get_xlabel() == "x_ee"
    with pytest.raises(mpfc.ConfigurationError, match="output_names"):
        plot_comparison(*runs, p.path, output=p.model.h, output_names=("a",), heading_index=None)
    with pytest.raises(mpfc.ConfigurationError, match="output: expected the model's output function"):
        plot_comparison(*runs, p.path, output=lambda x: x, heading_index=None)
