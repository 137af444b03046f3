"""R3's perturbed plants with and without estimation, the same plants in one run.

R3 of ``mpfc stress`` perturbs each plant (input gains within ±20 %, a constant drift of every
state, noise on the measurement, a one-step input delay on every 2nd plant). Without
estimation the controller is given the whole state (with R3's noise) and keeps an offset.
With estimation (:func:`mpfc.stress.loops.estimation`) it measures only the positions (the
robot's without its heading, the arm's joint angles, the table's axes; the same noise) and is
given the EKF's estimate, predicting with an input-disturbance estimate. Three loops a plant:

- ``R3``: without estimation, blind to the delay (R3's own loop);
- ``estimated``: with estimation, told the delay (``input_delay`` = the plant's);
- ``estimated_blind``: with estimation, blind to the delay.

Prints per problem and loop the plants that reached the end, the p50 / p95 / max of the
largest path error, the median time to the end, the median feedback and estimator times, and
writes the JSON::

    python benchmarks/estimation_r3.py --plants 50 --out benchmarks/results/estimation_r3.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np

from mpfc.stress.loops import problem_file
from mpfc.stress.r3_plants import _r3_outcome, _r3_run

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = {"robot": "robot", "two_link_arm": str(ROOT / "examples" / "two_link_arm.toml"),
            "xy_table": str(ROOT / "examples" / "xy_table.toml")}
LOOPS = {"R3": (False, False), "estimated": (True, True), "estimated_blind": (False, True)}  # (told the delay, estimated)


def _median(values: list[Any]) -> float | None:
    v = np.array([x for x in values if x is not None], dtype=float)
    return float(np.median(v)) if v.size else None


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if r["crash"] is None]
    return {**_r3_outcome(ok), "crashes": len(runs) - len(ok), "reached": sum(bool(r["reached"]) for r in ok),
            "silent_violations": sum(int(r["silent"]) for r in ok),
            "time_to_end_p50": _median([r["time_to_end"] for r in ok]),
            "feedback_ms_p50": _median([r["feedback_ms"] for r in ok]),
            "estimator_ms_p50": _median([r["estimator_ms"] for r in ok]),
            "estimator_fallbacks": sum(int(r["estimator_fallbacks"]) for r in ok)}


UNITS = {"robot": "m", "two_link_arm": "m", "xy_table": "cm"}
LABELS = {"R3": "without (R3), blind to the delay", "estimated": "with, told the delay",
          "estimated_blind": "with, blind to the delay"}


def tables(data: dict[str, Any], plants: int) -> list[dict[str, Any]]:
    """The docs' tables of the run's data: per problem and loop the outcome, and the estimation's cost."""
    rows, cost = [], []
    for name, loops in data.items():
        for label, rec in loops.items():
            s = rec["summary"]
            rows.append([name.replace("_", " "), LABELS[label], f"{s['reached']}/{s['plants']}",
                         s["path_error_p50"], s["path_error_p95"], s["path_error_max"], UNITS[name],
                         s["time_to_end_p50"], s["silent_violations"], s["crashes"], s["estimator_fallbacks"]])
        est, base = loops["estimated"]["summary"], loops["R3"]["summary"]
        per_run = [(r["feedback_ms"] + r["estimator_ms"]) / r["feedback_ms"] for r in loops["estimated"]["runs"]
                   if r["crash"] is None and r["feedback_ms"] > 0]
        cost.append([name.replace("_", " "), est["estimator_ms_p50"], est["feedback_ms_p50"], base["feedback_ms_p50"],
                     float(np.median(per_run)) if per_run else None])
    cols = ["problem", "estimation", "reached the end", "path error p50", "p95", "max", "unit", "time to end p50 (s)",
            "silent violations", "crashes", "estimator fallbacks"]
    fmt = {3: ".3g", 4: ".3g", 5: ".3g", 7: ".3g"}
    return [{"title": f"R3's first {plants} plants of each problem, with and without estimation (the largest path "
                      "error after the settle time, per plant)",
             "columns": [{"name": c, **({"format": fmt[i]} if i in fmt else {})} for i, c in enumerate(cols)],
             "rows": rows},
            {"title": "The estimation's cost: the median per step of the EKF's update (with the estimate set as the "
                      "controller's parameters) and of the feedback, in the loops told the delay",
             "columns": [{"name": "problem"}, {"name": "EKF ms", "format": ".3g"},
                         {"name": "feedback ms with", "format": ".3g"}, {"name": "feedback ms without", "format": ".3g"},
                         {"name": "(EKF + feedback) / feedback", "format": ".4g"}],
             "rows": cost}]


def document(data: dict[str, Any], plants: int, backend: str, command: str, machine: str) -> dict[str, Any]:
    """The results file of a run."""
    import casadi

    from mpfc import __version__

    return {"title": "R3's perturbed plants with and without estimation",
            "summary": f"`benchmarks/estimation_r3.py`: R3's first {plants} plants of each problem (the same seeds, so "
                       f"the same gains, drift, delay and noise), {backend}, without estimation (R3's loop: the whole "
                       "state measured with noise) and with the EKF and an input disturbance measuring the positions "
                       "only (the robot's without its heading, the arm's joint angles, the table's axes).",
            "date": date.today().isoformat(), "machine": machine, "command": command,
            "versions": {"mpfc": __version__, "casadi": casadi.__version__, "python": platform.python_version()},
            "tables": tables(data, plants), "data": data}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=list(PROBLEMS))
    p.add_argument("--plants", type=int, default=50, help="R3's plants per problem (seeds 0, 1, ...)")
    p.add_argument("--backend", default="ipopt")
    p.add_argument("--loops", nargs="+", default=list(LOOPS), choices=list(LOOPS),
                   help="the loops to run (R3 and estimated always: the comparison)")
    p.add_argument("--blind-plants", type=int, default=None,
                   help="run estimated_blind on the first this many plants only (default: all)")
    p.add_argument("--out", default=None, help="write the results here (JSON)")
    p.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip(),
                   help="the machine, as the measurement file names it")
    p.add_argument("--render", default=None, help="only write --out from the data of this earlier output (JSON)")
    args = p.parse_args(argv)
    command = "python benchmarks/estimation_r3.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.render:
        old = json.loads(Path(args.render).read_text())
        n = len(next(iter(old["data"].values()))["R3"]["runs"])
        doc = document(old["data"], n, args.backend, old["command"], args.machine)
        Path(args.out).write_text(json.dumps({**doc, "date": old["date"]}, indent=1, default=float) + "\n")
        return 0
    if args.plants < 1:
        print(f"plants: expected >= 1, got {args.plants}", file=sys.stderr)
        return 2
    data: dict[str, Any] = {}
    for name in args.problems:
        key = PROBLEMS[name]
        duration = problem_file(key).duration
        chosen = {label: LOOPS[label] for label in LOOPS if label in {"R3", "estimated", *args.loops}}
        runs: dict[str, list[dict[str, Any]]] = {label: [] for label in chosen}
        for seed in range(args.plants):
            for label, (told, estimated) in chosen.items():
                if label == "estimated_blind" and args.blind_plants is not None and seed >= args.blind_plants:
                    continue
                r = _r3_run(key, args.backend, seed, duration, compensate=told, estimate=estimated)
                runs[label].append({"seed": seed, **{k: v for k, v in r.items() if k != "gain"}})
        data[name] = {label: {"summary": _summary(rs), "delay_0": _summary([r for r in rs if r.get("delay") == 0]),
                              "delay_1": _summary([r for r in rs if r.get("delay") == 1]), "runs": rs}
                      for label, rs in runs.items()}
        for label in chosen:
            s = data[name][label]["summary"]
            print(f"{name:13s} {label:16s} reached {s['reached']:3d}/{s['plants']}  crashes {s['crashes']}  "
                  f"silent {s['silent_violations']}  path error p50 {s['path_error_p50']:.3g} p95 "
                  f"{s['path_error_p95']:.3g} max {s['path_error_max']:.3g}  time to end {s['time_to_end_p50']}  "
                  f"feedback {s['feedback_ms_p50']:.3g} ms  estimator {s['estimator_ms_p50']:.3g} ms", flush=True)
        if args.out:  # after every problem: a run stopped early keeps the problems it finished
            Path(args.out).write_text(json.dumps(document(data, args.plants, args.backend, command, args.machine), indent=1,
                                                 default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
