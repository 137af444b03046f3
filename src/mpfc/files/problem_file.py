"""Problems as files: a TOML description of a path-following vs tracking comparison.

:func:`load` reads a file into a :class:`ProblemFile` (model, path, timing law, both
problems, initial state, closed-loop and plot settings). This module is the schema and the
parser only: :mod:`mpfc.scenario` runs a file's closed loops and writes ``path_following.csv``,
``tracking.csv``, ``summary.json`` and a figure (``mpfc run PROBLEM.toml --out DIR``).

Every value is checked: an unknown key, a missing key, a wrong type or a wrong size raises
:class:`~mpfc.ConfigurationError` whose message starts with the key (``path.points: ...``).
Expressions (dynamics, outputs, constraints, path components, timing laws and numbers
such as ``"pi/4"``) go through the safe parser :mod:`mpfc.files.expressions`; a file can never run code.

The tables and keys (``?`` marks an optional key)::

    name? description?
    [parameters]?   NAME = number, ...          constants usable in every expression
    [model]         catalogue = "unicycle" | "bicycle" | "xy_table" | "two_link_arm" | ..., params? = {...}
                    or states = [...], inputs = [...], dynamics = ["expr", ...] (one per state)
                    both: output? = ["expr", ...] (in the states), constraints? = ["c_i(x, u)", ...] (each <= 0),
                          state_lower?, state_upper?, input_lower?, input_upper?, name?
    [path]          kind = "expression": start, end, components = ["expr in theta", ...], parameter? = "theta"
                    kind = "waypoints": points | file, closed?, smoothing?, tolerance?
                    kind = "samples": points | file, smoothing, closed?
                    kind = "polyline": points | file, corner_radius?, closed?
                    kind = "segments": segments = [{type = "line", start, end} |
                                                   {type = "arc", center, radius, start_angle, sweep}, ...]
                    all: heading? = false (append the heading of the first two components), name?
    [timing]        kind = "first_order": lam, c, v_min, v_max    (theta' = -lam*theta + c - v)
                    kind = "expression": expression (in theta, v, theta_start, theta_end), v_min, v_max
                    kind = "integrator": v_min, v_max              (theta' = v)
    [controller]    horizon (<= 10000), dt, substeps? = 2 (<= 1000), projection_indices?, projection? = "closest",
                    input_delay? = 0 (steps of dead time the controller predicts over, see mpfc.Controller),
                    control_period? = dt (the loop's sampling period, a divisor of dt; see mpfc.Controller)
    [path_following] Q, R, terminal_weight?, u_ref?, v_ref?, terminal_level?, terminal_on_path?, terminal_braking?,
                    speed_reference?, speed_weight?, progress_weight?, error_model?, lag_weight?,
                    constraint_limits? (the controller's limits l of c(x, u) <= l, one per row: a margin
                    inside the model's c(x, u) <= 0, which the simulation's own check keeps)
    [soft]?         state_bounds?, constraints?: the L1 weights of the model's state bounds' and c(x, u)'s
                    slacks (mpfc.SoftConstraints; path following: ipopt, riccati, rti)
    [corridor]?     left, right (numbers, expressions in theta, or arrays with theta = [...]) | file; soft?
    [speed_limit]?  maximum? (with theta? for an array), lateral_acceleration?, feed_rate?
                    (see mpfc.files.corridor_tables and mpfc.paths.corridor)
    [tracking]      speed, t0?, Q? R? (default: those of path_following without theta and v),
                    terminal_weight?, u_ref?
    [simulation]    x0, duration, settle_time? = 2, stop_at_end? = true (false with laps = "open"),
                    end_tolerance? = 0.02
    [solver]?       mpfc.SolverOptions as flat keys (max_iter?, tol?, backend?, ..., raw? = {...};
                    a back-end's own settings by their file names, e.g. rti_feedback?, mu_init?:
                    mpfc.solvers.options.FILE_KEYS)
    [approach]?     kind? = "relax" | "connect" | "joints" (default: by the problem), heading? (state index),
                    angles?, joints?, relax?, switch_error?, switch_other?, end_margin?, joint_speed?,
                    connect_speed?, connect_radius?, stall_window?, stall_tolerance? (mpfc.ApproachMode;
                    path following only)
    [failure_policy]? cold_start_after? = 3, plan_steps?, safe_input? = "nearest_zero" | "brake"
                    (mpfc.FailurePolicy; "brake": mpfc.problem.viability.BrakingStop, for chains of integrators)
    [plot]?         plane? = [0, 1], heading?, title?, file? = "figure.png", space? = "output" | "state",
                    output_names?
    [plant]?        how the simulated plant differs from the controller's model: params? = {...} (catalogue
                    parameters of the plant's model), parameters? = {...} (constants of its expressions),
                    noise? = [std per state] (Gaussian measurement noise on the state the controller sees),
                    disturbance? = ["expr in t and the states", ...] (added to the state derivative), seed? = 0,
                    input_delay? = 0 (steps by which the plant applies the input late; mpfc.SimulationOptions),
                    engine? = "model" | "mujoco" (a URDF arm in MuJoCo under computed torque from the nominal model),
                    payload? (kg), damping?, friction? (the MuJoCo plant's mismatch; mpfc.sim.mujoco_plant)

:func:`with_overrides` replaces values given by dotted keys (``model.params.wheelbase``,
``simulation.x0[1]``) in a file's data before :func:`from_dict`; :mod:`mpfc.studies.study` builds its
cases with it.

Points given with ``file = "track.csv"`` are read relative to the TOML file (columns x, y[, z],
an optional header). Weights are vectors (the diagonal) or matrices (lists of rows).
"""

from __future__ import annotations

import copy
import dataclasses
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np

from mpfc.control.approach import KINDS, ApproachMode
from mpfc.control.controller import Controller, control_ticks
from mpfc.control.policy import FailurePolicy
from mpfc.errors import ConfigurationError
from mpfc.estimation import Estimation
from mpfc.files import corridor_tables as _corr
from mpfc.files import expressions as expr
from mpfc.files.estimation_tables import ESTIMATION_TABLES, estimation
from mpfc.files.model_table import MODEL_KEYS as _MODEL_KEYS
from mpfc.files.model_table import catalogue
from mpfc.files.model_table import model as _model
from mpfc.files.path_table import PATH_COMMON as _PATH_COMMON
from mpfc.files.path_table import PATH_KEYS as _PATH_KEYS
from mpfc.files.path_table import path as _path
from mpfc.files.tables import _number, _Table, _type_name, _weight, _wrap
from mpfc.files.timing_table import check_timing as _check_timing
from mpfc.files.timing_table import timing as _timing
from mpfc.paths.path import Path
from mpfc.problem.model import Model
from mpfc.problem.problems import LinearSchedule, PathFollowingProblem, TrackingProblem
from mpfc.problem.soft import SoftConstraints
from mpfc.problem.timing import TimingLaw
from mpfc.solvers import SolverOptions
from mpfc.solvers.options import KEYS as SOLVER_KEYS
from mpfc.solvers.options import options_from_keys

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["ProblemFile", "PlotSettings", "PlantSettings", "load", "loads", "read", "from_dict", "with_overrides",
           "with_run_tables", "catalogue", "REMOVE"]

# sizes a problem file may ask for: beyond these a file is a typo (a horizon of 10^8 would
# build a transcription with 10^9 variables before any error), not a problem to solve
MAX_HORIZON = 10_000
MAX_SUBSTEPS = 1_000
MAX_INPUT_DELAY = 1_000  # steps of dead time (more than any horizon one would predict over)
MAX_STEPS = 10_000_000
MAX_ITERATIONS = 1_000_000



# -- the parsed file ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PlotSettings:
    """How :func:`mpfc.scenario.write_run` draws its figure (the ``[plot]`` table).

    Attributes
    ----------
    plane
        The two compared components spanning the plane panel.
    heading
        Component holding a heading angle for triangle markers, or ``None``.
    title
        Figure title (default: the problem's name).
    file
        File name of the figure inside the output directory.
    space
        ``"output"``: draw h(x) against the path (output-space paths); ``"state"``: draw the
        states (the path's components are the first states).
    output_names
        Labels of the output components (default ``y1, y2, ...``).
    """

    plane: tuple[int, int] = (0, 1)
    heading: int | None = None
    title: str | None = None
    file: str = "figure.png"
    space: str = "output"
    output_names: tuple[str, ...] | None = None


@dataclass(frozen=True, eq=False)
class PlantSettings:
    """How the simulated plant differs from the controller's model (the ``[plant]`` table).

    Attributes
    ----------
    model
        The plant's model (``plant.params`` / ``plant.parameters`` applied), or ``None`` for
        the controller's own model.
    noise
        Standard deviation of the Gaussian measurement noise per state, or ``None``.
    disturbance
        ``d(t, x)`` added to the plant's state derivative (CasADi operations), or ``None``.
    seed
        Seed of the noise stream (:func:`mpfc.scenario.noise_rng`; a study gives each run its own ``spawn_key``).
    input_delay
        Steps by which the plant applies the controller's input late
        (:class:`~mpfc.sim.options.SimulationOptions`' ``input_delay``); ``[controller] input_delay``
        is what the controller compensates.
    engine
        ``"model"`` (the plant's model integrated, default) or ``"mujoco"`` (a URDF arm simulated by
        MuJoCo under computed torque from the nominal model, :mod:`mpfc.sim.mujoco_plant`).
    mismatch
        The MuJoCo plant's payload (kg) and joint friction: ``{"payload": ..., "damping": ...,
        "friction": ...}`` (:class:`mpfc.sim.mujoco_plant.PlantMismatch`'s fields).
    """

    model: Model | None = None
    noise: np.ndarray | None = None
    disturbance: Callable[[Any, Any], Any] | None = None
    seed: int = 0
    input_delay: int = 0
    engine: str = "model"
    mismatch: Mapping[str, float] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ProblemFile:
    """Everything a problem file describes, built and validated.

    Attributes
    ----------
    name, description
        Labels from the file.
    model, path, timing
        The system, the path and the timing law.
    path_following, tracking
        The two problems compared.
    x0, duration, settle_time, stop_at_end, end_tolerance
        Closed-loop settings (see :func:`mpfc.simulate`).
    projection
        ``"closest"`` or ``"carry"`` (see :class:`mpfc.Controller`).
    input_delay
        Steps of dead time both controllers predict over (``[controller] input_delay``, see
        :class:`mpfc.Controller`).
    control_period
        The closed loop's sampling period (``[controller] control_period``, a divisor of dt;
        ``None``: dt), see :class:`mpfc.Controller`.
    approach
        The path-following loop's approach mode (the ``[approach]`` table, :mod:`mpfc.control.approach`;
        ``None``: none).
    solver
        Solver options of both controllers.
    plot
        Figure settings.
    source
        The file it was read from (``None`` for :func:`loads` / :func:`from_dict`).
    plant
        The simulated plant's mismatch, noise and disturbance (default: none).
    policy
        The failure policy of both controllers (the ``[failure_policy]`` table; default
        :class:`~mpfc.FailurePolicy`).
    estimation
        The closed loop's estimation (the ``[measurement]``, ``[disturbance]`` and ``[estimator]``
        tables, :mod:`mpfc.files.estimation_tables`), or ``None``: both controllers are given
        the estimate and predict with the disturbance estimate (:meth:`controller`).
    """

    name: str
    description: str
    model: Model
    path: Path
    timing: TimingLaw
    path_following: PathFollowingProblem
    tracking: TrackingProblem
    x0: np.ndarray
    duration: float
    settle_time: float
    stop_at_end: bool
    end_tolerance: float
    projection: str
    solver: SolverOptions
    plot: PlotSettings
    source: FilePath | None = None
    plant: PlantSettings = dataclasses.field(default_factory=PlantSettings)
    policy: FailurePolicy = dataclasses.field(default_factory=FailurePolicy)
    input_delay: int = 0
    control_period: float | None = None
    approach: ApproachMode | None = None
    estimation: Estimation | None = None

    def controller(self, which: str = "path_following") -> Controller:
        """A :class:`~mpfc.Controller` of ``which`` problem (``"path_following"`` or ``"tracking"``) as the
        file configures it: its solver options, projection, failure policy and input delay (and,
        with :attr:`estimation`, the disturbance estimate as its model's parameters)."""
        if which not in ("path_following", "tracking"):
            raise ConfigurationError(f"which: expected 'path_following' or 'tracking', got {which!r}")
        problem = getattr(self, which)
        if self.estimation is not None:
            problem = self.estimation.problem(problem)
        return Controller(problem, options=self.solver, projection=self.projection, policy=self.policy,
                          input_delay=self.input_delay, control_period=self.control_period)


# -- sections -----------------------------------------------------------------------------------
def _parameters(data: dict[str, Any]) -> dict[str, Any]:
    raw = data.get("parameters", {})
    if not isinstance(raw, dict):
        raise ConfigurationError(f"parameters: expected a table, got {_type_name(raw)} {raw!r}")
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if not k.isidentifier() or k in expr.FUNCTIONS or k in expr.CONSTANTS or k.startswith("__") or k in (
            "theta", "v", "theta_start", "theta_end"
        ):
            raise ConfigurationError(f"parameters.{k}: not a usable parameter name (an identifier that is not a "
                                     "function, constant, theta, v, theta_start or theta_end)")
        out[k] = ca.SX(_number(f"parameters.{k}", v, out))
    return out


def from_dict(data: Mapping[str, Any], *, base_dir: str | FilePath = ".", source: FilePath | None = None) -> ProblemFile:
    """Build a :class:`ProblemFile` from the parsed TOML ``data`` (a dict of tables).

    ``base_dir`` is the directory relative to which ``file = ...`` entries are read.
    """
    base = FilePath(base_dir)
    top = _Table(dict(data), "", ("name", "description", "parameters", "model", "path", "timing", "controller",
                                  "path_following", "tracking", "simulation", "solver", "plot", "plant", "corridor",
                                  "soft", "speed_limit", "failure_policy", "approach", *ESTIMATION_TABLES), {})
    consts = _parameters(top.data)
    top.consts = consts
    name = top.string("name", source.stem if source is not None else "problem")
    description = top.string("description", "")
    model = _model(top.table("model", _MODEL_KEYS), base)
    path = _path(top.table("path", ("kind",) + _PATH_COMMON + tuple({k for v in _PATH_KEYS.values() for k in v})), base)
    timing = _timing(top.table("timing", ("kind", "name", "lam", "c", "v_min", "v_max", "expression")), path)
    _check_timing(timing, path)
    ctl = top.table("controller", ("horizon", "dt", "substeps", "projection_indices", "projection", "input_delay",
                                   "control_period"))
    horizon = ctl.integer("horizon", maximum=MAX_HORIZON)
    dt, substeps = ctl.number("dt", positive=True), ctl.integer("substeps", 2, maximum=MAX_SUBSTEPS)
    proj = ctl.string("projection", "closest", choices=("closest", "carry"))
    delay = ctl.integer("input_delay", 0, minimum=0, maximum=MAX_INPUT_DELAY)
    period = _control_period(ctl, dt, delay)
    idx = ctl.raw("projection_indices", None)
    if idx is not None:
        if not isinstance(idx, list) or not idx or not all(isinstance(i, int) and not isinstance(i, bool) for i in idx):
            raise ConfigurationError(f"controller.projection_indices: expected an array of integers, got {idx!r}")
        idx = tuple(idx)
    ny, nu = model.ny, model.nu
    pf_t = top.table(
        "path_following", ("Q", "R", "terminal_weight", "u_ref", "v_ref", "terminal_level", "terminal_on_path",
                           "terminal_braking", "constraint_limits") + _corr.PATH_FOLLOWING_KEYS,
    )
    corridor = _corr.corridor(top.optional_table("corridor", _corr.CORRIDOR_KEYS), path, base)
    speed_limit = _corr.speed_limit(top.optional_table("speed_limit", _corr.SPEED_LIMIT_KEYS))
    pf_extra = _corr.path_following_options(pf_t)
    Q = _weight("path_following.Q", pf_t.raw("Q"), ny + 1, consts)
    R = _weight("path_following.R", pf_t.raw("R"), nu + 1, consts)
    P = _weight("path_following.terminal_weight", pf_t.raw("terminal_weight"), ny + 1, consts) if pf_t.has("terminal_weight") else None
    u_ref = pf_t.numbers("u_ref", nu, None, "one per input")
    limits = pf_t.numbers("constraint_limits", None, None, "one per row of the model's constraints")
    soft = _soft(top.optional_table("soft", ("state_bounds", "constraints")))
    pf = _wrap("path_following", lambda: PathFollowingProblem(
        model=model, path=path, timing=timing, Q=Q, R=R, horizon=horizon, dt=dt, substeps=substeps, terminal_weight=P,
        u_ref=u_ref, v_ref=pf_t.number("v_ref", 0.0), projection_indices=idx,
        terminal_level=pf_t.number("terminal_level", None, positive=True),
        terminal_on_path=pf_t.boolean("terminal_on_path", False), corridor=corridor, speed_limit=speed_limit,
        terminal_braking=pf_t.number("terminal_braking", None, positive=True), constraint_limits=limits, soft=soft,
        **pf_extra))
    tr_t = top.table("tracking", ("speed", "t0", "Q", "R", "terminal_weight", "u_ref"))
    Qt = _weight("tracking.Q", tr_t.raw("Q"), ny, consts) if tr_t.has("Q") else _sub(Q, ny)
    Rt = _weight("tracking.R", tr_t.raw("R"), nu, consts) if tr_t.has("R") else _sub(R, nu)
    Pt = _weight("tracking.terminal_weight", tr_t.raw("terminal_weight"), ny, consts) if tr_t.has("terminal_weight") else None
    sched = _wrap("tracking", lambda: LinearSchedule(speed=tr_t.number("speed", positive=True), t0=tr_t.number("t0", 0.0)))
    tr = _wrap("tracking", lambda: TrackingProblem(
        model=model, path=path, schedule=sched, Q=Qt, R=Rt, horizon=horizon, dt=dt, substeps=substeps, terminal_weight=Pt,
        u_ref=tr_t.numbers("u_ref", nu, None, "one per input"), projection_indices=idx))
    run = _run_tables(top, model, dt if period is None else period, path.open_ended)
    solver = _solver(top.optional_table("solver", SOLVER_KEYS))
    plot = _plot(top.optional_table("plot", ("plane", "heading", "title", "file", "space", "output_names")), model, path)
    policy = _policy(top.optional_table("failure_policy", ("cold_start_after", "plan_steps", "safe_input")), model, dt)
    approach = _approach(top.optional_table("approach", APPROACH_KEYS), pf)
    return ProblemFile(name=name, description=description, model=model, path=path, timing=timing, path_following=pf,
                       tracking=tr, projection=proj, solver=solver, plot=plot, source=source, policy=policy,
                       input_delay=delay, control_period=period, approach=approach, estimation=estimation(top, model), **run)


def _control_period(ctl: _Table, dt: float, delay: int) -> float | None:
    """``[controller] control_period``: a divisor of dt (``None`` when absent), checked as the controller checks it."""
    if not ctl.has("control_period"):
        return None
    raw = ctl.number("control_period")
    period, ticks = _wrap("controller", lambda: control_ticks(raw, dt))
    if ticks > 1 and delay:
        raise ConfigurationError(f"controller.input_delay: expected 0 with control_period = {period:g} < dt = {dt:g} "
                                 f"(the dead time counts in intervals), got {delay}")
    return period


def _soft(t: _Table | None) -> SoftConstraints | None:
    """The :class:`~mpfc.SoftConstraints` of a ``[soft]`` table (None without one)."""
    if t is None:
        return None
    weights = {k: t.number(k, None, positive=True) for k in ("state_bounds", "constraints")}
    return None if all(w is None for w in weights.values()) else SoftConstraints(**weights)


#: The ``[approach]`` table's keys: :class:`~mpfc.ApproachMode`'s fields.
APPROACH_KEYS = ("kind", "heading", "angles", "joints", "relax", "switch_error", "switch_other", "end_margin",
                 "joint_speed", "connect_speed", "connect_radius", "stall_window", "stall_tolerance")


def _approach(t: _Table | None, problem: PathFollowingProblem) -> ApproachMode | None:
    """The ``[approach]`` table: :class:`~mpfc.ApproachMode`'s fields, checked against the path-following problem."""
    if t is None:
        return None
    ints: dict[str, Any] = {}
    for key in ("angles", "joints"):
        value = t.raw(key, [])
        if not isinstance(value, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in value):
            raise ConfigurationError(f"approach.{key}: expected an array of state indices, got {value!r}")
        ints[key] = tuple(value)
    numbers: dict[str, Any] = {k: t.number(k) for k in ("relax", "switch_error", "switch_other", "end_margin", "joint_speed",
                                        "connect_speed", "connect_radius", "stall_window", "stall_tolerance")
                             if t.has(k)}
    heading = t.integer("heading", None, minimum=0)
    kind = t.string("kind", None, choices=KINDS)
    mode = _wrap("approach", lambda: ApproachMode(kind=kind, heading=heading, **ints, **numbers))
    _wrap("approach", lambda: mode.problem(problem))  # the approach problem is well-posed: fail here, not in the loop
    return mode


def _policy(t: _Table | None, model: Model, dt: float) -> FailurePolicy:
    """The ``[failure_policy]`` table: :class:`~mpfc.FailurePolicy`'s fields, ``safe_input`` by name."""
    if t is None:
        return FailurePolicy()
    from mpfc.problem.viability import BrakingStop

    which = t.string("safe_input", "nearest_zero", choices=("nearest_zero", "brake"))
    safe = _wrap("failure_policy", lambda: BrakingStop(model, dt)) if which == "brake" else None
    return _wrap("failure_policy", lambda: FailurePolicy(
        cold_start_after=t.integer("cold_start_after", 3), plan_steps=t.integer("plan_steps", None, minimum=0),
        safe_input=safe))


_RUN_TABLES = ("simulation", "plant")


def with_run_tables(problem: ProblemFile, data: Mapping[str, Any]) -> ProblemFile:
    """``problem`` with the ``[simulation]`` and ``[plant]`` tables read from ``data``.

    A study whose cases differ only in these two tables (initial state, duration, plant
    mismatch, noise, disturbance) builds the problem once and reads only them per case; the
    other tables of ``data`` are not read (they must be those ``problem`` was built from).
    """
    top = _Table(dict(data), "", tuple(data), {})
    top.consts = _parameters(top.data)
    return dataclasses.replace(problem, **_run_tables(top, problem.model, problem.path_following.dt,
                                                          problem.path.open_ended))


def _run_tables(top: _Table, model: Model, dt: float, open_ended: bool = False) -> dict[str, Any]:
    sim = top.table("simulation", ("x0", "duration", "settle_time", "stop_at_end", "end_tolerance"))
    x0 = sim.numbers("x0", model.nx, what="one per state: " + ", ".join(model.state_names))
    if not np.isfinite(x0).all():
        raise ConfigurationError(f"simulation.x0: expected finite numbers, got {x0.tolist()}")
    duration = sim.number("duration", positive=True)
    if duration / dt > MAX_STEPS:
        raise ConfigurationError(f"simulation.duration: expected at most {MAX_STEPS} steps of controller.dt = {dt:g} s "
                                 f"(duration <= {MAX_STEPS * dt:g} s), got {duration:g} s = {duration / dt:.3g} steps")
    settle = sim.number("settle_time", 2.0)
    if settle < 0:
        raise ConfigurationError(f"simulation.settle_time: expected a non-negative number, got {settle}")
    stop, end_tol = sim.boolean("stop_at_end", not open_ended), sim.number("end_tolerance", 0.02, positive=True)
    if stop and open_ended:
        raise ConfigurationError("simulation.stop_at_end: expected false with path.laps = \"open\" (laps without an "
                                 "end: the run lasts its duration), got true")
    plant = _plant(top.optional_table("plant", ("params", "parameters", "noise", "disturbance", "seed", "input_delay",
                                                     "engine", "payload", "damping", "friction")),
                   top, model)
    return {"x0": x0, "duration": duration, "settle_time": settle, "stop_at_end": stop, "end_tolerance": end_tol,
            "plant": plant}


def _plant(t: _Table | None, top: _Table, model: Model) -> PlantSettings:
    """The ``[plant]`` table: the plant's own model parameters, measurement noise and disturbance."""
    if t is None:
        return PlantSettings()
    plant_model = None
    if t.has("params") or t.has("parameters"):
        mdata = dict(top.data["model"])
        if t.has("params"):
            if "catalogue" not in mdata:
                raise ConfigurationError("plant.params: only for a catalogue model (use plant.parameters for the "
                                         "constants of an expression model)")
            extra = t.raw("params")
            if not isinstance(extra, dict):
                raise ConfigurationError(f"plant.params: expected a table, got {_type_name(extra)} {extra!r}")
            mdata["params"] = {**mdata.get("params", {}), **extra}
        consts = top.consts
        if t.has("parameters"):
            extra = t.raw("parameters")
            if not isinstance(extra, dict):
                raise ConfigurationError(f"plant.parameters: expected a table, got {_type_name(extra)} {extra!r}")
            unknown = sorted(set(extra) - set(top.data.get("parameters", {})))
            if unknown:
                raise ConfigurationError(f"plant.parameters.{unknown[0]}: not a constant of [parameters] "
                                         f"(allowed: {', '.join(top.data.get('parameters', {})) or 'none'})")
            consts = _parameters({"parameters": {**top.data.get("parameters", {}), **extra}})
        plant_model = _wrap("plant", lambda: _model(_Table(mdata, "model", _MODEL_KEYS, consts)))
    noise = t.numbers("noise", model.nx, None, "one standard deviation per state: " + ", ".join(model.state_names))
    if noise is not None and not (np.isfinite(noise).all() and (noise >= 0).all()):
        raise ConfigurationError(f"plant.noise: expected finite non-negative numbers, got {noise.tolist()}")
    disturbance = None
    if t.has("disturbance"):
        if "t" in model.state_names:
            raise ConfigurationError("plant.disturbance: a state named t clashes with the time t of the disturbance")
        ts = ca.SX.sym("t")
        xs = [ca.SX.sym(n) for n in model.state_names]
        env = {**top.consts, "t": ts, **dict(zip(model.state_names, xs, strict=True))}
        d = expr.parse_vector(t.raw("disturbance"), env, name="plant.disturbance", size=model.nx)
        fn = ca.Function("d", [ts, ca.vertcat(*xs)], [d])
        disturbance = _Disturbance(fn)
    engine = t.string("engine", "model", choices=("model", "mujoco"))
    mismatch = {k: t.number(k) for k in ("payload", "damping", "friction") if t.has(k)}
    if engine != "mujoco" and mismatch:
        raise ConfigurationError(f"plant.{next(iter(mismatch))}: only with plant.engine = \"mujoco\"")
    if engine == "mujoco" and (model.params.get("kind") != "kinematic" or plant_model is not None
                               or disturbance is not None):
        raise ConfigurationError("plant.engine: \"mujoco\" expects a kinematic URDF model ([model] urdf = ...) "
                                 "without plant.params, plant.parameters or plant.disturbance")
    return PlantSettings(model=plant_model, noise=noise, disturbance=disturbance, seed=t.integer("seed", 0, minimum=0),
                         input_delay=t.integer("input_delay", 0, minimum=0, maximum=MAX_INPUT_DELAY), engine=engine,
                         mismatch=mismatch)


@dataclass(frozen=True)
class _Disturbance:
    """``d(t, x)`` of a ``plant.disturbance``: the parsed CasADi function called on CasADi symbols."""

    fn: ca.Function

    def __call__(self, t: Any, x: Any) -> Any:
        return self.fn(t, x)


_SEGMENT = re.compile(r"([A-Za-z_][\w-]*)((?:\[\d+\])*)$")


REMOVE = "(remove)"
"""An override's value that removes its key from the problem file (:func:`with_overrides`)."""


def with_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a problem file's ``data`` with values replaced by dotted keys.

    Parameters
    ----------
    data
        The parsed TOML tables of a problem file (as :func:`read` returns them).
    overrides
        ``{"model.params.wheelbase": 2.6, "simulation.x0[1]": 0.2, ...}``: each key is a path
        of table names and a final key, where ``name[i]`` picks entry ``i`` of an array.
        Missing tables and final keys are created (the result is validated by
        :func:`from_dict`, which names an unknown key); an index must exist. The value
        :data:`REMOVE` (the string ``"(remove)"``) deletes the key or table instead (it must exist).

    Returns
    -------
    dict
        A deep copy of ``data`` with the overrides applied (``data`` is not changed).

    Raises
    ------
    ConfigurationError
        If a key is malformed, walks through a value that is not a table, or indexes past the
        end of an array; the message starts with the key.
    """
    out = copy.deepcopy(dict(data))
    for key, value in overrides.items():
        if not isinstance(key, str) or not key:
            raise ConfigurationError(f"{key!r}: expected a dotted key such as 'model.params.wheelbase'")
        parts = key.split(".")
        node: Any = out
        for n, part in enumerate(parts):
            m = _SEGMENT.match(part)
            if m is None:
                raise ConfigurationError(f"{key}: {part!r} is not a key or key[index] (dotted keys such as "
                                         "'simulation.x0[1]')")
            name, idx = m.group(1), [int(i) for i in re.findall(r"\d+", m.group(2))]
            last = n == len(parts) - 1
            if not isinstance(node, dict):
                raise ConfigurationError(f"{key}: {'.'.join(parts[:n])} is not a table")
            if last and not idx:
                if isinstance(value, str) and value == REMOVE:
                    if name not in node:
                        raise ConfigurationError(f"{key}: not in the problem file, so there is nothing to remove")
                    del node[name]
                    break
                node[name] = copy.deepcopy(value)
                break
            if name not in node:
                if idx:
                    raise ConfigurationError(f"{key}: {'.'.join(parts[:n] + [name])} is not in the problem file, "
                                             "so it has no entry to replace")
                node[name] = {}
            if not idx:
                node = node[name]
                continue
            holder: Any = node
            slot: Any = name
            for j, i in enumerate(idx):
                arr = holder[slot]
                what = f"{name}{''.join(f'[{k}]' for k in idx[:j])}"
                if not isinstance(arr, list):
                    raise ConfigurationError(f"{key}: {what} is {_type_name(arr)}, not an array")
                if i >= len(arr):
                    raise ConfigurationError(f"{key}: index {i} is past the end of {what} ({len(arr)} entries)")
                holder, slot = arr, i
            if last:
                holder[slot] = copy.deepcopy(value)
            else:
                node = holder[slot]
    return out


def _sub(W: np.ndarray, n: int) -> np.ndarray:
    M = np.diag(W) if W.ndim == 1 else W
    return M[:n, :n]


def _solver(t: _Table | None) -> SolverOptions:
    """The ``[solver]`` table: :class:`~mpfc.SolverOptions` from its flat keys
    (:func:`~mpfc.solvers.options.options_from_keys`), checked by it."""
    if t is None:
        return SolverOptions()
    kw: dict[str, Any] = {}
    for k, v in t.data.items():
        if k == "raw":
            if not isinstance(v, dict) or not all(isinstance(x, (str, int, float)) for x in v.values()):
                raise ConfigurationError(f"solver.raw: expected a table of solver options (strings or numbers), got {v!r}")
        elif not isinstance(v, (str, int, float, bool)):
            raise ConfigurationError(f"solver.{k}: expected a number, string or boolean, got {_type_name(v)} {v!r}")
        elif k in ("max_iter", "first_max_iter", "rti_iterations", "ipm_iterations"):  # a cap on the file's loops
            t.integer(k, maximum=MAX_ITERATIONS)
        kw[k] = dict(v) if isinstance(v, dict) else v
    return _wrap("solver", lambda: options_from_keys(kw, name="solver"))


def _plot(t: _Table | None, model: Model, path: Path) -> PlotSettings:
    space_default = "output" if model.output is not None else "state"
    if t is None:
        return PlotSettings(space=space_default)
    space = t.string("space", space_default, choices=("output", "state"))
    plane = t.raw("plane", [0, 1])
    limit = min(path.dim, model.nx) if space == "state" else path.dim
    if (not isinstance(plane, list) or len(plane) != 2 or not all(isinstance(i, int) and not isinstance(i, bool) for i in plane)
            or plane[0] == plane[1] or not all(0 <= i < limit for i in plane)):
        raise ConfigurationError(f"plot.plane: expected two distinct component indices in 0..{limit - 1}, got {plane!r}")
    heading = t.integer("heading", None, minimum=0)
    hmax = model.nx if space == "state" else path.dim
    if heading is not None and heading >= hmax:
        raise ConfigurationError(f"plot.heading: expected an index in 0..{hmax - 1}, got {heading}")
    file = t.string("file", "figure.png")
    if FilePath(file).name != file or not file.endswith((".png", ".pdf", ".svg")):
        raise ConfigurationError(f"plot.file: expected a plain file name ending in .png, .pdf or .svg, got {file!r}")
    names = t.raw("output_names", None)
    if names is not None:
        if space != "output":
            raise ConfigurationError("plot.output_names: only with plot.space = \"output\"")
        if not isinstance(names, list) or len(names) != model.ny or not all(isinstance(n, str) for n in names):
            raise ConfigurationError(f"plot.output_names: expected {model.ny} strings (one per output), got {names!r}")
        names = tuple(names)
    return PlotSettings(plane=(plane[0], plane[1]), heading=heading, title=t.string("title", None), file=file,
                        space=space, output_names=names)


# -- entry points ---------------------------------------------------------------------------------
def loads(text: str, *, base_dir: str | FilePath = ".", source: FilePath | None = None) -> ProblemFile:
    """Parse TOML ``text`` (see the module docstring for the format)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        where = str(source) if source is not None else "the problem text"
        raise ConfigurationError(f"file: expected valid TOML, got {exc} in {where}") from exc
    return from_dict(data, base_dir=base_dir, source=source)


def read(file: str | FilePath, *, what: str = "problem file") -> dict[str, Any]:
    """The parsed TOML tables of a file, unchecked (``what`` names the file in errors)."""
    f = FilePath(file)
    try:
        text = f.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigurationError(f"{what}: cannot read {str(f)!r} ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigurationError(f"{what}: expected UTF-8 text, got other bytes in {str(f)!r}") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"file: expected valid TOML, got {exc} in {f}") from exc


def load(file: str | FilePath) -> ProblemFile:
    """Read a problem file; ``file = ...`` entries in it are relative to its directory."""
    f = FilePath(file)
    return from_dict(read(f), base_dir=f.parent, source=f)


def __getattr__(name: str) -> Any:
    """``run``, deprecated here: a problem file's closed loops are run by :func:`mpfc.scenario.run_problem`."""
    if name == "run":
        import importlib

        from mpfc._moved import warn_moved

        warn_moved("mpfc.files.problem_file.run", "mpfc.scenario.run_problem")
        # the deprecated name only: this layer does not run closed loops (mpfc.scenario, above it, does)
        return importlib.import_module("mpfc.scenario").run_problem
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
