"""mpfc: nonlinear model predictive path-following control (Faulwasser & Findeisen).

Data flows one way: :class:`Model` -> :class:`Path` -> :class:`TimingLaw` ->
:class:`PathFollowingProblem` -> :class:`Controller` -> :func:`simulate` ->
:class:`SimulationResult` -> :mod:`mpfc.plot` / CLI.
"""

from . import approach, config, expr, faults, frame, guard, policy, segments, soft, splines, study
from .approach import Approach, ApproachMode
from .controller import Controller, ControlStep
from .corridor import Corridor, SpeedLimit
from .errors import ConfigurationError, MPFCError, MPFCWarning, PathError, PathWarning, SolverError, TimingLawError
from .faults import Fault
from .model import Model
from .parameters import ParameterLayout
from .paths import Path, PathData
from .policy import FailurePolicy
from .problem import LinearSchedule, PathFollowingProblem, TrackingProblem
from .projection import Projector
from .result import SimulationResult
from .simulate import Plant, simulate
from .soft import SoftConstraints
from .solvers import SolverOptions, SolverStatus
from .stability import (
    CheckResult,
    ConditionRow,
    NotStabilizableError,
    StabilityReport,
    TerminalDesignError,
    check_stability,
    design_terminal,
)
from .timing import FirstOrderTiming, IntegratorTiming, TimingLaw
from .transcription import MultipleShooting

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "Model",
    "Path",
    "PathData",
    "ParameterLayout",
    "TimingLaw",
    "FirstOrderTiming",
    "IntegratorTiming",
    "PathFollowingProblem",
    "TrackingProblem",
    "LinearSchedule",
    "MultipleShooting",
    "Projector",
    "Controller",
    "ControlStep",
    "SolverOptions",
    "SolverStatus",
    "Plant",
    "simulate",
    "SimulationResult",
    "MPFCError",
    "MPFCWarning",
    "PathWarning",
    "ConfigurationError",
    "PathError",
    "TimingLawError",
    "SolverError",
    "check_stability",
    "design_terminal",
    "StabilityReport",
    "ConditionRow",
    "CheckResult",
    "NotStabilizableError",
    "TerminalDesignError",
    "splines",
    "segments",
    "config",
    "expr",
    "study",
    "frame",
    "Corridor",
    "SpeedLimit",
    "Fault",
    "FailurePolicy",
    "SoftConstraints",
    "faults",
    "guard",
    "policy",
    "soft",
    "approach",
    "Approach",
    "ApproachMode",
]
