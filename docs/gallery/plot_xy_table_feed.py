"""
An X-Y table with a feed-rate limit
===================================

The CNC cross table of the :doc:`X-Y table example <plot_xy_table>` (two jerk-driven triple
integrators, units cm and s) with a limit on the tool's own speed: the feed rate
``|(vx, vy)| <= 0.6 cm/s`` everywhere, and through the rounded corners a lateral-acceleration
limit ``|v|^2 kappa <= 0.5 cm/s^2``, 0.16 cm/s in the 0.05 cm corners (``[speed_limit]
feed_rate, lateral_acceleration``). The limits bind the plant's speed, not only the virtual
path speed: path following slows the feed for each corner; tracking at a constant 0.6 cm/s
keeps it and leaves the contour in the corners. The :doc:`corridor guide </guides/corridors>`
explains each key.

The same from the shell: ``mpfc run examples/xy_table_feed.toml --out out/xy_table_feed``.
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

problem = config.load(EXAMPLES / "xy_table_feed.toml")
print(f"{problem.name}: {problem.description}")
print(f"model {problem.model.name}: states {problem.model.state_names}, outputs {problem.model.output_names}")

out = Path(tempfile.mkdtemp(prefix="mpfc_gallery_"))
results = run_problem(problem, out)

# %%
# The tool's speed against its limit (the largest ratio over the run; 1 means "at the
# limit") and the largest distance from the contour.
pfp = problem.path_following
plane = (0, 1)  # the output (px, py)
for name, r in results.items():
    speed = np.linalg.norm(np.diff(output_positions(r, pfp.model.h, plane), axis=0), axis=1) / r.dt
    ratio = np.max(speed / pfp.speed_limit.limit(pfp.path, r.theta, plane))
    print(f"{name:15s} speed / limit max {ratio:.2f}, path error max {r.path_error_max:.2g} cm")

# %%
# The comparison figure: the contour in the (px, py) plane, the jerk inputs, and each
# output against its reference.
figure = out / problem.plot.file

# %%
# The corridor figure without a corridor: the contour, the lateral and lag errors, and the
# tool's speed along the contour against the feed-rate and corner limits.
corridor = out / "corridor.png"
