"""Paths r(theta) and everything measured against them.

The path is the geometric reference of path following: a curve in output space, parametrized
by theta. This layer knows nothing of models or controllers:

- :mod:`~mpfc.paths.path`: :class:`Path` (a CasADi expression of theta) and its data,
- :mod:`~mpfc.paths.splines`: paths through waypoints and measured samples,
- :mod:`~mpfc.paths.segments`: lines and arcs (planar or in 3-D) composed into one arc-length path,
- :mod:`~mpfc.paths.task`: task-space paths of robot arms (a planar path on a tilted plane, the
  tool's orientation along a path),
- :mod:`~mpfc.paths.projection`: the closest-point projection of eq. (8a),
- :mod:`~mpfc.paths.frame`: lateral and lag errors in the path's frame,
- :mod:`~mpfc.paths.corridor`: corridors, speed limits and the contouring error model,
- :mod:`~mpfc.paths.piecewise`, :mod:`~mpfc.paths.polynomial`: piecewise functions whose
  numbers are parameters of the generated code.
"""

from mpfc.paths.corridor import Corridor, SpeedLimit
from mpfc.paths.path import Path, PathData
from mpfc.paths.projection import Projector
from mpfc.paths.segments import Arc, Line, SpatialArc, compose, polyline
from mpfc.paths.splines import sample_path, waypoint_path, with_heading
from mpfc.paths.task import on_plane, tool_path

__all__ = ["Path", "PathData", "Projector", "Corridor", "SpeedLimit", "waypoint_path", "sample_path", "with_heading",
           "Line", "Arc", "SpatialArc", "compose", "polyline", "on_plane", "tool_path"]
