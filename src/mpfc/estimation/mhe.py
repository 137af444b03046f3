"""A moving-horizon estimator: the state and disturbance that best explain the last measurements.

Over a window of the ``M + 1`` latest measurements ``y_{t-M} .. y_t`` and the ``M`` inputs
between them, the estimator solves, on the augmented (state and disturbance) model with its
RK4 step ``F`` and measurement ``h``::

    min   |x_{t-M} - xbar|^2_{P^-1} + sum_{k=t-M}^{t-1} |w_k|^2_{Q^-1} + sum_{k=t-M}^{t} |y_k - h(x_k)|^2_{R^-1}
    s.t.  x_{k+1} = F(x_k, u_k) + w_k,   lb <= x_k <= ub

and reports ``x_t`` as the estimate. ``w`` is the process noise (its weight Q^-1, Q the
covariance of the state noise and of the disturbances' random walk; with the EKF's input noise
U, each noisy input's own noise is a window variable too, ``F(x_k, u_k + w_u,k)`` weighted by
U^-1), ``R`` the measurement noise's covariance, and the first term the **arrival cost**: what the measurements before the
window said, summarized as a prior ``xbar`` with covariance ``P``. With ``arrival="ekf"`` the
prior moves with the window: when the window drops its oldest measurement, ``xbar`` becomes
the last solution's estimate of the new first state and ``P`` the EKF's covariance recursion
through the dropped one (the "filtering" update of Rao, Rawlings & Lee 2001: ``P <- A (P - P C'
(C P C' + R)^-1 C P) A' + Q``, ``A`` and ``C`` the exact Jacobians of ``F`` and ``h`` at the
dropped state's estimate). With ``arrival="fixed"`` ``P`` stays the initial one (the prior's
mean still moves): the cost of a measurement older than the window is then a constant guess.

The problem is written as an optimal control problem for mpfc's own back-ends (the same
transcription, :mod:`mpfc.ocp.transcription`, with the window's stages as its stage function):
stage variables ``z_k`` (the augmented state) and ``w_k`` (the noise), ``z_0 = xbar`` fixed,
a first stage ``z_1 = z_0 + w_0`` whose residual is ``P^-1/2 w_0`` (the arrival cost), then the
model's stages. It is a least-squares problem, so the Gauss-Newton Riccati SQP
(``backend="riccati"``, :mod:`mpfc.solvers.riccati_sqp`) solves it with its structure: one
compiled call per SQP iteration, one iteration for a linear model; ``backend="ipopt"`` is the
general fallback. Before the window is full (fewer than ``M + 1`` measurements since
:meth:`~MovingHorizonEstimator.reset`), the first stages are padding that hold ``z`` at the
prior, so one compiled problem serves every window length.

An estimate is only as good as the solve: a solve that does not converge, returns non-finite
numbers or raises is reported (status :attr:`~mpfc.estimation.base.EstimatorStatus.FALLBACK`,
the solver's status and message in :attr:`MovingHorizonEstimator.last`), and the estimate is the
EKF's: an :class:`~mpfc.estimation.ekf.ExtendedKalmanFilter` with the same noise model runs
beside the estimator on every sample (its prediction through the model, corrected by the
measurement), so that a fallback is one filter step old at most. The next solve starts cold
from its prior. A measurement with a non-finite entry enters the window as missing (its
residual weighted 0) and the step is reported PREDICTED.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.estimation.base import AugmentedSizes, EstimateStep, EstimatorStatus
from mpfc.estimation.disturbance import AugmentedModel
from mpfc.estimation.ekf import EKFSettings, ExtendedKalmanFilter
from mpfc.estimation.ekf import _functions as ekf_functions
from mpfc.ocp.codegen import InPlaceCall
from mpfc.ocp.transcription import MultipleShooting, Transcription
from mpfc.problem.augmented import OCP
from mpfc.problem.parameters import ParameterLayout
from mpfc.solvers.base import Backend, SolveOutput, compiled_functions
from mpfc.solvers.options import SolverOptions
from mpfc.solvers.registry import layout_of, make_backend
from mpfc.solvers.status import SolverStatus

__all__ = ["MheSettings", "MheStep", "MovingHorizonEstimator", "mhe_transcription", "MHE_BACKENDS", "ARRIVAL_COSTS"]

MHE_BACKENDS = ("riccati", "ipopt")
"""The back-ends that solve the estimator's problem: the Riccati SQP, or IPOPT."""
ARRIVAL_COSTS = ("ekf", "fixed")
"""How the arrival cost's covariance moves with the window (see the module's docstring)."""
PRIOR_MARGIN = 1e-6
"""The prior is kept this far (relative to the bounds' width, or absolutely where a bound is
one-sided) inside the bounds: the padding stages hold z at the prior, and an interior point
needs their slacks positive."""

# per-stage parameter q = (u, y, arrival, pad, measured): where the flags sit after u and y
_ARRIVAL, _PAD, _MEASURED = 0, 1, 2


@dataclass(frozen=True)
class MheSettings:
    """Options of the moving-horizon estimator.

    Attributes
    ----------
    horizon
        M, the model steps in the window (the window holds the M + 1 latest measurements).
    arrival
        ``"ekf"`` (the arrival cost's covariance follows the EKF's recursion as the window
        moves) or ``"fixed"`` (the initial covariance P0 throughout).
    state_bounds, disturbance_bounds
        ``(lower, upper)`` of the estimated states (nx each) and disturbances (nd each), a number
        for every entry or one per entry; ``None``: unbounded. Every window state keeps them.
    solver
        The back-end (``"riccati"`` or ``"ipopt"``), whether its functions are compiled, its
        iteration cap and tolerances (:class:`~mpfc.solvers.options.SolverOptions`).
        ``tol_du`` (default 1e-9) is relative to the square of the largest weight (of Q^-1/2
        and R^-1/2): the cost's gradient scales with it.
    """

    horizon: int = 10
    arrival: str = "ekf"
    state_bounds: tuple[Any, Any] | None = None
    disturbance_bounds: tuple[Any, Any] | None = None
    solver: SolverOptions = field(default_factory=lambda: SolverOptions(backend="riccati", compiled=True, max_iter=20,
                                                                        tol_du=1e-9))

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizon", val.integer("mhe.horizon", self.horizon))
        if self.arrival not in ARRIVAL_COSTS:
            raise ConfigurationError(f"mhe.arrival: expected one of {list(ARRIVAL_COSTS)}, got {self.arrival!r}")
        if not isinstance(self.solver, SolverOptions) or self.solver.backend not in MHE_BACKENDS:
            got = self.solver.backend if isinstance(self.solver, SolverOptions) else type(self.solver).__name__
            raise ConfigurationError(f"mhe.solver.backend: expected one of {list(MHE_BACKENDS)}, got {got!r}")
        for name in ("state_bounds", "disturbance_bounds"):
            b = getattr(self, name)
            if b is not None and (not isinstance(b, (tuple, list)) or len(b) != 2):
                raise ConfigurationError(f"mhe.{name}: expected None or (lower, upper), got {b!r}")

    def bounds(self, aug: AugmentedModel) -> tuple[np.ndarray, np.ndarray]:
        """The bounds of z = (x, d) for ``aug`` (``-inf``/``inf`` where none)."""
        lo: list[np.ndarray] = []
        hi: list[np.ndarray] = []
        for name, size in (("state_bounds", aug.nx), ("disturbance_bounds", aug.nd)):
            b = getattr(self, name)
            for side, out, default in ((0, lo, -np.inf), (1, hi, np.inf)):
                v = np.full(size, default) if b is None else np.asarray(b[side], dtype=float)
                v = np.full(size, float(v)) if v.ndim == 0 else v
                out.append(val.vector(f"mhe.{name}[{side}]", v, size, allow_inf=True))
        lb, ub = np.concatenate(lo), np.concatenate(hi)
        if (lb >= ub).any():
            raise ConfigurationError(f"mhe bounds: expected every lower bound below its upper bound, got lower "
                                     f"{lb.tolist()} and upper {ub.tolist()}")
        return lb, ub


@dataclass(frozen=True, eq=False)
class MheStep:
    """One estimate: the augmented state ``z`` at the newest measurement, and how it was found.

    ``status`` is the solver's (``SUCCESS`` or ``ACCEPTABLE`` when the window's problem was
    solved); ``fallback`` is True when the estimate is the EKF's instead (the solve failed, or
    was refused); ``message`` says why. ``window`` is the number of measurements the solve
    used (up to M + 1), ``iterations`` the solver's, ``solve_time`` its wall time (s).
    """

    z: np.ndarray
    status: SolverStatus
    fallback: bool
    message: str
    window: int
    iterations: int
    solve_time: float
    cost: float


def _stage_functions(step: ca.Function, measure: ca.Function, design: ParameterLayout,
                     noisy_inputs: tuple[int, ...]) -> tuple[ca.Function, ...]:
    """The window's stage function ``(z, w, q, d) -> (z_next, cost, residual)``, its residual
    alone, and the terminal residual ``(z, d)`` (the newest measurement's). ``w = (w_z, w_u)``:
    the process noise on z and the noise of the inputs ``noisy_inputs``."""
    n, nu, ny = int(step.size1_in(0)), int(step.size1_in(1)), int(measure.size1_out(0))
    k = len(noisy_inputs)
    z, w = ca.SX.sym("z", n), ca.SX.sym("w", n + k)
    wz, wu = w[:n], w[n:]
    q, d = ca.SX.sym("q", nu + ny + 3), ca.SX.sym("d", design.size)
    u, y = q[:nu], q[nu:nu + ny]
    arrival, pad, measured = q[nu + ny + _ARRIVAL], q[nu + ny + _PAD], q[nu + ny + _MEASURED]
    model = 1 - arrival - pad

    def mat(name: str, rows: int) -> ca.SX:
        return ca.reshape(d[design.index(name)], rows, rows)

    E = np.zeros((nu, k))
    E[list(noisy_inputs), range(k)] = 1.0
    z_next = pad * z + arrival * (z + wz) + model * (step(z, u + ca.mtimes(ca.DM(E), wu)) + wz)
    weight_w = arrival * mat("P_inv_sqrt", n) + model * mat("Q_inv_sqrt", n) + pad * ca.SX.eye(n)
    # the input noise's weight outside the model's stages: 1 (the variables are then 0, the Hessian regular)
    weight_u = model * d[design.index("U_inv_sqrt")] + (1 - model)
    res = ca.vertcat(ca.mtimes(weight_w, wz), weight_u * wu,
                     model * measured * ca.mtimes(mat("R_inv_sqrt", ny), y - measure(z)))
    F = ca.Function("mhe_stage", [z, w, q, d], [z_next, ca.sumsqr(res), res], ["z", "w", "q", "d"],
                    ["z_next", "cost", "residual"])
    Ls = ca.Function("mhe_Ls", [z, w, q, d], [res])
    y_end = d[design.index("y_end")]
    es = d[design.index("measured_end")] * ca.mtimes(mat("R_inv_sqrt", ny), y_end - measure(z))
    Es = ca.Function("mhe_Es", [z, d], [es])
    return F, Ls, Es


def mhe_transcription(step: ca.Function, measure: ca.Function, horizon: int, lb: np.ndarray, ub: np.ndarray, *,
                      layout: str, noisy_inputs: tuple[int, ...] = ()) -> Transcription:
    """The window's problem as a transcription (``layout`` as the back-end needs it).

    ``step``: ``(z, u) -> z_next``, the augmented model's discrete step; ``measure``: ``z -> y``;
    ``horizon`` M; ``lb``/``ub`` bounds of z at every window state; ``noisy_inputs`` the inputs
    with a noise of their own (a stage variable each, weighted by ``U_inv_sqrt``). It has M + 1
    stages; its parameters are ``[xbar | q_0 .. q_M | d]`` with ``q_k = (u_k, y_k, arrival, pad,
    measured)`` (the flags say the stage's kind and whether y_k is there) and ``d`` the slices
    ``P_inv_sqrt``, ``Q_inv_sqrt``, ``R_inv_sqrt`` (column-major), ``U_inv_sqrt`` (one per noisy
    input), ``y_end`` and ``measured_end``.
    """
    n, nu, ny = int(step.size1_in(0)), int(step.size1_in(1)), int(measure.size1_out(0))
    design = ParameterLayout.of({"P_inv_sqrt": np.zeros((n, n)), "Q_inv_sqrt": np.zeros((n, n)),
                                 "R_inv_sqrt": np.zeros((ny, ny)), "U_inv_sqrt": np.zeros(len(noisy_inputs)),
                                 "y_end": np.zeros(ny), "measured_end": np.zeros(1)})
    F, Ls, Es = _stage_functions(step, measure, design, tuple(noisy_inputs))
    nw = n + len(noisy_inputs)
    z, w, q, d = (ca.SX.sym(s, F.size1_in(i)) for i, s in enumerate("zwqd"))
    cost = ca.Function("mhe_L", [z, w, q, d], [F(z, w, q, d)[1]])
    E = ca.Function("mhe_E", [z, d], [ca.sumsqr(Es(z, d))])
    # fz is not read: the transcription takes the discrete stage F (its costs sit on the nodes)
    fz = ca.Function("mhe_fz", [z, w, q, d], [ca.SX.zeros(n)])
    ocp = OCP(nz=n, nw=nw, nq=nu + ny + 3, fz=fz, L=cost, E=E, z_lb=np.asarray(lb, dtype=float).copy(),
              z_ub=np.asarray(ub, dtype=float).copy(), w_lb=np.full(nw, -np.inf), w_ub=np.full(nw, np.inf), c=None,
              c_ub=np.zeros(0), ce=None, Ls=Ls, Es=Es, params=design, d0=np.zeros(design.size))
    return MultipleShooting(horizon + 1, 1.0, 1, layout=layout).transcribe(ocp, step=F)



class _Window:
    """The latest measurements (oldest first; NaN where one was missing) and the inputs between
    them, in preallocated arrays (``y`` and ``u`` are views of the filled rows)."""

    def __init__(self, size: int, nu: int, ny: int) -> None:
        self.size = size
        self._y = np.zeros((size, ny))
        self._u = np.zeros((max(size - 1, 1), nu))
        self.count = 0

    @property
    def y(self) -> np.ndarray:
        """The measurements, oldest first (count x ny)."""
        return self._y[:self.count]

    @property
    def u(self) -> np.ndarray:
        """The inputs between them ((count - 1) x nu)."""
        return self._u[:max(self.count - 1, 0)]

    @property
    def full(self) -> bool:
        """Whether the next measurement pushes the oldest one out."""
        return self.count == self.size

    def push(self, y: np.ndarray, u: np.ndarray | None) -> None:
        """Append ``y`` (and the input ``u`` applied since the previous measurement); drop the oldest
        measurement (and the input after it) beyond the window's size."""
        if self.full:
            self._y[:-1] = self._y[1:].copy()
            self._u[:-1] = self._u[1:].copy()
            self.count -= 1
        if self.count and u is not None:
            self._u[self.count - 1] = u
        self._y[self.count] = y
        self.count += 1


def _finite_or_missing(y: np.ndarray) -> tuple[np.ndarray, float]:
    """A measurement as the window's parameters take it: (y, 1) or, with a non-finite entry, (0, 0)."""
    return (y, 1.0) if np.isfinite(y).all() else (np.zeros_like(y), 0.0)


class MovingHorizonEstimator(AugmentedSizes):
    """The moving-horizon estimator of the module's docstring, on an augmented model.

    Follows :class:`~mpfc.estimation.base.Estimator`. Its noise model (Q, R and the first
    arrival cost's P0) is its EKF's (:class:`~mpfc.estimation.ekf.EKFSettings`): the EKF
    runs beside it, on every measurement, and is its fallback.

    Parameters
    ----------
    augmented
        The model, its measurement and its disturbance.
    dt, substeps
        Sampling time (s) and RK4 substeps of the model's step: the controller's problem's.
    settings
        :class:`MheSettings` (window, arrival cost, bounds, back-end).
    ekf
        The noise model and compilation of the EKF beside it.
    cache_dir
        Where compiled code is cached (:mod:`mpfc.ocp.codegen`).
    """

    def __init__(self, augmented: AugmentedModel, *, dt: float, substeps: int = 1, settings: MheSettings | None = None,
                 ekf: EKFSettings | None = None, cache_dir: str | None = None) -> None:
        self.settings = settings if settings is not None else MheSettings()
        if not isinstance(self.settings, MheSettings):
            raise ConfigurationError(f"settings: expected MheSettings, got {type(self.settings).__name__}")
        self.augmented = augmented
        opts = replace(self.settings.solver, cache_dir=cache_dir if cache_dir is not None else self.settings.solver.cache_dir)
        self.ekf = ExtendedKalmanFilter(augmented, dt=dt, substeps=substeps, settings=ekf, cache_dir=opts.cache_dir)
        self.lb, self.ub = self.settings.bounds(augmented)
        step, measure = _augmented_functions(augmented, self.ekf.dt, self.ekf.substeps)
        M = self.settings.horizon
        U = np.asarray(self.ekf.noise.U, dtype=float)
        if np.count_nonzero(U - np.diag(np.diag(U))):
            raise ConfigurationError("noise.U: expected a diagonal input-noise covariance for the moving-horizon "
                                     "estimator (one noise per input)")
        noisy = tuple(int(i) for i in np.flatnonzero(np.diag(U) > 0))
        self.tr = mhe_transcription(step, measure, M, self.lb, self.ub, layout=layout_of(opts.backend),
                                    noisy_inputs=noisy)
        noise = self.ekf.noise
        q_inv = _inverse_sqrt("noise.Q", np.asarray(noise.Q, dtype=float))
        r_inv = _inverse_sqrt("noise.R", np.asarray(noise.R, dtype=float))
        # the stationarity tolerance relative to the largest weight: the cost's gradient scales with
        # it (a sensor of deviation 1e-6 weighs its residual by 1e12, and the gradient's round-off
        # alone is then ~1e-3); not the weights themselves, whose scale the interior point's
        # complementarity floor needs (a bound's multiplier shrinks with them, its slack grows)
        weight = float(max(np.abs(q_inv).max(), np.abs(r_inv).max()))
        self.backend: Backend = make_backend(self.tr, replace(opts, tol_du=opts.tol_du * weight**2))
        (step_c, arrival), _ = compiled_functions((step, _arrival_function(augmented, self.ekf)), opts)
        self._predict, self._arrival = InPlaceCall(step_c), InPlaceCall(arrival)
        self._params = np.zeros(self.tr.n_parameters)
        lay = self.tr.params
        self._q = self._params[lay.index("q")].reshape(self.tr.ocp.nq, M + 1, order="F")  # a view
        self._params[lay.index("Q_inv_sqrt")] = q_inv.ravel(order="F")
        self._params[lay.index("U_inv_sqrt")] = 1.0 / np.sqrt(np.diag(U)[list(noisy)])
        self._params[lay.index("R_inv_sqrt")] = r_inv.ravel(order="F")
        width = self.ub - self.lb
        self._margin = PRIOR_MARGIN * np.where(np.isfinite(width), width, 1.0)
        self.last: MheStep | None = None
        self.reset(np.zeros(self.nx))

    # -- the protocol ----------------------------------------------------------------------
    @property
    def covariance(self) -> np.ndarray:
        """The covariance of the EKF beside the estimator (a copy)."""
        return self.ekf.covariance

    @property
    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        """The arrival cost of the last solve: the prior of the window's first state and its covariance (copies)."""
        return self._prior.copy(), self._P_prior.copy()

    def reset(self, x0_hat: Any, d0_hat: Any = None) -> None:
        """Start anew from the prior (x0_hat, d0_hat) of the first sample (d0_hat default 0),
        with the EKF's P0 as the first arrival cost's covariance."""
        self.ekf.reset(x0_hat, d0_hat)
        x0 = val.vector("x0_hat", x0_hat, self.nx)
        d0 = np.zeros(self.nd) if d0_hat is None else val.vector("d0_hat", d0_hat, self.nd)
        self._prior = np.clip(np.r_[x0, d0], self.lb + self._margin, self.ub - self._margin)
        self._P_prior = np.array(self.ekf.noise.P0, dtype=float)
        self._window = _Window(self.settings.horizon + 1, self.augmented.model.nu, self.augmented.ny)
        self._x: np.ndarray | None = None  # the last solve's decision vector (None: start cold)
        self._lam = (np.zeros(self.tr.n_variables), np.zeros(self.tr.n_constraints))

    def update(self, y: Any, u: Any = None) -> EstimateStep:
        """One sample: the window's problem with the measurement ``y`` (``u``: the input that acted
        over the last interval; ``None`` at the first sample after :meth:`reset`). A measurement
        with a non-finite entry enters the window as missing (status PREDICTED)."""
        t0 = time.perf_counter()
        yv = np.asarray(y, dtype=float).ravel()
        if yv.size != self.augmented.ny:
            raise ConfigurationError(f"y: expected {self.augmented.ny} entries, got {yv.size}")
        first = self._window.count == 0
        uv = None if first or u is None else val.vector("u", u, self.augmented.model.nu)
        if not first and uv is None:
            raise ConfigurationError("u: expected the input that acted over the last interval, got None")
        fallback = self.ekf.update(yv, uv)
        message = "" if np.isfinite(yv).all() else fallback.message
        return self._estimate(yv, uv, fallback, message, t0)

    def predict_only(self, u: Any = None, message: str = "") -> EstimateStep:
        """The window's problem without a new measurement (it enters as missing): the estimate
        is the prediction of the window's solution (status PREDICTED)."""
        t0 = time.perf_counter()
        missing = np.full(self.augmented.ny, np.nan)
        first = self._window.count == 0
        uv = None if first or u is None else val.vector("u", u, self.augmented.model.nu)
        fallback = self.ekf.predict_only(uv, message)
        return self._estimate(missing, uv, fallback, message or "prediction only", t0)

    # -- internals -------------------------------------------------------------------------
    def _estimate(self, y: np.ndarray, u: np.ndarray | None, fallback: EstimateStep, message: str,
                  t0: float) -> EstimateStep:
        """Push the sample, solve the window, and the estimate or (on a failed solve) the EKF's."""
        win = self._window
        if win.full:  # the oldest measurement leaves the window: the prior moves
            self._move_prior(win.y[0], win.u[0])
        win.push(y, u)
        t_solve = time.perf_counter()
        out = self._solve(u)
        solve_time = time.perf_counter() - t_solve
        status = EstimatorStatus.CORRECTED if np.isfinite(y).all() else EstimatorStatus.PREDICTED
        if out.status.ok and np.isfinite(out.x).all():
            z = out.x[self.tr.z_index[-1]].copy()
            self._x, self._lam = out.x, (out.lam_x, out.lam_g)
            self.last = MheStep(z, out.status, False, out.message, len(win.y), out.iterations, solve_time,
                               float(out.f))
        else:
            z = np.clip(np.r_[fallback.x_hat, fallback.d_hat], self.lb, self.ub)
            self._x = None  # the next solve starts cold
            status = EstimatorStatus.FALLBACK
            message = f"moving-horizon estimate {out.status.value} ({out.message}): the EKF's estimate"
            self.last = MheStep(z, out.status, True, message, len(win.y), out.iterations, solve_time,
                                float(out.f))
        return EstimateStep(z[:self.nx].copy(), z[self.nx:].copy(), status, message, self.ekf.covariance,
                            time.perf_counter() - t0)

    def _move_prior(self, y_old: np.ndarray, u_old: np.ndarray) -> None:
        """The prior of the window's next first state, as its oldest measurement ``y_old`` (and the
        input ``u_old`` after it) leaves: the last solution's estimate of that state and, with
        ``arrival="ekf"``, the EKF's correction by ``y_old`` and prediction through ``u_old`` of
        the arrival covariance, linearized at the last solution's estimate of the dropped state."""
        x = self._x
        a = self._arrival.args
        a[0][:] = x[self.tr.z_index[1]] if x is not None else self._prior
        a[1][:], a[2][:] = self._P_prior.ravel(order="F"), u_old
        a[3][:], a[4][0] = _finite_or_missing(y_old)
        self._arrival.call()
        moved_z, moved_P = self._arrival.res
        if self.settings.arrival == "ekf" and np.isfinite(moved_P).all():
            self._P_prior = moved_P.reshape(self._P_prior.shape, order="F").copy()
        prior = x[self.tr.z_index[2]] if x is not None else moved_z
        self._prior = np.clip(prior, self.lb + self._margin, self.ub - self._margin)

    def _parameters(self) -> np.ndarray:
        """The window's parameters: the prior, each stage's (u, y, flags), the weights and the newest y."""
        win, p, q = self._window, self._params, self._q
        nu, ny = self.augmented.model.nu, self.augmented.ny
        L = len(win.y)
        pad = self.tr.horizon - L
        lay = self.tr.params
        p[lay.index("z_init")] = self._prior
        q[:] = 0.0
        q[nu + ny + _PAD, :pad] = 1.0
        q[nu + ny + _ARRIVAL, pad] = 1.0
        for i in range(L - 1):
            k = pad + 1 + i
            q[:nu, k] = win.u[i]
            q[nu:nu + ny, k], q[nu + ny + _MEASURED, k] = _finite_or_missing(win.y[i])
        p[lay.index("y_end")], p[lay.index("measured_end")] = _finite_or_missing(win.y[-1])
        p[lay.index("P_inv_sqrt")] = _inverse_sqrt("arrival covariance", self._P_prior).ravel(order="F")
        return p.copy()

    def _guess(self, u: np.ndarray | None) -> np.ndarray:
        """The solver's start: the last solution shifted by a stage with the newest state predicted
        through ``u`` or, cold, the prior predicted through the window's inputs."""
        tr, win = self.tr, self._window
        pad = tr.horizon - len(win.y)
        zi = tr.z_index
        if self._x is not None and u is not None:
            x = tr.shift(self._x)
            start, inputs = tr.horizon - 1, [u]
        else:
            x = np.zeros(tr.n_variables)
            x[zi[pad + 1]] = self._prior
            start, inputs = pad + 1, list(win.u)
        x[zi[:pad + 1].ravel()] = np.tile(self._prior, pad + 1)
        node = x[zi[start]]
        call = self._predict
        for i, ui in enumerate(inputs):
            call.args[0][:], call.args[1][:] = node, ui
            call.call()
            node = call.res[0].copy()
            x[zi[start + 1 + i]] = node
        return x

    def _solve(self, u: np.ndarray | None) -> SolveOutput:
        """The window's problem, solved from :meth:`_guess`; a back-end that raises is reported."""
        tr = self.tr
        params = self._parameters()
        x0 = self._guess(u)
        lam_x, lam_g = tr.shift_multipliers(*self._lam) if self._x is not None else self._lam
        try:
            return self.backend.solve(x0, params, lam_x, lam_g)
        except RuntimeError as exc:  # a generated function's error
            nan = np.full(tr.n_variables, np.nan)
            return SolveOutput(nan, nan, np.full(tr.n_constraints, np.nan), float("nan"), SolverStatus.SOLVER_INTERNAL,
                               0, f"the back-end raised: {exc}", 0.0, 0.0)


def _augmented_functions(aug: AugmentedModel, dt: float, substeps: int) -> tuple[ca.Function, ca.Function]:
    """``(z, u) -> z_next`` (the model's RK4 step with d held) and ``z -> y`` on z = (x, d)."""
    n = aug.nx + aug.nd
    z, u = ca.SX.sym("z", n), ca.SX.sym("u", aug.model.nu)
    x, d = z[:aug.nx], z[aug.nx:]
    p = ca.DM(np.asarray(aug.model.parameter_values, dtype=float))
    step = ca.Function("mpfc_mhe_step", [z, u], [ca.vertcat(aug.step(dt, substeps)(x, d, u, p), d)], ["z", "u"],
                       ["z_next"])
    measure = ca.Function("mpfc_mhe_measure", [z], [aug.output(x, d)], ["z"], ["y"])
    return step, measure


def _arrival_function(aug: AugmentedModel, ekf: ExtendedKalmanFilter) -> ca.Function:
    """``(z, P, u, y, measured) -> (z_next, P_next)``: the EKF's correction of (z, P) by y (where
    ``measured`` is 1), then its prediction through u: the EKF's own functions, composed, with its
    noise covariances and the model's parameter values as constants."""
    predict, correct, _ = ekf_functions(aug, ekf.dt, ekf.substeps)
    n = aug.nx + aug.nd
    z, P, u = ca.SX.sym("z", n), ca.SX.sym("P", n, n), ca.SX.sym("u", aug.model.nu)
    y, measured = ca.SX.sym("y", aug.ny), ca.SX.sym("measured")
    Q, R, U = (ca.DM(np.asarray(M, dtype=float)) for M in (ekf.noise.Q, ekf.noise.R, ekf.noise.U))
    z_c, P_c = correct(z, P, y, R)
    z_c, P_c = ca.if_else(measured, z_c, z), ca.if_else(measured, P_c, P)
    z_n, P_n = predict(z_c, P_c, u, ca.DM(np.asarray(aug.model.parameter_values, dtype=float)), Q, U)
    return ca.Function("mpfc_mhe_arrival", [z, P, u, y, measured], [z_n, P_n], ["z", "P", "u", "y", "measured"],
                       ["z_next", "P_next"])


def _inverse_sqrt(name: str, cov: np.ndarray) -> np.ndarray:
    """``L`` with ``L' L = cov^-1`` (the inverse of cov's lower Cholesky factor)."""
    try:
        lower = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ConfigurationError(f"{name}: expected a positive definite covariance, got eigenvalues "
                                 f"{np.linalg.eigvalsh((cov + cov.T) / 2).round(12).tolist()}") from None
    return np.asarray(np.linalg.inv(lower))
