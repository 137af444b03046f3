"""A tune file's search on 2 worker processes, and its front against the file's own values on held-out scenarios.

By default ``examples/tune/robot.toml``: the paper's robot (rti compiled; five weights and the
horizon; the file's own start and seven random starts; path error p95 and time to the end, under
no bound violation, every scenario at the end, no stall, the solve within the sample time).
``--tune FILE`` runs any other tune file the same way (``examples/tune/xy_table.toml``: the X-Y
table, ``examples/tune/car_parking.toml``: the car parking, their own weights in place of the
paper's). After the search, the problem's own values (the
start trial) and every point of the Pareto front are evaluated on **held-out** scenarios: the tune
file's ``[scenarios]`` distributions drawn with a seed the search never saw, its ``fixed`` keys
kept. A front point *dominates* the own values there when it is feasible on every held-out
scenario and at least as good on both objectives, better on one (``strictly`` in the data: better
on both). The one with the lowest held-out first objective among them (those better on both
first) is written as ``dominating.toml`` and run by ``mpfc run`` against the problem file with the
same fixed keys, from the file's own start and from the held-out start where the own values do
worst::

    nice -n 10 python benchmarks/tune_robot.py --trials 500 --workers 2 --out out/tune_robot \\
        --results benchmarks/results/tune_robot.json
    nice -n 10 python benchmarks/tune_robot.py --trials 240 --workers 2 --tune examples/tune/xy_table.toml \\
        --out out/tune_xy_table --results benchmarks/results/tune_xy_table.json
    nice -n 10 python benchmarks/tune_robot.py --trials 200 --workers 2 --tune examples/tune/car_parking.toml \\
        --out out/tune_car_parking --results benchmarks/results/tune_car_parking.json

``--report-only`` writes ``--results`` again from ``DIR/benchmark.json`` without the search and the
held-out evaluation (the ``mpfc run`` comparisons run again).

Reported: the search's wall time (the controller builds included, the worker start-up apart),
Optuna's own time (``ask`` and ``tell``), the builds against workers x horizon values, and the
held-out comparison.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpfc.cli import main as mpfc_main
from mpfc.files import problem_file as config
from mpfc.files import tune_file
from mpfc.ocp.codegen import CASADI_VERSION
from mpfc.tune import scoring
from mpfc.tune.search import SearchOptions
from mpfc.tune.tuning import evaluate, tune

ROOT = Path(__file__).resolve().parent.parent
TUNE = ROOT / "examples" / "tune" / "robot.toml"


def held_out(spec_file: Path, seed: int, samples: int) -> list[dict[str, Any]]:
    """The tune file's scenario distributions drawn with ``seed`` (``samples`` of them, no nominal start)."""
    data = config.read(spec_file)
    data["scenarios"] = {**data["scenarios"], "seed": seed, "samples": samples, "nominal": False}
    return tune_file.from_dict(data, base_dir=spec_file.parent, source=spec_file).cases


def judged(spec: tune_file.TuneSpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Objectives and feasibility of one setting from its scenarios' rows."""
    values = scoring.objective_values(spec, rows)
    cons = scoring.constraint_values(spec, rows)
    return {"objectives": values, "constraints": cons, "feasible": scoring.feasible(cons)}


def dominates(a: dict[str, Any], b: dict[str, Any], *, strictly: bool = False) -> bool:
    """Whether ``a`` (feasible) is no worse than ``b`` in every objective (minimized) and better in one
    (``strictly``: better in every one)."""
    x, y = np.array(a["objectives"]), np.array(b["objectives"])
    better = (x < y).all() if strictly else (x <= y).all() and (x < y).any()
    return bool(a["feasible"] and better)


def run_file(path: Path, out: Path) -> dict[str, Any]:
    """``mpfc run FILE --out DIR``'s path-following summary."""
    mpfc_main(["run", str(path), "--out", str(out)])
    return json.loads((out / "summary.json").read_text())["path_following"]


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--held-out-seed", type=int, default=101)
    ap.add_argument("--held-out-samples", type=int, default=16)
    ap.add_argument("--tune", default=str(TUNE), help="the tune file (default examples/tune/robot.toml)")
    ap.add_argument("--out", default="out/tune_robot")
    ap.add_argument("--resume", action="store_true", help="continue the study already in --out (or only evaluate it)")
    ap.add_argument("--report-only", action="store_true",
                    help="judge DIR/benchmark.json's held-out rows again, run the files and write --results")
    ap.add_argument("--results", default=None, help="write the measurement file the docs render")
    ap.add_argument("--conditions", default="", help="how the machine was shared while it ran (goes into the file)")
    return ap.parse_args(argv)


def search_and_hold_out(args: argparse.Namespace, spec: tune_file.TuneSpec, out: Path) -> dict[str, Any]:
    """The search (or its resumption), then the start trial and the front on the held-out scenarios."""
    t0 = time.perf_counter()
    self0, kids0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    res = tune(spec, out, SearchOptions(trials=args.trials, executor="process", workers=args.workers, progress=True,
                                          resume=args.resume))
    total_s = time.perf_counter() - t0
    self1, kids1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = {"search_process_s": (self1.ru_utime + self1.ru_stime) - (self0.ru_utime + self0.ru_stime),
           "worker_processes_s": (kids1.ru_utime + kids1.ru_stime) - (kids0.ru_utime + kids0.ru_stime)}
    info = res.info
    front = [t for t in res.study.get_trials() if t.number in {r["trial"] for r in info["chosen"]}]
    start = next(t for t in res.study.get_trials() if t.user_attrs.get("start"))
    cases = held_out(Path(args.tune), args.held_out_seed, args.held_out_samples)
    t1 = time.perf_counter()
    rows = evaluate(spec, [dict(start.params)] + [dict(t.params) for t in front], cases, executor="process",
                    workers=args.workers)
    held_s = time.perf_counter() - t1
    paper = {**judged(spec, rows[0]), "scenarios": _scenario_rows(rows[0])}
    points = [{"trial": t.number, "params": dict(t.params), "tuned": list(t.values), **judged(spec, r)}
              for t, r in zip(front, rows[1:], strict=True)]
    return {"trials": len(res.study.get_trials()), "scenarios": len(spec.cases), "runs": res.search.runs,
            "wall_s": res.search.wall_s, "total_s": total_s, "cpu": cpu, "sampler_s": res.search.sampler_s,
            "sampler_ms_per_trial": info["sampler_ms_per_trial"], "builds": res.search.builds,
            "structures": res.search.structures, "workers": res.search.workers, "states": info["states"],
            "feasible": info["feasible"], "front": len(front), "held_out": {"seed": args.held_out_seed,
            "samples": args.held_out_samples, "wall_s": held_s, "paper": paper, "points": points},
            "start_tuned": list(start.values) if start.values is not None else [None, None]}


def _scenario_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A few metrics of each scenario's row (``None`` for a missing or NaN value)."""
    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not np.isfinite(v) else v

    return [{k: clean(r.get(k)) for k in ("path_error_max", "time_to_end", "passed", "stalled")} for r in rows]


def worst_start(args: argparse.Namespace, spec: tune_file.TuneSpec, report: dict[str, Any]) -> dict[str, Any]:
    """The held-out scenario where the own values do worst (not passed first, then the largest path error): its
    index and the keys it varies (the tune file's ``fixed`` keys apart)."""
    cases = held_out(Path(args.tune), report["held_out"]["seed"], report["held_out"]["samples"])
    paper = report["held_out"]["paper"]
    if "scenarios" not in paper or any(isinstance(v, float) and not np.isfinite(v) for row in paper["scenarios"]
                                       for v in row.values()):  # rows not kept (or kept with NaN): run them again
        start = spec.start_values()
        paper["scenarios"] = _scenario_rows(evaluate(spec, [start], cases, executor="process", workers=args.workers)[0])
    rows = paper["scenarios"]
    i = max(range(len(rows)), key=lambda j: (not rows[j]["passed"], rows[j]["path_error_max"] or 0.0))
    return {"index": i, "overrides": {k: v for k, v in cases[i]["overrides"].items() if k not in spec.fixed}}


def _run_from(problem: Path, overrides: dict[str, Any], out: Path) -> dict[str, Any]:
    """``mpfc run`` of ``problem`` with ``overrides`` (dotted keys) written into a copy ``out.toml``."""
    from mpfc.files import toml_writer

    f = out.with_suffix(".toml")
    f.write_text(toml_writer.dumps(config.with_overrides(config.read(problem), overrides),
                                   header=f"{problem.name} with {overrides}"))
    return run_file(f, out)


def compare(args: argparse.Namespace, spec: tune_file.TuneSpec, report: dict[str, Any], out: Path) -> dict[str, Any]:
    """``report`` with each front point's domination of the own values on the held-out scenarios, and ``mpfc run``
    of the own values and of the dominating point: the one with the lowest held-out first objective among those
    better on both objectives (else among those that dominate), its front file ``pareto/trial-NNNN.toml``
    copied as ``dominating.toml``; both from the file's own start and from the held-out start where the own
    values do worst (:func:`worst_start`)."""
    paper, points = report["held_out"]["paper"], report["held_out"]["points"]
    for p in points:
        p["dominates"] = dominates(p, paper)
        p["strictly"] = dominates(p, paper, strictly=True)
    winners = sorted((p for p in points if p["dominates"]), key=lambda p: (not p["strictly"], p["objectives"][0]))
    nominal: dict[str, Any] = {"paper": run_file(_paper_file(spec, out), out / "run_paper")}
    if winners:
        chosen = out / "pareto" / f"trial-{winners[0]['trial']:04d}.toml"
        (out / "dominating.toml").write_text(chosen.read_text())
        nominal["dominating"] = run_file(out / "dominating.toml", out / "run_dominating")
        worst = worst_start(args, spec, report)
        nominal["worst_start"] = worst
        nominal["paper_worst"] = _run_from(out / "paper.toml", worst["overrides"], out / "run_paper_worst")
        nominal["dominating_worst"] = _run_from(out / "dominating.toml", worst["overrides"], out / "run_dominating_worst")
    return {**report, "dominating": [p["trial"] for p in winners],
            "strictly_dominating": [p["trial"] for p in winners if p["strictly"]], "nominal": nominal}


def main(argv: list[str] | None = None) -> int:
    args = _args(argv)
    out = Path(args.out)
    spec = tune_file.load(Path(args.tune))
    if args.report_only:
        report = json.loads((out / "benchmark.json").read_text())
    else:
        report = search_and_hold_out(args, spec, out)
    report = compare(args, spec, report, out)
    (out / "benchmark.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    print(json.dumps({k: v for k, v in report.items() if k != "held_out"}, indent=1, default=float))
    if args.results:
        Path(args.results).write_text(json.dumps(results_doc(args, report, spec), indent=1) + "\n")
    return 0


def _paper_file(spec: tune_file.TuneSpec, out: Path) -> Path:
    """The problem file with the tune file's fixed keys (rti compiled): its own values as the search ran them."""
    out.mkdir(parents=True, exist_ok=True)
    from mpfc.files import toml_writer

    f = out / "paper.toml"
    f.write_text(toml_writer.dumps(spec.problem_data({}), header=f"{spec.problem_file} with the tune file's [scenarios] fixed"))
    return f


def results_doc(args: argparse.Namespace, r: dict[str, Any], spec: tune_file.TuneSpec) -> dict[str, Any]:
    """The measurement file: when, where, with what, and three tables (units: the problem's)."""
    from mpfc._version import __version__

    names = [o.name for o in spec.objectives]
    robot = spec.name == "robot"
    own = "the paper's weights" if robot else "the file's own values"
    h = spec.parameters.get("controller.horizon")
    horizon_values = len(range(int(h.low), int(h.high) + 1, int(h.step or 1))) if h is not None and h.kind == "int" else 1
    problem = Path(spec.problem_file).relative_to(ROOT) if Path(spec.problem_file).is_relative_to(ROOT) else spec.problem_file
    search = {"title": "The search", "columns": [{"name": n} for n in (
        "trials", "scenarios each", "closed loops", "wall s", "closed loops per s", "CPU s (workers + search)",
        "Optuna ms per trial",
        "controller builds", "workers x horizon values", "feasible trials", "front points")],
        "rows": [[r["trials"], r["scenarios"], r["runs"], round(r["wall_s"], 1), round(r["runs"] / r["wall_s"], 2),
                  f"{r['cpu']['worker_processes_s']:.0f} + {r['cpu']['search_process_s']:.0f}",
                  round(r["sampler_ms_per_trial"], 1), r["builds"], f"{r['workers']} x {horizon_values}", r["feasible"],
                  r["front"]]]}
    held = _held_out_table(r, names, own)
    run_rows = [[f"{problem} (rti compiled)", r["nominal"]["paper"]["path_error_max"],
                 r["nominal"]["paper"]["time_to_end"]]]
    if "dominating" in r["nominal"]:
        run_rows.append([f"dominating.toml (trial {r['dominating'][0]})", r["nominal"]["dominating"]["path_error_max"],
                         r["nominal"]["dominating"]["time_to_end"]])
    if "paper_worst" in r["nominal"]:
        worst = ", ".join(f"{k} = {v:.3g}" for k, v in r["nominal"]["worst_start"]["overrides"].items())
        for key, name in (("paper_worst", f"{problem}"), ("dominating_worst", f"dominating.toml (trial {r['dominating'][0]})")):
            run = r["nominal"][key]
            run_rows.append([f"{name}, held-out start {r['nominal']['worst_start']['index']} ({worst})",
                             run["path_error_max"], run["time_to_end"] if run["time_to_end"] is not None else "not reached"])
    runs = {"title": "mpfc run from the file's own start, and from the held-out start where the own values do worst", "columns": [{"name": "file"}, {"name": "path error max"},
                                                                       {"name": "time to the end s"}], "rows": run_rows}
    tuned = Path(args.tune).resolve()
    tuned_name = tuned.relative_to(ROOT) if tuned.is_relative_to(ROOT) else tuned
    return {"title": "Tuning the paper's robot with mpfc tune" if robot else f"Tuning {spec.name} with mpfc tune",
            "summary": (f"benchmarks/tune_robot.py: {tuned_name}, {r['trials']} trials x {r['scenarios']} "
                        f"scenarios on {r['workers']} worker processes (rti compiled), then {own} and "
                        f"the {r['front']} front points on held-out starts{_settled(spec)}. "
                        + (f"{own[0].upper() + own[1:]} are a front point. " if any(
                            p["trial"] == 0 for p in r["held_out"]["points"]) else "")
                        + f"{len(r['dominating'])} front points dominate {own} on the held-out starts, "
                        f"{len(r.get('strictly_dominating', []))} of them on both objectives{_chosen(r, names)}."),
            "date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, 2 cores of a shared VM",
            "conditions": args.conditions,
            "command": (f"nice -n 10 python benchmarks/tune_robot.py --trials {args.trials} --workers {args.workers} "
                        + ("" if robot else f"--tune {tuned_name} ")
                        + f"--out {args.out} --results {args.results}"),
            "versions": {"mpfc": __version__, "casadi": CASADI_VERSION, "python": platform.python_version()},
            "tables": [search, held, runs], "data": r}


def _held_out_table(r: dict[str, Any], names: list[str], own: str) -> dict[str, Any]:
    """The own values, the dominating points (chosen first), then the others by their tuned first objective (12 in all)."""
    paper = r["held_out"]["paper"]
    by_trial = {p["trial"]: p for p in r["held_out"]["points"]}
    rest = sorted((p for p in r["held_out"]["points"] if p["trial"] not in r["dominating"] and p["trial"] != 0),
                  key=lambda p: p["tuned"][0])  # trial 0 (the own values) is the first row
    shown = ([by_trial[t] for t in r["dominating"]] + rest)[:max(12, len(r["dominating"]))]
    held = {"title": f"{own[0].upper() + own[1:]} and the front on {r['held_out']['samples']} held-out starts "
                     f"(seed {r['held_out']['seed']})",
            "columns": [{"name": "setting"}, {"name": f"{names[0]} (tuned)"}, {"name": f"{names[1]} (tuned)"},
                        {"name": f"{names[0]} (held out)"}, {"name": f"{names[1]} (held out)"},
                        {"name": "feasible held out"}, {"name": f"dominates {own} held out"},
                        {"name": "better on both held out"}],
            "rows": [[f"{own} (trial 0)", *r["start_tuned"], paper["objectives"][0], paper["objectives"][1],
                      paper["feasible"], "", ""]]}
    for p in shown:
        held["rows"].append([f"trial {p['trial']}", p["tuned"][0], p["tuned"][1], p["objectives"][0], p["objectives"][1],
                             p["feasible"], p["dominates"], p.get("strictly", "")])
    return held


def _settled(spec: tune_file.TuneSpec) -> str:
    """``" (path error from t = 1 s on)"`` when the scenarios take the path error from a settle time on."""
    settle = spec.problem_data({}).get("simulation", {}).get("settle_time")
    return f" (path error from t = {settle:g} s on)" if settle else ""


def _chosen(r: dict[str, Any], names: list[str]) -> str:
    """``"; dominating.toml is trial N: ..."``: the chosen point's held-out objectives against the own values'."""
    if not r["dominating"]:
        return ""
    p = next(p for p in r["held_out"]["points"] if p["trial"] == r["dominating"][0])
    paper = r["held_out"]["paper"]
    reached = (f" (they reach the end from {sum(bool(x['passed']) for x in paper['scenarios'])} of "
               f"{len(paper['scenarios'])} held-out starts, the point from all)" if not paper["feasible"] and p["feasible"]
               and "scenarios" in paper else "")
    return f"; dominating.toml is trial {p['trial']}: " + ", ".join(
        f"{n} {v:.4g} against {o:.4g}" for n, v, o in zip(names, p["objectives"], paper["objectives"], strict=True)
    ) + reached


if __name__ == "__main__":
    raise SystemExit(main())
