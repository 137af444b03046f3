"""The failure policy: what a controller applies when a step's solve fails, and how it recovers.

The policy is a small state machine, kept apart from the solvers so that it can be read,
tested and re-implemented (the exported C controller implements the same rules). Per
controller step, after the solve (or after the input guard refused to solve):

=====================  =====================================================================
situation              applied input ``w = (u, v)`` (``v`` only for path following)
=====================  =====================================================================
solve succeeded        ``plan[0]`` of the new plan; the plan is stored with age 0, the failure
                       count is reset to 0. Action ``NOMINAL``.
solve failed, a plan   the age grows by one; while ``age <= plan_steps`` (default N - 1):
exists                 ``plan[age]``, the previous plan shifted by the steps since it was
                       solved. Action ``PLAN``. (With a control period of dt / m the age
                       counts control steps: ``plan[age // m]`` while ``age <= m * plan_steps``.)
plan used up, or none  the safe input: ``safe_input(x)`` if given (clipped to the input
                       bounds; if it raises or returns a wrong size or a non-finite value,
                       the default instead), else the admissible input nearest zero,
                       ``clip(0, lb, ub)`` per component (``v`` likewise: theta stops).
                       For chains of integrators :class:`mpfc.problem.viability.BrakingStop` brings
                       every chain to rest instead (the input nearest zero holds a chain's
                       last state: an xy table's acceleration). Action ``SAFE_STOP``.
=====================  =====================================================================

Warm start of the next solve: ``cold_start`` is true after ``cold_start_after``
consecutive failures (default 3), and while there is no stored plan: the controller then
forgets every solver memory and theta (a fresh controller's solve from that state). Before
that, the next solve is warm-started from the *last successful* solution, shifted by
``age + 1`` control steps (stages, or fractions of one); a failed solve's iterate is never used, so a failure cannot poison
later solves. The first successful solve is applied at once (nominal control resumes in
the step the solver succeeds again).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError

__all__ = ["PolicyAction", "FailurePolicy", "PolicyDecision", "PolicyState", "clip_plan", "nearest_zero"]


class PolicyAction(enum.Enum):
    """Where a step's applied input came from."""

    NOMINAL = "nominal"
    PLAN = "plan"
    SAFE_STOP = "safe_stop"


@dataclass(frozen=True)
class FailurePolicy:
    """The rules of :mod:`mpfc.control.policy` (see its table).

    Parameters
    ----------
    cold_start_after
        Consecutive failed steps after which the next solve starts cold (k, default 3).
    plan_steps
        Largest age (steps since the plan was solved) at which a plan is still applied;
        ``None``: N - 1, the whole plan.
    safe_input
        ``safe_input(x) -> u``: the input applied once no plan is left (the measured state
        ``x`` as a NumPy array), e.g. :class:`mpfc.problem.viability.BrakingStop`. ``None``: the
        admissible input nearest zero.
    """

    cold_start_after: int = 3
    plan_steps: int | None = None
    safe_input: Callable[[np.ndarray], Any] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "cold_start_after", val.integer("cold_start_after", self.cold_start_after))
        if self.plan_steps is not None:
            object.__setattr__(self, "plan_steps", val.integer("plan_steps", self.plan_steps, minimum=0))
        if self.safe_input is not None and not callable(self.safe_input):
            raise ConfigurationError(f"safe_input: expected a function safe_input(x) -> u, got {self.safe_input!r}")


@dataclass(frozen=True, eq=False)
class PolicyDecision:
    """What the policy applies at one step.

    Attributes
    ----------
    w
        The applied first-stage input (u, and v for path following), (nw,).
    plan
        The input trajectory shown as this step's prediction, (N, nw): the new plan, the
        stored plan shifted by its age (last row repeated), or the safe input repeated.
    action
        :class:`PolicyAction`.
    age
        Steps since the plan in use was solved (0 for a successful step; -1 without a plan).
    failures
        Consecutive failed steps, this one included (0 after a success).
    cold_start
        Whether the next solve starts cold.
    note
        Why the safe input's default was used instead of ``safe_input`` (empty otherwise).
    """

    w: np.ndarray
    plan: np.ndarray
    action: PolicyAction
    age: int
    failures: int
    cold_start: bool
    note: str = ""


def clip_plan(plan: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Clip ``plan`` to ``[lb, ub]`` in place and make it read-only, once: a read-only ``plan``
    is taken as clipped already (returned unchanged). NaN stays NaN, as with ``numpy.clip``
    (whose wrapper costs ~10 us per call, most of a real-time feedback's packing)."""
    if plan.flags.writeable:
        np.maximum(plan, lb, out=plan)
        np.minimum(plan, ub, out=plan)
        plan.setflags(write=False)  # kept and shown as the step's plan: read-only, so never changed
    return plan


def nearest_zero(lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """The point of the box [lb, ub] nearest zero: ``clip(0, lb, ub)`` per component."""
    return np.clip(np.zeros(np.shape(lb)), lb, ub)


class PolicyState:
    """The policy's memory for one closed loop (owned by a controller; see :mod:`mpfc.control.policy`).

    Parameters
    ----------
    policy
        The rules.
    horizon
        N, the plan's length.
    w_lb, w_ub
        Bounds of the stage input w = (u[, v]).
    nu
        Number of real inputs u (the first ``nu`` entries of w); ``safe_input`` gives those.
    ticks
        Steps per interval of the plan (a control period of dt / ticks, see
        :class:`~mpfc.Controller`): the age counts steps, the plan's row ``age // ticks`` applies,
        and a plan lasts ``plan_steps * ticks`` steps.
    """

    def __init__(self, policy: FailurePolicy, horizon: int, w_lb: np.ndarray, w_ub: np.ndarray, nu: int, *,
                 ticks: int = 1) -> None:
        self.policy = policy
        self.ticks = int(ticks)
        self.horizon = int(horizon)
        self.w_lb = np.asarray(w_lb, dtype=float)
        self.w_ub = np.asarray(w_ub, dtype=float)
        self.nu = int(nu)
        self.plan_steps = self.horizon - 1 if policy.plan_steps is None else min(policy.plan_steps, self.horizon - 1)
        self.reset()

    def reset(self) -> None:
        """Forget the plan and the failure count (a new closed loop)."""
        self._plan: np.ndarray | None = None
        self.age = -1
        self.failures = 0

    @property
    def plan(self) -> np.ndarray | None:
        """The stored plan (N, nw), clipped to the bounds and read-only (``None`` without one)."""
        if self._plan is not None:
            clip_plan(self._plan, self.w_lb, self.w_ub)  # a plan accept() left to clip
        return self._plan

    @plan.setter
    def plan(self, plan: np.ndarray | None) -> None:
        self._plan = plan

    def settle(self) -> None:
        """Clip a plan :meth:`accept` kept now (what its first use does; the controller calls
        it in ``prepare``, and before new bounds are applied)."""
        if self._plan is not None:
            clip_plan(self._plan, self.w_lb, self.w_ub)

    @property
    def cold_start(self) -> bool:
        """Whether the next solve must start cold (no plan, or k consecutive failures)."""
        return self._plan is None or self.failures >= self.policy.cold_start_after

    def succeeded(self, plan: np.ndarray) -> PolicyDecision:
        """A successful solve with input trajectory ``plan`` (N, nw): apply its first input."""
        self.accept(np.array(plan, dtype=float))  # a copy: the caller's array is not changed
        kept = self.plan
        assert kept is not None
        return PolicyDecision(kept[0].copy(), kept, PolicyAction.NOMINAL, 0, 0, False)

    def accept(self, plan: np.ndarray) -> None:
        """:meth:`succeeded` without its :class:`PolicyDecision` and without clipping now (the
        real-time feedback's nominal step): ``plan``, a writable float array (N, nw) nothing
        else writes, is kept as the plan (age 0, no failures); :func:`clip_plan` clips it to
        the bounds in place and makes it read-only when it is first used (:attr:`plan`: the
        controller's next ``prepare``, or whoever reads it first). Its first row, clipped, is
        the input to apply (action ``NOMINAL``)."""
        self._plan, self.age, self.failures = plan, 0, 0

    def failed(self, x: np.ndarray) -> PolicyDecision:
        """A failed (or refused) solve at measured state ``x``: the shifted plan or the safe input."""
        self.failures += 1
        if self.plan is not None:
            self.age += 1
            if self.age <= self.plan_steps * self.ticks:
                row = self.age // self.ticks
                shifted = np.vstack([self.plan[row:], np.repeat(self.plan[-1:], row, axis=0)])
                return PolicyDecision(shifted[0].copy(), shifted, PolicyAction.PLAN, self.age, self.failures,
                                      self.cold_start)
        w, note = self.safe(x)
        return PolicyDecision(w, np.tile(w, (self.horizon, 1)), PolicyAction.SAFE_STOP, self.age, self.failures,
                              self.cold_start, note)

    def safe(self, x: np.ndarray) -> tuple[np.ndarray, str]:
        """The safe stage input at ``x`` and, if ``safe_input`` could not be used, why."""
        w = nearest_zero(self.w_lb, self.w_ub)
        fn = self.policy.safe_input
        if fn is None:
            return w, ""
        try:
            u = np.asarray(fn(np.array(x, dtype=float)), dtype=float).ravel()
        except Exception as exc:  # a user's function: report it and stop safely anyway
            return w, f"safe_input raised {type(exc).__name__}: {exc}; applied the input nearest zero"
        if u.size != self.nu or not np.isfinite(u).all():
            return w, f"safe_input returned {u.tolist()} (expected {self.nu} finite numbers); applied the input nearest zero"
        w[: self.nu] = np.clip(u, self.w_lb[: self.nu], self.w_ub[: self.nu])
        return w, ""
