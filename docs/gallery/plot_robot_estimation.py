"""
The robot on a real plant: position only, a gain error and a drift
===================================================================

The paper's robot whose inputs act 20 % weaker than its model says, pushed by a constant drift,
measuring its position only (not its heading), with 2 mm of noise. Without estimation the
controller is given the whole state and keeps an offset; with the ``[measurement]``,
``[disturbance]`` and ``[estimator]`` tables of the file it is given the extended Kalman
filter's estimate and predicts with the estimated input disturbance.

The same from the shell: ``mpfc run examples/robot_estimation.toml --out out/robot_estimation``.
"""

import dataclasses
from pathlib import Path

from matplotlib.figure import Figure

from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

problem = config.load(EXAMPLES / "robot_estimation.toml")
print(f"{problem.name}: {problem.description}")
print(f"measured: {problem.estimation.measurement.names}, disturbance: {problem.estimation.disturbance.kind}")

runs = {"with estimation": Scenario(problem).run(),
        "without (the whole state measured)": Scenario(dataclasses.replace(problem, estimation=None)).run()}
for name, r in runs.items():
    end = "not reached" if r.time_to_end is None else f"reached at t = {r.time_to_end:.1f} s"
    print(f"{name:36s} path error max {r.path_error_max:.3g} m (t >= {r.settle_time:g} s), "
          f"median {float(sorted(r.path_error)[r.steps // 2]):.3g} m, end {end}")

# %%
# The path error of both runs, and the estimate of the input disturbance (the model's
# d_u1 in m/s and d_u2 in rad/s) the controller predicted with.
fig = Figure(figsize=(8, 5.5), layout="constrained")
ax_err, ax_d = fig.subplots(2, 1, sharex=True)
for name, r in runs.items():
    ax_err.semilogy(r.t, r.path_error, label=name)
ax_err.set_ylabel("path error (m)")
ax_err.legend()
est = runs["with estimation"]
for j, n in enumerate(est.disturbance_names):
    ax_d.plot(est.t, est.d_hat[:, j], label=n)
ax_d.set_xlabel("t (s)")
ax_d.set_ylabel("disturbance estimate")
ax_d.legend()
fig
