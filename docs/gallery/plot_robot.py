"""
The paper's robot: path following against tracking
===================================================

The benchmark of :doc:`/benchmark` (Faulwasser & Findeisen, Section 3): a unicycle on a
sine path that turns ever more sharply, 150 steps of 0.1 s from 0.3 off the path's start.
Path following chooses the speed along the path and slows down in the sharp turns;
tracking follows the schedule theta_ref(t) = min(-6 + 0.5 t, 0) whether or not the robot
can keep up. The figure is the paper's Figure 1: a) the plane, b) the inputs, c) tracking
and d) path following, each state against its reference.
"""

import mpfc
from mpfc.analysis.plot import plot_comparison
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem, robot_tracking_problem

pf_problem = robot_problem()
runs = {}
for name, problem in (("path following", pf_problem), ("tracking", robot_tracking_problem())):
    runs[name] = mpfc.simulate(mpfc.Controller(problem), ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)

for name, r in runs.items():
    print(f"{name:15s} path error max {r.path_error_max:.2e} (t >= 2 s), mean {r.path_error_mean:.2e}, "
          f"end reached at {r.time_to_end} s, {r.status_counts['success']} successful steps")

# %%
# Path following stays within a few 1e-4 of the path; tracking misses it by about a tenth,
# first in its slow lateral approach, then in the last turns where the yaw rate saturates.
figure = plot_comparison(runs["path following"], runs["tracking"], pf_problem.path,
                         v_bounds=(pf_problem.timing.v_min, pf_problem.timing.v_max),
                         title="MPFC vs trajectory-tracking NMPC: the paper's robot (Figure 1)")
