"""CasADi QP plugins for ``sqp`` and the active-set ``rti``, and their Gauss-Newton Hessian."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import casadi as ca

from mpfc.errors import ConfigurationError
from mpfc.ocp.transcription import Transcription

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.solvers.options import SolverOptions

__all__ = ["qp_plugin", "qp_options", "gauss_newton_hessian", "exact_hessian"]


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


def qp_plugin(options: SolverOptions) -> str:
    """The CasADi QP plugin of ``sqp`` and the active-set ``rti`` (HPIPM unless named)."""
    qp_solver = options.settings.qp_solver  # SqpSettings or RtiSettings
    if qp_solver == "riccati":
        raise ConfigurationError(
            f"{options.backend}.qp_solver: 'riccati' is mpfc's own QP solver, used by backend='riccati' and 'rti'; "
            f"backend {options.backend!r} needs a CasADi QP plugin (hpipm, qrqp, ...)"
        )
    return qp_solver or "hpipm"


def qp_options(tr: Transcription, options: SolverOptions) -> dict[str, Any]:
    """Options of the QP plugin of ``sqp`` and ``rti`` (HPIPM gets the OCP structure)."""
    opts: dict[str, Any] = {"error_on_fail": False}
    plugin = qp_plugin(options)
    if plugin == "hpipm":
        opts.update(_hpipm_structure(tr))
        opts["hpipm"] = {"iter_max": 100, "mode": "speed", "warm_start": 0}
    elif plugin == "qrqp":
        opts.update({"print_iter": False, "print_header": False, "print_info": False})
    return opts


def gauss_newton_hessian(tr: Transcription, options: SolverOptions) -> ca.Function | None:
    """2 J'J of the least-squares residual, as the solver's Lagrangian Hessian (None: exact)."""
    if options.settings.hessian == "exact":  # SqpSettings or RtiSettings
        return None
    if tr.residual is None:
        raise ConfigurationError(
            f"{options.backend}.hessian: 'gauss-newton' needs a least-squares cost (the default quadratic cost); "
            f"this problem has {tr.ocp.not_least_squares or 'a user stage or terminal cost'}: "
            f"use {options.backend}.hessian='exact'"
        )
    x, p = tr.nlp["x"], tr.nlp["p"]
    J = ca.jacobian(tr.residual, x)
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", tr.n_constraints)
    H = 2 * lam_f * ca.mtimes(J.T, J)
    return ca.Function("mpfc_gn_hess", [x, p, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def exact_hessian(tr: Transcription) -> ca.Function:
    """The Hessian of the Lagrangian lam_f f + lam_g' g (the solver's ``hess_lag``)."""
    x, p = tr.nlp["x"], tr.nlp["p"]
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", tr.n_constraints)
    H, _ = ca.hessian(lam_f * tr.nlp["f"] + ca.dot(lam_g, tr.nlp["g"]), x)
    return ca.Function("mpfc_hess_lag", [x, p, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
