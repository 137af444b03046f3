"""The record of one controller step, :class:`ControlStep`, and its predictions made when read.

A nominal step of the real-time feedback does not unpack its predicted trajectories: its record
keeps what they are made from (the values of a :class:`Predicted`) and makes all five on the first access of
any of them (the same values as an eager record's). :func:`control_step` and
:func:`lazy_control_step` build the same frozen record as ``ControlStep(...)`` from its values
in field order, in about a microsecond instead of several (see :mod:`mpfc._positional`); the
order of their arguments is pinned by a test that gives every field a distinct sentinel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

from mpfc._positional import positional
from mpfc.control.policy import PolicyAction, clip_plan
from mpfc.solvers import SolverStatus

__all__ = ["ControlStep", "Predicted", "control_step", "lazy_control_step", "NO_SLACK", "PREDICTIONS"]


@dataclass(frozen=True, eq=False)
class ControlStep:
    """The record of one controller step (immutable).

    Attributes
    ----------
    u
        The input to apply on [t_k, t_k + dt] (paper eq. 9).
    v
        The virtual input of the first interval (NaN for tracking).
    theta
        theta(t_k): the projection (8a) for path following, theta_ref(t_k) for tracking.
    t_pred, x_pred, u_pred, theta_pred, v_pred
        The predicted trajectories ((N+1,), (N+1, nx), (N, nu), (N+1,), (N,)); after a
        failed solve, the plan in use (see :mod:`mpfc.control.policy`) and the warm start's states.
    status
        The solver's outcome (see :class:`SolverStatus`; ``INVALID_INPUT`` when the input
        guard refused to solve, see :mod:`mpfc.control.guard`).
    fallback
        Whether the input came from the failure policy (``action`` is not ``NOMINAL``).
    action
        Where the input came from: :class:`~mpfc.control.policy.PolicyAction` (``NOMINAL``, ``PLAN``
        = the shifted previous plan, ``SAFE_STOP`` = the safe input).
    cold_start
        Whether this step's solve started cold (first step, or after k consecutive failures).
    iterations, solve_time
        Solver iterations, and the back-end's wall time for this step (s): its preparation
        and its feedback phase together.
    preparation_time
        Wall time of the :meth:`Controller.prepare` that preceded this step (s): the work
        that needs no measurement (the shift of the previous plan; for ``rti`` the
        linearization), done after the previous input was sent; at the first step there is
        nothing to prepare.
    feedback_time
        Wall time of :meth:`Controller.feedback`, from the measurement entering the call to
        the input leaving it (s): the projection (8a), the solve (for ``rti`` its QP; for the
        other back-ends the whole solve), the checks, the fallback and the packing.
    cost
        The optimal value V_k of the OCP (NaN on failure).
    message
        The solver's own status text (the raw value for ``SOLVER_INTERNAL``), the guard's
        finding, or the violated bound for ``INFEASIBLE_INITIAL_STATE``.
    slack
        Largest slack over the horizon per soft group (:mod:`mpfc.problem.soft`; empty without soft
        groups, NaN after a failed solve).
    wall_time
        Wall time of the back-end's calls for this step measured by the controller: its
        preparation (in :meth:`Controller.prepare`) and its solve or feedback (s; 0 when the
        guard refused to solve); ``max_time`` is checked against it (not at the first step,
        the cold solve before the loop).

    A nominal step of :meth:`Controller.feedback` makes the five predictions when they are
    first read (the same values; the real-time feedback leaves that work to the reader).
    """

    u: np.ndarray
    v: float
    theta: float
    t_pred: np.ndarray
    x_pred: np.ndarray
    u_pred: np.ndarray
    theta_pred: np.ndarray
    v_pred: np.ndarray
    status: SolverStatus
    fallback: bool
    iterations: int
    solve_time: float
    preparation_time: float
    feedback_time: float
    cost: float
    message: str
    action: PolicyAction = PolicyAction.NOMINAL
    cold_start: bool = False
    slack: Mapping[str, float] = field(default_factory=dict)
    wall_time: float = 0.0

    @property
    def success(self) -> bool:
        """True when the solve converged and its input was applied."""
        return self.status.ok and not self.fallback


class Predicted(NamedTuple):
    """What a lazy :class:`ControlStep`'s five predictions are made from (read by name)."""

    t: float  #: t_k
    offsets: np.ndarray  #: t_pred - t_k, (N+1,)
    x: np.ndarray  #: the solution vector
    z_index: np.ndarray  #: the stages' rows of z in ``x``, (N+1, nz)
    nx: int  #: the model's states (z = [x, theta])
    plan: np.ndarray  #: the plan w, (N, nw) (clipped to its bounds when first read)
    nu: int  #: the model's inputs (w = [u, v])
    no_v: np.ndarray | None  #: tracking's v_pred (NaN), or None: v is the plan's column nu
    w_lb: np.ndarray  #: the plan's bounds
    w_ub: np.ndarray


class _Prediction:
    # A prediction field of a ControlStep made on its first access (a non-data descriptor: a
    # value in the instance's dictionary, as ControlStep(...) sets it, wins). The real-time
    # feedback leaves the predicted trajectories to whoever reads them: its record keeps
    # "_predicted" (the values of a Predicted), and the first access of any of them makes all five as the
    # eager record has them (read-only views of one unpacked z and of the plan, clipped by
    # mpfc.control.policy.clip_plan then). No docstring, so that the API docs do not list the
    # five beside the class's Attributes.

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, step: Any, owner: Any = None) -> Any:
        if step is None:
            return self
        d = step.__dict__
        if self.name not in d:
            p = Predicted._make(d["_predicted"])  # the values in field order, read by name
            z = p.x[p.z_index]  # a new array (fancy indexing): the predictions are views of it
            z.setflags(write=False)
            clip_plan(p.plan, p.w_lb, p.w_ub)  # if the policy has not clipped it yet
            t_pred = p.t + p.offsets
            t_pred.setflags(write=False)
            d.update(t_pred=t_pred, x_pred=z[:, :p.nx], theta_pred=z[:, p.nx], u_pred=p.plan[:, :p.nu],
                     v_pred=p.plan[:, p.nu] if p.no_v is None else p.no_v)
        return d[self.name]


PREDICTIONS = ("t_pred", "x_pred", "u_pred", "theta_pred", "v_pred")
"""The fields of :class:`ControlStep` a lazy record makes on first access."""
for _name in PREDICTIONS:
    setattr(ControlStep, _name, _Prediction(_name))
# ControlStep(...) with its 20 keywords costs ~4 us (the dataclass's __init__); these ~1 us: the
# same frozen record, eager (every field) or with the predictions made on first access
control_step = positional(ControlStep)
"""``ControlStep`` from its 20 field values in field order (no defaults)."""
lazy_control_step = positional(ControlStep, omit=PREDICTIONS, extra=("_predicted",))
"""``ControlStep`` from its field values in field order but the five predictions, then the
values of a :class:`Predicted` in field order (a tuple), which they are made from when first read."""
NO_SLACK: Mapping[str, float] = MappingProxyType({})
"""The slack of a step without soft groups (shared: read-only)."""
