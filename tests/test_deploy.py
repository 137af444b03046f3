"""The exported C controller: refusals, a strict C99 build, sanitizers, and software in the loop."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc import deploy
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.solvers import RtiSettings

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")


@pytest.fixture(scope="module")
def small_package(tmp_path_factory):
    """The robot at N = 3 with rti, exported (a small package: quick to compile)."""
    c = mpfc.Controller(robot_problem(horizon=3), options=mpfc.SolverOptions(backend="rti"))
    out = tmp_path_factory.mktemp("rti3")
    deploy.export(c, out, x0=ROBOT_X0, steps=30)
    return c, out


@pytest.mark.parametrize("backend", ["ipopt", "fatrop", "sqp"])
def test_solver_libraries_are_refused_with_the_reason(backend, tmp_path):
    c = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend=backend))
    word = {"ipopt": "IPOPT", "fatrop": "FATROP", "sqp": "HPIPM"}[backend]
    with pytest.raises(mpfc.ConfigurationError, match=f"backend: '{backend}' cannot be exported: .*{word}"):
        deploy.export(c, tmp_path)
    assert not (tmp_path / "mpfc.c").exists()


def test_the_active_set_rti_and_tracking_are_refused(tmp_path):
    c = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="hpipm")))
    with pytest.raises(mpfc.ConfigurationError, match="active-set QP .*HPIPM"):
        deploy.export(c, tmp_path)
    from mpfc.models.paper_robot import robot_tracking_problem

    t = mpfc.Controller(robot_tracking_problem(horizon=4), options=mpfc.SolverOptions(backend="rti"))
    with pytest.raises(mpfc.ConfigurationError, match="PathFollowingProblem, got TrackingProblem"):
        deploy.export(t, tmp_path)


def test_a_safe_input_function_is_refused(tmp_path):
    """The package's safe stop is the input nearest zero or the braking stop; a Python safe_input cannot go into C."""
    policy = mpfc.control.policy.FailurePolicy(safe_input=lambda x: [0.0, 0.0])
    c = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="rti"), policy=policy)
    with pytest.raises(mpfc.ConfigurationError, match="policy.safe_input: a Python function cannot be exported"):
        deploy.export(c, tmp_path)
    assert not (tmp_path / "mpfc.c").exists()


def test_a_python_callback_is_refused(tmp_path, line_path):
    import casadi as ca

    class Unicycle(ca.Callback):
        """The unicycle's dynamics evaluated in Python: CasADi cannot generate it as C."""

        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("py_unicycle", {"enable_fd": True})

        def get_n_in(self):
            return 2

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(3 if i == 0 else 2, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(3, 1)

        def eval(self, arg):
            x, u = arg
            return [ca.vertcat(u[0] * np.cos(float(x[2])), u[0] * np.sin(float(x[2])), u[1])]

    dyn = Unicycle()
    model = mpfc.Model(dynamics=dyn, states=3, inputs=2, input_bounds=([0, -1], [12.5, 1]))
    problem = mpfc.PathFollowingProblem(
        model=model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
        Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=3, dt=0.1,
    )
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="rti"))
    with pytest.raises(mpfc.ConfigurationError, match="'py_unicycle', a CallbackInternal that CasADi cannot generate"):
        deploy.export(c, tmp_path)
    assert not (tmp_path / "generated").exists()


@pytest.mark.slow
def test_the_runtime_is_strict_c99_and_needs_only_libc_and_libm(small_package):
    """mpfc.c, mpfc_data.c and main.c under -std=c99 -Wall -Wextra -Werror -pedantic (the
    Makefile's CFLAGS); the generated code apart; the example links with -lm alone."""
    _, out = small_package
    done = subprocess.run(["make", "-s", "-j2", "GEN_CFLAGS=-O0", "mpfc_example"], cwd=out, capture_output=True,
                          text=True, check=False)
    assert done.returncode == 0, done.stderr
    text = (out / "Makefile").read_text()
    assert "CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic" in text
    nm = subprocess.run(["nm", "-u", str(out / "mpfc_example")], capture_output=True, text=True, check=True).stdout
    undefined = {line.split()[-1].split("@")[0] for line in nm.splitlines() if line.strip()}
    allowed = {"clock_gettime", "fopen", "fclose", "fprintf", "printf", "puts", "putchar", "fputc", "fwrite",
               "memcpy", "memset", "qsort", "strtol", "sqrt", "sin", "cos", "atan2", "fabs", "pow", "exp", "log",
               "tan", "atan", "fmin", "fmax", "floor", "__libc_start_main", "__stack_chk_fail", "__gmon_start__",
               "_ITM_deregisterTMCloneTable", "_ITM_registerTMCloneTable", "__cxa_finalize", "stderr"}
    assert undefined <= allowed, undefined - allowed
    assert "malloc" not in undefined and "free" not in undefined  # nothing allocated, ever
    src = "\n".join(p.read_text() for p in [out / "mpfc.c", *sorted((out / "generated").glob("*.c"))])
    assert "malloc" not in src


_MINMAX_HARNESS = r"""
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
int mpfc_t_minmax(const double **arg, double **res, long long int *iw, double *w, int mem);
static uint64_t bits(double v) { uint64_t u; memcpy(&u, &v, sizeof u); return u; }
int main(void)
{
    volatile double v[] = {0.0, -0.0, 1.0, -1.0, 2.5, 1e-310, -1e-310, HUGE_VAL, -HUGE_VAL, NAN, -NAN};
    int n = (int)(sizeof v / sizeof v[0]), i, j, bad = 0;
    double w[64], out[2];
    long long int iw[8];
    for (i = 0; i < n; ++i) {
        for (j = 0; j < n; ++j) {
            double x = v[i], y = v[j];
            const double *arg[2];
            double *res[2];
            arg[0] = &x; arg[1] = &y; res[0] = &out[0]; res[1] = &out[1];
            mpfc_t_minmax(arg, res, iw, w, 0);
            bad += bits(out[0]) != bits(fmax(x, y));
            bad += bits(out[1]) != bits(fmin(x, y));
        }
    }
    printf("%d pairs, %d differ\n", n * n, bad);
    return bad != 0;
}
"""


@pytest.mark.parametrize("flags", ["-O0", "-O3 -march=native -fno-semantic-interposition -fno-math-errno"])
def test_the_generated_fmax_and_fmin_give_libms_bits_for_every_input(tmp_path, flags):
    """The export writes CasADi's fmax/fmin helpers out instead of calling libm (about 1,090
    calls per interior-point iteration); their results must be libm's to the bit, NaNs, signed
    zeros, infinities and subnormals included (the failure policy detects a NaN; C == Python)."""
    import casadi as ca

    from mpfc.deploy._export import _generate

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    _generate(ca.Function("mpfc_t_minmax", [x, y], [ca.fmax(x, y), ca.fmin(x, y)]), tmp_path, "the test function")
    text = (tmp_path / "mpfc_t_minmax.c").read_text()
    assert "fmax(x, y)" not in text and "fmin(x, y)" not in text  # libm is not called
    (tmp_path / "main.c").write_text(_MINMAX_HARNESS)
    exe = tmp_path / "minmax"
    subprocess.run(["gcc", *flags.split(), "-ffp-contract=off", "-fPIC", "main.c", "mpfc_t_minmax.c", "-lm", "-o",
                    str(exe)], cwd=tmp_path, check=True)
    done = subprocess.run([str(exe)], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "121 pairs, 0 differ" in done.stdout, done.stdout


@pytest.mark.slow
def test_run_example_reads_the_examples_own_timings_and_memory(small_package):
    _, out = small_package
    ex = deploy.run_example(out, gen_cflags="-O0")
    assert ex["steps"] == 30 and ex["fallbacks"] == 0
    for phase in ("feedback", "prepare"):
        t = ex[phase]
        assert 0 < t["median"] <= t["p99"] <= t["max"]
    assert ex["state_bytes"] > 0 and ex["table_bytes"] > 0 and ex["cold_us"] > ex["feedback"]["median"]
    c_csv = (out / "closed_loop.csv").read_text()
    assert c_csv.count("\n") == 31
    # the columns both write carry the same names: t, the model's states and inputs, theta, v
    c_ctl, _ = small_package
    mpfc.simulate(c_ctl, ROBOT_X0, duration=2 * c_ctl.problem.dt, stop_at_end=False).to_csv(out / "python.csv")
    py_head = (out / "python.csv").read_text().splitlines()[0].split(",")
    c_head = c_csv.splitlines()[0].split(",")
    shared = py_head.index("v") + 1
    assert py_head[:shared] == ["t", "x1", "x2", "x3", "u1", "u2", "theta", "v"]
    assert c_head[:shared] == py_head[:shared]
    assert c_head[shared:] == ["status", "fallback", "iterations", "ipm_iterations", "feedback_us", "prepare_us"]


@pytest.mark.slow
def test_the_example_runs_clean_under_address_and_undefined_behavior_sanitizers(small_package):
    _, out = small_package
    done = subprocess.run(["make", "-s", "-j2", "sanitize", "STEPS=30"], cwd=out, capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "ERROR: AddressSanitizer" not in done.stderr and "runtime error" not in done.stderr
    assert "ERROR: LeakSanitizer" not in done.stderr
    assert "30 steps, 0 fallbacks" in done.stdout
    rows = (out / "sanitize.csv").read_text().splitlines()
    assert len(rows) == 31 and all(",success," in r for r in rows[1:])
    # without STEPS: the package's own number of steps (it used to pass none: "steps: ... got 0")
    again = subprocess.run(["make", "-s", "sanitize"], cwd=out, capture_output=True, text=True, check=False)
    assert again.returncode == 0 and "30 steps, 0 fallbacks" in again.stdout, again.stderr[-2000:]


# -- software in the loop: the C controller against the Python one ---------------------------
# Both solve the same problems from step 0: the package has no IPOPT, so its cold start is the
# Gauss-Newton SQP from the initial guess, and deploy.python_twin gives the Python controller
# that same first step. The generated code is compiled at -O0 here (quick to build); every
# build compiles with -ffp-contract=off, so the C inputs equal the (interpreted) Python
# controller's to the last bit (measured: 0.0 difference on every step).

FULL = os.environ.get("MPFC_DEPLOY_TESTS") == "full"


def _pair(problem, options, tmp_path_factory, name, projection="closest"):
    py = deploy.python_twin(problem, options, projection=projection)
    out = tmp_path_factory.mktemp(name)
    deploy.export(py, out)
    return py, deploy.load(out, problem, options=options, gen_cflags="-O0")


@pytest.fixture(scope="module")
def robot_rti(tmp_path_factory):
    """The robot benchmark (N = 20) with rti: the Python twin and the loaded C package."""
    return _pair(robot_problem(horizon=20), mpfc.SolverOptions(backend="rti"), tmp_path_factory, "robot_rti")


def _loops(py, cc, x0, **kw):
    return mpfc.simulate(py, x0, **kw), mpfc.simulate(cc, x0, **kw)


@pytest.mark.slow
def test_c_inputs_equal_python_over_the_robots_150_steps(robot_rti):
    py, cc = robot_rti
    rp, rc = _loops(py, cc, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    assert rc.steps == rp.steps == 150
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(rc.theta, rp.theta, rtol=0, atol=1e-9)
    assert rc.status == rp.status and rc.status_counts["success"] == 150
    assert list(rc.iterations) == list(rp.iterations)  # the cold start: 55 SQP iterations
    assert rc.path_error_max < 1e-3  # measured 2.7e-4, as the Python rti's
    assert cc.state_bytes > 0 and cc.table_bytes > 0


@pytest.mark.slow
def test_a_second_c_closed_loop_equals_the_first(robot_rti):
    """reset() forgets the plan, theta and the interior point's warm start in C too."""
    _, cc = robot_rti
    a = mpfc.simulate(cc, ROBOT_X0, duration=3.0, stop_at_end=False)
    b = mpfc.simulate(cc, ROBOT_X0, duration=3.0, stop_at_end=False)
    np.testing.assert_array_equal(a.u, b.u)


@pytest.mark.slow
def test_the_c_controller_has_no_inputs_in_flight(robot_rti):
    """input_delay = 0 in C: reset takes no inputs in flight, in any container, and refuses some by name."""
    _, cc = robot_rti
    assert cc.input_delay == 0
    for none in (None, [], np.zeros((0, 2))):
        cc.reset(in_flight=none)
    for some in ([np.zeros(2)], np.zeros((1, 2))):
        with pytest.raises(mpfc.ConfigurationError, match=r"in_flight: expected none .* got 1 inputs"):
            cc.reset(in_flight=some)


def _inject(controller, steps, status):
    """Make the solves of the given steps (0-based, per closed loop) report ``status``."""
    if isinstance(controller, deploy.CController):
        feedback = controller.feedback

        def c_feedback(x, t=None):
            if controller._k in steps:
                controller.inject_failure(status)
            return feedback(x, t)

        controller.feedback = c_feedback
        return
    backend = controller.backend
    from dataclasses import replace

    # warm and cold solves alike: after 3 failures in a row the policy's next solve is a cold start
    def failing(solve):
        def py_solve(*args, **kwargs):  # solve_first takes capped=...
            out = solve(*args, **kwargs)
            return replace(out, status=status) if controller._k in steps else out

        return py_solve

    # simulate runs prepare() and feedback(): a warm step solves in the back-end's feedback()
    backend.feedback = failing(backend.feedback)
    backend.solve_first = failing(backend.solve_first)


@pytest.mark.slow
def test_the_failure_policy_in_c_gives_pythons_fallback_inputs(robot_rti):
    """mpfc.control.policy in C: shifted plans, a cold start after 3 failures in a row, the safe stop."""
    py, cc = robot_rti
    # 50-54: five in a row, so 53 and 54 are (failed) cold starts and 55 a successful one;
    # 100-120: longer than the plan (N - 1 = 19 shifts), so 119 and 120 are safe stops
    failing = {20, *range(50, 55), 90, *range(100, 121)}
    for c in (py, cc):
        _inject(c, failing, mpfc.SolverStatus.MAX_ITER)
    try:
        rp, rc = _loops(py, cc, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    finally:
        cc.__dict__.pop("feedback", None)
        py.backend.__dict__.pop("feedback", None)
        py.backend.__dict__.pop("solve_first", None)
    assert list(np.nonzero(rc.fallback)[0]) == sorted(failing) == list(np.nonzero(rp.fallback)[0])
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    assert rc.status == rp.status
    assert [k for k, a in enumerate(rp.action) if a == "safe_stop"] == [119, 120]
    assert rc.action == rp.action and list(rc.cold_start) == list(rp.cold_start)
    np.testing.assert_array_equal(rc.u[119:121], np.zeros((2, 2)))  # u1 in [0, 12.5], u2 in [-pi/4, pi/4]: nearest zero


@pytest.mark.slow
def test_the_sensitivity_feedback_in_c_equals_python_with_injected_failures(tmp_path_factory):
    """rti_feedback="sensitivity": the QP and its gains in mpfc_prepare, the move along them in
    mpfc_feedback; C equals Python over the robot's 150 steps, fallbacks and a cold start included."""
    options = mpfc.SolverOptions(backend="rti", rti=RtiSettings(feedback="sensitivity"))
    py, cc = _pair(robot_problem(horizon=8), options, tmp_path_factory, "robot_sens")
    assert "#define MPFC_RTI_SENSITIVITY 1" in (Path(cc.build.path).parent / "mpfc_config.h").read_text()
    failing = {30, *range(60, 64)}  # 60-62 shift the plan, 63 is a (failed) cold start, 64 a good one
    for c in (py, cc):
        _inject(c, failing, mpfc.SolverStatus.MAX_ITER)
    rp, rc = _loops(py, cc, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    assert rc.steps == rp.steps == 150
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(rc.theta, rp.theta, rtol=0, atol=1e-9)
    assert rc.status == rp.status and rc.action == rp.action and list(rc.cold_start) == list(rp.cold_start)
    assert list(np.nonzero(rc.fallback)[0]) == sorted(failing)
    assert list(np.nonzero(rc.cold_start)[0]) == [0, 63, 64]
    assert rc.status_counts["success"] == 150 - len(failing)


@pytest.mark.slow
def test_c_equals_python_on_the_jerk_limited_xy_table(tmp_path_factory):
    """State bounds (velocity, acceleration) active on most steps; the model has an output h(x)."""
    from dataclasses import replace

    from mpfc.files import problem_file as config

    pf = config.load(EXAMPLES / "xy_table.toml")
    problem = pf.path_following if FULL else replace(pf.path_following, horizon=5)
    py, cc = _pair(problem, replace(pf.solver, backend="rti"), tmp_path_factory, "xy", projection=pf.projection)
    kw = dict(duration=pf.duration, stop_at_end=pf.stop_at_end,
              options=mpfc.SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance))
    rp, rc = _loops(py, cc, pf.x0, **kw)
    assert rc.steps == rp.steps > 50
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    at_bound = np.any(np.abs(np.abs(rc.x) - problem.model.x_ub) < 1e-6, axis=1)
    assert at_bound.sum() > 20  # the velocity or acceleration bound holds the table back
    assert rc.status_counts["success"] == rc.steps


@pytest.mark.skipif(not FULL, reason="the full tier: MPFC_DEPLOY_TESTS=full")
def test_c_equals_python_with_the_converged_riccati_sqp(tmp_path_factory):
    py, cc = _pair(robot_problem(horizon=20), mpfc.SolverOptions(backend="riccati"), tmp_path_factory, "robot_sqp")
    rp, rc = _loops(py, cc, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    assert list(rc.iterations) == list(rp.iterations)


@pytest.mark.slow
def test_the_c_sqp_stops_at_round_off_as_python_does(tmp_path_factory):
    """RiccatiBackend._at_round_off in C: with tol_du = 1e-9 the stationarity error of some
    steps stays above it at a point the QP's step no longer moves (measured: 6 of 40 robot
    steps at N = 8 end acceptable in Python); C must stop there too, with the same status,
    iterations and inputs (without the C test it ran on to success or max_iter)."""
    options = mpfc.SolverOptions(backend="riccati", tol_du=1e-9)
    py, cc = _pair(robot_problem(horizon=8), options, tmp_path_factory, "robot_round_off")
    messages = []
    feedback = cc.feedback

    def c_feedback(x, t=None):
        step = feedback(x, t)
        messages.append(step.message)
        return step

    cc.feedback = c_feedback
    try:
        rp, rc = _loops(py, cc, ROBOT_X0, duration=4.0, stop_at_end=False)
    finally:
        cc.__dict__.pop("feedback", None)
    assert rp.status_counts["acceptable"] >= 3  # measured 6
    assert rc.status == rp.status and list(rc.iterations) == list(rp.iterations)
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)
    # the same interior-point iterations per step: C starts each QP as Python does (the small
    # push near the solution, RiccatiBackend._next_warm; without it in C: 18 against 14 on step 1)
    ipm = np.asarray(py.backend.ipm_iterations_used)
    ends = np.cumsum(rp.iterations)
    py_ipm = [int(ipm[a:b].sum()) for a, b in zip(ends - rp.iterations, ends, strict=True)]
    assert [int(m.split(", ")[1].split()[0]) for m in messages] == py_ipm
    # the first linearization of every warm step after the first is the shifted one, in both
    shifted = [k for k, m in enumerate(messages) if m.endswith("the shifted linearization")]
    assert shifted == list(range(1, rc.steps)) and py.backend.shifted_starts == len(shifted)


@pytest.mark.slow
def test_mpfc_export_writes_a_package_from_a_problem_file(tmp_path, capsys):
    from mpfc.cli import main

    assert main(["export", str(EXAMPLES / "robot.toml"), "--out", str(tmp_path), "--backend", "riccati"]) == 0
    assert "riccati, N = 20, 144 decision variables" in capsys.readouterr().out
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["backend"] == "riccati" and manifest["source"] == str((EXAMPLES / "robot.toml").resolve())
    assert manifest["example_steps"] == 150
    config = (tmp_path / "mpfc_config.h").read_text()
    assert "#define MPFC_BACKEND MPFC_BACKEND_RICCATI" in config and "#define MPFC_N 20" in config
    assert "feedback" not in manifest["functions"]  # riccati needs no real-time feedback function
    stamps = {f: f.stat().st_mtime_ns for f in tmp_path.rglob("*") if f.is_file()}
    assert main(["export", str(EXAMPLES / "robot.toml"), "--out", str(tmp_path), "--backend", "riccati"]) == 0
    assert {f: f.stat().st_mtime_ns for f in tmp_path.rglob("*") if f.is_file()} == stamps  # make has nothing to redo
    # the package belongs to its problem: another horizon is refused before any build
    with pytest.raises(mpfc.ConfigurationError, match="not the problem this package was exported from"):
        deploy.load(tmp_path, robot_problem(horizon=10), options=mpfc.SolverOptions(backend="riccati"))


def test_controller_export_refuses_what_it_cannot_generate(tmp_path):
    c = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="ipopt"))  # ipopt (not exportable)
    with pytest.raises(mpfc.ConfigurationError, match="backend: 'ipopt' cannot be exported"):
        deploy.export(c, tmp_path)
    pkg = deploy.export(mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="rti")), tmp_path)
    assert pkg.backend == "rti" and (tmp_path / "generated" / "mpfc_rti_feedback.c").exists()
