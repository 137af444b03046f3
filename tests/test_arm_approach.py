"""The joint-space approach of a URDF arm (examples/panda_board.toml): a start whose tool is far from
the path, or whose configuration is past a joint limit, reaches the path or is reported."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc.control.approach import Approach, ApproachMode
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
READY = np.r_[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, np.zeros(7)]  # the Panda's ready pose, at rest


@pytest.fixture(scope="module")
def panda():
    return config.load(EXAMPLES / "panda_board.toml")


def _run(pf, x0, duration, mode):
    """The file's loop from ``x0`` on the nominal plant (the controller's model), with the approach ``mode``."""
    plant = mpfc.Plant(pf.model, pf.path_following.dt)
    return Scenario(replace(pf, x0=x0, duration=duration, approach=mode), plant=plant).run()


@pytest.mark.slow
def test_the_configuration_search_holds_the_tool_as_the_path_prescribes(panda):
    """The search matches the tool's orientation too (weighted by Q), not only its position."""
    ctl = panda.controller()
    appr = Approach(ctl, ApproachMode(joints=tuple(range(7))))
    theta = 0.5 * (panda.path.theta_start + panda.path.theta_end)
    q = appr.configuration(READY, theta)
    lo, hi = panda.model.x_lb[:7], panda.model.x_ub[:7]
    assert np.all(q > lo) and np.all(q < hi)
    x = READY.copy()
    x[:7] = q
    y, r = panda.model.output_of(x), np.asarray(panda.path(theta), dtype=float).ravel()
    assert np.linalg.norm(y[:3] - r[:3]) < 1e-6  # measured: 1e-12 (the tool on the path)
    assert np.abs(y[3:12] - r[3:12]).max() < 1e-3  # measured: 3e-8 (held normal to the board)


@pytest.mark.slow
def test_a_start_past_a_joint_limit_is_brought_to_the_path_in_joint_space(panda):
    m = panda.model
    x0 = panda.x0.copy()
    x0[5] = m.x_ub[5] + 0.1  # joint 6 0.1 rad past its upper limit: the tool 0.27 m from the path
    r = _run(panda, x0, 2.5, ApproachMode(joints=tuple(range(7))))
    assert r.status[0] == "infeasible_initial_state"  # the paper's MPFC cannot start there: reported
    steps = np.flatnonzero(r.approach)
    assert steps.size and steps[0] == 1  # the approach starts at once
    assert r.status_counts["success"] == r.steps - 1
    back = steps[-1] + 1  # measured: the joints inside their limits by 0.2 s, on the path at 1.96 s
    assert back * r.dt < 2.3
    inside = np.all((r.x[30:] >= m.x_lb - 1e-9) & (r.x[30:] <= m.x_ub + 1e-9), axis=1)
    assert inside.all()
    assert r.path_error[back:].max() < 0.01  # measured: 3e-3 at the hand-over, then 3e-7
    assert r.path_error[-1] < 1e-4
    assert r.theta[-1] > r.theta[back] + 0.05  # along the path after it (measured: 0.13 to 0.27 of 0.61)


@pytest.mark.slow
def test_without_the_approach_a_start_past_a_limit_is_reported_by_the_bound(panda):
    x0 = panda.x0.copy()
    x0[5] = panda.model.x_ub[5] + 0.1
    step = panda.controller().step(x0)
    assert step.status is mpfc.SolverStatus.INFEASIBLE_INITIAL_STATE and step.fallback
    assert step.message.startswith("x_ub[5] (q6 <= 3.7025): got q6 = 3.8025")


@pytest.mark.slow
def test_a_start_with_the_tool_far_from_the_path_reaches_it(panda):
    x0 = READY.copy()
    x0[0] = 0.8  # the ready pose swung about the base: the tool 0.26 m from the path
    r = _run(panda, x0, 2.0, ApproachMode(joints=tuple(range(7))))
    assert r.path_error[0] > 0.2
    assert r.verdict.passed, r.verdict  # measured: reached the path's end at 1.1 s (the paper's MPFC, no approach)
    assert r.path_error[-1] < 1e-3
