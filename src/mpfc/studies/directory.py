"""A study into a directory: the journal as runs finish, then the table, the summary and the figures.

:func:`sweep` is what ``mpfc sweep STUDY.toml --out DIR`` does. The directory is the
study's state: a sweep stopped by Ctrl-C or a kill resumes from its journal
(:mod:`mpfc.studies.store`), and a directory holding another study's runs is refused.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path as FilePath
from typing import Any

from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.files.study_file import Study
from mpfc.studies.executors import DEFAULT_RUNNER
from mpfc.studies.report import timing
from mpfc.studies.run import Runs, execute
from mpfc.studies.store import JOURNAL, fingerprint, read_journal
from mpfc.studies.worker import versions

__all__ = ["sweep"]


def sweep(
    study: Study,
    out: str | FilePath,
    *,
    executor: str = "process",
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    only: int | None = None,
    trajectories: bool = False,
    progress: bool = False,
    figures: bool = True,
    runner: str = DEFAULT_RUNNER,
) -> Runs:
    """Run a study into the directory ``out``.

    Writes ``runs.jsonl`` (each run's row as it finishes: what Ctrl-C and ``resume`` keep),
    ``runs.parquet`` (one row per run), ``summary.json``, ``study.json`` (the study, its
    fingerprint, versions, executor and timing), and the figures ``summary.png`` and
    ``parameters.png``; with ``trajectories`` also ``trajectories/run-NNNNNN.npz`` (see
    :meth:`mpfc.SimulationResult.load`).

    Parameters
    ----------
    study
        The study (:func:`load`).
    out
        Output directory (created if missing). One that holds another study's runs is refused.
    executor, workers, scheduler
        Where the runs execute (see :func:`run_cases`).
    resume
        Run only the cases whose rows are not in ``out/runs.jsonl`` yet.
    only
        Run the case with this id alone, in this process, and write its trajectory
        (``only/run-NNNNNN.npz`` and ``.csv``); the study's tables are left as they are.
    trajectories, progress
        Keep every run's trajectory; show a progress bar.
    figures
        Draw the figures.
    runner
        ``"module:function"`` computing one run.

    Returns
    -------
    Runs
        All of the study's rows in ``out`` (those of earlier, resumed runs included).
    """
    outdir = FilePath(out)
    cases = study.cases()
    if only is not None:
        return _only(study, outdir, cases, only)
    fp = fingerprint(study, cases)
    outdir.mkdir(parents=True, exist_ok=True)
    done = _done_rows(outdir, cases, fp, resume=resume)
    finished = {r["id"] for r in done}
    todo = [c for c in cases if c["id"] not in finished]
    _write_info(outdir / "study.json", study, cases, fp)
    new = _run_journaled(study, outdir, todo, executor=executor, workers=workers, scheduler=scheduler,
                         trajectories=trajectories, progress=progress, runner=runner)
    rows = sorted(done + new.rows, key=lambda r: r["id"])
    runs = Runs(rows=rows, keys=study.keys, meta={**new.meta, "resumed": len(done), "study": study.name})
    import pyarrow.parquet as pq

    pq.write_table(runs.table(), outdir / "runs.parquet")
    summary = {**runs.summary(), "timing": timing(new)}
    (outdir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures and rows:
        _draw_figures(study, rows, outdir)
    return runs


def _done_rows(outdir: FilePath, cases: Sequence[Mapping[str, Any]], fp: str, *, resume: bool) -> list[dict[str, Any]]:
    """The rows already in ``outdir``'s journal, one per case id; a journal there without ``resume``, or another study's, is refused."""
    journal = outdir / JOURNAL
    if not journal.exists():
        return []
    info_file = outdir / "study.json"
    info = json.loads(info_file.read_text()) if info_file.exists() else {}
    if not resume:
        raise ConfigurationError(f"out: {str(outdir)!r} already holds a study's runs ({JOURNAL}); "
                                 "resume it (--resume) or choose another directory")
    if info.get("fingerprint") != fp:
        raise ConfigurationError(f"resume: {str(outdir)!r} holds the runs of another study (its cases differ); "
                                 "choose another directory")
    ids = {c["id"] for c in cases}
    done = [r for r in read_journal(journal) if r["id"] in ids]
    return list({r["id"]: r for r in done}.values())


def _write_info(file: FilePath, study: Study, cases: Sequence[Mapping[str, Any]], fp: str) -> None:
    """``study.json``: the study's labels, its cases' count and keys, the fingerprint and the versions."""
    file.write_text(json.dumps({"name": study.name, "description": study.description,
                                "problem_file": study.problem_file, "controller": study.controller,
                                "cases": len(cases), "keys": list(study.keys), "seed": study.seed,
                                "sampling": study.sampling, "samples": study.samples, "fingerprint": fp,
                                **versions()}, indent=2) + "\n")


def _run_journaled(study: Study, outdir: FilePath, todo: list[dict[str, Any]], *, executor: str, workers: int | None,
                   scheduler: str | None, trajectories: bool, progress: bool, runner: str) -> Runs:
    """Run ``todo``, appending each row to the journal as it finishes (and its trajectory, if kept, to ``trajectories/``)."""
    tdir = outdir / "trajectories"
    if trajectories:
        tdir.mkdir(exist_ok=True)
    with open(outdir / JOURNAL, "a", encoding="utf-8") as fh:

        def keep(row: dict[str, Any]) -> None:
            blob = row.pop("trajectory", None)
            if blob is not None:
                (tdir / f"run-{row['id']:06d}.npz").write_bytes(blob)
            fh.write(json.dumps(row) + "\n")
            fh.flush()

        return execute(study.spec(), todo, study.keys, executor=executor, workers=workers, scheduler=scheduler,
                       deadline=study.deadline, trajectories=trajectories, progress=progress, runner=runner,
                       on_row=keep, label=study.name)


def _draw_figures(study: Study, rows: Sequence[Mapping[str, Any]], outdir: FilePath) -> None:
    """``summary.png`` (the runs against the path) and, when keys vary, ``parameters.png``."""
    from mpfc.studies.figures import plot_parameters, plot_summary

    pf = config.from_dict(config.with_overrides(study.problem, study.fixed), base_dir=study.base_dir)
    prob = getattr(pf, study.controller)
    plot_summary(rows, prob.path, prob.projection_indices, title=study.name).savefig(outdir / "summary.png", dpi=110)
    if study.keys:
        plot_parameters(rows, study.keys).savefig(outdir / "parameters.png", dpi=110)


def _only(study: Study, outdir: FilePath, cases: Sequence[dict[str, Any]], only: int) -> Runs:
    """Run the case ``only`` alone, in this process, into ``outdir/only/`` (its row, trajectory and CSV)."""
    match = [c for c in cases if c["id"] == only]
    if not match:
        raise ConfigurationError(f"only: no case with id {only} (the study has ids 0..{len(cases) - 1})")
    runs = execute(study.spec(), [dict(match[0])], study.keys, executor="serial", workers=None, scheduler=None,
                   deadline=study.deadline, trajectories=True, progress=False, runner=DEFAULT_RUNNER, on_row=None)
    from mpfc.sim.result import SimulationResult

    odir = outdir / "only"
    odir.mkdir(parents=True, exist_ok=True)
    row = runs.rows[0]
    blob = row.pop("trajectory", None)
    if blob is not None:
        f = odir / f"run-{only:06d}.npz"
        f.write_bytes(blob)
        SimulationResult.load(f).to_csv(f.with_suffix(".csv"))
    (odir / f"run-{only:06d}.json").write_text(json.dumps(row, indent=2) + "\n")
    return runs
