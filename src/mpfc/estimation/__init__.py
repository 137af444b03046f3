"""State and disturbance estimation: real plants measure outputs, not states, and differ from their model.

Between the closed loop (:mod:`mpfc.sim`, which feeds an estimator the plant's measurements and
the controller its estimate) and the controller (:mod:`mpfc.control`, which does not know
estimators exist: it predicts from the state it is given, with the disturbance as its model's
run-time parameters):

- :mod:`~mpfc.estimation.measurement`: :class:`Measurement`, y = m(x) and its noise;
- :mod:`~mpfc.estimation.disturbance`: :class:`DisturbanceModel` (input, state or output),
  the :class:`AugmentedModel` (x, d) with d' = 0 and the detectability test along the path;
- :mod:`~mpfc.estimation.base`: the :class:`Estimator` protocol, :class:`EstimateStep`,
  :class:`EstimatorStatus` and the fallback rule;
- :mod:`~mpfc.estimation.ekf`: the :class:`ExtendedKalmanFilter`;
- :mod:`~mpfc.estimation.mhe`: the :class:`MovingHorizonEstimator` (its EKF beside it);
- :mod:`~mpfc.estimation.setup`: :class:`Estimation`, the closed loop's record of all of it.
"""

from mpfc.estimation.base import EstimateStep, Estimator, EstimatorStatus
from mpfc.estimation.disturbance import (
    DISTURBANCE_KINDS,
    AugmentedModel,
    DetectabilityReport,
    DisturbanceModel,
    check_detectable,
    moving_points,
)
from mpfc.estimation.ekf import EKFSettings, ExtendedKalmanFilter, NoiseCovariances
from mpfc.estimation.measurement import Measurement
from mpfc.estimation.mhe import MheSettings, MovingHorizonEstimator
from mpfc.estimation.setup import ESTIMATOR_KINDS, Estimation

__all__ = [
    "AugmentedModel",
    "DISTURBANCE_KINDS",
    "DetectabilityReport",
    "DisturbanceModel",
    "EKFSettings",
    "ESTIMATOR_KINDS",
    "EstimateStep",
    "Estimation",
    "Estimator",
    "EstimatorStatus",
    "ExtendedKalmanFilter",
    "Measurement",
    "MheSettings",
    "MovingHorizonEstimator",
    "NoiseCovariances",
    "check_detectable",
    "moving_points",
]
