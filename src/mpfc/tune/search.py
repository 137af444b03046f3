"""The search: Optuna's ask-and-tell loop over trials, each judged on the tune file's scenarios by the studies' executors.

Trials run in rounds. A round takes the next scenario of each trial in flight (as many trials
as the executor has workers) and runs them together on one executor (serial, the local
process pool or Dask, :mod:`mpfc.studies.executors`, kept up for the whole search); the
studies worker computes every closed loop (:func:`mpfc.studies.worker.run_case`). A trial's
scenarios are thus evaluated one after another in their fixed order, whichever worker runs
them, so that:

- with one objective, Optuna's median pruner judges the objective over the scenarios so far
  (reported after each), the same decision whatever finished first;
- with any number of objectives, a trial stops as soon as a constraint cannot hold any more
  (:func:`mpfc.tune.scoring.certainly_violated`); it is told complete, infeasible.

The study lives in an Optuna storage (an SQLite file in the output directory unless
``storage`` names another SQLAlchemy URL): every finished trial is written there at once, so
Ctrl-C or a crash loses only the trials in flight, which ``resume`` runs again first.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

from mpfc.errors import ConfigurationError
from mpfc.files.tune_file import Parameter, TuneSpec
from mpfc.studies.executors import make
from mpfc.tune import scoring

__all__ = ["SearchOptions", "Search", "search", "open_study", "distributions", "default_storage", "STUDY_FILE"]

#: The SQLite file of a tuning's study in its output directory (unless another storage is given).
STUDY_FILE = "tune.db"


@dataclass(frozen=True)
class SearchOptions:
    """Where and how long a search runs.

    Attributes
    ----------
    trials
        Finished trials (complete or pruned) the study should hold at the end; ``None``: the tune file's.
    executor, workers, scheduler
        The studies' executor (``"serial"``, ``"process"``, ``"dask"``), its workers and Dask scheduler.
    storage
        An SQLAlchemy URL of the Optuna storage; ``None``: ``sqlite:///DIR/tune.db``.
    resume
        Continue the study in the storage (its trials in flight when it stopped are run again first).
    timeout
        Seconds after which no new trial starts (those in flight finish).
    progress
        A progress bar on stderr.
    """

    trials: int | None = None
    executor: str = "process"
    workers: int | None = None
    scheduler: str | None = None
    storage: str | None = None
    resume: bool = False
    timeout: float | None = None
    progress: bool = False


@dataclass
class Search:
    """What a search did (beyond the trials, which are in the study).

    Attributes
    ----------
    study
        The Optuna study.
    builds
        Controllers built by the workers (cache misses and structural updates).
    workers
        The executor's workers.
    wall_s, sampler_s
        The search's wall time, and the time spent in Optuna's ``ask`` and ``tell`` (the sampler).
    trials_run, runs
        Trials finished and closed loops run by this call.
    interrupted
        Whether Ctrl-C stopped it.
    """

    study: Any
    builds: int = 0
    workers: int = 1
    wall_s: float = 0.0
    sampler_s: float = 0.0
    trials_run: int = 0
    runs: int = 0
    interrupted: bool = False
    executor: str = "serial"
    structures: int = 0
    meta: dict[str, Any] = field(default_factory=dict)


def default_storage(out: str | FilePath) -> str:
    """``sqlite:///DIR/tune.db``: the SQLite file of a tuning in its output directory."""
    return f"sqlite:///{(FilePath(out) / STUDY_FILE).resolve()}"


def distributions(spec: TuneSpec) -> dict[str, Any]:
    """Optuna's distribution of each tuned key."""
    import optuna.distributions as od

    def one(p: Parameter) -> Any:
        if p.kind == "choice":
            return od.CategoricalDistribution(list(p.choices))
        if p.kind == "int":
            return od.IntDistribution(int(p.low), int(p.high), log=p.log, step=int(p.step or 1))  # type: ignore[arg-type]
        return od.FloatDistribution(float(p.low), float(p.high), log=p.log, step=p.step)  # type: ignore[arg-type]

    return {k: one(p) for k, p in spec.parameters.items()}


def _sampler(spec: TuneSpec) -> Any:
    import optuna

    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=spec.seed)
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=spec.seed, population_size=max(4, min(50, spec.trials // 5)))
    # the constraints reach the samplers through each trial's set_constraint (Optuna >= 5)
    return optuna.samplers.TPESampler(seed=spec.seed, n_startup_trials=max(2, min(10, spec.trials // 5)))


def _pruner(spec: TuneSpec) -> Any:
    import optuna

    if len(spec.objectives) == 1 and spec.pruning.enabled and len(spec.cases) > 1:
        return optuna.pruners.MedianPruner(n_startup_trials=spec.pruning.startup_trials,
                                           n_warmup_steps=spec.pruning.warmup_steps)
    return optuna.pruners.NopPruner()


def fingerprint(spec: TuneSpec) -> dict[str, Any]:
    """What a study's trials depend on: a resumed study must have the same (checked)."""
    return {"parameters": {k: [p.kind, p.low, p.high, p.log, p.step, list(p.choices)] for k, p in spec.parameters.items()},
            "objectives": [[o.metric, o.over, o.direction, o.missing] for o in spec.objectives],
            "constraints": [[c.metric, c.over, c.max, c.min] for c in spec.constraints],
            "scenarios": [[c["overrides"], c["seed"], c["spawn_key"]] for c in spec.cases]}


def open_study(spec: TuneSpec, storage: str, *, resume: bool) -> Any:
    """The Optuna study of ``spec`` in ``storage``: new (refused if one with trials is there) or resumed."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    directions: list[Any] = [o.direction for o in spec.objectives]
    try:
        store = optuna.storages.RDBStorage(storage)
    except Exception as exc:  # noqa: BLE001 - SQLAlchemy's and the driver's errors: a bad --storage
        raise ConfigurationError(f"storage: expected an SQLAlchemy URL Optuna can open, got {storage!r} ({exc})") from exc
    if storage.startswith("sqlite"):
        _write_ahead(store)
    names = [s.study_name for s in optuna.get_all_study_summaries(store)]
    if spec.name in names and not resume:
        existing = optuna.load_study(study_name=spec.name, storage=store)
        if existing.trials:
            raise ConfigurationError(f"storage: a study {spec.name!r} with {len(existing.trials)} trials is already in "
                                     f"{storage} (continue it with --resume, or use another --out)")
        optuna.delete_study(study_name=spec.name, storage=store)
    study = optuna.create_study(storage=store, study_name=spec.name, directions=directions, sampler=_sampler(spec),
                                pruner=_pruner(spec), load_if_exists=resume)
    fp = fingerprint(spec)
    old = study.user_attrs.get("fingerprint")
    if old is not None and old != _jsonable(fp):
        raise ConfigurationError(f"storage: the study {spec.name!r} in {storage} was made from another tune file "
                                 "(parameters, objectives, constraints or scenarios differ); use another --out")
    if old is None:
        study.set_user_attr("fingerprint", _jsonable(fp))
    return study


def _write_ahead(store: Any) -> None:
    """SQLite in write-ahead-log mode, synced at checkpoints: each commit is not an fsync.

    Optuna commits every value it stores (a trial's parameters, attributes, each reported
    value); with SQLite's default (a synced rollback journal) a commit took ~25 ms here and the
    storage ~350 ms per trial, against ~35 ms so. A commit survives a crash of the process (the
    log is in the file system), which is what resuming needs; only a power cut may lose the last ones.
    """
    from sqlalchemy import event

    def pragmas(dbapi_connection: Any, record: Any) -> None:
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    event.listen(store.engine, "connect", pragmas)
    store.engine.dispose()  # the connections opened while the tables were made get the settings too


def _jsonable(x: Any) -> Any:
    import json

    return json.loads(json.dumps(x, default=repr))


@dataclass
class _Live:
    """A trial in flight: its Optuna trial, parameters and the records of its scenarios so far."""

    trial: Any
    params: dict[str, Any]
    records: list[dict[str, Any]] = field(default_factory=list)
    told: bool = False


def _requeued_attrs(trial: Any) -> dict[str, Any]:
    """The attributes of a trial queued again: where it comes from, and whether it is the start."""
    return {"requeued_from": trial.number, **({"start": True} if trial.user_attrs.get("start") else {})}


def _requeue(study: Any) -> int:
    """Trials left running by a crash: failed, and their parameters queued to run first again."""
    from optuna.trial import TrialState

    n = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.enqueue_trial(dict(t.params), user_attrs=_requeued_attrs(t))
        study.tell(t.number, state=TrialState.FAIL)
        n += 1
    return n


def _finished(study: Any) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def _kept(spec: TuneSpec, rec: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"status": rec.get("status", "error")}
    for m in scoring.kept_metrics(spec):
        v = rec.get(m, float("nan"))
        out[m] = bool(v) if isinstance(v, bool) else float(v)
    if rec.get("status") != "ok":
        out["message"] = str(rec.get("message", ""))[:300]
    return out


class _Loop:
    """One search call's state: the study, the executor, the trials in flight, the counters."""

    def __init__(self, spec: TuneSpec, study: Any, ex: Any, budget: int, timeout: float | None, bar: Any,
                 on_trial: Callable[[Any], None] | None) -> None:
        self.spec, self.study, self.ex, self.budget, self.bar, self.on_trial = spec, study, ex, budget, bar, on_trial
        self.dists = distributions(spec)
        self.task = {"problem": spec.problem, "base_dir": spec.base_dir, "controller": spec.controller,
                     "values": list(spec.values)}
        self.single = len(spec.objectives) == 1
        self.deadline = None if timeout is None else time.perf_counter() + timeout
        self.live: list[_Live] = []
        self.asked = 0
        self.out = Search(study=study, workers=ex.workers, executor=ex.name)

    def _tell(self, live: _Live, state: Any, stopped: str = "") -> None:
        from optuna.trial import TrialState

        spec, recs = self.spec, live.records
        t = live.trial
        t.set_user_attr("scenarios", [_kept(spec, r) for r in recs])
        t.set_user_attr("evaluated", len(recs))
        cons = scoring.constraint_values(spec, recs)
        if len(recs) < len(spec.cases) and not stopped:  # pruned: not judged on every scenario
            cons = [max(cons[0], 1.0)] + cons[1:]
        t.set_user_attr("constraints", cons)
        for name, value in zip(scoring.constraint_names(spec), cons, strict=True):
            t.set_constraint(name, value)
        if stopped:
            t.set_user_attr("stopped", stopped)
        t0 = time.perf_counter()
        values = scoring.objective_values(spec, recs) if state == TrialState.COMPLETE else None
        frozen = self.study.tell(t, values, state=state)
        live.told = True
        self.out.sampler_s += time.perf_counter() - t0
        self.out.trials_run += 1
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(self._best_text(), refresh=False)
        if self.on_trial is not None:
            self.on_trial(frozen)

    def _best_text(self) -> str:
        from mpfc.tune.selection import select

        best = select(self.spec, self.study.get_trials(deepcopy=False))
        if not best:
            return "no feasible trial yet"
        if self.single:
            return f"best {best[0].values[0]:.4g} (trial {best[0].number})"
        return f"{len(best)} on the front"

    def _fill(self) -> None:
        while len(self.live) < self.ex.workers and self.asked < self.budget and (
                self.deadline is None or time.perf_counter() < self.deadline):
            t0 = time.perf_counter()
            trial = self.study.ask(self.dists)
            self.out.sampler_s += time.perf_counter() - t0
            self.asked += 1
            self.live.append(_Live(trial, dict(trial.params)))

    def _judge(self, live: _Live) -> bool:
        """After a scenario: tell the trial if it is done, pruned or stopped; whether it left the round."""
        from optuna.trial import TrialState

        spec, recs = self.spec, live.records
        k = len(recs) - 1
        stop = scoring.certainly_violated(spec, recs)
        if stop is not None and len(recs) < len(spec.cases):
            self._tell(live, TrialState.COMPLETE, stopped=f"{stop} violated after {len(recs)} scenarios")
            return True
        if self.single and len(spec.cases) > 1 and len(recs) < len(spec.cases):
            live.trial.report(scoring.objective_values(spec, recs)[0], k)
            if live.trial.should_prune():
                self._tell(live, TrialState.PRUNED, stopped=f"pruned after {len(recs)} scenarios")
                return True
        if len(recs) == len(spec.cases):
            self._tell(live, TrialState.COMPLETE)
            return True
        return False

    def run(self) -> None:
        """Rounds until the budget (or the timeout) is spent and every trial in flight is told."""
        n = len(self.spec.cases)
        while True:
            self._fill()
            if not self.live:
                return
            cases = []
            for i, live in enumerate(self.live):
                c = self.spec.cases[len(live.records)]
                cases.append({"id": i, "overrides": {**c["overrides"], **live.params}, "seed": c["seed"],
                              "spawn_key": list(c["spawn_key"]), "trajectory": False})
            by_id: dict[int, dict[str, Any]] = {}
            for rec in self.ex.map(self.task, cases):
                by_id[int(rec["id"])] = rec
            self.out.runs += len(cases)
            for i, live in enumerate(self.live):
                rec = by_id[i]
                self.out.builds += int(bool(rec.get("built"))) + int(bool(rec.get("rebuilt")))
                live.records.append(rec)
            self.live = [lv for lv in self.live if not self._judge(lv)]
            assert all(len(lv.records) < n for lv in self.live)

    def interrupt(self) -> None:
        """Ctrl-C: the trials in flight are failed and queued to run first on resume."""
        from optuna.trial import TrialState

        for live in self.live:
            if live.told:
                continue
            self.study.enqueue_trial(live.params, user_attrs=_requeued_attrs(live.trial))
            self.study.tell(live.trial, state=TrialState.FAIL)
        self.live = []
        self.out.interrupted = True


def search(spec: TuneSpec, out: str | FilePath, options: SearchOptions | None = None, *,
           enqueue: Sequence[Mapping[str, Any]] = (), on_trial: Callable[[Any], None] | None = None) -> Search:
    """Run (or continue) the search of ``spec``; its study is in ``options.storage`` (default ``DIR/tune.db``).

    Parameters
    ----------
    spec
        The tune file (:func:`mpfc.files.tune_file.load`).
    out
        The output directory (created).
    options
        Executor, storage, trials, resume, timeout, progress (:class:`SearchOptions`).
    enqueue
        Parameters to try first (besides the problem's own values, which a new study tries
        first when the tune file's ``start`` is true).
    on_trial
        Called with each trial (an Optuna ``FrozenTrial``) as it is told.
    """
    options = options or SearchOptions()
    outdir = FilePath(out)
    outdir.mkdir(parents=True, exist_ok=True)
    storage = options.storage or default_storage(outdir)
    study = open_study(spec, storage, resume=options.resume)
    trials = spec.trials if options.trials is None else options.trials
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ConfigurationError(f"trials: expected an integer >= 1, got {trials!r}")
    requeued = _requeue(study) if options.resume else 0
    fresh = not study.trials
    if fresh and spec.start:
        start = spec.start_values()
        if all(p.contains(start[k]) for k, p in spec.parameters.items()):
            study.enqueue_trial(start, user_attrs={"start": True})
    for params in enqueue:
        study.enqueue_trial(dict(params))
    budget = max(trials - _finished(study), 0)
    bar = None
    if options.progress and budget:
        from tqdm import tqdm

        bar = tqdm(total=budget, unit="trial", desc=f"tune {spec.name}", dynamic_ncols=True)
    ex = make(options.executor, options.workers, scheduler=options.scheduler, deadline=spec.deadline)
    loop = _Loop(spec, study, ex, budget, options.timeout, bar, on_trial)
    t0 = time.perf_counter()
    try:
        if budget:
            ex.start(ex.workers)
        t0 = time.perf_counter()
        loop.run()
    except KeyboardInterrupt:
        loop.interrupt()
    finally:
        ex.close()
        if bar is not None:
            bar.close()
    res = loop.out
    res.wall_s = time.perf_counter() - t0
    keys = [k for k in spec.parameters if k not in spec.values]
    res.structures = len({tuple(repr(t.params.get(k)) for k in keys) for t in study.get_trials(deepcopy=False)}) if keys else 1
    res.meta = {"storage": storage, "requeued": requeued, "budget": budget}
    return res
