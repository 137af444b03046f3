"""The controller and what keeps it safe: one step is measurement in, input out (eq. (9)).

- :mod:`~mpfc.control.controller`: :class:`Controller` (prepare / feedback / step),
- :mod:`~mpfc.control.guard`: every number checked before a solver call,
- :mod:`~mpfc.control.policy`: what is applied when a solve fails,
- :mod:`~mpfc.control.faults`: injected solver faults (for reliability tests),
- :mod:`~mpfc.control.approach`: getting a far or resting start onto the path.
"""

from mpfc.control.approach import Approach, ApproachMode
from mpfc.control.controller import Controller, ControlStep
from mpfc.control.faults import Fault
from mpfc.control.policy import FailurePolicy

__all__ = ["Controller", "ControlStep", "FailurePolicy", "Fault", "Approach", "ApproachMode"]
