"""Solver back-ends for the per-step OCP, selectable by name on the same problem.

=========  ==================================================================================
``ipopt``  interior point (MUMPS), the robust default; warm-started primal and dual.
``fatrop`` structure-exploiting interior point (Riccati) on the stage-wise layout.
``sqp``    SQP with a Gauss-Newton Hessian from the least-squares cost (or the exact Hessian,
           regularized) and HPIPM, a structure-exploiting QP solver, for the QPs.
``rti``    real-time iteration: one Gauss-Newton SQP iteration per sampling instant, split into
           a preparation phase (linearization at the shifted plan, before the measurement)
           and a feedback phase (one HPIPM QP with the measured state).
=========  ==================================================================================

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

BACKENDS = ("ipopt", "fatrop", "sqp", "rti")
_LAYOUT = {"ipopt": "constraint", "fatrop": "constraint", "sqp": "bounds", "rti": "bounds"}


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
        args: dict[str, Any] = {"x0": x0, "p": params, "lbx": lbx, "ubx": ubx, "lbg": tr.lbg, "ubg": tr.ubg}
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
        qp_opts: dict[str, Any] = {"error_on_fail": False}
        if options.qp_solver == "hpipm":
            qp_opts.update(_hpipm_structure(tr))
            qp_opts["hpipm"] = {"iter_max": 100, "mode": "speed", "warm_start": 0}
        elif options.qp_solver == "qrqp":
            qp_opts.update({"print_iter": False, "print_header": False, "print_info": False})
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "error_on_fail": False,
            "qpsol": options.qp_solver,
            "qpsol_options": qp_opts,
            "max_iter": options.max_iter,
            "tol_pr": options.tol,
            "tol_du": options.tol_du,
            "min_step_size": 1e-14,
        }
        hess = _gauss_newton_hessian(tr, options)
        if hess is not None:
            opts["hess_lag"] = hess
        else:
            opts["convexify_strategy"] = "regularize"
        opts.update(options.raw)
        self._solver, self.build = build_nlpsol(
            "mpfc_sqp", "sqpmethod", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "sqpmethod", x0, params, lbx, ubx, lam_x, lam_g)


class RtiBackend(Backend):
    """Real-time iteration: preparation (linearize at the shifted plan) + feedback (one QP).

    :meth:`prepare` may run before the state is measured; :meth:`feedback` then solves one
    HPIPM QP whose only new data are the initial-state bounds. With ``rti_iterations`` > 1
    further full iterations follow while the step is larger than ``rti_tolerance``.
    """

    name = "rti"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        x, p = tr.nlp["x"], tr.nlp["p"]
        hess = _gauss_newton_hessian(tr, options)
        f, g = tr.nlp["f"], tr.nlp["g"]
        if hess is not None:
            H = hess(x, p, 1.0, ca.SX.zeros(tr.n_constraints))
        else:
            lam_g = ca.SX.sym("lam_g", tr.n_constraints)
            H = ca.hessian(f + ca.dot(lam_g, g), x)[0]
        A = ca.jacobian(g, x)
        grad = ca.gradient(f, x)
        self._qp_sparsity = {"h": H.sparsity(), "a": A.sparsity()}
        if hess is not None:
            prep = ca.Function("mpfc_rti_prep", [x, p], [H, grad, A, g, f])
        else:
            prep = ca.Function("mpfc_rti_prep", [x, p, lam_g], [H, grad, A, g, f])
        self._exact = hess is None
        self._prep, self.build = _compiled_function(prep, options)
        qp_opts: dict[str, Any] = {"error_on_fail": False}
        if options.qp_solver == "hpipm":
            qp_opts.update(_hpipm_structure(tr))
            qp_opts["hpipm"] = {"iter_max": 100, "mode": "speed"}
        elif options.qp_solver == "qrqp":
            qp_opts.update({"print_iter": False, "print_header": False, "print_info": False})
        self._qp = ca.conic("mpfc_rti_qp", options.qp_solver, self._qp_sparsity, qp_opts)
        self._prepared: tuple[np.ndarray, np.ndarray, list[Any]] | None = None

    def prepare(self, x_guess: np.ndarray, params: np.ndarray, lam_g: np.ndarray | None = None) -> float:
        """Linearize at ``x_guess`` (the shifted plan); ``params`` may hold a predicted z_init.

        Returns the preparation time (s).
        """
        t0 = time.perf_counter()
        if self._exact:
            out = self._prep(x_guess, params, np.zeros(self.tr.n_constraints) if lam_g is None else lam_g)
        else:
            out = self._prep(x_guess, params)
        self._prepared = (x_guess, params[self.tr.ocp.nz :].copy(), list(out))
        return time.perf_counter() - t0

    def feedback(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, SolverStatus, str]:
        """One QP at the prepared linearization with the measured initial state."""
        from .controller import SolverStatus

        if self._prepared is None:
            raise ConfigurationError("feedback: call prepare() first")
        xg, _, (H, grad, A, gval, fval) = self._prepared
        tr = self.tr
        lbx, ubx = tr.bounds(params)
        gv = np.asarray(gval).ravel()
        sol = self._qp(
            h=H, g=grad, a=A, lba=tr.lbg - gv, uba=tr.ubg - gv, lbx=lbx - xg, ubx=ubx - xg
        )
        stats = self._qp.stats()
        ok = bool(stats.get("success", False))
        message = str(stats.get("return_status", "unknown"))
        dx = np.asarray(sol["x"]).ravel()
        status = SolverStatus.SUCCESS if ok and np.isfinite(dx).all() else SolverStatus.FAILED
        return xg + dx, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_a"]).ravel(), float(fval), status, message

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        t0 = time.perf_counter()
        prep = self.prepare(x0, params, lam_g)
        iterations = 0
        feedback = 0.0
        xk = x0
        for _ in range(self.options.rti_iterations):
            if iterations > 0:
                prep += self.prepare(xk, params, lam_g)
            t1 = time.perf_counter()
            x_new, lam_x, lam_g, f, status, message = self.feedback(params)
            feedback += time.perf_counter() - t1
            iterations += 1
            step = np.max(np.abs(x_new - xk), initial=0.0)
            xk = x_new
            if not status.ok or step <= self.options.rti_tolerance:
                break
        del prep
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


def _compiled_function(fn: ca.Function, options: SolverOptions) -> tuple[ca.Function, BuildInfo]:
    from .codegen import build_function

    return build_function(fn, compiled=options.compiled, cache_dir=options.cache_dir)


_CLASSES: dict[str, type[Backend]] = {
    "ipopt": IpoptBackend,
    "fatrop": FatropBackend,
    "sqp": SqpBackend,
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
    return _CLASSES[options.backend](tr, options)
