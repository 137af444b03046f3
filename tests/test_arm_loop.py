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
    # measured: path error mean 0.28 mm, max 0.55 mm (MuJoCo, 0.5 kg payload, friction)
    assert result.path_error_mean <= 0.7e-3
    assert result.path_error_max <= 1.4e-3
    # measured: 0.136 m/s mean tool speed along the path, the end reached at 4.44 s
    speed = np.linalg.norm(np.diff(y[:, :3], axis=0), axis=1).sum() / result.t[-1]
    assert speed >= 0.1
    # measured: orientation error median 0.44 deg, max 1.30 deg
    angle = np.degrees(rotation_error(y[settled, 3:12], pf.path(result.theta[settled])[:, 3:12]))
    assert np.median(angle) <= 1.1 and angle.max() <= 3.5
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
    run = simulate(Controller(problem), pf.x0, duration=0.05, stop_at_end=False)
    info = animate(run, tmp_path / "panda.gif", stride=2, dpi=40)
    assert info.frames == 3 and (tmp_path / "panda.gif").read_bytes()[:6] == b"GIF89a"
    chain = chain_of(pf.model)
    assert chain.link_frames()[0] == "panda_link0" and chain.link_frames()[-1] == "panda_hand_tcp"
