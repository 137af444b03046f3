"""The two-link arm's far starts of R2 with and without the joint-space approach mode.

R2 of ``mpfc stress`` starts the arm (examples/two_link_arm.toml) at 1,000 random states; every
10th is far (joint angles spread by 0.3 of their range). Some far starts stall against the joint
limits: from q1 near its limit pi the short way round to the path is blocked and the 1.5 s
horizon does not see the long way. This runs R2's far starts (the same seeds) twice in one run,
the paper's MPFC alone and with ``ApproachMode(joints=(0, 1))`` (:mod:`mpfc.control.approach`), and
prints per back-end how many of the viable starts reached the path's end, how many were
reported stalled, and the median time to the end; ``--out`` writes every loop's record::

    python benchmarks/joint_approach.py --backends ipopt riccati rti --out joint_approach.json

With the approach, the paper's MPFC runs first and the approach starts once its loop stalls, so
a loop the paper's MPFC brings to the end is the same loop; ``--duration 20`` shows what the
stalled starts need beyond R2's 10 s (a swing of ~4.7 rad at the joints' rate and acceleration
bounds takes ~7 s).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mpfc.control.approach import Approach, ApproachMode
from mpfc.stress.loops import controller, problem_file, run_loop
from mpfc.stress.r2_starts import _r2_starts, _viable

ARM = str(Path(__file__).resolve().parents[1] / "examples" / "two_link_arm.toml")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backends", nargs="+", default=["ipopt", "riccati", "rti"])
    p.add_argument("--starts", type=int, default=1000, help="R2's starts of which the far ones run (every 10th)")
    p.add_argument("--seed", type=int, default=0, help="R2's seed (mpfc stress --seed)")
    p.add_argument("--duration", type=float, default=None, help="each loop's duration (s; default R2's, the example's 10 s)")
    p.add_argument("--out", default=None, help="write every loop's record here (JSON)")
    args = p.parse_args(argv)
    if args.starts < 9:
        print(f"starts: expected >= 9 (the first far start is the 9th), got {args.starts}", file=sys.stderr)
        return 2
    s = problem_file(ARM)
    duration = s.duration if args.duration is None else args.duration
    if not duration > 0:
        print(f"duration: expected a positive number of seconds, got {duration}", file=sys.stderr)
        return 2
    far = [(i, x) for i, (cat, x) in enumerate(_r2_starts(ARM, args.starts, args.seed)) if cat == "far"]
    viable = {i: _viable(ARM, "far", x, duration) for i, x in far}
    report: dict[str, dict[str, list[dict[str, object]]]] = {}
    for backend in args.backends:
        nominal = controller(ARM, backend)
        modes = {"off": None, "joints": Approach(nominal, ApproachMode(joints=(0, 1)))}
        report[backend] = {}
        for label, approach in modes.items():
            rows = []
            cpu = time.process_time()
            for i, x in far:
                r = run_loop(ARM, nominal, x, duration, approach=approach)
                rows.append({"i": i, "viable": viable[i], "reached": r.time_to_end is not None,
                             "time_to_end": r.time_to_end, "stalled": r.stalled_at is not None,
                             "approach_steps": int(r.approach.sum()), "path_error_last": float(r.path_error[-1]),
                             "failed_steps": int(sum(v not in ("success", "acceptable") for v in r.status)),
                             "violations": len(r.violations)})
            cpu = (time.process_time() - cpu) / len(far)
            report[backend][label] = rows
            ok = [r for r in rows if r["viable"]]
            ends = [r["time_to_end"] for r in ok if r["reached"]]
            print(f"{backend:8s} {label:7s} viable far starts reached the end {sum(r['reached'] for r in ok)}/{len(ok)}"
                  f"  stalled {sum(r['stalled'] for r in ok)}  missed, on the path (error < 1 mm) at the run's end "
                  f"{sum(not r['reached'] and r['path_error_last'] < 1e-3 for r in ok)}  median time to the end "
                  f"{np.median(ends) if ends else float('nan'):.1f} s  failed steps {sum(r['failed_steps'] for r in ok)}"
                  f"  CPU {cpu:.2f} s/loop", flush=True)
        joint = modes["joints"]
        assert joint is not None
        print(f"{backend:8s} joint-line controller rebuilds: {joint.approach.rebuilds}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
