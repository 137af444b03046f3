"""The stationarity tolerance and the iteration budget of ``riccati``'s steps on the robot, in Python. A script.

R2's robot starts (``mpfc.stress.r2_starts``, seed 0: the first ``--near`` near and ``--far``
far ones, no approach mode, R2's loop length) and the nominal loop of ``examples/robot.toml``,
run by ``riccati`` (compiled, the default cold start) with each ``TOL_DU:SQP/IPM`` of
``--configs`` (``SolverOptions.tol_du``; ``riccati.sqp_budget`` / ``ipm_budget``, ``none``: no
cap). Per configuration, as ``benchmarks/riccati_budget.py``'s Python rows: the starts that
reached the end, the nominal path error and the work of the warm steps (SQP and
interior-point iterations: median, p99, max). Writes ``benchmarks/results/riccati_tolerance.json``::

    python benchmarks/riccati_tolerance.py --configs 1e-4:none/500 1:none/500 1e-4:40/200 1:40/200
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import casadi

import mpfc
from mpfc.stress.durations import loop_duration

sys.path.insert(0, str(Path(__file__).resolve().parent))
from riccati_budget import c_row, python_row, starts  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _c_cell(r: dict[str, Any]) -> str:
    c = r.get("c_step_us")
    if not c:
        return "-"
    return (f"{c['median']:.1f} / {c['p99']:.1f} / {c['max']:.1f} ({r['c_steps']} steps; reached "
            f"{r['c_near_reached']} near, {r['c_far_reached']} far)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--near", type=int, default=10)
    ap.add_argument("--far", type=int, default=10)
    ap.add_argument("--configs", nargs="+", default=["1e-4:none/500", "1:none/500", "1e-4:40/200", "1:40/200"])
    ap.add_argument("--c", nargs="*", default=[], help="configurations whose C package also runs the starts")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "riccati_tolerance.json"))
    args = ap.parse_args()
    runs = starts(args.near, args.far)
    duration = loop_duration("robot").seconds
    rows = []
    for config in args.configs:
        tol_du, spec = config.split(":")
        t0 = time.perf_counter()
        row = python_row(spec, runs, duration, tol_du=float(tol_du))
        if config in args.c:  # the package's own clock around mpfc_feedback, every step after each loop's first
            row.update(c_row(spec, runs, duration, tol_du=float(tol_du)))
        row.update(tol_du=float(tol_du), seconds=round(time.perf_counter() - t0, 1))
        print(json.dumps(row), flush=True)
        rows.append(row)
    table = [[r["tol_du"], r["budget"], f"{r['near_reached']}/{args.near}", f"{r['far_reached']}/{args.far}",
              r["nominal_path_error"], r["warm_steps"], r["capped_steps"],
              f"{r['sqp']['median']:.0f} / {r['sqp']['p99']:.0f} / {r['sqp']['max']:.0f}",
              f"{r['ipm']['median']:.0f} / {r['ipm']['p99']:.0f} / {r['ipm']['max']:.0f}",
              _c_cell(r)] for r in rows]
    doc = {
        "title": "The stationarity tolerance and the iteration budget of riccati's steps on the robot",
        "summary": f"R2's robot starts (seed 0, the first {args.near} near and {args.far} far ones, no approach mode, "
                   f"{duration:.0f} s loops) and the nominal loop of examples/robot.toml with riccati (compiled, the "
                   "default cold start) for each stationarity tolerance tol_du and budget (SQP iterations / "
                   "interior-point iterations per step; none: no cap). The nominal loop's hardest steps (the turn "
                   "onto the path) converge linearly (Gauss-Newton on nonzero residuals), so the tolerance decides "
                   "how many SQP iterations they take.",
        "date": datetime.date.today().isoformat(),
        "machine": f"2-core shared {platform.machine()} VM (other jobs beside it)",
        "command": "python benchmarks/riccati_tolerance.py " + " ".join(sys.argv[1:]),
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "tables": [{
            "title": "Tolerance and budget: reach rates, nominal path error, work per warm step (median / p99 / max)",
            "columns": [{"name": "tol_du", "format": ".0e"}, {"name": "budget (SQP/IPM)"},
                        {"name": "near starts reached"}, {"name": "far starts reached"},
                        {"name": "nominal path error max", "format": ".4e"}, {"name": "warm steps"},
                        {"name": "steps at the budget"}, {"name": "SQP iterations"},
                        {"name": "interior-point iterations"}, {"name": "C step, us (median / p99 / max)"}],
            "rows": table,
        }],
        "raw": rows,
    }
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
