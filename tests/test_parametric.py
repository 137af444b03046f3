"""Parametric generated code: weights, references, bounds and constants are
parameters of the NLP, changed by ``Controller.update`` without a rebuild."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

import mpfc
import mpfc.models
from mpfc.models.paper_robot import ROBOT_X0, robot_problem, robot_tracking_problem
from mpfc.ocp import codegen
from mpfc.ocp.transcription import MultipleShooting
from mpfc.paths import splines
from mpfc.solvers import BuildSettings

N = 6
X0 = ROBOT_X0


def _loop(controller: mpfc.Controller, steps: int = 3) -> list[mpfc.ControlStep]:
    """A few steps from X0 with small, fixed disturbances (no simulation model needed)."""
    return [controller.step(X0 + 0.01 * k * np.array([1.0, -1.0, 0.5])) for k in range(steps)]


def _assert_same(a: list[mpfc.ControlStep], b: list[mpfc.ControlStep], atol: float = 1e-8) -> None:
    for sa, sb in zip(a, b, strict=True):
        assert sa.status.ok and sb.status.ok
        np.testing.assert_allclose(sa.u_pred, sb.u_pred, atol=atol, rtol=0)
        np.testing.assert_allclose(sa.x_pred, sb.x_pred, atol=atol, rtol=0)
        np.testing.assert_allclose(sa.theta_pred, sb.theta_pred, atol=atol, rtol=0)


def _baked_solution(problem: mpfc.PathFollowingProblem, x0: np.ndarray, theta0: float) -> np.ndarray:
    """IPOPT on the NLP of ``problem.ocp()``: every value substituted as a constant."""
    tr = MultipleShooting(problem.horizon, problem.dt, problem.substeps).transcribe(problem.ocp())
    assert tr.design.size == 0  # nothing is a parameter here
    return _ipopt(tr, np.r_[x0, theta0])


def _ipopt(tr, z_init: np.ndarray) -> np.ndarray:
    solver = ca.nlpsol("s", "ipopt", tr.nlp, {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                                              "ipopt.tol": 1e-12})
    z = np.tile(z_init, (tr.horizon + 1, 1))
    x0 = tr.pack(z, np.zeros((tr.horizon, tr.ocp.nw)))
    sol = solver(x0=x0, p=np.r_[z_init, tr.d], lbx=tr.lbx, ubx=tr.ubx, lbg=tr.lbg, ubg=tr.ubg)
    assert solver.stats()["success"]
    return np.asarray(sol["x"]).ravel()


# -- the parameter vector ---------------------------------------------------------------------


def test_parameter_vector_has_named_slices():
    c = mpfc.Controller(robot_problem(horizon=N), options=mpfc.SolverOptions(backend="ipopt"))
    tr = c.transcription
    names = tr.params.names
    assert names[:2] == ("z_init", "q")
    for name in ("Q_sqrt", "R_sqrt", "P_sqrt", "u_ref", "v_ref", "z_lb", "z_ub", "w_lb", "w_ub", "timing.lam",
                 "timing.c"):
        assert name in names
    assert tr.params.size == tr.n_parameters == tr.nlp["p"].numel()
    values = tr.design.unpack(tr.d)
    np.testing.assert_allclose(values["Q_sqrt"], np.sqrt([1e5, 1e5, 1e5, 10.0]))
    np.testing.assert_allclose(values["z_ub"][-1], 0.0)  # theta_end of the path
    assert "Q_sqrt" in tr.params.describe()


@pytest.mark.slow
def test_a_changed_parameter_equals_the_problem_with_the_value_baked_in():
    """For each kind of parameter: IPOPT on the updated parametric NLP equals IPOPT on the NLP
    with the new value substituted as a constant."""
    model = mpfc.models.unicycle()
    narrow = dataclasses.replace(model, input_bounds=((0.0, -0.5), (10.0, 0.5)))
    cases = [
        {"Q": [2e5, 1e5, 5e4, 30.0]},
        {"R": [0.2, 0.05, 5e2]},
        {"v_ref": 0.2, "u_ref": [0.5, 0.0]},
        {"terminal_weight": [1e6, 1e6, 1e4, 100.0]},
        {"timing": mpfc.FirstOrderTiming(lam=2e-3, c=0.5, v_min=0.0, v_max=0.5)},
    ]
    for change in cases:
        c = mpfc.Controller(robot_problem(horizon=N), options=mpfc.SolverOptions(backend="ipopt"))
        assert c.update(**change) and c.rebuilds == 0
        baked = _baked_solution(robot_problem(horizon=N).replace(**change), X0, -6.0)
        np.testing.assert_allclose(_ipopt(c.transcription, np.r_[X0, -6.0]), baked, atol=1e-8, err_msg=str(change))
    c = mpfc.Controller(robot_problem(horizon=N), options=mpfc.SolverOptions(backend="ipopt"))
    assert c.update(input_bounds=((0.0, -0.5), (10.0, 0.5)))
    baked = _baked_solution(robot_problem(horizon=N).replace(model=narrow), X0, -6.0)
    np.testing.assert_allclose(_ipopt(c.transcription, np.r_[X0, -6.0]), baked, atol=1e-8)
    assert np.abs(c.transcription.unpack(baked)[1][:, 1]).max() == pytest.approx(0.5, abs=1e-6)  # bound active


@pytest.mark.parametrize("backend", ["riccati", "rti"])
def test_updated_controller_equals_a_fresh_one(backend):
    """Update (weights, references, bounds) then reset: the loop equals a fresh controller's."""
    opts = mpfc.SolverOptions(backend=backend)
    c = mpfc.Controller(robot_problem(horizon=N), options=opts)
    before = _loop(c, 2)  # a loop with the old values, so that the update lands on a used controller
    change = {"Q": [2e5, 1e5, 1e5, 50.0], "v_ref": 0.1}
    assert c.update(**change, input_bounds=((0.0, -0.5), (10.0, 0.5))) and c.rebuilds == 0
    c.reset()
    after = _loop(c)
    model = dataclasses.replace(mpfc.models.unicycle(), input_bounds=((0.0, -0.5), (10.0, 0.5)))
    fresh = mpfc.Controller(robot_problem(horizon=N).replace(model=model, **change), options=opts)
    _assert_same(after, _loop(fresh))
    assert np.abs(after[0].u_pred - before[0].u_pred).max() > 1e-3  # the update changed the plan
    assert np.abs(np.array([s.u_pred[:, 1] for s in after])).max() <= 0.5 + 1e-6


def test_update_in_a_running_loop_keeps_going_without_a_rebuild():
    c = mpfc.Controller(robot_problem(horizon=N), options=mpfc.SolverOptions(backend="riccati"))
    r = mpfc.simulate(c, X0, duration=1.0, stop_at_end=False)
    assert c.update(Q=[1e5, 1e5, 1e5, 100.0]) and c.rebuilds == 0
    step = c.step(r.x[-1])  # warm-started from the previous plan, with the new weight
    assert step.success


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One code cache for the compiled tests of this module (they build the same N = 2 problem)."""
    return str(tmp_path_factory.mktemp("mpfc_cache"))


@pytest.mark.slow
def test_compiled_and_interpreted_agree_after_an_update(cache):
    change = {"Q": [3e5, 1e5, 1e5, 20.0], "R": [0.2, 0.02, 2e3]}
    runs = []
    for compiled in (False, True):
        c = mpfc.Controller(robot_problem(horizon=2), options=mpfc.SolverOptions(
            backend="ipopt", compiled=compiled, cache_dir=cache))
        assert c.build.compiled is compiled
        _loop(c, 2)
        assert c.update(**change, input_bounds=((0.0, -0.6), (10.0, 0.6)))
        c.reset()
        runs.append(_loop(c))
    _assert_same(*runs)


def test_model_parameters_are_parameters_of_the_code():
    def dynamics(x, u, p):
        return ca.vertcat(p["gain"] * u[0] * ca.cos(x[2]), p["gain"] * u[0] * ca.sin(x[2]), u[1])

    base = mpfc.models.unicycle()
    bounds = {"input_bounds": ((0.0, -np.pi / 4), (12.5, np.pi / 4))}
    model = mpfc.Model(dynamics, states=3, inputs=2, parameters={"gain": 1.0}, **bounds)
    assert model.parameter_names == ("gain",)
    problem = robot_problem(horizon=N).replace(model=model)
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))
    assert "model.gain" in c.transcription.params.names
    assert c.update(parameters={"gain": 1.3}) and c.rebuilds == 0

    def baked_dynamics(x, u):
        return ca.vertcat(1.3 * u[0] * ca.cos(x[2]), 1.3 * u[0] * ca.sin(x[2]), u[1])

    baked = mpfc.Model(baked_dynamics, states=3, inputs=2, **bounds)
    expected = _baked_solution(problem.replace(model=baked), X0, -6.0)
    np.testing.assert_allclose(_ipopt(c.transcription, np.r_[X0, -6.0]), expected, atol=1e-8)
    np.testing.assert_allclose(base.rhs(X0, [1.0, 0.1]) * [1.3, 1.3, 1.0],
                               model.with_parameters(gain=1.3).rhs(X0, [1.0, 0.1]), atol=1e-14)
    with pytest.raises(mpfc.ConfigurationError, match="unknown names"):
        c.update(parameters={"mass": 2.0})
    with pytest.raises(mpfc.ConfigurationError, match="declares no parameters"):
        base.with_parameters(gain=1.0)


def test_tracking_problem_updates_too():
    opts = mpfc.SolverOptions(backend="riccati")
    c = mpfc.Controller(robot_tracking_problem(horizon=N), options=opts)
    _loop(c, 1)
    assert c.update(Q=[2e5, 1e5, 1e4], R=[0.5, 0.05]) and c.rebuilds == 0
    c.reset()
    fresh = mpfc.Controller(robot_tracking_problem(horizon=N).replace(Q=[2e5, 1e5, 1e4], R=[0.5, 0.05]), options=opts)
    _assert_same(_loop(c), _loop(fresh))


def test_bad_updates_are_refused_with_the_field_named():
    c = mpfc.Controller(robot_problem(horizon=N), options=mpfc.SolverOptions(backend="ipopt"))
    with pytest.raises(mpfc.ConfigurationError, match="Q: expected 4 entries, got 2"):
        c.update(Q=[1.0, 2.0])
    with pytest.raises(mpfc.ConfigurationError, match="R: expected a positive semidefinite"):
        c.update(R=[1.0, -1.0, 1.0])
    with pytest.raises(mpfc.ConfigurationError, match="not a field of PathFollowingProblem"):
        c.update(weights=[1.0])
    assert c.rebuilds == 0 and c.step(X0).success  # a refused update leaves the controller as it was


# -- structure: what rebuilds, what compiles --------------------------------------------------


def test_structural_changes_rebuild():
    c = mpfc.Controller(robot_problem(horizon=3), options=mpfc.SolverOptions(backend="ipopt"))
    assert not c.update(horizon=4) and c.rebuilds == 1  # another horizon
    assert c.transcription.horizon == 4
    other = mpfc.Path(lambda th: ca.vertcat(th / 2, 0.2 * ca.sin(th), 0.0), -6.0, 0.0, name="other")
    assert not c.update(path=other) and c.rebuilds == 2  # a path of another kind
    assert not c.update(state_bounds=((-10, -1.0, -np.pi), (10, 1.0, np.pi))) and c.rebuilds == 3  # newly finite
    assert not c.update(Q=[[1e5, 1.0, 0, 0], [1.0, 1e5, 0, 0], [0, 0, 1e5, 0], [0, 0, 0, 10]])  # not diagonal
    assert c.rebuilds == 4
    odometer = mpfc.Model(  # one more state (the distance driven): another state count
        lambda x, u: ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1], u[0]), states=4, inputs=2,
        input_bounds=((0.0, -np.pi / 4), (12.5, np.pi / 4)), output=lambda x: ca.vertcat(x[0], x[1], x[2]))
    assert not c.update(model=odometer) and c.rebuilds == 5
    assert c.transcription.ocp.nz == 5
    assert c.step(np.r_[X0, 0.0]).success


@pytest.mark.slow
def test_a_sweep_compiles_exactly_once(cache):
    """10 values each of Q, R, v_ref, the input bounds and same-sized data paths (PathData: the
    wave's amplitude): one compilation, ten different plans each."""
    opts = mpfc.SolverOptions(backend="ipopt", compiled=True, cache_dir=cache)
    before = codegen.build_count()
    c = mpfc.Controller(robot_problem(horizon=2).replace(path=_wave(0.3)), options=opts)
    built = codegen.build_count()
    # the solver's library and the projection's (8a), each unless the module's cache had it
    assert c.projection_build is not None
    assert built == before + (0 if c.build.cache_hit else 1) + (0 if c.projection_build.cache_hit else 1)
    sweeps = {
        "Q": [{"Q": [1e5, w, 1e5, 10.0]} for w in np.geomspace(1e3, 1e6, 10)],
        "R": [{"R": [r, r, 1e3]} for r in np.geomspace(1e-2, 1e2, 10)],
        "v_ref": [{"v_ref": v, "R": [0.1, 0.01, 1e7]} for v in np.linspace(0.0, 0.5, 10)],
        "bounds": [{"input_bounds": ((0.0, -b), (12.5, b))} for b in np.linspace(0.3, 0.8, 10)],
        "path": [{"path": _wave(a)} for a in np.linspace(0.1, 0.4, 10)],
    }
    for name, values in sweeps.items():
        plans = []
        for change in values:
            assert c.update(**change), (name, change)
            c.reset()
            s = c.step(X0)
            plans.append(np.r_[s.u_pred.ravel(), s.v_pred])
        spread = max(np.abs(p - plans[0]).max() for p in plans)
        assert spread > 1e-4, name  # every sweep moves the plan
    assert codegen.build_count() == built and c.rebuilds == 0


def _wave(amplitude: float) -> mpfc.Path:
    """The robot's path with its amplitude as path data (a parameter of the generated code)."""

    def evaluate(theta, values):
        pos = ca.vertcat(theta / 2, values["amplitude"][0] * ca.sin(2 * np.pi * ((theta + 6) / 6) ** 2))
        d = ca.jacobian(pos, theta) if isinstance(theta, ca.SX) else None
        if d is None:  # numbers: the heading from the derivative of the same expression
            t = ca.SX.sym("t")
            p = ca.vertcat(t / 2, values["amplitude"][0] * ca.sin(2 * np.pi * ((t + 6) / 6) ** 2))
            d = ca.Function("d", [t], [ca.jacobian(p, t)])(theta)
        return ca.vertcat(pos, ca.atan2(d[1], d[0]))

    data = mpfc.PathData("wave", {"amplitude": np.array([amplitude])}, evaluate)
    return mpfc.Path(lambda th: data.r(th), -6.0, 0.0, name="wave", data=data)


def test_path_data_are_parameters_of_the_code():
    c = mpfc.Controller(robot_problem(horizon=N).replace(path=_wave(0.3)), options=mpfc.SolverOptions(backend="ipopt"))
    assert "path.amplitude" in c.transcription.params.names
    assert c.update(path=_wave(0.4)) and c.rebuilds == 0
    wave = _wave(0.4)
    baked = robot_problem(horizon=N).replace(path=mpfc.Path(lambda th: wave.r(th), -6.0, 0.0))
    assert baked.path.data is None  # a plain path: the amplitude is a constant of its code
    expected = _baked_solution(baked, X0, -6.0)
    np.testing.assert_allclose(_ipopt(c.transcription, np.r_[X0, -6.0]), expected, atol=1e-8)


@pytest.mark.slow
def test_soft_weights_and_corridor_widths_are_parameters_of_the_code():
    """The soft-constraint weights and the constant corridor widths, speed limit and progress
    weights are slices of d: an update reuses the code and equals the problem with the value baked in."""
    bounded = dataclasses.replace(mpfc.models.unicycle(), state_bounds=((-10.0, -0.1, -4.0), (10.0, 0.1, 4.0)))
    x0 = np.array([-3.0, 0.2, 0.0])
    base = robot_problem(horizon=N).replace(model=bounded, soft=mpfc.SoftConstraints(state_bounds=10.0), validate=False)
    c = mpfc.Controller(base, options=mpfc.SolverOptions(backend="ipopt"))
    assert "soft.state_bounds" in c.transcription.design
    assert c.update(soft=mpfc.SoftConstraints(state_bounds=40.0)) and c.rebuilds == 0
    baked = MultipleShooting(N, base.dt, base.substeps).transcribe(
        base.replace(soft=mpfc.SoftConstraints(state_bounds=40.0)).ocp())
    assert baked.design.size == 0
    sol = _ipopt(c.transcription, np.r_[x0, -6.0])
    np.testing.assert_allclose(sol, _ipopt(baked, np.r_[x0, -6.0]), atol=1e-8)
    assert c.transcription.slacks(sol)["state_bounds"].max() > 1e-3  # the soft bound is active

    wide = mpfc.Corridor(left=0.4, right=-0.05)  # lateral error in [0.05, 0.4]: the robot keeps left
    corridor = robot_problem(horizon=N).replace(corridor=wide, speed_limit=mpfc.SpeedLimit(feed_rate=0.5))
    c = mpfc.Controller(corridor, options=mpfc.SolverOptions(backend="ipopt"))
    assert {"corridor.left", "corridor.right", "speed_limit.feed_rate"} <= set(c.transcription.design.names)
    change = {"corridor": mpfc.Corridor(left=0.4, right=-0.1), "speed_limit": mpfc.SpeedLimit(feed_rate=0.35)}
    before = _ipopt(c.transcription, np.r_[X0, -6.0])
    assert c.update(**change) and c.rebuilds == 0
    expected = _baked_solution(corridor.replace(**change), X0, -6.0)
    after = _ipopt(c.transcription, np.r_[X0, -6.0])
    np.testing.assert_allclose(after, expected, atol=1e-8)
    assert np.abs(after - before).max() > 1e-3  # the narrower corridor and lower limit changed the plan
    # a width given as a function of theta is structure (its expression is in the code)
    assert not c.update(corridor=mpfc.Corridor(left=lambda th: 0.4 + 0.01 * th, right=-0.1)) and c.rebuilds == 1


@pytest.mark.slow
def test_tables_of_widths_and_speed_limits_are_parameters_of_the_code():
    """Corridor widths and a speed limit given as (theta, values) tables: a table of the same
    size is a parameter update that equals the problem with the table baked in; another size
    rebuilds."""
    def problem(left, limit):
        return robot_problem(horizon=N).replace(corridor=mpfc.Corridor(left=left, right=-0.05),
                                                speed_limit=mpfc.SpeedLimit(maximum=limit))

    grid = [-6.0, -5.0, -4.0, 0.0]
    first = problem((grid, [0.4, 0.35, 0.3, 0.3]), (grid, [0.6, 0.5, 0.5, 0.6]))
    c = mpfc.Controller(first, options=mpfc.SolverOptions(backend="ipopt"))
    names = set(c.transcription.design.names)
    assert {"corridor.left.theta", "corridor.left.values", "speed_limit.maximum.values"} <= names
    before = _ipopt(c.transcription, np.r_[X0, -6.0])
    change = {"corridor": mpfc.Corridor(left=([-6.0, -5.5, -4.5, 0.0], [0.4, 0.3, 0.2, 0.3]), right=-0.05),
              "speed_limit": mpfc.SpeedLimit(maximum=(grid, [0.45, 0.4, 0.4, 0.6]))}
    assert c.update(**change) and c.rebuilds == 0
    after = _ipopt(c.transcription, np.r_[X0, -6.0])
    np.testing.assert_allclose(after, _baked_solution(first.replace(**change), X0, -6.0), atol=1e-8)
    assert np.abs(after - before).max() > 1e-3  # the new tables changed the plan
    longer = mpfc.Corridor(left=([-6.0, -5.0, -4.0, -2.0, 0.0], [0.4, 0.35, 0.3, 0.3, 0.3]), right=-0.05)
    assert not c.update(corridor=longer) and c.rebuilds == 1  # five samples, not four


def test_the_soft_corridor_weight_is_a_parameter_of_the_code():
    """Corridor(soft=w): an update of w reuses the code and equals the problem with w baked in."""
    def soft(weight):  # a corridor too narrow for the start: its slack is active
        return robot_problem(horizon=N).replace(corridor=mpfc.Corridor(left=0.02, right=0.02, soft=weight))

    c = mpfc.Controller(soft(10.0), options=mpfc.SolverOptions(backend="ipopt"))
    assert "soft.corridor" in c.transcription.design.names
    before = _ipopt(c.transcription, np.r_[X0, -6.0])
    assert c.update(corridor=mpfc.Corridor(left=0.02, right=0.02, soft=1e3)) and c.rebuilds == 0
    after = _ipopt(c.transcription, np.r_[X0, -6.0])
    baked = MultipleShooting(N, 0.1, 2).transcribe(soft(1e3).ocp())
    assert baked.design.size == 0
    np.testing.assert_allclose(after, _ipopt(baked, np.r_[X0, -6.0]), atol=1e-8)
    slack_before = c.transcription.slacks(before)["corridor"].sum()
    slack_after = c.transcription.slacks(after)["corridor"].sum()
    assert slack_after < slack_before - 1e-3  # the heavier weight pulls the plan towards the corridor
    assert np.abs(after - before).max() > 1e-2


# -- waypoint and sample paths: their spline coefficients are parameters ------------------------


def _waypoints(amplitude: float, count: int = 9) -> mpfc.Path:
    """The robot's wave through ``count`` waypoints, with its heading (for the unicycle's state)."""
    t = np.linspace(-6.0, 0.0, count)
    pts = np.c_[t / 2 + 3, amplitude * np.sin(2 * np.pi * ((t + 6) / 6) ** 2)]
    return splines.with_heading(splines.waypoint_path(pts, name="wave", parametric=True))


def _samples(amplitude: float, count: int = 120) -> mpfc.Path:
    """The same wave from ``count`` noisy samples (a smoothing fit)."""
    t = np.linspace(-6.0, 0.0, count)
    noise = 0.005 * np.random.default_rng(3).standard_normal((count, 2))
    pts = np.c_[t / 2 + 3, amplitude * np.sin(2 * np.pi * ((t + 6) / 6) ** 2)] + noise
    return splines.with_heading(splines.sample_path(pts, smoothing=0.006, name="wave", parametric=True))


def _on(path: mpfc.Path, horizon: int = N) -> mpfc.PathFollowingProblem:
    """The robot's problem on ``path`` (on [0, L]) with a timing law that can stop at L."""
    length, speed, lam = path.theta_end, 0.6, 0.01
    timing = mpfc.FirstOrderTiming(lam=lam, c=speed + lam * length, v_min=0.0, v_max=speed)
    return robot_problem(horizon=horizon).replace(path=path, timing=timing)


def _path_update(path: mpfc.Path) -> dict:
    """The update for a new path: its timing law's constant c follows the path's length."""
    return {"path": path, "timing": _on(path).timing}


X0_WAVE = np.array([0.0, 0.1, 0.0])


@pytest.mark.parametrize("make", [_waypoints, _samples], ids=["waypoints", "samples"])
@pytest.mark.slow
def test_a_same_sized_data_path_is_a_parameter_of_the_code(make):
    """A waypoint or sample path of another shape but as many points: the code is reused and
    IPOPT on the updated NLP equals IPOPT on the NLP with the new path baked in."""
    old, new = make(0.3), make(0.4)
    assert old.data.kind == new.data.kind and old.data.kind.endswith("-heading")
    c = mpfc.Controller(_on(old), options=mpfc.SolverOptions(backend="ipopt"))
    assert "path.coefficients" in c.transcription.params.names
    before = _ipopt(c.transcription, np.r_[X0_WAVE, 0.0])
    assert c.update(**_path_update(new)) and c.rebuilds == 0
    after = _ipopt(c.transcription, np.r_[X0_WAVE, 0.0])
    np.testing.assert_allclose(after, _baked_solution(_on(new), X0_WAVE, 0.0), atol=1e-8)
    assert np.abs(after - before).max() > 1e-2  # the new path moved the plan


@pytest.mark.slow
def test_a_path_update_equals_a_fresh_controller_in_closed_loop():
    opts = mpfc.SolverOptions(backend="riccati")
    c = mpfc.Controller(_on(_waypoints(0.3)), options=opts)
    mpfc.simulate(c, X0_WAVE, duration=0.5, stop_at_end=False)
    assert c.update(**_path_update(_waypoints(0.45))) and c.rebuilds == 0
    c.reset()
    fresh = mpfc.Controller(_on(_waypoints(0.45)), options=opts)
    a = mpfc.simulate(c, X0_WAVE, duration=1.0, stop_at_end=False)
    b = mpfc.simulate(fresh, X0_WAVE, duration=1.0, stop_at_end=False)
    assert a.success and b.success
    np.testing.assert_allclose(a.u, b.u, atol=1e-8, rtol=0)
    np.testing.assert_allclose(a.theta, b.theta, atol=1e-8, rtol=0)


def _corner(bend: float) -> mpfc.PathFollowingProblem:
    """A point mass following a 3-waypoint parametric path (8 pieces, the smallest useful size:
    compiled code of a parametric path grows with its pieces), horizon 2."""
    path = splines.waypoint_path([[0.0, 0.0], [1.0, bend], [2.0, 0.0]], parametric=True, name="corner")
    model = mpfc.Model(lambda x, u: ca.vertcat(x[2], x[3], u[0], u[1]), states=4, inputs=2,
                       input_bounds=((-2.0, -2.0), (2.0, 2.0)), output=lambda x: x[:2])
    length, speed, lam = path.theta_end, 0.8, 0.01
    timing = mpfc.FirstOrderTiming(lam=lam, c=speed + lam * length, v_min=0.0, v_max=speed)
    return mpfc.PathFollowingProblem(model=model, path=path, timing=timing, Q=[1e4, 1e4, 1.0], R=[1e-2, 1e-2, 1e-1],
                                     horizon=2, dt=0.1, substeps=1, projection_indices=(0, 1))


def _corner_update(bend: float) -> dict:
    new = _corner(bend)
    return {"path": new.path, "timing": new.timing}


X0_CORNER = np.array([0.0, 0.05, 0.0, 0.0])
# The corner's compiled tests build 736 kB of C, at -O1: what they check (the path a parameter of
# the code, one compilation for a sweep) holds at every level, and gcc's -O3 took most of the
# module's CPU on this one library.
CORNER_BUILD = BuildSettings(optimization="-O1")


@pytest.mark.slow  # one compilation of 736 kB of C (at -O1), shared with the sweep
def test_compiled_and_interpreted_agree_after_a_path_update(cache):
    runs = []
    for compiled in (False, True):
        c = mpfc.Controller(_corner(0.3), options=mpfc.SolverOptions(backend="ipopt", compiled=compiled,
                                                                      cache_dir=cache, build=CORNER_BUILD))
        assert c.build.compiled is compiled
        c.step(X0_CORNER)
        assert c.update(**_corner_update(0.5)) and c.rebuilds == 0
        c.reset()
        runs.append([c.step(X0_CORNER + 0.01 * k) for k in range(3)])
    _assert_same(*runs)


@pytest.mark.slow
def test_a_sweep_of_same_sized_waypoint_paths_compiles_exactly_once(cache):
    """10 parametric waypoint paths of 3 points (another bend each): one compilation, ten plans;
    a fresh controller of another such path finds the solver's code in the cache."""
    opts = mpfc.SolverOptions(backend="ipopt", compiled=True, cache_dir=cache, build=CORNER_BUILD)
    before = codegen.build_count()
    c = mpfc.Controller(_corner(0.3), options=opts)
    built = codegen.build_count()
    assert built == before + (0 if c.build.cache_hit else 1)
    plans = []
    for bend in np.linspace(0.1, 0.6, 10):
        assert c.update(**_corner_update(bend)), bend
        c.reset()
        s = c.step(X0_CORNER)
        plans.append(np.r_[s.u_pred.ravel(), s.v_pred])
    assert max(np.abs(p - plans[0]).max() for p in plans) > 1e-3  # every path moves the plan
    assert codegen.build_count() == built and c.rebuilds == 0
    again = mpfc.Controller(_corner(0.45), options=opts)
    assert again.build.cache_hit  # the solver's code is found in the cache; the compiled projection
    assert codegen.build_count() == built + 1  # (8a) has the path's grid in it: it is compiled anew


@pytest.mark.slow
def test_a_data_path_of_another_size_or_kind_rebuilds():
    c = mpfc.Controller(_on(_waypoints(0.3)), options=mpfc.SolverOptions(backend="ipopt"))
    assert not c.update(**_path_update(_waypoints(0.3, count=12))) and c.rebuilds == 1  # 4 * 11 pieces, not 4 * 8
    assert c.problem.path.data.kind == "arc-length-poly7-2d-44-heading"
    t = np.linspace(0.0, 6.0, 9)
    forced = splines.with_heading(splines.waypoint_path(np.c_[t / 2, 0.3 * np.sin(t)], parametric=True, pieces=16))
    assert not c.update(**_path_update(forced)) and c.rebuilds == 2  # the size given
    assert not c.update(**_path_update(mpfc.Path(lambda th: ca.vertcat(th, 0.1 * th, 0.1), 0.0, 3.0)))
    assert c.rebuilds == 3  # an analytic path: another kind
    assert c.step(X0_WAVE).success


def test_the_size_of_a_data_path_is_checked():
    with pytest.raises(mpfc.ConfigurationError, match="pieces: expected an integer >= 1, got 0"):
        splines.waypoint_path([[0, 0], [1, 0], [2, 1]], parametric=True, pieces=0)
    corners = [[0, 0], [1, 0], [1, 1], [0, 1], [0, 2], [2, 3]]
    with pytest.raises(mpfc.PathError, match="give more than pieces = 5"):
        splines.waypoint_path(corners, parametric=True, pieces=5)  # one polynomial per interval is too coarse here
    with pytest.raises(mpfc.PathError, match="pieces = 7 is not a multiple of the 5 waypoint intervals"):
        splines.waypoint_path(corners, parametric=True, pieces=7)
    assert splines.waypoint_path(corners, parametric=True, pieces=40).data.kind == "arc-length-poly7-2d-40"
