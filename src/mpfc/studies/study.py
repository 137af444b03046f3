"""Studies: Monte Carlo runs and parameter sweeps of whole closed loops, serial, local or on Dask.

A study file (TOML) names a problem file and what varies between runs; every run is one
whole closed loop of that problem with some values replaced by dotted keys
(:func:`mpfc.files.problem_file.with_overrides`)::

    name? description?
    problem     = "../car_parking.toml"      the problem file (relative to the study file)
    controller? = "path_following" | "tracking"
    samples?    = 200                         draws of the distributions (required with any)
    seed?       = 0                           SeedSequence(seed): the draws and each run's stream
    sampling?   = "random" | "lhs" | "sobol"  how the distributions are drawn (scipy.stats.qmc)
    deadline?   = 120                         seconds per closed loop (the controller build apart)
    [fixed]?    "dotted.key" = value, ...     replaced in every run
    [vary]      "dotted.key" = [v1, v2, ...]  a grid: every value, crossed with the other grids
                "dotted.key" = { distribution = "uniform", low, high }
                             | { distribution = "normal", mean, std }
                             | { distribution = "lognormal", mu, sigma }   (log of the value ~ N(mu, sigma))

Dotted keys reach every value of the problem file: ``plant.params.wheelbase`` (plant
mismatch: the simulated car's wheelbase, not the controller's), ``simulation.x0[1]``,
``path_following.Q[0]``, ``plant.noise``, ``solver.backend``, ... (in TOML a key holding
dots or brackets is quoted, or written as nested tables). The cases are the grid's points
crossed with ``samples`` draws; case ``i`` draws its noise from
``SeedSequence(seed).spawn(n)[i]``, so serial, process and Dask runs are bitwise identical.

:func:`load` reads a study file into a :class:`Study`; :func:`run_cases` runs a list of
cases (dicts of dotted keys) against a problem on an executor and returns the :class:`Runs`;
:func:`sweep` runs a study into a directory (``runs.parquet``, ``summary.json``, figures;
``mpfc sweep STUDY.toml --out DIR`` on the command line).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.files.tables import _Table, _type_name
from mpfc.sim.summary import RunSummary
from mpfc.studies.executors import DEFAULT_RUNNER, make
from mpfc.studies.worker import versions

__all__ = ["Study", "Distribution", "Runs", "load", "loads", "from_dict", "run_cases", "sweep", "summarize", "summary_text",
           "RUN_STATUSES", "TIMING_COLUMNS"]

#: A run's status: its closed loop ran (``ok``; solver failures inside are counted in ``n_*``), it
#: stopped with a :class:`~mpfc.SolverError` (partial metrics), raised, passed its deadline, or its
#: worker process died.
RUN_STATUSES = ("ok", "solver error", "error", "timeout", "crashed worker")
#: Columns that measure time or place, not the closed loop: they differ between executors.
TIMING_COLUMNS = ("build_s", "run_s", "cpu_s", "wall_s", "worker", *RunSummary.timing_names())
_DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("mu", "sigma")}


# -- the description ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Distribution:
    """A random value: ``kind`` is ``"uniform"`` (a, b = low, high), ``"normal"`` (mean, std) or ``"lognormal"`` (mu, sigma)."""

    kind: str
    a: float
    b: float

    def ppf(self, q: np.ndarray) -> np.ndarray:
        """The values at the quantiles ``q`` in (0, 1)."""
        from scipy import stats

        if self.kind == "uniform":
            return self.a + (self.b - self.a) * q
        z = stats.norm.ppf(q)
        return self.a + self.b * z if self.kind == "normal" else np.exp(self.a + self.b * z)


@dataclass(frozen=True, eq=False)
class Study:
    """A parsed study: the problem's data and the cases.

    Attributes
    ----------
    name, description
        Labels.
    problem
        The problem file's data (its TOML tables); ``base_dir`` is where its ``file = ...``
        entries are read from and ``problem_file`` the file itself.
    controller
        ``"path_following"`` or ``"tracking"``.
    fixed
        Dotted keys replaced in every run.
    grid
        Dotted key -> the list of its values (crossed with each other).
    distributions
        Dotted key -> :class:`Distribution`.
    samples, seed, sampling
        Draws of the distributions, the seed, and ``"random"``, ``"lhs"`` or ``"sobol"``.
    deadline
        Seconds a closed loop may take, or ``None``.
    """

    name: str
    description: str
    problem: dict[str, Any]
    base_dir: str
    problem_file: str
    controller: str = "path_following"
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    distributions: dict[str, Distribution] = field(default_factory=dict)
    samples: int = 1
    seed: int = 0
    sampling: str = "random"
    deadline: float | None = None

    @property
    def keys(self) -> tuple[str, ...]:
        """The varied dotted keys: grid keys first, then the distributions."""
        return tuple(self.grid) + tuple(self.distributions)

    def cases(self) -> list[dict[str, Any]]:
        """Every case: ``{"id", "overrides", "seed", "spawn_key"}`` (plain data), in id order."""
        draws = self._draws()
        points = list(itertools.product(*self.grid.values())) if self.grid else [()]
        out = []
        for g, point in enumerate(points):
            for s in range(self.samples):
                i = g * self.samples + s
                over = dict(self.fixed)
                over.update(zip(self.grid, point, strict=True))
                over.update({k: float(draws[s, j]) for j, k in enumerate(self.distributions)})
                out.append({"id": i, "overrides": over, "seed": self.seed, "spawn_key": [i]})
        return out

    def _draws(self) -> np.ndarray:
        d = len(self.distributions)
        if d == 0:
            return np.zeros((self.samples, 0))
        rng = np.random.default_rng(np.random.SeedSequence(self.seed))  # the runs' streams are its spawned children
        if self.sampling == "random":
            q = rng.random((self.samples, d))
        else:
            from scipy.stats import qmc

            engine = qmc.LatinHypercube(d, seed=rng) if self.sampling == "lhs" else qmc.Sobol(d, scramble=True, seed=rng)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*balance properties of Sobol.*")
                q = engine.random(self.samples)
        q = np.clip(q, 1e-12, 1 - 1e-12)  # Sobol's scrambled points may touch 0; ppf(0) = -inf
        return np.column_stack([dist.ppf(q[:, j]) for j, dist in enumerate(self.distributions.values())])

    def spec(self) -> dict[str, Any]:
        """What every run shares (plain data): the problem's data, its directory, the controller."""
        return {"problem": self.problem, "base_dir": self.base_dir, "controller": self.controller}


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``[vary]`` written as nested tables (``plant.params.wheelbase = [...]`` unquoted) as dotted keys."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and "distribution" not in v:
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _distribution(key: str, value: dict[str, Any]) -> Distribution:
    t = _Table(value, key, ("distribution", "low", "high", "mean", "std", "mu", "sigma"), {})
    kind = t.string("distribution", choices=tuple(_DISTRIBUTIONS))
    names = _DISTRIBUTIONS[kind]
    t.allow(("distribution",) + names)
    a, b = t.number(names[0]), t.number(names[1])
    if not (np.isfinite(a) and np.isfinite(b)):
        raise ConfigurationError(f"{key}: expected finite {names[0]} and {names[1]}, got {a} and {b}")
    if kind == "uniform" and not a < b:
        raise ConfigurationError(f"{key}.high: expected a number above low = {a}, got {b}")
    if kind != "uniform" and not b > 0:
        raise ConfigurationError(f"{key}.{names[1]}: expected a positive number, got {b}")
    return Distribution(kind, a, b)


def from_dict(data: Mapping[str, Any], *, base_dir: str | FilePath = ".", source: FilePath | None = None) -> Study:
    """Build and check a :class:`Study` from a study file's parsed TOML ``data``.

    Every varied key is applied to the problem file and the problem built with it, so a
    wrong key or value is reported here, naming it (``vary."plant.nosie": unknown key ...``).
    """
    top = _Table(dict(data), "", ("name", "description", "problem", "controller", "samples", "seed", "sampling", "deadline",
                                  "fixed", "vary"), {})
    base = FilePath(base_dir)
    pfile = top.string("problem")
    ppath = FilePath(pfile) if FilePath(pfile).is_absolute() else base / pfile
    problem = config.read(ppath, what="problem")
    controller = top.string("controller", "path_following", choices=("path_following", "tracking"))
    fixed = top.raw("fixed", {})
    if not isinstance(fixed, dict):
        raise ConfigurationError(f"fixed: expected a table of dotted keys, got {_type_name(fixed)} {fixed!r}")
    fixed = _flatten(fixed)
    vary = top.raw("vary", hint="a table of dotted keys into the problem file, each a list of values or a distribution")
    if not isinstance(vary, dict) or not vary:
        raise ConfigurationError(f"vary: expected a non-empty table of dotted keys, got {vary!r}")
    grid: dict[str, list[Any]] = {}
    dists: dict[str, Distribution] = {}
    for key, v in _flatten(vary).items():
        where = f'vary."{key}"'
        if key in fixed:
            raise ConfigurationError(f"{where}: also in [fixed] (a key is either fixed or varied)")
        if isinstance(v, list):
            if not v:
                raise ConfigurationError(f"{where}: expected a non-empty list of values")
            grid[key] = v
        elif isinstance(v, dict):
            dists[key] = _distribution(where, v)
        else:
            raise ConfigurationError(f"{where}: expected a list of values (a grid) or a table "
                                     f"{{distribution = ...}}, got {_type_name(v)} {v!r}")
    samples = top.integer("samples") if dists else top.integer("samples", 1)
    sampling = top.string("sampling", "random", choices=("random", "lhs", "sobol"))
    deadline = top.number("deadline", None, positive=True)
    study = Study(
        name=top.string("name", source.stem if source is not None else "study"), description=top.string("description", ""),
        problem=problem, base_dir=str(ppath.parent.resolve()), problem_file=str(ppath.resolve()), controller=controller,
        fixed=fixed, grid=grid, distributions=dists, samples=samples, seed=top.integer("seed", 0, minimum=0),
        sampling=sampling, deadline=deadline,
    )
    _check(study)
    return study


def _check(study: Study) -> None:
    """Build the problem with the fixed keys, then with each varied key alone; name the key that fails."""
    base = study.problem
    try:
        pf = config.from_dict(config.with_overrides(base, study.fixed), base_dir=study.base_dir)
    except ConfigurationError as exc:
        raise ConfigurationError(f"fixed: {exc}" if study.fixed else f"problem: {exc}") from exc
    first = study.cases()[0]["overrides"]
    trials: list[tuple[str, dict[str, Any]]] = [(k, {**study.fixed, k: first[k]}) for k in study.distributions]
    trials += [(k, {**study.fixed, k: v}) for k, vs in study.grid.items() for v in _distinct(vs)]
    for key, over in trials:
        try:
            data = config.with_overrides(base, over)
            if key.split(".")[0].split("[")[0] in config._RUN_TABLES:
                config.with_run_tables(pf, data)  # cheap: only the varied table is read again
            else:
                config.from_dict(data, base_dir=study.base_dir)
        except ConfigurationError as exc:
            raise ConfigurationError(f'vary."{key}": {exc}') from exc


def _distinct(values: Sequence[Any]) -> list[Any]:
    seen: list[Any] = []
    for v in values:
        if v not in seen:
            seen.append(v)
    return seen


def loads(text: str, *, base_dir: str | FilePath = ".", source: FilePath | None = None) -> Study:
    """Parse a study file's TOML ``text`` (see the module docstring)."""
    from mpfc.files.problem_file import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{source or 'the study text'}: not valid TOML ({exc})") from exc
    return from_dict(data, base_dir=base_dir, source=source)


def load(file: str | FilePath) -> Study:
    """Read a study file; its ``problem`` is relative to its directory."""
    f = FilePath(file)
    return from_dict(config.read(f, what="study file"), base_dir=f.parent, source=f)


# -- running ----------------------------------------------------------------------------------------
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
        return _table(self.rows, self.keys, self.meta)

    def summary(self) -> dict[str, Any]:
        """Success rate, quantiles of path error and time to end, worst cases (see :func:`summarize`)."""
        return summarize(self.rows)


def _row(rec: dict[str, Any], case: dict[str, Any], keys: Sequence[str], vers: Mapping[str, str]) -> dict[str, Any]:
    from mpfc.studies.worker import metrics

    row: dict[str, Any] = {"id": int(case["id"]), "status": rec.get("status", "error"), "message": rec.get("message", ""),
                           "seed": int(case.get("seed", 0)), "spawn_key": int(case.get("spawn_key", [case["id"]])[0])}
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


def _columns() -> list[tuple[str, Any]]:
    import pyarrow as pa

    cols: list[tuple[str, Any]] = [("id", pa.int64()), ("status", pa.string()), ("message", pa.string()),
                                   ("seed", pa.int64()), ("spawn_key", pa.int64())]
    kinds = {int: pa.int64(), bool: pa.bool_(), float: pa.float64()}
    cols += [(name, kinds[kind]) for name, kind in RunSummary.columns()]  # the metrics and every status's count
    cols += [(k, pa.float64()) for k in ("build_s", "run_s", "cpu_s", "wall_s")]
    cols += [("worker", pa.string()), ("envelope_lo", pa.list_(pa.float64())), ("envelope_hi", pa.list_(pa.float64()))]
    return cols


def _table(rows: Sequence[Mapping[str, Any]], keys: Sequence[str], meta: Mapping[str, Any]) -> Any:
    import pyarrow as pa

    arrays, names = [], []
    for name, typ in _columns()[:5]:
        arrays.append(pa.array([r[name] for r in rows], type=typ))
        names.append(name)
    for k in keys:  # the parameters: types as the values come (numbers, vectors, strings)
        arrays.append(pa.array([r.get(k) for r in rows]))
        names.append(k)
    for name, typ in _columns()[5:]:  # .get: a resumed journal's rows may predate a column
        arrays.append(pa.array([r.get(name) for r in rows], type=typ))
        names.append(name)
    for v in versions():
        arrays.append(pa.array([r.get(v, "") for r in rows], type=pa.string()))
        names.append(v)
    table = pa.Table.from_arrays(arrays, names=names)
    return table.replace_schema_metadata({"mpfc.studies.study": json.dumps(dict(meta), default=str)})


def summarize(rows: Sequence[Mapping[str, Any]], *, worst: int = 5) -> dict[str, Any]:
    """The summary of a study's rows.

    Returns a dict: ``runs``, ``by_status`` (counts per run status), ``success_rate`` (runs
    that ran and whose every solve converged, without fallback), ``reached_end_rate``,
    quantiles (``p05``, ``p50``, ``p95``, ``max``) of ``path_error_max`` and ``time_to_end``
    over the runs that ran, ``worst`` (ids and path errors of the largest path errors) and
    ``not_ok`` (ids of runs whose status is not ``ok``, at most 50).
    """
    n = len(rows)
    ran = [r for r in rows if r["status"] in ("ok", "solver error")]
    by_status = {s: sum(r["status"] == s for r in rows) for s in RUN_STATUSES}

    def quant(key: str) -> dict[str, float | None]:
        v = np.asarray([r[key] for r in ran], dtype=float)
        v = v[np.isfinite(v)]
        if not v.size:
            return {"p05": None, "p50": None, "p95": None, "max": None, "n": 0}
        q = np.quantile(v, [0.05, 0.5, 0.95])
        return {"p05": float(q[0]), "p50": float(q[1]), "p95": float(q[2]), "max": float(v.max()), "n": int(v.size)}

    err = sorted(((float(r["path_error_max"]), int(r["id"])) for r in ran if np.isfinite(r["path_error_max"])),
                 reverse=True)
    return {
        "runs": n,
        "by_status": by_status,
        "success_rate": (sum(r["status"] == "ok" and bool(r["success"]) for r in rows) / n) if n else None,
        "reached_end_rate": (sum(np.isfinite(r["time_to_end"]) for r in ran) / n) if n else None,
        "path_error_max": quant("path_error_max"),
        "time_to_end": quant("time_to_end"),
        "worst": [{"id": i, "path_error_max": e} for e, i in err[:worst]],
        "not_ok": [int(r["id"]) for r in rows if r["status"] != "ok"][:50],
    }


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
    return _execute(spec, todo, keys, executor=executor, workers=workers, scheduler=scheduler, deadline=deadline,
                    trajectories=trajectories, progress=progress, runner=runner, on_row=on_row)


def _execute(spec: dict[str, Any], cases: list[dict[str, Any]], keys: tuple[str, ...], *, executor: str,
             workers: int | None, scheduler: str | None, deadline: float | None, trajectories: bool, progress: bool,
             runner: str, on_row: Any, label: str = "runs") -> Runs:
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


# -- a study into a directory ------------------------------------------------------------------------
JOURNAL = "runs.jsonl"


def _fingerprint(study: Study, cases: Sequence[Mapping[str, Any]]) -> str:
    text = json.dumps([study.spec(), [{k: c[k] for k in ("id", "overrides", "seed", "spawn_key")} for c in cases]],
                      sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _read_journal(file: FilePath) -> list[dict[str, Any]]:
    rows = []
    with open(file, encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:  # a line cut short by a kill: that run is redone
                    continue
    return rows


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
    fp = _fingerprint(study, cases)
    if only is not None:
        return _only(study, outdir, cases, only)
    outdir.mkdir(parents=True, exist_ok=True)
    journal = outdir / JOURNAL
    info_file = outdir / "study.json"
    done: list[dict[str, Any]] = []
    if journal.exists():
        info = json.loads(info_file.read_text()) if info_file.exists() else {}
        if not resume:
            raise ConfigurationError(f"out: {str(outdir)!r} already holds a study's runs ({JOURNAL}); "
                                     "resume it (--resume) or choose another directory")
        if info.get("fingerprint") != fp:
            raise ConfigurationError(f"resume: {str(outdir)!r} holds the runs of another study (its cases differ); "
                                     "choose another directory")
        ids = {c["id"] for c in cases}
        done = [r for r in _read_journal(journal) if r["id"] in ids]
        done = list({r["id"]: r for r in done}.values())
    finished = {r["id"] for r in done}
    todo = [c for c in cases if c["id"] not in finished]
    info_file.write_text(json.dumps({"name": study.name, "description": study.description,
                                     "problem_file": study.problem_file, "controller": study.controller,
                                     "cases": len(cases), "keys": list(study.keys), "seed": study.seed,
                                     "sampling": study.sampling, "samples": study.samples, "fingerprint": fp,
                                     **versions()}, indent=2) + "\n")
    tdir = outdir / "trajectories"
    if trajectories:
        tdir.mkdir(exist_ok=True)
    with open(journal, "a", encoding="utf-8") as fh:

        def keep(row: dict[str, Any]) -> None:
            blob = row.pop("trajectory", None)
            if blob is not None:
                (tdir / f"run-{row['id']:06d}.npz").write_bytes(blob)
            fh.write(json.dumps(row) + "\n")
            fh.flush()

        new = _execute(study.spec(), todo, study.keys, executor=executor, workers=workers, scheduler=scheduler,
                       deadline=study.deadline, trajectories=trajectories, progress=progress, runner=runner,
                       on_row=keep, label=study.name)
    rows = sorted(done + new.rows, key=lambda r: r["id"])
    runs = Runs(rows=rows, keys=study.keys, meta={**new.meta, "resumed": len(done), "study": study.name})
    import pyarrow.parquet as pq

    pq.write_table(runs.table(), outdir / "runs.parquet")
    summary = {**runs.summary(), "timing": _timing(new)}
    (outdir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures and rows:
        from mpfc.studies.figures import plot_parameters, plot_summary

        pf = config.from_dict(config.with_overrides(study.problem, study.fixed), base_dir=study.base_dir)
        prob = getattr(pf, study.controller)
        plot_summary(rows, prob.path, prob.projection_indices, title=study.name).savefig(outdir / "summary.png", dpi=110)
        if study.keys:
            plot_parameters(rows, study.keys).savefig(outdir / "parameters.png", dpi=110)
    return runs


def _timing(runs: Runs) -> dict[str, Any]:
    """Throughput and the per-run overhead apart from the closed loop itself, over the runs just made."""
    rows = [r for r in runs.rows if r["status"] in ("ok", "solver error")]

    def med(key: str) -> float | None:
        v = np.asarray([r[key] for r in rows], dtype=float)
        v = v[np.isfinite(v)]
        return float(np.median(v)) if v.size else None

    wall = runs.meta.get("wall_s", float("nan"))
    made = int(runs.meta.get("finished", len(runs.rows)))  # a resumed study's earlier rows took no time now
    builds = [r["build_s"] for r in rows if np.isfinite(r["build_s"])]
    return {
        "executor": runs.meta.get("executor"), "workers": runs.meta.get("workers"), "runs": made,
        "wall_s": wall, "runs_per_min": 60 * made / wall if wall and made else None,
        "loop_s_median": med("loop_s"),
        "run_s_median": med("run_s"),
        "build_s_median": med("build_s"),
        "build_s_max": max(builds) if builds else None,
        "transfer_s_median": (med("wall_s") or 0.0) - (med("run_s") or 0.0) if rows else None,
        "startup_s": runs.meta.get("startup_s", []),
        "start_s": runs.meta.get("start_s"), "stop_s": runs.meta.get("stop_s"),
    }


def _only(study: Study, outdir: FilePath, cases: Sequence[dict[str, Any]], only: int) -> Runs:
    match = [c for c in cases if c["id"] == only]
    if not match:
        raise ConfigurationError(f"only: no case with id {only} (the study has ids 0..{len(cases) - 1})")
    runs = _execute(study.spec(), [dict(match[0])], study.keys, executor="serial", workers=None, scheduler=None,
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


def summary_text(runs: Runs) -> str:
    """The summary of ``runs`` as a few lines of text (what ``mpfc sweep`` prints)."""
    s = runs.summary()

    def q(d: Mapping[str, Any]) -> str:
        if not d["n"]:
            return "none"
        return "  ".join(f"{k} {d[k]:.4g}" for k in ("p05", "p50", "p95", "max"))

    lines = [f"runs              {s['runs']}  ({', '.join(f'{k}: {v}' for k, v in s['by_status'].items() if v)})",
             f"success rate      {s['success_rate']:.3f}   (every solve converged, no fallback)" if s["runs"] else
             "success rate      -",
             f"reached the end   {s['reached_end_rate']:.3f}" if s["runs"] else "reached the end   -",
             f"path error max    {q(s['path_error_max'])}",
             f"time to end (s)   {q(s['time_to_end'])}",
             "worst cases       " + ", ".join(f"#{w['id']} ({w['path_error_max']:.3g})" for w in s["worst"])]
    if s["not_ok"]:
        lines.append("not ok            " + ", ".join(f"#{i}" for i in s["not_ok"]))
    t = _timing(runs)
    if t["runs_per_min"]:
        lines.append(f"throughput        {t['runs_per_min']:.1f} runs/min on {t['executor']} x {t['workers']} "
                     f"(closed loop {t['loop_s_median'] or float('nan'):.3g} s, run {t['run_s_median'] or float('nan'):.3g} s "
                     "median)")
    return "\n".join(lines)
