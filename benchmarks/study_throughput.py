"""Study throughput: closed loops per minute on the paper's robot (rti, compiled), by executor.

    .venv/bin/python benchmarks/study_throughput.py --runs 200 --out out/study_bench.json
    .venv/bin/python benchmarks/study_throughput.py --runs 200 --big 2000   # also a 2,000-run pool study

Every executor runs the same cases: the robot of examples/robot.toml (150 steps, N = 20,
rti with compiled code from the cache) from initial states drawn around x0. Serial runs in
this process; "process" is the local pool with 2 children; "dask" a LocalCluster of 2
workers (one thread each), started before its clock starts. For each it reports runs per
minute (wall time from the first submission to the last row) and the per-run parts:
start-up of a worker (a fresh interpreter importing mpfc), the controller build (the first
run of a worker: loading the compiled code; later runs find it in the worker's cache),
the closed loop itself (``loop_s``: controller and plant), the rest of a run in the worker
(metrics, envelope: ``run_s - loop_s``) and the transfer / scheduling (``wall_s - run_s``).
With ``--big N`` it also times an N-run study on the pool and extrapolates to 10,000 runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from mpfc import study

ROBOT = Path(__file__).resolve().parent.parent / "examples" / "robot.toml"
FIXED = {"solver.backend": "rti", "solver.compiled": True}


def cases(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{**FIXED, "simulation.x0": [float(-3.0 + rng.uniform(-0.2, 0.2)), float(0.3 + rng.normal(0, 0.1)),
                                        float(rng.uniform(-0.3, 0.3))]} for _ in range(n)]


def _med(rows: list[dict], key: str) -> float:
    v = np.asarray([r[key] for r in rows], dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def measure(executor: str, todo: list[dict], workers: int) -> dict:
    runs = study.run_cases(ROBOT, todo, executor=executor, workers=workers, progress=False)
    rows = runs.rows
    ok = [r for r in rows if r["status"] == "ok"]
    wall = runs.meta["wall_s"]
    first = sorted(r["build_s"] for r in ok)[-min(workers, len(ok)):]
    return {
        "executor": executor, "workers": workers, "runs": len(rows), "ok": len(ok), "wall_s": wall,
        "runs_per_min": 60 * len(rows) / wall,
        "startup_s_median": float(np.median(runs.meta["startup_s"])) if runs.meta["startup_s"] else 0.0,
        "build_s_first": float(np.median(first)) if first else float("nan"),
        "build_s_cached": _med(ok[workers:], "build_s"),
        "loop_s_median": _med(ok, "loop_s"),
        "rest_of_run_s_median": float(np.median([r["run_s"] - r["loop_s"] - r["build_s"] for r in ok])),
        "transfer_s_median": float(np.median([r["wall_s"] - r["run_s"] for r in ok])) if executor != "serial" else 0.0,
        "path_error_max_p95": float(np.quantile([r["path_error_max"] for r in ok], 0.95)),
    }


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per executor (default 200)")
    ap.add_argument("--serial-runs", type=int, default=None, help="runs of the serial baseline (default: --runs)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--executors", nargs="+", default=["serial", "process", "dask"])
    ap.add_argument("--big", type=int, default=0, help="also time a study of this many runs on the pool")
    ap.add_argument("--out", default="out/study_bench.json")
    args = ap.parse_args(argv)
    # warm the compiled-code cache so that no executor pays the compilation
    study.run_cases(ROBOT, [{**FIXED, "simulation.duration": 0.2}], executor="serial")
    todo = cases(args.runs)
    results = []
    for ex in args.executors:
        n = args.serial_runs if ex == "serial" and args.serial_runs else args.runs
        load0 = _load()
        r = measure(ex, todo[:n], 1 if ex == "serial" else args.workers)
        r["load_before"], r["load_after"] = load0, _load()
        results.append(r)
        print(json.dumps(r), flush=True)
    by = {r["executor"]: r for r in results}
    ratios = {}
    if "serial" in by and "process" in by:
        ratios["process_over_serial"] = by["process"]["runs_per_min"] / by["serial"]["runs_per_min"]
    if "dask" in by and "process" in by:
        ratios["dask_over_process"] = by["dask"]["runs_per_min"] / by["process"]["runs_per_min"]
    big = None
    if args.big:
        load0 = _load()
        r = measure("process", cases(args.big, seed=1), args.workers)
        big = {**r, "load_before": load0, "load_after": _load(),
               "extrapolated_10000_min": 10000 / r["runs_per_min"]}
        print(json.dumps(big), flush=True)
    out = {"machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                       "python": platform.python_version()},
           "time": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "results": results, "ratios": ratios, "big": big}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(ratios))
    print("| executor | workers | runs | runs/min | closed loop s | rest of run s | transfer s | start-up s | build s (first / cached) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results + ([big] if big else []):
        print(f"| {r['executor']} | {r['workers']} | {r['runs']} | {r['runs_per_min']:.0f} | {r['loop_s_median']:.3f} | "
              f"{r['rest_of_run_s_median']:.3f} | {r['transfer_s_median']:.4f} | {r['startup_s_median']:.2f} | "
              f"{r['build_s_first']:.2f} / {r['build_s_cached']:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
