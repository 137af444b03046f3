"""One controller from Python to C: the exported package against the Python controller.

With ``cold_start="sqp"`` the Python ``riccati`` and ``rti`` controllers start the way their
package starts (the Gauss-Newton SQP from the initial guess; the default cold start is IPOPT's,
which reaches starts the SQP does not), so the closed loop of the C package equals the Python
controller's from step 0; the braking safe stop, the
input-delay prediction and the run-time parameters (``mpfc_set_design``) are the Python
controller's too. The generated code is compiled at -O0 here (quick to build); every build has
-ffp-contract=off, so the inputs agree to the last bit (measured: 0.0 on every step).
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc import deploy
from mpfc.deploy._export import BACKENDS
from mpfc.files import problem_file as config
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.problem.model import model_step
from mpfc.problem.viability import BrakingStop
from test_deploy import _inject  # the failure injection of the C-against-Python policy tests

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")

# every shipped example that `mpfc export` accepts (race_track.toml has a progress reward, which
# the Gauss-Newton back-ends refuse)
EXPORTABLE = ("agv_aisle", "car_parking", "custom_model", "designed_arc", "robot", "two_link_arm", "xy_table",
              "xy_table_feed")


def _sqp(options: mpfc.SolverOptions) -> mpfc.SolverOptions:
    """``options`` with the package's own cold start (the Gauss-Newton SQP; the default is IPOPT)."""
    return replace(options, **{options.backend: replace(options.settings, cold_start="sqp")})


def example_pair(name: str, horizon: int, directory: Path, *, backend: str | None = None,
                 gen_cflags: str = "-O0") -> tuple[mpfc.Controller, deploy.CController, config.ProblemFile]:
    """The example's default Python controller at ``horizon`` and its exported package, loaded."""
    pf = config.load(EXAMPLES / f"{name}.toml")
    if backend is None:
        backend = pf.solver.backend if pf.solver.backend in BACKENDS else "rti"
    problem = replace(pf.path_following, horizon=horizon)
    options = _sqp(replace(pf.solver.with_backend(backend), compiled=False))
    py = mpfc.Controller(problem, options=options, projection=pf.projection, policy=pf.policy,
                         input_delay=pf.input_delay)
    deploy.export(py, directory, x0=pf.x0)
    return py, deploy.load(directory, problem, options=options, gen_cflags=gen_cflags), pf


def example_loops(py: mpfc.Controller, cc: deploy.CController, pf: config.ProblemFile) -> tuple[mpfc.Result, mpfc.Result]:
    """The example's own closed loop (duration, stop at the end) with each controller."""
    kw = dict(duration=pf.duration, stop_at_end=pf.stop_at_end,
              options=mpfc.SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance,
                                             input_delay=pf.input_delay))
    return mpfc.simulate(py, pf.x0, **kw), mpfc.simulate(cc, pf.x0, **kw)


def test_the_python_controllers_start_as_the_package_does_when_asked():
    problem = robot_problem(horizon=6)
    for backend in ("riccati", "rti"):
        step = mpfc.Controller(problem, options=_sqp(mpfc.SolverOptions(backend=backend))).step(ROBOT_X0)
        assert step.cold_start and step.status.ok and step.message.startswith("converged")  # the SQP's own message
        assert mpfc.Controller(problem, options=mpfc.SolverOptions(backend=backend)).step(ROBOT_X0).message == \
            "Solve_Succeeded"  # the default: IPOPT
    with pytest.raises(mpfc.ConfigurationError, match=r"^rti.cold_start: expected None, 'sqp' or 'ipopt', got 'hpipm'"):
        mpfc.solvers.RtiSettings(cold_start="hpipm")
    with pytest.raises(mpfc.ConfigurationError, match=r"^rti.cold_start: 'sqp' is the Riccati SQP"):
        mpfc.Controller(problem, options=mpfc.SolverOptions(
            backend="rti", rti=mpfc.solvers.RtiSettings(qp_solver="hpipm", cold_start="sqp")))
    keys = mpfc.solvers.options.options_from_keys({"backend": "riccati", "cold_start": "ipopt"})
    assert keys.riccati.cold_start == "ipopt"


@pytest.mark.slow
@pytest.mark.parametrize("name", EXPORTABLE)
def test_c_equals_the_default_python_controller_from_step_0_on_every_exportable_example(name, tmp_path):
    py, cc, pf = example_pair(name, 10, tmp_path)
    rp, rc = example_loops(py, cc, pf)
    assert rc.steps == rp.steps > 10
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0 on every example
    np.testing.assert_allclose(rc.theta, rp.theta, rtol=0, atol=1e-9)
    assert rc.status == rp.status and list(rc.iterations) == list(rp.iterations)




@pytest.mark.slow
def test_the_braking_safe_stop_in_c_gives_pythons_inputs(tmp_path):
    """xy_table.toml's safe_input = "brake": once the plan is used up, both stop the axes alike."""
    py, cc, pf = example_pair("xy_table", 5, tmp_path)
    assert isinstance(py.policy.safe_input, BrakingStop) and cc.manifest["safe_input"] == "brake"
    failing = set(range(20, 32))  # longer than the plan (N - 1 = 4 shifts): 24 .. 31 are safe stops
    for c in (py, cc):
        _inject(c, failing, mpfc.SolverStatus.MAX_ITER)
    rp, rc = example_loops(py, cc, pf)
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    stops = [k for k, a in enumerate(rc.action) if a == "safe_stop"]
    assert stops == [k for k, a in enumerate(rp.action) if a == "safe_stop"] and len(stops) >= 4
    # the braking jerk, not the input nearest zero (which holds each axis' acceleration)
    assert np.abs(rc.u[stops]).max() > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["rti", "riccati"])
def test_the_input_delay_prediction_in_c_gives_pythons_inputs(backend, tmp_path):
    problem = robot_problem(horizon=8)
    options = _sqp(mpfc.SolverOptions(backend=backend))
    py = mpfc.Controller(problem, options=options, input_delay=2)
    deploy.export(py, tmp_path)
    cc = deploy.load(tmp_path, problem, options=options, gen_cflags="-O0")
    assert cc.input_delay == 2
    kw = dict(duration=6.0, stop_at_end=False, options=mpfc.SimulationOptions(input_delay=2))
    rp, rc = mpfc.simulate(py, ROBOT_X0, **kw), mpfc.simulate(cc, ROBOT_X0, **kw)
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    assert rc.status_counts["success"] == rc.steps == 60
    # inputs in flight given at reset: the package's prediction starts from them
    sent = [np.array([1.0, 0.1]), np.array([2.0, -0.1])]
    for c in (py, cc):
        c.reset(in_flight=sent)
    np.testing.assert_allclose(cc.step(ROBOT_X0).u, py.step(ROBOT_X0).u, rtol=0, atol=1e-9)
    with pytest.raises(mpfc.ConfigurationError, match=r"in_flight: expected 2 finite inputs of 2 entries"):
        cc.reset(in_flight=[np.zeros(2)])


@pytest.mark.slow
def test_after_an_update_of_its_run_time_parameters_c_equals_python(tmp_path):
    """mpfc_set_design: weights, the speed reference and the input and state bounds, no rebuild."""
    problem = robot_problem(horizon=10)
    options = _sqp(mpfc.SolverOptions(backend="rti"))
    py = mpfc.Controller(problem, options=options)
    deploy.export(py, tmp_path)
    cc = deploy.load(tmp_path, problem, options=options, gen_cflags="-O0")
    m = problem.model
    changes = dict(Q=2.0 * np.asarray(problem.Q), v_ref=0.8 * problem.v_ref,
                   input_bounds=(m.u_lb, np.array([0.25, m.u_ub[1]])))  # u1 ~0.28 before
    x = {id(c): np.array(ROBOT_X0, dtype=float) for c in (py, cc)}
    inputs = {id(c): [] for c in (py, cc)}
    plant = model_step(m, problem.dt, 10)
    for k in range(60):
        if k == 25:
            assert py.update(**changes) and py.rebuilds == 0
            assert cc.update(**changes)
        for c in (py, cc):
            u = c.step(x[id(c)]).u
            inputs[id(c)].append(u)
            x[id(c)] = np.asarray(plant(x[id(c)], u)).ravel()
    up, uc = np.array(inputs[id(py)]), np.array(inputs[id(cc)])
    np.testing.assert_allclose(uc, up, rtol=0, atol=1e-9)  # measured: 0.0
    assert up[25:, 0].max() <= 0.25 + 1e-9 < up[:25, 0].max()  # the new bound holds the speed
    with pytest.raises(mpfc.ConfigurationError, match=r"^path: the package projects onto the exported path's grid"):
        cc.update(path=problem.path)
    with pytest.raises(mpfc.ConfigurationError, match=r"^input_bounds: a structural change"):
        cc.update(input_bounds=(np.full(2, -np.inf), m.u_ub))


def test_an_input_delay_is_exported_as_its_prediction(tmp_path):
    c = mpfc.Controller(robot_problem(horizon=4), options=_sqp(mpfc.SolverOptions(backend="rti")), input_delay=1)
    pkg = deploy.export(c, tmp_path)
    config_h = (tmp_path / "mpfc_config.h").read_text()
    assert "#define MPFC_INPUT_DELAY 1" in config_h and "#define MPFC_SAFE_BRAKE 0" in config_h
    assert (tmp_path / "generated" / "mpfc_gen_delay.c").exists() and pkg.backend == "rti"


@pytest.mark.slow
def test_the_iteration_budget_stops_c_where_it_stops_python(tmp_path):
    """riccati's sqp_budget / ipm_budget in C: a far start hits them on the same steps, with the same inputs."""
    problem = robot_problem(horizon=8)
    options = mpfc.SolverOptions(backend="riccati", riccati=mpfc.solvers.RiccatiSettings(sqp_budget=4, ipm_budget=12,
                                                                                         cold_start="sqp"))
    py = mpfc.Controller(problem, options=options)
    deploy.export(py, tmp_path)
    cc = deploy.load(tmp_path, problem, options=options, gen_cflags="-O0")
    far = np.array([-4.0, 2.5, 2.0])  # 2.5 m off the path, heading away from it
    steps = {}
    for c in (py, cc):
        c.reset()
        steps[id(c)] = [c.step(far + 0.02 * k) for k in range(30)]
    sp, sc = steps[id(py)], steps[id(cc)]
    np.testing.assert_allclose([s.u for s in sc], [s.u for s in sp], rtol=0, atol=1e-9)  # measured: 0.0
    assert [s.status for s in sc] == [s.status for s in sp]
    capped = [k for k, s in enumerate(sp) if s.message.startswith("iteration budget")]
    assert capped and capped == [k for k, s in enumerate(sc) if s.message.endswith("iteration budget")]
    assert all(s.iterations <= 4 for s in sp if not s.cold_start)  # a cold solve has first_max_iter


@pytest.mark.slow
def test_a_package_on_a_closed_path_starts_the_lap_at_the_seam_as_python_does(tmp_path):
    """Projector.keep_lap in C: a start just before a closed path's seam starts the lap."""
    from mpfc.paths import splines
    from test_seam import lemniscate, point_mass

    path = splines.waypoint_path(lemniscate(), closed=True, name="lemniscate")
    L = path.theta_end
    problem = mpfc.PathFollowingProblem(
        model=point_mass(), path=path, timing=mpfc.TimingLaw(lambda th, v: 0.01 * (L - th) + 1.0 - v, v_min=0.0, v_max=1.0),
        Q=[1e3, 1e3, 1.0], R=[1e-2, 1e-2, 1e-1], v_ref=0.0, horizon=8, dt=0.1)
    tangent = path.tangent(L - 0.2)
    x0 = np.r_[path(L - 0.2), tangent / np.linalg.norm(tangent)]
    options = _sqp(mpfc.SolverOptions(backend="rti"))
    py = mpfc.Controller(problem, options=options)
    deploy.export(py, tmp_path)
    cc = deploy.load(tmp_path, problem, options=options, gen_cflags="-O0")
    rp, rc = (mpfc.simulate(c, x0, duration=3.0, stop_at_end=False) for c in (py, cc))
    assert rc.theta[0] == rp.theta[0] == path.theta_start  # without the lap rule in C: 31.26, near the end
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)
    assert rc.theta[-1] > 2.0  # along the lap
