"""The default back-end ``"auto"`` against IPOPT on the shipped examples that name no back-end.
A script, not a test.

For each example file: the path-following closed loop of the file (its ``x0``, ``duration``
and simulation settings) on IPOPT, on ``auto`` (what the file gets by default: ``riccati``
interpreted where it takes the problem) and on ``auto`` with ``compiled = true``; the build
time of the controller (the C build on first use, from an empty cache), the median and p95
step (solve) time, the path error max after the settle time and whether the run passed.
Writes ``benchmarks/results/backend_auto.json``::

    python benchmarks/backend_auto.py --examples agv_aisle xy_table designed_arc
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

import mpfc
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
OUT = Path(__file__).resolve().parent / "results" / "backend_auto.json"


def one(pf: config.ProblemFile, options: mpfc.SolverOptions, cache: str) -> dict[str, Any]:
    """One closed loop of the file with ``options`` (compiled code in ``cache``)."""
    options = dataclasses.replace(options, cache_dir=cache)
    t0 = time.perf_counter()
    scenario = Scenario(dataclasses.replace(pf, solver=options))
    r = scenario.run()
    total = time.perf_counter() - t0
    st = np.asarray(r.solve_time[1:], dtype=float) * 1e3  # step 0: the cold solve before the loop
    summary = r.summary()
    return {"backend": r.meta["backend"], "choice": r.meta["backend_choice"], "compiled": bool(r.meta["compiled"]),
            "build_and_loop_s": total, "loop_s": float(r.loop_time), "median_ms": float(np.median(st)),
            "p95_ms": float(np.percentile(st, 95)), "path_error_max": float(r.path_error_max),
            "passed": bool(summary["passed"]), "failed_steps": int(sum(s not in ("success", "acceptable") for s in r.status))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="+", default=["agv_aisle", "xy_table", "designed_arc"])
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    rows = []
    for name in args.examples:
        pf = config.load(EXAMPLES / f"{name}.toml")
        with tempfile.TemporaryDirectory(prefix="mpfc_auto_") as cache:  # an empty cache: the first use
            runs = {"ipopt": one(pf, pf.solver.with_backend("ipopt"), cache),
                    "auto": one(pf, pf.solver, cache),
                    "auto, compiled": one(pf, dataclasses.replace(pf.solver, compiled=True), cache)}
        base = runs["ipopt"]["median_ms"]
        for label, r in runs.items():
            rows.append([name, label, r["backend"] + (" compiled" if r["compiled"] else ""), round(r["build_and_loop_s"], 2),
                         round(r["median_ms"], 3), round(r["p95_ms"], 3), round(base / r["median_ms"], 1),
                         r["path_error_max"], r["passed"], r["failed_steps"]])
            print(json.dumps({"example": name, "run": label, **r}), flush=True)
    data = {
        "title": "The default back-end 'auto' against IPOPT on the examples that name no back-end",
        "summary": ("benchmarks/backend_auto.py: each example's path-following closed loop (the file's x0, duration "
                    "and settings) on IPOPT, on the default 'auto' (riccati, interpreted, where it takes every feature "
                    "of the problem) and on 'auto' with compiled = true, from an empty code cache (the build is the "
                    "first use's). Median and p95 of the step's solve time over the loop without step 0 (the cold "
                    "solve), the speed-up of the median against IPOPT's in the same run."),
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, 2 cores of a shared VM",
        "command": "python benchmarks/backend_auto.py --examples " + " ".join(args.examples),
        "versions": {"mpfc": mpfc.__version__, "casadi": ca.__version__, "python": platform.python_version()},
        "tables": [{
            "title": "Median step against IPOPT (same run)",
            "columns": [{"name": n} for n in ("example", "run", "back-end", "build + loop s", "median ms", "p95 ms",
                                               "IPOPT median / median", "path error max", "passed", "failed steps")],
            "rows": rows,
        }],
        "notes": ["The files that name IPOPT (robot, car_parking, two_link_arm) and those that name rti are not "
                  "measured: 'auto' does not change them."],
    }
    Path(args.out).write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
