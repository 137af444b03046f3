"""The back-ends on mpfc's Riccati interior-point QP (:mod:`mpfc.solvers.riccati_qp`):
``riccati``, a Gauss-Newton SQP to convergence, and ``rti``, the real-time iteration on it."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..transcription import Transcription
from .active_set_rti import ActiveSetRtiBackend
from .base import Backend, SolveOutput, compiled_functions
from .registry import register
from .riccati_qp import build_sqp_iteration, check_supported
from .status import SolverStatus

if TYPE_CHECKING:  # pragma: no cover
    from .options import SolverOptions

__all__ = ["RiccatiBackend", "RiccatiRtiBackend", "rti_uses_riccati"]


@register
class RiccatiBackend(Backend):
    """Gauss-Newton SQP; each QP by a Riccati interior point; one compiled call per iteration.

    See :mod:`mpfc.solvers.riccati_qp`. Iterates SQP steps, with a backtracking line search on the l1
    merit function, until the constraint violation is at most ``tol`` and the Lagrangian's
    gradient at most ``tol_du`` (the criterion of CasADi's sqpmethod), at most ``max_iter``
    times. Each QP's interior point starts from the previous QP's.
    """

    name = "riccati"
    layout = "bounds"
    QP_MU_TOL = 1e-6  # the QP counts as solved when its mean complementarity is below this
    WARM = 1.0  # later SQP iterations: 0 cold interior point, 1 from the previous iteration's
    ARMIJO = 1e-4  # sufficient decrease of the l1 merit function
    BACKTRACK = 0.5  # step-size factor per backtracking step
    MAX_BACKTRACK = 6
    MEMORY = 4  # the non-monotone test compares with the largest of the last MEMORY merits

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        it = build_sqp_iteration(tr, options.ipm_iterations)
        (self._first_lin, self._iterate, self._merit), self.build = compiled_functions(
            (it.first, it.iterate, it.merit), options)
        self._zero_m = ca.DM.zeros(it.first.size1_in(2))
        self._cold_ipm = ca.DM.zeros(it.iterate.size1_in(3))
        self._last_ipm: ca.DM | None = None
        self.line_searches = 0
        self.ipm_iterations_used: list[int] = []  # per QP, for diagnostics

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """SQP iterations from the shifted plan until converged, ``max_iter`` or ``max_time``."""
        opts = self.options
        t0 = time.perf_counter()
        # start inside the bounds (the shifted plan's extended last node may leave them, e.g.
        # theta beyond theta_end): the QPs keep every iterate inside, so the l1 merit need
        # only measure the constraint rows
        lbx, ubx = self.tr.bounds(params)
        x = ca.DM(np.clip(self._fix_initial(x0, params), lbx, ubx))
        p = ca.DM(params)
        data, info0 = self._first_lin(x, p, self._zero_m)
        f0, th0 = info0.nonzeros()[:2]
        status, message = SolverStatus.MAX_ITER, "max_iter"
        lx: Any = lam_x
        lg: Any = lam_g
        nu = 0.0
        iterations = 0
        history: list[tuple[float, float]] = []
        # the first QP starts from the previous step's last interior point, shifted by a stage
        ipm, warm = (self._cold_ipm, 0.0) if self._last_ipm is None else (self._last_ipm, 2.0)
        for iterations in range(1, opts.max_iter + 1):  # noqa: B007
            out, info = _warm_or_cold(self._iterate, (x, p, data), ipm, warm, info_at=4)
            x_next, m, lx_new, lg_new, _, data_next, ipm_new = out
            mu, slope, lam_max, _step, _rho, f1, th1, pr, du, n_ipm = info
            self.ipm_iterations_used.append(int(n_ipm))
            if not (np.isfinite(mu) and np.isfinite(f1) and np.isfinite(du)):
                status, message = SolverStatus.NUMERICAL_ERROR, "non-finite QP solution"
                break
            ipm, warm = ipm_new, self.WARM
            self._last_ipm = ipm
            lx, lg = lx_new, lg_new
            nu = max(nu, 1.1 * lam_max)
            # non-monotone Armijo test on the l1 merit (against the largest of the last
            # MEMORY values, as sqpmethod's merit_memory), so that full steps near the solution
            # are not rejected for their second-order constraint violation (Maratos effect)
            history.append((f0, th0))
            phi0 = max(fh + nu * th for fh, th in history[-self.MEMORY:])
            dphi = min(slope - nu * th0, 0.0)
            if f1 + nu * th1 <= phi0 + self.ARMIJO * dphi + 1e-12 * abs(phi0):
                x, data, f0, th0 = x_next, data_next, f1, th1
            else:  # backtrack along the QP's step
                self.line_searches += 1
                d = x_next - x
                alpha = 1.0
                for _ in range(self.MAX_BACKTRACK):
                    alpha *= self.BACKTRACK
                    fa, tha = self._merit(x + alpha * d, p)
                    if float(fa) + nu * float(tha) <= phi0 + self.ARMIJO * alpha * dphi:
                        break
                x = x + alpha * d
                data, info0 = self._first_lin(x, p, m)
                f0, th0, pr, du = info0.nonzeros()
            if pr <= opts.tol and du <= opts.tol_du and mu <= self.QP_MU_TOL:
                status, message = SolverStatus.SUCCESS, f"converged (pr {pr:.1e}, du {du:.1e})"
                break
            if opts.max_time is not None and time.perf_counter() - t0 > opts.max_time:
                status, message = SolverStatus.TIME_LIMIT, "max_time"
                break
        f = f0
        if not status.ok:
            self._last_ipm = None  # the next step starts its interior point cold
        elapsed = time.perf_counter() - t0
        return SolveOutput(x=np.asarray(x).ravel(), lam_x=np.asarray(lx).ravel(), lam_g=np.asarray(lg).ravel(),
                           f=f, status=status, iterations=iterations, message=message,
                           solve_time=elapsed, feedback_time=elapsed)

    def solve_first(self, x0: np.ndarray, params: np.ndarray) -> SolveOutput:
        """The cold IPOPT solve; the next QP starts its interior point cold."""
        self._last_ipm = None  # a new closed loop: nothing to warm-start from
        return super().solve_first(x0, params)


@register
class RiccatiRtiBackend(Backend):
    """Real-time iteration on the Riccati interior point (``rti`` with ``qp_solver="riccati"``).

    *Preparation* (before the measurement): one compiled call linearizes at the shifted
    previous plan, whose initial stage is the predicted state. *Feedback*: one compiled
    call solves that QP with the measured initial state (dz_0 = measured - predicted) by the
    interior point of :mod:`mpfc.solvers.riccati_qp`; its time is the feedback latency. With
    ``rti_iterations`` > 1 further iterations follow while the step is larger than
    ``rti_tolerance``.
    """

    name = "rti"
    layout = "bounds"
    QP_MU_TOL = RiccatiBackend.QP_MU_TOL
    WARM_NEXT_STEP = 2.0  # 0: cold interior point; 2: from the previous step's, shifted

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        it = build_sqp_iteration(tr, options.ipm_iterations)
        (self._lin, self._feedback), self.build = compiled_functions((it.first, it.feedback), options)
        self._zero_m = ca.DM.zeros(it.first.size1_in(2))
        self._ipm = ca.DM.zeros(it.feedback.size1_in(3))
        self._warm = 0.0
        self.ipm_iterations_used: list[int] = []  # per QP, for diagnostics

    @classmethod
    def create(cls, tr: Transcription, options: SolverOptions) -> Backend:
        """The Riccati RTI where the problem allows it (see :func:`rti_uses_riccati`), else the
        active-set RTI with a CasADi QP plugin."""
        if rti_uses_riccati(tr, options):
            return cls(tr, options)
        return ActiveSetRtiBackend(tr, options)

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """Preparation (linearization) and feedback (the QP), up to ``rti_iterations`` times."""
        t0 = time.perf_counter()
        lbx, ubx = self.tr.bounds(params)
        free = np.isfinite(lbx) & (lbx < ubx)
        x = np.where(free, np.clip(x0, lbx, ubx), x0)  # z0 stays the prediction
        p = ca.DM(params)
        feedback = 0.0
        status, message = SolverStatus.SUCCESS, "qp"
        lx: Any = lam_x
        lg: Any = lam_g
        iterations = 0
        xd = ca.DM(x)
        for iterations in range(1, self.options.rti_iterations + 1):  # noqa: B007
            data, _ = self._lin(xd, p, self._zero_m)  # preparation
            t1 = time.perf_counter()
            (x_next, lx, lg, _, ipm), (mu, step, _rho, n_ipm) = _warm_or_cold(
                self._feedback, (xd, p, data), self._ipm, self._warm, info_at=3)
            feedback += time.perf_counter() - t1
            self.ipm_iterations_used.append(int(n_ipm))
            ok = np.isfinite(mu) and np.isfinite(step) and mu <= self.QP_MU_TOL
            self._ipm, self._warm = (ipm, self.WARM_NEXT_STEP) if ok else (self._ipm, 0.0)
            if not (np.isfinite(mu) and np.isfinite(step)):
                status, message = SolverStatus.NUMERICAL_ERROR, "non-finite QP solution"
                break
            xd = x_next
            if mu > self.QP_MU_TOL:
                status, message = SolverStatus.MAX_ITER, f"qp not solved in {self.options.ipm_iterations} interior-point iterations"
                break
            if step <= self.options.rti_tolerance:
                break
        return SolveOutput(x=np.asarray(xd).ravel(), lam_x=np.asarray(lx).ravel(), lam_g=np.asarray(lg).ravel(),
                           f=float("nan"), status=status, iterations=iterations, message=message,
                           solve_time=time.perf_counter() - t0, feedback_time=feedback)

    def solve_first(self, x0: np.ndarray, params: np.ndarray) -> SolveOutput:
        """The cold IPOPT solve; the next QP starts its interior point cold."""
        self._warm = 0.0  # a new closed loop: nothing to warm-start from
        return super().solve_first(x0, params)


def _warm_or_cold(fn: ca.Function, args: tuple[Any, ...], state: Any, warm: float, *, info_at: int
                  ) -> tuple[list[Any], list[float]]:
    """Call a Riccati QP function warm-started from ``state``; where the QP is then not solved
    (non-finite, or complementarity above the tolerance), call it again from a cold start."""
    out = fn(*args, state, warm)
    info = out[info_at].nonzeros()
    if warm and not (np.isfinite(info[0]) and info[0] <= RiccatiBackend.QP_MU_TOL):
        out = fn(*args, state, 0.0)
        info = out[info_at].nonzeros()
    return out, info


def rti_uses_riccati(tr: Transcription, options: SolverOptions) -> bool:
    """``rti`` takes the Riccati QP when asked (or by default, where the problem allows it)."""
    if options.qp_solver == "riccati":
        if options.hessian == "exact":
            raise ConfigurationError("qp_solver: 'riccati' uses the Gauss-Newton Hessian; hessian='exact' needs a QP plugin")
        check_supported(tr)  # raises, naming what the problem has that it cannot take
        return True
    if options.hessian == "exact":
        return False
    if options.qp_solver is not None:
        return False
    try:
        check_supported(tr)
    except ConfigurationError:
        return False
    return True
