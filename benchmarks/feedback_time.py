"""Feedback time, measurement to input, on the robot (issue 11). A script, not a test.

Times ``Controller.feedback`` (from the measurement entering the call to the input leaving
it: guard, projection (8a), QP or solve, checks, failure policy, packing) and
``Controller.prepare`` (the work before the measurement) over closed loops of the robot
benchmark, for ``rti`` and ``riccati`` compiled, and prints one JSON line per run with the
medians, the p95 and the path errors; also the CPU time of ``feedback`` (``thread_time``),
which a loaded machine inflates less than the wall time. To compare two versions on the same
(noisy) machine, run it alternately from both checkouts, e.g.::

    for i in 1 2; do
      (cd ../baseline && .venv/bin/python ../mpfc/benchmarks/feedback_time.py --tag baseline)
      .venv/bin/python benchmarks/feedback_time.py --tag new
    done

and quote the medians' ratios (state ``uptime``'s load beside them).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import mpfc
from mpfc.robot import ROBOT_DURATION, ROBOT_X0, robot_problem


def loop_times(controller: mpfc.Controller) -> dict[str, list[float]]:
    """One closed loop driven by prepare()/feedback(), as simulate does, with CPU times too."""
    controller.reset()
    x = np.asarray(ROBOT_X0, dtype=float)
    out: dict[str, list[float]] = {"wall": [], "cpu": [], "prep": []}
    for _ in range(int(round(ROBOT_DURATION / controller.problem.dt))):
        c0 = time.thread_time()
        s = controller.feedback(x)
        out["cpu"].append(time.thread_time() - c0)
        out["wall"].append(s.feedback_time)
        out["prep"].append(controller.prepare())
        x = np.asarray(s.x_pred[1])  # the plant follows the prediction (no model mismatch)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="run", help="a label for this run's line")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["rti", "riccati"])
    args = ap.parse_args()
    rows: dict[str, dict[str, float]] = {}
    for backend in args.backends:
        c = mpfc.Controller(robot_problem(horizon=args.horizon), options=mpfc.SolverOptions(backend=backend, compiled=True))
        mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)  # warm the caches
        runs = [loop_times(c) for _ in range(args.rounds)]
        sim = mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
        wall = np.concatenate([r["wall"][1:] for r in runs]) * 1e3  # step 0 is the cold first solve
        cpu = np.concatenate([r["cpu"][1:] for r in runs]) * 1e3
        prep = np.concatenate([r["prep"][:-1] for r in runs]) * 1e3
        rows[backend] = {
            "feedback_median_ms": float(np.median(wall)), "feedback_p95_ms": float(np.percentile(wall, 95)),
            "feedback_cpu_median_ms": float(np.median(cpu)), "preparation_median_ms": float(np.median(prep)),
            "simulate_feedback_median_ms": float(np.median(sim.feedback_time[1:]) * 1e3),
            "path_error_max": sim.path_error_max, "path_error_mean": sim.path_error_mean, "success": sim.success,
        }
    print(json.dumps({"tag": args.tag, "horizon": args.horizon, "rows": rows}))


if __name__ == "__main__":
    main()
