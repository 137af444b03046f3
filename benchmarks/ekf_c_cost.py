"""Measurement to input in C with the EKF in the loop against without it, on the robot. A script, not a test.

Exports the paper's robot (N = 20) twice per back-end, without and with the EKF (position
measured, input disturbances on both inputs), builds both packages (the Makefile's flags), and
runs their examples alternately ``--rounds`` times: ``feedback_us`` is the package's own
``clock_gettime`` around ``mpfc_feedback`` without the filter, and around the measurement
y = m(x) and ``mpfc_ekf_feedback`` (the filter's correction and ``mpfc_feedback``) with it; the
disturbance estimate reaches the controller and the filter predicts in ``mpfc_ekf_prepare``,
before the measurement (step 0, the cold start, excluded). Prints the medians and writes ``--out`` (a results file) with their
ratios.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi
import numpy as np

import mpfc
from mpfc import deploy
from mpfc.estimation import DisturbanceModel, EKFSettings, Estimation, Measurement
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem


def packages(backend: str, root: Path) -> dict[str, Path]:
    """The robot's package without and with the EKF, exported into ``root``."""
    nominal = robot_problem(horizon=20)
    est = Estimation(Measurement.of_states(nominal.model, ["x1", "x2"], noise=1e-3), DisturbanceModel("input"),
                     settings=EKFSettings(compiled=False))
    options = mpfc.SolverOptions(backend=backend)
    steps = int(round(ROBOT_DURATION / nominal.dt))
    out = {"without": root / f"{backend}_plain", "with": root / f"{backend}_ekf"}
    deploy.export(deploy.python_twin(nominal, options), out["without"], x0=ROBOT_X0, steps=steps)
    deploy.export(deploy.python_twin(est.problem(nominal), options), out["with"], x0=ROBOT_X0, steps=steps,
                  estimator=est.estimator(nominal))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--backends", nargs="+", default=["rti", "riccati"])
    ap.add_argument("--out", type=Path, help="write the results file here")
    ap.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip())
    args = ap.parse_args()
    rows: list[list[Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for backend in args.backends:
            pk = packages(backend, Path(tmp))
            med: dict[str, list[float]] = {"without": [], "with": []}
            for _ in range(args.rounds):
                for kind, path in pk.items():
                    med[kind].append(deploy.run_example(path)["feedback"]["median"])
            a, b = float(np.median(med["without"])), float(np.median(med["with"]))
            print(f"{backend:8s} feedback median without {a:8.1f} us, with the EKF {b:8.1f} us, ratio {b / a:.3f}")
            rows.append([backend, round(a, 1), round(b, 1), round(b / a, 3)])
    if args.out is not None:
        args.out.write_text(json.dumps(results(rows, args), indent=1) + "\n")


def results(rows: list[list[Any]], args: Any) -> dict[str, Any]:
    """The results file of the run."""
    return {
        "title": "Measurement to input in C, with the EKF in the loop and without (robot, N = 20)",
        "summary": ("benchmarks/ekf_c_cost.py: the exported robot (N = 20) without and with the EKF (the position "
                    "measured, input disturbances on both inputs), each package's example run alternately "
                    f"{args.rounds} times; the median over the rounds of each run's median feedback_us (clock_gettime "
                    "in C, step 0 excluded; with the filter it covers the measurement, the filter's correction and the "
                    "controller; the disturbance estimate is set and the filter predicts in mpfc_ekf_prepare, before the "
                    "measurement)."),
        "date": time.strftime("%Y-%m-%d"),
        "machine": args.machine,
        "command": "python " + shlex.join(["benchmarks/ekf_c_cost.py", *sys.argv[1:]]),
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "tables": [{
            "title": "Median feedback time in C (us), and the ratio with the EKF to without",
            "columns": [{"name": "back-end"}, {"name": "without (us)", "format": ".1f"},
                        {"name": "with the EKF (us)", "format": ".1f"}, {"name": "ratio", "format": ".3f"}],
            "rows": rows,
            "note": "the examples close the loop on the nominal model; the filter's estimate of d stays near 0.",
        }],
    }


if __name__ == "__main__":
    main()
