"""
A Franka Panda from its URDF: a figure on a tilted board, against MuJoCo
========================================================================

The Panda's seven joints (its URDF from ``example-robot-data``, through :func:`mpfc.models.from_urdf`)
draw a rounded rectangle on a board tilted by 30 degrees, the tool held normal to the board and
the posture term holding the redundant joint. The plant is MuJoCo with a 0.5 kg payload and
joint friction, driven at 1 kHz by computed torque from the nominal URDF model.

The same from the shell: ``mpfc run examples/panda_board.toml --out out/panda_board``.
"""

import tempfile
from pathlib import Path

from mpfc.analysis.animate import animate
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

try:
    EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
except NameError:  # run interactively from docs/gallery
    EXAMPLES = Path.cwd().parents[1] / "examples"

problem = config.load(EXAMPLES / "panda_board.toml")
print(f"{problem.name}: {problem.description}")
result = Scenario(problem).run()
print(f"path error mean {1e3 * result.path_error_mean:.2f} mm, max {1e3 * result.path_error_max:.2f} mm; "
      f"end reached at t = {result.t[-1]:.2f} s")

# %%
# The arm's links in 3-D, the board's path (grey), the prediction (blue) and r(theta) (red).
info = animate(result, Path(tempfile.mkdtemp(prefix="mpfc_gallery_")) / "panda.gif", stride=10, dpi=72)
print(f"{info.frames} frames of {info.width} x {info.height} pixels")
animation = info.path
