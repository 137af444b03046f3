"""The moving-horizon estimator's cost per sample against the controller's step, on the robot. A script, not a test.

In one run, alternating rounds: (a) the paper's robot (N = 20) closed on its nominal plant with
the ``riccati`` back-end, compiled, its per-step solve time (``SimulationResult.solve_time``,
step 0, IPOPT's cold start, excluded): the controller's converged step; (b) the moving-horizon
estimator (window M = 10, the Riccati SQP compiled; the position measured with noise 1 mm, an
input disturbance on both inputs: z = (x1, x2, x3, d_u1, d_u2)) and the EKF fed that loop's
measurements and inputs offline, each ``update`` timed from the measurement's entry to the
estimate's return (the MHE's includes the EKF beside it) and the MHE's solve alone. Prints the
medians and writes ``--out`` (a results file) with their ratios.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import casadi
import numpy as np

import mpfc
from mpfc.estimation import DisturbanceModel, EKFSettings, Estimation, Measurement, MheSettings
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.solvers.options import SolverOptions

NOISE = 1e-3  # m, the position sensor's standard deviation


def controller_loop(controller: mpfc.Controller) -> tuple[np.ndarray, Any]:
    """The nominal closed loop; the per-step solve times (step 0 excluded) and the result."""
    r = mpfc.simulate(controller, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    return np.asarray(r.solve_time[1:]), r


def estimator_loop(est: Any, r: Any, rng: np.random.Generator) -> dict[str, list[float]]:
    """Feed ``est`` the loop's noisy positions and inputs; each update's time (and the MHE's solve)."""
    est.reset(r.x[0])
    out: dict[str, list[float]] = {"update": [], "solve": []}
    u = None
    for k in range(len(r.t)):
        y = r.x[k, :2] + NOISE * rng.standard_normal(2)
        t0 = time.perf_counter()
        est.update(y, u)
        out["update"].append(time.perf_counter() - t0)
        last = getattr(est, "last", None)
        if last is not None:
            out["solve"].append(last.solve_time)
        u = r.u[k]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--horizon", type=int, default=10, help="the MHE's window M")
    ap.add_argument("--out", type=Path, help="write the results file here")
    ap.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip())
    args = ap.parse_args()
    prob = robot_problem(horizon=20)
    ctl = mpfc.Controller(prob, options=mpfc.SolverOptions(backend="riccati", compiled=True))
    meas = Measurement.of_states(prob.model, ["x1", "x2"], noise=NOISE)
    make = {kind: Estimation(meas, DisturbanceModel("input"), kind=kind, settings=EKFSettings(compiled=True),
                             mhe=MheSettings(horizon=args.horizon, solver=SolverOptions(
                                 backend="riccati", compiled=True, max_iter=20, tol_du=1e-9)))
            for kind in ("mhe", "ekf")}
    estimators = {kind: e.estimator(prob) for kind, e in make.items()}
    _, r = controller_loop(ctl)  # warm the caches
    times: dict[str, list[float]] = {"controller": [], "mhe": [], "mhe solve": [], "ekf": []}
    statuses: list[str] = []
    for i in range(args.rounds):
        step, r = controller_loop(ctl)
        times["controller"] += step.tolist()
        for kind, est in estimators.items():
            t = estimator_loop(est, r, np.random.default_rng(i))
            times[kind] += t["update"][1:]
            if kind == "mhe":
                times["mhe solve"] += t["solve"][1:]
                statuses.append(est.last.status.value)
    med = {k: float(np.median(v)) * 1e6 for k, v in times.items()}
    base = med["controller"]
    for k, v in med.items():
        print(f"{k:12s} median {v:8.1f} us  ratio to the controller's step {v / base:.2f}")
    if args.out is not None:
        args.out.write_text(json.dumps(results(med, len(times["controller"]), args, statuses), indent=1) + "\n")


def results(med: dict[str, float], steps: int, args: Any, statuses: list[str]) -> dict[str, Any]:
    """The results file of the run."""
    base = med["controller"]
    rows = [
        ["riccati controller step (robot, N = 20)", round(med["controller"], 1), 1.0],
        [f"MHE update (M = {args.horizon}, with its EKF)", round(med["mhe"], 1), round(med["mhe"] / base, 2)],
        [f"MHE solve alone (M = {args.horizon})", round(med["mhe solve"], 1), round(med["mhe solve"] / base, 2)],
        ["EKF update", round(med["ekf"], 1), round(med["ekf"] / base, 2)],
    ]
    return {
        "title": "The moving-horizon estimator's cost per sample (robot, compiled, Python)",
        "summary": (f"benchmarks/mhe_cost.py: medians over {args.rounds} alternating rounds ({steps} steps each "
                    "side, step 0 excluded) of the riccati controller's converged step on the nominal robot (N = 20) "
                    f"and of the moving-horizon estimator (window M = {args.horizon}, Riccati SQP) and the EKF fed "
                    "that loop's positions (noise 1 mm) and inputs, input disturbances on both inputs; all compiled, "
                    "called from Python."),
        "date": time.strftime("%Y-%m-%d"),
        "machine": args.machine,
        "command": "python " + shlex.join(["benchmarks/mhe_cost.py", *sys.argv[1:]]),
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "tables": [{
            "title": "Median time per sample, and its ratio to the controller's converged step",
            "columns": [{"name": "what"}, {"name": "median (us)", "format": ".1f"}, {"name": "ratio", "format": ".2f"}],
            "rows": rows,
            "note": "the MHE's update includes its EKF (its fallback and arrival cost) and the window's bookkeeping.",
        }],
    }


if __name__ == "__main__":
    main()
