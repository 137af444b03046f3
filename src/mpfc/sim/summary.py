"""A closed loop's summary as one typed record: the metrics every report and study table shows.

:class:`RunSummary` is the single source of the metric names: ``summary.json`` (its
:meth:`~RunSummary.to_dict`), the command line's summary table, a study's ``runs.parquet``
(one column per field marked a column, :meth:`~RunSummary.columns`) and the benchmark read
them from its fields. The solver-status counts are one column per :class:`~mpfc.SolverStatus`
value, taken from the enum itself (:func:`status_columns`), so that a status added to the enum
is a column without any other change.

:func:`verdict` says whether a closed loop reached its goal (the rule is in its docstring):
``passed`` is a column, so that a study counts its failed runs, and the one-line ``verdict``
is what ``mpfc run`` prints before it exits non-zero on a failed run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from mpfc.solvers.status import SolverStatus

if TYPE_CHECKING:
    from mpfc.sim.result import SimulationResult

__all__ = ["RunSummary", "VIOLATION_TOLERANCE", "Verdict", "status_columns", "verdict"]

#: Field metadata: ``column`` (a study table has a column of it) and ``timing`` (it measures the
#: machine, not the closed loop, so two executors may give it different values).
_TIMING = {"column": True, "timing": True}
_NOT_A_COLUMN = {"column": False}


def status_columns() -> tuple[str, ...]:
    """The status-count columns of a study table: ``n_<status>`` for every :class:`~mpfc.SolverStatus`, then ``n_fallback``."""
    return (*(f"n_{s.value}" for s in SolverStatus), "n_fallback")


VIOLATION_TOLERANCE = 1e-6
"""The violation (in the constraint's unit) that fails a run: an interior-point solver's plan may
sit ~1e-8 outside a bound, which the independent check reports but which is no failure."""


class Verdict(NamedTuple):
    """Whether a closed loop reached its goal, and why in one line (:func:`verdict`)."""

    passed: bool
    reason: str

    def __str__(self) -> str:
        return f"{'passed' if self.passed else 'FAILED'}: {self.reason}"


def verdict(result: SimulationResult) -> Verdict:
    """Whether ``result``'s closed loop reached its goal: the first of these rules that holds fails it.

    1. No step ran.
    2. Most steps failed: more than half of them applied the fallback input.
    3. It stalled (``result.stalled_at``, path following only).
    4. It was to stop at the path's end (``simulate(stop_at_end=True)``, a problem file's
       default) and did not reach it (``result.time_to_end`` is ``None``).
    5. mpfc's own check found a constraint violation (an input or state bound, c(x, u) <= 0)
       larger than :data:`VIOLATION_TOLERANCE`.
    6. The path-error metric cannot be computed (the loop ended before ``settle_time``, or the
       path error is not finite) and the loop did not reach the path's end.

    Otherwise the run passed; the reason then says when it reached the end, or how long it ran.
    """
    K = result.steps
    if K == 0:
        return Verdict(False, "no step ran")
    failed = int(result.fallback.sum())
    if 2 * failed > K:
        return Verdict(False, f"{failed} of {K} steps failed (the fallback input was applied)")
    if result.stalled_at is not None:
        return Verdict(False, f"stalled at t = {result.stalled_at:g} s (theta = {_theta_at(result, result.stalled_at)})")
    end = result.time_to_end
    if bool(result.meta.get("stop_at_end", False)) and end is None:
        theta_end = f" of {result.path_samples[-1, 0]:.6g}" if result.path_samples.size else ""
        return Verdict(False, f"did not reach the path's end in {K * result.dt:g} s (theta = {result.theta[-1]:.6g}"
                              f"{theta_end}, {result.end_error[-1]:.3g} from the end)")
    large = [v for v in result.violations if not v.magnitude <= VIOLATION_TOLERANCE]
    if large:
        worst = max(large, key=lambda v: v.magnitude)
        return Verdict(False, f"{len(large)} constraint violations found, the largest {worst.magnitude:.3g} "
                              f"({worst.name} at step {worst.step})")
    if not np.isfinite(result.path_error_max) and end is None:  # (a run that stopped at its end early passes)
        if K * result.dt < result.settle_time:
            return Verdict(False, f"no path error: the run ended at t = {K * result.dt:g} s, before settle_time = "
                                  f"{result.settle_time:g} s")
        return Verdict(False, "the path error is not finite")
    note = f", {failed} of {K} steps with the fallback input" if failed else ""
    if end is not None:
        return Verdict(True, f"reached the path's end at t = {end:g} s{note}")
    return Verdict(True, f"ran {K * result.dt:g} s, theta = {result.theta[-1]:.6g}{note}")


def _theta_at(result: SimulationResult, t: float) -> str:
    k = int(np.searchsorted(result.t, t - 1e-9))
    return f"{result.theta[min(k, result.steps - 1)]:.6g}"


@dataclass(frozen=True)
class RunSummary:
    """The metrics of one closed loop (P1-P3, timings, failures), made by :meth:`of`.

    Attributes
    ----------
    steps
        Sampling instants K.
    path_error_max, path_error_mean
        Largest and mean path error for t >= settle_time (P1).
    lateral_error_max
        Largest ``|lateral error|`` for t >= settle_time (NaN when it was not recorded).
    settle_time
        The time (s) from which the path-error metrics are taken.
    time_to_end
        First instant (s) at which the output was within the end tolerance of the path's end
        (``None``: never).
    input_violation_max, state_violation_max
        Largest violation of the input bounds by the applied inputs, and of the state bounds
        at the sampling instants (P3).
    theta_monotone
        Whether theta never decreased (P2).
    success
        Whether every solve converged and no fallback input was applied.
    passed, verdict
        Whether the run reached its goal, and the one line that says why (:func:`verdict`:
        ``"passed: ..."`` or ``"FAILED: ..."``); ``verdict`` is not a table column.
    safe_stop_steps
        Steps whose input was the failure policy's safe stop.
    violations, violation_max
        How many constraint violations mpfc's own check found (applied inputs, c(x, u) <= 0,
        plant states), and the largest (0.0 if none).
    slack_max
        Largest slack of any step and soft group (0.0 without soft constraints).
    stalled, stalled_at
        Whether the loop was found to make no progress, and when (s; ``None``: it was not).
    approach_steps
        Steps made by the approach mode's controller.
    solve_ms_median, solve_ms_p95, solve_ms_max
        The back-end's solve time per step (ms).
    feedback_ms_median, preparation_ms_median
        Median measurement-to-input time and preparation time per step (ms).
    loop_s
        Wall time of the whole closed loop (s).
    status_counts
        Steps per :class:`~mpfc.SolverStatus` value (every value, zeros included), plus
        ``fallback``: the steps whose input came from the fallback. In a table: one
        ``n_<status>`` column each (:func:`status_columns`).
    certificate
        The value-decrease certificate (:meth:`mpfc.SimulationResult.certificate`); not a
        table column.
    backend
        The back-end that ran the loop and why (``backend: riccati (auto: ...)``, see
        :meth:`mpfc.solvers.choice.BackendChoice.line`); not a table column.
    """

    steps: int
    path_error_max: float
    path_error_mean: float
    lateral_error_max: float
    settle_time: float
    time_to_end: float | None
    input_violation_max: float
    state_violation_max: float
    theta_monotone: bool
    success: bool
    passed: bool
    safe_stop_steps: int
    violations: int
    violation_max: float
    slack_max: float
    stalled: bool
    stalled_at: float | None
    approach_steps: int
    solve_ms_median: float = field(metadata=_TIMING)
    solve_ms_p95: float = field(metadata=_TIMING)
    solve_ms_max: float = field(metadata=_TIMING)
    feedback_ms_median: float = field(metadata=_TIMING)
    preparation_ms_median: float = field(metadata=_TIMING)
    loop_s: float = field(metadata=_TIMING)
    verdict: str = field(default="", metadata=_NOT_A_COLUMN)
    status_counts: Mapping[str, int] = field(default_factory=dict, metadata=_NOT_A_COLUMN)
    certificate: Mapping[str, Any] = field(default_factory=dict, metadata=_NOT_A_COLUMN)
    backend: str = field(default="", metadata=_NOT_A_COLUMN)

    @classmethod
    def of(cls, result: SimulationResult) -> RunSummary:
        """The summary of a closed loop's result."""
        st = np.asarray(result.solve_time, dtype=float) * 1e3

        def ms(values: np.ndarray, how: Any) -> float:
            return float(how(values)) if values.size else float("nan")

        counts = {s.value: 0 for s in SolverStatus}
        for s in result.status:
            counts[s] = counts.get(s, 0) + 1  # a status saved by another version is kept, not dropped
        counts["fallback"] = int(result.fallback.sum())
        judged = verdict(result)
        return cls(
            steps=result.steps,
            path_error_max=result.path_error_max,
            path_error_mean=result.path_error_mean,
            lateral_error_max=result.lateral_error_max,
            settle_time=result.settle_time,
            time_to_end=result.time_to_end,
            input_violation_max=result.input_violation_max,
            state_violation_max=result.state_violation_max,
            theta_monotone=result.theta_monotone,
            success=result.success,
            passed=judged.passed,
            safe_stop_steps=int(sum(a == "safe_stop" for a in result.action)),
            violations=len(result.violations),
            violation_max=result.violation_max,
            slack_max=result.slack_max,
            stalled=result.stalled_at is not None,
            stalled_at=result.stalled_at,
            approach_steps=int(np.asarray(result.approach, dtype=bool).sum()),
            solve_ms_median=ms(st, np.median),
            solve_ms_p95=ms(st, lambda a: np.percentile(a, 95)),
            solve_ms_max=ms(st, np.max),
            feedback_ms_median=ms(np.asarray(result.feedback_time, dtype=float) * 1e3, np.median),
            preparation_ms_median=ms(np.asarray(result.preparation_time, dtype=float) * 1e3, np.median),
            loop_s=float(result.loop_time),
            verdict=str(judged),
            status_counts=counts,
            certificate=result.certificate(),
            backend=str(result.meta.get("backend_choice") or result.meta.get("backend", "")),
        )

    # -- the record's shape ---------------------------------------------------------------------
    @classmethod
    def columns(cls) -> tuple[tuple[str, type], ...]:
        """The table columns of the metrics, ``(name, type)`` with type ``int``, ``float`` or ``bool``
        (a field that may be ``None`` is a ``float`` column holding NaN), then the status counts (``int``)."""
        kinds = {"int": int, "bool": bool}
        cols = [(f.name, kinds.get(str(f.type), float)) for f in dataclasses.fields(cls) if f.metadata.get("column", True)]
        return (*cols, *((name, int) for name in status_columns()))

    @classmethod
    def metric_names(cls) -> tuple[str, ...]:
        """The names of the metric columns (the fields that are table columns, without the status counts)."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("column", True))

    @classmethod
    def timing_names(cls) -> tuple[str, ...]:
        """The metric columns that measure the machine (solve and loop times), not the closed loop."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("timing", False))

    @classmethod
    def empty_row(cls) -> dict[str, Any]:
        """The table row of a run that produced no result: NaN metrics, zero counts, ``False`` flags."""
        blank = {int: 0, bool: False, float: float("nan")}
        return {name: blank[kind] for name, kind in cls.columns()}

    def row(self) -> dict[str, Any]:
        """The record as one table row (:meth:`columns`): ``None`` becomes NaN, the status counts
        ``n_<status>`` columns (a status outside :class:`~mpfc.SolverStatus`, from another
        version's file, keeps a column of its own)."""
        out: dict[str, Any] = {}
        for name, kind in self.columns()[: len(self.metric_names())]:
            value = getattr(self, name)
            out[name] = float("nan") if value is None else kind(value)
        out.update({name: 0 for name in status_columns()})
        out.update({f"n_{k}": int(v) for k, v in self.status_counts.items()})
        return out

    def to_dict(self) -> dict[str, Any]:
        """The record as JSON-ready data (``summary.json``): every field by name, NaN kept as NaN."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["status_counts"] = dict(self.status_counts)
        out["certificate"] = dict(self.certificate)
        return out

