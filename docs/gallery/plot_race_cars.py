"""
Racing on the LMS track: acados' race car in its corridor
=========================================================

acados' ``race_cars`` example (Kloeser et al., IFAC 2020) is the public reference for
path-parametric racing MPC: a 1:43-scale car on the LMS track, N = 50, a 1 s horizon, a 0.12 m
half width and ``|a_long|, |a_lat| <= 4 m/s^2``. ``examples/race_cars.toml`` writes it as an mpfc
problem file: the example's bicycle equations as a model in Cartesian states, the track's
centre line (acados' ``LMS_Track.txt``, 2-Clause BSD License) as a closed waypoint spline driven
twice (the run-up from rest 2 m before the line, then the flying lap), the two accelerations as
model constraints, the corridor, a progress reward and the lap timing law
(:class:`mpfc.LapTiming`: theta' = v > 0, it never stops), solved by the compiled real-time
iteration. The controller keeps margins inside the limits the car is checked against (a
0.118 m corridor and 4 - 1e-3 m/s^2), both soft (:doc:`/guides/soft`): one real-time
iteration a step plans on a linearization, and the plant lands a little outside what the
plan held to. The figures against acados on the same machine are on the
:doc:`measurements page </measurements>` (``benchmarks/racing.py``).

The same from the shell: ``mpfc run examples/race_cars.toml --out out/race_cars``.
"""

import tempfile
from pathlib import Path

import numpy as np

import mpfc
from mpfc.analysis.animate import animate
from mpfc.files import problem_file

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

pf = problem_file.load(EXAMPLES / "race_cars.toml")
problem = pf.path_following
print(f"{pf.name}: {pf.description}")
r = mpfc.simulate(pf.controller(), pf.x0, duration=pf.duration,
                  options=mpfc.SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance))

# %%
# The flying lap: from theta crossing the line (one lap length along the doubled track) to the
# lap's end, and the largest distance of the logged positions from a dense centre line.
L = problem.path.lap
line, end = np.interp([L, 2 * L], r.theta, r.t)
dense = problem.path(np.linspace(0.0, L, 20001))
deviation = max(np.sqrt(np.min(np.sum((dense - p) ** 2, axis=1))) for p in r.x[:, :2])
print(f"flying lap {end - line:.2f} s, largest lateral deviation {deviation:.4f} m (corridor 0.12 m), "
      f"top speed {r.x[:, 3].max():.2f} m/s, failed steps {sum(s != 'success' for s in r.status)}, "
      f"|a| over 4 m/s^2 by at most {r.violation_max:.1e} on the plant")

# %%
# The car in its corridor (orange), its prediction over the horizon (blue) and the path point
# it aims at (red), every fifth step.
info = animate(r, Path(tempfile.mkdtemp(prefix="mpfc_gallery_")) / "race_cars.gif", stride=5, dpi=72,
               corridor=problem.corridor, titles=["LMS track, rti compiled"])
print(f"{info.frames} frames of {info.width} x {info.height} pixels at {info.fps:g} fps")
animation = info.path
