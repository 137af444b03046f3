"""The iteration budget of ``riccati``'s steps on the robot: reach rates, path error, work, C times. A script.

R2's robot starts (``mpfc.stress.r2_starts``, seed 0: near ones within 0.5 m of the path,
far ones 2-6 m away with any heading; no approach mode) run by ``riccati`` (compiled) with
each budget of ``--budgets`` (``none``: uncapped; ``SQP/IPM``: ``sqp_budget`` and
``ipm_budget``), each loop as long as R2's, and the nominal loop of ``examples/robot.toml``.
Per budget: the starts that reached the end, the nominal path error, and the work of the warm
steps (SQP and interior-point iterations: median, p99, max). With ``--c`` the exported
package of each budget runs the same starts (its own clock around ``mpfc_feedback``, every
step after each loop's first): median, p99 and max of its steps. Writes
``benchmarks/results/riccati_budget.json``::

    python benchmarks/riccati_budget.py --near 10 --far 10 --budgets none 200/500 100/300 20/80 --c
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import casadi
import numpy as np

import mpfc
from mpfc import deploy
from mpfc.solvers import RiccatiSettings
from mpfc.stress import loops
from mpfc.stress.durations import loop_duration
from mpfc.stress.r2_starts import _r2_starts

ROOT = Path(__file__).resolve().parent.parent


def budget_options(spec: str, compiled: bool) -> mpfc.SolverOptions:
    """``riccati`` with the budget ``spec`` (``none`` or ``SQP/IPM``; ``ipopt:`` before it: the
    cold starts by IPOPT)."""
    cold = "ipopt" if spec.startswith("ipopt:") else None
    spec = spec.removeprefix("ipopt:")
    sqp, ipm = (None, None) if spec == "none" else _budget(spec)
    return mpfc.SolverOptions(backend="riccati", compiled=compiled,
                              riccati=RiccatiSettings(sqp_budget=sqp, ipm_budget=ipm, cold_start=cold))


class Work:
    """Wraps a riccati back-end's warm ``solve``: SQP and interior-point iterations per step."""

    def __init__(self, ctl: mpfc.Controller) -> None:
        self.steps: list[tuple[int, int]] = []
        backend = ctl.backend
        solve = backend.solve

        def counted(*args: Any) -> Any:
            n0 = len(backend.ipm_iterations_used)
            out = solve(*args)
            self.steps.append((out.iterations, int(sum(backend.ipm_iterations_used[n0:]))))
            return out

        backend.solve = counted  # type: ignore[method-assign]


def quantiles(v: Any) -> dict[str, float]:
    a = np.asarray(v, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.quantile(a, 0.99)), "max": float(a.max())}


def starts(near: int, far: int) -> list[tuple[str, np.ndarray]]:
    """The first ``near`` near and ``far`` far starts of R2's robot stream (seed 0)."""
    n = 10 * max(far, (near + 7) // 8) + 10
    all_ = [(c, x) for c, x in _r2_starts("robot", n, 0) if c in ("near", "far")]
    return [s for s in all_ if s[0] == "near"][:near] + [s for s in all_ if s[0] == "far"][:far]


def _with_tol_du(options: mpfc.SolverOptions, tol_du: float | None) -> mpfc.SolverOptions:
    """``options`` with the stationarity tolerance ``tol_du`` (``None``: as they are)."""
    return options if tol_du is None else replace(options, tol_du=tol_du)


def python_row(spec: str, runs: list[tuple[str, np.ndarray]], duration: float, tol_du: float | None = None
               ) -> dict[str, Any]:
    """The Python row of budget ``spec`` (and ``tol_du``, default SolverOptions')."""
    pf = loops.problem_file("robot")
    options = _with_tol_du(budget_options(spec, True), tol_du)
    ctl = mpfc.Controller(pf.path_following, options=options, projection=pf.projection,
                          policy=pf.policy)
    work = Work(ctl)
    reached = {"near": 0, "far": 0}
    for cat, x0 in runs:
        r = loops.run_loop("robot", ctl, x0, duration)
        reached[cat] += r.time_to_end is not None
    nominal = mpfc.simulate(ctl, pf.x0, duration=pf.duration, stop_at_end=pf.stop_at_end,
                            options=mpfc.SimulationOptions(settle_time=pf.settle_time))
    sqp, ipm = zip(*work.steps, strict=True)
    return {"budget": spec, "near_reached": reached["near"], "far_reached": reached["far"],
            "nominal_path_error": float(nominal.path_error_max), "warm_steps": len(sqp),
            "sqp": quantiles(sqp), "ipm": quantiles(ipm),
            "capped_steps": int(sum(1 for s, i in work.steps if _capped(spec, s, i)))}


def _budget(spec: str) -> tuple[int | None, int | None]:
    """``SQP/IPM`` as numbers (``none`` for either: no cap)."""
    s, i = (None if v == "none" else int(v) for v in spec.split("/"))
    return s, i


def _capped(spec: str, sqp: int, ipm: int) -> bool:
    spec = spec.removeprefix("ipopt:")
    if spec == "none":
        return False
    s, i = _budget(spec)
    return (s is not None and sqp >= s) or (i is not None and ipm >= i)


def c_row(spec: str, runs: list[tuple[str, np.ndarray]], duration: float, tol_du: float | None = None
          ) -> dict[str, Any]:
    """The C package's row of budget ``spec`` (and ``tol_du``, default SolverOptions')."""
    pf = loops.problem_file("robot")
    options = _with_tol_du(budget_options(spec, False), tol_du)
    py = mpfc.Controller(pf.path_following, options=options, projection=pf.projection, policy=pf.policy)
    times: list[float] = []
    reached = {"near": 0, "far": 0}
    with tempfile.TemporaryDirectory() as tmp:
        deploy.export(py, tmp)
        cc = deploy.load(tmp, pf.path_following, options=options)
        for cat, x0 in runs:
            r = loops.run_loop("robot", cc, x0, duration)
            reached[cat] += r.time_to_end is not None
            times.extend(1e6 * np.asarray(r.feedback_time[1:], dtype=float))
    return {"budget": spec, "c_steps": len(times), "c_near_reached": reached["near"], "c_far_reached": reached["far"],
            "c_step_us": quantiles(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--near", type=int, default=30)
    ap.add_argument("--far", type=int, default=30)
    ap.add_argument("--budgets", nargs="+", default=["none", "200/500"])
    ap.add_argument("--c", action="store_true", help="also the exported package's step times")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "riccati_budget.json"))
    args = ap.parse_args()
    runs = starts(args.near, args.far)
    duration = loop_duration("robot").seconds
    rows = []
    for spec in args.budgets:
        t0 = time.perf_counter()
        row = python_row(spec, runs, duration)
        if args.c:
            row.update(c_row(spec, runs, duration))
        row["seconds"] = round(time.perf_counter() - t0, 1)
        print(json.dumps(row), flush=True)
        rows.append(row)
    write(args, rows, duration)


def write(args: Any, rows: list[dict[str, Any]], duration: float) -> None:
    table = []
    for r in rows:
        c = r.get("c_step_us", {})
        table.append([r["budget"], f"{r['near_reached']}/{args.near}", f"{r['far_reached']}/{args.far}",
                      r["nominal_path_error"], r["warm_steps"], r["capped_steps"],
                      f"{r['sqp']['median']:.0f} / {r['sqp']['p99']:.0f} / {r['sqp']['max']:.0f}",
                      f"{r['ipm']['median']:.0f} / {r['ipm']['p99']:.0f} / {r['ipm']['max']:.0f}",
                      f"{c.get('median', float('nan')):.1f} / {c.get('p99', float('nan')):.1f} / "
                      f"{c.get('max', float('nan')):.1f}" if c else "-",
                      r.get("c_steps", 0)])
    doc = {
        "title": "The iteration budget of riccati's steps on the robot",
        "summary": f"R2's robot starts (seed 0, the first {args.near} near and {args.far} far ones, no approach mode, "
                   f"{duration:.0f} s loops) with riccati (compiled, the package's cold start) under each budget "
                   "(SQP iterations / interior-point iterations per step; none: uncapped), and the nominal loop of "
                   "examples/robot.toml. With the C package: its own clock around mpfc_feedback over the same loops, "
                   "every step after each loop's first.",
        "date": datetime.date.today().isoformat(),
        "machine": f"2-core shared {platform.machine()} VM (other jobs beside it)",
        "command": "python benchmarks/riccati_budget.py " + " ".join(sys.argv[1:]),
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "build": "C package: runtime -std=c99 -O2; generated code -O2 -march=native -ffp-contract=off",
        "tables": [{
            "title": "Budgets: reach rates, nominal path error, work per warm step (median / p99 / max), C step times",
            "columns": [{"name": "budget (SQP/IPM)"}, {"name": "near starts reached"}, {"name": "far starts reached"},
                        {"name": "nominal path error max", "format": ".3e"}, {"name": "warm steps"},
                        {"name": "steps at the budget"}, {"name": "SQP iterations"},
                        {"name": "interior-point iterations"}, {"name": "C step, us"}, {"name": "C steps"}],
            "rows": table,
        }],
        "raw": rows,
    }
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
