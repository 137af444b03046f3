"""What is to be solved: the model, the timing law and the path-following problem.

- :mod:`~mpfc.problem.model`: :class:`Model`, x' = f(x, u) with output h(x) and bounds,
- :mod:`~mpfc.problem.timing`: timing laws theta' = g(theta, v),
- :mod:`~mpfc.problem.problems`: :class:`PathFollowingProblem`, the OCP (5)-(8) as a frozen,
  validated description,
- :mod:`~mpfc.problem.tracking`: :class:`TrackingProblem`, the paper's baseline, and its schedule,
- :mod:`~mpfc.problem.augmented`: the OCP on z = (x, theta) both reduce to, and their shared builders,
- :mod:`~mpfc.problem.concerns`: a path-following problem's fields read by concern (cost,
  terminal ingredients, constraints, error measure, discretization),
- :mod:`~mpfc.problem.parameters`: the parameter vector of the generated code,
- :mod:`~mpfc.problem.soft`: soft constraints (exact L1 penalties),
- :mod:`~mpfc.problem.viability`: braking sets of chains of integrators.
"""

from mpfc.problem.model import Model
from mpfc.problem.parameters import ParameterLayout
from mpfc.problem.problems import PathFollowingProblem
from mpfc.problem.soft import SoftConstraints
from mpfc.problem.timing import FirstOrderTiming, IntegratorTiming, LapTiming, TimingLaw
from mpfc.problem.tracking import LinearSchedule, TrackingProblem

__all__ = ["Model", "TimingLaw", "FirstOrderTiming", "IntegratorTiming", "LapTiming", "PathFollowingProblem", "TrackingProblem",
           "LinearSchedule", "ParameterLayout", "SoftConstraints"]
