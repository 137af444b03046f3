"""Small canonical fixtures shared by the test modules."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import casadi as ca
import pytest

import mpfc
import mpfc.models
import mpfc.models.paper_robot


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The docs build (the ``built_site`` fixture of tests/test_docs.py, a minute of Sphinx) is in the full tier."""
    for item in items:
        if "built_site" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="show the N test modules that took the most CPU time (user + system, of the test "
                          "process and of the child processes it waited for: compilers, Sphinx, studies' workers)")
    parser.addoption("--cpu-json", default=None, metavar="PATH",
                     help="write the CPU seconds of every test and module, each worker's CPU seconds (its whole "
                          "process, collection included) and the run's wall time to PATH as JSON "
                          "(benchmarks/suite_time.py reads it)")


def _records_cpu(config: pytest.Config) -> bool:
    return config.getoption("cpu_durations") is not None or config.getoption("cpu_json") is not None


def _cpu_seconds() -> float:
    import resource

    me, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + children.ru_utime + children.ru_stime


_CPU_MARK = [0.0]


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    _CPU_MARK[0] = _cpu_seconds()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Any:
    """Each phase's report carries the CPU seconds since the last one (``--cpu-durations``; xdist
    sends a report's user properties from the worker to the controller)."""
    outcome = yield
    if _records_cpu(item.config):
        now = _cpu_seconds()
        outcome.get_result().user_properties.append(("cpu_seconds", now - _CPU_MARK[0]))
        _CPU_MARK[0] = now


_CPU_BY_MODULE: dict[str, float] = {}
_CPU_BY_TEST: dict[str, float] = {}
_OUTCOMES: dict[str, int] = {}
_WORKER_CPU: dict[str, float] = {}
_RUN_START = [0.0]
_LOAD = [0.0]


def pytest_sessionstart(session: pytest.Session) -> None:
    import time

    _RUN_START[0] = time.perf_counter()
    _LOAD[0] = os.getloadavg()[0]


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    for name, value in report.user_properties:
        if name == "cpu_seconds":
            module = report.nodeid.split("::")[0]
            _CPU_BY_MODULE[module] = _CPU_BY_MODULE.get(module, 0.0) + float(value)
            _CPU_BY_TEST[report.nodeid] = _CPU_BY_TEST.get(report.nodeid, 0.0) + float(value)
    if report.when == "call" or report.outcome != "passed":
        _OUTCOMES[report.outcome] = _OUTCOMES.get(report.outcome, 0) + 1


def pytest_testnodedown(node: Any, error: Any) -> None:
    """An xdist worker's CPU seconds of its whole process (``--cpu-json``)."""
    seconds = getattr(node, "workeroutput", {}).get("cpu_seconds")
    if seconds is not None:
        _WORKER_CPU[node.gateway.id] = float(seconds)


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """After the run's fixtures are torn down: a worker hands its process's CPU seconds to the
    controller; the controller (or a run without workers) writes ``--cpu-json``."""
    import json
    import time

    config = session.config
    if config.getoption("cpu_json") is None:
        return
    if hasattr(config, "workeroutput"):  # an xdist worker
        config.workeroutput["cpu_seconds"] = _cpu_seconds()
        return
    workers = dict(_WORKER_CPU) or {"main": _cpu_seconds()}
    record = {"wall_seconds": time.perf_counter() - _RUN_START[0], "exitstatus": int(exitstatus),
              "load_start": _LOAD[0], "load_end": os.getloadavg()[0],
              "outcomes": dict(_OUTCOMES), "worker_cpu_seconds": workers,
              "tests_cpu_seconds": sum(_CPU_BY_TEST.values()),
              "modules": dict(sorted(_CPU_BY_MODULE.items())), "tests": dict(sorted(_CPU_BY_TEST.items()))}
    Path(config.getoption("cpu_json")).write_text(json.dumps(record, indent=1) + "\n")


def pytest_terminal_summary(terminalreporter: Any, config: pytest.Config) -> None:
    count = config.getoption("cpu_durations")
    if count is None or not _CPU_BY_MODULE:
        return
    terminalreporter.write_sep("=", f"CPU seconds of the {count} costliest test modules")
    for module, seconds in sorted(_CPU_BY_MODULE.items(), key=lambda kv: -kv[1])[:count]:
        terminalreporter.write_line(f"{seconds:8.1f}  {module}")
    terminalreporter.write_line(f"{sum(_CPU_BY_MODULE.values()):8.1f}  in all, {len(_CPU_BY_MODULE)} modules")


#: The test modules that take longest (CPU seconds of a full run, most first; those of 3 s or more in
#: benchmarks/results/suite_time.json). With
#: ``--dist loadscope`` the workers take them before the others (longest first), so that no worker
#: is left alone with a long module at the end of the run; the rest follow in xdist's order.
LONGEST_MODULES = (
    "test_docs", "test_deploy_parity", "test_arm_loop", "test_corridor", "test_deploy", "test_stability",
    "test_backends", "test_builds", "test_parametric", "test_examples", "test_study", "test_racing",
    "test_wheel", "test_realtime", "test_stress_quick", "test_approach", "test_stagewise", "test_soft_riccati",
    "test_viability", "test_joint_approach", "test_tune", "test_deploy_ekf", "test_readme", "test_input_delay",
    "test_stress_verdict", "test_scenario", "test_estimation", "test_simulate", "test_cli", "test_riccati",
    "test_connect_approach", "test_layers", "test_output_space", "test_reliability", "test_animate",
)


@pytest.hookimpl(tryfirst=True)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadscope`` handing out :data:`LONGEST_MODULES` first (longest processing time first)."""
    if config.getvalue("dist") != "loadscope":
        return None
    from xdist.scheduler import LoadScopeScheduling

    rank = {f"tests/{name}.py": i for i, name in enumerate(LONGEST_MODULES)}

    class LongestFirst(LoadScopeScheduling):
        def _assign_work_unit(self, node):
            if not getattr(self, "_ordered", False):  # the work queue is complete at the first assignment
                ordered = sorted(self.workqueue.items(), key=lambda item: rank.get(item[0].split("::")[0], len(rank)))
                self.workqueue.clear()
                self.workqueue.update(ordered)
                self._ordered = True
            super()._assign_work_unit(node)

    return LongestFirst(config, log)


@pytest.fixture(scope="session", autouse=True)
def _run_code_cache(tmp_path_factory):
    """Compiled code goes to a cache of this test run's own, not to the user's ``~/.cache/mpfc``:
    a fresh cache, so that the run builds what a fresh checkout builds. Every xdist worker of the
    run shares it (the run's base temporary directory, the parent of each worker's), so that a
    library that several modules use is compiled once; the builds write their sources in
    directories of their own and rename their results into place, so workers building the same
    library at once do not disturb each other (tests/test_builds.py checks it). Child processes
    inherit it."""
    base = tmp_path_factory.getbasetemp()
    cache = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "mpfc_cache"
    cache.mkdir(exist_ok=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MPFC_CACHE_DIR", str(cache))
        yield


@pytest.fixture(scope="session")
def robot_command_out(tmp_path_factory) -> Path:
    """The directory ``mpfc robot --out DIR --quiet`` wrote, run once per test process (the tests
    that read it only read it: tests/test_cli.py, tests/test_scenario.py)."""
    from mpfc.cli import main

    out = tmp_path_factory.mktemp("robot_command")
    assert main(["robot", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture
def unicycle_model() -> mpfc.Model:
    """The paper's unicycle (3 states x1, x2, x3; inputs u1 in [0, 12.5], |u2| <= pi/4)."""
    return mpfc.models.unicycle()


@pytest.fixture
def line_path() -> mpfc.Path:
    """The straight line r(theta) = (theta, 0, 0) on [0, 5], in the unicycle's 3 states."""
    return mpfc.Path(lambda th: ca.vertcat(th, 0, 0), 0.0, 5.0, name="line")


@pytest.fixture(scope="session")
def line10():
    """``line10(horizon)``: the unicycle on the line r(theta) = (theta, 0, 0), theta in [0, 10], at
    0.51 - v m/s (lam = 1e-3, v in [0, 0.5]), Q = (1e4, 1e4, 1e4, 1), R = (0.1, 0.1, 0.1), dt = 0.1:
    a small problem that solves fast."""

    def make(horizon: int) -> mpfc.PathFollowingProblem:
        return mpfc.PathFollowingProblem(
            model=mpfc.models.unicycle(),
            path=mpfc.Path(lambda th: ca.vertcat(th, 0, 0), 0.0, 10.0, name="line10"),
            timing=mpfc.FirstOrderTiming(lam=1e-3, c=0.51, v_min=0.0, v_max=0.5),
            Q=[1e4, 1e4, 1e4, 1.0], R=[0.1, 0.1, 0.1], horizon=horizon, dt=0.1,
        )

    return make


@pytest.fixture
def robot_path() -> mpfc.Path:
    """The benchmark path of the paper's robot example on [-6, 0]."""
    return mpfc.models.paper_robot.robot_path()


@pytest.fixture
def user_cost_problem(unicycle_model, line_path) -> mpfc.PathFollowingProblem:
    """The unicycle on the line with a user stage cost (not least squares: no Gauss-Newton)."""
    return mpfc.PathFollowingProblem(
        model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
        Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1,
        stage_cost=lambda x, u, th, v: (x[1] ** 2 + u[0] ** 2 + (v - 0.1) ** 2),
    )


@pytest.fixture(scope="module")
def constrained_problem() -> mpfc.PathFollowingProblem:
    """A unicycle with general constraints c(x, u) <= 0 (yaw rate limited by speed) and a terminal region."""
    model = mpfc.Model(
        dynamics=lambda x, u: ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1]),
        states=("px", "py", "psi"),
        inputs=("speed", "yaw_rate"),
        input_bounds=((0.0, -1.0), (1.0, 1.0)),
        constraints=lambda x, u: ca.vertcat(u[1] - 0.1 - 0.3 * u[0], -u[1] - 0.1 - 0.3 * u[0]),
    )
    path = mpfc.Path(lambda s: ca.vertcat(s, 0.3 * ca.sin(s), ca.atan(0.3 * ca.cos(s))), 0.0, 4.0)
    return mpfc.PathFollowingProblem(
        model=model, path=path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.84, v_min=0.0, v_max=0.8),
        Q=[1e3, 1e3, 1e2, 1.0], R=[0.1, 0.1, 1.0], v_ref=0.8, horizon=10, dt=0.1,
        terminal_level=20.0, projection_indices=(0, 1),
    )


# -- a real Dask cluster on 127.0.0.1 (tests/test_study.py, tests/test_tune.py) --------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1, stopped pass or fail."""
    pytest.importorskip("distributed")
    import distributed

    tmp = tmp_path_factory.mktemp("dask")
    dask_cli = Path(sys.executable).with_name("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    # the workers import the test-only runner (study_faults) as a user's workers would import theirs; the
    # scheduler and workers get the quiet settings the studies guide gives for a cluster of your own
    from mpfc.studies.executors import quiet_env

    quiet = {**os.environ, **quiet_env()}
    env = {**quiet, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    procs = [subprocess.Popen([str(dask_cli), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp, env=quiet)]
    try:
        for i in range(2):
            procs.append(subprocess.Popen(
                [str(dask_cli), "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                 "--host", "127.0.0.1", "--local-directory", str(tmp / f"w{i}"), "--name", f"w{i}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp, env=env))
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        try:
            with distributed.Client(address, timeout=10) as client:
                client.shutdown()  # scheduler and workers stop themselves
        except Exception:  # noqa: BLE001 - the scheduler may never have come up
            pass
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
