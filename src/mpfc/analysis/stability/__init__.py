"""Theorem 1 of the paper checked on a problem, terminal ingredients designed, a closed-loop certificate.

Faulwasser & Findeisen (2008) give sufficient conditions for the path error of MPFC to
converge: assumptions A1-A7 and the conditions (i)-(iii) on the terminal region, the
terminal penalty E and the decrease condition (10). This package makes them checkable:

- :func:`check_stability` evaluates every condition on a :class:`~mpfc.PathFollowingProblem`
  (exactly where it can, by sampling where it must) and returns a :class:`StabilityReport`,
  one row per condition, each ``pass``, ``fail`` or ``not_checkable`` with its number and,
  on failure, where.
- :func:`design_terminal` linearizes the problem at its path's end equilibrium, tests
  stabilizability (PBH), solves the Riccati equation with the problem's weights for a
  quadratic terminal penalty and finds the largest level alpha of {E <= alpha} on which (10)
  holds with admissible inputs.
- :func:`value_certificate` checks V_{k+1} - V_k <= -(stage cost of the applied interval) on a
  closed loop (it backs :meth:`mpfc.SimulationResult.certificate`).

Coordinates follow the paper's proof: xi = (x - x_path(theta), theta - theta_end) and
w = (u, v), where x_path(theta) is the state on the path: r(theta) itself for a path in the
state space, ``x_eq + H^+ (r(theta) - r(theta_end))`` for an output-space path
(H = dh/dx at the end equilibrium x_eq; velocities and the like at their equilibrium values).

Sampling is not proof: a ``pass`` of a sampled row says that no counterexample was found
among the stated number of samples; a ``fail`` gives a counterexample.

The modules, by concept (import the public names from :mod:`mpfc.analysis.stability` itself):

- ``report``: :class:`CheckResult`, :class:`ConditionRow`, :class:`StabilityReport` (table, JSON);
- ``check``: :func:`check_stability`, which runs the rows of ``assumptions`` (A1-A7) and
  ``conditions`` ((i)-(iii));
- ``equilibrium``: :func:`end_equilibrium`, :func:`linearize_end` (PBH test) and their errors;
- ``design``: :func:`design_terminal`;
- ``certificate``: :func:`value_certificate`;
- ``sampling``: samples of the terminal region and of the region of interest;
- ``_setup``: the CasADi functions of one problem, the path states and the minimum over
  admissible inputs of (10); ``_helpers``: formatting and batch evaluation.
"""

from mpfc.analysis.stability.check import check_stability
from mpfc.analysis.stability.design import design_terminal
from mpfc.analysis.stability.equilibrium import (
    EndEquilibrium,
    Linearization,
    NotStabilizableError,
    TerminalDesignError,
    end_equilibrium,
    linearize_end,
)
from mpfc.analysis.stability.report import CheckResult, ConditionRow, StabilityReport
from mpfc.sim.certificate import value_certificate

__all__ = [
    "CheckResult",
    "ConditionRow",
    "StabilityReport",
    "EndEquilibrium",
    "Linearization",
    "NotStabilizableError",
    "TerminalDesignError",
    "end_equilibrium",
    "linearize_end",
    "check_stability",
    "design_terminal",
    "value_certificate",
]
