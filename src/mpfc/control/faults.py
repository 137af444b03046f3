"""Fault injection: make chosen solves fail on purpose, on any back-end.

:class:`Fault` says which solves fail and how; ``Controller(problem, faults=[Fault(...)])``
wraps the controller's back-end (whichever is registered under ``options.backend``) in a
:class:`FaultyBackend`, which passes every other call through unchanged. It is for tests, for
``mpfc stress`` and for users who want to see what their own set-up does when the solver
gives up.

==============  ===================================================================================
kind            what the faulty solve returns
==============  ===================================================================================
``max_iter``    the real solve's output, status ``MAX_ITER``
``infeasible``  the real solve's output, status ``INFEASIBLE``
``nan``         the output with every primal and dual entry NaN, status ``NUMERICAL_ERROR``
``nan_success`` the output with NaN entries but status ``SUCCESS`` (a solver that lies)
``timeout``     the real solve's output, status ``TIME_LIMIT``
``exception``   raises :class:`InjectedFault` (a ``RuntimeError``) instead of returning
``overrun``     sleeps ``overrun`` seconds, then the real output with the real status (the
                controller flags it ``TIME_LIMIT`` when ``max_time`` is set and exceeded)
==============  ===================================================================================

Solves are counted from 0 since the controller's last :meth:`~mpfc.Controller.reset`; a
step whose solve the input guard refused does not count.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError

__all__ = ["FAULT_KINDS", "Fault", "InjectedFault", "FaultyBackend"]

#: The kinds of fault a :class:`Fault` injects into a solve.
FAULT_KINDS = ("max_iter", "infeasible", "nan", "nan_success", "timeout", "exception", "overrun")


class InjectedFault(RuntimeError):
    """The exception a ``Fault(kind="exception")`` raises from the back-end."""


@dataclass(frozen=True)
class Fault:
    """Which solves fail, and how.

    Parameters
    ----------
    kind
        One of :data:`FAULT_KINDS`.
    start
        Index of the first faulty solve.
    burst
        Consecutive faulty solves per burst.
    period
        Healthy solves between bursts; ``None``: one burst only.
    steps
        Explicit solve indices instead of ``start``/``burst``/``period``.
    overrun
        Sleep of an ``overrun`` fault (s).
    """

    kind: str
    start: int = 0
    burst: int = 1
    period: int | None = None
    steps: Sequence[int] | None = None
    overrun: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigurationError(f"kind: expected one of {list(FAULT_KINDS)}, got {self.kind!r}")
        set_ = object.__setattr__
        set_(self, "start", val.integer("start", self.start, minimum=0))
        set_(self, "burst", val.integer("burst", self.burst))
        if self.period is not None:
            set_(self, "period", val.integer("period", self.period, minimum=0))
        if self.steps is not None:
            set_(self, "steps", tuple(val.integer(f"steps[{i}]", s, minimum=0) for i, s in enumerate(self.steps)))
        set_(self, "overrun", val.scalar("overrun", self.overrun, nonnegative=True))

    def hits(self, n: int) -> bool:
        """Whether solve number ``n`` (0-based) is faulty."""
        if self.steps is not None:
            return n in self.steps
        k = n - self.start
        if k < 0:
            return False
        if self.period is None:
            return k < self.burst
        return k % (self.burst + self.period) < self.burst


class FaultyBackend:
    """A back-end wrapper that injects :class:`Fault` s into chosen solves.

    Parameters
    ----------
    backend
        The real back-end (any registered one).
    faults
        The faults; where several hit one solve, the first listed applies.

    Attributes
    ----------
    solves
        Solves attempted since the last :meth:`reset_count`.
    injected
        ``(solve index, kind)`` of every fault injected.
    """

    def __init__(self, backend: Any, faults: Sequence[Fault]) -> None:
        if isinstance(faults, Fault):
            faults = [faults]
        faults = tuple(faults)
        if not all(isinstance(f, Fault) for f in faults):
            raise ConfigurationError(f"faults: expected a sequence of mpfc.control.faults.Fault, got {faults!r}")
        self.backend = backend
        self.faults = faults
        self.solves = 0
        self.injected: list[tuple[int, str]] = []

    def __getattr__(self, name: str) -> Any:  # everything else is the real back-end's
        return getattr(self.__dict__["backend"], name)

    def reset_count(self) -> None:
        """Count solves from 0 again (a new closed loop)."""
        self.solves = 0
        self.injected = []

    def solve_first(self, *args: Any, **kwargs: Any) -> Any:
        """The back-end's cold solve, with the faults applied."""
        return self._run(self.backend.solve_first, args, kwargs)

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        """The back-end's warm solve, with the faults applied."""
        return self._run(self.backend.solve, args, kwargs)

    def feedback(self, *args: Any, **kwargs: Any) -> Any:
        """The back-end's feedback (the warm solve of what it prepared), with the faults applied."""
        return self._run(self.backend.feedback, args, kwargs)

    def _run(self, fn: Any, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        from mpfc.solvers import SolverStatus

        n = self.solves
        self.solves += 1
        fault = next((f for f in self.faults if f.hits(n)), None)
        if fault is None:
            return fn(*args, **kwargs)
        self.injected.append((n, fault.kind))
        if fault.kind == "exception":
            raise InjectedFault(f"injected fault at solve {n}")
        if fault.kind == "overrun":
            time.sleep(fault.overrun)
        out = fn(*args, **kwargs)
        note = f"injected {fault.kind} at solve {n}"
        if fault.kind == "overrun":
            return out
        if fault.kind in ("nan", "nan_success"):
            nan = {k: np.full_like(np.asarray(getattr(out, k), dtype=float), np.nan) for k in ("x", "lam_x", "lam_g")}
            status = SolverStatus.SUCCESS if fault.kind == "nan_success" else SolverStatus.NUMERICAL_ERROR
            return dataclasses.replace(out, f=float("nan"), status=status, message=note, **nan)
        status = {"max_iter": SolverStatus.MAX_ITER, "infeasible": SolverStatus.INFEASIBLE,
                  "timeout": SolverStatus.TIME_LIMIT}[fault.kind]
        return dataclasses.replace(out, status=status, message=note)
