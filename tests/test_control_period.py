"""A control period that divides dt: the loop samples every dt/m on the same OCP of N intervals of dt.

Each step solves the OCP from the measurement at k * dt/m and warm-starts from the last plan
shifted by 1/m of an interval (mpfc.control.controller.fractional_shift); the exported C
package's shift does the same arithmetic, so its loop equals Python's.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc import deploy
from mpfc.control.controller import control_ticks, fractional_shift
from mpfc.files import problem_file as config
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from test_deploy import _inject

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
HAS_CC = shutil.which("gcc") is not None and shutil.which("make") is not None


def _sqp(backend: str) -> mpfc.SolverOptions:
    """``backend``'s options with the package's own cold start (the Gauss-Newton SQP)."""
    opts = mpfc.SolverOptions(backend=backend)
    return replace(opts, **{backend: replace(opts.settings, cold_start="sqp")})


def test_a_control_period_must_divide_dt():
    assert control_ticks(None, 0.1) == (0.1, 1)
    assert control_ticks(0.1, 0.1) == (0.1, 1)
    period, ticks = control_ticks(0.001, 0.01)
    assert ticks == 10 and period == 0.01 / 10
    for bad in (0.003, 0.02, 0.0, -0.01, float("nan"), "0.01", True):
        with pytest.raises(mpfc.ConfigurationError, match=r"^control_period: expected a divisor of dt = 0\.01 s, got"):
            control_ticks(bad, 0.01)
    problem = robot_problem(horizon=5)
    with pytest.raises(mpfc.ConfigurationError, match=r"^control_period: expected a divisor of dt = 0\.1 s, got 0\.03"):
        mpfc.Controller(problem, control_period=0.03)
    with pytest.raises(mpfc.ConfigurationError, match=r"^input_delay: expected 0 with control_period = 0\.05 < dt"):
        mpfc.Controller(problem, control_period=0.05, input_delay=1)


def test_the_problem_files_control_period_is_checked():
    data = config.read(EXAMPLES / "robot.toml")
    data["controller"]["control_period"] = 0.01
    pf = config.from_dict(data)
    assert pf.control_period == 0.1 / 10
    data["controller"]["control_period"] = 0.03
    with pytest.raises(mpfc.ConfigurationError,
                       match=r"^controller\.control_period: expected a divisor of dt = 0\.1 s, got 0\.03"):
        config.from_dict(data)
    data["controller"]["control_period"] = 0.05
    data["controller"]["input_delay"] = 1
    with pytest.raises(mpfc.ConfigurationError, match=r"^controller\.input_delay: expected 0 with control_period"):
        config.from_dict(data)


def test_the_fractional_shift_moves_a_plan_by_a_fraction_of_an_interval():
    ctl = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="rti"))
    tr = ctl.transcription
    rng = np.random.default_rng(0)
    x = rng.standard_normal(tr.lbx.size)
    full = tr.shift(x)
    # (to round-off: a controller whose period is dt shifts by Transcription.shift itself)
    np.testing.assert_allclose(fractional_shift(tr, x, full, 1), full, rtol=0, atol=1e-15)
    half = fractional_shift(tr, x, full, 2)
    z, w = tr.unpack(x)
    zh, wh = tr.unpack(half)
    np.testing.assert_allclose(zh[:-1], 0.5 * (z[:-1] + z[1:]), rtol=0, atol=1e-15)  # the stages' midpoints
    np.testing.assert_allclose(wh[:-1], 0.5 * (w[:-1] + w[1:]), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(wh[-1], w[-1])  # the last input is held


@pytest.mark.slow
def test_a_control_period_of_dt_is_the_loop_of_today_exactly():
    problem = robot_problem(horizon=10)
    opts = mpfc.SolverOptions(backend="rti")
    kw = dict(duration=3.0, stop_at_end=False)
    base = mpfc.simulate(mpfc.Controller(problem, options=opts), ROBOT_X0, **kw)
    same = mpfc.simulate(mpfc.Controller(problem, options=opts, control_period=problem.dt), ROBOT_X0, **kw)
    assert same.steps == base.steps == 30
    np.testing.assert_array_equal(same.u, base.u)
    np.testing.assert_array_equal(same.theta, base.theta)
    np.testing.assert_array_equal(same.x, base.x)


@pytest.mark.slow
def test_a_control_period_of_a_tenth_of_dt_follows_the_path():
    problem = robot_problem(horizon=10)
    ctl = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="rti"), control_period=problem.dt / 10)
    r = mpfc.simulate(ctl, ROBOT_X0, duration=6.0, stop_at_end=False)
    assert r.steps == 600 and r.dt == pytest.approx(0.01) and r.meta["control_period"] == pytest.approx(0.01)
    np.testing.assert_allclose(np.diff(r.t), 0.01, rtol=1e-9)
    assert r.status_counts["success"] == 600
    settled = r.path_error[r.t >= 2.0]
    assert np.median(settled) < 0.03  # measured: 0.0112 (0.0027 at the control period dt)
    assert settled.max() < 0.05  # measured: 0.0178
    assert r.theta[-1] - r.theta[0] > 1.0  # measured: 1.72 (theta from -3.19 to -1.48; 2.01 at dt)
    assert np.all(np.diff(r.theta) > -1e-9)  # forward along the path at every step


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CC, reason="needs gcc and make")
@pytest.mark.parametrize("backend", ["rti", "riccati"])
def test_the_c_package_at_a_tenth_of_dt_equals_python(backend, tmp_path):
    problem = robot_problem(horizon=10)
    opts = _sqp(backend)
    py = mpfc.Controller(problem, options=opts, control_period=problem.dt / 10)
    deploy.export(py, tmp_path)
    cc = deploy.load(tmp_path, problem, options=opts, gen_cflags="-O0")
    assert (cc.control_period, cc.ticks) == (py.control_period, 10)
    # a plan's rows used by age // 10 (8 failures); then 96 > (N - 1) * 10 = 90 failures: safe stops
    failing = set(range(40, 48)) | set(range(95, 191))
    for c in (py, cc):
        _inject(c, failing, mpfc.SolverStatus.MAX_ITER)
    kw = dict(duration=2.0, stop_at_end=False)
    rp, rc = mpfc.simulate(py, ROBOT_X0, **kw), mpfc.simulate(cc, ROBOT_X0, **kw)
    assert rc.steps == rp.steps == 200
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(rc.theta, rp.theta, rtol=0, atol=1e-9)
    assert rc.action == rp.action and rc.status == rp.status
    # 8 + 90 plan steps and 6 safe stops of the injected failures (riccati: one failure of its own more)
    assert rc.action.count("plan") >= 98 and 5 <= rc.action.count("safe_stop") <= 6
