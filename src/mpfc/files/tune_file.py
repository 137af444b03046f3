"""Tune files: the schema of a tuning (which problem, what is tuned, on which scenarios, for what) and its parsing.

A tune file (TOML) names a problem file, the values to search by dotted key
(:func:`mpfc.files.problem_file.with_overrides`), the scenarios every trial is judged on (the
study engine's ``[vary]`` samples, :mod:`mpfc.files.study_file`), the objectives and the
constraints::

    name? description?
    problem     = "robot.toml"                 the problem file (relative to the tune file)
    controller? = "path_following" | "tracking"
    trials?     = 100                          trials of the search (``mpfc tune --trials`` overrides)
    seed?       = 0                            the sampler's seed
    sampler?    = "tpe" | "nsga2" | "random"   tpe: TPE (multi-objective TPE with several objectives)
    start?      = true                         the problem's own values are the first trial
    deadline?   = 120                          seconds per closed loop (the controller build apart)
    [tune]      "dotted.key" = { low, high, log? = false, step? }   a range (integers when low and high are)
                "dotted.key" = { choices = [v1, v2, ...] }           a choice
    [scenarios]? samples, seed, sampling, fixed, vary   as in a study file; nominal? = true:
                the problem as written (with [fixed]) is scenario 0, before the samples
    [[objectives]]  metric = "path_error_max", over? = "p95", direction? = "minimize" | "maximize",
                    missing? = number   (a scenario's value where the metric is NaN)
    [[constraints]] metric, over? = "max", max = number | min = number
    [pruning]?  enabled? = true, startup_trials? = 5, warmup_steps? = 1   (one objective only)

``metric`` is a column of a run's record (:class:`~mpfc.sim.summary.RunSummary`:
``path_error_max``, ``time_to_end``, ``solve_ms_p95``, ``violation_max``, ``passed``,
``stalled``, ...); ``over`` says how the scenarios' values become one number: ``mean``,
``median``, ``max``, ``min``, ``sum`` or a percentile ``p1`` .. ``p99``. A flag's mean is the
fraction of the scenarios where it holds (``metric = "passed", over = "mean", min = 0.875``). A
trial is feasible when every constraint holds and every scenario ran (status ``ok``).

Keys in the ``[path_following]``, ``[tracking]`` and ``[timing]`` tables change values only:
one controller per structure is built and updated to each trial's numbers; any other key (the
horizon, the back-end) is structure, built once per distinct value by each worker (and shared
through the compiled-code cache). :func:`load` reads a tune file into a :class:`TuneSpec`; the
search itself is :mod:`mpfc.tune`'s (``mpfc tune TUNE.toml --out DIR``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.files import study_file
from mpfc.files.tables import _Table, _type_name

__all__ = ["Parameter", "Objective", "Constraint", "Pruning", "TuneSpec", "AGGREGATES", "SAMPLERS", "VALUE_TABLES",
           "metric_names", "load", "loads", "from_dict"]

#: The samplers by name: TPE (single and multi-objective), NSGA-II (several objectives), random search.
SAMPLERS = ("tpe", "nsga2", "random")
#: How the scenarios' values of a metric become one number (and ``p1`` .. ``p99``).
AGGREGATES = ("mean", "median", "max", "min", "sum")
#: Tables whose keys change values only (the controller is updated, not rebuilt).
VALUE_TABLES = ("path_following", "tracking", "timing")
_PERCENTILE = re.compile(r"p([1-9][0-9]?)$")


def metric_names() -> dict[str, type]:
    """The metrics a tune file may name: the numeric columns of a run's record and their types."""
    from mpfc.sim.summary import RunSummary

    return {name: kind for name, kind in RunSummary.columns() if kind in (int, float, bool)}


@dataclass(frozen=True)
class Parameter:
    """One tuned value: a range (``kind`` ``"float"`` or ``"int"``, ``low``, ``high``, ``log``, ``step``) or ``choices``."""

    key: str
    kind: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple[Any, ...] = ()

    def contains(self, value: Any) -> bool:
        """Whether ``value`` is one this parameter can take."""
        if self.kind == "choice":
            return value in self.choices
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        assert self.low is not None and self.high is not None
        return bool(self.low <= value <= self.high) and (self.kind == "float" or float(value).is_integer())


@dataclass(frozen=True)
class Objective:
    """An objective: ``over`` (an aggregate) of ``metric`` over the scenarios, minimized or maximized."""

    metric: str
    over: str = "mean"
    direction: str = "minimize"
    missing: float | None = None

    @property
    def name(self) -> str:
        """``"path_error_max p95"``: the label of its column and axis."""
        return f"{self.metric} {self.over}"


@dataclass(frozen=True)
class Constraint:
    """A bound on ``over`` of ``metric`` over the scenarios: at most ``max`` or at least ``min``."""

    metric: str
    over: str = "max"
    max: float | None = None
    min: float | None = None

    @property
    def name(self) -> str:
        """``"violation_max max <= 0"``."""
        return f"{self.metric} {self.over} " + (f"<= {self.max:g}" if self.max is not None else f">= {self.min:g}")


@dataclass(frozen=True)
class Pruning:
    """Optuna's median pruning of a single-objective search, on the scenarios in their fixed order."""

    enabled: bool = True
    startup_trials: int = 5
    warmup_steps: int = 1


@dataclass(frozen=True, eq=False)
class TuneSpec:
    """A parsed tune file.

    Attributes
    ----------
    name, description
        Labels.
    problem, base_dir, problem_file
        The problem file's data (its TOML tables), the directory its ``file = ...`` entries are
        read from, and the file itself.
    controller
        ``"path_following"`` or ``"tracking"``.
    parameters
        The tuned values, by dotted key.
    cases
        The scenarios, as the study engine's cases (``id``, ``overrides``, ``seed``,
        ``spawn_key``), in their fixed order; the nominal scenario first where asked.
    objectives, constraints
        What is optimized and what a feasible trial must meet.
    trials, seed, sampler, start, deadline, pruning
        The search's settings.
    fixed
        The ``[scenarios] fixed`` keys (written into every trial's problem file).
    """

    name: str
    description: str
    problem: dict[str, Any]
    base_dir: str
    problem_file: str
    parameters: dict[str, Parameter]
    cases: list[dict[str, Any]]
    objectives: tuple[Objective, ...]
    constraints: tuple[Constraint, ...] = ()
    controller: str = "path_following"
    trials: int = 100
    seed: int = 0
    sampler: str = "tpe"
    start: bool = True
    deadline: float | None = None
    pruning: Pruning = field(default_factory=Pruning)
    fixed: dict[str, Any] = field(default_factory=dict)

    @property
    def values(self) -> tuple[str, ...]:
        """The tuned keys that change values only (:data:`VALUE_TABLES`)."""
        return tuple(k for k in self.parameters if _table_of(k) in VALUE_TABLES)

    def start_values(self) -> dict[str, Any]:
        """The problem's own value of each tuned key (after ``[scenarios] fixed``), ``None`` where it has none."""
        data = config.with_overrides(self.problem, self.fixed)
        return {k: _lookup(data, k) for k in self.parameters}

    def problem_data(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """The problem file's data with ``[scenarios] fixed`` and ``params`` (dotted keys) applied."""
        return config.with_overrides(self.problem, {**self.fixed, **params})


def _table_of(key: str) -> str:
    return key.split(".")[0].split("[")[0]


def _lookup(data: Mapping[str, Any], key: str) -> Any:
    """The value at a dotted key (``path_following.Q[0]``), or ``None``."""
    cur: Any = data
    for part in key.split("."):
        m = re.fullmatch(r"([^\[\]]+)((?:\[\d+\])*)", part)
        if m is None or not isinstance(cur, Mapping) or m.group(1) not in cur:
            return None
        cur = cur[m.group(1)]
        for idx in re.findall(r"\[(\d+)\]", m.group(2)):
            if not isinstance(cur, list) or int(idx) >= len(cur):
                return None
            cur = cur[int(idx)]
    return cur


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _parameter(key: str, value: Any) -> Parameter:
    where = f'tune."{key}"'
    if not isinstance(value, dict):
        raise ConfigurationError(f"{where}: expected a table {{low, high}} or {{choices = [...]}}, got {_type_name(value)} "
                                 f"{value!r}")
    if "choices" in value:
        t = _Table(value, where, ("choices",), {})
        choices = t.raw("choices")
        if not isinstance(choices, list) or not choices or any(isinstance(c, (dict, list)) for c in choices):
            raise ConfigurationError(f"{where}.choices: expected a non-empty array of values, got {choices!r}")
        return Parameter(key, "choice", choices=tuple(choices))
    t = _Table(value, where, ("low", "high", "log", "step"), {})
    low, high = t.raw("low", hint="the lower end of the range"), t.raw("high", hint="the upper end of the range")
    for name, v in (("low", low), ("high", high)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigurationError(f"{where}.{name}: expected a finite number, got {_type_name(v)} {v!r}")
    kind = "int" if _is_int(low) and _is_int(high) else "float"
    if not low < high:
        raise ConfigurationError(f"{where}.high: expected a number above low = {low}, got {high}")
    log = t.boolean("log", False)
    if log and not low > 0:
        raise ConfigurationError(f"{where}.low: expected a positive number with log = true, got {low}")
    step = t.raw("step", None)
    if step is not None:
        if log:
            raise ConfigurationError(f"{where}.step: expected no step with log = true (Optuna has none), got {step!r}")
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not step > 0 or (kind == "int" and not _is_int(step)):
            raise ConfigurationError(f"{where}.step: expected a positive {'integer' if kind == 'int' else 'number'}, "
                                     f"got {step!r}")
    return Parameter(key, kind, low=low, high=high, log=log, step=step)


def _aggregate(where: str, t: _Table, default: str) -> str:
    over = t.raw("over", default)
    if not isinstance(over, str) or not (over in AGGREGATES or _PERCENTILE.match(over)):
        raise ConfigurationError(f"{where}.over: expected one of {', '.join(AGGREGATES)} or a percentile p1..p99, "
                                 f"got {over!r}")
    return over


def _metric(where: str, t: _Table) -> str:
    metric = t.raw("metric", hint="a column of a run's record, e.g. 'path_error_max'")
    names = metric_names()
    if metric not in names:
        raise ConfigurationError(f"{where}.metric: expected one of {', '.join(names)}, got {metric!r}")
    return str(metric)


def _objectives(top: _Table) -> tuple[Objective, ...]:
    raw = top.raw("objectives", hint="an array of tables [[objectives]] with metric, over, direction")
    if not isinstance(raw, list) or not raw:
        raise ConfigurationError(f"objectives: expected a non-empty array of tables [[objectives]], got {raw!r}")
    out = []
    for i, item in enumerate(raw):
        where = f"objectives[{i}]"
        t = _Table(item, where, ("metric", "over", "direction", "missing"), {})
        missing = t.number("missing", None)
        out.append(Objective(_metric(where, t), _aggregate(where, t, "mean"),
                             t.string("direction", "minimize", choices=("minimize", "maximize")), missing))
    names = [o.name for o in out]
    if len(set(names)) != len(names):
        raise ConfigurationError(f"objectives: expected distinct objectives, got {names}")
    return tuple(out)


def _constraints(top: _Table) -> tuple[Constraint, ...]:
    raw = top.raw("constraints", [])
    if not isinstance(raw, list):
        raise ConfigurationError(f"constraints: expected an array of tables [[constraints]], got {_type_name(raw)} {raw!r}")
    out = []
    for i, item in enumerate(raw):
        where = f"constraints[{i}]"
        t = _Table(item, where, ("metric", "over", "max", "min"), {})
        metric, over = _metric(where, t), _aggregate(where, t, "max")
        if t.has("max") == t.has("min"):
            raise ConfigurationError(f"{where}: expected one of max or min, got {'both' if t.has('max') else 'neither'}")
        lim = t.number("max" if t.has("max") else "min")
        if not math.isfinite(lim):
            raise ConfigurationError(f"{where}.{'max' if t.has('max') else 'min'}: expected a finite number, got {lim}")
        out.append(Constraint(metric, over, max=lim if t.has("max") else None, min=lim if t.has("min") else None))
    return tuple(out)


def _pruning(top: _Table) -> Pruning:
    t = top.optional_table("pruning", ("enabled", "startup_trials", "warmup_steps"))
    if t is None:
        return Pruning()
    return Pruning(t.boolean("enabled", True), t.integer("startup_trials", 5, minimum=0),
                   t.integer("warmup_steps", 1, minimum=0))


def _scenarios(top: _Table, pfile: str, base: FilePath, controller: str, tuned: Mapping[str, Parameter],
               data: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The cases of ``[scenarios]`` (the nominal scenario first where asked) and its ``fixed`` keys."""
    raw = top.raw("scenarios", {})
    if not isinstance(raw, dict):
        raise ConfigurationError(f"scenarios: expected a table, got {_type_name(raw)} {raw!r}")
    t = _Table(raw, "scenarios", ("nominal", "samples", "seed", "sampling", "fixed", "vary", "deadline"), {})
    nominal = t.boolean("nominal", True)
    fixed = study_file._flatten(t.raw("fixed", {})) if isinstance(t.raw("fixed", {}), dict) else t.raw("fixed")
    cases: list[dict[str, Any]] = []
    if "vary" in raw:
        sdata = {k: v for k, v in raw.items() if k != "nominal"}
        try:
            study = study_file.from_dict({**sdata, "problem": pfile, "controller": controller}, base_dir=base)
        except ConfigurationError as exc:
            raise ConfigurationError(f"scenarios.{exc}") from exc
        fixed = study.fixed
        clash = sorted(set(study.keys) & set(tuned))
        if clash:
            raise ConfigurationError(f'scenarios.vary."{clash[0]}": also in [tune] (a key is either tuned or varied)')
        cases = study.cases()
    elif not nominal:
        raise ConfigurationError("scenarios: expected a [scenarios.vary] table or nominal = true, got neither")
    if not isinstance(fixed, dict):
        raise ConfigurationError(f"scenarios.fixed: expected a table of dotted keys, got {_type_name(fixed)} {fixed!r}")
    clash = sorted(set(fixed) & set(tuned))
    if clash:
        raise ConfigurationError(f'scenarios.fixed."{clash[0]}": also in [tune] (a key is either tuned or fixed)')
    if nominal:  # the problem file as written: the noise stream of `mpfc run` (the [plant] seed, no spawn key)
        seed = _lookup(config.with_overrides(data, fixed), "plant.seed")
        cases = [{"id": -1, "overrides": dict(fixed), "seed": int(seed or 0), "spawn_key": []}, *cases]
    for i, c in enumerate(cases):
        c["id"] = i
    return cases, dict(fixed)


def _check(spec: TuneSpec) -> None:
    """Build the problem with each end of each range and each choice; name the key that fails."""
    for key, p in spec.parameters.items():
        for v in (p.choices if p.kind == "choice" else (p.low, p.high)):
            try:
                data = spec.problem_data({key: v})
                config.from_dict(data, base_dir=spec.base_dir)
            except ConfigurationError as exc:
                raise ConfigurationError(f'tune."{key}": {exc}') from exc


def from_dict(data: Mapping[str, Any], *, base_dir: str | FilePath = ".", source: FilePath | None = None) -> TuneSpec:
    """Build and check a :class:`TuneSpec` from a tune file's parsed TOML ``data``."""
    top = _Table(dict(data), "", ("name", "description", "problem", "controller", "trials", "seed", "sampler", "start",
                                  "deadline", "tune", "scenarios", "objectives", "constraints", "pruning"), {})
    base = FilePath(base_dir)
    pfile = top.string("problem")
    ppath = FilePath(pfile) if FilePath(pfile).is_absolute() else base / pfile
    problem = config.read(ppath, what="problem")
    controller = top.string("controller", "path_following", choices=("path_following", "tracking"))
    raw = top.raw("tune", hint="a table of dotted keys into the problem file, each a range or choices")
    if not isinstance(raw, dict) or not raw:
        raise ConfigurationError(f"tune: expected a non-empty table of dotted keys, got {raw!r}")
    flat = _flatten_ranges(raw)
    params = {k: _parameter(k, v) for k, v in flat.items()}
    cases, fixed = _scenarios(top, str(ppath.resolve()), ppath.parent, controller, params, problem)
    objectives = _objectives(top)
    sampler = top.string("sampler", "tpe", choices=SAMPLERS)
    if sampler == "nsga2" and len(objectives) < 2:
        raise ConfigurationError(f"sampler: expected 'tpe' or 'random' with one objective (NSGA-II is for several), "
                                 f"got {sampler!r}")
    spec = TuneSpec(
        name=top.string("name", source.stem if source is not None else "tune"), description=top.string("description", ""),
        problem=problem, base_dir=str(ppath.parent.resolve()), problem_file=str(ppath.resolve()), parameters=params,
        cases=cases, objectives=objectives, constraints=_constraints(top), controller=controller,
        trials=top.integer("trials", 100), seed=top.integer("seed", 0, minimum=0), sampler=sampler,
        start=top.boolean("start", True), deadline=top.number("deadline", None, positive=True), pruning=_pruning(top),
        fixed=fixed,
    )
    _check(spec)
    return spec


def _flatten_ranges(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``[tune]`` written as nested tables as dotted keys: a table holding low/high or choices is a range."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and v and not ({"low", "high", "choices", "log", "step"} & set(v)):
            out.update(_flatten_ranges(v, key))
        else:
            out[key] = v
    return out


def loads(text: str, *, base_dir: str | FilePath = ".", source: FilePath | None = None) -> TuneSpec:
    """Parse a tune file's TOML ``text`` (see the module docstring)."""
    from mpfc.files.problem_file import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{source or 'the tune text'}: not valid TOML ({exc})") from exc
    return from_dict(data, base_dir=base_dir, source=source)


def load(file: str | FilePath) -> TuneSpec:
    """Read a tune file; its ``problem`` is relative to its directory."""
    f = FilePath(file)
    return from_dict(config.read(f, what="tune file"), base_dir=f.parent, source=f)
