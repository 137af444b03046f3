"""How a closed loop is run and measured: :class:`SimulationOptions`, the options record of :func:`mpfc.simulate`.

:func:`mpfc.simulate` takes what is simulated (the controller, x0, ``duration``, the plant, the
approach mode) and whether the loop stops at the path's end; everything else about the run is
one frozen, validated record, grouped by concern: the metrics' windows, the sensor between the
plant and the controller, the actuator's delay, a disturbance of the nominal plant, and the
progress bar.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError

__all__ = ["SimulationOptions"]


@dataclass(frozen=True, eq=False)
class SimulationOptions:
    """The options of one closed loop (:func:`mpfc.simulate`); every field is checked when it is made.

    Parameters
    ----------
    settle_time
        Metrics: the path-error metrics are taken over t >= settle_time (s).
    end_tolerance
        Metrics and stop: the distance from the path's end that counts as having reached it
        (and, for path following, of theta from theta_end).
    stall_time, stall_tolerance
        Metrics, path following only: the loop is reported *stalled*
        (``SimulationResult.stalled_at``) at the first t_k >= ``stall_time`` at which theta and
        the path error have both changed by less than ``stall_tolerance`` over the last
        ``stall_time`` seconds while the output is farther than ``end_tolerance`` from the
        path's end. ``stall_time = None``: no check.
    measurement_noise, rng
        Sensor: standard deviations (one per state) of Gaussian noise added to the state the
        controller measures, drawn from ``rng`` (a :class:`numpy.random.Generator`, required
        with the noise); the recorded ``x`` and path errors are the plant's true ones.
    measurement
        Sensor: ``measurement(t, x) -> x_measured``, what the controller is given instead of
        the plant state (a faulty sensor); the noise is added on top of it.
    input_delay
        Actuator: steps by which the applied input lags the controller's (the first steps
        apply the input nearest zero).
    disturbance
        Plant: ``d(t, x)`` added to the state derivative of a plant that ``simulate`` builds
        (a :class:`~mpfc.Model` or ``None`` as ``plant``); a :class:`~mpfc.Plant` carries its own.
    progress
        Show a progress bar on stderr.
    """

    settle_time: float = 2.0
    end_tolerance: float = 0.02
    stall_time: float | None = 3.0
    stall_tolerance: float = 1e-3
    measurement_noise: Any = None
    rng: np.random.Generator | None = None
    measurement: Callable[[float, np.ndarray], Any] | None = None
    input_delay: int = 0
    disturbance: Callable[[Any, Any], Any] | None = None
    progress: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "settle_time", val.scalar("settle_time", self.settle_time, nonnegative=True))
        set_(self, "end_tolerance", val.scalar("end_tolerance", self.end_tolerance, positive=True))
        if self.stall_time is not None:
            set_(self, "stall_time", val.scalar("stall_time", self.stall_time, positive=True))
        set_(self, "stall_tolerance", val.scalar("stall_tolerance", self.stall_tolerance, positive=True))
        set_(self, "input_delay", val.integer("input_delay", self.input_delay, minimum=0))
        if self.measurement is not None and not callable(self.measurement):
            raise ConfigurationError(f"measurement: expected a function measurement(t, x) -> x, got {self.measurement!r}")
        if self.disturbance is not None and not callable(self.disturbance):
            raise ConfigurationError(f"disturbance: expected a function d(t, x), got {self.disturbance!r}")
        if self.rng is not None and not isinstance(self.rng, np.random.Generator):
            raise ConfigurationError(f"rng: expected a numpy.random.Generator, got {type(self.rng).__name__}")
        if self.measurement_noise is not None and self.rng is None:
            raise ConfigurationError("measurement_noise: expected rng = a numpy.random.Generator with it (the noise's "
                                     "stream), got rng = None")
        if not isinstance(self.progress, bool):
            raise ConfigurationError(f"progress: expected True or False, got {self.progress!r}")

    def noise(self, nx: int) -> np.ndarray | None:
        """The noise's standard deviations checked against ``nx`` states (``None`` without noise)."""
        if self.measurement_noise is None:
            return None
        noise = val.vector("measurement_noise", self.measurement_noise, nx)
        if (noise < 0).any():
            raise ConfigurationError(f"measurement_noise: expected non-negative standard deviations, got {noise.tolist()}")
        return noise
