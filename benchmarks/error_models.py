"""The two error models side by side on the example problem files. A script, not a test.

For each example, the path-following problem of the file is run twice on the nominal plant,
with ``error_model = "projection"`` (the paper: theta(t_k) by the projection (8a)) and
``"contouring"`` (lag/contour errors at a free theta carried from the previous prediction).
The path error is the distance of the plant's output from the path (mpfc's projector, the
same measure for both), after the file's settle time; the time per step is the median wall
time of the solve, and, separately, of the projection (contouring does not project). Run::

    .venv/bin/python benchmarks/error_models.py [--examples robot car_parking ...] [--rounds 2] [--out out/error_models.json]

and it prints a Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import mpfc
from mpfc.files import problem_file as config

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
DEFAULT = ("robot", "car_parking", "xy_table", "two_link_arm", "race_track", "agv_aisle", "xy_table_feed")


def measure(stem: str, model: str) -> dict[str, float | str | None]:
    """One closed loop of the example ``stem`` with error model ``model``."""
    pf = config.load(EXAMPLES / f"{stem}.toml")
    prob = dataclasses.replace(pf.path_following, error_model=model)
    ctl = mpfc.Controller(prob, options=pf.solver, projection=pf.projection)
    r = mpfc.simulate(ctl, pf.x0, duration=pf.duration, stop_at_end=pf.stop_at_end, options=mpfc.SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance))
    # the projection's own cost per step, timed apart (it runs before each solve for "projection")
    proj = ctl.projector
    ys = [pf.model.output_of(x)[list(proj.indices)] for x in r.x]
    t0 = time.perf_counter()
    prev = None
    for y in ys:
        prev = proj.project(y, prev)
    proj_ms = (time.perf_counter() - t0) / max(len(ys), 1) * 1e3
    return {
        "example": stem, "error_model": model, "path_error_max": r.path_error_max, "path_error_mean": r.path_error_mean,
        "lateral_error_max": r.lateral_error_max, "lag_error_max": float(np.nanmax(np.abs(r.lag_error))),
        "time_to_end": r.time_to_end, "solve_ms_median": float(np.median(r.solve_time) * 1e3),
        "projection_ms": proj_ms if model == "projection" else 0.0, "iterations_median": float(np.median(r.iterations)),
        "steps": r.steps, "success": r.success,
        "status": json.dumps(r.status_counts),
    }


def main() -> None:
    """Run the examples with both error models and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="*", default=list(DEFAULT))
    ap.add_argument("--rounds", type=int, default=1,
                    help="closed loops per model, in alternating order (P C, C P, ...); the solve time is the median "
                         "of the rounds' medians (the loops are deterministic: the errors are the same)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    for stem in args.examples:
        runs: dict[str, list[dict]] = {"projection": [], "contouring": []}
        for k in range(args.rounds):
            for model in ("projection", "contouring") if k % 2 == 0 else ("contouring", "projection"):
                runs[model].append(measure(stem, model))
                print(json.dumps(runs[model][-1]), flush=True)
        for model in ("projection", "contouring"):
            row = dict(runs[model][0])
            for key in ("solve_ms_median", "projection_ms"):
                row[key] = float(np.median([r[key] for r in runs[model]]))
            row["rounds"] = len(runs[model])
            rows.append(row)
    print()
    print("| example | error model | path error max | mean | time to end (s) | solve ms (median) | iterations (median) "
          "| projection ms | ok |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        tte = "-" if r["time_to_end"] is None else f"{r['time_to_end']:.1f}"
        print(f"| {r['example']} | {r['error_model']} | {r['path_error_max']:.3g} | {r['path_error_mean']:.3g} | {tte} "
              f"| {r['solve_ms_median']:.1f} | {r['iterations_median']:.0f} | {r['projection_ms']:.2f} | {'yes' if r['success'] else r['status']} |")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
