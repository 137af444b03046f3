"""PathFollowingProblem's fields by concern: the records of mpfc.problem.concerns hold every field once,
read the checked values, and follow a changed problem; the constructor takes the flat keywords."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mpfc
from mpfc.problem.concerns import CHECKED, CONCERNS

_NOT_GROUPED = {"model", "path", "timing", "validate"}  # what the problem is, and how strictly it is built


def test_every_field_is_in_exactly_one_concern():
    init = [f.name for f in dataclasses.fields(mpfc.PathFollowingProblem) if f.init]
    sources = [src for cls in CONCERNS.values() for src in cls.SOURCES.values()]
    assert sorted(sources) == sorted(set(init) - _NOT_GROUPED)  # sorted lists: a field in two records shows twice
    for cls in CONCERNS.values():  # each record's SOURCES names exactly its own fields, in order
        assert list(cls.SOURCES) == [f.name for f in dataclasses.fields(cls)]
    assert set(CHECKED) <= set(sources)


def test_the_records_hold_the_checked_values(unicycle_model, line_path):
    prob = mpfc.PathFollowingProblem(
        unicycle_model, line_path, mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
        Q=[1, 2, 3, 4], R=[5, 6, 7], horizon=7, dt=0.05, substeps=3, u_ref=[0.5, 0.0], v_ref=0.1,
        terminal_level=3.5, terminal_on_path=True, constraint_limits=None, projection_indices=(0, 1),
        progress_weight=0.25,
    )
    for name, cls in CONCERNS.items():
        assert type(getattr(prob, name)) is cls
    assert dataclasses.astuple(prob.discretization) == (7, 0.05, 3)
    cost = prob.cost
    np.testing.assert_array_equal(cost.Q, np.diag([1.0, 2, 3, 4]))  # the diagonal given, the matrix read
    np.testing.assert_array_equal(cost.R, np.diag([5.0, 6, 7]))
    np.testing.assert_array_equal(cost.u_ref, [0.5, 0.0])
    assert (cost.v_ref, cost.function, cost.progress_weight, cost.speed_weight) == (0.1, None, 0.25, 0.0)
    term = prob.terminal
    np.testing.assert_array_equal(term.weight, cost.Q)  # the terminal weight defaults to Q
    assert (term.level, term.on_path, term.braking, term.cost, term.constraint) == (3.5, True, None, None, None)
    assert prob.constraints.limits.shape == (0,) and prob.constraints.corridor is None and prob.constraints.soft is None
    assert dataclasses.astuple(prob.error_measure) == ((0, 1), "projection", None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        prob.terminal.level = 1.0  # type: ignore[misc]


def test_the_records_follow_a_changed_problem(unicycle_model, line_path):
    prob = mpfc.PathFollowingProblem(unicycle_model, line_path, mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
                                     Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1)
    new = prob.replace(terminal_weight=[9, 9, 9, 9], terminal_level=2.0)  # the fast path of Controller.update
    np.testing.assert_array_equal(new.terminal.weight, 9 * np.eye(4))
    assert new.terminal.level == 2.0 and prob.terminal.level is None
    np.testing.assert_array_equal(prob.terminal.weight, np.eye(4))


def test_fields_after_the_timing_law_are_keywords(unicycle_model, line_path):
    timing = mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5)
    with pytest.raises(TypeError, match="positional"):
        mpfc.PathFollowingProblem(unicycle_model, line_path, timing, [1, 1, 1, 1], [1, 1, 1], 5, 0.1)  # type: ignore[misc]
    with pytest.raises(TypeError, match="horizon"):
        mpfc.PathFollowingProblem(unicycle_model, line_path, timing, Q=[1, 1, 1, 1], R=[1, 1, 1], dt=0.1)  # type: ignore[call-arg]
