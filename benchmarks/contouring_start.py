"""Why the contouring model stops and goes from an offset start. A script, not a test.

On the paper's robot (``examples/robot.toml``, 0.3 m left of the path's start), the
contouring loop drives in dashes: the speed input is 0 for several steps, then 1.8-2.5 m/s
for two, and the plant's projection onto the path stalls, then jumps. This script measures
it against variants that each remove one ingredient of the mechanism:

* the plan itself is stop-and-go (printed: the first plan's speed input), so it comes from
  the contouring OCP, not from the closed loop (the carried theta) or the plant; and it is not
  a poor local optimum: the smooth plan of the variant with a weak heading weight costs 3.3
  times as much under the file's weights, and IPOPT started from it ends in another dashing
  plan, 11 % above the first (printed);
* the unicycle can reduce its lateral error only by driving at an angle to the path, and the
  file weighs the heading error (1e5 per rad^2) like the position; in the contouring model
  theta is a state that moves at most c = 0.6 /s (0.3 m/s along the path), so a steady
  diagonal approach at that speed would hold a heading error for seconds; the optimum turns
  in place, dashes ahead of theta, turns back and waits for theta (the lag) to catch up;
* the projection model has no such limit: theta(t_k) is reset to the plant's projection each
  step (it jumps by up to 0.7 per step, ten times what the timing law allows), so a dash costs
  no lag and the loop drives smoothly.

Run ``.venv/bin/python benchmarks/contouring_start.py``; it prints a Markdown table.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np

import mpfc
from mpfc.files import problem_file as config

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run(pf: config.ProblemFile, prob: mpfc.PathFollowingProblem, x0: np.ndarray, duration: float = 8.0) -> dict:
    """One closed loop; the stop fraction, the projection's largest step and the lateral error."""
    r = mpfc.simulate(mpfc.Controller(prob, options=pf.solver), x0, duration=duration, stop_at_end=False, options=mpfc.SimulationOptions(settle_time=0.0))
    proj = mpfc.Projector(pf.path, indices=(0, 1))
    theta = []
    for x in r.x:
        theta.append(proj.project(x[:2], theta[-1] if theta else None))
    after = r.t >= 0.5
    return {
        "stopped": float((r.u[after, 0] < 0.02).mean()),  # speed input ~0
        "jump": float(np.diff(theta).max()),  # the projection's largest advance in one step
        "lateral_after_2s": float(np.abs(r.lateral_error[r.t >= 2.0]).max()),
        "ok": r.status_counts.get("success", 0) == r.steps,
    }


def compare_plans(base: mpfc.PathFollowingProblem, smooth: mpfc.PathFollowingProblem, x0: np.ndarray,
                  theta0: float) -> None:
    """The first OCP of ``base``: the cost of its own plan and of ``smooth``'s plan, each as a start for IPOPT."""
    tr = mpfc.Controller(base).transcription
    solver = ca.nlpsol("ocp", "ipopt", tr.nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10})
    cost = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
    p = np.r_[x0, theta0]
    lbx, ubx = tr.bounds(p)
    for name, prob in (("its own plan", base), ("the smooth plan of heading weight 1e2", smooth)):
        st = mpfc.Controller(prob).step(x0)
        guess = tr.pack(np.column_stack([st.x_pred, st.theta_pred]), np.column_stack([st.u_pred, st.v_pred]))
        out = solver(x0=guess, p=p, lbx=lbx, ubx=ubx, lbg=tr.lbg, ubg=tr.ubg)
        u1 = np.round(tr.unpack(out["x"])[1][:, 0], 2) + 0.0
        print(f"first contouring OCP from {name}: cost {float(cost(guess, p)):.0f} -> solved {float(out['f']):.0f} "
              f"({solver.stats()['return_status']}), speed input u1 per interval {u1.tolist()}")


def main() -> None:
    """Print the table of variants."""
    pf = config.load(EXAMPLES / "robot.toml")
    base = dataclasses.replace(pf.path_following, error_model="contouring")
    x0 = np.asarray(pf.x0, dtype=float)
    q = np.diag(base.Qm).copy()
    q[2] = 1e2
    compare_plans(base, dataclasses.replace(base, Q=q), x0, pf.path.theta_start)
    variants = [
        ("contouring (robot.toml)", base, x0),
        ("contouring, start on the path", base, pf.path(pf.path.theta_start)),
        ("contouring, heading weight 1e2 (not 1e5)", dataclasses.replace(base, Q=q), x0),
        ("contouring, theta twice as fast (c = 1.2)",
         dataclasses.replace(base, timing=mpfc.FirstOrderTiming(lam=1e-3, c=1.2, v_min=0.0, v_max=1.2)), x0),
        ("projection (robot.toml)", pf.path_following, x0),
    ]
    dmax = base.dt * (base.timing.c - base.timing.lam * pf.path.theta_start)
    print(f"\n(the timing law advances theta by at most {dmax:.3f} per step)\n")
    print("| variant | steps with speed ~0 (t >= 0.5 s) | largest projection step | max lateral error after 2 s (m) | ok |")
    print("|---|---|---|---|---|")
    for name, prob, start in variants:
        m = run(pf, prob, start)
        print(f"| {name} | {m['stopped']:.0%} | {m['jump']:.3f} | {m['lateral_after_2s']:.4f} | {'yes' if m['ok'] else 'no'} |",
              flush=True)


if __name__ == "__main__":
    main()
