"""A search's results a person can use: the best trial (or the Pareto front), its table, its problem files.

The chosen trials are :func:`mpfc.tune.selection.select`'s. :func:`write_results` writes, into
the output directory:

- ``best.toml``: the problem file with the chosen trial's values, ready for ``mpfc run``
  (with several objectives, the front's point nearest the ideal point after scaling each
  objective to [0, 1]); with several objectives also ``pareto/trial-NNNN.toml`` per point;
- ``trials.csv`` (every trial: state, parameters, objectives, constraints, scenarios run)
  and ``best.csv`` (the chosen trials, best first);
- ``tune.json``: the spec's summary, the chosen trials with their per-scenario metrics, the
  start trial, the builds and timings;
- the figures of :mod:`mpfc.tune.figures`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path as FilePath
from typing import Any

from mpfc.files import toml_writer
from mpfc.files.tune_file import TuneSpec
from mpfc.tune import scoring
from mpfc.tune.selection import choose, is_feasible, select, start_trial

__all__ = ["trial_row", "problem_text", "write_results"]


def trial_row(spec: TuneSpec, t: Any) -> dict[str, Any]:
    """One trial as a table row: number, state, parameters, objectives, constraints, feasibility."""
    row: dict[str, Any] = {"trial": t.number, "state": t.state.name.lower(), "feasible": is_feasible(spec, t),
                           "evaluated": t.user_attrs.get("evaluated", 0), "stopped": t.user_attrs.get("stopped", ""),
                           "start": bool(t.user_attrs.get("start", False))}
    for k in spec.parameters:
        row[k] = t.params.get(k)
    for i, o in enumerate(spec.objectives):
        row[o.name] = t.values[i] if t.values is not None else float("nan")
    for name, v in zip(scoring.constraint_names(spec), t.user_attrs.get("constraints", []), strict=False):
        row[f"constraint: {name}"] = v
    return row


def _absolute_files(data: Any, base: FilePath, table: str = "") -> Any:
    """``data`` with each ``file = ...`` entry (but the figure's) made absolute, so that the file runs from anywhere."""
    if isinstance(data, dict):
        out = {}
        for k, v in data.items():
            if k == "file" and isinstance(v, str) and table != "plot" and not FilePath(v).is_absolute():
                out[k] = str((base / v).resolve())
            else:
                out[k] = _absolute_files(v, base, k if not table else table)
        return out
    if isinstance(data, list):
        return [_absolute_files(v, base, table) for v in data]
    return data


def problem_text(spec: TuneSpec, t: Any) -> str:
    """The problem file of trial ``t``: the tune file's problem with ``[scenarios] fixed`` and the trial's values."""
    data = _absolute_files(spec.problem_data(dict(t.params)), FilePath(spec.base_dir))
    values = ", ".join(f"{k} = {v!r}" for k, v in t.params.items())
    objectives = ", ".join(f"{o.name} = {v:.6g}" for o, v in zip(spec.objectives, t.values, strict=True))
    header = (f"{spec.name}: trial {t.number} of mpfc tune, from {spec.problem_file}\n{values}\n"
              f"over {len(spec.cases)} scenarios: {objectives}")
    return toml_writer.dumps(data, header=header)


def _write_csv(path: FilePath, rows: Sequence[Mapping[str, Any]]) -> None:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in cols})


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def _chosen_record(spec: TuneSpec, t: Any) -> dict[str, Any]:
    return {**trial_row(spec, t), "params": dict(t.params), "values": list(t.values),
            "scenarios": t.user_attrs.get("scenarios", [])}


def write_results(spec: TuneSpec, study: Any, out: str | FilePath, search_meta: Mapping[str, Any],
                  figures: bool = True) -> dict[str, Any]:
    """Write the result files of a search (see the module docstring); returns what ``tune.json`` holds."""
    outdir = FilePath(out)
    trials = study.get_trials(deepcopy=False)
    chosen = select(spec, trials)
    _write_csv(outdir / "trials.csv", [trial_row(spec, t) for t in trials])
    _write_csv(outdir / "best.csv", [trial_row(spec, t) for t in chosen])
    written = ["trials.csv", "best.csv"]
    best = choose(spec, chosen) if chosen else None
    if best is not None:
        (outdir / "best.toml").write_text(problem_text(spec, best))
        written.append("best.toml")
    if len(spec.objectives) > 1 and chosen:
        (outdir / "pareto").mkdir(exist_ok=True)
        for t in chosen:
            (outdir / "pareto" / f"trial-{t.number:04d}.toml").write_text(problem_text(spec, t))
        written.append(f"pareto/ ({len(chosen)} files)")
    start = start_trial(trials)
    states = [t.state.name.lower() for t in trials]
    info = {"name": spec.name, "problem": spec.problem_file, "objectives": [o.name for o in spec.objectives],
            "constraints": scoring.constraint_names(spec), "parameters": list(spec.parameters),
            "scenarios": len(spec.cases), "trials": len(trials),
            "states": {s: states.count(s) for s in sorted(set(states))},
            "feasible": sum(is_feasible(spec, t) for t in trials),
            "best": None if best is None else _chosen_record(spec, best),
            "chosen": [_chosen_record(spec, t) for t in chosen],
            "start": None if start is None else _chosen_record(spec, start) if start.values is not None else
            trial_row(spec, start), **dict(search_meta)}
    if figures:
        from mpfc.tune.figures import plot_params, plot_result

        plot_result(spec, trials, chosen, start).savefig(outdir / "front.png", dpi=110)
        plot_params(spec, trials, chosen).savefig(outdir / "parameters.png", dpi=110)
        written += ["front.png", "parameters.png"]
    info["written"] = written
    (outdir / "tune.json").write_text(json.dumps(_clean(info), indent=2, default=repr) + "\n")
    return info
