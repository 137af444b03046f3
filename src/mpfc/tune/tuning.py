"""A tune file's search into a directory (:func:`tune`, what ``mpfc tune`` does) and the evaluation of given values.

:func:`tune` runs (or resumes) the search (:mod:`mpfc.tune.search`) and writes its results
(:mod:`mpfc.tune.results`): ``tune.db`` (the Optuna study, unless another storage is given),
``best.toml``, ``trials.csv``, ``best.csv``, ``tune.json``, ``front.png`` and
``parameters.png``. :func:`evaluate` runs given values on given scenarios with the same worker
(held-out scenarios: the tune file's ``[scenarios]`` drawn with another seed).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

from mpfc.errors import ConfigurationError
from mpfc.files.tune_file import TuneSpec
from mpfc.studies.executors import DEFAULT_RUNNER
from mpfc.studies.run import execute
from mpfc.tune import scoring
from mpfc.tune.results import write_results
from mpfc.tune.search import Search, SearchOptions, search

__all__ = ["TuneResult", "tune", "evaluate", "summary_text"]


@dataclass(frozen=True, eq=False)
class TuneResult:
    """A finished (or interrupted) search.

    Attributes
    ----------
    spec
        The tune file.
    study
        The Optuna study (every trial, its parameters, values and per-scenario metrics in
        ``user_attrs["scenarios"]``).
    search
        What this call did: builds, workers, wall and sampler time, trials and runs, whether it was interrupted.
    info
        What ``tune.json`` holds: the chosen trials with their scenarios, the start trial, counts.
    """

    spec: TuneSpec
    study: Any
    search: Search
    info: dict[str, Any]

    @property
    def best(self) -> dict[str, Any] | None:
        """The trial written as ``best.toml`` (its row, parameters, values and scenarios), or ``None``."""
        return self.info.get("best")

    @property
    def chosen(self) -> list[dict[str, Any]]:
        """The best trial (one objective) or the Pareto front (several), best first."""
        return list(self.info.get("chosen", []))


def tune(spec: TuneSpec, out: str | FilePath, options: SearchOptions | None = None, *,
         enqueue: Sequence[Mapping[str, Any]] = (), on_trial: Callable[[Any], None] | None = None,
         figures: bool = True) -> TuneResult:
    """Search ``spec``'s values into the directory ``out`` and write the results.

    Parameters
    ----------
    spec
        The tune file (:func:`mpfc.files.tune_file.load`).
    out
        Output directory (created).
    options
        Trials, executor, workers, scheduler, storage, resume, timeout, progress (:class:`SearchOptions`).
    enqueue
        Values (dotted key -> value) to try first.
    on_trial
        Called with each Optuna ``FrozenTrial`` as it is told.
    figures
        Write ``front.png`` and ``parameters.png``.
    """
    if not isinstance(spec, TuneSpec):
        raise ConfigurationError(f"spec: expected an mpfc.files.tune_file.TuneSpec, got {type(spec).__name__}")
    s = search(spec, out, options or SearchOptions(), enqueue=enqueue, on_trial=on_trial)
    n = max(s.trials_run, 1)
    meta = {"executor": s.executor, "workers": s.workers, "builds": s.builds, "structures": s.structures,
            "wall_s": s.wall_s, "sampler_s": s.sampler_s, "sampler_ms_per_trial": 1e3 * s.sampler_s / n,
            "trials_run": s.trials_run, "runs": s.runs, "interrupted": s.interrupted, **s.meta}
    info = write_results(spec, s.study, out, meta, figures=figures)
    return TuneResult(spec=spec, study=s.study, search=s, info=info)


def evaluate(spec: TuneSpec, params: Sequence[Mapping[str, Any]], cases: Sequence[Mapping[str, Any]] | None = None, *,
             executor: str = "serial", workers: int | None = None, scheduler: str | None = None,
             progress: bool = False) -> list[list[dict[str, Any]]]:
    """Run each set of values in ``params`` on ``cases`` (default: the tune file's scenarios) with the tuning's worker.

    Returns, per set of values, the scenarios' rows (the studies' run rows: status and every
    metric) in the cases' order. The objectives and constraints of a set follow from its rows
    (:func:`mpfc.tune.scoring.objective_values`, :func:`~mpfc.tune.scoring.constraint_values`).
    """
    base = list(spec.cases if cases is None else cases)
    todo = []
    for i, p in enumerate(params):
        unknown = sorted(set(p) - set(spec.parameters))
        if unknown:
            raise ConfigurationError(f"params[{i}]: {unknown[0]!r} is not a tuned key (expected some of "
                                     f"{', '.join(spec.parameters)})")
        for j, c in enumerate(base):
            todo.append({"id": i * len(base) + j, "overrides": {**c["overrides"], **p}, "seed": int(c["seed"]),
                         "spawn_key": list(c["spawn_key"])})
    task = {"problem": spec.problem, "base_dir": spec.base_dir, "controller": spec.controller,
            "values": list(spec.values)}
    runs = execute(task, todo, tuple(spec.parameters), executor=executor, workers=workers, scheduler=scheduler,
                   deadline=spec.deadline, trajectories=False, progress=progress, runner=DEFAULT_RUNNER, on_row=None,
                   label="evaluate")
    by_id = {r["id"]: r for r in runs.rows}
    return [[by_id[i * len(base) + j] for j in range(len(base))] for i in range(len(params))]


def summary_text(result: TuneResult) -> str:
    """A few lines: trials by state, feasible ones, builds, times, and the chosen trials against the start."""
    spec, info = result.spec, result.info
    s = result.search
    states = ", ".join(f"{v} {k}" for k, v in info["states"].items())
    lines = [f"tune {spec.name}: {info['trials']} trials ({states}), {info['feasible']} feasible, "
             f"{len(spec.cases)} scenarios each",
             f"  {s.runs} closed loops in {s.wall_s:.1f} s on {s.workers} {s.executor} worker(s); "
             f"{s.builds} controller builds for {s.structures} structure(s); sampler {info['sampler_ms_per_trial']:.1f} ms"
             " per trial"]
    names = [o.name for o in spec.objectives]

    def vals(rec: Mapping[str, Any]) -> str:
        return ", ".join(f"{n} = {rec.get(n, float('nan')):.4g}" for n in names)

    start = info.get("start")
    if start is not None and all(n in start for n in names):
        lines.append(f"  start (trial {start['trial']}): {vals(start)}"
                     + ("" if start.get("feasible") else " (infeasible)"))
    if not info.get("chosen"):
        lines.append("  no feasible trial: every one broke a constraint ("
                     + ", ".join(scoring.constraint_names(spec)) + ")")
    for rec in info.get("chosen", [])[:10]:
        params = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v!r}" for k, v in rec["params"].items())
        mark = " <- best.toml" if info.get("best") and rec["trial"] == info["best"]["trial"] else ""
        lines.append(f"  trial {rec['trial']}: {vals(rec)}; {params}{mark}")
    if len(info.get("chosen", [])) > 10:
        lines.append(f"  ... {len(info['chosen']) - 10} more on the front (best.csv)")
    return "\n".join(lines)
