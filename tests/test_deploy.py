"""The exported C controller: refusals, a strict C99 build, sanitizers, and software in the loop."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

import mpfc
from mpfc import deploy
from mpfc.robot import ROBOT_X0, robot_problem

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
    c = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="rti", qp_solver="hpipm"))
    with pytest.raises(mpfc.ConfigurationError, match="active-set QP .*HPIPM"):
        deploy.export(c, tmp_path)
    from mpfc.robot import robot_tracking_problem

    t = mpfc.Controller(robot_tracking_problem(horizon=4), options=mpfc.SolverOptions(backend="rti"))
    with pytest.raises(mpfc.ConfigurationError, match="PathFollowingProblem, got TrackingProblem"):
        deploy.export(t, tmp_path)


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
