"""A robot arm simulated by MuJoCo as the plant of a closed loop, under a joint-level computed-torque controller.

The MPFC of an arm made by :func:`mpfc.models.from_urdf` (kinematic kind) commands joint
accelerations. On a real arm, and here, a joint-level controller turns them into torques every
``timestep`` (1 kHz by default), from the **nominal** model (adam's mass matrix and bias forces
of the URDF, not MuJoCo's model of the plant):

    tau = M_nom(q) (ddq_cmd + kp (q_ref - q) + kd (dq_ref - dq)) + h_nom(q, dq)

where ``(q_ref, dq_ref)`` is the interval's plan: the state at the interval's start moved by the
commanded constant acceleration. The plant is MuJoCo's model of the same URDF (its cleaned text,
:attr:`mpfc.models.urdf.RobotChain.xml`: meshes removed, locked joints fixed), contact-free, with
a stated mismatch (:class:`PlantMismatch`): a payload at the tool point and joint friction
(viscous and Coulomb) the nominal model does not know; and MuJoCo's gravity (9.81 m/s^2)
against the nominal model's 9.80665. What the controller sees is MuJoCo's joint state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.models.urdf import chain_of, offset_transform
from mpfc.problem.model import Model
from mpfc.sim.simulate import Plant

__all__ = ["PlantMismatch", "MujocoPlant"]


@dataclass(frozen=True)
class PlantMismatch:
    """How the MuJoCo plant differs from the nominal URDF model.

    Attributes
    ----------
    payload
        Mass (kg) held at the tool point (a point mass with a small inertia), unknown to the controller.
    damping
        Viscous friction of every joint (N m s/rad or N s/m).
    friction
        Coulomb friction of every joint (N m or N; MuJoCo's ``frictionloss``).
    """

    payload: float = 0.0
    damping: float = 0.0
    friction: float = 0.0

    def __post_init__(self) -> None:
        for k in ("payload", "damping", "friction"):
            object.__setattr__(self, k, val.scalar(k, getattr(self, k), nonnegative=True))


class MujocoPlant(Plant):
    """MuJoCo's simulation of a :func:`~mpfc.models.from_urdf` arm, driven by computed torque from the nominal model.

    Parameters
    ----------
    model
        The controller's model: a kinematic-kind :func:`~mpfc.models.from_urdf` model (states
        ``q, dq``, inputs ``ddq``).
    dt
        The control interval (s); a multiple of ``timestep``.
    mismatch
        The plant's payload and friction (:class:`PlantMismatch`).
    timestep
        MuJoCo's step and the joint-level controller's period (s).
    kp, kd
        Gains (1/s^2, 1/s) of the joint-level loop around the interval's plan.

    Attributes
    ----------
    mujoco_model
        The ``mujoco.MjModel`` of the plant (its joints those of the controller's model).
    """

    def __init__(self, model: Model, dt: float, *, mismatch: PlantMismatch | None = None, timestep: float = 1e-3,
                 kp: float = 2500.0, kd: float = 100.0) -> None:
        import mujoco

        if not isinstance(model, Model) or model.params.get("kind") != "kinematic":
            raise ConfigurationError(f"model: expected a kinematic mpfc.models.from_urdf model, got "
                                     f"{getattr(model, 'name', type(model).__name__)!r}")
        self.model = model
        self.dt = val.scalar("dt", dt, positive=True)
        self.timestep = val.scalar("timestep", timestep, positive=True)
        ratio = self.dt / self.timestep
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ConfigurationError(f"timestep: expected a divisor of dt = {self.dt:g}, got {self.timestep:g}")
        self.substeps = int(round(ratio))
        self.mismatch = mismatch if mismatch is not None else PlantMismatch()
        if not isinstance(self.mismatch, PlantMismatch):
            raise ConfigurationError(f"mismatch: expected an mpfc.sim.mujoco_plant.PlantMismatch, got {mismatch!r}")
        self.kp = val.scalar("kp", kp, nonnegative=True)
        self.kd = val.scalar("kd", kd, nonnegative=True)
        self.cvodes_intervals = 0
        chain = chain_of(model)
        self.mujoco_model = _mujoco_model(chain, model, self.mismatch, self.timestep)
        self._data = mujoco.MjData(self.mujoco_model)
        self._mj_step = mujoco.mj_step
        n = chain.dof
        q, dq, a = ca.SX.sym("q", n), ca.SX.sym("dq", n), ca.SX.sym("a", n)
        self._torque = ca.Function("computed_torque", [q, dq, a], [chain.inverse_dynamics(q, dq, a)])
        self.n = n

    def advance(self, x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        """The joint state after one interval of MuJoCo steps from ``x`` under the commanded accelerations ``u``."""
        n, d, h = self.n, self._data, self.timestep
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        q0, dq0 = x[:n], x[n:]
        d.qpos[:] = q0
        d.qvel[:] = dq0
        d.time = t
        for k in range(self.substeps):
            tau_k = k * h
            q_ref = q0 + dq0 * tau_k + 0.5 * u * tau_k**2
            dq_ref = dq0 + u * tau_k
            a = u + self.kp * (q_ref - d.qpos) + self.kd * (dq_ref - d.qvel)
            d.qfrc_applied[:] = np.asarray(self._torque(d.qpos, d.qvel, a)).ravel()
            self._mj_step(self.mujoco_model, d)
        return np.r_[d.qpos, d.qvel]


def _mujoco_model(chain: Any, model: Model, mismatch: PlantMismatch, timestep: float) -> Any:
    """MuJoCo's model of the chain's cleaned URDF with the payload and friction of ``mismatch``."""
    import mujoco

    spec = mujoco.MjSpec.from_string(chain.xml)
    spec.compiler.fusestatic = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    joints = {j.name: j for j in spec.joints}
    if sorted(joints) != sorted(chain.joints):
        raise ConfigurationError(f"model: MuJoCo loaded the joints {sorted(joints)}, expected {sorted(chain.joints)}")
    for j in joints.values():
        j.damping = [mismatch.damping, 0.0, 0.0]  # MuJoCo 4: the linear coefficient first
        j.frictionloss = mismatch.friction
    if mismatch.payload > 0:
        tool = next(b for b in spec.bodies if b.name == chain.tool)
        offset = offset_transform(model.params.get("tool_offset"))
        body = tool.add_body()
        body.name = "payload"
        body.pos = offset[:3, 3]
        body.mass = mismatch.payload
        body.inertia = [1e-4 * mismatch.payload] * 3
        body.explicitinertial = True
    mj = spec.compile()
    order = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(mj.njnt)]
    if tuple(order) != tuple(chain.joints) or mj.nq != chain.dof:
        raise ConfigurationError(f"model: MuJoCo's joints {order} are not the model's {list(chain.joints)} in order")
    return mj

