"""
An AGV in a narrow aisle with a slow zone
=========================================

A unicycle (an automated guided vehicle) drives a route through an aisle 0.3 m wide: a hard
corridor of 0.15 m to each side (``[corridor]``). Between theta = 5 m and 8 m the route
crosses a zone with people where the speed limit drops from 1.5 m/s to 0.4 m/s, given as a
table of theta (``[speed_limit] theta, maximum``). Path following slows down for the zone by
itself and speeds up after it; tracking at a constant 1 m/s does not know the zone. The
:doc:`corridor guide </guides/corridors>` explains each key.

The same from the shell: ``mpfc run examples/agv_aisle.toml --out out/agv_aisle``.
"""

import tempfile
from pathlib import Path

import numpy as np

from mpfc.analysis.plot_corridor import output_positions
from mpfc.files import problem_file as config
from mpfc.scenario import run_problem

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

problem = config.load(EXAMPLES / "agv_aisle.toml")
print(f"{problem.name}: {problem.description}")

out = Path(tempfile.mkdtemp(prefix="mpfc_gallery_"))
results = run_problem(problem, out)

# %%
# The speed in the slow zone: the largest speed over an interval that starts in it, and
# the largest ratio of speed to limit anywhere on the route (1 means "at the limit").
pfp = problem.path_following
plane = tuple(pfp.projection_indices)
for name, r in results.items():
    speed = np.linalg.norm(np.diff(output_positions(r, None, plane), axis=0), axis=1) / r.dt
    zone = (r.theta >= 5.0) & (r.theta <= 8.0)
    ratio = np.max(speed / pfp.speed_limit.limit(pfp.path, r.theta, plane))
    print(f"{name:15s} speed in the zone max {speed[zone].max():.2f} m/s (limit 0.4), speed / limit max {ratio:.2f}, "
          f"|e_lat| max {np.max(np.abs(r.lateral_error)):.3f} m (corridor 0.15 m)")

# %%
# The comparison figure: the plane, the inputs (speed ``u1`` and yaw rate ``u2``) and the
# states against their references.
figure = out / problem.plot.file

# %%
# The corridor figure: the aisle, the lateral and lag errors, and the speed along the route
# against the slow zone's limit.
corridor = out / "corridor.png"
