"""
Watching a run: the robot, animated
===================================

:func:`mpfc.analysis.animate.animate` draws each closed loop of a comparison in its own panel, side by
side: the robot at its measured pose (the unicycle has no size: a nominal body), the path
(grey), the trajectory so far (black), the controller's prediction over the horizon at that
step (blue) and the path point r(theta(t_k)) it aims at (red). Path following (left) slows
theta down in the sharp turns and stays on the path; tracking (right) follows its schedule
and cuts them. The same from the shell::

    mpfc robot --out out/robot
    mpfc animate out/robot/path_following.npz out/robot/tracking.npz --out robot.gif --stride 3
"""

import tempfile
from pathlib import Path

import mpfc
from mpfc.analysis.animate import animate
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem, robot_tracking_problem

runs = [mpfc.simulate(mpfc.Controller(p), ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
        for p in (robot_problem(), robot_tracking_problem())]
info = animate(runs, Path(tempfile.mkdtemp(prefix="mpfc_gallery_")) / "robot.gif", stride=5, dpi=72)
print(f"{info.frames} frames of {info.width} x {info.height} pixels at {info.fps:g} fps")
animation = info.path
