"""Solver back-ends for the per-step OCP, selectable by name on the same problem.

===========  ==================================================================================
``ipopt``    interior point (MUMPS), the robust default; warm-started primal and dual.
``fatrop``   structure-exploiting interior point (Riccati) on the stage-wise layout.
``sqp``      SQP with a Gauss-Newton Hessian from the least-squares cost (or the exact Hessian,
             regularized) and HPIPM, a structure-exploiting QP solver, for the QPs.
``riccati``  Gauss-Newton SQP whose QPs are solved by a Riccati-recursion interior point,
             generated as C by CasADi with the problem's functions: one compiled call per SQP
             iteration (see :mod:`mpfc.riccati`); the fastest converged back-end.
``rti``      real-time iteration: one Gauss-Newton SQP iteration per sampling instant, split into
             a preparation phase (linearization at the shifted plan, before the measurement)
             and a feedback phase (the QP with the measured state: the Riccati interior point,
             or the active-set predictor with HPIPM).
===========  ==================================================================================

Every back-end's first step is solved by IPOPT from a cold start (a converged first problem
before the loop, as real-time schemes require); every later step by the back-end itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from .codegen import BuildInfo, build_nlpsol
from .errors import ConfigurationError
from .transcription import Transcription

if TYPE_CHECKING:  # pragma: no cover
    from .controller import SolverOptions, SolverStatus

__all__ = ["BACKENDS", "SolveOutput", "Backend", "make_backend", "layout_of"]

BACKENDS = ("ipopt", "fatrop", "sqp", "riccati", "rti")
_LAYOUT = {"ipopt": "constraint", "fatrop": "constraint", "sqp": "bounds", "riccati": "bounds", "rti": "bounds"}


def layout_of(backend: str) -> str:
    """The transcription layout a back-end needs."""
    if backend not in _LAYOUT:
        raise ConfigurationError(f"backend: expected one of {list(BACKENDS)}, got {backend!r}")
    return _LAYOUT[backend]


@dataclass(frozen=True, eq=False)
class SolveOutput:
    """One solve: primal/dual solution, status, iterations and times (s)."""

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    f: float
    status: SolverStatus
    iterations: int
    message: str
    solve_time: float
    feedback_time: float


def _status_from(stats: dict[str, Any], plugin: str) -> tuple[SolverStatus, str]:
    from .controller import SolverStatus, ipopt_status

    message = str(stats.get("return_status", "unknown"))
    if plugin == "ipopt":
        return ipopt_status(message), message
    if plugin == "fatrop" and message.lstrip("-").isdigit():
        # FATROP's IpSolverReturnFlag: Success, MaxIterExceeded, StopAtTinyStep,
        # StopAtAcceptablePoint, LocalInfeasibility, FeasiblePointFound, DivergingIterates,
        # ErrorInStepComputation, InvalidOption, InternalError, Unknown
        code = int(message)
        names = ("success", "max_iter_exceeded", "stop_at_tiny_step", "stop_at_acceptable_point",
                 "local_infeasibility", "feasible_point_found", "diverging_iterates",
                 "error_in_step_computation", "invalid_option", "internal_error")
        text = names[code] if 0 <= code < len(names) else "unknown"
        by_code = {0: SolverStatus.SUCCESS, 1: SolverStatus.MAX_ITER, 3: SolverStatus.ACCEPTABLE,
                   4: SolverStatus.INFEASIBLE, 7: SolverStatus.NUMERICAL_ERROR}
        status = by_code.get(code, SolverStatus.FAILED)
        if code == 0 and not stats.get("success", True):
            status = SolverStatus.FAILED
        return status, f"fatrop {code} ({text})"
    if stats.get("success", False):
        return SolverStatus.SUCCESS, message
    low = message.lower()
    if "iter" in low and ("max" in low or "exceeded" in low):
        return SolverStatus.MAX_ITER, message
    if "time" in low:
        return SolverStatus.TIME_LIMIT, message
    if "infeasib" in low:
        return SolverStatus.INFEASIBLE, message
    if "nan" in low or "invalid" in low or "number" in low:
        return SolverStatus.NUMERICAL_ERROR, message
    return SolverStatus.FAILED, message


class Backend:
    """Base class: solves the transcription's NLP for given parameters and warm start."""

    name = "base"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        self.tr = tr
        self.options = options
        self.build: BuildInfo = BuildInfo(False, False, None, 0.0)
        ipopt_opts = _ipopt_options(options, options.first_mu_init, warm=False)
        ipopt_opts["ipopt.max_iter"] = options.first_max_iter
        ipopt_opts.update(options.raw if options.backend == "ipopt" else {})
        self._first = ca.nlpsol("mpfc_first", "ipopt", tr.nlp, ipopt_opts)

    # the cold first step, common to all back-ends
    def solve_first(self, x0: np.ndarray, params: np.ndarray) -> SolveOutput:
        """Solve from a cold start with IPOPT."""
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._first, "ipopt", x0, params, lbx, ubx, None, None)

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """Solve warm-started from primal ``x0`` and duals ``lam_x``, ``lam_g``."""
        raise NotImplementedError

    def _fix_initial(self, x0: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The guess with its initial stage set to the (fixed) measured z_init."""
        x = x0.copy()
        x[self.tr.z_index[0]] = params[: self.tr.ocp.nz]
        return x

    def _call(
        self,
        solver: ca.Function,
        plugin: str,
        x0: np.ndarray,
        params: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lam_x: np.ndarray | None,
        lam_g: np.ndarray | None,
    ) -> SolveOutput:
        tr = self.tr
        args: dict[str, Any] = {"x0": self._fix_initial(x0, params), "p": params, "lbx": lbx, "ubx": ubx, "lbg": tr.lbg, "ubg": tr.ubg}
        if lam_x is not None:
            args["lam_x0"] = lam_x
            args["lam_g0"] = lam_g
        t0 = time.perf_counter()
        sol = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        status, message = _status_from(stats, plugin)
        return SolveOutput(
            x=np.asarray(sol["x"]).ravel(),
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            f=float(sol["f"]),
            status=status,
            iterations=int(stats.get("iter_count", -1)),
            message=message,
            solve_time=elapsed,
            feedback_time=elapsed,
        )


def _ipopt_options(options: SolverOptions, mu_init: float, *, warm: bool) -> dict[str, Any]:
    opts: dict[str, Any] = {
        "expand": True,
        "print_time": False,
        "error_on_fail": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": options.max_iter,
        "ipopt.tol": options.tol,
        "ipopt.mu_init": mu_init,
    }
    if warm:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_bound_frac": 1e-9,
                "ipopt.warm_start_slack_bound_push": 1e-9,
                "ipopt.warm_start_slack_bound_frac": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9,
            }
        )
    if options.max_time is not None:
        opts["ipopt.max_wall_time"] = options.max_time
    return opts


class IpoptBackend(Backend):
    """IPOPT, warm-started from the shifted previous solution (primal and dual)."""

    name = "ipopt"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        opts = _ipopt_options(options, options.mu_init, warm=True)
        opts.update(options.raw)
        self._warm, self.build = build_nlpsol(
            "mpfc_ipopt", "ipopt", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._warm, "ipopt", x0, params, lbx, ubx, lam_x, lam_g)


class FatropBackend(Backend):
    """FATROP with structure detection on the stage-wise layout (dynamics rows x_{k+1} - F)."""

    name = "fatrop"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "structure_detection": "auto",
            "equality": list(tr.equality),
            "fatrop.print_level": 0,
            "fatrop.mu_init": options.mu_init,
            "fatrop.max_iter": options.max_iter,
            "fatrop.tol": options.tol,
        }
        opts.update(options.raw)
        self._solver, self.build = build_nlpsol(
            "mpfc_fatrop", "fatrop", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        # this FATROP build rejects dual warm-start options: warm-start the primal only
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "fatrop", x0, params, lbx, ubx, None, None)


def _hpipm_structure(tr: Transcription) -> dict[str, Any]:
    N, nz, nw = tr.horizon, tr.ocp.nz, tr.ocp.nw
    nc = 0 if tr.ocp.c is None else int(tr.ocp.c.size1_out(0))
    nce = 0 if tr.ocp.ce is None else int(tr.ocp.ce.size1_out(0))
    return {
        "N": N,
        "nx": [nz] * (N + 1),
        "nu": [nw] * N + [0],
        "ng": [nc] * N + [nce],
    }


def _qp_plugin(options: SolverOptions) -> str:
    """The CasADi QP plugin of ``sqp`` and the active-set ``rti`` (HPIPM unless named)."""
    if options.qp_solver == "riccati":
        raise ConfigurationError(
            "qp_solver: 'riccati' is mpfc's own QP solver, used by backend='riccati' and 'rti'; "
            f"backend {options.backend!r} needs a CasADi QP plugin (hpipm, qrqp, ...)"
        )
    return options.qp_solver or "hpipm"


def _qp_options(tr: Transcription, options: SolverOptions) -> dict[str, Any]:
    """Options of the QP plugin of ``sqp`` and ``rti`` (HPIPM gets the OCP structure)."""
    qp_opts: dict[str, Any] = {"error_on_fail": False}
    plugin = _qp_plugin(options)
    if plugin == "hpipm":
        qp_opts.update(_hpipm_structure(tr))
        qp_opts["hpipm"] = {"iter_max": 100, "mode": "speed", "warm_start": 0}
    elif plugin == "qrqp":
        qp_opts.update({"print_iter": False, "print_header": False, "print_info": False})
    return qp_opts


def _gauss_newton_hessian(tr: Transcription, options: SolverOptions) -> ca.Function | None:
    """2 J'J of the least-squares residual, as the solver's Lagrangian Hessian (None: exact)."""
    if options.hessian == "exact":
        return None
    if tr.residual is None:
        raise ConfigurationError(
            "hessian: 'gauss-newton' needs a least-squares cost (the default quadratic cost); "
            "this problem has a user stage or terminal cost: use hessian='exact'"
        )
    x, p = tr.nlp["x"], tr.nlp["p"]
    J = ca.jacobian(tr.residual, x)
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", tr.n_constraints)
    H = 2 * lam_f * ca.mtimes(J.T, J)
    return ca.Function("mpfc_gn_hess", [x, p, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


class SqpBackend(Backend):
    """CasADi's sqpmethod with a Gauss-Newton (or regularized exact) Hessian and HPIPM QPs."""

    name = "sqp"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        qp_opts = _qp_options(tr, options)
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "error_on_fail": False,
            "qpsol": _qp_plugin(options),
            "qpsol_options": qp_opts,
            "max_iter": options.max_iter,
            "tol_pr": options.tol,
            "tol_du": options.tol_du,
            "min_step_size": 1e-14,
        }
        hess = _gauss_newton_hessian(tr, options)
        if hess is not None:
            # a user-supplied Hessian is not part of the solver's JIT: compile it on its own
            opts["hess_lag"] = _compiled_function(hess, options)[0] if options.compiled else hess
        else:
            opts["convexify_strategy"] = "regularize"
        opts.update(options.raw)
        self._solver, self.build = build_nlpsol(
            "mpfc_sqp", "sqpmethod", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "sqpmethod", x0, params, lbx, ubx, lam_x, lam_g)


class RiccatiBackend(Backend):
    """Gauss-Newton SQP; each QP by a Riccati interior point; one compiled call per iteration.

    See :mod:`mpfc.riccati`. Iterates SQP steps, with a backtracking line search on the l1
    merit function, until the constraint violation is at most ``tol`` and the Lagrangian's
    gradient at most ``tol_du`` (the criterion of CasADi's sqpmethod), at most ``max_iter``
    times. Each QP's interior point starts from the previous QP's.
    """

    name = "riccati"
    QP_MU_TOL = 1e-6  # the QP counts as solved when its mean complementarity is below this
    WARM = 1.0  # later SQP iterations: 0 cold interior point, 1 from the previous iteration's
    ARMIJO = 1e-4  # sufficient decrease of the l1 merit function
    BACKTRACK = 0.5  # step-size factor per backtracking step
    MAX_BACKTRACK = 6
    MEMORY = 4  # the non-monotone test compares with the largest of the last MEMORY merits

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        from .riccati import build_sqp_iteration

        super().__init__(tr, options)
        it = build_sqp_iteration(tr, options.ipm_iterations)
        (self._first_lin, self._iterate, self._merit), self.build = _compiled_functions(
            (it.first, it.iterate, it.merit), options)
        self._zero_m = ca.DM.zeros(it.first.size1_in(2))
        self._cold_ipm = ca.DM.zeros(it.iterate.size1_in(3))
        self._last_ipm: ca.DM | None = None
        self.line_searches = 0
        self.ipm_iterations_used: list[int] = []  # per QP, for diagnostics

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        from .controller import SolverStatus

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
        self._last_ipm = None  # a new closed loop: nothing to warm-start from
        return super().solve_first(x0, params)


class RtiBackend(Backend):
    """Real-time iteration: preparation at the shifted plan, then a fast feedback phase.

    *Preparation* (needs no measurement): one compiled CasADi call linearizes at the shifted
    previous plan (Gauss-Newton Hessian, gradient, constraint Jacobian) and solves the QP's
    KKT system on a guessed active set — the previous one, shifted by a stage — for the
    predicted initial state and for its sensitivity, which gives the QP's solution as an
    affine function dx(e) = dx0 + M e of the displacement e = measured - predicted (x, theta).
    If that guess is not optimal for e = 0, HPIPM solves the QP and supplies the active set.

    *Feedback*: evaluate dx(e) and check every bound and multiplier sign (the QP's
    optimality conditions on that active set). Where the check holds, dx(e) *is* the QP's
    solution (a parametric QP on a fixed active set); where it fails, HPIPM solves the QP
    with the measured state. Both count as the feedback phase.
    With ``rti_iterations`` > 1 further full iterations follow while the step is larger
    than ``rti_tolerance``.
    """

    name = "rti"
    TOL = 1e-9  # feasibility and multiplier-sign tolerance of the predictor's check
    ACTIVE = 1e-7  # a QP solution this close to a bound (relative) counts as active there

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        x, p = tr.nlp["x"], tr.nlp["p"]
        n, m, nz = tr.n_variables, tr.n_constraints, tr.ocp.nz
        hess = _gauss_newton_hessian(tr, options)
        f, g = tr.nlp["f"], tr.nlp["g"]
        lam_g = ca.SX.sym("lam_g", m)
        H = hess(x, p, 1.0, lam_g) if hess is not None else ca.hessian(f + ca.dot(lam_g, g), x)[0]
        A = ca.jacobian(g, x)
        lin = ca.Function("mpfc_rti_lin", [x, p, lam_g], [H, ca.gradient(f, x), A, g, f])
        # the KKT system on an active set given by masks, with a fixed sparsity pattern
        X, Pm, Lg = ca.MX.sym("x", n), ca.MX.sym("p", p.numel()), ca.MX.sym("lam_g", m)
        fx, xfix = ca.MX.sym("fixed", n), ca.MX.sym("x_fixed", n)
        ra, rs = ca.MX.sym("row_active", m), ca.MX.sym("row_upper", m)
        Hm, gm, Am, gvm, fm = lin(X, Pm, Lg)
        Df, Dr = ca.diag(1 - fx), ca.diag(ra)
        K = ca.vertcat(
            ca.horzcat(ca.mtimes(Df, Hm) + ca.diag(fx), ca.mtimes(ca.mtimes(Df, Am.T), Dr)),
            ca.horzcat(ca.mtimes(Dr, Am), -(ca.MX.eye(m) - Dr)),
        )
        lbg = ca.DM(np.where(np.isfinite(tr.lbg), tr.lbg, 0.0))
        ubg = ca.DM(np.where(np.isfinite(tr.ubg), tr.ubg, 0.0))
        target = rs * (ubg - gvm) + (1 - rs) * (lbg - gvm)
        Re = np.zeros((n + m, nz))
        Re[tr.z_index[0], np.arange(nz)] = 1.0
        sol = ca.solve(K, ca.horzcat(ca.vertcat((1 - fx) * (-gm) + fx * xfix, ra * target), ca.DM(Re)), "qr")
        dxs, lams = sol[:n, :], sol[n:, :]
        lamx = -(ca.mtimes(Hm, dxs) + ca.horzcat(gm, ca.DM.zeros(n, nz)) + ca.mtimes(Am.T, lams))
        lamx = ca.mtimes(ca.diag(fx), lamx)
        kkt = ca.Function(
            "mpfc_rti_kkt", [X, Pm, Lg, fx, xfix, ra, rs], [Hm, gm, Am, gvm, fm, dxs, lams, lamx],
            ["x", "p", "lam_g", "fixed", "x_fixed", "row_active", "row_upper"],
            ["H", "grad", "A", "g", "f", "dx", "lam_g_qp", "lam_x_qp"],
        )
        self._kkt, self.build = _compiled_function(kkt, options)
        self._qp_sparsity = {"h": H.sparsity(), "a": A.sparsity()}
        self._qp = ca.conic("mpfc_rti_qp", _qp_plugin(options), self._qp_sparsity, _qp_options(tr, options))
        self._z0 = tr.z_index[0]
        self._eq = np.asarray(tr.lbg == tr.ubg)
        self._active: tuple[np.ndarray, np.ndarray] | None = None  # (bound side per variable, row side)
        self._lp: dict[str, Any] | None = None
        self.predictor_hits = 0
        self.predictor_misses = 0

    # -- active sets ------------------------------------------------------------------------
    def _sides(self, dx: np.ndarray, lb: np.ndarray, ub: np.ndarray, A: Any, gv: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Active bounds (-1 lower, +1 upper, 0 free) and rows of a QP solution ``dx``."""
        t = self.ACTIVE
        side = np.zeros(dx.size)
        side[np.isfinite(lb) & (dx - lb <= t * (1 + np.abs(lb)))] = -1
        side[np.isfinite(ub) & (ub - dx <= t * (1 + np.abs(ub)))] = 1
        side[self._z0] = 0
        r = np.asarray(ca.mtimes(A, ca.DM(dx))).ravel()
        glb, gub = self.tr.lbg - gv, self.tr.ubg - gv
        rows = np.zeros(r.size)
        rows[np.isfinite(glb) & (r - glb <= t * (1 + np.abs(glb)))] = -1
        rows[np.isfinite(gub) & (gub - r <= t * (1 + np.abs(gub)))] = 1
        rows[self._eq] = 0
        return side, rows

    def _shift_sides(self, side: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The active set guessed for the next step: stage k takes stage k+1's, except at the tail.

        Bounds that hold only at the horizon's end (theta reaching theta_end at the last
        node, as the plan approaches the path's end asymptotically) stay at the end instead
        of being shifted into stage N-1.
        """
        tr = self.tr
        z, w = tr.unpack(side)
        z_new = np.vstack([z[1:-1], z[-2:]]) if len(z) > 2 else z.copy()
        w_new = np.vstack([w[1:], w[-1:]])
        new_side = tr.pack(z_new, w_new)
        new_rows = rows.copy()
        st = tr.stage_rows
        for k in range(tr.horizon):
            if st[k].size == st[k + 1].size:
                new_rows[st[k]] = rows[st[k + 1]]
        return new_side, new_rows

    def _solve_kkt(self, xg: np.ndarray, params: np.ndarray, lam_g: np.ndarray,
                   side: np.ndarray, rows: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> dict[str, Any]:
        fixed = (side != 0).astype(float)
        fixed[self._z0] = 1.0
        x_fixed = np.where(side < 0, lb, np.where(side > 0, ub, 0.0))
        x_fixed[self._z0] = 0.0
        row_active = ((rows != 0) | self._eq).astype(float)
        H, grad, A, gv, f, dx, lam_a, lam_x = self._kkt(xg, params, lam_g, fixed, x_fixed, row_active,
                                                        (rows > 0).astype(float))
        dx, lam_a, lam_x = (np.asarray(v) for v in (dx, lam_a, lam_x))
        return {"H": H, "grad": grad, "A": A, "gv": np.asarray(gv).ravel(), "f": float(f), "side": side,
                "rows": rows, "dx": dx, "lam_a": lam_a, "lam_x": lam_x, "x": xg, "lb": lb, "ub": ub}

    def _check(self, lp: dict[str, Any], e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The KKT solution at displacement ``e`` if it satisfies the QP's optimality conditions."""
        if not np.isfinite(lp["dx"]).all():
            return None
        t = self.TOL
        dx = lp["dx"][:, 0] + lp["dx"][:, 1:] @ e
        free = lp["side"] == 0
        free[self._z0] = False
        lb, ub = lp["lb"], lp["ub"]
        if np.any(dx[free] < lb[free] - t) or np.any(dx[free] > ub[free] + t):
            return None
        lam_x = lp["lam_x"][:, 0] + lp["lam_x"][:, 1:] @ e
        if np.any(lam_x[lp["side"] < 0] > t) or np.any(lam_x[lp["side"] > 0] < -t):
            return None
        lam_a = lp["lam_a"][:, 0] + lp["lam_a"][:, 1:] @ e
        if not self._eq.all():
            r = np.asarray(ca.mtimes(lp["A"], ca.DM(dx))).ravel()
            glb, gub = self.tr.lbg - lp["gv"], self.tr.ubg - lp["gv"]
            ineq = ~self._eq
            if np.any((r < glb - t)[ineq]) or np.any((r > gub + t)[ineq]):
                return None
            if np.any(lam_a[lp["rows"] < 0] > t) or np.any(lam_a[lp["rows"] > 0] < -t):
                return None
        return dx, lam_x, lam_a

    def _hpipm(self, lp: dict[str, Any], lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        gv = lp["gv"]
        sol = self._qp(h=lp["H"], g=lp["grad"], a=lp["A"], lba=self.tr.lbg - gv, uba=self.tr.ubg - gv, lbx=lb, ubx=ub)
        dx = np.asarray(sol["x"]).ravel()
        ok = bool(self._qp.stats().get("success", False)) and np.isfinite(dx).all()
        return dx, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_a"]).ravel(), ok

    # -- the two phases ---------------------------------------------------------------------
    def prepare(self, x_guess: np.ndarray, params: np.ndarray, lam_g: np.ndarray | None = None) -> float:
        """Linearize at ``x_guess`` (its z0 is the predicted initial state); set up the predictor.

        ``params`` supplies the per-interval parameters; its initial state is ignored.
        Returns the preparation time (s).
        """
        t0 = time.perf_counter()
        tr = self.tr
        lg = np.zeros(tr.n_constraints) if lam_g is None else lam_g
        pred = params.copy()
        pred[: tr.ocp.nz] = x_guess[self._z0]
        lbx, ubx = tr.bounds(pred)
        lb, ub = lbx - x_guess, ubx - x_guess
        n, m = tr.n_variables, tr.n_constraints
        side, rows = self._active if self._active is not None else (np.zeros(n), np.zeros(m))
        lp = self._solve_kkt(x_guess, params, lg, side, rows, lb, ub)
        zero = np.zeros(tr.ocp.nz)
        if self._check(lp, zero) is None:
            dx, _, _, ok = self._hpipm(lp, lb, ub)
            if ok:
                side, rows = self._sides(dx, lb, ub, lp["A"], lp["gv"])
                lp = self._solve_kkt(x_guess, params, lg, side, rows, lb, ub)
            lp["predictor"] = self._check(lp, zero) is not None
        else:
            lp["predictor"] = True
        self._lp = lp
        return time.perf_counter() - t0

    def feedback(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, SolverStatus, str]:
        """The QP's solution at the prepared linearization for the measured initial state."""
        from .controller import SolverStatus

        lp = self._lp
        if lp is None:
            raise ConfigurationError("feedback: call prepare() first")
        tr = self.tr
        e = params[: tr.ocp.nz] - lp["x"][self._z0]
        hit = self._check(lp, e) if lp["predictor"] else None
        if hit is not None:
            self.predictor_hits += 1
            dx, lam_x, lam_a = hit
            self._active = self._shift_sides(lp["side"], lp["rows"])
            return lp["x"] + dx, lam_x, lam_a, lp["f"], SolverStatus.SUCCESS, "predictor (active set unchanged)"
        self.predictor_misses += 1
        lbx, ubx = tr.bounds(params)
        lb, ub = lbx - lp["x"], ubx - lp["x"]
        dx, lam_x, lam_a, ok = self._hpipm(lp, lb, ub)
        if ok:
            self._active = self._shift_sides(*self._sides(dx, lb, ub, lp["A"], lp["gv"]))
        status = SolverStatus.SUCCESS if ok else SolverStatus.FAILED
        return lp["x"] + dx, lam_x, lam_a, lp["f"], status, "qp (active set changed)" if ok else "qp failed"

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        t0 = time.perf_counter()
        exact = self.options.hessian == "exact"
        self.prepare(x0, params, lam_g if exact else None)
        iterations = 0
        feedback = 0.0
        xk = x0
        for _ in range(self.options.rti_iterations):
            if iterations > 0:
                self.prepare(self._fix_initial(xk, params), params, lam_g if exact else None)
            t1 = time.perf_counter()
            x_new, lam_x, lam_g, f, status, message = self.feedback(params)
            feedback += time.perf_counter() - t1
            iterations += 1
            step = float(np.max(np.abs(x_new - xk), initial=0.0))
            xk = x_new
            if not status.ok or step <= self.options.rti_tolerance:
                break
        return SolveOutput(
            x=xk,
            lam_x=lam_x,
            lam_g=lam_g,
            f=f,
            status=status,
            iterations=iterations,
            message=message,
            solve_time=time.perf_counter() - t0,
            feedback_time=feedback,
        )


class RiccatiRtiBackend(Backend):
    """Real-time iteration on the Riccati interior point (``rti`` with ``qp_solver="riccati"``).

    *Preparation* (before the measurement): one compiled call linearizes at the shifted
    previous plan, whose initial stage is the predicted state. *Feedback*: one compiled
    call solves that QP with the measured initial state (dz_0 = measured - predicted) by the
    interior point of :mod:`mpfc.riccati`; its time is the feedback latency. With
    ``rti_iterations`` > 1 further iterations follow while the step is larger than
    ``rti_tolerance``.
    """

    name = "rti"
    QP_MU_TOL = RiccatiBackend.QP_MU_TOL
    WARM_NEXT_STEP = 2.0  # 0: cold interior point; 2: from the previous step's, shifted

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        from .riccati import build_sqp_iteration

        super().__init__(tr, options)
        it = build_sqp_iteration(tr, options.ipm_iterations)
        (self._lin, self._feedback), self.build = _compiled_functions((it.first, it.feedback), options)
        self._zero_m = ca.DM.zeros(it.first.size1_in(2))
        self._ipm = ca.DM.zeros(it.feedback.size1_in(3))
        self._warm = 0.0
        self.ipm_iterations_used: list[int] = []  # per QP, for diagnostics

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        from .controller import SolverStatus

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


def _compiled_function(fn: ca.Function, options: SolverOptions) -> tuple[ca.Function, BuildInfo]:
    from .codegen import build_function

    return build_function(fn, compiled=options.compiled, cache_dir=options.cache_dir)


def _compiled_functions(fns: tuple[ca.Function, ...], options: SolverOptions) -> tuple[list[ca.Function], BuildInfo]:
    """Several functions built like :func:`_compiled_function`, with one BuildInfo for them all
    (a cache hit only if every one was; the path and note of the last)."""
    t0 = time.perf_counter()
    built = [_compiled_function(fn, options) for fn in fns]
    return [f for f, _ in built], BuildInfo.combine([b for _, b in built], time.perf_counter() - t0)


_CLASSES: dict[str, type[Backend]] = {
    "ipopt": IpoptBackend,
    "fatrop": FatropBackend,
    "sqp": SqpBackend,
    "riccati": RiccatiBackend,
    "rti": RtiBackend,
}


def make_backend(tr: Transcription, options: SolverOptions) -> Backend:
    """The back-end named by ``options.backend`` for transcription ``tr``."""
    if options.backend not in _CLASSES:
        raise ConfigurationError(f"backend: expected one of {list(BACKENDS)}, got {options.backend!r}")
    if tr.layout != layout_of(options.backend):
        raise ConfigurationError(
            f"transcription: back-end {options.backend!r} needs layout {layout_of(options.backend)!r}, "
            f"got {tr.layout!r}"
        )
    if options.backend == "rti" and _rti_uses_riccati(tr, options):
        return RiccatiRtiBackend(tr, options)
    return _CLASSES[options.backend](tr, options)


def _rti_uses_riccati(tr: Transcription, options: SolverOptions) -> bool:
    """``rti`` takes the Riccati QP when asked (or by default, where the problem allows it)."""
    from .riccati import check_supported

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
