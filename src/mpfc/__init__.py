"""mpfc: nonlinear model predictive path-following control (Faulwasser & Findeisen).

Data flows one way, and the subpackages are its layers (each imports only from those
before it in this list):

``paths``  r(theta), projection (8a), frame, corridors  ->
``problem``  model, timing law, :class:`PathFollowingProblem`  ->
``models``  the model catalogue  ->
``ocp``  transcription and code generation  ->
``solvers``  the back-ends  ->
``control``  :class:`Controller`, guard, policy, approach  ->
``sim``  :class:`Plant`, :func:`simulate`, :class:`SimulationResult`  ->
``analysis``  Theorem 1, figures, animations  ->
``files``  problem files  ->  ``scenario``  a problem file's closed loop  ->
``studies``, ``stress``, ``deploy``, ``bench``  ->  ``cli``.

This module is the public API: what every example uses. ``import mpfc`` loads neither
the studies engine, Dask, Matplotlib nor SciPy.
"""

from typing import Any

from mpfc import _moved
from mpfc._version import __version__
from mpfc.analysis.stability import (
    CheckResult,
    NotStabilizableError,
    StabilityReport,
    TerminalDesignError,
    check_stability,
    design_terminal,
)
from mpfc.control import Approach, ApproachMode, Controller, ControlStep, FailurePolicy, Fault
from mpfc.errors import ConfigurationError, MPFCError, MPFCWarning, PathError, PathWarning, SolverError, TimingLawError
from mpfc.ocp import MultipleShooting
from mpfc.paths import Corridor, Path, PathData, Projector, SpeedLimit, polyline, sample_path, waypoint_path
from mpfc.problem import (
    FirstOrderTiming,
    IntegratorTiming,
    LapTiming,
    LinearSchedule,
    Model,
    ParameterLayout,
    PathFollowingProblem,
    SoftConstraints,
    TimingLaw,
    TrackingProblem,
)
from mpfc.sim import Plant, SimulationOptions, SimulationResult, simulate
from mpfc.solvers import SolverOptions, SolverStatus

_moved.install()

__all__ = [
    "__version__",
    # describe
    "Model",
    "Path",
    "PathData",
    "waypoint_path",
    "sample_path",
    "polyline",
    "ParameterLayout",
    "TimingLaw",
    "FirstOrderTiming",
    "IntegratorTiming",
    "LapTiming",
    "PathFollowingProblem",
    "TrackingProblem",
    "LinearSchedule",
    "Corridor",
    "SpeedLimit",
    "SoftConstraints",
    "Projector",
    # compile and run
    "MultipleShooting",
    "SolverOptions",
    "SolverStatus",
    "Controller",
    "ControlStep",
    "FailurePolicy",
    "Fault",
    "Approach",
    "ApproachMode",
    "Plant",
    "simulate",
    "SimulationOptions",
    "SimulationResult",
    # check
    "check_stability",
    "design_terminal",
    "StabilityReport",
    "CheckResult",
    "NotStabilizableError",
    "TerminalDesignError",
    # errors
    "MPFCError",
    "MPFCWarning",
    "PathWarning",
    "ConfigurationError",
    "PathError",
    "TimingLawError",
    "SolverError",
]

# Names the package root used to export, now at home in their layer.
_OLD_ROOT_NAMES = {
    "ConditionRow": ("mpfc.analysis.stability", "ConditionRow"),
    **{name: (new, None) for name, new in (
        ("config", "mpfc.files.problem_file"), ("study", "mpfc.studies.study"), ("expr", "mpfc.files.expressions"),
        ("splines", "mpfc.paths.splines"), ("segments", "mpfc.paths.segments"), ("frame", "mpfc.paths.frame"),
        ("faults", "mpfc.control.faults"), ("guard", "mpfc.control.guard"), ("policy", "mpfc.control.policy"),
        ("approach", "mpfc.control.approach"), ("soft", "mpfc.problem.soft"))},
}


def __getattr__(name: str) -> Any:
    if name not in _OLD_ROOT_NAMES:
        raise AttributeError(f"module 'mpfc' has no attribute {name!r}")
    import importlib

    module, attr = _OLD_ROOT_NAMES[name]
    _moved.warn_moved(f"mpfc.{name}", module if attr is None else f"{module}.{attr}")
    found = importlib.import_module(module)
    return found if attr is None else getattr(found, attr)
