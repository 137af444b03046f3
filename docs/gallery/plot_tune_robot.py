"""
Tuning the paper's robot
========================

``examples/tune/robot.toml`` searches five weights and the horizon of the paper's robot (rti
compiled) against the path error (its 95th percentile over eight starts: the file's own and
seven random ones) and the time to the path's end, under no bound violation, every start at the
end, no stall and the solves within the sample time. Here a short search of 24 trials on two
worker processes; the measurements page has the 500-trial run and its check on held-out starts.

The same from the shell: ``mpfc tune examples/tune/robot.toml --out out/tune_robot --trials 24``.
"""

import tempfile
from pathlib import Path

from mpfc.files import tune_file
from mpfc.tune import SearchOptions, tune
from mpfc.tune.figures import plot_params, plot_result
from mpfc.tune.selection import select, start_trial
from mpfc.tune.tuning import summary_text

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

spec = tune_file.load(EXAMPLES / "tune" / "robot.toml")
out = Path(tempfile.mkdtemp(prefix="mpfc_gallery_tune_"))
result = tune(spec, out, SearchOptions(trials=24, executor="process", workers=2), figures=False)
print(summary_text(result))

# %%
# The front: every complete trial's path error p95 against its mean time to the end, the
# feasible ones in blue, the Pareto front joined, and the paper's own weights (the first
# trial) as the star.
trials = result.study.get_trials()
front = plot_result(spec, trials, select(spec, trials), start_trial(trials))

# %%
# The tuned values of the complete trials, one line each, coloured by the path error; the
# front in red.
parameters = plot_params(spec, trials, select(spec, trials))

# %%
# ``best.toml`` is a ready problem file: ``mpfc run out/tune_robot/best.toml`` runs its
# first scenario (the file's own start) exactly as the trial did.
print((out / "best.toml").read_text()[:600])
