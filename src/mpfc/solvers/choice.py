"""The back-end ``"auto"`` (the default of :class:`~mpfc.solvers.options.SolverOptions`):
which registered back-end solves a problem, and why.

``auto`` takes ``riccati`` (the Gauss-Newton SQP on the Riccati interior point, converged
every step, the fastest converged back-end) when it supports every feature of the problem,
and ``ipopt`` otherwise. What ``riccati`` refuses (:func:`riccati_refusal`): a cost that is
not least squares (a user stage or terminal cost: no Gauss-Newton Hessian) and terminal
equality constraints (``terminal_on_path``); and ``raw`` solver options, which only IPOPT
reads. Soft constraints, corridors, general constraints, input delays, tracking problems and
the contouring error model are all within ``riccati``.

``auto`` keeps the options' ``compiled``: interpreted, ``riccati`` needs no build and is
already far faster per step than IPOPT (``examples/agv_aisle.toml``: median 0.55 ms against
38 ms); ``compiled = true`` makes it faster still (0.11 ms) after a one-time build of the
problem's C code (``benchmarks/backend_auto.py``). Every other back-end is chosen by naming it (``backend = "ipopt"``, ...): an
explicit back-end is never changed. The choice, with its reason, is
:class:`BackendChoice`, which the controller keeps (``Controller.backend_choice``) and the run
records (``backend_choice`` of its metadata).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.problem.augmented import OCP
    from mpfc.solvers.options import SolverOptions

__all__ = ["AUTO", "BackendChoice", "choose_backend", "riccati_refusal"]

AUTO = "auto"
"""The back-end name that lets :func:`choose_backend` choose."""

FAST = "riccati"
"""What ``auto`` takes where the problem allows it."""


@dataclass(frozen=True)
class BackendChoice:
    """The back-end that solves a problem and why.

    Attributes
    ----------
    backend
        The back-end's registered name (never ``"auto"``).
    automatic
        True when ``auto`` chose it, False when the options named it.
    reason
        Why, in words (for ``mpfc run``, ``mpfc check`` and the run's record).
    options
        The options with ``backend`` set to it (what the controller builds).
    """

    backend: str
    automatic: bool
    reason: str
    options: SolverOptions

    def line(self) -> str:
        """One line for a command's output: ``backend: riccati (auto: ...)``."""
        how = "auto: " if self.automatic else ""
        return f"backend: {self.backend}{' compiled' if self.options.compiled else ''} ({how}{self.reason})"


def riccati_refusal(ocp: OCP) -> str | None:
    """What the problem has that ``riccati`` (and ``rti`` on the Riccati QP) cannot take, in
    words, or None when it takes every feature of the problem."""
    if ocp.Ls is None or ocp.Es is None:
        what = ocp.not_least_squares or "a user stage or terminal cost"
        return f"the cost is not least squares ({what}), so there is no Gauss-Newton Hessian"
    if ocp.ce is not None and ocp.ce_lb is not None and np.any(np.asarray(ocp.ce_lb) >= 0):
        return "terminal equality constraints (terminal_on_path), and riccati takes inequalities only"
    return None


def choose_backend(ocp: OCP, options: SolverOptions) -> BackendChoice:
    """The back-end for ``ocp``: ``options.backend`` when it names one; for ``"auto"``,
    ``riccati`` where it takes every feature of the problem, else ``ipopt`` (see the module)."""
    if options.backend != AUTO:
        return BackendChoice(options.backend, False, "named in the solver options", options)
    if options.raw:
        why = f"raw solver options {sorted(options.raw)} are IPOPT's"
        return BackendChoice("ipopt", True, f"{why}; riccati would not read them", options.with_backend("ipopt"))
    refusal = riccati_refusal(ocp)
    if refusal is not None:
        return BackendChoice("ipopt", True, f"riccati cannot take this problem: {refusal}",
                             options.with_backend("ipopt"))
    features = "least-squares cost, no terminal equalities" + (", soft constraints as L1 slacks" if ocp.soft else "")
    if options.compiled:
        build = "its C code is built on first use (seconds to a minute, then cached)"
    else:
        build = "interpreted; compiled = true makes each step several times faster after a one-time build"
    reason = f"riccati takes every feature of the problem ({features}); {build}"
    return BackendChoice(FAST, True, reason, options.with_backend(FAST))
