"""The controller and what keeps it safe: one step is measurement in, input out (eq. (9)).

- :mod:`~mpfc.control.controller`: :class:`Controller` (prepare / feedback / step),
- :mod:`~mpfc.control.step`: :class:`ControlStep`, the record of one step, and its predictions,
- :mod:`~mpfc.control.projection`: the projection (8a) of each measurement as compiled code,
- :mod:`~mpfc.control.delay`: the state a known dead time ahead (``input_delay``),
- :mod:`~mpfc.control.rebuild`: whether a change of the problem needs new code (``update``),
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
