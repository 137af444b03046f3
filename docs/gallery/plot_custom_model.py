"""
A model written as expressions on a measured track
==================================================

A unicycle written as expressions in the file, with a speed-dependent yaw-rate limit as a general constraint c(x, u) <= 0, follows a smoothing spline through noisy, unevenly spaced samples read from ``examples/track.csv``. Every expression goes through the safe parser :mod:`mpfc.files.expressions`.

The same from the shell: ``mpfc run examples/custom_model.toml --out out/custom_model``.
"""

import tempfile
from pathlib import Path

from mpfc.files import problem_file as config
from mpfc.scenario import run_problem

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

problem = config.load(EXAMPLES / "custom_model.toml")
print(f"{problem.name}: {problem.description}")
print(f"model {problem.model.name}: states {problem.model.state_names}, inputs {problem.model.input_names}")

out = Path(tempfile.mkdtemp(prefix="mpfc_gallery_"))
results = run_problem(problem, out)
for name, r in results.items():
    end = "not reached" if r.time_to_end is None else f"reached at t = {r.time_to_end:.1f} s"
    print(f"{name:15s} path error max {r.path_error_max:.3g} (t >= {r.settle_time:g} s), end {end}, "
          f"{r.status_counts.get('success', 0)} of {r.steps} steps solved")

# %%
# The figure ``run_problem`` wrote: the plane, the inputs, and each compared component
# against its reference, for tracking (c) and path following (d).
figure = out / problem.plot.file
