"""
A race car on its track: a corridor, a corner speed limit, a progress reward
============================================================================

A kinematic car (bicycle model) laps a closed track of straights and rounded corners. The
problem file adds three terms to the paper's path-following problem: a hard corridor
``|e_lat| <= 0.35 m`` around the centre line (``[corridor]``), a lateral-acceleration limit
``s^2 kappa <= 4 m/s^2`` that caps the speed at 3.2 m/s in the 2.5 m corners
(``[speed_limit]``), and a reward for progress along the track (``progress_weight``): "as
fast as the constraints allow". Path following drives 6 m/s on the straights and brakes to
the limit for each corner; tracking at a constant 4 m/s is blind to the corners and exceeds
their limit. The :doc:`corridor guide </guides/corridors>` explains each key.

The same from the shell: ``mpfc run examples/race_track.toml --out out/race_track``.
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

problem = config.load(EXAMPLES / "race_track.toml")
print(f"{problem.name}: {problem.description}")
print(f"model {problem.model.name}: states {problem.model.state_names}, inputs {problem.model.input_names}")

out = Path(tempfile.mkdtemp(prefix="mpfc_gallery_"))
results = run_problem(problem, out)

# %%
# How close each loop came to the corridor's edge and to the speed limit: the largest
# lateral error (the start is 0.1 m off the centre line), and the largest ratio of the car's
# speed over each interval to the limit at its theta (1 means "at the limit").
pfp = problem.path_following
plane = tuple(pfp.projection_indices)
for name, r in results.items():
    speed = np.linalg.norm(np.diff(output_positions(r, pfp.model.h, plane), axis=0), axis=1) / r.dt
    ratio = np.max(speed / pfp.speed_limit.limit(pfp.path, r.theta, plane))
    end = "not reached" if r.time_to_end is None else f"end at t = {r.time_to_end:.1f} s"
    print(f"{name:15s} |e_lat| max {np.max(np.abs(r.lateral_error)):.3f} m (corridor 0.35 m), "
          f"speed / limit max {ratio:.2f}, {end}")

# %%
# The comparison figure ``run_problem`` wrote: the plane, the inputs, and each compared
# component against its reference.
figure = out / problem.plot.file

# %%
# The corridor figure (:func:`mpfc.analysis.plot_corridor.plot_corridor`): the driven lines
# in the corridor, the lateral and lag errors, and the speed along the track against its limit.
corridor = out / "corridor.png"
