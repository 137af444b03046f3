"""Records built by position on the hot path, pinned: every field arrives in its own field.

ControlStep is built by generated constructors from its values in field order
(mpfc.control.step.control_step, lazy_control_step): about a microsecond against several for
the dataclass's keywords. These tests give every field a distinct sentinel, at the
constructors and at the controller's two call sites (a nominal and a failed step), so that
two swapped values of one type fail here.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import types

import numpy as np
import pytest

import mpfc
from mpfc.control import controller as controller_module
from mpfc.control.policy import PolicyAction
from mpfc.control.step import NO_SLACK, PREDICTIONS, Predicted, control_step, lazy_control_step
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.solvers import SolverStatus

FIELDS = ("u", "v", "theta", "t_pred", "x_pred", "u_pred", "theta_pred", "v_pred", "status", "fallback", "iterations",
          "solve_time", "preparation_time", "feedback_time", "cost", "message", "action", "cold_start", "slack",
          "wall_time")


def test_the_constructors_take_every_field_in_field_order():
    """The field order the call sites rely on; a field added or moved fails here first."""
    assert tuple(f.name for f in dataclasses.fields(mpfc.ControlStep)) == FIELDS
    sentinels = [object() for _ in FIELDS]
    eager = control_step(*sentinels)
    assert all(getattr(eager, n) is s for n, s in zip(FIELDS, sentinels, strict=True))
    rest = [s for n, s in zip(FIELDS, sentinels, strict=True) if n not in PREDICTIONS]
    lean = lazy_control_step(*rest, "the predicted")
    assert vars(lean) == {**{n: s for n, s in zip(FIELDS, sentinels, strict=True) if n not in PREDICTIONS},
                          "_predicted": "the predicted"}
    with pytest.raises(TypeError):
        control_step(*sentinels[:-1])


def test_a_lazy_steps_predictions_come_from_their_own_fields_of_predicted():
    """Predicted's fields by name: each prediction is made from the ones it needs."""
    nx, nu, N = 2, 1, 3
    x = np.arange(100.0, 100.0 + 4 * (N + 1))  # z = [x (2), theta]: rows of 3, one spare entry per stage
    z_index = np.arange(4 * (N + 1)).reshape(N + 1, 4)[:, :3]
    plan = np.array([[1.0, 0.1], [2.0, 0.2], [3.0, 0.3]])
    p = Predicted(t=7.0, offsets=np.array([0.0, 0.5, 1.0, 1.5]), x=x, z_index=z_index, nx=nx, plan=plan, nu=nu,
                  no_v=None, w_lb=np.array([-10.0, -10.0]), w_ub=np.array([10.0, 10.0]))
    s = lazy_control_step(*[None] * (len(FIELDS) - len(PREDICTIONS)), p)
    np.testing.assert_array_equal(s.t_pred, [7.0, 7.5, 8.0, 8.5])
    np.testing.assert_array_equal(s.x_pred, x[z_index][:, :2])
    np.testing.assert_array_equal(s.theta_pred, x[z_index][:, 2])
    np.testing.assert_array_equal(s.u_pred, plan[:, :1])
    np.testing.assert_array_equal(s.v_pred, [0.1, 0.2, 0.3])
    tracking = lazy_control_step(*[None] * (len(FIELDS) - len(PREDICTIONS)), p._replace(no_v=np.full(N, np.nan)))
    assert np.isnan(tracking.v_pred).all() and tracking.u_pred.shape == (N, nu)


class _Sentinel:
    """The real back-end's solution with sentinel numbers for everything the record copies."""

    OUT = {"f": 1234.5, "iterations": 4321, "message": "sentinel message", "solve_time": 0.0375, "feedback_time": 0.0125}

    def __init__(self, real, status=SolverStatus.SUCCESS):
        self.real, self.status, self.build = real, status, real.build

    def _mark(self, out):
        return dataclasses.replace(out, status=self.status, **self.OUT)

    def solve_first(self, x0, params, *, capped=False):
        return dataclasses.replace(self.real.solve_first(x0, params, capped=capped), **self.OUT)

    def prepare(self, *args):
        self.real.prepare(*args)

    def feedback(self, params):
        return self._mark(self.real.feedback(params))


@pytest.fixture
def sentinel_clock(monkeypatch):
    """The controller's clock: 1, 2, 4, 8, ... s, so that every timer is a distinct number."""
    ticks = (float(2 ** k) for k in itertools.count())
    monkeypatch.setattr(controller_module, "time", types.SimpleNamespace(perf_counter=lambda: next(ticks)))


def _controller(status=SolverStatus.SUCCESS):
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"))
    c.backend = _Sentinel(c.backend, status)
    return c


def test_every_field_of_a_nominal_step_comes_from_its_source(sentinel_clock):
    c = _controller()
    first = c.feedback(np.asarray(ROBOT_X0, dtype=float))
    assert first.cold_start and first.status is SolverStatus.SUCCESS
    c.prepare()
    x = np.asarray(first.x_pred[1]) + np.array([1e-3, -1e-3, 0.0])
    s = c.feedback(x)
    tr, nu = c.transcription, c.problem.model.nu
    sol = c._good[0]
    w = sol[tr.w_index]
    assert (s.status, s.fallback, s.action, s.cold_start) == (SolverStatus.SUCCESS, False, PolicyAction.NOMINAL, False)
    assert (s.iterations, s.solve_time, s.cost, s.message) == (4321, 0.0375, 1234.5, "sentinel message")
    assert s.preparation_time == c._preparation_time and s.wall_time == c._wall
    timers = (s.solve_time, s.preparation_time, s.feedback_time, s.wall_time)
    assert len(set(timers)) == 4, timers
    np.testing.assert_array_equal(s.u, np.clip(w[0, :nu], c.problem.model.u_lb, c.problem.model.u_ub))
    assert s.v == w[0, nu] and s.theta == c._theta_prev and s.v != s.theta
    assert s.slack is NO_SLACK
    t = c.problem.dt  # the second step's default time
    np.testing.assert_array_equal(s.t_pred, t + c.problem.dt * np.arange(tr.horizon + 1))
    z = sol[tr.z_index]
    np.testing.assert_array_equal(s.x_pred, z[:, :3])
    np.testing.assert_array_equal(s.theta_pred, z[:, 3])
    np.testing.assert_array_equal(s.u_pred, np.clip(w, tr.ocp.w_lb, tr.ocp.w_ub)[:, :nu])
    np.testing.assert_array_equal(s.v_pred, np.clip(w, tr.ocp.w_lb, tr.ocp.w_ub)[:, nu])


def test_every_field_of_a_failed_step_comes_from_its_source(sentinel_clock):
    c = _controller()
    first = c.feedback(np.asarray(ROBOT_X0, dtype=float))
    c.prepare()
    c.backend.status = SolverStatus.MAX_ITER
    warm = c._prep.x0.copy()  # the shifted plan the failed step records
    previous_plan = c._policy.plan.copy() if getattr(c._policy, "plan", None) is not None else None
    s = c.feedback(np.asarray(first.x_pred[1]))
    tr, nu = c.transcription, c.problem.model.nu
    assert (s.status, s.fallback, s.action, s.cold_start) == (SolverStatus.MAX_ITER, True, PolicyAction.PLAN, False)
    assert (s.iterations, s.solve_time) == (4321, 0.0375) and math.isnan(s.cost)
    assert s.message.startswith("sentinel message")
    assert s.preparation_time == c._preparation_time and s.wall_time == c._wall
    assert len({s.solve_time, s.preparation_time, s.feedback_time, s.wall_time}) == 4
    z = warm[tr.z_index]
    np.testing.assert_array_equal(s.x_pred, z[:, :3])
    np.testing.assert_array_equal(s.theta_pred, z[:, 3])
    np.testing.assert_array_equal(s.t_pred, c.problem.dt + c.problem.dt * np.arange(tr.horizon + 1))
    assert s.u_pred.shape == (tr.horizon, nu) and s.v_pred.shape == (tr.horizon,)
    np.testing.assert_array_equal(s.u, np.clip(s.u_pred[0], c.problem.model.u_lb, c.problem.model.u_ub))
    assert s.v == s.v_pred[0] and s.theta == c._theta_prev and s.v != s.theta
    if previous_plan is not None:
        np.testing.assert_array_equal(s.u_pred[:-1], previous_plan[1:, :nu])
