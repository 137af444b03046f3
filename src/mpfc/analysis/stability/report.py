"""The report of :func:`~mpfc.analysis.stability.check_stability`: one row per condition, as a table or JSON.

:class:`CheckResult` is the outcome of one condition, :class:`ConditionRow` one row (name,
result, number, detail, where) and :class:`StabilityReport` the rows of one problem with
its end equilibrium and settings, printable as a plain-text table or JSON.
"""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mpfc.analysis.stability.equilibrium import EndEquilibrium

__all__ = ["CheckResult", "ConditionRow", "StabilityReport"]


class CheckResult(str, enum.Enum):
    """Outcome of one condition of the report."""

    PASS = "pass"
    FAIL = "fail"
    NOT_CHECKABLE = "not_checkable"


@dataclass(frozen=True)
class ConditionRow:
    """One condition of a :class:`StabilityReport` (immutable).

    Attributes
    ----------
    condition
        Its name: ``"A1"``, ..., ``"A7"``, ``"(i)"``, ``"(ii) decrease"``, ...
    result
        :class:`CheckResult`.
    value
        The number the result rests on (a margin, a residual, a worst value; its meaning is
        stated in ``detail``), or ``None``.
    detail
        What was checked, the numbers and, on failure, where.
    where
        On failure (or for the worst sample), the point as a mapping of names to values
        (states by the model's names, ``theta``, inputs, ``v``), else ``None``.
    """

    condition: str
    result: CheckResult
    value: float | None
    detail: str
    where: Mapping[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"condition", "result", "value", "detail"}`` (JSON-ready; non-finite values as None)."""
        return {"condition": self.condition, "result": self.result.value, "value": _json_number(self.value),
                "detail": self.detail}


@dataclass(frozen=True)
class StabilityReport:
    """The conditions of Theorem 1 on one problem, one :class:`ConditionRow` each.

    Attributes
    ----------
    rows
        The rows in the paper's order.
    equilibrium
        The path's end equilibrium found (``None`` if there is none).
    settings
        Sample sizes and tolerances the report was computed with.
    """

    rows: tuple[ConditionRow, ...]
    equilibrium: EndEquilibrium | None
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True when every row passed."""
        return all(r.result is CheckResult.PASS for r in self.rows)

    @property
    def failed(self) -> tuple[ConditionRow, ...]:
        """The rows that failed."""
        return tuple(r for r in self.rows if r.result is CheckResult.FAIL)

    def __getitem__(self, condition: str) -> ConditionRow:
        for r in self.rows:
            if r.condition == condition:
                return r
        raise KeyError(f"no condition {condition!r}; the report has {[r.condition for r in self.rows]}")

    def to_json(self) -> list[dict[str, Any]]:
        """The rows as a list of ``{"condition", "result", "value", "detail"}`` objects."""
        return [r.to_dict() for r in self.rows]

    def dumps(self) -> str:
        """:meth:`to_json` as a JSON text."""
        return json.dumps(self.to_json(), indent=2)

    def table(self, *, width: int = 100) -> str:
        """A plain-text table: condition, result, value, detail (wrapped to ``width``)."""
        import textwrap

        c1 = max(len(r.condition) for r in self.rows) if self.rows else 9
        c1 = max(c1, len("condition"))
        c2 = len("not_checkable")
        c3 = 11
        indent = c1 + c2 + c3 + 6
        lines = [f"{'condition':<{c1}}  {'result':<{c2}}  {'value':>{c3}}  detail", "-" * width]
        for r in self.rows:
            value = "" if r.value is None else f"{r.value:.4g}"
            wrapped = textwrap.wrap(r.detail, max(20, width - indent)) or [""]
            lines.append(f"{r.condition:<{c1}}  {r.result.value:<{c2}}  {value:>{c3}}  {wrapped[0]}")
            lines.extend(" " * indent + w for w in wrapped[1:])
        verdict = "all conditions pass" if self.passed else (
            f"{len(self.failed)} fail, "
            f"{sum(r.result is CheckResult.NOT_CHECKABLE for r in self.rows)} not checkable"
        )
        lines.append("-" * width)
        lines.append(f"Theorem 1: {verdict}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()



def _json_number(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None
