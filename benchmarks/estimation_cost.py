"""The EKF's cost in the loop: measurement to input with and without the estimator, per back-end.

The paper's robot (``mpfc robot``'s problem) on its nominal plant, the same closed loop twice
per back-end: the controller given the plant's state with 2 mm (2 mrad) of noise on every state
(its ``feedback_time``), and the controller given the EKF's estimate from the position with the
same noise (the EKF's update from the measurement, ``estimator_time``: its correction, the
prediction made before the measurement; then the controller's ``feedback_time``; the
disturbance estimate is set as the controller's parameters before its preparation). The ratio is the
median per step of (EKF + feedback) / feedback-without, both compiled. The largest path errors
(after the settle time) of the two loops without noise (the exact state; the EKF on the exact
position) say what the estimation costs on a nominal plant::

    python benchmarks/estimation_cost.py --out benchmarks/results/estimation_cost.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np

import mpfc
from mpfc.estimation import DisturbanceModel, Estimation, Measurement
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.solvers.options import RtiSettings

BACKENDS = {"ipopt": mpfc.SolverOptions(compiled=True), "riccati": mpfc.SolverOptions(backend="riccati", compiled=True),
            "rti": mpfc.SolverOptions(backend="rti", compiled=True),
            "rti-sens": mpfc.SolverOptions(backend="rti", rti=RtiSettings(feedback="sensitivity"), compiled=True)}


NOISE = 0.002
"""The sensor's noise (m, rad): on the position with the EKF, on every state without it."""


def measure(name: str, options: mpfc.SolverOptions, rounds: int) -> list[Any]:
    """One table row: the medians over ``rounds`` closed loops of 15 s each way."""
    prob = robot_problem()
    est = Estimation(Measurement.of_states(prob.model, ["x1", "x2"], noise=NOISE), DisturbanceModel("input"))
    exact = Estimation(Measurement.of_states(prob.model, ["x1", "x2"], noise=0.0), DisturbanceModel("input"))
    plain, estimated = mpfc.Controller(prob, options=options), mpfc.Controller(est.problem(prob), options=options)
    ekf, ekf_exact = est.estimator(prob), exact.estimator(prob)
    fb, fb_est, ekf_t = [], [], []
    for k in range(rounds):
        rng = np.random.default_rng(k)
        noisy = mpfc.SimulationOptions(measurement_noise=[NOISE] * 3, rng=np.random.default_rng(k))
        r0 = mpfc.simulate(plain, ROBOT_X0, duration=15.0, stop_at_end=False, options=noisy)
        r1 = mpfc.simulate(estimated, ROBOT_X0, duration=15.0, stop_at_end=False, estimator=ekf,
                           options=mpfc.SimulationOptions(rng=rng))
        fb.append(r0.feedback_time[1:])  # the first step is the cold solve
        fb_est.append(r1.feedback_time[1:])
        ekf_t.append(r1.estimator_time[1:])
    # the nominal path error: the noise-free position with the EKF, the noise-free state without
    pe0 = mpfc.simulate(plain, ROBOT_X0, duration=15.0, stop_at_end=False).path_error_max
    pe1 = mpfc.simulate(estimated, ROBOT_X0, duration=15.0, stop_at_end=False, estimator=ekf_exact).path_error_max
    f0, f1, e = (np.concatenate(a) * 1e3 for a in (fb, fb_est, ekf_t))
    return [name, float(np.median(e)), float(np.median(f1)), float(np.median(f0)),
            float(np.median(e + f1) / np.median(f0)), float(np.median(e) / np.median(f0)), float(pe0), float(pe1)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=list(BACKENDS))
    p.add_argument("--rounds", type=int, default=3, help="closed loops of 150 steps per back-end and way")
    p.add_argument("--out", default=None)
    p.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip(),
                   help="the machine, as the measurement file names it")
    args = p.parse_args(argv)
    rows = []
    for name in args.backends:
        rows.append(measure(name, BACKENDS[name], args.rounds))
        print("  ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in rows[-1]), flush=True)
    if args.out:
        import casadi

        doc = {"title": "The EKF's cost in the loop",
               "summary": "`benchmarks/estimation_cost.py`: the paper's robot at N = 20 on its nominal plant, compiled, "
                          f"{args.rounds} closed loops of 150 steps per back-end without the EKF (the state measured with "
                          "2 mm of noise) and with it (the position measured with the same noise, an input "
                          "disturbance); medians per step, the cold first step left out. The path errors: one loop "
                          "each way without noise.",
               "date": date.today().isoformat(), "machine": args.machine,
               "command": "python benchmarks/estimation_cost.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
               "tables": [{"title": "Measurement to input with the EKF against the feedback without it (ms)",
                           "columns": [{"name": "back-end"}, {"name": "EKF", "format": ".3g"},
                                       {"name": "feedback with", "format": ".3g"},
                                       {"name": "feedback without", "format": ".3g"},
                                       {"name": "(EKF + feedback with) / without", "format": ".3g"},
                                       {"name": "EKF / feedback without", "format": ".3g"},
                                       {"name": "nominal path error max without (m)", "format": ".3g"},
                                       {"name": "with (m)", "format": ".3g"}],
                           "rows": rows}]}
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
