"""The Panda example (examples/panda_board.toml) in closed loop against MuJoCo: path error, speed along the
path, orientation error and joint limits on the plant; the MuJoCo plant loads the same robot."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import casadi as ca
import mujoco
import numpy as np
import pytest

import mpfc
from mpfc.analysis.animate import animate
from mpfc.cli import main
from mpfc.control.controller import Controller
from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.models.urdf import GRAVITY, chain_of, from_urdf
from mpfc.paths.task import rotation_error
from mpfc.scenario import Scenario
from mpfc.sim.mujoco_plant import MujocoPlant, PlantMismatch
from mpfc.sim.simulate import simulate

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_mujoco_plant_is_the_same_robot_with_the_stated_mismatch():
    model = from_urdf("erd:panda", base="panda_link0", tool="panda_hand_tcp", acceleration_limits=10.0)
    chain = chain_of(model)
    plain = MujocoPlant(model, 0.01).mujoco_model
    heavy = MujocoPlant(model, 0.01, mismatch=PlantMismatch(payload=0.5, damping=0.5, friction=0.2)).mujoco_model
    assert plain.nq == heavy.nq == 7  # the gripper's two finger joints locked
    rng = np.random.default_rng(3)
    # inside the joint limits (outside them MuJoCo's inverse dynamics adds the limits' constraint forces)
    q = rng.uniform(chain.limits.lower + 0.1, chain.limits.upper - 0.1)
    v, a = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    plain.opt.gravity[:] = [0.0, 0.0, -GRAVITY]  # adam's gravity, for this comparison (the plant keeps 9.81)
    d = mujoco.MjData(plain)
    d.qpos[:], d.qvel[:], d.qacc[:] = q, v, a
    mujoco.mj_inverse(plain, d)
    qs, vs, as_ = ca.SX.sym("q", 7), ca.SX.sym("v", 7), ca.SX.sym("a", 7)
    nominal = np.asarray(ca.Function("t", [qs, vs, as_], [chain.inverse_dynamics(qs, vs, as_)])(q, v, a)).ravel()
    # the same robot: MuJoCo's inverse dynamics of the cleaned URDF are adam's
    np.testing.assert_allclose(d.qfrc_inverse, nominal, atol=1e-9, rtol=0)
    assert heavy.body_mass.sum() == pytest.approx(plain.body_mass.sum() + 0.5)
    np.testing.assert_allclose(heavy.dof_damping, 0.5)
    np.testing.assert_allclose(heavy.dof_frictionloss, 0.2)
    with pytest.raises(ConfigurationError, match=r"timestep: expected a divisor of dt = 0.01, got 0.003"):
        MujocoPlant(model, 0.01, timestep=0.003)
    with pytest.raises(ConfigurationError, match=r"model: expected a kinematic mpfc.models.from_urdf model"):
        MujocoPlant(from_urdf("erd:panda", base="panda_link0", tool="panda_hand_tcp", kind="dynamic"), 0.01)


@pytest.mark.slow
def test_panda_follows_the_board_against_mujoco():
    pf = config.load(EXAMPLES / "panda_board.toml")
    result = Scenario(pf).run()
    assert result.verdict.passed, result.verdict
    y = np.array([pf.model.output_of(x) for x in result.x])
    settled = result.t >= pf.settle_time
    # measured: path error mean 0.26 mm, max 0.61 mm (MuJoCo, 0.5 kg payload, friction); the target: 1 mm
    assert result.path_error_mean <= 0.75e-3
    assert result.path_error_max <= 1.0e-3
    # measured: 0.134 m/s mean tool speed along the path, the end reached at 4.51 s
    speed = np.linalg.norm(np.diff(y[:, :3], axis=0), axis=1).sum() / result.t[-1]
    assert speed >= 0.1
    # measured: orientation error median 0.29 deg, max 0.70 deg after the settle time; the target: never above 1 deg
    angle = np.degrees(rotation_error(y[settled, 3:12], pf.path(result.theta[settled])[:, 3:12]))
    assert np.median(angle) <= 0.6 and angle.max() <= 1.0
    # joint limits never violated on the plant: positions within the URDF's limits, velocities too
    lim = chain_of(pf.model).limits
    q, dq = result.x[:, :7], result.x[:, 7:]
    assert (q > lim.lower).all() and (q < lim.upper).all()
    assert (np.abs(dq) < lim.velocity).all()
    assert not result.violations


@pytest.mark.slow
def test_ur5_seam_runs_from_the_command_line(tmp_path):
    out = tmp_path / "ur5"
    assert main(["run", str(EXAMPLES / "ur5_seam.toml"), "--out", str(out), "--quiet"]) == 0
    pf = json.loads((out / "summary.json").read_text())["path_following"]
    # measured: path error max 0.30 mm, the seam's end (0.357 m) reached at 2.7 s
    assert pf["passed"] and pf["violations"] == 0
    assert pf["path_error_max"] <= 0.75e-3
    assert pf["time_to_end"] <= 4.0


@pytest.mark.slow
def test_animation_draws_the_arm_in_3d(tmp_path):
    pf = config.load(EXAMPLES / "panda_board.toml")
    problem = dataclasses.replace(pf.path_following, horizon=4)
    run = simulate(Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), pf.x0, duration=0.05, stop_at_end=False)
    info = animate(run, tmp_path / "panda.gif", stride=2, dpi=40)
    assert info.frames == 3 and (tmp_path / "panda.gif").read_bytes()[:6] == b"GIF89a"
    chain = chain_of(pf.model)
    assert chain.link_frames()[0] == "panda_link0" and chain.link_frames()[-1] == "panda_hand_tcp"


@pytest.mark.slow
def test_check_reports_the_arm_conditions(capsys):
    assert main(["check", str(EXAMPLES / "ur5_seam.toml"), "--samples", "50"]) == 0
    out = capsys.readouterr().out
    assert "(iii)              pass" in out  # the OCP is feasible at the file's start
    assert "3^7 = 2187 faces per sample" in out  # (ii) not attempted: 6 joints and v


@pytest.mark.slow
def test_posture_term_holds_the_redundant_joint_and_the_margin_holds():
    pf = config.load(EXAMPLES / "panda_board.toml")
    posture = np.array(pf.model.params["posture"])
    q_file = np.asarray(pf.path_following.Q, dtype=float)
    drift, error = {}, {}
    for label, weight in (("posture", q_file[12]), ("none", 0.0)):
        q = q_file.copy()
        q[12:19] = weight
        problem = dataclasses.replace(pf.path_following, Q=q)
        run = simulate(Controller(problem, options=pf.solver), pf.x0, duration=2.0, stop_at_end=False)
        drift[label] = float(np.linalg.norm(run.x[-1, :7] - posture))
        error[label] = float(run.path_error[run.t >= pf.settle_time].max())
        # the joints keep limit_margin (0.05 rad) from the URDF's limits: the model's bounds are the shrunk ones
        assert (run.x[:, :7] >= pf.model.x_lb[:7]).all() and (run.x[:, :7] <= pf.model.x_ub[:7]).all()
        np.testing.assert_allclose(pf.model.x_lb[:7], chain_of(pf.model).limits.lower + 0.05)
    # measured: at 2 s the joints are 0.994 rad from the posture with the term, 1.822 rad without (0.877 at
    # the start): the seventh joint's null space drifts without it, at the same path error (max 1.9e-5 m)
    assert drift["posture"] <= 0.75 * drift["none"]
    assert error["posture"] <= 5e-5


@pytest.mark.slow
def test_bench_runs_a_problem_file_on_its_plant(tmp_path):
    out = tmp_path / "bench.json"
    argv = ["bench", "--problem", str(EXAMPLES / "ur5_seam.toml"), "--out", str(out), "--horizons", "10",
            "--rounds", "1", "--backends", "rti", "--interpreted", "--quiet"]
    assert main(argv) == 0
    rows = {r["backend"]: r for r in json.loads(out.read_text())}
    assert set(rows) == {"ipopt", "rti", "rti-sens"} and all(r["horizon"] == 10 for r in rows.values())
    # the file's loop on its MuJoCo plant: rti's path error as in test_ur5_seam_runs_from_the_command_line
    assert rows["rti"]["path_error_max"] <= 0.75e-3
    assert rows["rti"]["time_to_end"] is not None and rows["rti"]["input_violation_max"] <= 1e-6
