"""The moving-horizon estimator against independent oracles: batch least squares (NumPy), bounded
least squares (SciPy), the EKF's covariance recursion written out, and its fallback."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import mpfc
import mpfc.models
from mpfc.errors import ConfigurationError
from mpfc.estimation import (
    DisturbanceModel,
    EKFSettings,
    Estimation,
    EstimatorStatus,
    ExtendedKalmanFilter,
    Measurement,
    MheSettings,
    MovingHorizonEstimator,
)
from mpfc.files import problem_file
from mpfc.scenario import Scenario
from mpfc.solvers.options import SolverOptions
from mpfc.solvers.status import SolverStatus

A_C = np.array([[0.0, 1.0], [-1.0, -0.3]])
B_C = np.array([[0.0], [1.0]])
DT = 0.1
# the noise model, given (not the defaults): the sensor's 0.05, the state's as much per interval, the
# disturbance's random walk 5 times that, the prior's standard deviations 0.5 and 0.1
NOISE = {"state_noise": 0.05, "disturbance_noise": 0.25, "initial_state_std": 0.5, "initial_disturbance_std": 0.1}


def _linear_augmented():
    """A damped oscillator measured in its position, with an input disturbance: z = (p, v, d)."""
    model = mpfc.Model(dynamics=lambda x, u: ca.mtimes(ca.DM(A_C), x) + ca.mtimes(ca.DM(B_C), u),
                       states=["p", "v"], inputs=["f"])
    return DisturbanceModel("input").augment(model, Measurement.of_states(model, [0], noise=0.05))


def _estimator(backend="riccati", horizon=4, arrival="ekf", input_noise=None, **kw):
    solver = SolverOptions(backend=backend, compiled=False, **kw.pop("solver", {"max_iter": 20}))
    return MovingHorizonEstimator(_linear_augmented(), dt=DT, substeps=2,
                                  settings=MheSettings(horizon=horizon, arrival=arrival, solver=solver, **kw),
                                  ekf=EKFSettings(compiled=False, input_noise=input_noise, **NOISE))


def _discrete(est):
    """The estimator's RK4 step of the linear model as matrices (z_next = A z + B u, exactly linear)."""
    F = est._predict.fn
    n = est.nx + est.nd
    A = np.column_stack([np.asarray(F(np.eye(n)[:, i], 0.0)).ravel() for i in range(n)])
    B = np.asarray(F(np.zeros(n), 1.0)).ravel()[:, None]
    return A, B, np.array([[1.0, 0.0, 0.0]])


def _batch_rows(est, ys, us):
    """The window's least squares as one matrix: rows P^-1/2 (z_0 - prior), Q^-1/2 (z_k+1 - A z_k - B (u_k + wu_k)),
    U^-1/2 wu_k (with an input noise) and R^-1/2 (y_k - C z_k); unknowns the window's states, then the input noises."""
    A, B, C = _discrete(est)
    n, L = A.shape[0], len(ys)
    prior, P = est.prior
    Q, R, U = est.ekf.noise.Q, est.ekf.noise.R, est.ekf.noise.U
    k = int(U[0, 0] > 0)
    LP, LQ, LR = (np.linalg.inv(np.linalg.cholesky(M)) for M in (P, Q, R))
    cols = L * n + (L - 1) * k

    def block(i, M, at=0, width=n):
        r = np.zeros((M.shape[0], cols))
        r[:, at + i * width:at + (i + 1) * width] = M
        return r

    rows, rhs = [block(0, LP)], [LP @ prior]
    for i in range(L - 1):
        rows.append(block(i + 1, LQ) - block(i, LQ @ A) - (block(i, LQ @ B, L * n, 1) if k else 0))
        rhs.append(LQ @ B @ us[i])
        if k:
            rows.append(block(i, np.array([[1.0 / np.sqrt(U[0, 0])]]), L * n, 1))
            rhs.append(np.zeros(1))
    for i in range(L):
        rows.append(block(i, LR @ C))
        rhs.append(LR @ ys[i])
    return np.vstack(rows), np.concatenate(rhs)


def _loop(est, steps, rng, *, bias=0.3, check=None):
    """Feed ``est`` a noisy plant (the oscillator with an input bias) for ``steps`` samples;
    ``check(step, ys, us)`` sees each estimate with the window's measurements and inputs."""
    x, ys, us, u = np.array([0.5, -0.2]), [], [], None
    for k in range(steps):
        y = np.array([x[0] + 0.05 * rng.standard_normal()])
        step = est.update(y, u)
        ys.append(y)
        L = min(len(ys), est.settings.horizon + 1)
        if check is not None:
            check(step, ys[-L:], us[len(us) - (L - 1):])
        u = np.array([np.sin(k)])
        us.append(u)
        x = x + DT * (A_C @ x + B_C @ (u + bias))


@pytest.mark.parametrize("backend", ["riccati", pytest.param("ipopt", marks=pytest.mark.slow)])
@pytest.mark.parametrize(("arrival", "input_noise"), [("ekf", None), ("fixed", None), ("ekf", 0.2)])
def test_the_estimate_equals_the_batch_least_squares_solution(backend, arrival, input_noise):
    est = _estimator(backend, arrival=arrival, input_noise=input_noise)
    est.reset([0.2, 0.0])
    errors = []

    def check(step, ys, us):
        M, b = _batch_rows(est, ys, us)
        z = np.linalg.lstsq(M, b, rcond=None)[0][3 * (len(ys) - 1):3 * len(ys)]
        assert step.status is EstimatorStatus.CORRECTED and est.last.status.ok
        assert est.last.window == len(ys)
        errors.append(np.abs(np.r_[step.x_hat, step.d_hat] - z).max())

    _loop(est, 9, np.random.default_rng(0), check=check)  # growing window (1..5 measurements), then full
    assert max(errors) <= 1e-8  # measured: 3.0e-15 at most (riccati and ipopt, each arrival, with the input noise)


def test_the_arrival_covariance_follows_the_ekf_recursion_or_stays_fixed():
    est = _estimator(arrival="ekf")
    fixed = _estimator(arrival="fixed")
    A, _, C = _discrete(est)
    Q, R = est.ekf.noise.Q, est.ekf.noise.R
    for e in (est, fixed):
        e.reset([0.2, 0.0])
    rng = np.random.default_rng(1)
    P_expected = est.ekf.noise.P0
    u = None
    for k in range(8):
        y = np.array([0.1 * rng.standard_normal()])
        if k >= 5:  # the window (5 measurements) is full: each sample moves the prior a step
            P_expected = A @ (P_expected - P_expected @ C.T @ np.linalg.solve(C @ P_expected @ C.T + R, C @ P_expected)) @ A.T + Q
        est.update(y, u)
        fixed.update(y, u)
        np.testing.assert_allclose(est.prior[1], P_expected, rtol=1e-10, atol=1e-14)
        np.testing.assert_array_equal(fixed.prior[1], fixed.ekf.noise.P0)
        u = np.array([0.1 * k])


def test_bounds_hold_and_the_estimate_equals_bounded_least_squares():
    bound = 0.05  # the plant's input bias is 0.3: the bound on d binds
    est = _estimator(disturbance_bounds=(-bound, bound), state_bounds=(-0.8, 0.8))
    est.reset([0.2, 0.0])
    errors, at_bound = [], []

    def check(step, ys, us):
        z = np.r_[step.x_hat, step.d_hat]
        assert (z >= est.lb - 1e-9).all() and (z <= est.ub + 1e-9).all()
        M, b = _batch_rows(est, ys, us)
        L = len(ys)
        ref = lsq_linear(M, b, bounds=(np.tile(est.lb, L), np.tile(est.ub, L)), method="bvls", tol=1e-14)
        errors.append(np.abs(z - ref.x[-3:]).max())
        at_bound.append(abs(abs(z[2]) - bound) < 1e-4)

    _loop(est, 14, np.random.default_rng(2), check=check)
    assert any(at_bound[5:])  # the disturbance's bound is active once the window is full
    # measured: 2.5e-5 where the bound is active (the same cost to 3e-9: the interior point stops at a
    # complementarity of 2e-9, and the bound's multiplier is small), 1e-10 where it is not
    assert max(errors) <= 1e-4


def test_a_failed_solve_falls_back_to_the_ekf_and_says_so():
    # one SQP iteration and a stationarity tolerance below round-off: every solve ends at max_iter
    est = _estimator(solver={"max_iter": 1, "tol_du": 1e-30})
    twin = ExtendedKalmanFilter(_linear_augmented(), dt=DT, substeps=2, settings=EKFSettings(compiled=False, **NOISE))
    est.reset([0.2, 0.0])
    twin.reset([0.2, 0.0])
    rng = np.random.default_rng(3)
    u = None
    for _ in range(4):
        y = np.array([0.1 * rng.standard_normal()])
        step, ref = est.update(y, u), twin.update(y, u)
        assert step.status is EstimatorStatus.FALLBACK
        assert est.last.fallback and est.last.status is SolverStatus.MAX_ITER
        assert "max_iter" in step.message and "the EKF's estimate" in step.message
        np.testing.assert_array_equal(np.r_[step.x_hat, step.d_hat], np.r_[ref.x_hat, ref.d_hat])
        u = np.array([0.2])


def test_a_missing_measurement_is_a_prediction_of_the_window():
    est = _estimator()
    est.reset([0.2, 0.0])
    est.update([0.1])
    est.update([0.12], [0.3])
    step = est.update([np.nan], [0.3])
    assert step.status is EstimatorStatus.PREDICTED and "not finite" in step.message
    assert np.isfinite(step.x_hat).all() and est.last.status.ok
    step = est.predict_only([0.3], "sensor off")
    assert step.status is EstimatorStatus.PREDICTED and step.message == "sensor off"
    assert est.update([0.15], [0.3]).status is EstimatorStatus.CORRECTED


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ConfigurationError, match=r"mhe.arrival: expected one of \['ekf', 'fixed'\], got 'smoothed'"):
        MheSettings(arrival="smoothed")
    with pytest.raises(ConfigurationError, match=r"mhe.solver.backend: expected one of \['riccati', 'ipopt'\], got 'rti'"):
        MheSettings(solver=SolverOptions(backend="rti"))
    with pytest.raises(ConfigurationError, match="mhe.horizon"):
        MheSettings(horizon=0)
    with pytest.raises(ConfigurationError, match="mhe.disturbance_bounds: expected None or"):
        MheSettings(disturbance_bounds=1.0)
    with pytest.raises(ConfigurationError, match="expected every lower bound below its upper bound"):
        _estimator(disturbance_bounds=(1.0, -1.0))
    est = _estimator()
    with pytest.raises(ConfigurationError, match="y: expected 1 entries, got 2"):
        est.update([0.1, 0.2])
    est.update([0.1])
    with pytest.raises(ConfigurationError, match="u: expected the input"):
        est.update([0.1])


def _line_problem() -> mpfc.PathFollowingProblem:
    path = mpfc.Path(lambda s: ca.vertcat(s, 0 * s, 0 * s), -20.0, 0.0, name="line")
    return mpfc.PathFollowingProblem(model=mpfc.models.unicycle(), path=path,
                                     timing=mpfc.FirstOrderTiming(lam=1e-3, c=0.5, v_min=0.0, v_max=0.5),
                                     Q=[1e3, 1e3, 1e2, 1.0], R=[0.1, 0.1, 10.0], horizon=20, dt=DT,
                                     projection_indices=(0, 1))


@pytest.mark.slow
def test_the_mhe_in_the_closed_loop_is_offset_free_on_a_straight_path():
    prob = _line_problem()
    m = prob.model
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    plant = mpfc.Model(dynamics=ca.Function("f_plant", [x, u], [m.f(x, u + ca.DM([0.0, 0.1]))]),  # yaw rate 0.1 off
                       states=m.state_names, inputs=m.input_names, state_bounds=(m.x_lb, m.x_ub),
                       input_bounds=(m.u_lb, m.u_ub))
    est = Estimation(Measurement.of_states(m, ["x1", "x2"], noise=0.0), DisturbanceModel("input"), kind="mhe",
                     settings=EKFSettings(compiled=False),
                     mhe=MheSettings(solver=SolverOptions(backend="riccati", max_iter=20, tol_du=1e-9)))
    mhe = est.estimator(prob)
    assert isinstance(mhe, MovingHorizonEstimator)
    r = mpfc.simulate(mpfc.Controller(est.problem(prob), options=mpfc.SolverOptions(backend="ipopt")), [-20.0, 0.0, 0.0], duration=12.0, plant=plant,
                      stop_at_end=False, estimator=mhe)
    steady = r.t >= 8.0
    assert r.path_error[steady].max() < 5e-7  # measured 1.25e-7 (3.2e-3 without the estimate: test_estimation)
    np.testing.assert_allclose(r.d_hat[-1], [0.0, 0.1], atol=1e-6)  # measured: 2e-15 off
    assert set(r.estimator_status) == {"corrected"}


ROBOT_FILE = Path(__file__).resolve().parent.parent / "examples" / "robot.toml"
ESTIMATION = """
[measurement]
states = ["x1", "x2"]
noise = 0.002

[disturbance]
kind = "input"

[estimator]
"""


def _robot_file_with(estimator: str, duration: float = 2.0):
    """examples/robot.toml measuring the position only, with this [estimator] table and a shorter run."""
    text = ROBOT_FILE.read_text() + ESTIMATION + estimator + "\n"
    return dataclasses.replace(problem_file.loads(text, base_dir=ROBOT_FILE.parent), duration=duration)


def test_the_problem_file_estimator_table_builds_the_mhe_and_refuses_its_keys_elsewhere():
    pf = _robot_file_with('kind = "mhe"\ncompiled = false\nhorizon = 6\narrival = "fixed"\n'
                          "disturbance_lower = -0.5\ndisturbance_upper = [0.5, 0.4]")
    assert pf.estimation.kind == "mhe"
    mhe = pf.estimation.mhe
    assert (mhe.horizon, mhe.arrival, mhe.solver.backend, mhe.solver.compiled) == (6, "fixed", "riccati", False)
    lb, ub = mhe.bounds(pf.estimation.augmented(pf.path_following.model))
    np.testing.assert_array_equal(lb, [-np.inf] * 3 + [-0.5, -0.5])
    np.testing.assert_array_equal(ub, [np.inf] * 3 + [0.5, 0.4])
    with pytest.raises(ConfigurationError, match=r"estimator.horizon: expected it with kind = 'mhe' only, got kind 'ekf'"):
        _robot_file_with('kind = "ekf"\nhorizon = 6')
    with pytest.raises(ConfigurationError, match=r"estimator.backend: expected one of 'riccati', 'ipopt', got 'fatrop'"):
        _robot_file_with('kind = "mhe"\nbackend = "fatrop"')


@pytest.mark.slow
def test_the_problem_file_runs_the_mhe_in_the_closed_loop():
    pf = _robot_file_with('kind = "mhe"\ncompiled = false\nhorizon = 6', duration=3.0)
    r = Scenario(pf).run()
    assert set(r.estimator_status) == {"corrected"}  # every window solved (measured: 30 of 30)
    assert r.x_hat.shape == r.x.shape and r.d_hat.shape == (r.steps, 2)
    # the estimate follows the plant (position measured with 2 mm noise): measured 4.4e-3 m at most
    assert np.abs(r.x_hat[:, :2] - r.x[:, :2]).max() < 1e-2
