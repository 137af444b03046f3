"""State and disturbance estimation (mpfc.estimation): the EKF against an independent Kalman
filter, the detectability test along the path, offset-free path following, the fallback."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import mpfc
from mpfc.estimation import (
    DisturbanceModel,
    EKFSettings,
    Estimation,
    EstimatorStatus,
    ExtendedKalmanFilter,
    Measurement,
    moving_points,
)
from mpfc.models import unicycle
from mpfc.solvers.options import RtiSettings

AC = np.array([[0.0, 1.0], [-2.0, -0.3]])
BC = np.array([[0.0], [1.0]])
DT = 0.1


def _linear() -> mpfc.Model:
    return mpfc.Model(dynamics=lambda x, u: ca.mtimes(ca.DM(AC), x) + ca.mtimes(ca.DM(BC), u), states=2, inputs=1)


def _rk4_matrices(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One classic RK4 step of x' = A x + B u, u held: x+ = Ad x + Bd u (its Taylor polynomial)."""
    n = A.shape[0]
    A2, A3 = A @ A, A @ A @ A
    Ad = np.eye(n) + h * A + h**2 * A2 / 2 + h**3 * A3 / 6 + h**4 * A3 @ A / 24
    Bd = (h * np.eye(n) + h**2 * A / 2 + h**3 * A2 / 6 + h**4 * A3 / 24) @ B
    return Ad, Bd


def _augmented_linear() -> tuple[ExtendedKalmanFilter, np.ndarray, np.ndarray, np.ndarray]:
    m = _linear()
    aug = DisturbanceModel("input").augment(m, Measurement.of_states(m, [0], noise=0.05))
    ekf = ExtendedKalmanFilter(aug, dt=DT, substeps=1, settings=EKFSettings(compiled=False))
    Ad, Bd = _rk4_matrices(AC, BC, DT)
    Aa = np.block([[Ad, Bd], [np.zeros((1, 2)), np.eye(1)]])  # (x, d) with d' = 0 entering as u + d
    Ba = np.r_[Bd, np.zeros((1, 1))]
    C = np.array([[1.0, 0.0, 0.0]])
    return ekf, Aa, Ba, C


def test_ekf_equals_a_kalman_filter_on_a_linear_system():
    ekf, Aa, Ba, C = _augmented_linear()
    Q, R, P = ekf.noise.Q, ekf.noise.R, ekf.noise.P0.copy()
    x = np.array([0.1, 0.0, 0.0])
    ekf.reset(x[:2])
    rng = np.random.default_rng(4)
    worst = 0.0
    u_prev = None
    for k in range(300):
        y, u = rng.normal(size=1), rng.normal(size=1)
        if k:  # the textbook filter: predict, then correct
            x, P = Aa @ x + Ba @ u_prev, Aa @ P @ Aa.T + Q
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        x, P = x + K @ (y - C @ x), (np.eye(3) - K @ C) @ P
        s = ekf.update(y, u_prev)
        assert s.status is EstimatorStatus.CORRECTED
        worst = max(worst, float(np.abs(np.r_[s.x_hat, s.d_hat] - x).max()), float(np.abs(s.covariance - P).max()))
        u_prev = u
    assert worst < 1e-9  # measured 6e-15


def test_ekf_steady_state_gain_is_the_dare_gain():
    ekf, Aa, _, C = _augmented_linear()
    Q, R = ekf.noise.Q, ekf.noise.R
    ekf.reset([0.0, 0.0])
    for k in range(2000):  # the covariance converges whatever the data (linear: P does not depend on y, u)
        s = ekf.update([0.0], None if k == 0 else [0.0])
    P_prior = scipy.linalg.solve_discrete_are(Aa.T, C.T, Q, R)  # the prediction's covariance at steady state
    K_dare = P_prior @ C.T @ np.linalg.inv(C @ P_prior @ C.T + R)
    P_post = s.covariance
    # the filter's gain from its converged posterior: K = P_post C' R^-1
    K_ekf = P_post @ C.T @ np.linalg.inv(R)
    assert np.abs(K_ekf - K_dare).max() < 1e-9 * max(1.0, np.abs(K_dare).max())


def test_the_prediction_made_before_the_measurement_gives_the_update():
    """prepare(u) predicts before the measurement; the update with that u only corrects, and
    gives what the fused predict-and-correct gives; another u predicts anew."""
    ekf, _, _, _ = _augmented_linear()
    twin, _, _, _ = _augmented_linear()
    rng = np.random.default_rng(7)
    for f in (ekf, twin):
        f.reset([0.1, 0.0])
        f.update([0.1])
    worst = 0.0
    for k in range(60):
        y, u = rng.normal(size=1), rng.normal(size=1)
        ekf.prepare(u if k % 5 else u + 1.0)  # every 5th: prepared for another input than the one that acted
        a, b = ekf.update(y, u), twin.update(y, u)
        assert a.status is b.status is EstimatorStatus.CORRECTED
        worst = max(worst, float(np.abs(np.r_[a.x_hat - b.x_hat, a.d_hat - b.d_hat]).max()),
                    float(np.abs(a.covariance - b.covariance).max()))
    assert worst < 1e-12  # measured 1e-16 (the same functions, predict and correct called apart)
    ekf.prepare([0.3])
    s = ekf.update([np.nan], [0.3])  # a missing measurement after a prepared prediction: the prediction
    assert s.status is EstimatorStatus.PREDICTED and not s.covariance.flags.writeable


@pytest.mark.slow
@pytest.mark.parametrize("feedback", ["qp", "sensitivity"])
def test_the_disturbance_estimate_is_set_before_the_preparation(feedback):
    """The loop gives the controller d_hat before its preparation: rti's feedback then finds the
    parameters it prepared for and linearizes nothing after the measurement."""
    prob = _line_problem()
    plant = _biased_plant(prob.model, [0.0, 0.1])
    est = Estimation(Measurement.of_states(prob.model, ["x1", "x2"], noise=0.0), DisturbanceModel("input"),
                     settings=EKFSettings(compiled=False))
    options = mpfc.SolverOptions(backend="rti", compiled=False, rti=RtiSettings(feedback=feedback))
    ctl = mpfc.Controller(est.problem(prob), options=options)
    backend = ctl.backend
    seen = {"feedback": False, "linearized after the measurement": 0, "prepared": 0}
    inner_call, inner_feedback = backend._prep_call.call, backend.feedback

    def counted() -> None:
        seen["linearized after the measurement" if seen["feedback"] else "prepared"] += 1
        inner_call()

    def feedback_counted(params):
        seen["feedback"] = True
        try:
            return inner_feedback(params)
        finally:
            seen["feedback"] = False

    backend._prep_call.call, backend.feedback = counted, feedback_counted
    r = mpfc.simulate(ctl, [-20.0, 0.0, 0.0], duration=3.0, plant=plant, stop_at_end=False,
                      estimator=est.estimator(prob))
    assert np.abs(np.diff(r.d_hat[:, 1])).max() > 1e-3  # the estimate moves every step (measured 1e-2)
    assert seen["prepared"] >= 25 and seen["linearized after the measurement"] == 0  # measured 29 and 0


def test_nan_measurement_falls_back_to_the_prediction_and_says_so():
    ekf, Aa, Ba, _ = _augmented_linear()
    ekf.reset([0.2, -0.1])
    first = ekf.update([0.2])
    s = ekf.update([np.nan], [0.5])
    assert s.status is EstimatorStatus.PREDICTED and s.status.ok is False
    assert "y[0] (x1) = nan is not finite" in s.message
    np.testing.assert_allclose(np.r_[s.x_hat, s.d_hat], Aa @ np.r_[first.x_hat, first.d_hat] + Ba @ [0.5], atol=1e-12)
    assert ekf.update([0.1], [0.0]).status is EstimatorStatus.CORRECTED  # and it corrects again


def test_non_finite_filter_numbers_keep_the_last_estimate_and_reset_the_covariance():
    ekf, _, _, _ = _augmented_linear()
    ekf.reset([0.2, -0.1])
    good = ekf.update([0.2])
    s = ekf.update([0.1], [np.inf])
    assert s.status is EstimatorStatus.FAILED and "not finite" in s.message
    np.testing.assert_array_equal(s.x_hat, good.x_hat)
    np.testing.assert_array_equal(s.covariance, ekf.noise.P0)


def test_measurement_and_disturbance_errors_name_the_key():
    m = unicycle()
    with pytest.raises(mpfc.ConfigurationError, match=r"measurement.states: expected names of"):
        Measurement.of_states(m, ["x9"])
    with pytest.raises(mpfc.ConfigurationError, match=r"measurement.noise: expected standard deviations >= 0"):
        Measurement.of_states(m, [0, 1], noise=-1.0)
    with pytest.raises(mpfc.ConfigurationError, match=r"disturbance.kind: expected one of \['input', 'state', 'output'\], got 'bias'"):
        DisturbanceModel("bias")
    with pytest.raises(mpfc.ConfigurationError, match=r"disturbance.targets: expected inputs of \['u1', 'u2'\]"):
        DisturbanceModel("input", ("u3",)).augment(m, Measurement.of_states(m, [0, 1]))
    with pytest.raises(mpfc.ConfigurationError, match=r"estimator.kind: expected one of \['ekf', 'mhe'\], got 'ukf'"):
        Estimation(Measurement.of_states(m, [0, 1]), kind="ukf")


def _line_problem() -> mpfc.PathFollowingProblem:
    path = mpfc.Path(lambda s: ca.vertcat(s, 0 * s, 0 * s), -20.0, 0.0, name="line")
    return mpfc.PathFollowingProblem(model=unicycle(), path=path,
                                     timing=mpfc.FirstOrderTiming(lam=1e-3, c=0.5, v_min=0.0, v_max=0.5),
                                     Q=[1e3, 1e3, 1e2, 1.0], R=[0.1, 0.1, 10.0], horizon=20, dt=DT,
                                     projection_indices=(0, 1))


def _biased_plant(m: mpfc.Model, bias: list[float]) -> mpfc.Model:
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    return mpfc.Model(dynamics=ca.Function("f_plant", [x, u], [m.f(x, u + ca.DM(bias))]), states=m.state_names,
                      inputs=m.input_names, state_bounds=(m.x_lb, m.x_ub), input_bounds=(m.u_lb, m.u_ub))


@pytest.fixture(scope="module")
def nominal_line():
    """The nominal closed loop on the line (no mismatch): the trajectory the detectability test runs on."""
    prob = _line_problem()
    return prob, mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), [-20.0, 0.0, 0.0], duration=6.0, stop_at_end=False)


@pytest.mark.slow
def test_detectability_is_checked_along_the_path_not_at_rest(nominal_line):
    prob, r = nominal_line
    m = prob.model
    X, U = moving_points(r.x, r.u, r.theta)
    assert (U[:, 0] > 0.25).all()  # moving: the unicycle's speed at every point tested
    est = Estimation(Measurement.of_states(m, ["x1", "x2"]), DisturbanceModel("input"))
    assert est.detectability(m, X, U, dt=DT, substeps=prob.substeps).detectable
    # at rest the heading is unobservable from the position: the same model is refused there
    with pytest.raises(mpfc.ConfigurationError, match=r"rank \[I - A, -B_d; C, C_d\] = n \+ n_d = 5 along the path, got 4"):
        est.detectability(m, np.zeros((3, 3)), np.zeros((3, 2)), dt=DT, substeps=prob.substeps)


@pytest.mark.slow
def test_non_detectable_disturbance_model_is_refused_with_the_rank_condition_and_a_choice(nominal_line):
    prob, r = nominal_line
    m = prob.model
    X, U = moving_points(r.x, r.u, r.theta)
    position = Measurement.of_states(m, ["x1", "x2"])
    with pytest.raises(mpfc.ConfigurationError,
                       match=r"output disturbance \['d_x1', 'd_x2'\] is not detectable.*rank \[I - A, -B_d; C, C_d\] = "
                             r"n \+ n_d = 5 along the path, got 3.*choose kind = 'input' on \['d_u1', 'd_u2'\]"):
        Estimation(position, DisturbanceModel("output")).detectability(m, X, U, dt=DT, substeps=prob.substeps)
    with pytest.raises(mpfc.ConfigurationError, match=r"expected n_d <= n_y .* got n_d = 2 > n_y = 1"):
        Estimation(Measurement.of_states(m, ["x2"]), DisturbanceModel("input")).detectability(
            m, X, U, dt=DT, substeps=prob.substeps)


@pytest.mark.slow
def test_offset_free_on_a_straight_path_under_a_constant_input_disturbance(nominal_line):
    prob, _ = nominal_line
    plant = _biased_plant(prob.model, [0.0, 0.1])  # the yaw rate 0.1 rad/s off
    x0 = [-20.0, 0.0, 0.0]
    blind = mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), x0, duration=12.0, plant=plant, stop_at_end=False)
    est = Estimation(Measurement.of_states(prob.model, ["x1", "x2"], noise=0.0), DisturbanceModel("input"))
    ctl = mpfc.Controller(est.problem(prob), options=mpfc.SolverOptions(backend="ipopt"))  # the EKF compiled, as by default
    r = mpfc.simulate(ctl, x0, duration=12.0, plant=plant, stop_at_end=False, estimator=est.estimator(prob))
    steady = r.t >= 8.0
    assert blind.path_error[steady].mean() > 1.5e-3  # measured 3.2e-3: the offset without the estimate
    assert r.path_error[steady].max() < 1e-5  # measured 1.3e-7
    np.testing.assert_allclose(r.d_hat[-1], [0.0, 0.1], atol=1e-4)  # the disturbance found
    assert set(r.estimator_status) == {"corrected"} and r.x_hat.shape == r.x.shape
    # the path error is the plant's, not the estimate's
    np.testing.assert_allclose(r.path_error, np.abs(r.x[:, 1]), atol=1e-9)


@pytest.mark.slow
def test_the_disturbance_is_a_run_time_parameter_and_the_delay_prediction_uses_it():
    prob = _line_problem()
    est = Estimation(Measurement.of_states(prob.model, ["x1", "x2"]), DisturbanceModel("input"))
    ctl = mpfc.Controller(est.problem(prob), input_delay=1, options=mpfc.SolverOptions(backend="ipopt"))
    assert ctl.problem.model.parameter_names == ("d_u1", "d_u2")
    x = np.array([-19.0, 0.05, 0.1])
    u_sent = np.array([0.4, 0.2])
    ctl.reset(in_flight=[u_sent])
    ctl.set_parameters({"d_u1": -0.05, "d_u2": 0.1})
    s = ctl.step(x)
    aug = est.augmented(prob.model)
    expected = np.asarray(aug.step(prob.dt, prob.substeps)(x, [-0.05, 0.1], u_sent, []), dtype=float).ravel()
    np.testing.assert_allclose(s.x_pred[0], expected, atol=1e-12)  # the state the input will act on, with d
    assert ctl.rebuilds == 0
    with pytest.raises(mpfc.ConfigurationError, match=r"parameters: expected names of \['d_u1', 'd_u2'\], got 'd_x1'"):
        ctl.set_parameters({"d_x1": 0.0})
    with pytest.raises(mpfc.ConfigurationError, match=r"parameters.d_u1: expected a finite number, got nan"):
        ctl.set_parameters({"d_u1": float("nan")})


@pytest.mark.slow
def test_simulate_refuses_an_estimator_whose_controller_lacks_the_disturbance():
    prob = _line_problem()
    est = Estimation(Measurement.of_states(prob.model, ["x1", "x2"], noise=0.01), DisturbanceModel("input"),
                     settings=EKFSettings(compiled=False))
    ekf = est.estimator(prob)
    with pytest.raises(mpfc.ConfigurationError, match=r"controller: expected a model with the disturbance parameters"):
        mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), [-20.0, 0.0, 0.0], duration=0.2, estimator=ekf)
    with pytest.raises(mpfc.ConfigurationError, match=r"options.rng: expected a numpy.random.Generator"):
        mpfc.simulate(mpfc.Controller(est.problem(prob), options=mpfc.SolverOptions(backend="ipopt")), [-20.0, 0.0, 0.0], duration=0.2, estimator=ekf)


_TABLES = """
[measurement]
states = ["x1", "x2"]
noise = 0.002

[disturbance]
kind = "input"

[estimator]
kind = "ekf"
disturbance_noise = 0.05
"""


def _file_with(tables: str) -> str:
    from mpfc.scenario import robot_file

    return robot_file().read_text() + tables


@pytest.mark.slow
def test_problem_file_tables_make_the_estimation():
    from mpfc.files import problem_file as config

    pf = config.loads(_file_with(_TABLES))
    est = pf.estimation
    assert est is not None and est.measurement.names == ("x1", "x2") and est.disturbance.kind == "input"
    assert est.settings.disturbance_noise == (0.05,)
    assert pf.controller().problem.model.parameter_names == ("d_u1", "d_u2")
    assert config.loads(_file_with("")).estimation is None


@pytest.mark.parametrize(("tables", "message"), [
    ('\n[measurement]\nstates = ["x9"]\n', r"measurement.states: expected names of \['x1', 'x2', 'x3'\], got 'x9'"),
    ('\n[measurement]\nstates = ["x1"]\nnoise = "loud"\n', r"measurement.noise: "),
    ('\n[measurement]\nstates = ["x1"]\nsensor = 1\n', r"measurement.sensor: unknown key"),
    ('\n[measurement]\n', r"measurement: expected one of the keys states or outputs, got neither"),
    ('\n[disturbance]\nkind = "input"\n', r"disturbance: expected a \[measurement\] table with it"),
    ('\n[measurement]\nstates = ["x1", "x2"]\n[disturbance]\nkind = "bias"\n',
     r"disturbance.kind: expected one of 'input', 'state', 'output', got 'bias'"),
    ('\n[measurement]\nstates = ["x1", "x2"]\n[disturbance]\ntargets = ["u7"]\n',
     r"disturbance.targets: expected inputs of \['u1', 'u2'\]"),
    ('\n[measurement]\nstates = ["x1", "x2"]\n[estimator]\nstate_noise = -1.0\n',
     r"estimator.state_noise: expected standard deviations >= 0, got \[-1.0\]"),
    ('\n[measurement]\nstates = ["x1", "x2"]\n[estimator]\nkind = "mhe2"\n', r"estimator.kind: expected one of 'ekf'"),
])
def test_problem_file_estimation_errors_name_the_key(tables, message):
    from mpfc.files import problem_file as config

    with pytest.raises(mpfc.ConfigurationError, match=message):
        config.loads(_file_with(tables))


@pytest.mark.slow
def test_a_file_with_a_non_detectable_disturbance_is_refused_before_the_run():
    import dataclasses

    from mpfc.files import problem_file as config
    from mpfc.scenario import Scenario

    pf = config.loads(_file_with('\n[measurement]\nstates = ["x1", "x2"]\n[disturbance]\nkind = "output"\n'))
    pf = dataclasses.replace(pf, duration=4.0)
    with pytest.raises(mpfc.ConfigurationError, match=r"rank \[I - A, -B_d; C, C_d\] = n \+ n_d = 5 along the path"):
        Scenario(pf).run()


@pytest.mark.slow
def test_the_example_robot_is_offset_free_with_estimation_and_not_without():
    import dataclasses
    from pathlib import Path

    from mpfc.files import problem_file as config
    from mpfc.scenario import Scenario

    pf = config.load(Path(__file__).resolve().parents[1] / "examples" / "robot_estimation.toml")
    with_ = Scenario(pf).run()  # the file's detectability check passes first
    without = Scenario(dataclasses.replace(pf, estimation=None)).run()
    assert with_.path_error_max < 0.025  # measured 9.7e-3 m (its median 2.8e-3 m)
    assert without.path_error_max > 0.05  # measured 0.127 m: the whole state measured, the offset kept
    assert with_.estimator_status.count("corrected") == with_.steps and not without.estimator_status
    assert with_.violations == ()


def test_moving_points_leave_out_the_start_the_projection_jump_and_the_stop():
    theta = np.r_[0.0, 0.0, 0.5, 0.6 + 0.1 * np.arange(10), 1.5, 1.5, 1.5]  # at rest, a jump, moving, stopped
    k = np.arange(theta.size, dtype=float)
    x = np.column_stack([k, -k])  # x_k = (k, -k): tells which rows were picked
    u = np.column_stack([k, k])
    y = np.column_stack([theta, 0 * theta])
    y[8:10, 0] = y[7, 0]  # the output stands still while theta moves on (a reference running ahead), then jumps
    X, _ = moving_points(x, u, theta, y=y)
    picked = X[:, 0].astype(int).tolist()
    # 0 at rest, 1 the jump (theta_{k+1} - theta_k), 7-9 the output's stop and jump, 12- stopped
    assert picked == [2, 3, 4, 5, 6, 10, 11]
    with pytest.raises(mpfc.ConfigurationError, match=r"theta: expected a nominal trajectory that moves"):
        moving_points(x, u, np.zeros(theta.size))


def test_measured_outputs_given_as_expressions_of_the_states():
    from mpfc.files import problem_file as config

    pf = config.loads(_file_with('\n[measurement]\noutputs = ["x1 + x2", "x3"]\nnames = ["s", "h"]\nnoise = [0.01, 0.02]\n'))
    m = pf.estimation.measurement
    assert m.names == ("s", "h") and m.indices is None
    np.testing.assert_array_equal(m.noise, [0.01, 0.02])
    np.testing.assert_allclose(m([1.0, 2.0, 3.0]), [3.0, 3.0])
