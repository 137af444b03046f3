"""The solver layer: options, statuses and the back-ends for the per-step OCP, selectable by name.

===========  ==================================================================================
``auto``     the default: ``riccati`` where it takes every feature of the problem, else
             ``ipopt`` (:mod:`~mpfc.solvers.choice`, which says why).
``ipopt``    interior point (MUMPS), the most general; warm-started primal and dual.
``fatrop``   structure-exploiting interior point (Riccati) on the stage-wise layout.
``sqp``      SQP with a Gauss-Newton Hessian from the least-squares cost (or the exact Hessian,
             regularized) and HPIPM, a structure-exploiting QP solver, for the QPs.
``riccati``  Gauss-Newton SQP whose QPs are solved by a Riccati-recursion interior point,
             generated as C by CasADi with the problem's functions: one compiled call per SQP
             iteration (see :mod:`mpfc.solvers.riccati_qp`); the fastest converged back-end.
``rti``      real-time iteration: one Gauss-Newton SQP iteration per sampling instant, split into
             a preparation phase (linearization at the shifted plan, before the measurement)
             and a feedback phase (the QP with the measured state: the Riccati interior point,
             or the active-set predictor with HPIPM).
===========  ==================================================================================

Every back-end's first step is solved by IPOPT from a cold start (a converged first problem
before the loop, as real-time schemes require); every later step by the back-end itself.

Modules, each below the next: :mod:`~mpfc.solvers.status` and :mod:`~mpfc.solvers.registry`
(no back-end imported), :mod:`~mpfc.solvers.options`, :mod:`~mpfc.solvers.base` (the base
class, the cold first solve), then one module per family: :mod:`~mpfc.solvers.nlpsol`
(``ipopt``, ``fatrop``, ``sqp``), :mod:`~mpfc.solvers.active_set_rti`,
:mod:`~mpfc.solvers.riccati_qp` (the Riccati interior-point QP as CasADi Functions) and
:mod:`~mpfc.solvers.riccati_sqp` (``riccati`` and the Riccati ``rti``). A back-end is
registered once, by name, with its transcription layout (:func:`register`).
"""

from __future__ import annotations

from mpfc.solvers import nlpsol, riccati_sqp  # noqa: F401  (importing them registers the back-ends)
from mpfc.solvers.base import Backend, SolveOutput
from mpfc.solvers.options import (
    BuildSettings,
    FatropSettings,
    IpoptSettings,
    RiccatiSettings,
    RtiSettings,
    SolverOptions,
    SqpSettings,
)
from mpfc.solvers.registry import backend_class, backend_names, layout_of, make_backend, register
from mpfc.solvers.status import SolverStatus

BACKENDS: tuple[str, ...] = backend_names()
"""The registered back-end names."""

__all__ = [
    "BACKENDS",
    "SolverOptions",
    "BuildSettings",
    "IpoptSettings",
    "FatropSettings",
    "SqpSettings",
    "RiccatiSettings",
    "RtiSettings",
    "SolverStatus",
    "SolveOutput",
    "Backend",
    "make_backend",
    "layout_of",
    "backend_class",
    "backend_names",
    "register",
]
