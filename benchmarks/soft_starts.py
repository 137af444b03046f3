"""R2's starts outside the state bounds with soft state bounds, on ipopt, riccati and rti.

R2 of ``mpfc stress`` puts every 10th start of an example with state bounds outside them (one
bound exceeded by 5-30 % of its span). With hard bounds such a start is classified at step 0
(``infeasible_initial_state``); with soft ones (``SoftConstraints(state_bounds=W)``, an exact L1
penalty, :mod:`mpfc.problem.soft`) it is solved. This runs the same starts on each back-end:
ipopt (slacks as NLP variables), riccati and rti (slacks inside the Riccati interior point).
The riccati and rti controllers start as the exported C package does (``deploy.python_twin``:
the Gauss-Newton SQP from step 0, no IPOPT), so every step of their loops is their own. Per
back-end it prints how many starts were solved at step 0, how many loops came back inside
the bounds (the slack 0 within ``--inside``) and in how many steps, the step-0 slack, the
largest difference of the first input from IPOPT's, and the median feedback time of the loops'
steps with the soft bounds and of the same loops on the hard problem from the start clipped
into the bounds (the cost of the slacks)::

    python benchmarks/soft_starts.py --example two_link_arm --starts 1000 --out soft_starts.json
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import casadi
import numpy as np

import mpfc
from mpfc import deploy
from mpfc.control.soft_weight import suggest_soft_weights
from mpfc.problem.soft import SoftConstraints
from mpfc.stress.loops import problem_file
from mpfc.stress.r2_starts import OUTSIDE_STEPS, _r2_starts

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _controller(problem: mpfc.PathFollowingProblem, backend: str) -> mpfc.Controller:
    opts = mpfc.SolverOptions(backend=backend)
    return mpfc.Controller(problem, options=opts) if backend == "ipopt" else deploy.python_twin(problem, opts)


def _loop(ctl: mpfc.Controller, x0: np.ndarray, steps: int) -> mpfc.SimulationResult:
    return mpfc.simulate(ctl, x0, duration=steps * ctl.problem.dt, stop_at_end=False,
                         options=mpfc.SimulationOptions(settle_time=0.0))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--example", default="two_link_arm", help="an example with state bounds (examples/NAME.toml)")
    p.add_argument("--backends", nargs="+", default=["ipopt", "riccati", "rti"])
    p.add_argument("--starts", type=int, default=1000, help="R2's starts of which the outside ones run (every 10th)")
    p.add_argument("--seed", type=int, default=0, help="R2's seed (mpfc stress --seed)")
    p.add_argument("--weight", type=float, default=None,
                   help="the soft state bounds' L1 weight (default: suggest_soft_weights over x0 and R2's first 50 near starts)")
    p.add_argument("--steps", type=int, default=OUTSIDE_STEPS * 3, help="steps of each loop")
    p.add_argument("--inside", type=float, default=1e-6, help="a step is back inside when its slack is below this")
    p.add_argument("--out", default=None, help="write every loop's record here (JSON)")
    args = p.parse_args(argv)
    key = str(EXAMPLES / f"{args.example}.toml")
    pf = problem_file(key)
    hard = pf.path_following
    starts = _r2_starts(key, args.starts, args.seed)
    weight = args.weight if args.weight is not None else _default_weight(hard, [pf.x0] + [x for c, x in starts if c == "near"][:50])
    soft = dataclasses.replace(hard, soft=SoftConstraints(state_bounds=weight))
    m = hard.model
    outside = [(i, x) for i, (cat, x) in enumerate(starts) if cat == "outside"]
    if not outside:
        print(f"example: {args.example!r} has no state bounds (no start outside them)", file=sys.stderr)
        return 2
    print(f"{args.example}: {len(outside)} starts outside the state bounds, weight {weight:.4g}", flush=True)
    report: dict[str, list[dict[str, object]]] = {}
    table: list[list[object]] = []
    first_u: dict[int, np.ndarray] = {}
    for backend in args.backends:
        ctl_soft, ctl_hard = _controller(soft, backend), _controller(hard, backend)
        rows = []
        cpu = time.process_time()
        for i, x in outside:
            r = _loop(ctl_soft, x, args.steps)
            h = _loop(ctl_hard, np.clip(x, m.x_lb, m.x_ub), args.steps)
            slack = r.slack[:, list(r.slack_names).index("state_bounds")]
            back = np.flatnonzero(slack <= args.inside)
            ok = [s in ("success", "acceptable") for s in r.status]
            if backend == "ipopt":
                first_u[i] = r.u[0]
            du = float(np.abs(r.u[0] - first_u[i]).max()) if i in first_u else float("nan")
            rows.append({"i": i, "x0": x.tolist(), "status0": r.status[0], "solved0": bool(ok[0]),
                         "slack0": float(slack[0]), "back_inside_step": int(back[0]) if back.size else None,
                         "failed_steps": int(len(ok) - sum(ok)), "first_input_diff_to_ipopt": du,
                         "feedback_median_s": float(np.median(r.feedback_time[1:])),
                         "feedback_median_hard_s": float(np.median(h.feedback_time[1:])),
                         "hard_failed_steps": int(sum(s not in ("success", "acceptable") for s in h.status))})
        cpu = (time.process_time() - cpu) / len(outside)
        report[backend] = rows
        inside = [r["back_inside_step"] for r in rows if r["back_inside_step"] is not None]
        fs, fh = (np.median([r[k] for r in rows]) * 1e6 for k in ("feedback_median_s", "feedback_median_hard_s"))
        solved = [r for r in rows if r["solved0"]]  # the slack and the first input of a solved step 0
        table.append([backend, f"{len(solved)} / {len(rows)}", f"{len(inside)} / {len(rows)}",
                      float(np.median(inside)) if inside else None, sum(r["failed_steps"] for r in rows),
                      sum(r["hard_failed_steps"] for r in rows),
                      float(np.median([r["slack0"] for r in solved])) if solved else None,
                      max((r["first_input_diff_to_ipopt"] for r in solved), default=None) if backend != "ipopt" else None,
                      round(float(fs)), round(float(fh)),
                      round(float(np.median([r["feedback_median_s"] / r["feedback_median_hard_s"] for r in rows])), 2)])
        print(f"{backend:8s} solved at step 0 {sum(r['solved0'] for r in rows)}/{len(rows)}  back inside "
              f"{len(inside)}/{len(rows)} (median step {np.median(inside) if inside else float('nan'):.0f})  "
              f"failed steps {sum(r['failed_steps'] for r in rows)}  median slack0 "
              f"{table[-1][6] or float('nan'):.3g}  max |u0 - ipopt's| (solved) "
              f"{table[-1][7] or float('nan'):.1e}  feedback median "
              f"{fs:.0f} us soft / {fh:.0f} us hard (per start {table[-1][-1]:.2f}x)  CPU {cpu:.2f} s/start", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(_results(args, weight, len(outside), table, report), indent=1,
                                             default=float) + "\n")
    return 0


def _cpu() -> str:
    """The CPU's model name (Linux), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _default_weight(problem: mpfc.PathFollowingProblem, starts: list[np.ndarray]) -> float:
    """suggest_soft_weights' rule over the starts where the hard problem is feasible (the others left out)."""
    probe = dataclasses.replace(problem, soft=SoftConstraints(state_bounds=1.0))
    return suggest_soft_weights(probe, starts, skip_infeasible=True)["state_bounds"]


COLUMNS = ["back-end", "solved at step 0", "back inside", "median step back inside", "failed steps",
           "failed steps, hard problem from the clipped start", "median slack at step 0 (solved)",
           "largest first-input difference to IPOPT (solved)", "feedback median us, soft", "feedback median us, hard",
           "soft / hard, median per start"]


def _results(args: argparse.Namespace, weight: float, n: int, table: list[list[object]],
             report: dict[str, list[dict[str, object]]]) -> dict[str, object]:
    """The results file (benchmarks/results/*.json's shape) with every loop's record."""
    import mpfc as pkg

    return {
        "title": f"R2's starts outside the state bounds with soft bounds ({args.example})",
        "summary": (f"benchmarks/soft_starts.py: R2's {n} starts outside the state bounds of {args.example} (of "
                    f"{args.starts}, seed {args.seed}), SoftConstraints(state_bounds={weight:.4g}) (the weight rule "
                    "over x0 and R2's first 50 near starts), loops of "
                    f"{args.steps} steps; riccati and rti start as the exported C package (no IPOPT). The feedback "
                    "times are medians of the loops' steps with the soft bounds and of the same loops on the hard "
                    "problem from the start clipped into the bounds, in the same run."),
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.machine()}, {_cpu()}, {os.cpu_count()} cores",
        "command": "python benchmarks/soft_starts.py " + " ".join(sys.argv[1:]),
        "versions": {"mpfc": pkg.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "tables": [{"title": f"{n} starts outside the state bounds, per back-end",
                    "columns": [{"name": c} for c in COLUMNS], "rows": table}],
        "weight": weight,
        "loops": report,
    }


if __name__ == "__main__":
    sys.exit(main())
