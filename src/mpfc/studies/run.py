"""Running cases: one closed loop per case of dotted keys, on an executor, collected into :class:`Runs`.

A case is plain data (``id``, ``overrides``, ``seed``, ``spawn_key``), so that it crosses
process and network boundaries as it is; its row is the worker's record completed with
the case's keys and the versions, whatever became of the run (see
:data:`~mpfc.studies.store.RUN_STATUSES`).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.studies.executors import DEFAULT_RUNNER, make
from mpfc.studies.report import summarize
from mpfc.studies.store import table
from mpfc.studies.worker import versions

__all__ = ["Runs", "run_cases"]


@dataclass(frozen=True, eq=False)
class Runs:
    """The records of a study's runs, one per case, in id order.

    Attributes
    ----------
    rows
        One dict per run: ``id``, ``status`` (one of :data:`RUN_STATUSES`), ``message``,
        ``seed``, ``spawn_key``, the varied keys' values, the P1-P3 metrics
        (``path_error_max``, ``time_to_end``, ...), ``n_<solver status>`` and ``n_fallback``
        counts, timings (``build_s``, ``loop_s``, ``run_s``, ``cpu_s``, ``wall_s``), ``worker``, the
        per-run lateral envelope (``envelope_lo``, ``envelope_hi``) and the versions.
    keys
        The varied dotted keys (parameter columns).
    meta
        The executor, its workers' start-up times, the wall time (``wall_s``: from the first
        submission to the last row; starting the executor, ``start_s``, and stopping it,
        ``stop_s``, are timed apart), whether it was interrupted.
    """

    rows: list[dict[str, Any]]
    keys: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.rows)

    def table(self) -> Any:
        """The rows as a ``pyarrow.Table`` (what ``runs.parquet`` holds)."""
        return table(self.rows, self.keys, self.meta)

    def summary(self) -> dict[str, Any]:
        """Success rate, quantiles of path error and time to end, worst cases (see :func:`summarize`)."""
        return summarize(self.rows)


def _row(rec: dict[str, Any], case: dict[str, Any], keys: Sequence[str], vers: Mapping[str, str]) -> dict[str, Any]:
    from mpfc.studies.worker import metrics

    key = case.get("spawn_key", [case["id"]])
    row: dict[str, Any] = {"id": int(case["id"]), "status": rec.get("status", "error"), "message": rec.get("message", ""),
                           "seed": int(case.get("seed", 0)),
                           "spawn_key": int(key[0]) if key else -1}  # -1: no spawn key, the seed's own stream
    over = case.get("overrides", {})
    for k in keys:
        row[k] = over.get(k)
    filled = metrics(None, None)
    for k, default in filled.items():
        row[k] = rec.get(k, default)
    for k in ("build_s", "loop_s", "run_s", "cpu_s", "wall_s"):
        row[k] = float(rec.get(k, float("nan")))
    row["worker"] = rec.get("worker", "")
    row.update(vers)
    return row


def _problem_spec(problem: str | FilePath | Mapping[str, Any], base_dir: str | FilePath | None) -> tuple[dict[str, Any], str]:
    if isinstance(problem, Mapping):
        return dict(problem), str(FilePath(base_dir or ".").resolve())
    if isinstance(problem, (str, FilePath)):
        f = FilePath(problem)
        return config.read(f), str(f.parent.resolve())
    raise ConfigurationError(f"problem: expected a problem file or its data (a dict of tables), got {type(problem).__name__}")


def _cases(cases: Iterable[Mapping[str, Any]], seed: int) -> list[dict[str, Any]]:
    out = []
    for i, c in enumerate(cases):
        if not isinstance(c, Mapping):
            raise ConfigurationError(f"cases[{i}]: expected a dict of dotted keys, got {type(c).__name__}")
        if "overrides" in c:  # a case as Study.cases() gives it
            case = {"id": int(c.get("id", i)), "overrides": dict(c["overrides"]), "seed": int(c.get("seed", seed)),
                    "spawn_key": list(c.get("spawn_key", [c.get("id", i)]))}
        else:
            case = {"id": i, "overrides": dict(c), "seed": seed, "spawn_key": [i]}
        out.append(case)
    ids = [c["id"] for c in out]
    if len(set(ids)) != len(ids):
        raise ConfigurationError("cases: the ids are not unique")
    return out


def run_cases(
    problem: str | FilePath | Mapping[str, Any],
    cases: Iterable[Mapping[str, Any]],
    *,
    executor: str = "process",
    workers: int | None = None,
    scheduler: str | None = None,
    deadline: float | None = None,
    controller: str = "path_following",
    seed: int = 0,
    trajectories: bool = False,
    progress: bool = False,
    base_dir: str | FilePath | None = None,
    runner: str = DEFAULT_RUNNER,
    on_row: Any = None,
) -> Runs:
    """Run one closed loop per case against a problem, on an executor, and collect the rows.

    Parameters
    ----------
    problem
        A problem file, or its data (the dict of TOML tables; then ``base_dir`` is where its
        ``file = ...`` entries are read from).
    cases
        One dict per run of dotted keys to replace (``{"simulation.x0": [-3, 0.2, 0],
        "plant.params.wheelbase": 2.6, "solver.backend": "rti"}``; ``{}`` is the problem as
        it is), or the cases of :meth:`Study.cases`. Run ``i`` draws its noise from
        ``SeedSequence(seed).spawn(n)[i]``.
    executor
        ``"process"`` (a local pool of child processes, the default), ``"serial"`` (this
        process) or ``"dask"``.
    workers
        Processes of the pool / workers of the LocalCluster (default: the CPU count).
    scheduler
        Dask scheduler address (default ``$DASK_SCHEDULER_ADDRESS``, else a LocalCluster).
    deadline
        Seconds a closed loop may take (the controller build apart); a run past it is killed
        with status ``"timeout"``.
    controller
        ``"path_following"`` or ``"tracking"``: which of the file's problems runs.
    seed
        The study's seed.
    trajectories
        Keep each run's :class:`~mpfc.SimulationResult` (as NPZ bytes in ``row["trajectory"]``).
    progress
        Show a progress bar (ETA, runs per minute) on stderr.
    runner
        ``"module:function"`` computing one run (default :func:`mpfc.studies.worker.run_case`).
    on_row
        Called with each row as it finishes (e.g. to journal it).

    Returns
    -------
    Runs
        The rows in id order. On Ctrl-C the finished rows are returned with
        ``meta["interrupted"] = True``.
    """
    if controller not in ("path_following", "tracking"):
        raise ConfigurationError(f"controller: expected 'path_following' or 'tracking', got {controller!r}")
    data, base = _problem_spec(problem, base_dir)
    spec = {"problem": data, "base_dir": base, "controller": controller}
    todo = _cases(cases, seed)
    keys = tuple(dict.fromkeys(k for c in todo for k in c["overrides"]))
    return execute(spec, todo, keys, executor=executor, workers=workers, scheduler=scheduler, deadline=deadline,
                   trajectories=trajectories, progress=progress, runner=runner, on_row=on_row)


def execute(spec: dict[str, Any], cases: list[dict[str, Any]], keys: tuple[str, ...], *, executor: str,
             workers: int | None, scheduler: str | None, deadline: float | None, trajectories: bool, progress: bool,
             runner: str, on_row: Any, label: str = "runs") -> Runs:
    """Run ``cases`` (as :func:`run_cases` makes them) on a new executor, which is stopped after; ``label`` names the progress bar."""
    vers = versions()
    by_id = {c["id"]: c for c in cases}
    for c in cases:
        c["trajectory"] = bool(trajectories)
    t_start = time.perf_counter()
    ex = make(executor, workers, scheduler=scheduler, deadline=deadline, runner=runner)
    rows: list[dict[str, Any]] = []
    bar = None
    interrupted = False
    t0 = t_end = time.perf_counter()
    try:
        ex.start(len(cases))  # worker processes up and mpfc imported: start-up, timed apart from the runs
        t0 = t_end = time.perf_counter()
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(cases), unit="run", desc=label, dynamic_ncols=True)
        for rec in ex.map(spec, cases):
            row = _row(rec, by_id[rec["id"]], keys, vers)
            if "trajectory" in rec:
                row["trajectory"] = rec["trajectory"]
            if on_row is not None:
                on_row(row)
            rows.append(row)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{60 * len(rows) / (time.perf_counter() - t0):.1f} runs/min", refresh=False)
            t_end = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
        t_end = time.perf_counter()
    finally:
        t_close = time.perf_counter()
        ex.close()  # stopping the executor (0.2-0.4 s for a LocalCluster of worker processes) is timed apart, like its start
        if bar is not None:
            bar.close()
        stop_s = time.perf_counter() - t_close
    rows.sort(key=lambda r: r["id"])
    meta = {"executor": ex.name, "workers": ex.workers, "wall_s": t_end - t0, "start_s": t0 - t_start, "stop_s": stop_s,
            "startup_s": list(ex.startup_s), "interrupted": interrupted, "cases": len(cases), "finished": len(rows),
            **vers}
    return Runs(rows=rows, keys=keys, meta=meta)
