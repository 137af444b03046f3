"""Study files: the schema of a study (which problem, what varies between runs) and its parsing into a :class:`Study`.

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

:func:`load` reads a study file into a :class:`Study`, a checked description; its
:meth:`Study.cases` are plain data. Running them is :mod:`mpfc.studies`' part
(:func:`mpfc.studies.sweep`, ``mpfc sweep STUDY.toml --out DIR`` on the command line).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.files.sampling import DISTRIBUTIONS, SAMPLINGS, Distribution, draw
from mpfc.files.tables import _Table, _type_name

__all__ = ["Study", "Distribution", "load", "loads", "from_dict"]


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
        return draw(list(self.distributions.values()), self.samples, seed=self.seed, sampling=self.sampling)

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
    kind = t.string("distribution", choices=tuple(DISTRIBUTIONS))
    names = DISTRIBUTIONS[kind]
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
    grid, dists = _vary(top, fixed)
    samples = top.integer("samples") if dists else top.integer("samples", 1)
    sampling = top.string("sampling", "random", choices=SAMPLINGS)
    deadline = top.number("deadline", None, positive=True)
    study = Study(
        name=top.string("name", source.stem if source is not None else "study"), description=top.string("description", ""),
        problem=problem, base_dir=str(ppath.parent.resolve()), problem_file=str(ppath.resolve()), controller=controller,
        fixed=fixed, grid=grid, distributions=dists, samples=samples, seed=top.integer("seed", 0, minimum=0),
        sampling=sampling, deadline=deadline,
    )
    _check(study)
    return study


def _vary(top: _Table, fixed: Mapping[str, Any]) -> tuple[dict[str, list[Any]], dict[str, Distribution]]:
    """The ``[vary]`` table: its grids (lists of values) and its distributions, each by dotted key."""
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
    return grid, dists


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
