"""Task-space paths for arms (mpfc.paths.task, SpatialArc): geometry against closed forms, the orientation rows,
the problem-file keys and their errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.paths import Line, SpatialArc, compose, on_plane, polyline, tool_path, waypoint_path
from mpfc.paths.task import rotation_error

TILT = math.radians(30)
NORMAL = np.array([-math.sin(TILT), 0.0, math.cos(TILT)])


def test_spatial_arc_and_line_compose_in_3d():
    arc = SpatialArc([0.0, 0.0, 1.0], 0.5, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], math.pi / 2)
    path = compose([arc, Line(arc.end_point, arc.end_point + [0.0, 0.0, 0.3])])
    assert path.theta_end == pytest.approx(0.5 * math.pi / 2 + 0.3)
    np.testing.assert_allclose(path(0.0), [0.5, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(arc.end_point, [0.0, 0.5, 1.0], atol=1e-12)  # right-handed about +z
    th = np.linspace(0, 0.5 * math.pi / 2, 50)
    np.testing.assert_allclose(np.linalg.norm(path(th)[:, :2], axis=1), 0.5, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(path.tangent(path.samples(101)), axis=1), 1.0, atol=1e-9)
    with pytest.raises(ConfigurationError, match=r"start_direction: expected a direction not parallel to normal"):
        SpatialArc([0, 0, 0], 1.0, [0, 0, 2], [0, 0, 1], 1.0)


def test_planar_path_on_a_tilted_plane_keeps_lengths_and_lies_on_it():
    flat = polyline([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1]], corner_radius=0.03)
    origin = np.array([0.45, 0.0, 0.35])
    board = on_plane(flat, origin=origin, normal=NORMAL, x_axis=[1, 0, 0])
    th = board.samples(301)
    pts = board(th)
    np.testing.assert_allclose((pts - origin) @ NORMAL, 0.0, atol=1e-12)  # on the plane
    np.testing.assert_allclose(np.linalg.norm(pts - origin, axis=1), np.linalg.norm(flat(th), axis=1), atol=1e-12)
    assert board.theta_end == flat.theta_end
    spline = waypoint_path([[0, 0, 0], [0.1, 0.05, 0.02], [0.2, 0.0, 0.05]])
    assert spline.dim == 3


def test_tool_path_orientation_rows_fixed_and_along_the_tangent():
    flat = polyline([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1]], corner_radius=0.03)
    board = on_plane(flat, origin=[0.45, 0.0, 0.35], normal=NORMAL, x_axis=[1, 0, 0])
    fixed = tool_path(board, z_axis=-NORMAL, x_axis=[1, 0, 0], posture_rows=7)
    assert fixed.dim == 3 + 9 + 7
    th = fixed.samples(51)
    rows = fixed(th)
    rot = rows[0, 3:12].reshape(3, 3, order="F")
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot[:, 2], -NORMAL, atol=1e-12)  # the tool points into the board
    np.testing.assert_allclose(rows[:, 12:], 0.0)
    framed = tool_path(board, z_axis=-NORMAL)
    out = framed(th)
    tang = board.tangent(th)
    np.testing.assert_allclose(out[:, 3:6], tang / np.linalg.norm(tang, axis=1, keepdims=True), atol=1e-9)
    # the angle between the rotations: 0 at the start, the corner's 90 deg turn at the end
    ang = rotation_error(out[:, 3:12], np.tile(out[0, 3:12], (th.size, 1)))
    assert ang[0] == pytest.approx(0.0, abs=1e-7) and ang[-1] == pytest.approx(math.pi / 2, abs=1e-9)
    with pytest.raises(ConfigurationError, match=r"x_axis: the path's tangent is parallel to z_axis"):
        tool_path(compose([Line([0, 0, 0], [0, 0, 1])]), z_axis=[0, 0, 1])
    with pytest.raises(ConfigurationError, match=r"path: expected a 3-D position path, got 2"):
        tool_path(flat, z_axis=[0, 0, 1])


PANDA_FILE = """
name = "panda_min"
[model]
urdf = "erd:panda"
base = "panda_link0"
tool = "panda_hand_tcp"
acceleration_limits = 10.0
orientation = "rotation"
[path]
kind = "segments"
segments = [{type = "line", start = [0.0, 0.0], end = [0.1, 0.0]}]
plane = {origin = [0.45, 0.0, 0.35], normal = [-0.5, 0.0, 0.866], x_axis = [1, 0, 0]}
tool_z_axis = [0.5, 0.0, -0.866]
tool_x_axis = [1, 0, 0]
[timing]
kind = "expression"
expression = "v + 0.01*(theta_end - theta)"
v_min = 0.0
v_max = 0.1
[controller]
horizon = 5
dt = 0.01
projection_indices = [0, 1, 2]
[path_following]
Q = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]
R = [1, 1, 1, 1, 1, 1, 1, 1]
[tracking]
speed = 0.1
[simulation]
x0 = [0, -0.785, 0, -2.356, 0, 1.571, 0.785, 0, 0, 0, 0, 0, 0, 0]
duration = 0.1
"""


def test_problem_file_urdf_model_and_task_path():
    pf = config.loads(PANDA_FILE)
    assert pf.model.nx == 14 and pf.model.ny == 12 and pf.path.dim == 12
    np.testing.assert_allclose(pf.path(0.0)[:3], [0.45, 0.0, 0.35], atol=1e-12)
    with pytest.raises(ConfigurationError, match=r"model.tool: unknown link 'hand'"):
        config.loads(PANDA_FILE.replace('tool = "panda_hand_tcp"', 'tool = "hand"'))
    with pytest.raises(ConfigurationError, match=r"model.acceleration_limits: required by the kinematic kind"):
        config.loads(PANDA_FILE.replace("acceleration_limits = 10.0\n", ""))
    with pytest.raises(ConfigurationError, match=r"model.catalogue: not allowed together with model.urdf"):
        config.loads(PANDA_FILE.replace('urdf = "erd:panda"', 'urdf = "erd:panda"\ncatalogue = "unicycle"'))
    with pytest.raises(ConfigurationError, match=r"model.posture: only for a model made from a URDF"):
        config.loads(PANDA_FILE.replace('urdf = "erd:panda"\nbase = "panda_link0"\ntool = "panda_hand_tcp"\n'
                                        'acceleration_limits = 10.0\norientation = "rotation"',
                                        'catalogue = "unicycle"\nposture = [0.0]'))
    with pytest.raises(ConfigurationError, match=r"path.tool_x_axis: only together with path.tool_z_axis"):
        config.loads(PANDA_FILE.replace("tool_z_axis = [0.5, 0.0, -0.866]\n", ""))
