"""The approach mode: the paper's MPFC first, an approach controller only once its loop stalls.

Why it exists. The paper's robot (a unicycle: forward speed and a yaw rate of at most pi/4
rad/s) with its weights (1e5 on the heading error, as on the position) and a 2 s horizon
comes to rest from many starts away from the path: within 2 s it cannot turn towards the path
and get there, so every move costs more heading error than it saves, and "stand still" is a
local optimum (u1 = 0, theta frozen, status success). ``mpfc check`` reports the robot as not
stabilizable; :func:`mpfc.simulate` reports such a loop as *stalled*.

When it acts. An :class:`Approach` holds two controllers of the same problem: the nominal one
(the paper's MPFC) and an approach controller. The paper's MPFC runs first, from every start,
and the approach controller takes over only once that loop stalls (theta and the path error
both move less than ``stall_tolerance`` over a stall window while the path error exceeds
``switch_error``) or the paper's MPFC reports its plan infeasible. Where the paper's MPFC gets
to the path it is faster than any detour, and a loop it brings to the end without stalling is
the very loop it runs without the mode, input for input. An approach from every start off the
path took a near start of the robot, 0.2 m beside its path, off the paper's route: it reached
the end at 8.2 s without the mode and missed a 10 s run with it. The robot's stall window is 2
s: from starts near the path its paper MPFC may turn on the spot for up to a second and then
drive to the end (a 0.5 s window took such a start into the approach and to the end 1.8 s
later), while from others it dithers its heading on the spot for good. Once the approach
controller has brought the output onto the path it hands back to the paper's MPFC, which may
stall again and be approached again. At every switch the controller taking over is reset: its
first solve is a fresh controller's (cold) solve from the measured state. Both controllers use
the same back-end options, failure policy and projection.

By relaxed weights (the robot). The approach controller's weights on the outputs the
projection does not measure (the robot's heading) are multiplied by ``relax`` (default 1e-5),
so that getting the position onto the path dominates. It hands back once the path error is at
most ``switch_error`` and the other outputs are within ``switch_other`` of their reference
r_i(theta) (theta the projection), except near the path's end (``end_margin``), where it
finishes itself.

In joint space. Where the projection measures every output (the two-link arm: the end
effector's position), there is no weight to relax, and the arm's stalls come from the joint
limits: from q1 near its limit pi, the short way round to the path is blocked, and a 1.5 s
horizon does not see the long way (R2's far starts). ``ApproachMode(joints=(0, 1))`` then
approaches in the space of those states instead. At each switch into the approach it finds a
configuration whose output lies on the path at the projected theta (:meth:`Approach.configuration`:
the nearest over a grid of the joints' box, refined by Gauss-Newton) and the approach controller
follows the straight line in joint space from the measured joints to it (a box is convex, so
the line stays inside the joint limits), a path-following problem of its own whose path is that
line (``joint_speed`` along it; its data are parameters, so a new line is a value update of the
same code); the paper's MPFC takes over once the path error is below ``switch_error``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.control.controller import Controller, ControlStep
from mpfc.errors import ConfigurationError
from mpfc.paths.dubins import dubins_path
from mpfc.paths.path import Path, PathData
from mpfc.problem.model import replace_model
from mpfc.problem.problems import PathFollowingProblem
from mpfc.problem.timing import FirstOrderTiming
from mpfc.solvers import SolverStatus

__all__ = ["Approach", "ApproachMode"]


@dataclass(frozen=True)
class ApproachMode:
    """How the approach mode relaxes the weights and when it hands over (see :mod:`mpfc.control.approach`).

    Parameters
    ----------
    relax
        Factor on the stage and terminal weights of every output outside the problem's
        ``projection_indices`` (the robot: its heading), in (0, 1].
    weights
        Instead of ``relax``: the approach controller's stage weight Q itself (the problem's
        shape: ny + 1 entries or an (ny + 1) x (ny + 1) matrix); its terminal weight is then Q too.
    switch_error, switch_other
        Hand back to the nominal controller once the path error (distance of the projected
        outputs to the path) is at most ``switch_error`` and every other output is within
        ``switch_other`` of its reference r_i(theta) (the robot: m and rad; with ``joints``
        the path error alone). A loop within ``switch_error`` of the path never counts as
        stalled.
    end_margin
        No hand-over while the projection's theta is within ``end_margin`` times the path's
        length (theta_end - theta_start) of its end: there the approach controller finishes
        (0: hand over there too).
        A robot that joins the path at its end has no path left to follow; handed over there,
        the paper's MPFC (heavy heading weight) cannot take out the last centimetres of lateral
        error and stalls (the robot's far starts on rti: handed over at 1.1 cm, it came to rest at
        2.8 cm against a 2 cm end tolerance).
    angles
        Indices of states that are angles of a model that is 2 pi-periodic in them (the
        robot's heading: ``(2,)``); the model's outputs must be its states. Before each step
        the controllers are given the measurement with these states shifted by a multiple
        of 2 pi to within pi of the path's reference (the same physical pose), so that a
        robot that turned a full circle while approaching is not made to unwind it; from the
        first approach step on (before it, the paper's MPFC sees the measurement as it is,
        as without the mode).
    joints
        Indices of states with finite bounds (the arm's joint angles, ``(0, 1)``): approach in
        their space instead of by relaxed weights (see :mod:`mpfc.control.approach`): a straight line
        from the measured joints to a configuration on the path at the projected theta, once
        the paper's MPFC stalls. ``relax``, ``angles``, ``switch_other`` and ``end_margin`` are
        not used; ``weights`` is the line's problem's Q (len(joints) + 1 entries; default 100
        per joint and 1 on theta).
    joint_speed
        The joint line's path speed with v = 0, the fastest its timing law asks for (state
        units per second along the line; the arm: rad/s).
    stall_window, stall_tolerance
        When the paper's MPFC counts as stalled, and the approach starts: theta and the path
        error both move less than ``stall_tolerance`` over ``stall_window`` seconds while the
        path error exceeds ``switch_error`` (s, and the units of theta and of the path error).
        ``stall_window`` None: 0.5 s with ``joints``, 2 s with relaxed weights (a robot may turn
        on the spot for a second before it drives). A plan
        the paper's MPFC reports infeasible (``SolverStatus.INFEASIBLE``) starts the approach
        at the next step too. :func:`mpfc.simulate` reports a stall over its own
        ``stall_time`` (3 s), so a loop whose approach turns on the spot for long may be
        reported stalled and still reach the end.
    """

    relax: float = 1e-5
    weights: Any = None
    kind: str | None = None
    switch_error: float = 0.01
    switch_other: float = 0.3
    end_margin: float = 0.01
    angles: tuple[int, ...] = ()
    joints: tuple[int, ...] = ()
    joint_speed: float = 0.8
    heading: int | None = None
    connect_speed: float | None = None
    connect_radius: float = 0.0
    stall_window: float | None = None
    stall_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        if self.kind is not None and self.kind not in KINDS:
            raise ConfigurationError(f"kind: expected one of {list(KINDS)} or None, got {self.kind!r}")
        relax = val.scalar("relax", self.relax, positive=True)
        if relax > 1.0:
            raise ConfigurationError(f"relax: expected a factor in (0, 1], got {relax}")
        object.__setattr__(self, "relax", relax)
        object.__setattr__(self, "switch_error", val.scalar("switch_error", self.switch_error, positive=True))
        object.__setattr__(self, "switch_other", val.scalar("switch_other", self.switch_other, positive=True))
        margin = val.scalar("end_margin", self.end_margin)
        if not 0.0 <= margin < 1.0:
            raise ConfigurationError(f"end_margin: expected a fraction of the path's length in [0, 1), got {margin}")
        object.__setattr__(self, "end_margin", margin)
        angles = tuple(self.angles)
        if any(isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0 for i in angles):
            raise ConfigurationError(f"angles: expected state indices (integers >= 0), got {list(angles)}")
        object.__setattr__(self, "angles", tuple(int(i) for i in angles))
        joints = tuple(self.joints)
        if any(isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0 for i in joints) \
                or len(set(joints)) != len(joints):
            raise ConfigurationError(f"joints: expected distinct state indices (integers >= 0), got {list(joints)}")
        if joints and angles:
            raise ConfigurationError(f"angles: expected none with joints (a joint-space approach), got {list(angles)}")
        object.__setattr__(self, "joints", tuple(int(i) for i in joints))
        if joints and self.kind not in (None, "joints"):
            raise ConfigurationError(f"kind: expected 'joints' (or None) with joints, got {self.kind!r}")
        if self.kind == "joints" and not joints:
            raise ConfigurationError("joints: expected the indices of the joint states for kind 'joints', got none")
        object.__setattr__(self, "joint_speed", val.scalar("joint_speed", self.joint_speed, positive=True))
        if self.heading is not None:
            if isinstance(self.heading, bool) or not isinstance(self.heading, (int, np.integer)) or self.heading < 0:
                raise ConfigurationError(f"heading: expected a state index (an integer >= 0) or None, got {self.heading!r}")
            object.__setattr__(self, "heading", int(self.heading))
        if self.connect_speed is not None:
            object.__setattr__(self, "connect_speed", val.scalar("connect_speed", self.connect_speed, positive=True))
        object.__setattr__(self, "connect_radius", val.scalar("connect_radius", self.connect_radius, nonnegative=True))
        if self.stall_window is not None:
            object.__setattr__(self, "stall_window", val.scalar("stall_window", self.stall_window, positive=True))
        object.__setattr__(self, "stall_tolerance", val.scalar("stall_tolerance", self.stall_tolerance, positive=True))

    def kind_for(self, problem: PathFollowingProblem) -> str:
        """The kind of approach on ``problem``: ``kind``, or by default ``"joints"`` with ``joints``,
        ``"relax"`` where some output is outside the projection (a weight to relax; or with
        ``weights``), else ``"connect"`` (:data:`KINDS`)."""
        if self.kind is not None:
            return self.kind
        if self.joints:
            return "joints"
        ny = problem.model.ny
        measured = set(int(i) for i in (problem.projection_indices or range(ny)))
        return "relax" if self.weights is not None or len(measured) < ny else "connect"

    def window(self, kind: str) -> float:
        """The stall window in use for an approach of ``kind`` (s): ``stall_window``, or the kind's
        default (:data:`STALL_WINDOWS`)."""
        return float(self.stall_window) if self.stall_window is not None else STALL_WINDOWS[kind]

    def problem(self, problem: PathFollowingProblem) -> PathFollowingProblem:
        """The approach controller's problem: ``problem`` with the relaxed weights, or, with
        ``joints``, the problem of following a line in joint space (from the joints' lower to
        their upper bounds, until :class:`Approach` gives it the line of an approach)."""
        if not isinstance(problem, PathFollowingProblem):
            raise ConfigurationError(
                f"problem: expected a PathFollowingProblem (the approach mode is for path following), "
                f"got {type(problem).__name__}")
        kind = self.kind_for(problem)
        if kind == "connect":
            return self._connect_problem(problem)
        if kind == "joints":
            m = problem.model
            if max(self.joints) >= m.nx:
                raise ConfigurationError(f"joints: expected indices of the model's {m.nx} states, got {list(self.joints)}")
            lo, hi = m.x_lb[list(self.joints)], m.x_ub[list(self.joints)]
            if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
                raise ConfigurationError(f"joints: expected states with finite bounds (the approach searches their box), "
                                         f"got bounds {lo.tolist()} .. {hi.tolist()} for states {list(self.joints)}")
            return self._joint_problem(problem, lo, hi)
        if self.weights is not None:
            return replace(problem, Q=self.weights, terminal_weight=None)
        ny = problem.model.ny
        idx = set(int(i) for i in (problem.projection_indices or range(ny)))
        relaxed = [i for i in range(ny) if i not in idx]
        if not relaxed:
            raise ConfigurationError(
                "kind: the projection measures every output, so 'relax' has nothing to relax; expected "
                "kind='connect' (a connecting path onto the path), or weights=... with the approach controller's Q")
        d = np.ones(ny + 1)
        d[relaxed] = np.sqrt(self.relax)
        D = np.diag(d)
        return replace(problem, Q=D @ problem.Qm @ D, terminal_weight=D @ problem.Pm @ D)

    def _joint_problem(self, problem: PathFollowingProblem, start: np.ndarray, end: np.ndarray) -> PathFollowingProblem:
        """Following the line from ``start`` to ``end`` in the joints' space, with the model, horizon,
        input weights and terminal braking of ``problem``."""
        k, nu = len(self.joints), problem.model.nu
        joints = list(self.joints)
        model = replace_model(problem.model, output=lambda x: x[joints])
        Q = np.diag(np.r_[np.full(k, JOINT_WEIGHT), 1.0]) if self.weights is None else self.weights
        R = np.array(problem.Rm, dtype=float)
        R[nu, :] = R[:, nu] = 0.0
        R[nu, nu] = V_WEIGHT
        path, timing = self.joint_line(start, end)
        return PathFollowingProblem(model, path, timing, Q=Q, R=R, horizon=problem.horizon, dt=problem.dt,
                                    substeps=problem.substeps, u_ref=problem.u_ref, soft=problem.soft,
                                    constraint_limits=problem.constraint_limits,
                                    terminal_braking=problem.terminal_braking)

    def _connect_problem(self, problem: PathFollowingProblem) -> PathFollowingProblem:
        """Following a connecting curve in the space of the projected outputs, with the model, horizon,
        the weights of those outputs, the input weights and the terminal braking of ``problem``."""
        m, ny, nu = problem.model, problem.model.ny, problem.model.nu
        if self.heading is not None and self.heading >= m.nx:
            raise ConfigurationError(f"heading: expected the index of one of the model's {m.nx} states, got {self.heading}")
        idx = [int(i) for i in (problem.projection_indices or range(ny))]
        h = m.h
        model = replace_model(m, output=lambda x: h(x)[idx])
        rows = [*idx, ny]
        Q = np.asarray(problem.Qm, dtype=float)[np.ix_(rows, rows)]
        P = np.asarray(problem.Pm, dtype=float)[np.ix_(rows, rows)]
        R = np.array(problem.Rm, dtype=float)
        R[nu, :] = R[:, nu] = 0.0
        R[nu, nu] = V_WEIGHT
        if self.heading is not None and len(idx) != 2:
            raise ConfigurationError(f"heading: expected a path in a plane (2 projected outputs) for a Dubins "
                                     f"connecting curve, got {len(idx)} projected outputs")
        # the curve of the controller as built (each approach gives it its own: a value update)
        y0 = np.asarray(problem.path(problem.theta_start), dtype=float).ravel()[idx]
        y1 = y0 + np.eye(len(idx))[0]
        path, timing = self.connecting_curve(y0, y1, speed=self.connect_speed or 1.0,
                                             heading=None if self.heading is None else 0.0, end_heading=0.0)
        return PathFollowingProblem(model, path, timing, Q=Q, R=R, horizon=problem.horizon, dt=problem.dt,
                                    terminal_weight=P, substeps=problem.substeps, u_ref=problem.u_ref,
                                    soft=problem.soft, constraint_limits=problem.constraint_limits,
                                    terminal_braking=problem.terminal_braking)

    def connecting_curve(self, start: Any, end: Any, *, speed: float, heading: float | None = None,
                         end_heading: float | None = None) -> tuple[Path, FirstOrderTiming]:
        """The approach's connecting curve from ``start`` to ``end`` (projected outputs), theta its arc
        length, and the timing law theta' = -lam theta + speed - v that stops at its end.

        With ``heading`` (planar outputs): the Dubins curve (:func:`mpfc.paths.dubins.dubins_path`)
        leaving along ``heading`` and arriving along ``end_heading``, its turns of radius
        ``connect_radius`` (0: a fifth of the distance); otherwise the straight line.
        """
        a, b = np.asarray(start, dtype=float).ravel(), np.asarray(end, dtype=float).ravel()
        chord = float(np.linalg.norm(b - a))
        if heading is None:
            return self._line(a, b, speed, "connecting-line")
        radius = self.connect_radius if self.connect_radius > 0 else CONNECT_RADIUS * max(chord, MIN_LINE)
        path = dubins_path(a, heading, b, 0.0 if end_heading is None else end_heading, radius, name="connecting_curve")
        return path, self._stopping_timing(float(path.theta_end), speed)

    def _line(self, a: np.ndarray, b: np.ndarray, speed: float, kind: str, key: str = "end"
              ) -> tuple[Path, FirstOrderTiming]:
        """The straight line from ``a`` to ``b``, theta its length, and its stopping timing law."""
        length = float(np.linalg.norm(b - a))
        if not length > MIN_LINE:
            raise ConfigurationError(f"end: expected a point other than start {a.tolist()}, got {b.tolist()}")
        values = {"start": a, "direction": (b - a) / length}
        path = Path(lambda th: _on_line(th, values), 0.0, length, name=kind.replace("-", "_"),
                    data=PathData(f"{kind}-{a.size}", values, _on_line))
        return path, self._stopping_timing(length, speed, key)

    @staticmethod
    def _stopping_timing(length: float, speed: float, key: str = "end") -> FirstOrderTiming:
        """theta' = -lam theta + speed - v, lam = LINE_DECAY speed, that stops at the end of ``length``."""
        lam = LINE_DECAY * speed
        if lam * length >= speed:
            raise ConfigurationError(f"{key}: expected a line shorter than {1 / LINE_DECAY:g} (speed / lam), "
                                     f"got {length:g}")
        return FirstOrderTiming(lam=lam, c=speed, v_min=0.0, v_max=speed - lam * length)

    def joint_line(self, start: Any, end: Any) -> tuple[Path, FirstOrderTiming]:
        """The straight line from ``start`` to ``end`` (joint values), theta its length, and the
        timing law theta' = -lam theta + joint_speed - v that stops at its end."""
        a, b = np.asarray(start, dtype=float).ravel(), np.asarray(end, dtype=float).ravel()
        if not float(np.linalg.norm(b - a)) > MIN_LINE:
            raise ConfigurationError(f"end: expected a configuration other than start {a.tolist()}, got {b.tolist()}")
        return self._line(a, b, self.joint_speed, "joint-line", key="joints")


#: The kinds of approach (:class:`ApproachMode`'s ``kind``).
KINDS = ("relax", "connect", "joints")
#: The connecting curve joins the path this far ahead of the projected theta: CONNECT_AHEAD times
#: the path error plus CONNECT_LEAD of the path's length (path units), and hands back at its last
#: CONNECT_END of its length; its speed is CONNECT_SPEED of the path's fastest there.
CONNECT_AHEAD = 0.5
CONNECT_LEAD = 0.05
CONNECT_END = 0.05
CONNECT_SPEED = 0.5
#: With a turning radius rho (``connect_radius``) the curve joins at least CONNECT_TURN rho
#: further ahead, so that a car facing away from the path has room to turn.
CONNECT_TURN = 3.0
#: Without ``connect_radius``: the Dubins curve's turns have this fraction of the distance as radius.
CONNECT_RADIUS = 0.2
#: The default stall windows (s) per kind. The arm at rest against its joint limits is stalled at
#: once. The robot's paper MPFC turns on the spot for up to a second from starts near the path
#: before it drives (0.9 s measured on ipopt, its heading error swinging through zero), and from
#: others it dithers its heading on the spot for good: theta and the path error tell the two
#: apart, over a window longer than the purposeful turn. A connecting curve waits as long: a
#: unicycle turning on the spot towards its output-space path moves neither theta nor its error.
STALL_WINDOWS = {"joints": 0.5, "relax": 2.0, "connect": 2.0}
#: The joint line's weight on each joint's distance from it (default Q), and on its v.
JOINT_WEIGHT = 100.0
V_WEIGHT = 1e-2
#: The decay of the joint line's timing law, per unit of joint_speed (so that it stops at the
#: end of a line of length L with v_max = joint_speed (1 - LINE_DECAY L)).
LINE_DECAY = 0.02
#: A line shorter than this (in the joints' units) is no approach: the joints are there.
MIN_LINE = 1e-6
#: Points of the grid over the joints' box on which the configuration search starts.
GRID_POINTS = 20_000


def _on_line(theta: Any, values: dict[str, Any]) -> Any:
    return values["start"] + theta * values["direction"]


def _output_scale(problem: Any, idx: list[int]) -> np.ndarray | None:
    """The configuration search's weight on each output where the path prescribes more than the
    projection measures (an arm's tool orientation, its posture rows): sqrt(Q_ii / Q_pp), Q_pp
    the largest weight of a projected output; ``None`` where the projection measures every
    output (the search then matches the projected outputs alone)."""
    ny = problem.model.ny
    if len(idx) >= ny:
        return None
    q = np.abs(np.diag(np.asarray(problem.Qm, dtype=float)))[:ny]
    top = float(np.max(q[idx]))
    return np.sqrt(q / top) if top > 0 else None


class Approach:
    """The nominal controller plus its approach twin, switched as :class:`ApproachMode` says.

    Parameters
    ----------
    controller
        The nominal (paper's) controller; a path-following one.
    mode
        The switching rule and the relaxation (default :class:`ApproachMode`).

    Attributes
    ----------
    nominal, approach
        The two controllers; ``approach`` solves ``mode.problem(controller.problem)``.
    approaching
        Whether the last step was the approach controller's.
    """

    def __init__(self, controller: Controller, mode: ApproachMode | None = None) -> None:
        if not isinstance(controller, Controller):
            raise ConfigurationError(f"controller: expected an mpfc.Controller, got {type(controller).__name__}")
        self.mode = mode if mode is not None else ApproachMode()
        if not isinstance(self.mode, ApproachMode):
            raise ConfigurationError(f"mode: expected an mpfc.ApproachMode, got {type(self.mode).__name__}")
        if not isinstance(controller.problem, PathFollowingProblem):
            raise ConfigurationError("controller: expected a path-following controller (tracking has no approach mode)")
        m = controller.problem.model
        if self.mode.angles and (m.output is not None or max(self.mode.angles) >= m.nx):
            raise ConfigurationError(
                f"angles: expected indices of the states of a model whose outputs are its states (nx = {m.nx}), "
                f"got {list(self.mode.angles)}" + (" for a model with an output map" if m.output is not None else ""))
        self.nominal = controller
        self.kind = self.mode.kind_for(controller.problem)
        self.approach = Controller(self.mode.problem(controller.problem), options=controller.options,
                                   projection=controller.projection, strict=controller.strict,
                                   policy=controller.policy, input_delay=controller.input_delay,
                                   control_period=controller.control_period)
        self._grid: np.ndarray | None = None
        self._outputs: ca.Function | None = None
        self._jacobian: ca.Function | None = None
        self.reset()

    def reset(self) -> None:
        """Start a new closed loop (both controllers reset; the first step picks the mode)."""
        self.nominal.reset()
        self.approach.reset()
        self.approaching: bool | None = None
        self._theta: float | None = None
        self._last_projection: float | None = None
        self._progress: list[tuple[float, float]] = []  # (theta, path error) of the paper's MPFC's last steps
        self._infeasible = False  # the paper's MPFC's last step reported its plan infeasible
        self._approached = False  # the approach controller has made a step of this loop
        self._widened = False  # the joint approach's state bounds take in a start past a limit
        self._curve_theta, self._curve_length = 0.0, 1.0  # the connecting curve's theta and length

    def output_error(self, x: np.ndarray) -> tuple[float, float, np.ndarray]:
        """``max_i |y_i - r_i(theta)|`` of the outputs outside the projection at the projected theta, the
        path error, and ``x`` with its angles shifted to within pi of the reference (:class:`ApproachMode`)."""
        p = self.nominal.problem
        proj = self.nominal.projector
        x = np.array(x, dtype=float).ravel()
        y = p.model.output_of(x)
        if not np.isfinite(y).all():
            return float("inf"), float("inf"), x
        yp = y[list(proj.indices)]
        theta = proj.project(yp, self._theta)
        self._last_projection = float(theta)
        r = np.asarray(p.path(theta), dtype=float).ravel()
        for i in self.mode.angles:
            x[i] -= 2.0 * np.pi * np.round((x[i] - r[i]) / (2.0 * np.pi))
        y = p.model.output_of(x)
        other = [i for i in range(y.size) if i not in set(proj.indices)]
        return float(np.max(np.abs(y - r)[other], initial=0.0)), proj.distance(yp), x

    def configuration(self, x: Any, theta: float) -> np.ndarray:
        """Joint values (the states ``mode.joints``, the others as in ``x``) inside the joints'
        bounds whose projected output is nearest r(theta): the nearest point of a grid over the
        box (ties: the one nearest the joints of ``x``), refined by Gauss-Newton steps kept inside
        the box. A target out of reach gives the configuration nearest it."""
        p, joints = self.nominal.problem, list(self.mode.joints)
        if not joints:
            raise ConfigurationError("mode: expected ApproachMode(joints=...) for a configuration search, got none")
        m, idx = p.model, list(self.nominal.projector.indices)
        xv = np.asarray(x, dtype=float).ravel()
        scale = _output_scale(p, idx)
        if scale is not None:  # outputs beyond the projection (a tool's orientation, posture rows): by their weights
            idx = list(range(m.ny))
        target = np.asarray(p.path(theta), dtype=float).ravel()[idx]
        weight = np.ones(len(idx)) if scale is None else scale
        lo, hi = m.x_lb[joints], m.x_ub[joints]
        lo, hi = lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo)  # strictly inside: the line ends where the joints can rest
        if self._grid is None:
            per = max(3, int(round(GRID_POINTS ** (1.0 / len(joints)))))
            axes = [np.linspace(a, b, per) for a, b in zip(lo, hi, strict=True)]
            self._grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(joints))
            z = ca.SX.sym("x", m.nx)
            y = m.h(z)[idx]
            self._outputs = ca.Function("outputs", [z], [y]).map(self._grid.shape[0])
            self._jacobian = ca.Function("jacobian", [z], [y, ca.jacobian(y, z)[:, joints]])
        assert self._outputs is not None and self._jacobian is not None
        X = np.tile(xv, (self._grid.shape[0], 1))
        X[:, joints] = self._grid
        Y = np.asarray(self._outputs(X.T), dtype=float).reshape(len(idx), -1).T
        score = np.linalg.norm(weight * (Y - target), axis=1) + 1e-3 * np.linalg.norm(self._grid - xv[joints], axis=1)
        q = self._grid[int(np.argmin(score))].copy()
        z = xv.copy()
        best, best_res = q.copy(), np.inf
        for _ in range(30):
            z[joints] = q
            y_z, J_z = self._jacobian(z)
            J = weight[:, None] * np.asarray(J_z, dtype=float)
            res = weight * (np.asarray(y_z, dtype=float).ravel() - target)
            if np.linalg.norm(res) < best_res:
                best, best_res = q.copy(), float(np.linalg.norm(res))
            if best_res < 1e-12:
                break
            q = np.clip(q - np.linalg.lstsq(J, res, rcond=None)[0], lo, hi)
        return best

    def _stalled(self, dist: float) -> bool:
        """Whether the paper's MPFC has stalled by the last measurement (:class:`ApproachMode`'s
        ``stall_window``) or reported its last plan infeasible: the approach starts."""
        mode = self.mode
        if self._infeasible:
            self._progress.clear()
            return True
        theta = self._last_projection if self._last_projection is not None else np.nan
        window = max(1, int(round(mode.window(self.kind) / self.nominal.control_period)))
        self._progress = [*self._progress[-window:], (theta, dist)]
        if len(self._progress) <= window:
            return False
        th, err = np.array(self._progress).T
        if self.kind == "connect":
            # at rest on the path counts too (theta frozen short of the end, the output on the path:
            # the unicycle facing across it), but not a loop that has reached the end
            stalled = bool(np.ptp(th) < mode.stall_tolerance and not self._at_end())
        else:
            stalled = bool(dist > mode.switch_error and np.ptp(th) < mode.stall_tolerance
                           and np.ptp(err) < mode.stall_tolerance)
        if stalled:
            self._progress.clear()
        return stalled

    def _arrived(self, dist: float, other: float) -> bool:
        """Whether the approach controller hands back: on the path (with relaxed weights: the other
        outputs near their reference too, and not within ``end_margin`` of the path's end)."""
        if self.kind == "joints":
            return dist <= self.mode.switch_error
        if self.kind == "connect":  # at the curve's end, or back on the path past its middle (it may start on it)
            done = self._curve_theta / self._curve_length
            return done >= 1.0 - CONNECT_END or (dist <= self.mode.switch_error and done >= 0.5)
        return dist <= self.mode.switch_error and other <= self.mode.switch_other and not self._at_end()

    def _aim(self, x: np.ndarray) -> bool:
        """Give the joint-space approach controller the line from ``x``'s joints to the configuration
        on the path at the projected theta; False when the joints are there already."""
        joints = list(self.mode.joints)
        theta = self._last_projection if self._last_projection is not None else self.nominal.problem.theta_start
        q = self.configuration(x, theta)
        if np.linalg.norm(q - x[joints]) <= MIN_LINE:
            return False
        path, timing = self.mode.joint_line(x[joints], q)
        # the same code: the line's data are parameters, and so are the state bounds, widened to take
        # in a measurement past a limit (a box plus a point: the line from it into the box stays in
        # their hull, and every state moves back inside the limits along it)
        lo, hi = self.nominal.problem.model.x_lb, self.nominal.problem.model.x_ub
        outside = bool(np.any(x < lo) or np.any(x > hi))
        if outside or self._widened:
            margin = 1e-6 * (1.0 + np.abs(x))
            self.approach.update(path=path, timing=timing,
                                 state_bounds=(np.minimum(lo, x - margin), np.maximum(hi, x + margin)))
            self._widened = outside
        else:
            self.approach.update(path=path, timing=timing)
        return True

    def _connect(self, x: np.ndarray, dist: float) -> bool:
        """Give the approach controller the curve from the measured output onto the path ahead of the
        projected theta (with ``mode.heading``: the Dubins curve leaving along the heading and arriving
        along the path); False at the path's end."""
        p = self.nominal.problem
        assert isinstance(p, PathFollowingProblem)  # checked by __init__
        idx = list(self.nominal.projector.indices)
        theta = self._last_projection if self._last_projection is not None else p.theta_start
        span = p.theta_end - p.theta_start
        join = min(theta + CONNECT_AHEAD * dist + CONNECT_LEAD * span + CONNECT_TURN * self.mode.connect_radius,
                   p.theta_end)
        if join - theta <= self.mode.end_margin * span:
            return False
        y = p.model.output_of(x)[idx]
        end = np.asarray(p.path(join), dtype=float).ravel()[idx]
        slope = np.asarray(p.path.dr(join), dtype=float).ravel()[idx]
        heading = None if self.mode.heading is None else float(x[self.mode.heading])
        speed = self.mode.connect_speed
        if speed is None:  # half the path's own speed there, fastest timing
            rate = abs(float(p.timing.g(theta, p.timing.v_min)))
            speed = max(CONNECT_SPEED * rate * float(np.linalg.norm(np.asarray(p.path.dr(theta), dtype=float).ravel()[idx])),
                        1e-3)
        try:
            path, timing = self.mode.connecting_curve(y, end, speed=speed, heading=heading,
                                                      end_heading=float(np.arctan2(slope[1], slope[0])) if heading is not None else None)
        except ConfigurationError:
            return False  # already at the join point, or a curve too long for the timing law
        self._curve_theta, self._curve_length = 0.0, float(path.theta_end)
        self.approach.update(path=path, timing=timing)  # the same code: the curve's data are parameters
        return True

    def _at_end(self) -> bool:
        """Whether the last projection (output_error's theta) is within ``end_margin`` of the path's end."""
        path = self.nominal.problem.path
        if self._last_projection is None:
            return False
        return bool(path.theta_end - self._last_projection < self.mode.end_margin * (path.theta_end - path.theta_start))

    def prepare(self) -> float:
        """The active controller's :meth:`~mpfc.Controller.prepare` (its wall time, s)."""
        return (self.approach if self.approaching else self.nominal).prepare()

    def feedback(self, x: Any, t: float | None = None) -> ControlStep:
        """The input at ``x`` from whichever controller the mode selects there (see :class:`ApproachMode`).

        The mode is chosen from the measurement: the paper's MPFC until its loop stalls, then
        the approach controller until the output is on the path. At a switch the controller
        taking over is reset, so its feedback is a cold solve from ``x``.
        """
        xv = np.asarray(x, dtype=float).ravel()
        finite = bool(np.isfinite(xv).all())
        other, dist, shifted = self.output_error(xv)
        if not finite:
            want = bool(self.approaching)  # no switch on it: the active controller's guard refuses it
        elif self.approaching:
            want = not self._arrived(dist, other)
        else:
            want = self._stalled(dist)
            if want and self.kind == "joints" and not self._aim(xv):
                want = False  # the joints are where the approach would take them
            if want and self.kind == "connect" and not self._connect(xv, dist):
                want = False  # at the path's end: nothing left to join
        if self.mode.angles and finite and (want or self._approached):
            x = shifted  # the same pose, its angles within pi of the reference
        if want != self.approaching:
            taker, giver = (self.approach, self.nominal) if want else (self.nominal, self.approach)
            # a fresh (cold) solve from here; the inputs the plant has still to apply (input_delay) carry over
            taker.reset(in_flight=giver.in_flight if self.approaching is not None else None)
            self.approaching = want
        s = (self.approach if want else self.nominal).feedback(x, t)
        self._approached = self._approached or want
        self._infeasible = not want and s.status in (SolverStatus.INFEASIBLE, SolverStatus.INFEASIBLE_INITIAL_STATE)
        if want and self.kind in ("joints", "connect"):
            # the step's theta is the nominal path's (the projection of this measurement), as every
            # other step's; the joint line's or curve's own parameter is s.theta_pred[0]
            if np.isfinite(s.theta):
                self._curve_theta = float(s.theta)
            object.__setattr__(s, "theta", np.nan if self._last_projection is None else self._last_projection)
        elif np.isfinite(s.theta):
            self._theta = s.theta
        return s

    def step(self, x: Any, t: float | None = None) -> ControlStep:
        """:meth:`prepare` then :meth:`feedback` at ``x``."""
        if self.approaching is not None:
            self.prepare()
        return self.feedback(x, t)
