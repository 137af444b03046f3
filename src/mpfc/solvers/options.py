"""Options of the per-step OCP solve (below the controller and every back-end)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import casadi as ca

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.solvers.registry import backend_class

__all__ = ["SolverOptions"]


@dataclass(frozen=True)
class SolverOptions:
    """Options of the per-step OCP solve.

    Attributes
    ----------
    backend
        ``"ipopt"`` (default), ``"fatrop"``, ``"sqp"``, ``"riccati"`` or ``"rti"``; see
        :mod:`mpfc.solvers`.
    compiled
        Generate C code for the solver's functions, compile it with the machine's C compiler
        and cache it on disk (see :mod:`mpfc.ocp.codegen`); falls back to interpreted evaluation
        with a warning when there is no compiler.
    cache_dir
        Where compiled code is cached (default: ``$MPFC_CACHE_DIR`` or ``~/.cache/mpfc``).
    max_iter
        Iteration cap per step (IPOPT/FATROP/SQP iterations).
    max_time
        Wall-time cap per step in the loop (s), or ``None``. IPOPT checks it once per
        iteration, ``riccati`` once per SQP iteration; for every back-end a solve that took
        longer is reported as ``TIME_LIMIT`` and the fallback applies. The cold first solve,
        which runs before the loop, is not capped by it (``first_max_iter`` caps it).
    first_max_iter
        Iteration cap of the cold first solve (IPOPT).
    tol
        Convergence tolerance (IPOPT/FATROP ``tol``, SQP primal tolerance).
    tol_du
        SQP dual (stationarity) tolerance; the robot's cost is scaled by 1e5.
    mu_init
        Initial barrier parameter for warm-started steps (IPOPT, FATROP); a small value keeps
        a warm start close to the previous solution.
    first_mu_init
        Initial barrier parameter for the first (cold) solve.
    hessian
        ``"gauss-newton"`` (from the least-squares cost) or ``"exact"`` (regularized) for
        ``sqp`` and ``rti``.
    qp_solver
        The QP solver of ``sqp`` and ``rti``: ``None`` (default) takes, for ``rti``, mpfc's
        Riccati interior point (``"riccati"``, see :mod:`mpfc.solvers.riccati_qp`) where the problem
        allows it (least-squares cost, Gauss-Newton Hessian, no terminal equalities) and
        HPIPM otherwise; for ``sqp``, HPIPM. A CasADi plugin name (``"hpipm"``, ``"qrqp"``,
        ``"piqp"``, ...) gives ``rti`` its active-set predictor with that QP solver.
    rti_iterations
        Largest number of SQP iterations per step of ``rti`` (1 = plain real-time iteration).
    rti_tolerance
        ``rti`` does another iteration while the step's largest entry exceeds this.
    rti_feedback
        What ``rti`` on the Riccati QP does after the measurement: ``"qp"`` (default) solves
        the QP for the measured initial state; ``"sensitivity"`` solves it in the preparation
        for the predicted initial state (the shifted plan's) and the feedback moves that
        solution along its first-order sensitivity to the initial state (the Riccati gains
        of the interior point's last Newton system: the advanced-step controller of Zavala &
        Biegler, 2009). The feedback is then a few matrix-vector products; the input is exact
        where the measurement equals the prediction and first-order accurate around it.
    ipm_iterations
        Largest number of interior-point iterations per QP of ``riccati`` (it stops earlier
        once the QP is solved; the generated code skips the remaining ones).
    raw
        Extra options passed unchanged to the back-end's CasADi solver.
    """

    backend: str = "ipopt"
    compiled: bool = False
    cache_dir: str | None = None
    max_iter: int = 200
    max_time: float | None = None
    first_max_iter: int = 500
    tol: float = 1e-8
    tol_du: float = 1e-4
    mu_init: float = 1e-4
    first_mu_init: float = 1e-1
    hessian: str = "gauss-newton"
    qp_solver: str | None = None
    rti_iterations: int = 1
    rti_tolerance: float = 1e-3
    rti_feedback: str = "qp"
    ipm_iterations: int = 50
    raw: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        backend_class(self.backend)  # raises, naming the registered back-ends
        if self.hessian not in ("gauss-newton", "exact"):
            raise ConfigurationError(f"hessian: expected 'gauss-newton' or 'exact', got {self.hessian!r}")
        if self.qp_solver is not None and self.qp_solver != "riccati" and (
            not isinstance(self.qp_solver, str) or not ca.has_conic(self.qp_solver)
        ):
            raise ConfigurationError(
                f"qp_solver: expected None, 'riccati' or a CasADi QP plugin name (hpipm, qrqp, ...), got {self.qp_solver!r}"
            )
        if self.rti_feedback not in ("qp", "sensitivity"):
            raise ConfigurationError(f"rti_feedback: expected 'qp' or 'sensitivity', got {self.rti_feedback!r}")
        set_(self, "compiled", bool(self.compiled))
        if self.cache_dir is not None and not isinstance(self.cache_dir, (str, os.PathLike)):
            raise ConfigurationError(f"cache_dir: expected a directory path, got {self.cache_dir!r}")
        set_(self, "max_iter", val.integer("max_iter", self.max_iter))
        set_(self, "first_max_iter", val.integer("first_max_iter", self.first_max_iter))
        set_(self, "rti_iterations", val.integer("rti_iterations", self.rti_iterations))
        set_(self, "ipm_iterations", val.integer("ipm_iterations", self.ipm_iterations))
        if self.rti_feedback == "sensitivity" and self.rti_iterations != 1:
            raise ConfigurationError(
                f"rti_feedback: 'sensitivity' is one real-time iteration (rti_iterations=1), got rti_iterations={self.rti_iterations}")
        if self.max_time is not None:
            set_(self, "max_time", val.scalar("max_time", self.max_time, positive=True))
        for name in ("tol", "tol_du", "mu_init", "first_mu_init", "rti_tolerance"):
            set_(self, name, val.scalar(name, getattr(self, name), positive=True))
        if not isinstance(self.raw, Mapping):
            raise ConfigurationError(f"raw: expected a mapping of solver options, got {self.raw!r}")
        set_(self, "raw", MappingProxyType(dict(self.raw)))
