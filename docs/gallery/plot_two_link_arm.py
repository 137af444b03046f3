"""
A two-link arm: an end-effector path of lines and an arc
========================================================

A planar two-link arm driven by its joint accelerations (joint, rate and acceleration limits) whose end effector follows a Cartesian path of lines, an arc and a sharp 45 degree corner. The path lives in the output space y = h(q), the forward kinematics, not in the joint space.

The same from the shell: ``mpfc run examples/two_link_arm.toml --out out/two_link_arm``.
"""

import tempfile
from pathlib import Path

from mpfc.files import problem_file as config
from mpfc.scenario import run_problem

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

problem = config.load(EXAMPLES / "two_link_arm.toml")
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
