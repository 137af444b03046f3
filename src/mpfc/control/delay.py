"""Dead-time compensation: the state a known number of steps after the measurement.

A plant that applies each input ``d`` steps after it was sent (an actuator bus with a sample of
latency, say) is controlled at the state it will be in when the input acts: the controller's
own model (RK4, the problem's substeps) run over the ``d`` inputs sent that the plant has not
applied yet. :class:`DelayPredictor` keeps those inputs and makes that prediction, one compiled
call per feedback (the ``d`` model steps folded into one function, called in place).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from mpfc.control.policy import nearest_zero
from mpfc.errors import ConfigurationError
from mpfc.ocp.codegen import InPlaceCall
from mpfc.problem.model import Model, model_step

__all__ = ["DelayPredictor", "PREDICTED_FIELD"]

PREDICTED_FIELD = "x (predicted over input_delay)"
"""The name the input guard gives a predicted state (a measurement is ``"x"``)."""


class DelayPredictor:
    """The inputs in flight of a plant with an input delay of ``steps`` samples and the state
    they lead to.

    Parameters
    ----------
    steps
        The dead time d in samples (>= 1).
    dt, substeps
        The problem's sampling time (s) and RK4 substeps per sample.
    """

    def __init__(self, steps: int, dt: float, substeps: int) -> None:
        self.steps = int(steps)
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.in_flight: list[np.ndarray] = []
        self._model: Model | None = None  # the model whose d-step prediction _call is
        self._call: InPlaceCall | None = None

    def reset(self, model: Model, in_flight: Sequence[Any] | None = None) -> None:
        """Start anew: ``in_flight`` are the d inputs already sent, oldest first (default: d
        times the admissible input nearest zero, what :func:`~mpfc.simulate` applies first)."""
        self.in_flight = [nearest_zero(model.u_lb, model.u_ub)] * self.steps
        if in_flight is not None:
            rows = [np.asarray(u, dtype=float).reshape(-1) for u in in_flight]
            if len(rows) != self.steps or any(r.size != model.nu or not np.isfinite(r).all() for r in rows):
                raise ConfigurationError(f"in_flight: expected {self.steps} finite inputs of {model.nu} entries "
                                         f"(input_delay), got {[r.tolist() for r in rows]}")
            self.in_flight = rows

    def ahead(self, model: Model, x: np.ndarray, t: float, p: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """The state ``steps`` samples after the finite measurement ``x`` (at time ``t``) under
        the inputs in flight, and the time then; ``p``: the values of the model's declared
        parameters to predict with (default: the model's own; the controller passes the
        run-time values of :meth:`~mpfc.Controller.set_parameters`)."""
        if self._model is not model:  # built again after update(parameters=...), which makes a new model
            # d model steps as one SX function (x, [u_1 .. u_d], p) -> x_d, called in place: one
            # Python call per feedback, not d calls with their DM conversions
            step = model_step(model, self.dt, self.substeps, parametric=True)
            xs, us = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu * self.steps)
            ps = ca.SX.sym("p", len(model.parameter_names))
            z = xs
            for j in range(self.steps):
                z = step(z, us[j * model.nu:(j + 1) * model.nu], ps)
            self._call, self._model = InPlaceCall(ca.Function("mpfc_delay", [xs, us, ps], [z])), model
        call = self._call
        assert call is not None
        call.args[0][:] = x
        np.concatenate(self.in_flight, out=call.args[1])
        call.args[2][:] = model.parameter_values if p is None else p
        call.call()
        return call.res[0].copy(), t + self.steps * self.dt

    def sent(self, u: np.ndarray) -> None:
        """Record the input just sent: the oldest in flight is the plant's now."""
        self.in_flight = [*self.in_flight[1:], u]
