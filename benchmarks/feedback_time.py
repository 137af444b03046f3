"""Feedback time, measurement to input, on the robot. A script, not a test.

Times ``Controller.feedback`` (from the measurement entering the call to the input leaving
it: guard, projection (8a), QP or solve, checks, failure policy, packing) and
``Controller.prepare`` (the work before the measurement) over closed loops of the robot
benchmark, for ``rti`` (QP feedback, the default), ``rti-sens`` (``rti_feedback=
"sensitivity"``: the QP solved in the preparation, the feedback moves its plan along the
gains) and ``riccati``, compiled, and prints one JSON line per run with the medians, the p95,
the median of the per-step sum preparation + feedback, the CPU time of ``feedback``
(``thread_time``, which a loaded machine inflates less than the wall time) and the path errors
(nominal plant, and with ``--mismatch`` a plant whose speed is 0.8 times the commanded one).
``--input-delay D`` builds the controllers with dead-time compensation (``input_delay=D``) and
drives them with a plant that applies each input D steps after it was sent; the feedback then
includes the D-step prediction, and ``--parts`` names it.
``--parts`` also breaks the feedback into named parts (method timers wrapped around the
controller's and back-end's calls; ~0.5 us of wrapper per part). To compare two versions on
the same (noisy) machine, run it alternately from both checkouts, e.g.::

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
from typing import Any

import casadi as ca
import numpy as np

import mpfc
from mpfc.models import unicycle
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.problem.model import model_step

VARIANTS = {
    "rti": {"backend": "rti"},
    "rti-sens": {"backend": "rti", "rti_feedback": "sensitivity"},
    "riccati": {"backend": "riccati"},
}


def slow_unicycle(gain: float = 0.8) -> mpfc.Model:
    """The robot's plant with its speed ``gain`` times the commanded one (a model mismatch)."""
    m = unicycle()
    return mpfc.Model(dynamics=lambda x, u: ca.vertcat(gain * u[0] * ca.cos(x[2]), gain * u[0] * ca.sin(x[2]), u[1]),
                      states=m.state_names, inputs=m.input_names, input_bounds=(m.u_lb, m.u_ub), name="slow")


class Plant:
    """The controller's own model as the plant. Without an input delay it follows the
    prediction (no model mismatch); with one it applies, at each step, the input sent
    ``input_delay`` steps before (the oldest in flight), through the model's RK4 step.
    Both calls sit outside the timers: :meth:`applied` before the feedback (which shifts the
    inputs in flight), :meth:`advance` after it."""

    def __init__(self, controller: mpfc.Controller) -> None:
        p = controller.problem
        self.c = controller
        self.step = model_step(p.model, p.dt, p.substeps) if controller.input_delay else None

    def applied(self) -> np.ndarray | None:
        """The input the plant applies over the coming interval (with an input delay)."""
        return self.c.in_flight[0] if self.step is not None else None

    def advance(self, x: np.ndarray, s: Any, applied: np.ndarray | None) -> np.ndarray:
        """The plant's state after the interval from ``x`` (``s``: the controller's step)."""
        if self.step is None:
            return np.asarray(s.x_pred[1])
        return np.asarray(self.step(x, applied), dtype=float).reshape(-1)


def loop_times(controller: mpfc.Controller) -> dict[str, list[float]]:
    """One closed loop driven by prepare()/feedback(), as simulate does, with CPU times too."""
    controller.reset()
    plant = Plant(controller)
    x = np.asarray(ROBOT_X0, dtype=float)
    out: dict[str, list[float]] = {"wall": [], "cpu": [], "prep": []}
    for _ in range(int(round(ROBOT_DURATION / controller.problem.dt))):
        applied = plant.applied()
        c0 = time.thread_time()
        s = controller.feedback(x)
        out["cpu"].append(time.thread_time() - c0)
        out["wall"].append(s.feedback_time)
        out["prep"].append(controller.prepare())
        x = plant.advance(x, s, applied)
    return out


def wrap_parts(c: mpfc.Controller) -> dict[str, list[float]]:
    """Wrap the feedback's parts in timers (for ``--parts``); their lists fill as the loop runs."""
    acc: dict[str, list[float]] = {}
    pc = time.perf_counter

    def wrap(obj: Any, name: str, label: str) -> None:
        f = getattr(obj, name)

        def timed(*a: Any, **k: Any) -> Any:
            t0 = pc()
            try:
                return f(*a, **k)
            finally:
                acc.setdefault(label, []).append(pc() - t0)

        object.__setattr__(obj, name, timed)

    b = c.backend
    wrap(c, "_measured", "measurement checks (_measured)")
    if c.input_delay:
        wrap(c, "_ahead", f"dead-time prediction (_ahead, {c.input_delay} model steps)")
    wrap(c, "initial_theta", "projection (initial_theta; also once in prepare for rti-sens)")
    wrap(c, "_parameters", "parameter vector (_parameters; also once in prepare)")
    wrap(c, "_solve", "solve: back-end feedback + result checks (_solve)")
    wrap(b, "feedback", "  back-end feedback")
    if c._local_call is not None:
        wrap(c._local_call, "call", "  compiled local projection (in place)")
    if getattr(b, "_correct_call", None) is not None:
        wrap(b._correct_call, "call", "    compiled correction (in place)")
    elif getattr(b, "_fb", None) is not None:
        wrap(b._fb, "call", "    compiled QP (in place)")
    wrap(c, "_finish", "failure policy + packing (_finish)")
    wrap(c._policy, "accept", "  policy.accept (the nominal step; its clip of the plan is in prepare)")
    return acc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="run", help="a label for this run's line")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--mismatch", action="store_true", help="also the path errors with the plant's speed x0.8")
    ap.add_argument("--parts", action="store_true", help="also break the feedback into named parts (one more loop)")
    ap.add_argument("--input-delay", type=int, default=0, help="dead-time compensation of this many steps, "
                    "and a plant with that input delay")
    args = ap.parse_args()
    rows: dict[str, dict[str, Any]] = {}
    for name in args.backends:
        c = mpfc.Controller(robot_problem(horizon=args.horizon), options=mpfc.SolverOptions(compiled=True, **VARIANTS[name]),
                            input_delay=args.input_delay)
        sim_kw: dict[str, Any] = {"duration": ROBOT_DURATION, "stop_at_end": False, "input_delay": args.input_delay}
        mpfc.simulate(c, ROBOT_X0, **sim_kw)  # warm the caches
        runs = [loop_times(c) for _ in range(args.rounds)]
        sim = mpfc.simulate(c, ROBOT_X0, **sim_kw)
        wall = np.concatenate([r["wall"][1:] for r in runs]) * 1e3  # step 0 is the cold first solve
        cpu = np.concatenate([r["cpu"][1:] for r in runs]) * 1e3
        prep = np.concatenate([r["prep"][:-1] for r in runs]) * 1e3
        # per step k >= 1: the preparation before it (run after step k - 1) and its feedback
        both = np.concatenate([np.asarray(r["prep"][:-1]) + np.asarray(r["wall"][1:]) for r in runs]) * 1e3
        row: dict[str, Any] = {
            "feedback_median_ms": float(np.median(wall)), "feedback_p95_ms": float(np.percentile(wall, 95)),
            "feedback_cpu_median_ms": float(np.median(cpu)), "preparation_median_ms": float(np.median(prep)),
            "prep_plus_feedback_median_ms": float(np.median(both)),
            "simulate_feedback_median_ms": float(np.median(sim.feedback_time[1:]) * 1e3),
            "path_error_max": sim.path_error_max, "path_error_mean": sim.path_error_mean, "success": sim.success,
        }
        if args.mismatch:
            mis = mpfc.simulate(c, ROBOT_X0, plant=slow_unicycle(), **sim_kw)
            row |= {"mismatch_path_error_max": mis.path_error_max, "mismatch_path_error_mean": mis.path_error_mean,
                    "mismatch_success": mis.success}
        if args.parts:
            acc = wrap_parts(c)
            n = 0
            for _ in range(args.rounds):
                c.reset()
                plant = Plant(c)
                x = np.asarray(ROBOT_X0, dtype=float)
                for k in range(int(round(ROBOT_DURATION / c.problem.dt))):
                    before = {key: len(v) for key, v in acc.items()}
                    applied = plant.applied()
                    s = c.feedback(x)
                    if k == 0:  # the cold first solve: not counted
                        for key, v in acc.items():
                            del v[before.get(key, 0):]
                    else:
                        n += 1
                    c.prepare()
                    x = plant.advance(x, s, applied)
            row["parts_us_per_step"] = {key: round(float(np.sum(v)) / n * 1e6, 1) for key, v in acc.items()}
            row["parts_median_us"] = {key: round(float(np.median(v)) * 1e6, 1) for key, v in acc.items()}
        rows[name] = row
    print(json.dumps({"tag": args.tag, "horizon": args.horizon, "input_delay": args.input_delay, "rows": rows}))


if __name__ == "__main__":
    main()
