"""Every bad input is rejected with an mpfc.ConfigurationError that names the argument."""

from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest

import mpfc

INF = math.inf


def unicycle_dynamics(x, u):
    return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])


def make_problem(model, path, timing=None, **overrides):
    kwargs = dict(
        model=model,
        path=path,
        # g = -0.1 theta + 1 - v > 0 for theta < 5, and g(5, v_max) = 0: theta can stop at the end of [0, 5]
        timing=timing if timing is not None else mpfc.FirstOrderTiming(lam=0.1, c=1.0, v_min=0.0, v_max=0.5),
        Q=[1.0, 1.0, 1.0, 1.0],
        R=[1.0, 1.0, 1.0],
        horizon=5,
        dt=0.1,
    )
    kwargs.update(overrides)
    return mpfc.PathFollowingProblem(**kwargs)


# -- exception hierarchy ------------------------------------------------------------------


def test_exception_hierarchy():
    assert issubclass(mpfc.ConfigurationError, ValueError)
    assert issubclass(mpfc.ConfigurationError, mpfc.MPFCError)
    assert issubclass(mpfc.PathError, mpfc.ConfigurationError)
    assert issubclass(mpfc.TimingLawError, mpfc.ConfigurationError)
    assert issubclass(mpfc.SolverError, RuntimeError)
    assert issubclass(mpfc.SolverError, mpfc.MPFCError)
    assert not issubclass(mpfc.SolverError, ValueError)


def test_configuration_error_is_caught_as_value_error():
    with pytest.raises(ValueError, match="dt"):
        mpfc.MultipleShooting(horizon=3, dt=-1.0)


# -- Model --------------------------------------------------------------------------------


def test_model_dynamics_wrong_size():
    with pytest.raises(mpfc.ConfigurationError, match="dynamics") as info:
        mpfc.Model(dynamics=lambda x, u: ca.vertcat(u[0], u[1]), states=3, inputs=2)
    assert "3 entries" in str(info.value)


def test_model_dynamics_that_fails_on_symbols():
    def dynamics(x, u):
        raise TypeError("only numbers, please")

    with pytest.raises(mpfc.ConfigurationError, match="dynamics") as info:
        mpfc.Model(dynamics=dynamics, states=3, inputs=2)
    assert "only numbers, please" in str(info.value)


def test_model_state_bounds_lower_above_upper():
    with pytest.raises(mpfc.ConfigurationError, match="state_bounds") as info:
        mpfc.Model(
            dynamics=unicycle_dynamics,
            states=3,
            inputs=2,
            state_bounds=((-1.0, 2.0, -INF), (1.0, 1.0, INF)),
        )
    assert "entry 1" in str(info.value)


@pytest.mark.parametrize(
    "bounds",
    [
        ((-1.0, -1.0), (1.0, 1.0)),  # 2 entries for 3 states
        ((-1.0, -1.0, -1.0, -1.0), (1.0, 1.0, 1.0, 1.0)),  # 4 entries
        ((-1.0, -1.0, -1.0),),  # not a pair
    ],
)
def test_model_state_bounds_wrong_length(bounds):
    with pytest.raises(mpfc.ConfigurationError, match="state_bounds"):
        mpfc.Model(dynamics=unicycle_dynamics, states=3, inputs=2, state_bounds=bounds)


def test_model_state_bounds_nan():
    with pytest.raises(mpfc.ConfigurationError, match="state_bounds") as info:
        mpfc.Model(
            dynamics=unicycle_dynamics,
            states=3,
            inputs=2,
            state_bounds=((-1.0, math.nan, -1.0), (1.0, 1.0, 1.0)),
        )
    assert "NaN" in str(info.value)


def test_model_input_bounds_nan():
    with pytest.raises(mpfc.ConfigurationError, match="input_bounds"):
        mpfc.Model(dynamics=unicycle_dynamics, states=3, inputs=2, input_bounds=((0.0, -1.0), (1.0, math.nan)))


def test_model_infinite_bounds_are_allowed():
    m = mpfc.Model(dynamics=unicycle_dynamics, states=3, inputs=2, state_bounds=((-INF, -1, -INF), (INF, 1, INF)))
    assert m.x_lb[1] == -1.0 and m.x_ub[0] == INF


def test_model_duplicate_state_names():
    with pytest.raises(mpfc.ConfigurationError, match="states") as info:
        mpfc.Model(dynamics=unicycle_dynamics, states=("x", "y", "x"), inputs=2)
    assert "unique" in str(info.value)


# -- Path ---------------------------------------------------------------------------------


@pytest.mark.parametrize("a, b", [(1.0, 1.0), (2.0, -1.0)], ids=["empty", "reversed"])
def test_path_interval_not_increasing(a, b):
    with pytest.raises(mpfc.ConfigurationError, match="theta_start"):
        mpfc.Path(lambda th: ca.vertcat(th, 0, 0), a, b)


@pytest.mark.parametrize("b", [math.inf, math.nan])
def test_path_theta_end_not_finite(b):
    with pytest.raises(mpfc.ConfigurationError, match="theta_end"):
        mpfc.Path(lambda th: ca.vertcat(th, 0, 0), 0.0, b)


def test_path_not_regular():
    path = mpfc.Path(lambda th: ca.vertcat(th**2, 0, 0), -1.0, 1.0, name="parabola")
    with pytest.raises(mpfc.PathError, match="not regular") as info:
        path.check_regular()
    msg = str(info.value)
    m = re.search(r"at theta = (\S+)", msg)
    assert m is not None, msg
    assert abs(float(m.group(1))) < 1e-12


def test_path_not_regular_rejected_by_problem(unicycle_model):
    path = mpfc.Path(lambda th: ca.vertcat(th**2, 0, 0), -1.0, 1.0)
    with pytest.raises(mpfc.PathError, match="not regular"):
        make_problem(unicycle_model, path)


def test_path_regular_returns_min_tangent_norm(line_path):
    assert line_path.check_regular() == pytest.approx(1.0, abs=1e-12)


def test_path_leaving_state_bounds():
    model = mpfc.Model(
        dynamics=unicycle_dynamics,
        states=("px", "py", "heading"),
        inputs=2,
        state_bounds=((-INF, -0.5, -INF), (INF, 0.5, INF)),
    )
    path = mpfc.Path(lambda th: ca.vertcat(th, ca.sin(th), 0), 0.0, 3.0, name="wave")
    with pytest.raises(mpfc.PathError, match="py") as info:
        make_problem(model, path)
    msg = str(info.value)
    assert "state bounds" in msg
    # the worst violation of sin(theta) <= 0.5 is at theta = pi/2
    m = re.search(r"at theta = (\S+)", msg)
    assert m is not None and float(m.group(1)) == pytest.approx(math.pi / 2, abs=2e-3)


def test_path_dimension_mismatch(unicycle_model):
    path2d = mpfc.Path(lambda th: ca.vertcat(th, 0), 0.0, 5.0)
    with pytest.raises(mpfc.ConfigurationError, match="path") as info:
        make_problem(unicycle_model, path2d)
    assert "dimension 3" in str(info.value)


# -- PathFollowingProblem -----------------------------------------------------------------


@pytest.mark.parametrize("horizon", [0, -3, 2.5, True])
def test_problem_bad_horizon(unicycle_model, line_path, horizon):
    with pytest.raises(mpfc.ConfigurationError, match="horizon"):
        make_problem(unicycle_model, line_path, horizon=horizon)


@pytest.mark.parametrize("dt", [0, 0.0, -0.1, math.nan, math.inf])
def test_problem_bad_dt(unicycle_model, line_path, dt):
    with pytest.raises(mpfc.ConfigurationError, match="dt"):
        make_problem(unicycle_model, line_path, dt=dt)


@pytest.mark.parametrize("Q", [[1.0, 1.0, 1.0], np.eye(3), np.eye(5)])
def test_problem_Q_wrong_size(unicycle_model, line_path, Q):
    with pytest.raises(mpfc.ConfigurationError, match="Q"):
        make_problem(unicycle_model, line_path, Q=Q)


def test_problem_R_not_symmetric(unicycle_model, line_path):
    R = np.eye(3)
    R[0, 1] = 0.5
    with pytest.raises(mpfc.ConfigurationError, match="R") as info:
        make_problem(unicycle_model, line_path, R=R)
    assert "symmetric" in str(info.value)


def test_problem_R_indefinite(unicycle_model, line_path):
    with pytest.raises(mpfc.ConfigurationError, match="R") as info:
        make_problem(unicycle_model, line_path, R=[1.0, -1.0, 1.0])
    assert "semidefinite" in str(info.value)


def test_problem_valid_builds(unicycle_model, line_path):
    p = make_problem(unicycle_model, line_path)
    assert p.horizon == 5 and p.dt == 0.1
    np.testing.assert_array_equal(p.Qm, np.eye(4))


# -- timing laws --------------------------------------------------------------------------


def test_timing_v_min_above_v_max():
    with pytest.raises(mpfc.ConfigurationError, match="v_min"):
        mpfc.TimingLaw(lambda th, v: v, v_min=1.0, v_max=0.5)
    with pytest.raises(mpfc.ConfigurationError, match="v_min"):
        mpfc.IntegratorTiming(v_min=2.0, v_max=1.0)


def test_integrator_timing_with_zero_v_min_violates_A7(unicycle_model, line_path):
    with pytest.raises(mpfc.TimingLawError, match="theta") as info:
        make_problem(unicycle_model, line_path, timing=mpfc.IntegratorTiming(v_min=0.0, v_max=1.0))
    msg = str(info.value)
    assert "A7" in msg
    m = re.search(r"g\(theta, v\) = (\S+) <= 0 at theta = (\S+), v = (\S+);", msg)
    assert m is not None, msg
    g, theta, v = (float(s) for s in m.groups())
    assert g == 0.0 and v == 0.0
    assert 0.0 <= theta < 5.0


def test_user_timing_law_zero_inside_interval(unicycle_model, line_path):
    # g(theta, v) = |theta - 2| - 0.1 + v, v in [0, 1]: negative for |theta - 2| < 0.1, v = 0,
    # with its minimum -0.1 at theta = 2 (a point of the check grid).
    timing = mpfc.TimingLaw(lambda th, v: ca.fabs(th - 2.0) - 0.1 + v, v_min=0.0, v_max=1.0, name="dip")
    with pytest.raises(mpfc.TimingLawError, match="theta") as info:
        make_problem(unicycle_model, line_path, timing=timing)
    msg = str(info.value)
    m = re.search(r"g\(theta, v\) = (\S+) <= 0 at theta = (\S+), v = (\S+);", msg)
    assert m is not None, msg
    g, theta, v = (float(s) for s in m.groups())
    assert theta == pytest.approx(2.0, abs=1e-9)
    assert g == pytest.approx(-0.1, abs=1e-9)
    assert v == 0.0


def test_timing_law_that_cannot_stop_at_the_end(unicycle_model, line_path):
    # g(5, v) = 1 - 0.5 - v >= 0.1 for every v in [0, 0.4]: theta cannot come to rest at theta_end = 5
    timing = mpfc.FirstOrderTiming(lam=0.1, c=1.0, v_min=0.0, v_max=0.4)
    with pytest.warns(mpfc.MPFCWarning, match="theta_end") as info:
        make_problem(unicycle_model, line_path, timing=timing)
    assert "0.1" in str(info[0].message)


def test_timing_law_non_scalar():
    with pytest.raises(mpfc.ConfigurationError, match="function"):
        mpfc.TimingLaw(lambda th, v: ca.vertcat(th, v), v_min=0.0, v_max=1.0)


# -- controller and simulate ------------------------------------------------------------


@pytest.fixture(scope="module")
def small_controller():
    model = mpfc.models.unicycle()
    path = mpfc.Path(lambda th: ca.vertcat(th, 0, 0), 0.0, 5.0)
    problem = make_problem(model, path, horizon=3)
    return mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))


@pytest.mark.parametrize("x", [(0.0, 0.0), (0.0, 0.0, 0.0, 0.0), [[0.0, 0.0, 0.0]]])
def test_controller_step_wrong_length(small_controller, x):
    with pytest.raises(mpfc.ConfigurationError, match="x"):
        small_controller.step(x)


@pytest.mark.parametrize(("x", "index"), [((0.0, math.nan, 0.0), 1), ((math.inf, 0.0, 0.0), 0)])
def test_controller_step_not_finite(small_controller, x, index):
    # a non-finite measurement is a refused step of the closed loop (the input guard), not a crash
    small_controller.reset()
    s = small_controller.step(x)
    assert s.status is mpfc.SolverStatus.INVALID_INPUT
    assert s.message.startswith(f"x[{index}]: expected a finite number")
    assert np.isfinite(s.u).all()


@pytest.mark.parametrize("duration", [0.0, -1.0, math.nan])
def test_simulate_bad_duration(small_controller, duration):
    with pytest.raises(mpfc.ConfigurationError, match="duration"):
        mpfc.simulate(small_controller, (0.0, 0.0, 0.0), duration=duration)


def test_controller_rejects_non_problem():
    with pytest.raises(mpfc.ConfigurationError, match="problem"):
        mpfc.Controller("not a problem", options=mpfc.SolverOptions(backend="ipopt"))  # type: ignore[arg-type]


def test_math_functions_on_symbols_are_caught():
    import math

    with pytest.raises(mpfc.ConfigurationError, match="dynamics.*casadi"):
        mpfc.Model(lambda x, u: ca.vertcat(u[0] * math.cos(x[2]), u[0], u[1]), 3, 2)
    path = mpfc.Path(lambda s: ca.vertcat(s, math.sin(s)), 0.0, 1.0)
    with pytest.raises(mpfc.PathError, match="not finite"):
        path.check_inside([-2, -2], [2, 2])


def test_output_of_matches_h():
    plain = mpfc.models.unicycle()
    np.testing.assert_array_equal(plain.output_of([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0])
    arm = mpfc.models.two_link_arm()
    q = np.array([0.3, -0.2, 0.0, 0.0])
    np.testing.assert_allclose(arm.output_of(q), np.asarray(arm.h(q)).ravel())
