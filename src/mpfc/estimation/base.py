"""What every estimator of mpfc does: the protocol, its step record and its status.

An estimator turns the plant's measurements y_k (and the inputs u_{k-1} it was given) into an
estimate (x_hat, d_hat) of the state and the disturbance of its :class:`~mpfc.estimation.
disturbance.AugmentedModel`. Each one follows :class:`Estimator`:

- ``reset(x0_hat, d0_hat=None)`` starts anew from a prior estimate (d0_hat default 0);
- ``update(y, u)`` is one sample: predict over the last interval with the input ``u`` that
  acted on the plant (``None`` at the first sample after ``reset``: no prediction), then
  correct with the measurement ``y``; it never raises on bad numbers;
- ``predict_only(u, message)`` is the fallback: the prediction without a correction.

The fallback rule is the same for all: a measurement with a non-finite entry is not used
(``update`` returns ``predict_only``'s step, status :attr:`EstimatorStatus.PREDICTED`); a
correction whose numbers come out non-finite is dropped for the prediction, with the
covariance reset to its initial value (:attr:`EstimatorStatus.FAILED`); a prediction that is
itself non-finite keeps the last good estimate (also ``FAILED``). Every step says which.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["AugmentedSizes", "EstimateStep", "Estimator", "EstimatorStatus"]


class EstimatorStatus(str, enum.Enum):
    """How an estimator's step went."""

    CORRECTED = "corrected"
    """The prediction was corrected by the measurement."""
    PREDICTED = "predicted"
    """The measurement was not used (not finite, or asked for): the estimate is the prediction."""
    FAILED = "failed"
    """The filter's numbers became non-finite: the estimate is the prediction (or, when that failed
    too, the last good estimate) and the covariance was reset."""
    FALLBACK = "fallback"
    """An estimator's own solve failed (the moving-horizon estimator's window problem): the estimate
    is its fallback's, the EKF beside it; the message says why."""

    @property
    def ok(self) -> bool:
        """Whether the measurement was used."""
        return self is EstimatorStatus.CORRECTED


@dataclass(frozen=True, eq=False)
class EstimateStep:
    """One step of an estimator.

    Attributes
    ----------
    x_hat, d_hat
        The estimate of the state (nx) and of the disturbance (nd; empty without one) after
        the step: what the controller is given.
    status
        :class:`EstimatorStatus`.
    message
        Why a step was not :attr:`~EstimatorStatus.CORRECTED` ('' if it was).
    covariance
        The estimate's covariance ((nx + nd) x (nx + nd)), or ``None`` for an estimator without one.
    time
        Wall time of the step (s): from the measurement's entry to the estimate's return.
    """

    x_hat: np.ndarray
    d_hat: np.ndarray
    status: EstimatorStatus
    message: str
    covariance: np.ndarray | None
    time: float


@runtime_checkable
class Estimator(Protocol):
    """The protocol of mpfc's estimators (the module's docstring gives the fallback rule)."""

    @property
    def nx(self) -> int:
        """Number of states estimated."""
        ...

    @property
    def nd(self) -> int:
        """Number of disturbances estimated."""
        ...

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        """The disturbances' names: the controller model's declared parameters they are written to."""
        ...

    def reset(self, x0_hat: Any, d0_hat: Any = None) -> None:
        """Start anew from the prior estimate (x0_hat, d0_hat) of the first sample (d0_hat default 0)."""
        ...

    def update(self, y: Any, u: Any = None) -> EstimateStep:
        """One sample: predict with ``u`` (the input that acted over the last interval; ``None``
        at the first sample: no prediction), then correct with the measurement ``y``."""
        ...

    def predict_only(self, u: Any = None, message: str = "") -> EstimateStep:
        """The prediction with ``u`` without a correction (status PREDICTED, ``message`` why)."""
        ...


class AugmentedSizes:
    """The sizes and disturbance names an estimator on an augmented model (its ``augmented``
    attribute, an :class:`~mpfc.estimation.disturbance.AugmentedModel`) reports."""

    augmented: Any

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.augmented.nx

    @property
    def nd(self) -> int:
        """Number of disturbances."""
        return self.augmented.nd

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        """The disturbances' names (the controller model's parameters ``d_<target>``)."""
        return self.augmented.names
