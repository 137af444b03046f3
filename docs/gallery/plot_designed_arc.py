"""
A designed example: Theorem 1 holds, row by row
===============================================

``examples/designed_arc.toml``: a point mass (two double integrators, ``|a| <= 2``) on a
circular arc of length 2, with the timing law theta' = (theta_end - theta)(1 + v). Its
path's end is an equilibrium whose linearization is stabilizable, the end inputs lie inside
their bounds, and F vanishes there — what the paper's robot lacks (see
:doc:`/guides/stability`). :func:`mpfc.design_terminal` computes the terminal penalty E and
the largest level alpha of {E <= alpha} on which the decrease condition (10) holds, and
:func:`mpfc.check_stability` then passes every row. The same from the shell:
``mpfc check examples/designed_arc.toml --design --strict``.
"""

from pathlib import Path

import mpfc
from mpfc.analysis.plot import plot_result
from mpfc.files import problem_file as config

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

file = config.load(EXAMPLES / "designed_arc.toml")
designed = mpfc.design_terminal(file.path_following)
print(f"terminal level alpha = {designed.terminal_level:.4g}")
report = mpfc.check_stability(designed, x0=file.x0)
print(report.table())

# %%
# The closed loop with the designed ingredients, from 0.1 off the path. The value function
# is a certificate here: V_{k+1} - V_k <= -l_k (the applied interval's stage cost) on every
# step, within the tolerance of :meth:`mpfc.SimulationResult.certificate`.
result = mpfc.simulate(mpfc.Controller(designed), file.x0, duration=file.duration)
cert = result.certificate()
print(f"path error max {result.path_error_max:.3g} after {result.settle_time:g} s, end reached at "
      f"{result.time_to_end} s; certificate holds on {cert['satisfied']} of {cert['steps_checked']} steps")
figure = plot_result(result, file.path, output=file.model.h, output_names=("p1", "p2"),
                     title="designed arc: path following with designed terminal ingredients")
