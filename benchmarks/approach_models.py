"""Output-space car-like models with and without the approach mode's connecting curve.

The two user-written examples ``examples/unicycle_output.toml`` (a unicycle on a closed
lemniscate) and ``examples/bicycle_output.toml`` (a kinematic bicycle on a winding road) follow
paths in their output space (x, y). Their ``[approach]`` table asks for ``kind = "connect"``:
once the paper's MPFC stalls, the approach controller follows a curve from the position, leaving
along the heading, onto the path ahead (:mod:`mpfc.control.approach`). Each start runs twice in one
process (the mode off, then on) and the counts are those of ``benchmarks/robot_approach.py``:
starts that reached the end, reported stalls, and ``worse`` (reached without the mode, missed with
it: the figure that must be 0).

Each loop lasts what ``mpfc stress`` gives R2's starts (3 times the timing law's fastest lap
along the whole path, plus the settle time) and stops at the path's end. Starts: a point of the
path at a uniformly drawn theta, the position ``near`` 0-0.5 m or ``far`` 2-4 m from it in a
uniformly drawn direction, the heading uniform in (-pi, pi], the other states those of the
file's x0; start i of a set has its own generator ``default_rng([seed, 7, i, 0 near / 1 far])``.
The loops run on a process pool.

::

    python benchmarks/approach_models.py --near 300 --far 300 --workers 2 \\
        --results benchmarks/results/approach_models.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from robot_approach import counts

ROOT = Path(__file__).resolve().parent.parent
#: name -> (problem file, state indices of the position, of the heading)
EXAMPLES = {
    "unicycle_output": (ROOT / "examples" / "unicycle_output.toml", (0, 1), 2),
    "bicycle_output": (ROOT / "examples" / "bicycle_output.toml", (0, 1), 2),
}
RADII = {"near": (0.0, 0.5), "far": (2.0, 4.0)}


def starts(name: str, cat: str, n: int, seed: int) -> list[tuple[int, np.ndarray, float]]:
    """The first ``n`` starts of set ``cat`` of example ``name``: (index, x0, the path's theta it was drawn at)."""
    from mpfc.stress import loops

    file, pos, heading = EXAMPLES[name]
    pf = loops.problem_file(str(file))
    path = pf.path_following.path
    out = []
    for i in range(n):
        rng = np.random.default_rng([seed, 7, i, 0 if cat == "near" else 1])
        th = rng.uniform(path.theta_start, path.theta_end)
        p = np.asarray(path(th), dtype=float).ravel()[:2]
        ang, r = rng.uniform(-math.pi, math.pi), rng.uniform(*RADII[cat])
        x = np.array(pf.x0, dtype=float)
        x[list(pos)] = p + r * np.array([math.cos(ang), math.sin(ang)])
        x[heading] = rng.uniform(-math.pi, math.pi)
        out.append((i, x, float(th)))
    return out


def run(job: tuple[str, str, float, int, list[float]]) -> dict[str, Any]:
    """One start with the mode off and on (in a worker process; its controllers are cached)."""
    from mpfc.stress import loops
    from mpfc.stress.durations import loop_duration

    name, backend, theta, i, x0 = job
    key = str(EXAMPLES[name][0])
    duration = loop_duration(key).seconds  # as mpfc stress: 3 x the timing law's fastest lap + settle
    rec: dict[str, Any] = {"i": i, "x0": np.round(x0, 6).tolist(), "duration_s": duration}
    for mode in ("off", "on"):
        ap = loops.approach(key, backend) if mode == "on" else None
        ctl = loops.controller(key, backend) if ap is None else ap.nominal
        cpu = time.process_time()
        r = loops.run_loop(key, ctl, np.asarray(x0), duration, approach=ap)
        rec[mode] = {"reached": r.time_to_end is not None, "time_to_end": r.time_to_end, "stalled_at": r.stalled_at,
                     "approach_steps": int(r.approach.sum()),
                     "path_error_last": float(r.path_error[-1]), "cpu_s": time.process_time() - cpu}
    return rec


def results_file(report: dict[str, Any], command: str, machine: str) -> dict[str, Any]:
    """The measurement file the docs render."""
    import casadi

    import mpfc

    def median(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    rows = [[name, backend, cat, c["starts"], c["duration_s"], f"{c['reached_off']} / {c['reached_on']}",
             f"{100 * c['reached_on'] / max(c['starts'], 1):.1f}", len(c["worse"]),
             f"{c['stalled_off']} / {c['stalled_on']}", c["missed_unreported_off"],
             f"{median(c['median_time_to_end_off'])} / {median(c['median_time_to_end_on'])}"]
            for name, by_backend in report.items() for backend, by_cat in by_backend.items()
            for cat, c in by_cat.items()]
    columns = ["example", "back-end", "starts", "runs", "median duration s", "reached the end (without / with)",
               "reached with the mode %", "reached without, missed with", "reported stalled (without / with)",
               "missed without the mode and not reported", "median time to the end s (without / with)"]
    return {
        "title": "The approach mode's connecting curve on output-space car-like models",
        "summary": "benchmarks/approach_models.py: the user-written examples unicycle_output and bicycle_output, "
                   "each start run twice in one process, the paper's MPFC alone and with the file's [approach] "
                   "(kind = \"connect\", heading = 2).",
        "date": datetime.date.today().isoformat(),
        "machine": machine,
        "command": command,
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "tables": [{"title": "Starts that reached the path's end without / with the approach mode",
                    "columns": [{"name": c} for c in columns], "rows": rows}],
        "loops": {name: {b: {cat: {"worse": c["worse"], "better": c["better"]} for cat, c in by_cat.items()}
                         for b, by_cat in by_backend.items()} for name, by_backend in report.items()},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--examples", nargs="+", default=list(EXAMPLES), choices=list(EXAMPLES))
    p.add_argument("--backends", nargs="+", default=["rti"])
    p.add_argument("--near", type=int, default=30)
    p.add_argument("--far", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--results", default=None, help="write the measurement file the docs render here (JSON)")
    p.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip())
    args = p.parse_args(argv)
    if min(args.near, args.far) < 0 or args.workers < 1:
        print(f"near, far, workers: expected counts >= 0 and workers >= 1, got {args.near}, {args.far}, "
              f"{args.workers}", file=sys.stderr)
        return 2
    report: dict[str, Any] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for name in args.examples:
            for backend in args.backends:
                for cat, n in (("near", args.near), ("far", args.far)):
                    jobs = [(name, backend, th, i, x.tolist()) for i, x, th in starts(name, cat, n, args.seed)]
                    rows = list(pool.map(run, jobs, chunksize=max(1, len(jobs) // (4 * args.workers))))
                    c = counts(rows, float(np.median([r["duration_s"] for r in rows])) if rows else 0.0)
                    c["missed_unreported_off"] = sum(not r["off"]["reached"] and r["off"]["stalled_at"] is None
                                                     for r in rows)
                    report.setdefault(name, {}).setdefault(backend, {})[cat] = c
                    print(f"{name} {backend} {cat}: {c['starts']} starts, reached {c['reached_off']} without / "
                          f"{c['reached_on']} with; stalls {c['stalled_off']} / {c['stalled_on']}; missed and not "
                          f"reported without: {c['missed_unreported_off']}; worse {c['worse']}", flush=True)
    if args.results:
        command = "python benchmarks/approach_models.py " + " ".join(sys.argv[1:] if argv is None else argv)
        Path(args.results).write_text(json.dumps(results_file(report, command, args.machine), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
