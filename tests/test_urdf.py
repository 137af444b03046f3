"""Arms from their URDF (mpfc.models.urdf) against pinocchio, an independent implementation of the same
rigid-body algorithms: forward kinematics, Jacobians and inverse dynamics on random configurations,
the joint limits read from the URDF, and the errors for bad files, frames and joints."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from mpfc.errors import ConfigurationError
from mpfc.models.urdf import GRAVITY, chain_of, from_urdf, resolve_urdf, robot_chain

PANDA = dict(urdf="erd:panda", base="panda_link0", tool="panda_hand_tcp")
UR5 = dict(urdf="erd:ur5", base="base_link", tool="tool0")
OFFSET = [0.01, -0.02, 0.1, 0.3, -0.2, 0.5]


def _pinocchio(spec: dict, joints: list[str]) -> pin.Model:
    """pinocchio's model of the whole URDF with every joint but ``joints`` locked at zero (its own reduction)."""
    full = pin.buildModelFromUrdf(str(resolve_urdf(spec["urdf"])))
    lock = [full.getJointId(n) for n in full.names[1:] if n not in joints]
    red = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    red.gravity.linear = np.array([0.0, 0.0, -GRAVITY])  # adam's gravity
    return red


def _offset_se3(offset: list[float]) -> pin.SE3:
    r, p, y = offset[3:]
    return pin.SE3(pin.rpy.rpyToMatrix(r, p, y), np.array(offset[:3]))


@pytest.mark.parametrize("spec", [PANDA, UR5], ids=["panda", "ur5"])
def test_kinematics_and_jacobian_equal_pinocchio(spec):
    model = from_urdf(**spec, tool_offset=OFFSET, acceleration_limits=5.0, orientation="rotation")
    chain = chain_of(model)
    pm = _pinocchio(spec, list(chain.joints))
    assert pm.nq == chain.dof == model.nu
    data = pm.createData()
    fb, ft = pm.getFrameId(spec["base"]), pm.getFrameId(spec["tool"])
    n = chain.dof
    x = ca.SX.sym("x", model.nx)
    y = model.h(x)
    jac = ca.Function("J", [x], [ca.jacobian(y, x)[:, :n]])
    rng = np.random.default_rng(1)
    lo, hi = np.maximum(model.x_lb[:n], -math.pi), np.minimum(model.x_ub[:n], math.pi)
    for _ in range(20):
        q = rng.uniform(lo, hi)
        xv = np.r_[q, np.zeros(n)]
        pin.forwardKinematics(pm, data, q)
        pin.updateFramePlacements(pm, data)
        pose = data.oMf[fb].inverse() * data.oMf[ft] * _offset_se3(OFFSET)
        out = np.asarray(model.h(xv)).ravel()
        np.testing.assert_allclose(out[:3], pose.translation, atol=1e-9, rtol=0)
        np.testing.assert_allclose(out[3:12].reshape(3, 3, order="F"), pose.rotation, atol=1e-9, rtol=0)
        # the Jacobian of the tool point (in the world frame; the base frame's rotation applied)
        jw = pin.computeFrameJacobian(pm, data, q, ft, pin.LOCAL_WORLD_ALIGNED)
        rb = data.oMf[fb].rotation
        p_tool = (data.oMf[ft] * _offset_se3(OFFSET)).translation
        lin = jw[:3] + pin.skew(data.oMf[ft].translation - p_tool) @ jw[3:]  # shift to the offset point
        jm = np.asarray(jac(xv))
        np.testing.assert_allclose(jm[:3], rb.T @ lin, atol=1e-9, rtol=0)
        # the rotation's derivative dR/dq_i = [w_i]x R: the angular Jacobian
        rot = pose.rotation
        for i in range(n):
            dr = jm[3:12, i].reshape(3, 3, order="F")
            np.testing.assert_allclose(dr, pin.skew(rb.T @ jw[3:, i]) @ rot, atol=1e-9, rtol=0)


@pytest.mark.parametrize("spec", [PANDA, UR5], ids=["panda", "ur5"])
def test_inverse_and_forward_dynamics_equal_pinocchio(spec):
    model = from_urdf(**spec, kind="dynamic")
    chain = chain_of(model)
    pm = _pinocchio(spec, list(chain.joints))
    data = pm.createData()
    n = chain.dof
    q, dq, ddq = ca.SX.sym("q", n), ca.SX.sym("dq", n), ca.SX.sym("ddq", n)
    rnea = ca.Function("rnea", [q, dq, ddq], [chain.inverse_dynamics(q, dq, ddq)])
    rng = np.random.default_rng(2)
    for _ in range(20):
        qv, vv, av = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)
        tau = pin.rnea(pm, data, qv, vv, av)
        np.testing.assert_allclose(np.asarray(rnea(qv, vv, av)).ravel(), tau, atol=1e-9, rtol=0)
        # the dynamic model's forward dynamics against pinocchio's articulated-body algorithm
        xdot = model.rhs(np.r_[qv, vv], tau)
        np.testing.assert_allclose(xdot[:n], vv, atol=0, rtol=0)
        np.testing.assert_allclose(xdot[n:], pin.aba(pm, data, qv, vv, tau), atol=1e-9, rtol=0)


def test_limits_read_from_the_urdf():
    model = from_urdf(**PANDA, acceleration_limits=[15, 7.5, 10, 12.5, 15, 20, 20])
    pm = _pinocchio(PANDA, model.params["joints"])
    np.testing.assert_array_equal(model.x_lb[:7], pm.lowerPositionLimit)
    np.testing.assert_array_equal(model.x_ub[:7], pm.upperPositionLimit)
    np.testing.assert_array_equal(model.x_ub[7:], pm.velocityLimit)
    np.testing.assert_array_equal(model.u_ub, [15, 7.5, 10, 12.5, 15, 20, 20])
    assert model.x_lb[3] == -3.0718 and model.x_ub[3] == -0.0698  # panda_joint4 in panda.urdf
    dyn = from_urdf(**PANDA, kind="dynamic")
    np.testing.assert_array_equal(dyn.u_ub, pm.effortLimit)
    np.testing.assert_array_equal(dyn.u_ub, [87, 87, 87, 87, 12, 12, 12])
    margin = from_urdf(**PANDA, acceleration_limits=10.0, limit_margin=0.1)
    np.testing.assert_allclose(margin.x_lb[:7], pm.lowerPositionLimit + 0.1)
    np.testing.assert_allclose(margin.x_ub[:7], pm.upperPositionLimit - 0.1)
    chain = chain_of(model)
    assert chain.joints == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert set(chain.locked) == {"panda_finger_joint1", "panda_finger_joint2"}  # the gripper (one mimic) locked


def test_posture_rows_and_joint_subset():
    posture = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]
    model = from_urdf(**PANDA, acceleration_limits=10.0, posture=posture)
    assert model.ny == 3 + 7
    q = np.array([0.1, 0.2, 0.3, -1.0, 0.5, 1.0, 0.0])
    np.testing.assert_allclose(model.output_of(np.r_[q, np.zeros(7)])[3:], q - posture)
    sub = from_urdf(**PANDA, acceleration_limits=10.0, joints=["panda_joint2", "panda_joint4"])
    assert sub.nu == 2 and chain_of(sub).joints == ("panda_joint2", "panda_joint4")


def test_errors_name_the_file_frame_or_joint(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/>")
    with pytest.raises(ConfigurationError, match=r"urdf: .*bad.urdf' is not valid XML"):
        robot_chain(bad, base="a", tool="a")
    other = tmp_path / "other.urdf"
    other.write_text("<sdf/>")
    with pytest.raises(ConfigurationError, match=r"urdf: expected a <robot> element .* got <sdf>"):
        robot_chain(other, base="a", tool="a")
    with pytest.raises(ConfigurationError, match=r"urdf: cannot read .*missing.urdf"):
        robot_chain(tmp_path / "missing.urdf", base="a", tool="a")
    with pytest.raises(ConfigurationError, match=r"urdf: unknown example-robot-data robot 'pandaa' \(known: .*panda"):
        from_urdf("erd:pandaa", base="a", tool="b", acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"tool: unknown link 'flange' in .*panda.urdf"):
        from_urdf("erd:panda", base="panda_link0", tool="flange", acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"base: unknown link 'world'"):
        from_urdf("erd:panda", base="world", tool="panda_hand", acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"tool: 'panda_link2' is not connected below base 'panda_hand'"):
        from_urdf("erd:panda", base="panda_hand", tool="panda_link2", acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"joints: unknown joint 'elbow'"):
        from_urdf(**PANDA, joints=["elbow"], acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"joints: 'panda_finger_joint1' is not a movable, non-mimic joint on the chain"):
        from_urdf(**PANDA, joints=["panda_finger_joint1"], acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"acceleration_limits: required by the kinematic kind"):
        from_urdf(**PANDA)
    with pytest.raises(ConfigurationError, match=r"acceleration_limits: expected one number or 7 \(one per joint\), got 3"):
        from_urdf(**PANDA, acceleration_limits=[1, 2, 3])
    with pytest.raises(ConfigurationError, match=r"acceleration_limits: not used by the dynamic kind"):
        from_urdf(**PANDA, kind="dynamic", acceleration_limits=1.0)
    with pytest.raises(ConfigurationError, match=r"kind: expected one of 'kinematic', 'dynamic', got 'torque'"):
        from_urdf(**PANDA, kind="torque")
    with pytest.raises(ConfigurationError, match=r"orientation: expected None or one of 'rotation', got 'euler'"):
        from_urdf(**PANDA, acceleration_limits=1.0, orientation="euler")
    with pytest.raises(ConfigurationError, match=r"limit_margin: 2 leaves no range of joint 'panda_joint2'"):
        from_urdf(**PANDA, acceleration_limits=1.0, limit_margin=2.0)
    with pytest.raises(ConfigurationError, match=r"tool_offset: expected 3 \(xyz\) or 6"):
        from_urdf(**PANDA, acceleration_limits=1.0, tool_offset=[0.0, 0.1])
