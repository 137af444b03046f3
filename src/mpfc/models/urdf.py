"""Robot arms from their URDF: the chain from a base link to a tool frame as an :class:`mpfc.Model`.

The kinematics and dynamics are adam's (``adam.casadi``: CasADi expressions of the forward
kinematics, the mass matrix and the bias forces of a URDF), on a fixed base: adam models a
floating base, whose 6 rows and columns of the mass matrix and bias force are sliced off here.
This module reads the URDF itself only for what adam does not give: the chain and its joints,
their limits (position, velocity, effort; a URDF has no acceleration limit) and the joints to
lock (mimic joints, grippers, every movable joint off the chain). It hands adam a cleaned copy
of the URDF (:attr:`RobotChain.xml`): locked joints made fixed at zero, meshes and the
simulator-specific elements removed, so the same text loads in MuJoCo too (which does not
resolve ``package://`` mesh paths).

Two model kinds:

- ``"kinematic"``: states ``(q, dq)``, inputs ``ddq`` (the arm under a joint-level inner loop
  that realises the accelerations, the set-up of path-following MPC on industrial arms);
- ``"dynamic"``: states ``(q, dq)``, inputs the joint torques ``tau``,
  ``ddq = M(q)^-1 (tau - h(q, dq))``, bounded by the URDF's effort limits.

The output is the tool's position in the base frame, optionally followed by the nine entries of
its rotation matrix (``orientation="rotation"``, column by column: the tool's x, y and z axes)
and by the posture rows ``q - posture`` (a redundant arm's null-space term). The squared
distance of two rotations in these entries is ``|R - R_d|^2 = 8 |e|^2``, ``e`` the vector part
of the quaternion of ``R_d^T R``: weighting the nine entries equally penalises the quaternion
error, smooth everywhere (no singularity on any path, unlike Euler angles).

Robots shipped by ``example-robot-data`` are named ``erd:NAME``: ``NAME`` is the stem of the
URDF file (``erd:panda``, ``erd:ur5``, ``erd:ur10``, ``erd:ur3``, ``erd:kinova``, ...), or a
path inside its ``robots`` folder (``erd:panda_description/urdf/panda.urdf``).
"""

from __future__ import annotations

import contextlib
import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.problem.model import Model

__all__ = ["from_urdf", "inverse_kinematics", "offset_transform", "tool_pose", "robot_chain", "chain_of", "resolve_urdf", "RobotChain", "JointLimits", "KINDS", "ORIENTATIONS"]

#: The model kinds of :func:`from_urdf`.
KINDS = ("kinematic", "dynamic")
#: The orientation outputs of :func:`from_urdf` (``None``: the position only).
ORIENTATIONS = ("rotation",)
#: adam's gravity (m/s^2), the one of the nominal model (pinocchio's default is 9.81).
GRAVITY = 9.80665

_MOVABLE = ("revolute", "continuous", "prismatic")
_STEM_ALIASES = {"ur3": "ur3_robot", "ur5": "ur5_robot", "ur10": "ur10_robot"}
_DROPPED = ("transmission", "gazebo", "mujoco")


@dataclass(frozen=True)
class JointLimits:
    """The limits of a chain's joints as the URDF gives them (one entry per joint).

    ``lower``/``upper`` (rad or m; infinite for a continuous joint), ``velocity`` (rad/s or m/s)
    and ``effort`` (N m or N; infinite where the URDF gives none).
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True, eq=False)
class RobotChain:
    """The chain of a URDF from ``base`` to ``tool`` and adam's computations on it.

    Attributes
    ----------
    source
        The URDF as given (a file name or ``erd:NAME``).
    file
        The URDF file read.
    base, tool
        The base link and the tool frame (a link of the URDF).
    joints
        The chain's movable joints that are the model's joints, base to tool.
    locked
        The other movable joints of the URDF, locked at zero (mimic joints, grippers, joints
        off the chain).
    limits
        The joints' :class:`JointLimits`.
    xml
        The cleaned URDF text: locked joints fixed, meshes removed (what adam and MuJoCo load).
    """

    source: str
    file: FilePath
    base: str
    tool: str
    joints: tuple[str, ...]
    locked: tuple[str, ...]
    limits: JointLimits
    xml: str

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.joints)

    @functools.cached_property
    def kindyn(self) -> Any:
        """adam's ``KinDynComputations`` of :attr:`xml` (joints in the order of :attr:`joints`)."""
        from adam.casadi import KinDynComputations

        with _quiet_urdf_parser():
            return KinDynComputations(self.xml, list(self.joints),
                                      gravity=np.array([0.0, 0.0, -GRAVITY, 0.0, 0.0, 0.0]))

    def transform(self, frame: str, q: Any) -> ca.SX:
        """The 4x4 pose of the link ``frame`` in the base frame at the joint positions ``q`` (SX)."""
        if frame not in self._links:
            raise ConfigurationError(f"frame: unknown link {frame!r} in {self.file} (links: {', '.join(self._links)})")
        kd = self.kindyn
        eye = ca.SX.eye(4)
        h = kd.forward_kinematics(frame, eye, q)
        if self.base == self._root:
            return h
        hb = kd.forward_kinematics(self.base, eye, q)
        rb = hb[:3, :3]
        out = ca.SX.eye(4)
        out[:3, :3] = rb.T @ h[:3, :3]
        out[:3, 3] = rb.T @ (h[:3, 3] - hb[:3, 3])
        return out

    def mass_matrix(self, q: Any) -> ca.SX:
        """M(q), the joints' block of adam's mass matrix (the base fixed)."""
        return self.kindyn.mass_matrix(ca.SX.eye(4), q)[6:, 6:]

    def bias_forces(self, q: Any, dq: Any) -> ca.SX:
        """h(q, dq): the joints' Coriolis, centrifugal and gravity torques (the base fixed)."""
        return self.kindyn.bias_force(ca.SX.eye(4), q, ca.SX.zeros(6), dq)[6:]

    def inverse_dynamics(self, q: Any, dq: Any, ddq: Any) -> ca.SX:
        """tau = M(q) ddq + h(q, dq) (SX)."""
        return self.mass_matrix(q) @ ddq + self.bias_forces(q, dq)

    @functools.cached_property
    def _tree(self) -> ET.Element:
        return ET.fromstring(self.xml)

    @functools.cached_property
    def _links(self) -> tuple[str, ...]:
        return tuple(str(e.get("name")) for e in self._tree.findall("link"))

    @functools.cached_property
    def _root(self) -> str:
        children = {str(j.find("child").get("link")) for j in self._tree.findall("joint")}  # type: ignore[union-attr]
        return next(n for n in self._links if n not in children)

    def link_frames(self) -> tuple[str, ...]:
        """The links from the base to the tool along the chain (for drawing the arm)."""
        parent = _parents(self._tree)
        chain = [self.tool]
        while chain[-1] != self.base:
            chain.append(parent[chain[-1]][1])
        return tuple(reversed(chain))


@contextlib.contextmanager
def _quiet_urdf_parser() -> Iterator[None]:
    """urdf_parser_py (adam's reader) writes every attribute it does not know to stderr: silenced."""
    try:
        from urdf_parser_py.xml_reflection import core
    except ImportError:  # pragma: no cover - adam without urdf_parser_py
        yield
        return
    old = core.on_error
    core.on_error = lambda message: None
    try:
        yield
    finally:
        core.on_error = old


def _erd_root() -> FilePath:
    import importlib.metadata as md

    try:
        dist = md.distribution("example-robot-data")
    except md.PackageNotFoundError as exc:
        raise ConfigurationError("urdf: 'erd:' names need the example-robot-data package "
                                 "(pip install 'mpfc[robots]')") from exc
    return FilePath(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))


def resolve_urdf(urdf: str | FilePath) -> FilePath:
    """The URDF file of ``urdf``: a file name, or ``erd:NAME`` of example-robot-data (see the module)."""
    if isinstance(urdf, FilePath):
        return urdf
    if not isinstance(urdf, str) or not urdf:
        raise ConfigurationError(f"urdf: expected a file name or 'erd:NAME', got {urdf!r}")
    if not urdf.startswith("erd:"):
        return FilePath(urdf)
    name = urdf[4:]
    root = _erd_root()
    if "/" in name:
        return root / name
    stem = _STEM_ALIASES.get(name, name)
    found = sorted(root.glob(f"*/*/{stem}.urdf"))
    if not found:
        names = sorted({p.stem for p in root.glob("*/*/*.urdf")})
        raise ConfigurationError(f"urdf: unknown example-robot-data robot {name!r} (known: {', '.join(names)})")
    return found[0]


def _read(urdf: str | FilePath) -> tuple[FilePath, ET.Element]:
    file = resolve_urdf(urdf)
    try:
        text = file.read_text()
    except OSError as exc:
        raise ConfigurationError(f"urdf: cannot read {str(file)!r} ({exc.strerror or exc})") from exc
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ConfigurationError(f"urdf: {str(file)!r} is not valid XML ({exc})") from exc
    if root.tag != "robot":
        raise ConfigurationError(f"urdf: expected a <robot> element at the top of {str(file)!r}, got <{root.tag}>")
    return file, root


def _parents(root: ET.Element) -> dict[str, tuple[ET.Element, str]]:
    """child link -> (its joint, the parent link)."""
    out = {}
    for j in root.findall("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is None or c is None:
            raise ConfigurationError(f"urdf: joint {j.get('name')!r} has no <parent> or <child>")
        out[str(c.get("link"))] = (j, str(p.get("link")))
    return out


def _chain_joints(file: FilePath, root: ET.Element, base: str, tool: str) -> list[ET.Element]:
    """The joints from ``base`` down to ``tool`` (base first); errors name an unknown or unconnected frame."""
    links = [str(e.get("name")) for e in root.findall("link")]
    for key, frame in (("base", base), ("tool", tool)):
        if not isinstance(frame, str) or frame not in links:
            raise ConfigurationError(f"{key}: unknown link {frame!r} in {str(file)!r} (links: {', '.join(links)})")
    parent = _parents(root)
    chain, here, seen = [], tool, [tool]
    while here != base:
        if here not in parent:
            raise ConfigurationError(
                f"tool: {tool!r} is not connected below base {base!r} in {str(file)!r} "
                f"(its chain up to the root: {' <- '.join(seen)})")
        joint, here = parent[here]
        chain.append(joint)
        seen.append(here)
    return chain[::-1]


def _limit(j: ET.Element, attr: str, default: float) -> float:
    lim = j.find("limit")
    raw = None if lim is None else lim.get(attr)
    if raw is None:
        return default
    try:
        return float(raw)
    except ValueError as exc:
        raise ConfigurationError(f"urdf: joint {j.get('name')!r} has a non-numeric limit {attr}={raw!r}") from exc


def _joint_limits(joints: list[ET.Element]) -> JointLimits:
    lo, hi, vel, eff = [], [], [], []
    for j in joints:
        name, typ = j.get("name"), j.get("type")
        if typ == "continuous":
            lo.append(-math.inf)
            hi.append(math.inf)
        else:
            if j.find("limit") is None or j.find("limit").get("lower") is None or j.find("limit").get("upper") is None:  # type: ignore[union-attr]
                raise ConfigurationError(f"urdf: {typ} joint {name!r} has no <limit lower=... upper=...>")
            lo.append(_limit(j, "lower", -math.inf))
            hi.append(_limit(j, "upper", math.inf))
            if not lo[-1] < hi[-1]:
                raise ConfigurationError(f"urdf: joint {name!r} has lower limit {lo[-1]} >= upper limit {hi[-1]}")
        v = _limit(j, "velocity", math.inf)
        vel.append(v if v > 0 else math.inf)
        e = _limit(j, "effort", math.inf)
        eff.append(e if e > 0 else math.inf)
    return JointLimits(*(np.array(a, dtype=float) for a in (lo, hi, vel, eff)))


def _select(file: FilePath, root: ET.Element, chain: list[ET.Element], joints: Sequence[str] | None
            ) -> list[ET.Element]:
    """The model's joints: ``joints`` (each a movable, non-mimic joint on the chain) or the chain's movable ones."""
    movable = [j for j in chain if j.get("type") in _MOVABLE and j.find("mimic") is None]
    for j in chain:
        if j.get("type") not in (*_MOVABLE, "fixed"):
            raise ConfigurationError(f"urdf: joint {j.get('name')!r} of type {j.get('type')!r} on the chain is not "
                                     f"supported (revolute, continuous, prismatic or fixed)")
    if joints is None:
        if not movable:
            raise ConfigurationError(f"joints: the chain in {str(file)!r} has no movable joint")
        return movable
    if isinstance(joints, str) or not isinstance(joints, Sequence) or not joints:
        raise ConfigurationError(f"joints: expected a non-empty list of joint names, got {joints!r}")
    by_name = {str(j.get("name")): j for j in root.findall("joint")}
    on_chain = {str(j.get("name")) for j in movable}
    out = []
    for n in joints:
        if n not in by_name:
            raise ConfigurationError(f"joints: unknown joint {n!r} in {str(file)!r} (joints: {', '.join(by_name)})")
        if n not in on_chain:
            raise ConfigurationError(f"joints: {n!r} is not a movable, non-mimic joint on the chain "
                                     f"(those are: {', '.join(str(j.get('name')) for j in movable)})")
        out.append(by_name[n])
    if len(set(joints)) != len(joints):
        raise ConfigurationError(f"joints: names must be unique, got {list(joints)}")
    return sorted(out, key=movable.index)


def _cleaned(root: ET.Element, keep: set[str]) -> tuple[str, tuple[str, ...]]:
    """The URDF text with every movable joint not in ``keep`` fixed, meshes and simulator elements removed."""
    tree = ET.fromstring(ET.tostring(root))
    locked = []
    for j in tree.findall("joint"):
        if j.get("type") != "fixed" and j.get("name") not in keep:
            locked.append(str(j.get("name")))
            j.set("type", "fixed")
            for tag in ("limit", "mimic", "axis", "calibration", "safety_controller"):
                for e in j.findall(tag):
                    j.remove(e)
        for e in j.findall("dynamics"):
            j.remove(e)
    for link in tree.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    for tag in _DROPPED:
        for e in tree.findall(tag):
            tree.remove(e)
    return ET.tostring(tree, encoding="unicode"), tuple(locked)


def robot_chain(urdf: str | FilePath, *, base: str, tool: str, joints: Sequence[str] | None = None) -> RobotChain:
    """The :class:`RobotChain` of ``urdf`` from ``base`` to ``tool`` (cached by its arguments).

    Raises :class:`~mpfc.ConfigurationError` naming the file and the link or joint for a file
    that cannot be read or is not a URDF, an unknown base, tool or joint, and a tool that is
    not below the base.
    """
    return _robot_chain(str(urdf), base, tool, None if joints is None else tuple(joints))


@functools.lru_cache(maxsize=16)
def _robot_chain(urdf: str, base: str, tool: str, joints: tuple[str, ...] | None) -> RobotChain:
    file, root = _read(urdf)
    chain = _chain_joints(file, root, base, tool)
    chosen = _select(file, root, chain, joints)
    xml, locked = _cleaned(root, {str(j.get("name")) for j in chosen})
    return RobotChain(source=urdf, file=file, base=base, tool=tool, joints=tuple(str(j.get("name")) for j in chosen),
                      locked=locked, limits=_joint_limits(chosen), xml=xml)


def chain_of(model: Model) -> RobotChain:
    """The :class:`RobotChain` a :func:`from_urdf` model was made from (from its ``params``)."""
    p = model.params
    if "urdf" not in p:
        raise ConfigurationError(f"model: expected a model made by mpfc.models.from_urdf, got {model.name!r}")
    return robot_chain(p["urdf"], base=p["base"], tool=p["tool"], joints=p["joints"])


def offset_transform(tool_offset: Any) -> np.ndarray:
    """The 4x4 transform of a tool offset: xyz (m) or xyz + rpy (rad, URDF's convention Rz Ry Rx)."""
    t = np.eye(4)
    if tool_offset is None:
        return t
    v = val.vector("tool_offset", tool_offset)
    if v.size not in (3, 6):
        raise ConfigurationError(f"tool_offset: expected 3 (xyz) or 6 (xyz, roll, pitch, yaw) numbers, got {v.size}")
    t[:3, 3] = v[:3]
    if v.size == 6:
        r, p, y = v[3:]
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        t[:3, :3] = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                              [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                              [-sp, cp * sr, cp * cr]])
    return t


def _per_joint(name: str, value: Any, n: int, *, positive: bool) -> np.ndarray:
    arr = np.atleast_1d(val.vector(name, value)) if not np.isscalar(value) else np.full(n, val.scalar(name, value))
    if arr.size != n:
        raise ConfigurationError(f"{name}: expected one number or {n} (one per joint), got {arr.size}")
    if positive and not (arr > 0).all():
        raise ConfigurationError(f"{name}: expected positive numbers, got {arr.tolist()}")
    return arr


def tool_pose(chain: RobotChain, q: Any, tool_offset: Any = None) -> ca.SX:
    """The tool's 4x4 pose in the base frame at ``q``, with the fixed ``tool_offset`` applied."""
    return chain.transform(chain.tool, q) @ ca.DM(offset_transform(tool_offset))


def _inputs(chain: RobotChain, kind: str, q: ca.SX, dq: ca.SX, acceleration_limits: Any
            ) -> tuple[ca.SX, ca.SX, np.ndarray, np.ndarray, tuple[str, ...]]:
    """The inputs of a model kind: their symbols, x' = (dq, ddq), their bounds and names."""
    n, lim = chain.dof, chain.limits
    if kind == "kinematic":
        if acceleration_limits is None:
            raise ConfigurationError("acceleration_limits: required by the kinematic kind (a URDF has no acceleration "
                                     "limits: give one number or one per joint, rad/s^2, from the datasheet)")
        amax = _per_joint("acceleration_limits", acceleration_limits, n, positive=True)
        u = ca.SX.sym("ddq", n)
        return u, ca.vertcat(dq, u), -amax, amax, tuple(f"ddq{i + 1}" for i in range(n))
    if acceleration_limits is not None:
        raise ConfigurationError("acceleration_limits: not used by the dynamic kind (its inputs are torques, "
                                 "bounded by the URDF's effort limits), got a value")
    u = ca.SX.sym("tau", n)
    xdot = ca.vertcat(dq, ca.solve(chain.mass_matrix(q), u - chain.bias_forces(q, dq)))
    return u, xdot, -lim.effort, lim.effort, tuple(f"tau{i + 1}" for i in range(n))


def from_urdf(
    urdf: str | FilePath,
    *,
    base: str,
    tool: str,
    tool_offset: Sequence[float] | None = None,
    kind: str = "kinematic",
    joints: Sequence[str] | None = None,
    acceleration_limits: Any = None,
    orientation: str | None = None,
    posture: Sequence[float] | None = None,
    limit_margin: float = 0.0,
    name: str | None = None,
) -> Model:
    """A robot arm of a URDF as a :class:`~mpfc.Model`: the chain from ``base`` to ``tool``.

    Parameters
    ----------
    urdf
        The URDF file, or ``erd:NAME`` for a robot of example-robot-data (see the module).
    base, tool
        The base link (fixed) and the link whose pose is the output (``panda_link0``,
        ``panda_hand_tcp``).
    tool_offset
        A fixed offset of the tool point from ``tool``: xyz (m) or xyz, roll, pitch, yaw (rad).
    kind
        ``"kinematic"`` (inputs: joint accelerations, rad/s^2) or ``"dynamic"`` (inputs: joint
        torques, N m, bounded by the URDF's effort limits).
    joints
        The joints of the model (default: the chain's movable joints; mimic joints, grippers
        and every other movable joint are locked at zero).
    acceleration_limits
        Bound of ``|ddq|`` per joint (one number or one per joint): required by the kinematic
        kind (a URDF gives none; take them from the datasheet), not allowed for the dynamic one.
    orientation
        ``None`` (the output is the tool's position) or ``"rotation"`` (followed by the nine
        entries of its rotation matrix, column by column; see the module for the error this is).
    posture
        Optional joint positions of a preferred posture: the output ends with ``q - posture``
        (paths give zeros there; a small weight in Q keeps a redundant arm from drifting in its
        null space).
    limit_margin
        Margin (rad or m) kept from every position limit: the state bounds are the URDF's
        limits shrunk by it on both sides.
    name
        The model's name (default: the URDF's robot name).

    The states are ``q1..qn, dq1..dqn`` in the order of the joints (``Model.params["joints"]``
    names them).
    """
    if kind not in KINDS:
        raise ConfigurationError(f"kind: expected one of {', '.join(map(repr, KINDS))}, got {kind!r}")
    if orientation is not None and orientation not in ORIENTATIONS:
        raise ConfigurationError(f"orientation: expected None or one of {', '.join(map(repr, ORIENTATIONS))}, "
                                 f"got {orientation!r}")
    chain = robot_chain(urdf, base=base, tool=tool, joints=joints)
    n, lim = chain.dof, chain.limits
    margin = val.scalar("limit_margin", limit_margin, nonnegative=True)
    lo, hi = lim.lower + margin, lim.upper - margin
    if not (lo < hi).all():
        i = int(np.argmax(lo >= hi))
        raise ConfigurationError(f"limit_margin: {margin:g} leaves no range of joint {chain.joints[i]!r} "
                                 f"(limits [{lim.lower[i]:g}, {lim.upper[i]:g}])")
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    offset = offset_transform(tool_offset)
    pose = chain.transform(tool, q) @ ca.DM(offset)
    outputs = [pose[:3, 3]]
    if orientation == "rotation":
        outputs.append(ca.vec(pose[:3, :3]))
    pv = None
    if posture is not None:
        pv = val.vector("posture", posture, n)
        outputs.append(q - ca.DM(pv))
    y = ca.vertcat(*outputs)
    x = ca.vertcat(q, dq)
    u, xdot, u_lb, u_ub, inputs = _inputs(chain, kind, q, dq, acceleration_limits)
    h = ca.Function("h", [x], [y])
    params = {"urdf": chain.source, "base": base, "tool": tool, "joints": list(chain.joints), "kind": kind,
              "orientation": orientation,
              "tool_offset": None if tool_offset is None else val.vector("tool_offset", tool_offset).tolist(),
              "posture": None if pv is None else pv.tolist(), "limit_margin": margin}
    return Model(
        dynamics=ca.Function("f", [x, u], [xdot]),
        states=tuple(f"q{i + 1}" for i in range(n)) + tuple(f"dq{i + 1}" for i in range(n)),
        inputs=inputs,
        state_bounds=(np.r_[lo, -lim.velocity], np.r_[hi, lim.velocity]),
        input_bounds=(u_lb, u_ub),
        output=h,
        name=name or str(ET.fromstring(chain.xml).get("name") or "robot"),
        params=params,
    )


def inverse_kinematics(model: Model, target: Any, q_guess: Any, *, tol: float = 1e-10) -> np.ndarray:
    """Joint positions within the model's bounds whose output is closest to ``target`` (e.g. a path's start).

    Minimises ``|h(q) - target|^2 + 1e-8 |q - q_guess|^2`` by IPOPT from ``q_guess`` (the
    second term picks one of a redundant arm's solutions, near the guess); the posture rows of
    a model with a posture are not matched (``target`` may omit them). Raises
    :class:`~mpfc.ConfigurationError` when the output stays farther than ``sqrt(tol)`` from the target.
    """
    n = model.nx // 2
    rows = model.ny - (0 if model.params.get("posture") is None else n)
    y = val.vector("target", target)[:rows]
    if y.size != rows:
        raise ConfigurationError(f"target: expected {rows} numbers (the tool's rows of the output), got {y.size}")
    q0 = val.vector("q_guess", q_guess, n)
    q = ca.SX.sym("q", n)
    err = model.h(ca.vertcat(q, ca.DM.zeros(model.nx - n)))[:rows] - ca.DM(y)
    nlp = {"x": q, "f": ca.sumsqr(err) + 1e-8 * ca.sumsqr(q - ca.DM(q0))}
    solver = ca.nlpsol("ik", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-14,
                                             "ipopt.sb": "yes"})
    sol = solver(x0=np.clip(q0, model.x_lb[:n], model.x_ub[:n]), lbx=model.x_lb[:n], ubx=model.x_ub[:n])
    qs = np.asarray(sol["x"]).ravel()
    miss = float(np.linalg.norm(model.output_of(np.r_[qs, np.zeros(model.nx - n)])[:rows] - y))
    if miss > math.sqrt(tol):
        raise ConfigurationError(f"target: no joint positions within the bounds reach it (closest: {miss:.3g} away)")
    return qs
