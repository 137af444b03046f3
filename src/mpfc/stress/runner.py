"""The matrix of ``mpfc stress`` (see :mod:`mpfc.stress`): the rows' closed loops on a process pool, a
journal to resume from, the report and its table.

Each row module (:mod:`~mpfc.stress.r2_starts`, :mod:`~mpfc.stress.r3_plants`,
:mod:`~mpfc.stress.r4_faults`, :mod:`~mpfc.stress.nan_sites` (R5), :mod:`~mpfc.stress.malformed`
(R6), :mod:`~mpfc.stress.r7_budgets`) builds its jobs and its figures; :func:`run_stress` runs
them, in this process or on :mod:`mpfc.studies`' executors (:func:`study_run` is their runner).
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Iterable
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.stress import durations, malformed, nan_sites, r2_starts, r3_plants, r4_faults, r7_budgets, verdict
from mpfc.stress.config import StressConfig

__all__ = ["RUNNER", "run_stress", "stress_table", "study_run"]

#: The closed loops a row hands to the pool, by name (their names key the journal, ``runs.jsonl``).
LOOPS: dict[str, Callable[..., dict[str, Any]]] = {
    "_r2_run": r2_starts._r2_run, "_r3_run": r3_plants._r3_run, "_r4_run": r4_faults._r4_run,
    "_r7_run": r7_budgets._r7_run,
}

#: The rows whose closed loops run on the pool, by name.
_POOLED_ROWS: dict[str, Callable[[StressConfig, Any], dict[str, Any]]] = {
    "R2": r2_starts._row_r2, "R3": r3_plants._row_r3, "R4": r4_faults._row_r4, "R7": r7_budgets._row_r7,
}


def study_run(spec: dict[str, Any], case: dict[str, Any], notify: Any = None) -> dict[str, Any]:
    """The runner of :mod:`mpfc.studies.study`'s executors: one closed loop of a row (``case["fn"]``, a name in :data:`LOOPS`)."""
    if notify is not None:
        notify(0.0)  # the run's deadline starts now (the controllers are built inside the run)
    fn = LOOPS[case["fn"]]
    return {"id": case["id"], "status": "ok", "result": fn(*case["args"])}


RUNNER = "mpfc.stress.runner:study_run"


class _Journal:
    """``runs.jsonl`` in the output directory: every closed loop's result as it finishes, so that a
    run that is stopped (Ctrl-C, a killed job) keeps its loops and ``resume`` runs only the rest.

    A loop is keyed by its row function and arguments (start, plant seed, fault, cap, back-end):
    the same configuration resumes the same loops; another seed or size adds new ones."""

    NAME = "runs.jsonl"

    def __init__(self, out: str | FilePath | None, resume: bool) -> None:
        self.path = None if out is None else FilePath(out) / self.NAME
        self.done: dict[str, Any] = {}
        if self.path is None:
            return
        if self.path.exists() and self.path.stat().st_size > 0:
            if not resume:
                raise ConfigurationError(
                    f"out: expected a directory without an earlier stress run, got {str(self.path.parent)!r} holding "
                    f"{self.NAME}; resume it (--resume) or choose another directory")
            kept = []
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:  # the last line of a killed run may be cut short
                    continue
                self.done[rec["key"]] = rec["result"]
                kept.append(line + "\n")
            self.path.write_text("".join(kept))  # without the cut line, so that new lines start on their own
        self.path.parent.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(fn: Callable[..., Any], job: tuple[Any, ...]) -> str:
        return json.dumps([fn.__name__, *(a.tolist() if isinstance(a, np.ndarray) else a for a in job)], default=float)

    def add(self, key: str, result: Any) -> Any:
        self.done[key] = result
        if self.path is not None:
            with self.path.open("a") as f:
                f.write(json.dumps({"key": key, "result": result}, default=float) + "\n")
        return result


def run_stress(cfg: StressConfig, out: str | FilePath | None = None, *, progress: Callable[[str], None] | None = None,
               resume: bool = False, bar: bool | None = False) -> dict[str, Any]:
    """Run the rows of ``cfg`` and return (and, with ``out``, write ``reliability.json`` into) the report.

    With ``out``, every closed loop's result is also appended to ``out/runs.jsonl`` as it
    finishes; ``resume=True`` takes the loops already there from it and runs only the rest (an
    ``out`` holding an earlier run is refused without it).

    ``progress`` is given a line as each row starts and ends. ``bar``: a progress bar on stderr
    over each row's loops, with the time left and loops per minute (``True``); ``None``: a bar
    when stderr is a terminal; without one, ``progress`` is also given a line every 100 loops.
    """
    from mpfc._version import __version__

    say = progress or (lambda _m: None)
    report: dict[str, Any] = {
        "problem": cfg.problem, "backends": list(cfg.backends), "tier": "quick" if cfg.quick else "full",
        "runs_per_backend": cfg.n_runs, "workers": cfg.workers, "seed": cfg.seed, "mpfc": __version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores (shared), Python {platform.python_version()}",
        **cfg.meta, "rows": {}, "seconds": {},
    }
    from mpfc.studies.executors import make

    journal = _Journal(out, resume)  # before any process starts: a refused directory starts none
    inline = cfg.executor == "serial" or (cfg.executor == "process" and cfg.workers == 1)
    executor = None if inline else make(cfg.executor, cfg.workers, scheduler=cfg.scheduler, deadline=cfg.deadline,
                                        runner=RUNNER)
    report["executor"] = "in-process" if executor is None else f"{executor.name} ({executor.workers} workers)"

    report["resumed_runs"] = 0
    report["verdicts"] = verdict.judge(report)  # after each row, again
    if "R2" in cfg.rows:
        report["plane"] = r2_starts.path_in_plane(cfg.problem)  # the figure's R2 panels draw the starts over it

    def pool(fn: Callable[..., Any], jobs: Iterable[tuple[Any, ...]]) -> Iterable[Any]:
        jobs = list(jobs)
        keys = [journal.key(fn, j) for j in jobs]
        got: dict[int, Any] = {i: journal.done[k] for i, k in enumerate(keys) if k in journal.done}
        report["resumed_runs"] += len(got)
        todo = [i for i in range(len(jobs)) if i not in got]
        ticker = _Ticker(fn.__name__[1:3].upper(), len(todo), bar, say)
        try:
            if executor is None:
                for i in todo:
                    got[i] = journal.add(keys[i], fn(*jobs[i]))
                    ticker.tick()
                return [got[i] for i in range(len(jobs))]
            cases = [{"id": i, "fn": fn.__name__, "args": list(jobs[i])} for i in todo]
            for rec in executor.map({}, cases):
                i = rec["id"]
                if rec.get("status") == "ok":
                    got[i] = journal.add(keys[i], rec["result"])
                else:  # the run's process died or passed its deadline: a crash of that run, recorded
                    got[i] = journal.add(keys[i], {"crash": f"{rec.get('status')}: {rec.get('message', '')}"[:300],
                                                   **_identity(fn, jobs[i])})
                ticker.tick()
        finally:
            ticker.close()
        return [got[i] for i in range(len(jobs))]

    try:
        for row in cfg.rows:
            t0 = time.perf_counter()
            say(f"{row} ...")
            if row == "R5":
                report["rows"][row] = nan_sites.row_r5(cfg)
            elif row == "R6":
                report["rows"][row] = malformed.row_r6(cfg)
            else:
                report["rows"][row] = _POOLED_ROWS[row](cfg, pool)
            report["seconds"][row] = time.perf_counter() - t0
            report["verdicts"] = verdict.judge(report)
            say(f"{row} done in {report['seconds'][row]:.0f} s")
            _write(report, out)  # after every row: an interrupted run keeps the rows it finished
    finally:
        if executor is not None:
            executor.close()
    return report


class _Ticker:
    """Progress over one batch of a row's loops: a tqdm bar (the time left, loops per minute) or,
    without one, a line to ``say`` every 100 loops (see :func:`run_stress`'s ``bar``)."""

    def __init__(self, row: str, total: int, bar: bool | None, say: Callable[[str], None]) -> None:
        self.row, self.total, self.say, self.n = row, total, say, 0
        self.t0 = time.perf_counter()
        self.bar = None
        if bar is not False and total:
            from tqdm import tqdm

            made = tqdm(total=total, unit="loop", desc=row, dynamic_ncols=True, leave=False,
                        disable=None if bar is None else False)  # None: tqdm shows it on a terminal only
            self.bar = None if made.disable else made

    def tick(self) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
            # tqdm redraws at most every 0.1 s, so the last loop's frame could be skipped: the row's
            # final frame (n = total, with its rate) is drawn here, whatever the loops' speed
            self.bar.set_postfix_str(f"{60 * self.n / (time.perf_counter() - self.t0):.1f} loops/min",
                                     refresh=self.n >= self.total)
        elif self.n % 100 == 0:
            self.say(f"  {self.row} {self.n} of {self.total} loops")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _identity(fn: Callable[..., Any], job: tuple[Any, ...]) -> dict[str, Any]:
    """What a row needs of a crashed run to classify it (its start category, fault kind, ...)."""
    if fn is r2_starts._r2_run:
        return {"cat": job[2]}
    if fn is r4_faults._r4_run:
        return {"kind": job[2], "period": job[3], "burst": job[4]}
    return {}


def _write(report: dict[str, Any], out: str | FilePath | None) -> None:
    if out is None:
        return
    d = FilePath(out)
    d.mkdir(parents=True, exist_ok=True)
    (d / "reliability.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (d / "reliability.txt").write_text(stress_table(report) + "\n")
    from mpfc.stress.figure import drawable, plot_reliability

    if drawable(report):
        plot_reliability(report).savefig(d / "reliability.png", dpi=110)


def stress_table(report: dict[str, Any]) -> str:
    """The report as a person reads it: the title, the loops' durations, and one line per row and
    back-end with its key figure, target and verdict (:func:`mpfc.stress.verdict.verdict_table`;
    every figure is in ``reliability.json``)."""
    lines = [f"mpfc stress: {report['problem']} ({report['tier']} tier, {report['runs_per_backend']} runs per back-end)"]
    for row in ("R2", "R3"):
        per: dict[str, Any] = report["rows"].get(row, {})
        first: dict[str, Any] = next(iter(per.values()), {})
        if "duration" in first:
            lines.append(f"{row}: {durations.LoopDuration(**first['duration']).text()}")
    lines.append(verdict.verdict_table(report, report.get("verdicts")))
    return "\n".join(lines)
