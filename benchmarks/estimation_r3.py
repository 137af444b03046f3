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
import time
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=list(PROBLEMS))
    p.add_argument("--plants", type=int, default=50, help="R3's plants per problem (seeds 0, 1, ...)")
    p.add_argument("--backend", default="ipopt")
    p.add_argument("--out", default=None, help="write the results here (JSON)")
    args = p.parse_args(argv)
    if args.plants < 1:
        print(f"plants: expected >= 1, got {args.plants}", file=sys.stderr)
        return 2
    data: dict[str, Any] = {}
    for name in args.problems:
        key = PROBLEMS[name]
        duration = problem_file(key).duration
        runs: dict[str, list[dict[str, Any]]] = {label: [] for label in LOOPS}
        for seed in range(args.plants):
            for label, (told, estimated) in LOOPS.items():
                r = _r3_run(key, args.backend, seed, duration, compensate=told, estimate=estimated)
                runs[label].append({"seed": seed, **{k: v for k, v in r.items() if k != "gain"}})
        data[name] = {label: {"summary": _summary(rs), "delay_0": _summary([r for r in rs if r.get("delay") == 0]),
                              "delay_1": _summary([r for r in rs if r.get("delay") == 1]), "runs": rs}
                      for label, rs in runs.items()}
        for label in LOOPS:
            s = data[name][label]["summary"]
            print(f"{name:13s} {label:16s} reached {s['reached']:3d}/{args.plants}  crashes {s['crashes']}  "
                  f"silent {s['silent_violations']}  path error p50 {s['path_error_p50']:.3g} p95 "
                  f"{s['path_error_p95']:.3g} max {s['path_error_max']:.3g}  time to end {s['time_to_end_p50']}  "
                  f"feedback {s['feedback_ms_p50']:.3g} ms  estimator {s['estimator_ms_p50']:.3g} ms", flush=True)
    if args.out:
        import casadi

        from mpfc import __version__

        out = {"title": "R3's perturbed plants with and without estimation",
               "summary": f"benchmarks/estimation_r3.py: R3's first {args.plants} plants of each problem (the same seeds), "
                          f"{args.backend}, without estimation (R3's loop) and with the EKF and an input disturbance "
                          "measuring positions only, told the delay and blind to it.",
               "date": date.today().isoformat(), "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
               "command": "python benchmarks/estimation_r3.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "versions": {"mpfc": __version__, "casadi": casadi.__version__, "python": platform.python_version()},
               "seconds": time.process_time(), "data": data}
        Path(args.out).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
