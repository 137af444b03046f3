"""The back-ends that are CasADi nlpsol solvers: ``ipopt``, ``fatrop`` and ``sqp`` (sqpmethod)."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from mpfc.ocp.codegen import BuildInfo, build_functions, build_nlpsol, compiler_available
from mpfc.ocp.transcription import Transcription
from mpfc.solvers.base import Backend, SolveOutput, _WallCap, ipopt_options
from mpfc.solvers.qp import exact_hessian, gauss_newton_hessian, qp_options, qp_plugin
from mpfc.solvers.registry import register
from mpfc.solvers.stagewise import stagewise_nlp, stagewise_sqp, stagewise_sqp_supported, stagewise_supported

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.solvers.options import SolverOptions

__all__ = ["IpoptBackend", "FatropBackend", "SqpBackend"]


@register
class IpoptBackend(Backend):
    """IPOPT, warm-started from the shifted previous solution (primal and dual).

    With ``max_time``, the warm solve has the cold start's rule as well as IPOPT's
    ``max_wall_time``: it stops (``time_limit``) at an iteration when the next one would end
    past the cap (:class:`~mpfc.solvers.base._WallCap`); IPOPT's own check, after an
    iteration, let a warm solve pass the cap by the iteration in flight.
    Compiled, such a solver is built from its NLP functions' cached library, with the callback
    (:func:`~mpfc.ocp.codegen.build_nlpsol`).
    """

    name = "ipopt"
    layout = "constraint"
    soft_constraints = True

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        opts = ipopt_options(options, options.ipopt.mu_init, warm=True)
        opts.update(options.raw)
        self._warm_cap = None if options.max_time is None else _WallCap(tr.nlp, options.max_time)
        self._warm, self.build = build_nlpsol(
            "mpfc_ipopt", "ipopt", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir,
            iteration_callback=self._warm_cap, optimization=options.build.optimization,
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """One warm-started IPOPT solve."""
        lbx, ubx = self.tr.bounds(params)
        if self._warm_cap is None:
            return self._call(self._warm, "ipopt", x0, params, lbx, ubx, lam_x, lam_g)
        return self._call_capped(self._warm, self._warm_cap, x0, params, lbx, ubx, lam_x, lam_g)


@register
class FatropBackend(Backend):
    """FATROP with structure detection on the stage-wise layout (dynamics rows x_{k+1} - F).

    Compiled, the NLP's functions and derivatives are built stage by stage
    (:mod:`mpfc.solvers.stagewise`: each stage's Jacobian columns and Lagrangian Hessian block
    generated once and called in a loop), compiled into one cached library, and FATROP is
    made around it (milliseconds): its own derivatives of the NLP, expanded to straight-line
    code, grew with the horizon (3.6 MB of C at N = 20). Interpreted, FATROP differentiates
    the expanded SX NLP itself.
    """

    name = "fatrop"
    layout = "constraint"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "structure_detection": "auto",
            "equality": list(tr.equality),
            "fatrop.print_level": 0,
            "fatrop.mu_init": options.fatrop.mu_init,
            "fatrop.max_iter": options.max_iter,
            "fatrop.tol": options.tol,
        }
        opts.update(options.raw)
        t0 = time.perf_counter()
        if options.compiled and compiler_available() is not None and stagewise_supported(tr):
            # the NLP's functions generated stage by stage into one cached library; the solver
            # finds them there by name instead of deriving (and expanding) its own
            fns, info = build_functions(stagewise_nlp(tr), compiled=True, cache_dir=options.cache_dir,
                                        optimization=options.build.optimization)
            if info.compiled:
                opts.pop("expand", None)  # an external oracle cannot be expanded
                opts["calc_lam_p"] = False
                self._solver = ca.nlpsol("mpfc_fatrop", "fatrop", fns[0], opts)
                self.build = replace(info, seconds=time.perf_counter() - t0)
                return
        self._solver, self.build = build_nlpsol(
            "mpfc_fatrop", "fatrop", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir,
            optimization=options.build.optimization,
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """One FATROP solve, warm-started in the primal only."""
        # this FATROP build rejects dual warm-start options: warm-start the primal only
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "fatrop", x0, params, lbx, ubx, None, None)


@register
class SqpBackend(Backend):
    """CasADi's sqpmethod with a Gauss-Newton (or regularized exact) Hessian and HPIPM QPs.

    Compiled, the NLP's functions (objective and constraints, their Jacobian, the Lagrangian's
    Hessian) are generated as C into one cached library and sqpmethod is built around it:
    CasADi 3.8.2 cannot load a saved sqpmethod with the HPIPM plugin, so the solver object is
    made anew at each construction (milliseconds) while the code it calls comes from the cache.
    Where :func:`~mpfc.solvers.stagewise.stagewise_sqp_supported` (no soft constraints; for the
    Gauss-Newton Hessian a least-squares cost) those functions are built stage by stage, so
    that their code and compile time stay flat in the horizon; otherwise from the whole NLP.
    """

    name = "sqp"
    layout = "bounds"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        t0 = time.perf_counter()
        opts: dict[str, Any] = {
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "error_on_fail": False,
            "qpsol": qp_plugin(options),
            "qpsol_options": qp_options(tr, options),
            "max_iter": options.max_iter,
            "tol_pr": options.tol,
            "tol_du": options.tol_du,
            "min_step_size": 1e-14,
        }
        exact = options.sqp.hessian == "exact"
        if exact:
            opts["convexify_strategy"] = "regularize"
        opts.update(options.raw)
        if options.compiled and compiler_available() is not None and stagewise_sqp_supported(tr, exact):
            # the NLP's functions and the Hessian generated stage by stage into one cached
            # library (their code does not grow with N); sqpmethod finds nlp_jac_fg and
            # nlp_grad there by name instead of deriving them from the whole NLP
            fns, info = build_functions(stagewise_sqp(tr, exact), compiled=True, cache_dir=options.cache_dir,
                                        optimization=options.build.optimization)
            if info.compiled:
                opts["hess_lag"] = fns[3]
                self._solver = ca.nlpsol("mpfc_sqp", "sqpmethod", fns[0], opts)
                self.build = replace(info, seconds=time.perf_counter() - t0)
                return
        hess = gauss_newton_hessian(tr, options)  # raises for a Gauss-Newton Hessian without least squares
        if hess is None:
            hess = exact_hessian(tr)
        x, p = tr.nlp["x"], tr.nlp["p"]
        oracle = ca.Function("mpfc_sqp_nlp", [x, p], [tr.nlp["f"], tr.nlp["g"]], ["x", "p"], ["f", "g"])
        if options.compiled:
            # the oracle's Jacobian is found in the same library by its name (jac_mpfc_sqp_nlp)
            (oracle, _, hess), info = build_functions((oracle, oracle.jacobian(), hess), compiled=True,
                                                      cache_dir=options.cache_dir)
        else:
            info = BuildInfo(False, False, None, 0.0)
            opts["expand"] = True
        opts["hess_lag"] = hess
        self._solver = ca.nlpsol("mpfc_sqp", "sqpmethod", oracle, opts)
        self.build = replace(info, seconds=time.perf_counter() - t0)

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """One warm-started sqpmethod solve."""
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "sqpmethod", x0, params, lbx, ubx, lam_x, lam_g)
