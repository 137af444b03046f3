"""The back-ends that are CasADi nlpsol solvers: ``ipopt``, ``fatrop`` and ``sqp`` (sqpmethod)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..codegen import build_nlpsol
from ..transcription import Transcription
from .base import Backend, SolveOutput, compiled_function, ipopt_options
from .qp import gauss_newton_hessian, qp_options, qp_plugin
from .registry import register

if TYPE_CHECKING:  # pragma: no cover
    from .options import SolverOptions

__all__ = ["IpoptBackend", "FatropBackend", "SqpBackend"]


@register
class IpoptBackend(Backend):
    """IPOPT, warm-started from the shifted previous solution (primal and dual)."""

    name = "ipopt"
    layout = "constraint"
    soft_constraints = True

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        opts = ipopt_options(options, options.mu_init, warm=True)
        opts.update(options.raw)
        self._warm, self.build = build_nlpsol(
            "mpfc_ipopt", "ipopt", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """One warm-started IPOPT solve."""
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._warm, "ipopt", x0, params, lbx, ubx, lam_x, lam_g)


@register
class FatropBackend(Backend):
    """FATROP with structure detection on the stage-wise layout (dynamics rows x_{k+1} - F)."""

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
            "fatrop.mu_init": options.mu_init,
            "fatrop.max_iter": options.max_iter,
            "fatrop.tol": options.tol,
        }
        opts.update(options.raw)
        self._solver, self.build = build_nlpsol(
            "mpfc_fatrop", "fatrop", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """One FATROP solve, warm-started in the primal only."""
        # this FATROP build rejects dual warm-start options: warm-start the primal only
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "fatrop", x0, params, lbx, ubx, None, None)


@register
class SqpBackend(Backend):
    """CasADi's sqpmethod with a Gauss-Newton (or regularized exact) Hessian and HPIPM QPs."""

    name = "sqp"
    layout = "bounds"

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        opts: dict[str, Any] = {
            "expand": True,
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
        hess = gauss_newton_hessian(tr, options)
        if hess is not None:
            # a user-supplied Hessian is not part of the solver's JIT: compile it on its own
            opts["hess_lag"] = compiled_function(hess, options)[0] if options.compiled else hess
        else:
            opts["convexify_strategy"] = "regularize"
        opts.update(options.raw)
        self._solver, self.build = build_nlpsol(
            "mpfc_sqp", "sqpmethod", tr.nlp, opts, compiled=options.compiled, cache_dir=options.cache_dir
        )

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """One warm-started sqpmethod solve."""
        lbx, ubx = self.tr.bounds(params)
        return self._call(self._solver, "sqpmethod", x0, params, lbx, ubx, lam_x, lam_g)
