"""The closed loop: a plant, the loop that runs controller and plant, and its result.

- :mod:`~mpfc.sim.simulate`: :class:`Plant` and :func:`simulate`,
- :mod:`~mpfc.sim.options`: :class:`SimulationOptions`, how a closed loop is run and measured,
- :mod:`~mpfc.sim.result`: :class:`SimulationResult` (immutable, time-major arrays),
- :mod:`~mpfc.sim.summary`: :class:`RunSummary`, a run's metrics as one typed record,
- :mod:`~mpfc.sim.certificate`: the value function's decrease along a closed loop.
"""

from mpfc.sim.options import SimulationOptions
from mpfc.sim.result import SimulationResult
from mpfc.sim.simulate import Plant, simulate
from mpfc.sim.summary import RunSummary

__all__ = ["Plant", "simulate", "SimulationOptions", "SimulationResult", "RunSummary"]
