"""The approach mode's connecting curve (``ApproachMode(kind="connect")``) on output-space car-like models.

The user-written examples ``examples/unicycle_output.toml`` (a unicycle on a closed lemniscate)
and ``examples/bicycle_output.toml`` (a kinematic bicycle on a winding road) follow paths in their
output space (x, y), so there is no weight to relax. From starts facing away from the path their
paper MPFC comes to rest (turning towards the path takes longer than the 2 s horizon sees). The
connecting curve is a Dubins curve from the pose onto the path ahead (:mod:`mpfc.paths.dubins`).
The loops run on the rti back-end (the measured figures below are its).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpfc
from mpfc.control.approach import Approach, ApproachMode
from mpfc.files import problem_file as config
from mpfc.paths.dubins import WORDS, _word, dubins_path
from mpfc.scenario import Scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

coords = st.floats(-4.0, 4.0, allow_nan=False)
angles = st.floats(-4.0, 4.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(coords, coords, angles, coords, coords, angles, st.floats(0.05, 2.0))
def test_a_dubins_curve_joins_the_two_poses_at_unit_speed_and_is_the_shortest_word(x0, y0, h0, x1, y1, h1, rho):
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    if math.hypot(x1 - x0, y1 - y0) < 1e-3:
        return
    path = dubins_path(p0, h0, p1, h1, rho)
    L = path.theta_end
    np.testing.assert_allclose(np.asarray(path(0.0), float).ravel(), p0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(path(L), float).ravel(), p1, atol=1e-8)
    np.testing.assert_allclose(np.asarray(path.dr(0.0), float).ravel(), [math.cos(h0), math.sin(h0)], atol=1e-8)
    np.testing.assert_allclose(np.asarray(path.dr(L), float).ravel(), [math.cos(h1), math.sin(h1)], atol=1e-8)
    th = np.linspace(0.0, L, 801)
    slope = np.asarray(path.dr(th.reshape(1, -1)), float)
    np.testing.assert_allclose(np.linalg.norm(slope, axis=0), 1.0, atol=1e-9)  # theta is the arc length
    steps = np.linalg.norm(np.diff(np.asarray(path(th), float), axis=0), axis=1)
    assert steps.max() <= (th[1] - th[0]) * (1 + 1e-9)  # no jump between the pieces
    others = [w[0] for w in (_word(p0, h0, p1, h1, rho, t) for t in WORDS.values()) if w is not None]
    assert L <= min(others) + 1e-9


def test_bad_dubins_arguments_are_named():
    with pytest.raises(mpfc.ConfigurationError, match="radius: expected a positive number"):
        dubins_path([0, 0], 0.0, [1, 0], 0.0, 0.0)
    with pytest.raises(mpfc.ConfigurationError, match="start: expected 2 entries"):
        dubins_path([0, 0, 0], 0.0, [1, 0], 0.0, 1.0)


@pytest.fixture(scope="module")
def unicycle():
    return config.load(EXAMPLES / "unicycle_output.toml")


@pytest.fixture(scope="module")
def bicycle():
    return config.load(EXAMPLES / "bicycle_output.toml")


def _controller(pf) -> mpfc.Controller:
    return mpfc.Controller(pf.path_following, options=mpfc.SolverOptions(backend="rti"), policy=pf.policy)


def _loop(pf, ctl, x0, approach, duration):
    run = dataclasses.replace(pf, x0=np.asarray(x0, dtype=float), duration=duration)
    return Scenario(run, controller=ctl, approach=approach).run()


def test_the_files_approach_table_is_the_path_following_loops_default(unicycle, bicycle):
    assert unicycle.approach == ApproachMode(kind="connect", heading=2)
    assert bicycle.approach.connect_radius == 0.8
    assert Scenario(unicycle).approach is unicycle.approach
    assert Scenario(unicycle, "tracking").approach is None
    assert Scenario(unicycle, approach=None).approach is None


@pytest.mark.slow
def test_an_output_space_unicycle_at_rest_across_its_path_reaches_the_end_with_the_mode(unicycle):
    ctl = _controller(unicycle)
    x0 = [0.204, -0.165, 1.974]  # on the lemniscate's crossing, facing across it
    off = _loop(unicycle, ctl, x0, None, 30.0)
    assert off.stalled_at is not None and off.time_to_end is None  # measured: at rest from t = 0, stalled at 3 s
    assert np.abs(off.u[:, 0]).max() < 1e-3  # it never drove
    approach = Approach(ctl, unicycle.approach)
    on = _loop(unicycle, ctl, x0, approach, 30.0)
    assert on.time_to_end is not None and on.time_to_end < 25.0  # measured 14.3 s (54 approach steps)
    assert on.approach.any() and not on.approach[-1]  # the curve, then the paper's MPFC to the end
    assert approach.approach.rebuilds == 0  # every connecting curve is a value update of the same code
    assert on.path_error[-1] < 1e-4  # measured 1.5e-8


@pytest.mark.slow
def test_an_output_space_bicycle_facing_away_from_its_road_reaches_the_end_with_the_mode(bicycle):
    ctl = _controller(bicycle)
    x0 = [1.95, 0.768, -2.154, 0.0]  # beside the road, facing back along it
    off = _loop(bicycle, ctl, x0, None, 40.0)
    assert off.stalled_at is not None and off.time_to_end is None  # measured: stalled at 3 s, 0.25 m off the road
    on = _loop(bicycle, ctl, x0, Approach(ctl, bicycle.approach), 40.0)
    assert on.time_to_end is not None and on.time_to_end < 38.0  # measured 33.2 s (131 approach steps)
    assert on.path_error[-1] < 1e-4  # measured 5.0e-6
    assert on.approach.any()
    # the car cannot turn tighter than its steering allows: the state bound held on the plant
    assert np.abs(on.x[:, 3]).max() <= 0.6 + 1e-6


@pytest.mark.slow
def test_a_loop_that_never_stalls_is_the_same_loop_with_the_mode(unicycle):
    ctl = _controller(unicycle)
    x0 = [2.2, 0.0, 1.5708]  # the file's start, beside the path and facing along it
    off = _loop(unicycle, ctl, x0, None, 8.0)
    on = _loop(unicycle, ctl, x0, Approach(ctl, unicycle.approach), 8.0)
    assert not on.approach.any()
    np.testing.assert_array_equal(on.u, off.u)


@pytest.mark.parametrize(("table", "message"), [
    ('kind = "spiral"', "approach.kind: expected one of 'relax', 'connect', 'joints', got 'spiral'"),
    ('heading = 1.5', "approach.heading: expected an integer >= 0, got 1.5"),
    ('heading = 7', "approach.heading: expected the index of one of the model's 3 states, got 7"),
    ('kind = "joints"', "approach.joints: expected the indices of the joint states for kind 'joints', got none"),
    ('connect_radius = -1', "approach.connect_radius: expected a non-negative number, got -1"),
    ('kind = "relax"', "approach.kind: the projection measures every output, so 'relax' has nothing to relax"),
    ('angles = "psi"', "approach.angles: expected an array of state indices, got 'psi'"),
])
def test_a_bad_approach_table_names_its_key(table, message):
    text = (EXAMPLES / "unicycle_output.toml").read_text()
    text = text.replace('kind = "connect"                         # a curve from the position, along the heading, '
                        'onto the path ahead\nheading = 2                              # psi', table)
    with pytest.raises(mpfc.ConfigurationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        config.loads(text, base_dir=EXAMPLES)
