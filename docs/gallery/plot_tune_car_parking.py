"""
Tuning the car parking
======================

``examples/tune/car_parking.toml`` searches seven weights and the horizon of the car parking
(rti compiled) against the path error after the settle time (its 95th percentile over eight
starts beside the lane) and the mean time to the bay, under no bound violation, every start at
the end and no stall. The search of 200 trials is on the measurements page, with the front
checked on 16 held-out starts the search never saw: every front point is better than the file's
own weights on both objectives there.

This page runs the two settings from the held-out start where the file's own weights do worst:
the car 0.57 m beside the lane. With the file's weights it never leaves its start (the loop
reports a stall); with the front's first point it joins the lane and turns into the bay. The
tuned values are read from the measurement file.

The search from the shell: ``mpfc tune examples/tune/car_parking.toml --out out/tune_car``.
"""

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

try:
    ROOT = Path(__file__).resolve().parents[2]
except NameError:  # run interactively from docs/gallery
    ROOT = Path.cwd().parents[1]

measured = json.loads((ROOT / "benchmarks" / "results" / "tune_car_parking.json").read_text())["data"]
chosen = measured["dominating"][0]
point = next(p for p in measured["held_out"]["points"] if p["trial"] == chosen)
start = measured["nominal"]["worst_start"]["overrides"]  # the held-out start: x0 entries
fixed = {"solver.backend": "rti", "solver.compiled": True}

file = ROOT / "examples" / "car_parking.toml"
data = config.read(file)
runs = {}
for name, values in (("the file's weights", {}), (f"trial {chosen}", point["params"])):
    problem = config.from_dict(config.with_overrides(data, {**fixed, **start, **values}), base_dir=file.parent,
                               source=file)
    runs[name] = (problem, Scenario(problem).run())
    r = runs[name][1]
    end = "not reached" if r.time_to_end is None else f"reached at t = {r.time_to_end:.1f} s"
    print(f"{name:20s} path error max {r.path_error_max:.3f} m (t >= {r.settle_time:g} s), end {end}")
print("tuned values:", ", ".join(f"{k} = {v:.4g}" for k, v in point["params"].items()))

# %%
# The car's position in both runs, with the path and the start: the tuned weights join the lane
# and turn into the bay; with the file's own weights the car stays where it started (the red
# cross).
fig, ax = plt.subplots(figsize=(7, 4.5))
problem = runs["the file's weights"][0]
path = problem.path_following.path
theta = np.linspace(path.theta_start, path.theta_end, 400)
ref = np.array([np.asarray(path(t), dtype=float).ravel()[:2] for t in theta])
ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="path")
for (name, (_, r)), colour in zip(runs.items(), ("tab:red", "tab:blue"), strict=True):
    ax.plot(r.x[:, 0], r.x[:, 1], color=colour, label=name)
    ax.plot(*r.x[-1, :2], "x", color=colour, ms=9)
ax.plot(*runs["the file's weights"][1].x[0, :2], "ko", mfc="none", ms=10, label="start")
ax.set_xlabel(problem.model.state_names[0])
ax.set_ylabel(problem.model.state_names[1])
ax.set_aspect("equal")
ax.legend(loc="best")
fig.tight_layout()
