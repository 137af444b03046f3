"""Which trials a search chose: the feasible ones, the best one or the Pareto front, and the one written as best.toml.

:func:`select` picks, among the feasible trials (complete, judged on every scenario, every
constraint met), the best one with one objective and the non-dominated ones with several;
:func:`choose` the one of them written as ``best.toml``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mpfc.files.tune_file import TuneSpec
from mpfc.tune import scoring

__all__ = ["is_feasible", "pareto", "select", "choose", "start_trial"]


def is_feasible(spec: TuneSpec, t: Any) -> bool:
    """Whether trial ``t`` is complete, was judged on every scenario and met every constraint."""
    from optuna.trial import TrialState

    return (t.state == TrialState.COMPLETE and t.user_attrs.get("evaluated") == len(spec.cases)
            and scoring.feasible(t.user_attrs.get("constraints", [])))


def _signed(spec: TuneSpec, values: Sequence[float]) -> np.ndarray:
    """The objectives as costs (maximized ones negated)."""
    return np.array([v if o.direction == "minimize" else -v for o, v in zip(spec.objectives, values, strict=True)])


def pareto(spec: TuneSpec, trials: Sequence[Any]) -> list[Any]:
    """The non-dominated trials among ``trials`` (ties: the earlier trial), by their objectives."""
    if not trials:
        return []
    c = np.array([_signed(spec, t.values) for t in trials], dtype=float)  # (n, objectives)
    no_worse = (c[:, None, :] <= c[None, :, :]).all(axis=2)  # [j, i]: j no worse than i in every objective
    better = (c[:, None, :] < c[None, :, :]).any(axis=2)
    earlier = np.arange(len(trials))[:, None] < np.arange(len(trials))[None, :]
    # i is dominated by j: j no worse everywhere and better somewhere (or equal and earlier)
    dominated = (no_worse & (better | earlier) & ~np.eye(len(trials), dtype=bool)).any(axis=0)
    return [t for t, d in zip(trials, np.asarray(dominated).tolist(), strict=True) if not d]


def select(spec: TuneSpec, trials: Sequence[Any]) -> list[Any]:
    """The chosen trials: the best feasible one (one objective) or the feasible Pareto front, best first."""
    ok = [t for t in trials if is_feasible(spec, t)]
    if not ok:
        return []
    if len(spec.objectives) == 1:
        sign = 1.0 if spec.objectives[0].direction == "minimize" else -1.0
        return sorted(ok, key=lambda t: (sign * t.values[0], t.number))[:1]
    front = pareto(spec, ok)
    return sorted(front, key=lambda t: (tuple(_signed(spec, t.values)), t.number))


def choose(spec: TuneSpec, front: Sequence[Any]) -> Any:
    """The trial written as ``best.toml``: the only one, or the front's point nearest the ideal point (scaled to [0, 1])."""
    if len(front) == 1:
        return front[0]
    c = np.array([_signed(spec, t.values) for t in front])
    lo, hi = c.min(axis=0), c.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    d = np.linalg.norm((c - lo) / span, axis=1)
    return front[int(np.argmin(d))]


def start_trial(trials: Sequence[Any]) -> Any | None:
    """The trial of the problem's own values (the tune file's ``start``): the finished one if it was run again."""
    starts = [t for t in trials if t.user_attrs.get("start")]
    done = [t for t in starts if t.values is not None]
    return (done or starts or [None])[0]
