"""The input guard: every number a solve depends on is checked before any solver call.

A NaN or an infinity in the measured state, the time, the path parameter theta, the
solver's parameter vector, the warm start (primal and both duals) or the variable bounds
(NaN there; ``+-inf`` is a valid bound) is caught here, and the step is reported as
``SolverStatus.INVALID_INPUT`` with a message naming the field and the index, e.g.
``x[1]: expected a finite number, got nan``; the solver is not called (FATROP given a NaN
parameter never returns, see ``casadi_notes.md``). Path data, weights and bounds of a problem
are checked once, when the problem is built (:class:`~mpfc.ConfigurationError`).

The controller calls :func:`first_issue` from one place (``Controller.step``); it is also
public so that users can check their own measurements the same way.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpfc._validate import all_finite

__all__ = ["InputIssue", "first_issue", "check_array", "all_finite"]


@dataclass(frozen=True)
class InputIssue:
    """A non-finite (or NaN) number found by the guard.

    Attributes
    ----------
    field
        The input's name (``"x"``, ``"t"``, ``"theta"``, ``"parameters"``, ``"warm_start"``,
        ``"warm_start.lam_x"``, ``"warm_start.lam_g"``, ``"bounds.lower"``, ``"bounds.upper"``).
    index
        Position of the first offending entry (0 for a scalar).
    value
        The offending value (NaN, inf or -inf).
    allow_inf
        Whether infinities were allowed in this field (bounds).
    """

    field: str
    index: int
    value: float
    allow_inf: bool = False

    @property
    def message(self) -> str:
        """``field[index]: expected ..., got value``."""
        want = "a number or +-inf (not NaN)" if self.allow_inf else "a finite number"
        return f"{self.field}[{self.index}]: expected {want}, got {self.value}"


def check_array(field: str, values: Any, *, allow_inf: bool = False) -> InputIssue | None:
    """The first entry of ``values`` that is NaN (or, unless ``allow_inf``, infinite), or ``None``."""
    arr = np.asarray(values, dtype=float).ravel()
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    return InputIssue(field, i, float(arr[i]), allow_inf)


def first_issue(fields: Iterable[tuple[str, Any, bool]]) -> InputIssue | None:
    """The first issue over ``(field, values, allow_inf)`` triples, in the order given, or ``None``."""
    for field, values, allow_inf in fields:
        if values is None:
            continue
        issue = check_array(field, values, allow_inf=allow_inf)
        if issue is not None:
            return issue
    return None
