"""A moving-horizon estimator: the state and disturbance that best explain the last measurements.

Over a window of the ``M + 1`` latest measurements ``y_{t-M} .. y_t`` and the ``M`` inputs
between them, the estimator solves, on the augmented (state and disturbance) model with its
RK4 step ``F`` and measurement ``h``::

    min   |x_{t-M} - xbar|^2_{P^-1} + sum_{k=t-M}^{t-1} |w_k|^2_{Q^-1} + sum_{k=t-M}^{t} |y_k - h(x_k)|^2_{R^-1}
    s.t.  x_{k+1} = F(x_k, u_k) + w_k,   lb <= x_k <= ub

and reports ``x_t`` as the estimate. ``w`` is the process noise (its weight Q^-1, Q the
covariance of the state noise and of the disturbances' random walk), ``R`` the measurement
noise's covariance, and the first term the **arrival cost**: what the measurements before the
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
numbers, or is refused (a non-finite measurement) is reported (:attr:`MheStep.status`, the
solver's message) and the estimate falls back to the EKF's: the prediction from the last
estimate through the model, corrected by the measurement where it is finite (the EKF that runs
beside the estimator for the arrival cost). The next solve starts again from that estimate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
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
        moves) or ``"fixed"`` (the initial covariance throughout).
    solver
        The back-end (``"riccati"`` or ``"ipopt"``), whether its functions are compiled, its
        iteration cap and tolerances (:class:`~mpfc.solvers.options.SolverOptions`).
    """

    horizon: int = 10
    arrival: str = "ekf"
    solver: SolverOptions = field(default_factory=lambda: SolverOptions(backend="riccati", max_iter=20))

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizon", val.integer("mhe.horizon", self.horizon))
        if self.arrival not in ARRIVAL_COSTS:
            raise ConfigurationError(f"mhe.arrival: expected one of {list(ARRIVAL_COSTS)}, got {self.arrival!r}")
        if not isinstance(self.solver, SolverOptions) or self.solver.backend not in MHE_BACKENDS:
            got = self.solver.backend if isinstance(self.solver, SolverOptions) else type(self.solver).__name__
            raise ConfigurationError(f"mhe.solver.backend: expected one of {list(MHE_BACKENDS)}, got {got!r}")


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


def _stage_functions(step: ca.Function, measure: ca.Function, design: ParameterLayout) -> tuple[ca.Function, ...]:
    """The window's stage function ``(z, w, q, d) -> (z_next, cost, residual)``, its residual
    alone, and the terminal residual ``(z, d)`` (the newest measurement's)."""
    n, nu, ny = int(step.size1_in(0)), int(step.size1_in(1)), int(measure.size1_out(0))
    z, w = ca.SX.sym("z", n), ca.SX.sym("w", n)
    q, d = ca.SX.sym("q", nu + ny + 3), ca.SX.sym("d", design.size)
    u, y = q[:nu], q[nu:nu + ny]
    arrival, pad, measured = q[nu + ny + _ARRIVAL], q[nu + ny + _PAD], q[nu + ny + _MEASURED]
    model = 1 - arrival - pad

    def mat(name: str, rows: int) -> ca.SX:
        return ca.reshape(d[design.index(name)], rows, rows)

    z_next = pad * z + arrival * (z + w) + model * (step(z, u) + w)
    weight_w = arrival * mat("P_inv_sqrt", n) + model * mat("Q_inv_sqrt", n) + pad * ca.SX.eye(n)
    res = ca.vertcat(ca.mtimes(weight_w, w), model * measured * ca.mtimes(mat("R_inv_sqrt", ny), y - measure(z)))
    F = ca.Function("mhe_stage", [z, w, q, d], [z_next, ca.sumsqr(res), res], ["z", "w", "q", "d"],
                    ["z_next", "cost", "residual"])
    Ls = ca.Function("mhe_Ls", [z, w, q, d], [res])
    y_end = d[design.index("y_end")]
    es = d[design.index("measured_end")] * ca.mtimes(mat("R_inv_sqrt", ny), y_end - measure(z))
    Es = ca.Function("mhe_Es", [z, d], [es])
    return F, Ls, Es


def mhe_transcription(step: ca.Function, measure: ca.Function, horizon: int, lb: np.ndarray, ub: np.ndarray, *,
                      layout: str) -> Transcription:
    """The window's problem as a transcription (``layout`` as the back-end needs it).

    ``step``: ``(z, u) -> z_next``, the augmented model's discrete step; ``measure``: ``z -> y``;
    ``horizon`` M; ``lb``/``ub`` bounds of z at every window state. It has M + 1 stages; its
    parameters are ``[xbar | q_0 .. q_M | d]`` with ``q_k = (u_k, y_k, arrival, pad,
    measured)`` (the flags say the stage's kind and whether y_k is there) and ``d`` the slices
    ``P_inv_sqrt``, ``Q_inv_sqrt``, ``R_inv_sqrt`` (column-major), ``y_end`` and ``measured_end``.
    """
    n, nu, ny = int(step.size1_in(0)), int(step.size1_in(1)), int(measure.size1_out(0))
    design = ParameterLayout.of({"P_inv_sqrt": np.zeros((n, n)), "Q_inv_sqrt": np.zeros((n, n)),
                                 "R_inv_sqrt": np.zeros((ny, ny)), "y_end": np.zeros(ny), "measured_end": np.zeros(1)})
    F, Ls, Es = _stage_functions(step, measure, design)
    z, w, q, d = (ca.SX.sym(s, F.size1_in(i)) for i, s in enumerate("zwqd"))
    cost = ca.Function("mhe_L", [z, w, q, d], [F(z, w, q, d)[1]])
    E = ca.Function("mhe_E", [z, d], [ca.sumsqr(Es(z, d))])
    # fz is not read: the transcription takes the discrete stage F (its costs sit on the nodes)
    fz = ca.Function("mhe_fz", [z, w, q, d], [ca.SX.zeros(n)])
    ocp = OCP(nz=n, nw=n, nq=nu + ny + 3, fz=fz, L=cost, E=E, z_lb=np.asarray(lb, dtype=float).copy(),
              z_ub=np.asarray(ub, dtype=float).copy(), w_lb=np.full(n, -np.inf), w_ub=np.full(n, np.inf), c=None,
              c_ub=np.zeros(0), ce=None, Ls=Ls, Es=Es, params=design, d0=np.zeros(design.size))
    return MultipleShooting(horizon + 1, 1.0, 1, layout=layout).transcribe(ocp, step=F)


def _ekf_functions(step: ca.Function, measure: ca.Function) -> tuple[ca.Function, ca.Function]:
    """The EKF beside the estimator, with the exact Jacobians of the step and the measurement.

    ``ekf(z, P, u, y, Q, R, measured) -> (z_next, P_next)``: the prediction from (z, P) through
    the model and, where ``measured`` is 1, its correction by y (the fallback estimate);
    ``arrival(z, P, u, y, Q, R, measured) -> (z_next, P_next)``: the correction of (z, P) by y
    where measured, then the prediction (the prior of the window's next first state).
    """
    n, nu, ny = int(step.size1_in(0)), int(step.size1_in(1)), int(measure.size1_out(0))
    z, u, y = ca.SX.sym("z", n), ca.SX.sym("u", nu), ca.SX.sym("y", ny)
    P, Q, R = ca.SX.sym("P", n, n), ca.SX.sym("Q", n, n), ca.SX.sym("R", ny, ny)
    measured = ca.SX.sym("measured")
    jac_h = ca.Function("jac_h", [z], [ca.jacobian(measure(z), z)])
    jac_f = ca.Function("jac_f", [z, u], [ca.jacobian(step(z, u), z)])

    def correct(zc: ca.SX, Pc: ca.SX) -> tuple[ca.SX, ca.SX]:
        C = jac_h(zc)
        K = ca.solve(ca.mtimes([C, Pc, C.T]) + R, ca.mtimes(C, Pc)).T  # P C' S^-1 (P, S symmetric)
        Pn = Pc - ca.mtimes([K, C, Pc])
        zn = zc + ca.mtimes(K, y - measure(zc))
        return ca.if_else(measured, zn, zc), ca.if_else(measured, (Pn + Pn.T) / 2, Pc)

    def predict(zp: ca.SX, Pp: ca.SX) -> tuple[ca.SX, ca.SX]:
        A = jac_f(zp, u)
        Pn = ca.mtimes([A, Pp, A.T]) + Q
        return step(zp, u), (Pn + Pn.T) / 2

    names_in, names_out = ["z", "P", "u", "y", "Q", "R", "measured"], ["z_next", "P_next"]
    ekf = ca.Function("mhe_ekf", [z, P, u, y, Q, R, measured], list(correct(*predict(z, P))), names_in, names_out)
    arrival = ca.Function("mhe_arrival", [z, P, u, y, Q, R, measured], list(predict(*correct(z, P))), names_in,
                          names_out)
    return ekf, arrival


class _Window:
    """The latest measurements (oldest first; NaN entries are missing) and the inputs between them."""

    def __init__(self, size: int, nu: int, ny: int) -> None:
        self.size = size
        self.y = np.zeros((0, ny))
        self.u = np.zeros((0, nu))

    def push(self, y: np.ndarray, u: np.ndarray | None) -> bool:
        """Append ``y`` (and the input ``u`` applied since the previous measurement); True when
        the oldest measurement was dropped to make room."""
        if len(self.y) and u is not None:
            self.u = np.vstack([self.u, u[None, :]])
        self.y = np.vstack([self.y, y[None, :]])
        if len(self.y) <= self.size:
            return False
        self.y, self.u = self.y[1:], self.u[1:]
        return True


class MovingHorizonEstimator:
    """The moving-horizon estimator of the module's docstring, on an augmented model.

    Parameters
    ----------
    step
        ``(z, u) -> z_next``: the augmented (state and disturbance) model's discrete step (RK4).
    measure
        ``z -> y``: the measured outputs of the augmented state.
    Q, R
        Covariances of the process noise (on z, n x n or its diagonal) and of the measurement
        noise (ny x ny or its diagonal); their inverses weigh the least squares.
    P0
        Covariance of the initial estimate (the first arrival cost), n x n or its diagonal.
    lb, ub
        Bounds of z at every window state (``-inf``/``inf`` where none).
    settings
        :class:`MheSettings` (window, arrival cost, back-end).
    """

    def __init__(self, step: ca.Function, measure: ca.Function, *, Q: Any, R: Any, P0: Any,
                 lb: Any = None, ub: Any = None, settings: MheSettings | None = None) -> None:
        self.settings = settings if settings is not None else MheSettings()
        if not isinstance(self.settings, MheSettings):
            raise ConfigurationError(f"settings: expected an MheSettings, got {type(self.settings).__name__}")
        self.n, self.nu, self.ny = int(step.size1_in(0)), int(step.size1_in(1)), int(measure.size1_out(0))
        n = self.n
        self.lb = np.full(n, -np.inf) if lb is None else val.vector("mhe.lb", lb, n, allow_inf=True)
        self.ub = np.full(n, np.inf) if ub is None else val.vector("mhe.ub", ub, n, allow_inf=True)
        if (self.lb >= self.ub).any():
            raise ConfigurationError(f"mhe.ub: expected every bound above mhe.lb {self.lb.tolist()}, got {self.ub.tolist()}")
        self.Q, self.R = _covariance("mhe.Q", Q, n), _covariance("mhe.R", R, self.ny)
        self.P0 = _covariance("mhe.P0", P0, n)
        self._q_inv_sqrt, self._r_inv_sqrt = _inverse_sqrt("mhe.Q", self.Q), _inverse_sqrt("mhe.R", self.R)
        opts = self.settings.solver
        M = self.settings.horizon
        self.tr = mhe_transcription(step, measure, M, self.lb, self.ub, layout=layout_of(opts.backend))
        self.backend: Backend = make_backend(self.tr, opts)
        ekf, arrival = _ekf_functions(step, measure)
        (ekf, arrival, self._step), _ = compiled_functions((ekf, arrival, _renamed(step, "mhe_model_step")), opts)
        self._ekf, self._arrival = InPlaceCall(ekf), InPlaceCall(arrival)
        self._predict = InPlaceCall(self._step)
        for call in (self._ekf, self._arrival):
            call.args[4][:] = self.Q.ravel(order="F")
            call.args[5][:] = self.R.ravel(order="F")
        self._params = np.zeros(self.tr.n_parameters)
        self._q = self._params[self.tr.params.index("q")].reshape(self.nu + self.ny + 3, M + 1, order="F")
        d = self.tr.params
        self._params[d.index("Q_inv_sqrt")] = self._q_inv_sqrt.ravel(order="F")
        self._params[d.index("R_inv_sqrt")] = self._r_inv_sqrt.ravel(order="F")
        self._margin = PRIOR_MARGIN * np.where(np.isfinite(self.ub - self.lb), self.ub - self.lb, 1.0)
        self.reset(np.clip(np.zeros(n), self.lb, self.ub))

    def reset(self, z0: Any, P0: Any = None) -> None:
        """Start over from the estimate ``z0`` (the augmented state) with covariance ``P0``
        (default: the constructor's)."""
        self._z = val.vector("z0", z0, self.n).copy()
        self._P = self.P0.copy() if P0 is None else _covariance("P0", P0, self.n)
        self._prior, self._P_prior = self._z.copy(), self._P.copy()
        self._window = _Window(self.settings.horizon + 1, self.nu, self.ny)
        self._x: np.ndarray | None = None  # the last solve's decision vector (None: start cold)
        self._lam = (np.zeros(self.tr.n_variables), np.zeros(self.tr.n_constraints))

    @property
    def estimate(self) -> np.ndarray:
        """The current estimate of the augmented state (a copy)."""
        return self._z.copy()

    @property
    def covariance(self) -> np.ndarray:
        """The covariance of the EKF beside the estimator (a copy)."""
        return self._P.copy()

    def update(self, y: Any, u: Any = None) -> MheStep:
        """The estimate at the measurement ``y`` (missing where any entry is NaN), ``u`` the input
        applied since the previous measurement (ignored at the first one after :meth:`reset`)."""
        yv = np.asarray(y, dtype=float).ravel()
        if yv.size != self.ny:
            raise ConfigurationError(f"y: expected {self.ny} measured outputs, got {yv.size}")
        win = self._window
        first = len(win.y) == 0
        uv = None if first else val.vector("u", u, self.nu)
        if first:  # the fallback of the first estimate is the reset estimate
            self._ekf_z = self._z.copy()
        else:
            assert uv is not None
            self._run_ekf(uv, yv)
        if len(win.y) == win.size:  # the oldest measurement leaves the window: the prior moves
            self._move_prior(win.y[0], win.u[0])
        win.push(yv, uv)
        t0 = time.perf_counter()
        out = self._solve(uv)
        elapsed = time.perf_counter() - t0
        z = out.x[self.tr.z_index[-1]]
        if out.status.ok and np.isfinite(out.x).all():
            self._z = z.copy()
            self._x, self._lam = out.x, (out.lam_x, out.lam_g)
            return MheStep(z.copy(), out.status, False, out.message, len(win.y), out.iterations, elapsed, float(out.f))
        self._z = np.clip(self._ekf_z, self.lb, self.ub)
        self._x = None  # the next solve starts cold, from the fallback
        return MheStep(self._z.copy(), out.status, True, f"fallback to the EKF: {out.message}", len(win.y),
                       out.iterations, elapsed, float(out.f))

    def _run_ekf(self, u: np.ndarray, y: np.ndarray) -> None:
        """The EKF's step from the last estimate: its estimate is the fallback, its covariance goes on."""
        a = self._ekf.args
        a[0][:], a[1][:], a[2][:] = self._z, self._P.ravel(order="F"), u
        measured = bool(np.isfinite(y).all())
        a[3][:], a[6][0] = (y if measured else 0.0), float(measured)
        self._ekf.call()
        self._ekf_z = self._ekf.res[0].copy()
        self._P = self._ekf.res[1].reshape(self.n, self.n, order="F").copy()

    def _move_prior(self, y_old: np.ndarray, u_old: np.ndarray) -> None:
        """The prior of the window's next first state, as its oldest measurement ``y_old`` (with
        the input ``u_old`` after it) leaves: the last solution's estimate of that state and,
        with ``arrival="ekf"``, the EKF's covariance through the dropped one."""
        solved = self._x is not None
        a = self._arrival.args
        a[0][:] = self._x[self.tr.z_index[1]] if self._x is not None else self._prior
        a[1][:], a[2][:] = self._P_prior.ravel(order="F"), u_old
        measured = bool(np.isfinite(y_old).all())
        a[3][:], a[6][0] = (y_old if measured else 0.0), float(measured)
        self._arrival.call()
        if self.settings.arrival == "ekf":
            self._P_prior = self._arrival.res[1].reshape(self.n, self.n, order="F").copy()
        prior = self._x[self.tr.z_index[2]] if solved and self._x is not None else self._arrival.res[0]
        self._prior = np.clip(prior, self.lb + self._margin, self.ub - self._margin)

    def _parameters(self) -> np.ndarray:
        """The window's parameters: the prior, each stage's (u, y, flags), the weights and the newest y."""
        win, p, q = self._window, self._params, self._q
        ny, nu = self.ny, self.nu
        L = len(win.y)
        pad = self.tr.horizon - L
        lay = self.tr.params
        p[lay.index("z_init")] = self._prior
        q[:] = 0.0
        q[nu + ny + _PAD, :pad] = 1.0
        q[nu + ny + _ARRIVAL, pad] = 1.0
        for i in range(L - 1):
            k, yi = pad + 1 + i, win.y[i]
            measured = bool(np.isfinite(yi).all())
            q[:nu, k] = win.u[i]
            q[nu:nu + ny, k] = yi if measured else 0.0
            q[nu + ny + _MEASURED, k] = float(measured)
        y_end = win.y[-1]
        measured_end = bool(np.isfinite(y_end).all())
        p[lay.index("y_end")] = y_end if measured_end else 0.0
        p[lay.index("measured_end")] = float(measured_end)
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
        for i, ui in enumerate(inputs):
            self._predict.args[0][:], self._predict.args[1][:] = node, ui
            self._predict.call()
            node = self._predict.res[0].copy()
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


def _covariance(name: str, cov: Any, n: int) -> np.ndarray:
    """A symmetric positive definite n x n covariance (a vector or a number: its diagonal)."""
    a = np.asarray(cov, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.ndim == 1:
        a = np.diag(val.vector(name, a, n))
    if a.shape != (n, n) or not np.isfinite(a).all() or not np.allclose(a, a.T, rtol=1e-12, atol=0.0):
        raise ConfigurationError(f"{name}: expected a symmetric {n} x {n} covariance or its {n} diagonal entries, "
                                 f"got shape {a.shape}")
    _inverse_sqrt(name, a)  # raises unless positive definite
    return a.copy()


def _inverse_sqrt(name: str, cov: np.ndarray) -> np.ndarray:
    """``L`` with ``L' L = cov^-1`` (the inverse of cov's lower Cholesky factor)."""
    try:
        lower = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ConfigurationError(f"{name}: expected a positive definite covariance, got eigenvalues "
                                 f"{np.linalg.eigvalsh((cov + cov.T) / 2).round(12).tolist()}") from None
    return np.asarray(np.linalg.inv(lower))


def _renamed(fn: ca.Function, name: str) -> ca.Function:
    """``fn`` under another name (generated code needs each function's name once)."""
    ins = [ca.SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(name, ins, fn.call(ins), fn.name_in(), fn.name_out())
