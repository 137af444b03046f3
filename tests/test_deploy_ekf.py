"""The EKF in the exported C package: refusals, the C closed loop with the filter against Python's, its fallback."""

from __future__ import annotations

import ctypes
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc import deploy
from mpfc.estimation import DisturbanceModel, EKFSettings, Estimation, Measurement, MheSettings
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.solvers import RtiSettings

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make")


def _estimation(kind: str = "ekf") -> Estimation:
    m = robot_problem(horizon=5).model
    return Estimation(Measurement.of_states(m, ["x1", "x2"], noise=0.0), DisturbanceModel("input"), kind=kind,
                      settings=EKFSettings(compiled=False), mhe=MheSettings(solver=mpfc.SolverOptions(backend="riccati")))


def _slow_plant(m: mpfc.Model) -> mpfc.Model:
    """The robot's plant with its speed 0.8 times the commanded one (what d_hat absorbs)."""
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    return mpfc.Model(dynamics=ca.Function("f_slow", [x, u], [m.f(x, ca.vertcat(0.8 * u[0], u[1]))]),
                      states=m.state_names, inputs=m.input_names)


def test_an_mhe_and_the_sensitivity_feedback_are_refused_with_the_reason(tmp_path):
    est = _estimation()
    prob = est.problem(robot_problem(horizon=5))
    sens = mpfc.Controller(prob, options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(feedback="sensitivity")))
    with pytest.raises(mpfc.ConfigurationError, match=r"rti.feedback: 'sensitivity' with an estimator"):
        deploy.export(sens, tmp_path / "sens", estimator=est.estimator(robot_problem(horizon=5)))
    rti = mpfc.Controller(prob, options=mpfc.SolverOptions(backend="rti"))
    mhe = _estimation("mhe").estimator(robot_problem(horizon=5))
    with pytest.raises(mpfc.ConfigurationError, match=r"estimator: expected None or an mpfc.estimation.ExtendedKalmanFilter"
                                                      r".*moving-horizon estimator's solve is Python's"):
        deploy.export(rti, tmp_path / "mhe", estimator=mhe)
    nominal = mpfc.Controller(robot_problem(horizon=5), options=mpfc.SolverOptions(backend="rti"))
    with pytest.raises(mpfc.ConfigurationError, match=r"controller: expected a model with the disturbance parameters "
                                                      r"\['d_u1', 'd_u2'\]"):
        deploy.export(nominal, tmp_path / "nominal", estimator=est.estimator(robot_problem(horizon=5)))
    assert not (tmp_path / "sens").exists() and not (tmp_path / "nominal").exists()


@needs_gcc
@pytest.mark.slow
@pytest.mark.parametrize("backend", ["rti", "riccati"])
def test_the_c_closed_loop_with_the_ekf_equals_python(backend, tmp_path):
    est = _estimation()
    nominal = robot_problem(horizon=5)
    prob = est.problem(nominal)
    options = mpfc.SolverOptions(backend=backend)
    py, ekf = deploy.python_twin(prob, options), est.estimator(nominal)
    deploy.export(py, tmp_path, x0=ROBOT_X0, steps=40, estimator=ekf)
    cc = deploy.load_estimated(tmp_path, prob, ekf.augmented.measurement, gen_cflags="-O0", options=options)
    plant = _slow_plant(nominal.model)
    rp = mpfc.simulate(py, ROBOT_X0, duration=4.0, plant=plant, estimator=ekf, stop_at_end=False)
    rc = mpfc.simulate(cc, ROBOT_X0, duration=4.0, plant=plant, stop_at_end=False)
    x_hat = np.array([e[0] for e in cc.estimates])
    d_hat = np.array([e[1] for e in cc.estimates])
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(x_hat, rp.x_hat, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(d_hat, rp.d_hat, rtol=0, atol=1e-9)  # measured: 0.0
    assert [e[2] for e in cc.estimates] == list(rp.estimator_status) == ["corrected"] * 40
    assert list(rc.iterations) == list(rp.iterations)
    assert np.abs(rp.d_hat[-1]).max() > 1e-3  # the disturbance is estimated (not a trivial 0 = 0)
    # a second loop: reset() starts the filter anew at the first state
    again = mpfc.simulate(cc, ROBOT_X0, duration=4.0, plant=plant, stop_at_end=False)
    np.testing.assert_array_equal(again.u, rc.u)


@needs_gcc
@pytest.mark.slow
def test_the_c_filter_falls_back_as_pythons_and_the_example_runs_it(tmp_path):
    est = _estimation()
    nominal = robot_problem(horizon=5)
    prob = est.problem(nominal)
    options = mpfc.SolverOptions(backend="riccati")
    ekf = est.estimator(nominal)
    deploy.export(deploy.python_twin(prob, options), tmp_path, x0=ROBOT_X0, steps=30, estimator=ekf)
    cc = deploy.load_estimated(tmp_path, prob, ekf.augmented.measurement, gen_cflags="-O0", options=options)
    lib, state = cc._lib, cc._ekf
    x0 = np.ascontiguousarray(ROBOT_X0, dtype=float)
    out = np.zeros(3 + 2)

    def c_update(y, u):
        yv = np.ascontiguousarray(y, dtype=float)
        uv = None if u is None else np.ascontiguousarray(u, dtype=float)
        code = lib.mpfc_ekf_update(state, yv.ctypes.data, None if uv is None else uv.ctypes.data)
        lib.mpfc_ekf_estimate(state, out.ctypes.data, out[3:].ctypes.data, None)
        return code, out.copy()

    lib.mpfc_ekf_reset(state, x0.ctypes.data, None)
    ekf.reset(ROBOT_X0)
    u = np.array([0.5, 0.1])
    for y, uk, name in (([-2.9, 0.31], None, "corrected"), ([np.nan, 0.3], u, "predicted"), ([-2.85, 0.3], u, "corrected")):
        code, z = c_update(y, uk)
        ref = ekf.update(y, uk)
        assert deploy._ekf_sil.EKF_STATUS[code] == ref.status.value == name
        np.testing.assert_allclose(z, np.r_[ref.x_hat, ref.d_hat], rtol=0, atol=1e-12)
    assert cc.ekf_bytes > 0 and ctypes.sizeof(ctypes.c_double) * 5 < cc.ekf_bytes
    ex = deploy.run_example(tmp_path, gen_cflags="-O0")  # the example measures y = m(x) and runs the filter
    # the robot at N = 5 has 2 max_iter steps in these 30, in Python too, with and without the filter
    assert ex["steps"] == 30 and ex["fallbacks"] <= 2
    rows = np.genfromtxt(tmp_path / "closed_loop.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert rows["x1"][-1] - rows["x1"][0] > 0.6  # measured 1.34 m along the path in 3 s
    # ... and runs clean under AddressSanitizer and UndefinedBehaviorSanitizer with the filter
    done = subprocess.run(["make", "-s", "-j2", "sanitize"], cwd=tmp_path, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "ERROR: AddressSanitizer" not in done.stderr and "runtime error" not in done.stderr
    assert "30 steps" in done.stdout
