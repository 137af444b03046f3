"""A trial's numbers from its scenarios' records: the objectives, the constraints, and an early verdict.

Every function takes the records of the scenarios evaluated so far, in the scenarios' fixed
order (a record is the studies worker's, :func:`mpfc.studies.worker.run_case`), so that a
partial evaluation (pruning, a stop on a violated constraint) and the whole one are computed
alike. Constraint values follow Optuna's rule: a trial is feasible when every value is <= 0.
The first constraint is always the count of scenarios that did not run (status other than
``"ok"``); the tune file's follow in order.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from mpfc.files.tune_file import Constraint, Objective, TuneSpec, metric_names

__all__ = ["RUNS_CONSTRAINT", "aggregate", "values_of", "objective_values", "constraint_values", "constraint_names",
           "certainly_violated", "feasible", "kept_metrics"]

#: The name of the constraint every tuning has: scenarios whose run failed (must be 0).
RUNS_CONSTRAINT = "runs failed = 0"
#: The metrics every trial keeps per scenario, besides those its objectives and constraints name.
_ALWAYS = ("path_error_max", "time_to_end", "passed", "stalled", "violation_max", "solve_ms_p95")


def aggregate(values: Sequence[float] | np.ndarray, over: str) -> float:
    """``over`` (``mean``, ``median``, ``max``, ``min``, ``sum`` or ``pNN``) of ``values``, NaN ignored (NaN if none)."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return float("nan")
    if over.startswith("p"):
        return float(np.percentile(v, float(over[1:])))
    fns: dict[str, Callable[..., Any]] = {"mean": np.mean, "median": np.median, "max": np.max, "min": np.min,
                                          "sum": np.sum}
    return float(fns[over](v))


def values_of(records: Sequence[Mapping[str, Any]], metric: str, missing: float | None = None) -> np.ndarray:
    """The scenarios' values of ``metric`` (a flag as 0 or 1), NaN replaced by ``missing`` where given."""
    v = np.array([float(r.get(metric, float("nan"))) for r in records], dtype=float)
    if missing is not None:
        v = np.where(np.isnan(v), missing, v)
    return v


def _missing(obj: Objective, spec: TuneSpec) -> float | None:
    """An objective's value for a scenario without one: its ``missing``; for ``time_to_end`` the scenario's duration."""
    if obj.missing is not None:
        return obj.missing
    if obj.metric == "time_to_end":
        duration = spec.problem.get("simulation", {}).get("duration")
        return float(duration) if isinstance(duration, (int, float)) else None
    return None


def objective_values(spec: TuneSpec, records: Sequence[Mapping[str, Any]]) -> list[float]:
    """Each objective of ``spec`` over ``records`` (``inf`` for an objective no scenario gave a value of, so that it
    is the worst possible)."""
    out = []
    for obj in spec.objectives:
        x = aggregate(values_of(records, obj.metric, _missing(obj, spec)), obj.over)
        if np.isnan(x):
            x = float("inf") if obj.direction == "minimize" else float("-inf")
        out.append(x)
    return out


def _constraint(c: Constraint, records: Sequence[Mapping[str, Any]]) -> float:
    x = aggregate(values_of(records, c.metric), c.over)
    if np.isnan(x):
        return float("inf")
    return x - c.max if c.max is not None else float(c.min) - x  # type: ignore[arg-type]


def constraint_names(spec: TuneSpec) -> list[str]:
    """The names of :func:`constraint_values`' entries."""
    return [RUNS_CONSTRAINT] + [c.name for c in spec.constraints]


def constraint_values(spec: TuneSpec, records: Sequence[Mapping[str, Any]]) -> list[float]:
    """The failed runs, then each constraint's excess (<= 0: met), over ``records``."""
    failed = float(sum(r.get("status") != "ok" for r in records))
    return [failed] + [_constraint(c, records) for c in spec.constraints]


def certainly_violated(spec: TuneSpec, records: Sequence[Mapping[str, Any]]) -> str | None:
    """The first constraint that the remaining scenarios cannot make hold any more, or ``None``.

    A failed run, a ``max`` over the scenarios above its bound (or a ``min`` below), a ``sum``
    of a metric that cannot be negative above its bound, and a flag's ``mean`` that cannot
    reach its bound even if every remaining scenario had the flag, are certain.
    """
    n, done = len(spec.cases), len(records)
    if any(r.get("status") != "ok" for r in records):
        return RUNS_CONSTRAINT
    kinds = metric_names()
    for c in spec.constraints:
        v = values_of(records, c.metric)
        v = v[~np.isnan(v)]
        if v.size == 0:
            continue
        flag = kinds.get(c.metric) is bool
        if c.over == "max" and c.max is not None and v.max() > c.max:
            return c.name
        if c.over == "min" and c.min is not None and v.min() < c.min:
            return c.name
        if c.over == "sum" and c.max is not None and v.min() >= 0 and v.sum() > c.max:
            return c.name
        if flag and c.over == "mean":
            best_mean_high = (v.sum() + (n - done)) / n
            best_mean_low = v.sum() / n
            if (c.min is not None and best_mean_high < c.min) or (c.max is not None and best_mean_low > c.max):
                return c.name
    return None


def feasible(constraints: Sequence[float]) -> bool:
    """Whether every constraint value is <= 0 (Optuna's rule)."""
    return bool(constraints) and all(float(c) <= 0.0 for c in constraints)


def kept_metrics(spec: TuneSpec) -> tuple[str, ...]:
    """The metrics a trial keeps per scenario: those of its objectives and constraints and a few of every run."""
    names = [o.metric for o in spec.objectives] + [c.metric for c in spec.constraints] + list(_ALWAYS)
    return tuple(dict.fromkeys(names))
