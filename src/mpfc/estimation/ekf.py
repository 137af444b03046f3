"""The discrete extended Kalman filter on the augmented model (x, d), d' = 0.

Prediction with the model's RK4 step over one sampling interval (the integrator and substeps
of the controller's OCP, :meth:`AugmentedModel.step <mpfc.estimation.disturbance.AugmentedModel.step>`)
and its exact Jacobian A = dF/d(x, d) by CasADi; correction with the measurement's exact
Jacobian C = dm/d(x, d), the gain K = P C' (C P C' + R)^-1 and Joseph's form of the covariance
update (P stays symmetric positive semidefinite in floating point). The predict, correct and
predict-then-correct steps are three CasADi functions compiled into one library like the
controller's (:func:`mpfc.ocp.codegen.build_functions`: cached by a hash, interpreted without a
C compiler) and called in place: one call per sample. The noise covariances Q and R are inputs
of those functions, so :meth:`ExtendedKalmanFilter.tune` changes them without a build.

The prediction needs no measurement: :meth:`ExtendedKalmanFilter.prepare` makes it once the
input is known (in the closed loop's preparation, while the plant moves), and the next
:meth:`~ExtendedKalmanFilter.update` with that input only corrects: measurement to estimate is
then one correction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.estimation.base import AugmentedSizes, EstimateStep, EstimatorStatus
from mpfc.estimation.disturbance import AugmentedModel
from mpfc.ocp.codegen import DEFAULT_OPTIMIZATION, InPlaceCall, build_functions

__all__ = ["EKFSettings", "ExtendedKalmanFilter", "NoiseCovariances"]

INPUT_NOISE = 0.0
"""The default input noise of :class:`EKFSettings`, as a fraction of each bounded input's range."""

_MIN_STD = 1e-6
"""The smallest measurement standard deviation R is made from: a noise-free sensor (0) would make
C P C' + R singular wherever P is."""


@dataclass(frozen=True)
class EKFSettings:
    """The noise model of an :class:`ExtendedKalmanFilter` (standard deviations; each a number for
    every entry or one per entry; ``None``: the default, from the measurement's noise sigma,
    the mean of its standard deviations).

    Parameters
    ----------
    state_noise
        Process noise of each state per sampling interval, in the state's unit (Q's x block is
        its square). Default: sigma / 4 (the model trusted more than the sensor over a step).
    input_noise
        The inputs' noise per interval, in the inputs' units (U, entering the prediction's
        covariance as G U G' with G = dF/du): how far the input the plant applies may be from
        the one sent (a gain error is such a noise). Default: :data:`INPUT_NOISE` times each
        input's range where both its bounds are finite, else 0.
    disturbance_noise
        The random walk of each disturbance per interval (Q's d block): how fast the estimate
        of d may move. Larger: a mismatch is absorbed sooner and the estimate is noisier.
        Default: 5 sigma.
    measurement_noise
        The sensor's noise (R = diag(noise²)); default: the measurement's own ``noise``.
    initial_state_std, initial_disturbance_std
        The prior's standard deviations (P0). Default: 10 sigma and 0.1.
    compiled
        Compile the filter's functions to C (cached; interpreted without a C compiler).
    """

    state_noise: Any = None
    input_noise: Any = None
    disturbance_noise: Any = None
    measurement_noise: Any = None
    initial_state_std: Any = None
    initial_disturbance_std: Any = None
    compiled: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.compiled, bool):
            raise ConfigurationError(f"estimator.compiled: expected true or false, got {self.compiled!r}")
        for name in ("state_noise", "input_noise", "disturbance_noise", "measurement_noise", "initial_state_std",
                     "initial_disturbance_std"):
            value = getattr(self, name)
            if value is None:
                continue
            arr = val.vector(f"estimator.{name}", value)
            if (arr < 0).any():
                raise ConfigurationError(f"estimator.{name}: expected standard deviations >= 0, got {arr.tolist()}")
            object.__setattr__(self, name, tuple(arr.tolist()))

    def covariances(self, aug: AugmentedModel) -> NoiseCovariances:
        """Q, R and P0 of ``aug`` from these settings (the defaults filled in)."""
        sensor = np.asarray(aug.measurement.noise, dtype=float)
        sigma = float(sensor.mean()) if sensor.any() else 1e-3

        def std(name: str, size: int, default: float) -> np.ndarray:
            value = getattr(self, name)
            if value is None:
                return np.full(size, default)
            arr = np.asarray(value, dtype=float)
            if arr.size == 1:
                return np.full(size, float(arr[0]))
            if arr.size != size:
                raise ConfigurationError(f"estimator.{name}: expected 1 or {size} entries, got {arr.size}")
            return arr

        R = std("measurement_noise", aug.ny, 0.0) if self.measurement_noise is not None else sensor
        q = np.r_[std("state_noise", aug.nx, 0.25 * sigma), std("disturbance_noise", aug.nd, 25 * sigma)]
        p0 = np.r_[std("initial_state_std", aug.nx, 10 * sigma), std("initial_disturbance_std", aug.nd, 0.1)]
        span = np.where(np.isfinite(aug.model.u_ub - aug.model.u_lb), aug.model.u_ub - aug.model.u_lb, 0.0)
        un = std("input_noise", aug.model.nu, 0.0) if self.input_noise is not None else INPUT_NOISE * span
        return NoiseCovariances(np.diag(q**2), np.diag(np.maximum(R, _MIN_STD) ** 2), np.diag(p0**2), np.diag(un**2))


@dataclass(frozen=True)
class NoiseCovariances:
    """Q (process, (nx + nd)²), R (measurement, ny²), P0 (prior, (nx + nd)²) and U (the inputs'
    noise, nu², entering the prediction's covariance as G U G' with G = dF/du) of a filter."""

    Q: np.ndarray
    R: np.ndarray
    P0: np.ndarray
    U: np.ndarray


def _functions(aug: AugmentedModel, dt: float, substeps: int) -> list[ca.Function]:
    """predict (xa, P, u, p, Q, U) -> (xa, P); correct (xa, P, y, R) -> (xa, P); step: both."""
    n = aug.nx + aug.nd
    xa, u = ca.SX.sym("xa", n), ca.SX.sym("u", aug.model.nu)
    p = ca.SX.sym("p", len(aug.model.parameter_names))
    P, Q, U = ca.SX.sym("P", n, n), ca.SX.sym("Q", n, n), ca.SX.sym("U", aug.model.nu, aug.model.nu)
    y, R = ca.SX.sym("y", aug.ny), ca.SX.sym("R", aug.ny, aug.ny)
    x, d = xa[: aug.nx], xa[aug.nx:]
    F = ca.vertcat(aug.step(dt, substeps)(x, d, u, p), d)
    A = ca.jacobian(F, xa)
    G = ca.jacobian(F, u)  # noise of the inputs (as the plant applies them) enters through G
    Pp = A @ P @ A.T + Q + G @ U @ G.T
    predict = ca.Function("mpfc_ekf_predict", [xa, P, u, p, Q, U], [ca.densify(F), ca.densify(0.5 * (Pp + Pp.T))],
                          ["xa", "P", "u", "p", "Q", "U"], ["xa_pred", "P_pred"])

    def corrected(xv: ca.SX, Pv: ca.SX) -> tuple[ca.SX, ca.SX]:
        m = aug.output(xv[: aug.nx], xv[aug.nx:])
        C = ca.substitute(ca.jacobian(aug.output(xa[: aug.nx], xa[aug.nx:]), xa), xa, xv)
        S = C @ Pv @ C.T + R
        K = ca.solve(S, C @ Pv).T  # P C' S^-1 (S and P symmetric)
        IKC = ca.SX.eye(n) - K @ C
        Pc = IKC @ Pv @ IKC.T + K @ R @ K.T  # Joseph's form
        return ca.densify(xv + K @ (y - m)), ca.densify(0.5 * (Pc + Pc.T))

    correct = ca.Function("mpfc_ekf_correct", [xa, P, y, R], list(corrected(xa, P)),
                          ["xa", "P", "y", "R"], ["xa_post", "P_post"])
    xa_pred, P_pred = predict(xa, P, u, p, Q, U)
    step = ca.Function("mpfc_ekf_step", [xa, P, u, p, Q, U, y, R], [*corrected(xa_pred, P_pred), xa_pred, P_pred],
                       ["xa", "P", "u", "p", "Q", "U", "y", "R"], ["xa_post", "P_post", "xa_pred", "P_pred"])
    return [predict, correct, step]


class ExtendedKalmanFilter(AugmentedSizes):
    """The discrete EKF of an :class:`~mpfc.estimation.disturbance.AugmentedModel` (the module's docstring).

    Follows :class:`~mpfc.estimation.base.Estimator`.

    Parameters
    ----------
    augmented
        The model, its measurement and its disturbance.
    dt, substeps
        Sampling time (s) and RK4 substeps of the prediction: the controller's problem's.
    settings
        :class:`EKFSettings` (the noise model and whether to compile).
    cache_dir, optimization
        Where compiled code is cached and the C compiler's level (:mod:`mpfc.ocp.codegen`).
    """

    def __init__(self, augmented: AugmentedModel, *, dt: float, substeps: int = 1, settings: EKFSettings | None = None,
                 cache_dir: str | None = None, optimization: str = DEFAULT_OPTIMIZATION) -> None:
        if not isinstance(augmented, AugmentedModel):
            raise ConfigurationError(f"augmented: expected an AugmentedModel, got {type(augmented).__name__}")
        self.settings = settings if settings is not None else EKFSettings()
        if not isinstance(self.settings, EKFSettings):
            raise ConfigurationError(f"settings: expected EKFSettings, got {type(self.settings).__name__}")
        self.augmented = augmented
        self.dt = val.scalar("dt", dt, positive=True)
        self.substeps = val.integer("substeps", substeps)
        fns, self.build = build_functions(_functions(augmented, self.dt, self.substeps), compiled=self.settings.compiled,
                                          cache_dir=cache_dir, optimization=optimization)
        self._predict, self._correct, self._step = (InPlaceCall(f) for f in fns)
        self._p = np.asarray(augmented.model.parameter_values, dtype=float)
        for call in (self._predict, self._step):
            call.args[3][:] = self._p
        self._pending: tuple[bytes, np.ndarray, np.ndarray] | None = None  # prepare(): (u, xa_pred, P_pred)
        self.tune(self.settings.covariances(augmented))
        self.reset(np.zeros(augmented.nx))

    # -- the protocol ----------------------------------------------------------------------
    @property
    def covariance(self) -> np.ndarray:
        """The current estimate's covariance (a copy)."""
        return self._P.copy()

    def tune(self, noise: NoiseCovariances) -> None:
        """New noise covariances (no build): Q and R from now on, P0 at the next :meth:`reset`."""
        n, ny = self.nx + self.nd, self.augmented.ny
        for name, M, size in (("Q", noise.Q, n), ("R", noise.R, ny), ("P0", noise.P0, n),
                              ("U", noise.U, self.augmented.model.nu)):
            val.matrix(f"noise.{name}", M, size)
        self.noise = noise
        for call in (self._predict, self._step):
            call.args[4][:] = np.asarray(noise.Q, dtype=float).ravel(order="F")
            call.args[5][:] = np.asarray(noise.U, dtype=float).ravel(order="F")
        self._correct.args[3][:] = np.asarray(noise.R, dtype=float).ravel(order="F")
        self._step.args[7][:] = np.asarray(noise.R, dtype=float).ravel(order="F")

    def reset(self, x0_hat: Any, d0_hat: Any = None) -> None:
        """Start from the prior (x0_hat, d0_hat) with covariance P0 (d0_hat default 0)."""
        x0 = val.vector("x0_hat", x0_hat, self.nx)
        d0 = np.zeros(self.nd) if d0_hat is None else val.vector("d0_hat", d0_hat, self.nd)
        self._xa = np.r_[x0, d0]
        self._P = np.array(self.noise.P0, dtype=float)
        self._P.flags.writeable = False
        self._first = True
        self._pending = None

    def prepare(self, u: Any = None) -> float:
        """The next :meth:`update`'s prediction with ``u`` (the input that acts over the coming
        interval), before its measurement; returns its wall time (s). The update that follows
        with the same ``u`` only corrects (another ``u``, or none, predicts anew). Nothing to
        do at the first sample after :meth:`reset` (no prediction) or with ``u=None``."""
        t0 = time.perf_counter()
        self._pending = None
        if self._first or u is None:
            return time.perf_counter() - t0
        call = self._predict
        uv = self._vector("u", u, self.augmented.model.nu)
        call.args[0][:] = self._xa
        call.args[1][:] = self._P.ravel(order="F")
        call.args[2][:] = uv
        call.call()
        self._pending = (uv.tobytes(), call.res[0].copy(), call.res[1].copy())
        return time.perf_counter() - t0

    def update(self, y: Any, u: Any = None) -> EstimateStep:
        """Predict with ``u`` (skipped at the first sample after :meth:`reset` or with ``u=None``;
        made already by :meth:`prepare` with the same ``u``), correct with ``y``; the fallback
        rule of :mod:`mpfc.estimation.base` on bad numbers."""
        t0 = time.perf_counter()
        pending, self._pending = self._pending, None
        yv = self._vector("y", y, self.augmented.ny)
        if not val.all_finite(yv):
            bad = int(np.argmax(~np.isfinite(yv)))
            return self._predicted(u, f"measurement y[{bad}] ({self.augmented.measurement.names[bad]}) = {yv[bad]} "
                                      "is not finite: prediction only", t0)
        first, self._first = self._first or u is None, False
        call = self._correct
        if first:
            call.args[0][:] = self._xa
            call.args[1][:] = self._P.ravel(order="F")
            call.args[2][:] = yv
            prediction = None
        elif pending is not None and self._vector("u", u, self.augmented.model.nu).tobytes() == pending[0]:
            # predicted by prepare() with this input: the correction only
            prediction = pending[1]
            call.args[0][:] = prediction
            call.args[1][:] = pending[2]
            call.args[2][:] = yv
        else:
            call = self._step
            call.args[0][:] = self._xa
            call.args[1][:] = self._P.ravel(order="F")
            call.args[2][:] = self._vector("u", u, self.augmented.model.nu)
            call.args[6][:] = yv
            prediction = call.res[2]
        call.call()
        xa, P = call.res[0], call.res[1]
        if val.all_finite(xa) and val.all_finite(P):
            return self._commit(xa, P, EstimatorStatus.CORRECTED, "", t0)
        if prediction is not None and val.all_finite(prediction):
            return self._commit(prediction, self.noise.P0, EstimatorStatus.FAILED,
                                "the correction was not finite: the prediction, covariance reset", t0)
        return self._commit(self._xa, self.noise.P0, EstimatorStatus.FAILED,
                            "the filter's numbers were not finite: the last estimate, covariance reset", t0)

    def predict_only(self, u: Any = None, message: str = "") -> EstimateStep:
        """The prediction with ``u`` (``None``: the estimate is kept), no correction."""
        self._pending = None
        return self._predicted(u, message or "prediction only", time.perf_counter())

    # -- internals -------------------------------------------------------------------------
    def _predicted(self, u: Any, message: str, t0: float) -> EstimateStep:
        first, self._first = self._first or u is None, False
        if first:
            return self._commit(self._xa, self._P, EstimatorStatus.PREDICTED, message, t0)
        call = self._predict
        call.args[0][:] = self._xa
        call.args[1][:] = self._P.ravel(order="F")
        call.args[2][:] = self._vector("u", u, self.augmented.model.nu)
        call.call()
        if np.isfinite(call.res[0]).all() and np.isfinite(call.res[1]).all():
            return self._commit(call.res[0], call.res[1], EstimatorStatus.PREDICTED, message, t0)
        return self._commit(self._xa, self.noise.P0, EstimatorStatus.FAILED,
                            f"{message}; the prediction was not finite: the last estimate, covariance reset", t0)

    def _commit(self, xa: np.ndarray, P: np.ndarray, status: EstimatorStatus, message: str, t0: float) -> EstimateStep:
        n = self.nx + self.nd
        self._xa = np.array(xa, dtype=float)
        self._P = np.array(P, dtype=float).reshape(n, n, order="F")
        self._P.flags.writeable = False  # replaced at every step, never changed: the step's record shares it
        x_hat, d_hat = self._xa[: self.nx].copy(), self._xa[self.nx:].copy()
        return EstimateStep(x_hat, d_hat, status, message, self._P, time.perf_counter() - t0)

    @staticmethod
    def _vector(name: str, value: Any, size: int) -> np.ndarray:
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"{name}: expected a sequence of numbers, got {value!r}") from exc
        if arr.size != size:
            raise ConfigurationError(f"{name}: expected {size} entries, got {arr.size}")
        return arr
