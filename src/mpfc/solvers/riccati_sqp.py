"""The back-ends on mpfc's Riccati interior-point QP (:mod:`mpfc.solvers.riccati_qp`):
``riccati``, a Gauss-Newton SQP to convergence, and ``rti``, the real-time iteration on it."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from math import isfinite
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from mpfc._positional import positional
from mpfc.errors import ConfigurationError
from mpfc.ocp.codegen import BuildInfo, InPlaceCall, build_recipe
from mpfc.ocp.transcription import Transcription
from mpfc.solvers.active_set_rti import ActiveSetRtiBackend
from mpfc.solvers.base import Backend, SolveOutput
from mpfc.solvers.registry import register
from mpfc.solvers.riccati_qp import (
    TAU,
    FastOut,
    FeedbackOut,
    IterateOut,
    LinearizeOut,
    RiccatiSQP,
    ShiftedOut,
    WarmStart,
    build_sqp_iteration,
    check_supported,
)
from mpfc.solvers.riccati_recipe import sqp_recipe
from mpfc.solvers.status import SolverStatus

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.solvers.options import SolverOptions

__all__ = ["RiccatiBackend", "RiccatiRtiBackend", "rti_fast_feedback", "rti_uses_riccati"]


@register
class RiccatiBackend(Backend):
    """Gauss-Newton SQP; each QP by a Riccati interior point; one compiled call per iteration.

    See :mod:`mpfc.solvers.riccati_qp`. Iterates SQP steps, with a backtracking line search on
    the l1 merit function, until the constraint violation is at most ``tol`` and the
    Lagrangian's gradient at most ``tol_du`` (the criterion of CasADi's sqpmethod), at most
    ``max_iter`` times or until ``max_time`` has passed. Each QP's interior point starts from
    the previous QP's.
    """

    name = "riccati"
    layout = "bounds"
    soft_constraints = True  # the slacks inside the interior point (mpfc.solvers.riccati_qp)
    QP_MU_TOL = 1e-6  # the QP counts as solved when its mean complementarity is below this
    ARMIJO = 1e-4  # sufficient decrease of the l1 merit function
    BACKTRACK = 0.5  # step-size factor per backtracking step
    MAX_BACKTRACK = 6
    MEMORY = 4  # the non-monotone test compares with the largest of the last MEMORY merits

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        (self._linearize, self._iterate, self._merit, self._linearize_shifted), self.build = _sqp_functions(
            tr, options, lambda it: (it.linearize, it.iterate, it.merit, it.linearize_shifted),
            ("mpfc_rc_linearize", "mpfc_rc_iterate", "mpfc_rc_merit", "mpfc_rc_linearize_shifted"))
        # every call in place on NumPy arrays (mpfc.ocp.codegen.InPlaceCall): iterate's 5 inputs and
        # 16 outputs as DMs cost ~240 us per call in conversions at N = 20, against ~130 us for
        # the call itself. linearize reads iterate's x and p and writes its data;
        # the merit's trial point is its own array
        self._it = InPlaceCall(self._iterate)
        x_in, p_in, data_in, self._ipm, self._warm_in = self._it.args
        self._lin = InPlaceCall(self._linearize, args=[x_in, p_in, None], res=[data_in, None, None, None, None])
        self._mer = InPlaceCall(self._merit, args=[None, p_in])
        self._out = IterateOut(*self._it.res)
        self._lin_out = LinearizeOut(*self._lin.res)
        # the shifted linearization writes linearize's data from the last solve's (its own array)
        self._shift = InPlaceCall(self._linearize_shifted, args=[x_in, p_in, None], res=[data_in, None, None])
        self._shift_out = ShiftedOut(*self._shift.res)
        # the last solve's final point and parameters, where the data in self._shift.args[2] were made
        self._last_x, self._last_p = np.zeros(tr.n_variables), np.zeros(tr.n_parameters)
        self._has_last = False
        self.shifted_starts = 0  # solves whose first linearization took over the last one's
        self._x_before = np.zeros(tr.n_variables)
        self._diff = np.zeros(tr.n_variables)  # work arrays of _at_round_off
        self._lam = np.zeros(tr.n_variables + tr.n_constraints)
        z0 = tr.z_index[0]
        contiguous = z0.size > 0 and np.array_equal(z0, np.arange(z0[0], z0[0] + z0.size))
        self._z0: slice | np.ndarray = slice(int(z0[0]), int(z0[0]) + z0.size) if contiguous else z0
        self._last_ipm: np.ndarray | None = None  # the last QP's interior point (self._ipm), or None: start cold
        self._last_near = False  # ... and whether that QP was near its solution (RiccatiBackend._next_warm)
        self.line_searches = 0
        self.ipm_iterations_used: list[int] = []  # per QP, for diagnostics

    def _warm_or_cold(self, warm: WarmStart) -> IterateOut:
        """One SQP iteration (the QP warm-started as ``warm`` says, then the linearization at its
        solution) on what the in-place inputs hold; where a warm QP is then not solved
        (non-finite, or complementarity above the tolerance), again from a cold start."""
        self._warm_in[0] = float(warm)
        self._it.call()
        out = self._out
        if warm is not WarmStart.COLD:
            mu = float(out.mu[0])
            if not (isfinite(mu) and mu <= self.QP_MU_TOL):
                self._warm_in[0] = float(WarmStart.COLD)
                self._it.call()
        return out

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """SQP iterations from the shifted plan until converged, ``max_iter`` or ``max_time``."""
        opts = self.options
        sqp_budget = opts.riccati.sqp_budget
        max_iter = opts.max_iter if sqp_budget is None else min(opts.max_iter, sqp_budget)
        return self._sqp(x0, params, lam_x, lam_g, max_iter, opts.max_time, opts.riccati.ipm_budget,
                         budget=max_iter < opts.max_iter)

    def _sqp(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray, max_iter: int,
             max_time: float | None, ipm_budget: int | None = None, budget: bool = False,
             cold: bool = False) -> SolveOutput:
        """:meth:`solve` with its caps: at most ``max_iter`` SQP iterations (``budget``: the
        step's SQP budget, not ``max_iter``), ``max_time`` seconds, and no SQP iteration once
        the QPs have taken ``ipm_budget`` interior-point iterations. ``cold``: the stationarity
        test of a cold start is scaled as IPOPT scales its objective (see :meth:`cold_du_scale`)."""
        opts = self.options
        t0 = time.perf_counter()
        x, data = self._it.args[0], self._it.args[2]
        shifted = self.shifted_starts
        f0, th0 = self._start(x0, params)
        du_scale = self.cold_du_scale(float(self._lin_out.du[0])) if cold and self.shifted_starts == shifted else 1.0
        lin, out = self._lin_out, self._out
        status, message = SolverStatus.MAX_ITER, f"iteration budget ({max_iter} SQP iterations)" if budget else "max_iter"
        ipm_total = 0
        lx: np.ndarray | None = None  # the last QP's multipliers (copies), None before the first
        lg: np.ndarray | None = None
        nu = 0.0
        iterations = 0
        history: list[tuple[float, float]] = []
        # the first QP starts from the previous step's last interior point, shifted by a stage
        if self._last_ipm is None:
            self._ipm.fill(0.0)
            warm = WarmStart.COLD
        else:  # with the small push where the last step's final QP was near its solution
            warm = WarmStart.SHIFTED_NEAR if self._last_near else WarmStart.SHIFTED
        longest = 0.0  # the longest SQP iteration of this solve (s)
        for iterations in range(1, max_iter + 1):  # noqa: B007
            t_it = time.perf_counter()
            if max_time is not None and iterations > 1 and t_it - t0 + longest > max_time:
                # an iteration as long as the longest so far would end past the budget: stop
                # before it (checking only after it overshot max_time by up to one iteration)
                status, message, iterations = SolverStatus.TIME_LIMIT, "max_time (the next iteration would pass it)", iterations - 1
                break
            self._warm_or_cold(warm)
            mu, f1, th1, pr, du = (float(out.mu[0]), float(out.f[0]), float(out.infeas[0]), float(out.pr[0]),
                                   float(out.du[0]))
            self.ipm_iterations_used.append(int(out.ipm_iterations[0]))
            ipm_total += int(out.ipm_iterations[0])
            if not (isfinite(mu) and isfinite(f1) and isfinite(du)):
                status, message = SolverStatus.NUMERICAL_ERROR, "non-finite QP solution"
                break
            self._ipm[:] = out.ipm_state  # the next QP starts from this one's interior point
            self._last_ipm, warm = self._ipm, self._next_warm(out)
            lx, lg = out.lam_x.copy(), out.lam_g.copy()  # the next call rewrites the outputs
            nu = max(nu, 1.1 * float(out.lam_max[0]))
            self._x_before[:] = x
            # non-monotone Armijo test on the l1 merit (against the largest of the last
            # MEMORY values, as sqpmethod's merit_memory), so that full steps near the solution
            # are not rejected for their second-order constraint violation (Maratos effect)
            history.append((f0, th0))
            phi0 = max(fh + nu * th for fh, th in history[-self.MEMORY:])
            dphi = min(float(out.slope[0]) - nu * th0, 0.0)
            if f1 + nu * th1 <= phi0 + self.ARMIJO * dphi + 1e-12 * abs(phi0):
                x[:] = out.x_next
                data[:] = out.data_next
                f0, th0 = f1, th1
            else:  # backtrack along the QP's step
                self.line_searches += 1
                d = out.x_next - x
                trial = self._mer.args[0]
                fm, thm = self._mer.res
                alpha = 1.0
                for _ in range(self.MAX_BACKTRACK):
                    alpha *= self.BACKTRACK
                    np.add(x, alpha * d, out=trial)
                    self._mer.call()
                    if float(fm[0]) + nu * float(thm[0]) <= phi0 + self.ARMIJO * alpha * dphi:
                        break
                np.add(x, alpha * d, out=x)
                self._lin.args[2][:] = out.m
                self._lin.call()
                f0, th0, pr, du = float(lin.f[0]), float(lin.infeas[0]), float(lin.pr[0]), float(lin.du[0])
            if pr <= opts.tol and du * du_scale <= opts.tol_du and mu <= self.QP_MU_TOL:
                status, message = SolverStatus.SUCCESS, f"converged (pr {pr:.1e}, du {du:.1e})"
                break
            if pr <= opts.tol and mu <= self.QP_MU_TOL and self._at_round_off(self._x_before, du, out):
                status, message = SolverStatus.ACCEPTABLE, f"converged to round-off (pr {pr:.1e}, du {du:.1e})"
                break
            if ipm_budget is not None and ipm_total >= ipm_budget:
                status, message = SolverStatus.MAX_ITER, f"iteration budget ({ipm_total} interior-point iterations)"
                break
            longest = max(longest, time.perf_counter() - t_it)
            if max_time is not None and time.perf_counter() - t0 > max_time:
                status, message = SolverStatus.TIME_LIMIT, "max_time (the SQP loop's own check)"
                break
        self._last_near = warm is WarmStart.NEAR  # the last QP's step and multipliers were small
        if not status.ok:
            self._last_ipm = None  # the next step starts its interior point cold
        self._last_x[:], self._last_p[:], self._shift.args[2][:] = x, params, data  # data: the linearization at x
        self._has_last = True
        elapsed = time.perf_counter() - t0
        # copies: the arrays are the caller's, and the next solve rewrites the buffers
        if lx is None or lg is None:
            lx, lg = np.array(lam_x, dtype=float), np.array(lam_g, dtype=float)
        return _solve_output(x=x.copy(), lam_x=lx, lam_g=lg, f=f0, status=status, iterations=iterations, message=message,
                             solve_time=elapsed, feedback_time=elapsed)

    def _start(self, x0: np.ndarray, params: np.ndarray) -> tuple[float, float]:
        """The SQP's first point from ``x0`` into the in-place inputs, and its linearization:
        the cost and constraint violation there."""
        # start inside the bounds (the shifted plan's extended last node may leave them, e.g.
        # theta beyond theta_end): the QPs keep every iterate inside, so the l1 merit need
        # only measure the constraint rows
        tr = self.tr
        x, p_in = self._it.args[0], self._it.args[1]
        # = clip(_fix_initial(x0, params), *tr.bounds(params)): z0's bounds are the measurement
        # itself, the others tr's (which Controller.update changes in place)
        np.clip(x0, tr.lbx, tr.ubx, out=x)
        x[self._z0] = params[: tr.ocp.nz]
        p_in[:] = params
        if self._is_shift(x, params):  # the shifted plan: only its first and last stages are new
            self.shifted_starts += 1
            self._shift.call()
            return float(self._shift_out.f[0]), float(self._shift_out.infeas[0])
        self._lin.args[2].fill(0.0)  # m = 0: the stationarity test is not read before the first QP
        self._lin.call()
        return float(self._lin_out.f[0]), float(self._lin_out.infeas[0])

    # Near the solution the next QP starts from this one's interior point pushed off the
    # boundary by NEAR_PUSH (1e-9) instead of WARM_PUSH (1e-3): its active set is this one's,
    # and the large push only makes the interior point walk back to it. The next step's first
    # QP does the same (SHIFTED_NEAR) where the last step's final QP was near. Measured
    # on the nominal robot loop (interpreted, N = 20): 2,913 -> 1,467 interior-point
    # iterations, median per step 12 -> 4 (6 with NEAR within a step only), the same 648 SQP
    # iterations, inputs within 1.2e-10. Not where the multipliers are large: the degenerate
    # active sets of the robot's far starts (multipliers 1e11-1e16) ran to max_iter with every
    # warm push at or below 1e-6 (test_approach).
    NEAR_STEP = 1e-1  # the QP's step (largest entry) at most this ...
    NEAR_LAM = 1e6  # ... and its largest multiplier at most this: the next QP starts NEAR

    def _next_warm(self, out: Any) -> WarmStart:
        """How the next SQP iteration's QP starts from this one's interior point: ``NEAR`` once
        the QP's step and multipliers are small (see NEAR_STEP), else ``AS_GIVEN``."""
        near = float(out.step[0]) <= self.NEAR_STEP and float(out.lam_max[0]) <= self.NEAR_LAM
        return WarmStart.NEAR if near else WarmStart.AS_GIVEN

    def _is_shift(self, x: np.ndarray, params: np.ndarray) -> bool:
        """Whether ``x``'s stages 1 .. N-2 (and z_{N-1}) are, bit for bit, stages 2 .. N-1 (and
        z_N) of the last solve's final point, with the per-interval parameters shifted the same
        way and the same design parameters: then ``linearize_shifted`` gives ``linearize``'s
        outputs from the last solve's QP data, linearizing stages 0 and N-1 only. (The
        controller's shifted plan is such a point: measured: 148 of the nominal
        robot loop's 148 warm solves after the first.)"""
        tr = self.tr
        N, nz, nq = tr.horizon, tr.ocp.nz, tr.ocp.nq
        if not self._has_last or N < 3:
            return False
        xl, pl = self._last_x, self._last_p
        params = np.asarray(params, dtype=float)
        zi, wi = tr.z_index, tr.w_index
        return (x[zi[1:N]].tobytes() == xl[zi[2:]].tobytes() and x[wi[1:N - 1]].tobytes() == xl[wi[2:]].tobytes()
                and params[nz + nq:nz + (N - 1) * nq].tobytes() == pl[nz + 2 * nq:nz + N * nq].tobytes()
                and params[tr.d_start:].tobytes() == pl[tr.d_start:].tobytes())

    MAX_GRADIENT = 100.0  # IPOPT's nlp_scaling_max_gradient: a cold start's objective is scaled to this gradient

    @classmethod
    def cold_du_scale(cls, gradient: float) -> float:
        """The factor of a cold start's stationarity test, from the largest entry of the cost's
        gradient at its first point (``linearize``'s ``du`` with zero multipliers): IPOPT's
        gradient-based scaling, ``min(1, MAX_GRADIENT / gradient)``, so that ``tol_du`` is
        measured on the cost scaled to a largest gradient of 100, as IPOPT measures its own.

        From the robot's far starts the Gauss-Newton SQP reaches IPOPT's solution (within 6e-6
        to 4e-5, the cost equal to 1e-8) but creeps along it (a large-residual cost of 1.4e6 to
        2.9e6: Gauss-Newton converges linearly there) with the absolute Lagrangian gradient at
        0.1-0.6 after 500 iterations and still above tol_du = 1e-4 after 5,000; the first
        gradients there are 4e5-1e6, so the scaled test passes after 70-159 iterations."""
        if not (isfinite(gradient) and gradient > cls.MAX_GRADIENT):
            return 1.0
        return cls.MAX_GRADIENT / gradient

    S_MAX = 100.0  # IPOPT's s_max: multipliers above this on average scale the dual test
    STEP_ROUND_OFF = 1e-12  # a QP step below this (relative to the iterate) cannot move it any more
    ACCEPTABLE_DUAL_INF = 1e10  # IPOPT's acceptable_dual_inf_tol

    def _at_round_off(self, x_before: Any, du: float, out: Any) -> bool:
        """Whether the SQP cannot improve: the QP's step is at round-off and the stationarity error
        passes ``tol_du`` scaled as IPOPT scales its dual infeasibility.

        Degenerate active sets (the robot's far starts: theta_N at theta_end while every v_k is at
        its bound) make the interior point's multipliers grow without bound (~1e12), and the
        Lagrangian's gradient computed with them carries their round-off (~1e-4 on a cost of
        1.4e6): the absolute ``tol_du`` test then never passes and the solve spins to
        ``max_iter`` (200 iterations, ~1 s) at a point it no longer moves. IPOPT divides its dual
        infeasibility by s_d = max(s_max, mean |multiplier|) / s_max (Waechter & Biegler 2006,
        eq. 5), and stops at an "acceptable" point with an unscaled dual infeasibility up to
        ``acceptable_dual_inf_tol`` = 1e10 (measured here: du 28 with multipliers ~1e16, i.e.
        1e-15 relative). This test uses both, and only once the QP step is below round-off, so
        a solve that still moves runs on to the strict test (nominal robot steps are >= 1.7e-8;
        its 636 SQP iterations and path error are unchanged). It is reported ``acceptable``.
        """
        # in preallocated arrays (~4 us against ~20 us), the same numbers as max |x1 - x0|, max |x0|
        # and the mean of |(lam_x, lam_g)| (one array, so numpy's summation is the same)
        diff, lam = self._diff, self._lam
        np.subtract(out.x_next, x_before, out=diff)
        step = float(np.abs(diff, out=diff).max())
        if step > self.STEP_ROUND_OFF * (1.0 + float(np.abs(x_before, out=diff).max())):
            return False
        nx = out.lam_x.size
        lam[:nx] = out.lam_x
        lam[nx:] = out.lam_g
        s_d = max(self.S_MAX, float(np.abs(lam, out=lam).mean())) / self.S_MAX
        return bool(du <= self.options.tol_du * s_d and du <= self.ACCEPTABLE_DUAL_INF)

    @classmethod
    def ipopt_cold_start(cls, options: SolverOptions) -> bool:
        """IPOPT unless ``riccati.cold_start="sqp"`` (the default, ``None``, is IPOPT: see
        :attr:`~mpfc.solvers.RiccatiSettings.cold_start`)."""
        return options.riccati.cold_start != "sqp"

    def solve_first(self, x0: np.ndarray, params: np.ndarray, *, capped: bool = False) -> SolveOutput:
        """A cold solve: IPOPT (the default), or with ``riccati.cold_start="sqp"`` the SQP from ``x0``
        with a cold interior point, up to ``first_max_iter`` iterations (the exported package's
        cold start; ``max_time`` only when ``capped``). The next QP starts its interior point cold."""
        self._last_ipm = None  # a new closed loop: nothing to warm-start from
        if self.ipopt_cold_start(self.options):
            return super().solve_first(x0, params, capped=capped)
        opts = self.options
        return self._sqp(x0, params, np.zeros(self.tr.n_variables), np.zeros(self.tr.n_constraints),
                         opts.first_max_iter, opts.max_time if capped else None, cold=True)


@register
class RiccatiRtiBackend(Backend):
    """Real-time iteration on the Riccati interior point (``rti`` with ``rti.qp_solver="riccati"``).

    :meth:`prepare` (before the measurement): one compiled call, ``rti_preparation``,
    linearizes at the shifted previous plan, whose initial stage is the predicted state.
    :meth:`feedback`: one compiled call, ``rti_feedback``, solves that QP with the measured
    initial state (dz_0 = measured - predicted) by the interior point of
    :mod:`mpfc.solvers.riccati_qp`, warm-started from the previous step's (shifted). With
    ``rti.iterations`` > 1, further iterations (linearization and QP, both after the
    measurement) follow while the step is larger than ``rti.tolerance``.

    With one iteration (the default), :meth:`prepare` also solves that QP for the predicted
    initial state and factorizes its Newton system (the gains), and :meth:`feedback` first
    moves that solution to the measured state along the gains (one forward pass,
    ``riccati_qp._Builder.fast_feedback``): where no row changes activity, that is the QP's
    solution for the measured state (it passes the interior point's stopping test) and no
    interior-point iteration runs after the measurement; otherwise the interior point solves
    the QP, warm from the prepared solution's slacks and multipliers.
    """

    name = "rti"
    layout = "bounds"
    soft_constraints = True  # on the Riccati QP only (the active-set RTI refuses them in create)
    QP_MU_TOL = RiccatiBackend.QP_MU_TOL

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        self._sensitivity = options.rti.feedback == "sensitivity"
        self._fast = rti_fast_feedback(options)
        #: the QP is solved in prepare, for the predicted parameters (the controller passes theta
        #: as its projection will give it for the predicted state)
        self.prepares_qp = self._sensitivity or self._fast
        if self._sensitivity:
            (self._preparation, self._feedback, self._gains, self._correct), self.build = _sqp_functions(
                tr, options, lambda it: (it.rti_preparation, it.rti_feedback, it.parts["gains"], it.parts["correct"]),
                ("mpfc_rti_preparation", "mpfc_rti_feedback", "mpfc_rc_gains", "mpfc_rc_correct"))
        elif self._fast:
            (self._preparation, self._feedback, self._gains, self._fast_fn), self.build = _sqp_functions(
                tr, options, lambda it: (it.rti_preparation, it.rti_feedback, it.parts["gains"], it.parts["fast"]),
                ("mpfc_rti_preparation", "mpfc_rti_feedback", "mpfc_rc_gains", "mpfc_rti_fast"))
        else:
            (self._preparation, self._feedback), self.build = _sqp_functions(
                tr, options, lambda it: (it.rti_preparation, it.rti_feedback),
                ("mpfc_rti_preparation", "mpfc_rti_feedback"))
        # both functions are called in place on NumPy arrays (no conversions per call): the
        # feedback's inputs (x, p, data, ipm_start, warm) are arrays the preparation writes into
        # (its data output is the feedback's data input) and the feedback reads
        self._fb = InPlaceCall(self._feedback)
        x_in, _, data_in, self._ipm, self._warm_in = self._fb.args
        self._prep_p = np.zeros(tr.n_parameters)  # the parameters the linearization was made for
        self._prep_call = InPlaceCall(self._preparation, args=[x_in, self._prep_p], res=[data_in])
        self._out = FeedbackOut(*self._fb.res)
        self._warm = WarmStart.COLD
        self._prepared = False
        self._prep_seconds = 0.0
        self._prep_duals: tuple[np.ndarray, np.ndarray] = (np.zeros(tr.n_variables), np.zeros(tr.n_constraints))
        self._sens: _Sensitivity | None = None
        if self._sensitivity or self._fast:
            # in place too: the gains of the QP solved in prepare (its data and final interior
            # point are the feedback's buffers), and the correction, whose only input written
            # after the measurement is dz0
            self._gains_call = InPlaceCall(self._gains, args=[data_in, self._out.ipm_state])
            self._plan = np.zeros(tr.n_variables)  # the prepared QP's plan
        if self._sensitivity:
            self._correct_call = InPlaceCall(self._correct, args=[self._plan, data_in, self._gains_call.res[0], None])
            self._dz0 = self._correct_call.args[3]
        if self._fast:  # (x, p, data, ipm_state, K, plan, dz0): p and dz0 written after the measurement
            self._fast_call = InPlaceCall(self._fast_fn, args=[x_in, None, data_in, self._ipm, self._gains_call.res[0],
                                                               self._plan, None])
            self._fast_out = FastOut(*self._fast_call.res)
            self._dz0 = self._fast_call.args[6]
        self._nz = tr.ocp.nz
        self.ipm_iterations_used: list[int] = []  # per QP, for diagnostics
        self.forward_passes = 0  # feedbacks solved by the prepared solution's forward pass, for diagnostics
        # the cold start's SQP (riccati's, with the same interior point and caps), unless IPOPT
        self._cold = None if self.ipopt_cold_start(options) else RiccatiBackend(tr, options.with_backend("riccati"))

    @classmethod
    def create(cls, tr: Transcription, options: SolverOptions) -> Backend:
        """The Riccati RTI where the problem allows it (see :func:`rti_uses_riccati`), else the
        active-set RTI with a CasADi QP plugin."""
        if rti_uses_riccati(tr, options):
            return cls(tr, options)
        if tr.ocp.soft:
            raise ConfigurationError(
                f"rti.qp_solver: soft constraints (the groups {[g.name for g in tr.ocp.soft]}) need the Riccati QP "
                f"(qp_solver=None or 'riccati', a least-squares cost, no terminal equalities); got {options.rti.qp_solver!r}")
        if options.rti.feedback != "qp":
            raise ConfigurationError(
                f"rti.feedback: {options.rti.feedback!r} needs the Riccati QP (rti.qp_solver=None or 'riccati', a "
                "least-squares cost, no terminal equalities); the active-set RTI takes 'qp'")
        if options.rti.cold_start == "sqp":
            raise ConfigurationError(
                "rti.cold_start: 'sqp' is the Riccati SQP (rti.qp_solver=None or 'riccati', a least-squares cost, "
                "no terminal equalities); the active-set RTI starts with IPOPT (cold_start=None or 'ipopt')")
        return ActiveSetRtiBackend(tr, options)

    def prepare(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """Linearize at the shifted plan ``x0`` (z0 the predicted state) for the predicted ``params``."""
        t0 = time.perf_counter()
        # the linearization point: inside the bounds where they are finite (they are read now:
        # Controller.update changes them in place); z0, fixed to the measurement, stays the prediction
        lbx, ubx = self.tr.bounds(params)
        free = np.isfinite(lbx) & (lbx < ubx)
        self._prep_call.args[0][:] = np.where(free, np.clip(x0, lbx, ubx), x0)
        self._prep_p[:] = params
        self._prep_call.call()
        self._prep_duals = (lam_x, lam_g)
        self._sens = (self._prepare_sensitivity(self._fb.args[0], params, self._fb.args[2], lam_x, lam_g)
                      if self._sensitivity or self._fast else None)
        self._prepared = True
        self._prep_seconds = time.perf_counter() - t0

    def _prepare_sensitivity(self, xd: np.ndarray, predicted: np.ndarray, data: np.ndarray, lam_x: np.ndarray,
                             lam_g: np.ndarray) -> _Sensitivity:
        """``rti.feedback="sensitivity"``, before the measurement: the QP for the predicted
        parameters (the controller passes theta as its projection will give it) and its gains,
        all in place on the feedback's buffers (``xd``, ``data``)."""
        fb, out = self._fb, self._out
        fb.args[1][:] = predicted
        pred = predicted.copy()
        z0, rest = pred[: self._nz], pred[self._nz:].tobytes()  # for the feedback's comparison and dz0
        self._warm_in[0] = float(self._warm)
        fb.call()
        mu, step = float(out.mu[0]), float(out.step[0])
        if self._warm is not WarmStart.COLD and not (np.isfinite(mu) and mu <= self.QP_MU_TOL):
            self._warm_in[0] = float(WarmStart.COLD)  # the warm start left the QP unsolved: again, cold
            fb.call()
            mu, step = float(out.mu[0]), float(out.step[0])
        self.ipm_iterations_used.append(int(out.ipm_iterations[0]))
        finite = bool(np.isfinite(mu) and np.isfinite(step))
        if not finite:
            self._warm = WarmStart.COLD
            return _Sensitivity(pred, z0, rest, xd.copy(), False, lam_x, lam_g, float("nan"),
                                SolverStatus.NUMERICAL_ERROR, "non-finite QP solution")
        self._gains_call.call()  # K at the QP's final interior point (out.ipm_state, before it is copied)
        if mu <= self.QP_MU_TOL:
            self._ipm[:] = out.ipm_state  # in place: the array is the feedback's input
            # the next QP: the next step's (shifted); with the fast feedback, this step's for
            # the measured state, where the forward pass does not solve it (as given)
            self._warm = WarmStart.AS_GIVEN if self._fast else WarmStart.SHIFTED
            status, message = SolverStatus.SUCCESS, "qp at the prediction, moved along its sensitivity"
        else:
            self._warm = WarmStart.COLD
            status, message = SolverStatus.MAX_ITER, f"qp not solved in {self.options.rti.ipm_iterations} interior-point iterations"
        self._plan[:] = out.x_next
        return _Sensitivity(pred, z0, rest, self._plan, True, out.lam_x.copy(), out.lam_g.copy(), float(out.f[0]),
                            status, message)

    def feedback(self, params: np.ndarray) -> SolveOutput:
        """The QP at the prepared linearization for the measured initial state in ``params``."""
        if not self._prepared:
            raise RuntimeError("RiccatiRtiBackend.feedback: call prepare() first")
        t0 = time.perf_counter()
        nz = self._nz
        sens = self._sens
        if self._fast and sens is not None:
            done = self._fast_feedback(params, sens, t0)
            if done is not None:
                return done
        elif sens is not None and params[nz:].tobytes() == sens.rest:  # _same, its prepared half done in prepare
            self._sens, self._prepared = None, False
            x = sens.x
            if sens.gains:  # the prepared plan moved by dz0 = measured - predicted: one compiled call in place
                np.subtract(params[:nz], sens.z0, out=self._dz0)
                self._correct_call.call()
                x = self._correct_call.res[0]
            feedback = time.perf_counter() - t0
            return _solve_output(x=x.copy(), lam_x=sens.lam_x, lam_g=sens.lam_g, f=sens.f, status=sens.status,
                                 iterations=1, message=sens.message, solve_time=self._prep_seconds + feedback,
                                 feedback_time=feedback)
        # the QP feedback (also where the sensitivity's prepared QP was made for other
        # per-interval parameters than the measured ones, e.g. tracking at another time)
        return self._qp_feedback(params, t0)

    def _fast_feedback(self, params: np.ndarray, sens: _Sensitivity, t0: float) -> SolveOutput | None:
        """The prepared QP's solution moved to the measured state (``fast_feedback``), if that
        solves the QP for it (no row changes activity); else None (the caller solves the QP)."""
        nz = self._nz
        if not (sens.status is SolverStatus.SUCCESS and params[nz:].tobytes() == sens.rest):
            return None
        fast, out = self._fast_call, self._fast_out
        fast.args[1][:] = params
        np.subtract(params[:nz], sens.z0, out=self._dz0)
        fast.call()
        mu, ratio = float(out.mu[0]), float(out.ratio[0])
        if not (isfinite(mu) and mu <= self.QP_MU_TOL and ratio <= TAU):
            return None
        self._sens, self._prepared = None, False
        self._ipm[:] = out.ipm_next
        self._warm = WarmStart.SHIFTED
        self.forward_passes += 1
        feedback = time.perf_counter() - t0
        return _solve_output(x=out.x_next.copy(), lam_x=sens.lam_x, lam_g=sens.lam_g, f=float(out.f[0]),
                             status=SolverStatus.SUCCESS, iterations=1, message="qp (the prepared solution's forward pass)",
                             solve_time=self._prep_seconds + feedback, feedback_time=feedback)

    def _qp_feedback(self, params: np.ndarray, t0: float) -> SolveOutput:
        """The QP at the prepared linearization for ``params`` by the interior point (and with
        ``rti.iterations`` > 1 the further iterations)."""
        nz = self._nz
        self._sens = None
        fb, out = self._fb, self._out
        p_in = fb.args[1]
        p_in[:] = params
        if not _same(self._prep_p[nz:], p_in[nz:]):  # per-interval parameters other than predicted
            self._prep_p[:] = p_in
            self._prep_call.call()
        status, message = SolverStatus.SUCCESS, "qp"
        lx, lg = self._prep_duals
        iterations = 0
        step_ok = True
        for iterations in range(1, self.options.rti.iterations + 1):  # noqa: B007
            if iterations > 1:  # a further iteration: linearize at the new plan (after the measurement)
                fb.args[0][:] = out.x_next
                self._prep_p[:] = p_in
                self._prep_call.call()
            self._warm_in[0] = float(self._warm)
            fb.call()
            mu = float(out.mu[0])
            if self._warm is not WarmStart.COLD and not (isfinite(mu) and mu <= self.QP_MU_TOL):
                self._warm_in[0] = float(WarmStart.COLD)  # the warm start left the QP unsolved: again, cold
                fb.call()
                mu = float(out.mu[0])
            step = float(out.step[0])
            self.ipm_iterations_used.append(int(out.ipm_iterations[0]))
            finite = isfinite(mu) and isfinite(step)  # math's, on floats: ~0.1 us against ~1 us for numpy's
            if finite and mu <= self.QP_MU_TOL:
                self._ipm[:] = out.ipm_state
                self._warm = WarmStart.SHIFTED
            else:
                self._warm = WarmStart.COLD
            if not finite:
                status, message = SolverStatus.NUMERICAL_ERROR, "non-finite QP solution"
                step_ok = False
                break
            lx, lg = out.lam_x, out.lam_g
            if mu > self.QP_MU_TOL:
                status, message = SolverStatus.MAX_ITER, f"qp not solved in {self.options.rti.ipm_iterations} interior-point iterations"
                break
            if step <= self.options.rti.tolerance:
                break
        # x: the last QP's plan (after a non-finite QP, the point it started from)
        x = out.x_next.copy() if step_ok else fb.args[0].copy()
        self._prepared = False
        feedback = time.perf_counter() - t0
        return _solve_output(x=x, lam_x=np.array(lx, dtype=float), lam_g=np.array(lg, dtype=float), f=float(out.f[0]),
                             status=status, iterations=iterations, message=message,
                             solve_time=self._prep_seconds + feedback, feedback_time=feedback)

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """:meth:`prepare` at ``x0`` then :meth:`feedback` for ``params``."""
        self.prepare(x0, params, lam_x, lam_g)
        return self.feedback(params)

    @classmethod
    def ipopt_cold_start(cls, options: SolverOptions) -> bool:
        """IPOPT unless ``rti.cold_start="sqp"`` (the default, ``None``, is IPOPT)."""
        return options.rti.cold_start != "sqp"

    def solve_first(self, x0: np.ndarray, params: np.ndarray, *, capped: bool = False) -> SolveOutput:
        """A cold solve (:meth:`RiccatiBackend.solve_first`: IPOPT, or with ``rti.cold_start="sqp"``
        the exported package's Gauss-Newton SQP); the next QP starts its interior point cold."""
        self._warm = WarmStart.COLD  # a new closed loop: nothing to warm-start from
        self._prepared = False
        self._sens = None
        if self._cold is None:
            return super().solve_first(x0, params, capped=capped)
        return self._cold.solve_first(x0, params, capped=capped)


# SolveOutput(...) costs ~5 us (dataclass __init__: one object.__setattr__ per field); this
# generated constructor, called with the same keywords, ~1.5 us
_solve_output = positional(SolveOutput)


@dataclass(frozen=True, eq=False)
class _Sensitivity:
    """What ``rti.feedback="sensitivity"`` prepared: the predicted parameters, the QP's plan
    (the linearization point where it failed), its gains (None then), multipliers, the plan's
    cost and the QP's status."""

    predicted: np.ndarray
    z0: np.ndarray  # predicted[:nz], the predicted initial stage (a view)
    rest: bytes  # predicted[nz:] as bytes, compared with the measured ones as _same does
    x: np.ndarray
    gains: bool  # whether the gains were computed (the QP's solution is finite)
    lam_x: np.ndarray
    lam_g: np.ndarray
    f: float
    status: SolverStatus
    message: str


def _sqp_functions(tr: Transcription, options: SolverOptions, pick: Callable[[RiccatiSQP], Sequence[ca.Function]],
                   names: tuple[str, ...]) -> tuple[list[ca.Function], BuildInfo]:
    """The functions ``pick`` takes from :func:`build_sqp_iteration`, compiled and cached by
    :func:`~mpfc.solvers.riccati_recipe.sqp_recipe`: a cache hit does not build them (see
    :func:`~mpfc.ocp.codegen.build_recipe`)."""
    b = options.build
    inline_max = b.compiled_inline_max_horizon if options.compiled else b.inline_max_horizon
    ipm = options.rti.ipm_iterations if options.backend == "rti" else options.riccati.ipm_iterations
    return build_recipe(names, sqp_recipe(tr, ipm, inline_max),
                        lambda: pick(build_sqp_iteration(tr, ipm, inline_max=inline_max)),
                        compiled=options.compiled, cache_dir=options.cache_dir, optimization=b.optimization)


def rti_fast_feedback(options: SolverOptions) -> bool:
    """Whether ``rti``'s QP feedback starts with the prepared solution's forward pass (one
    real-time iteration a step, ``rti.feedback="qp"``; see :class:`RiccatiRtiBackend`)."""
    return options.rti.feedback == "qp" and options.rti.iterations == 1


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """``a`` and ``b`` hold the same numbers, bit for bit (one bytes comparison, ~0.5 us against
    ~5 us for ``numpy.array_equal``; -0.0 and 0.0 count as different: then the caller only
    redoes work it could have skipped)."""
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def rti_uses_riccati(tr: Transcription, options: SolverOptions) -> bool:
    """``rti`` takes the Riccati QP when asked (or by default, where the problem allows it)."""
    rti = options.rti
    if rti.qp_solver == "riccati":
        if rti.hessian == "exact":
            raise ConfigurationError(
                "rti.qp_solver: 'riccati' uses the Gauss-Newton Hessian; rti.hessian='exact' needs a QP plugin")
        check_supported(tr)  # raises, naming what the problem has that it cannot take
        return True
    if rti.hessian == "exact":
        return False
    if rti.qp_solver is not None:
        return False
    try:
        check_supported(tr)
    except ConfigurationError:
        return False
    return True
