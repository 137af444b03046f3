"""A closed loop's estimation: what is measured, which disturbance is modelled, which estimator.

:class:`Estimation` is a record of the closed loop, not of the problem: a
:class:`~mpfc.PathFollowingProblem` stays the description of an optimal control problem (the
same problem runs with and without estimation, on the same plants), and an estimator is about
the plant's sensors, which the OCP does not see. What the OCP does see is the disturbance: the
controller predicts with :meth:`Estimation.problem`, the problem whose model carries d as
declared parameters (``d_<target>``, default 0) that the closed loop sets to the estimate at
every step, without a rebuild.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mpfc.errors import ConfigurationError
from mpfc.estimation.disturbance import AugmentedModel, DetectabilityReport, DisturbanceModel, check_detectable
from mpfc.estimation.ekf import EKFSettings, ExtendedKalmanFilter
from mpfc.estimation.measurement import Measurement
from mpfc.estimation.mhe import MheSettings, MovingHorizonEstimator
from mpfc.problem.model import Model

__all__ = ["ESTIMATOR_KINDS", "Estimation"]

ESTIMATOR_KINDS = ("ekf", "mhe")
"""The estimators a closed loop can run."""


@dataclass(frozen=True, eq=False)
class Estimation:
    """The estimation of a closed loop (see the module's docstring).

    Parameters
    ----------
    measurement
        What the plant's sensors report (:class:`~mpfc.estimation.measurement.Measurement`).
    disturbance
        The disturbance model of the prediction (:class:`~mpfc.estimation.disturbance.DisturbanceModel`),
        or ``None`` for a state estimator without one (no offset-free prediction).
    kind
        The estimator: ``"ekf"`` (:class:`~mpfc.estimation.ekf.ExtendedKalmanFilter`) or ``"mhe"``
        (:class:`~mpfc.estimation.mhe.MovingHorizonEstimator`).
    settings
        The estimator's noise model (:class:`~mpfc.estimation.ekf.EKFSettings`; the MHE's too).
    check
        Run the detectability test (:func:`~mpfc.estimation.disturbance.check_detectable`) on a
        nominal trajectory before the loop (where the runner has one).
    mhe
        The moving-horizon estimator's window, arrival cost, bounds and back-end
        (:class:`~mpfc.estimation.mhe.MheSettings`; read with ``kind="mhe"`` only).
    """

    measurement: Measurement
    disturbance: DisturbanceModel | None = None
    kind: str = "ekf"
    settings: EKFSettings = field(default_factory=EKFSettings)
    check: bool = True
    mhe: MheSettings = field(default_factory=MheSettings)

    def __post_init__(self) -> None:
        if not isinstance(self.measurement, Measurement):
            raise ConfigurationError(f"measurement: expected an mpfc.estimation.Measurement, got "
                                     f"{type(self.measurement).__name__}")
        if self.disturbance is not None and not isinstance(self.disturbance, DisturbanceModel):
            raise ConfigurationError(f"disturbance: expected a DisturbanceModel or None, got "
                                     f"{type(self.disturbance).__name__}")
        if self.kind not in ESTIMATOR_KINDS:
            raise ConfigurationError(f"estimator.kind: expected one of {list(ESTIMATOR_KINDS)}, got {self.kind!r}")
        if not isinstance(self.settings, EKFSettings):
            raise ConfigurationError(f"settings: expected EKFSettings, got {type(self.settings).__name__}")
        if not isinstance(self.mhe, MheSettings):
            raise ConfigurationError(f"mhe: expected MheSettings, got {type(self.mhe).__name__}")

    def augmented(self, model: Model) -> AugmentedModel:
        """``model`` augmented with the disturbance and measured by the measurement."""
        if self.disturbance is None:
            if self.measurement.nx != model.nx:
                raise ConfigurationError(f"measurement: expected a function of the model's {model.nx} states, "
                                         f"got one of {self.measurement.nx}")
            return AugmentedModel.plain(model, self.measurement)
        return self.disturbance.augment(model, self.measurement)

    def problem(self, problem: Any) -> Any:
        """``problem`` with the model the controller predicts with (d as its parameters; ``problem``
        itself when d does not enter the dynamics)."""
        aug = self.augmented(problem.model)
        return problem.replace(model=aug.controller_model) if aug.in_dynamics else problem

    def estimator(self, problem: Any, *, cache_dir: str | None = None) -> ExtendedKalmanFilter | MovingHorizonEstimator:
        """The estimator of the nominal ``problem``'s model (not :meth:`problem`'s: its d would be there
        twice), at its dt and substeps."""
        if self.kind == "mhe":
            return MovingHorizonEstimator(self.augmented(problem.model), dt=problem.dt, substeps=problem.substeps,
                                          settings=self.mhe, ekf=self.settings, cache_dir=cache_dir)
        return ExtendedKalmanFilter(self.augmented(problem.model), dt=problem.dt,
                                    substeps=problem.substeps, settings=self.settings, cache_dir=cache_dir)

    def detectability(self, model: Model, x: Any, u: Any, *, dt: float, substeps: int) -> DetectabilityReport:
        """The detectability test at the points (x, u) of a nominal trajectory (raises when it fails)."""
        return check_detectable(self.augmented(model), x, u, dt=dt, substeps=substeps)

