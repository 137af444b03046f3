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
import json
import sys
import time
from pathlib import Path

import numpy as np

import mpfc
from mpfc import deploy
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
    p.add_argument("--weight", type=float, default=1e4, help="the soft state bounds' L1 weight")
    p.add_argument("--steps", type=int, default=OUTSIDE_STEPS * 3, help="steps of each loop")
    p.add_argument("--inside", type=float, default=1e-6, help="a step is back inside when its slack is below this")
    p.add_argument("--out", default=None, help="write every loop's record here (JSON)")
    args = p.parse_args(argv)
    key = str(EXAMPLES / f"{args.example}.toml")
    pf = problem_file(key)
    hard = pf.path_following
    soft = dataclasses.replace(hard, soft=SoftConstraints(state_bounds=args.weight))
    m = hard.model
    outside = [(i, x) for i, (cat, x) in enumerate(_r2_starts(key, args.starts, args.seed)) if cat == "outside"]
    if not outside:
        print(f"example: {args.example!r} has no state bounds (no start outside them)", file=sys.stderr)
        return 2
    report: dict[str, list[dict[str, object]]] = {}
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
        print(f"{backend:8s} solved at step 0 {sum(r['solved0'] for r in rows)}/{len(rows)}  back inside "
              f"{len(inside)}/{len(rows)} (median step {np.median(inside) if inside else float('nan'):.0f})  "
              f"failed steps {sum(r['failed_steps'] for r in rows)}  median slack0 "
              f"{np.median([r['slack0'] for r in rows]):.3g}  max |u0 - ipopt's| "
              f"{max((r['first_input_diff_to_ipopt'] for r in rows), default=float('nan')):.1e}  feedback median "
              f"{fs:.0f} us soft / {fh:.0f} us hard ({fs / fh:.2f}x)  CPU {cpu:.2f} s/start", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"example": args.example, "weight": args.weight, "steps": args.steps,
                                              "starts": args.starts, "seed": args.seed, "loops": report},
                                             indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
