"""Studies: the study file, its cases, the executors (serial, process pool, a real Dask cluster),
crashes and hangs, resume, and the files a sweep writes.

The closed loops are the robot of examples/robot.toml cut down (horizon 10, 6 steps, rti
interpreted) so that a run takes ~0.2 s here (4 steps); what is checked is the study machinery, not the
controller (the examples' own tests do that).
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.studies import run as study_run
from mpfc.studies import study

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ROBOT = EXAMPLES / "robot.toml"
SMALL = {"controller.horizon": 10, "simulation.duration": 0.4, "simulation.settle_time": 0.0, "solver.backend": "rti"}


def _study_text(vary: str, extra: str = "", fixed: str = "") -> str:
    fixed_lines = "\n".join(f'"{k}" = {json.dumps(v)}' for k, v in SMALL.items())
    return f'problem = "{ROBOT.as_posix()}"\n{extra}\n[fixed]\n{fixed_lines}\n{fixed}\n[vary]\n{vary}\n'


def _comparable(rows):
    """The rows without what measures time or place: what must be bitwise equal between executors."""
    return [json.dumps({k: v for k, v in r.items() if k not in study.TIMING_COLUMNS}) for r in rows]


# -- dotted keys into a problem file ----------------------------------------------------------------
def test_overrides_replace_nested_values_and_leave_the_data_alone():
    data = config.read(ROBOT)
    new = config.with_overrides(data, {"simulation.x0[1]": 0.5, "model.params.speed_max": 3.0,
                                       "path_following.Q[3]": 1.0, "plant.noise": [0.1, 0.1, 0.0]})
    assert new["simulation"]["x0"] == [-3.0, 0.5, 0.0] and data["simulation"]["x0"] == [-3.0, 0.3, 0.0]
    assert new["model"]["params"]["speed_max"] == 3.0 and new["path_following"]["Q"][3] == 1.0
    pf = config.from_dict(new, base_dir=EXAMPLES)
    np.testing.assert_array_equal(pf.plant.noise, [0.1, 0.1, 0.0])
    assert pf.model.u_ub[0] == 3.0


@pytest.mark.parametrize("key, message", [
    ("simulation.x0[3]", r"simulation.x0\[3\]: index 3 is past the end of x0 \(3 entries\)"),
    ("model.params.speed_max[0]", r"model.params.speed_max\[0\]: speed_max is a number, not an array"),
    ("simulation..x0", r"simulation..x0: '' is not a key"),
    ("nothing[0]", r"nothing\[0\]: nothing is not in the problem file"),
])
def test_overrides_name_a_bad_key(key, message):
    with pytest.raises(mpfc.ConfigurationError, match=message):
        config.with_overrides(config.read(ROBOT), {key: 1.0})


def test_plant_table_mismatch_noise_and_disturbance():
    pf = config.from_dict(config.with_overrides(config.read(EXAMPLES / "car_parking.toml"), {
        "plant.params.wheelbase": 2.0, "plant.disturbance": ["0.1*sin(t)", 0, 0, 0]}), base_dir=EXAMPLES)
    x, u = [0.0, 0.0, 0.0, 0.3], [1.0, 0.0]
    # psi' = speed tan(delta) / wheelbase: the plant's 2.0 m against the controller's 2.5 m
    assert float(pf.plant.model.f(x, u)[2]) == pytest.approx(np.tan(0.3) / 2.0)
    assert float(pf.model.f(x, u)[2]) == pytest.approx(np.tan(0.3) / 2.5)
    assert float(pf.plant.disturbance(np.pi / 2, x)[0]) == pytest.approx(0.1)
    data = config.read(ROBOT)
    for over, message in (({"plant.noise": [0.1, -1.0, 0]}, "plant.noise: expected finite non-negative"),
                          ({"plant.params.speed_mx": 2.0}, "model.params.speed_mx: unknown parameter of unicycle"),
                          ({"plant.disturbance": ["0"]}, "plant.disturbance: expected 3 expressions"),
                          ({"plant.nosie": [0.1]}, "plant.nosie: unknown key")):
        with pytest.raises(mpfc.ConfigurationError, match=message):
            config.with_run_tables(ROBOT_FILE(), config.with_overrides(data, over))


_ROBOT_FILE: list = []


def ROBOT_FILE():  # noqa: N802 - the robot's problem file, built once
    if not _ROBOT_FILE:
        _ROBOT_FILE.append(config.load(ROBOT))
    return _ROBOT_FILE[0]


def test_measurement_noise_needs_a_generator(unicycle_model, line_path):
    prob = mpfc.PathFollowingProblem(model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
                                     Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1)
    with pytest.raises(mpfc.ConfigurationError, match="measurement_noise"):
        mpfc.simulate(mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")), [0, 0.1, 0], duration=0.2, options=mpfc.SimulationOptions(measurement_noise=[0.1, 0.1, 0.0]))


# -- the study file and its cases -----------------------------------------------------------------------
def test_cases_cross_the_grid_with_the_draws(tmp_path):
    s = study.loads(_study_text('"plant.noise" = [[0, 0, 0], [0.01, 0.01, 0.0]]\n'
                                '"simulation.x0[1]" = { distribution = "uniform", low = 0.1, high = 0.5 }\n'
                                '"simulation.x0[2]" = { distribution = "normal", mean = 0.0, std = 0.1 }',
                                "samples = 8\nseed = 5\nsampling = \"lhs\""))
    cases = s.cases()
    assert [c["id"] for c in cases] == list(range(16)) and [c["spawn_key"] for c in cases] == [[i] for i in range(16)]
    assert all(c["overrides"]["plant.noise"] == [0, 0, 0] for c in cases[:8])
    assert all(c["overrides"]["solver.backend"] == "rti" for c in cases)
    x1 = np.array([c["overrides"]["simulation.x0[1]"] for c in cases[:8]])
    # Latin hypercube: one draw in each eighth of [0.1, 0.5]
    assert sorted(np.floor((x1 - 0.1) / 0.05).astype(int).tolist()) == list(range(8))
    assert x1.tolist() == [c["overrides"]["simulation.x0[1]"] for c in cases[8:]]  # the same draws for each grid point
    assert s.cases() == cases  # the seed fixes them
    other = study.loads(_study_text('"simulation.x0[1]" = { distribution = "uniform", low = 0.1, high = 0.5 }',
                                    "samples = 8\nseed = 6\nsampling = \"sobol\""))
    assert [c["overrides"]["simulation.x0[1]"] for c in other.cases()] != x1.tolist()


@pytest.mark.parametrize("vary, extra, message", [
    ('"plant.nosie" = [[0, 0, 0]]', "", r'vary."plant.nosie": plant.nosie: unknown key'),
    ('"simulation.x0[7]" = [0.1]', "", r'vary."simulation.x0\[7\]": simulation.x0\[7\]: index 7 is past the end'),
    ('"path_following.Q" = [[1, 2]]', "", r'vary."path_following.Q": path_following.Q: expected 4 entries'),
    ('"simulation.x0[1]" = { distribution = "cauchy", low = 0, high = 1 }', "samples = 2",
     r'vary."simulation.x0\[1\]".distribution: expected one of'),
    ('"simulation.x0[1]" = { distribution = "uniform", low = 1, high = 0 }', "samples = 2",
     r'vary."simulation.x0\[1\]".high: expected a number above low'),
    ('"simulation.x0[1]" = { distribution = "normal", mean = 0, sigma = 1 }', "samples = 2",
     r'vary."simulation.x0\[1\]".sigma: unknown key'),
    ('"simulation.x0[1]" = { distribution = "normal", mean = 0, std = 1 }', "", r"samples: missing key"),
    ('"simulation.x0[1]" = 0.3', "", r'vary."simulation.x0\[1\]": expected a list of values'),
    ('"simulation.x0[1]" = [0.3]', "sampels = 3", r"sampels: unknown key"),
    ('"simulation.x0[1]" = [0.3]', 'sampling = "grid"', r"sampling: expected one of 'random', 'lhs', 'sobol'"),
])
def test_malformed_study_files_name_the_key(vary, extra, message):
    with pytest.raises(mpfc.ConfigurationError, match=message):
        study.loads(_study_text(vary, extra))


def test_cli_rejects_a_malformed_study_with_status_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(_study_text('"plant.nosie" = [[0, 0, 0]]'))
    assert main(["sweep", str(f), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert 'vary."plant.nosie"' in capsys.readouterr().err
    f.write_text(_study_text('"simulation.x0[1]" = [0.3]').replace(ROBOT.as_posix(), "missing.toml"))
    assert main(["sweep", str(f), "--check"]) == 2
    assert "problem: cannot read" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["robot_noise", "car_parking_uncertain"])
def test_example_studies_load(name, capsys):
    assert main(["sweep", str(EXAMPLES / "studies" / f"{name}.toml"), "--check"]) == 0
    assert f"{name}: " in capsys.readouterr().out


# -- executors: the same rows everywhere ---------------------------------------------------------------
NOISY = [{"simulation.x0[1]": 0.1 + 0.05 * i, "plant.noise": [0.01, 0.01, 0.02] if i % 2 else [0.0, 0.0, 0.0]}
         for i in range(6)]


@pytest.fixture(scope="module")
def serial_rows():
    runs = study.run_cases(ROBOT, [{**SMALL, **c} for c in NOISY], executor="serial", seed=11)
    return runs.rows


def test_serial_rows_have_metrics_and_the_envelope(serial_rows):
    assert [r["id"] for r in serial_rows] == list(range(6))
    for r, c in zip(serial_rows, NOISY, strict=True):
        assert r["status"] == "ok" and r["steps"] == 4 and r["n_success"] == 4 and r["success"]
        assert r["simulation.x0[1]"] == c["simulation.x0[1]"] and r["seed"] == 11
        # with no settle time the largest path error is the initial offset x0[1] from the path's start (-3, 0)
        assert r["path_error_max"] == pytest.approx(c["simulation.x0[1]"], rel=1e-6)
        env = np.abs(np.r_[r["envelope_lo"], r["envelope_hi"]])
        assert np.nanmax(env) == pytest.approx(r["path_error_max"])  # the envelope holds every step's path error
        assert r["mpfc"] == mpfc.__version__ and r["casadi"]
    # the noise made the noisy runs differ from the noise-free ones' pattern, deterministically
    assert len({r["path_error_mean"] for r in serial_rows}) == 6


@pytest.mark.slow
def test_process_pool_rows_equal_serial_bitwise(serial_rows):
    runs = study.run_cases(ROBOT, [{**SMALL, **c} for c in NOISY], executor="process", workers=2, seed=11)
    assert _comparable(runs.rows) == _comparable(serial_rows)
    assert len({r["worker"] for r in runs.rows}) == 2
    # each worker built the controller once: later runs find it in its cache
    builds = sorted(r["build_s"] for r in runs.rows)
    assert builds[2] < 0.5 * builds[-1]
    assert len(runs.meta["startup_s"]) == 2


def test_another_seed_gives_other_noise(serial_rows):
    runs = study.run_cases(ROBOT, [{**SMALL, **NOISY[1]}], executor="serial", seed=12)
    assert runs.rows[0]["path_error_mean"] != serial_rows[1]["path_error_mean"]


#: Seconds a run may take in the fault tests: the hung case sleeps an hour, the others must finish in it.
HANG_DEADLINE = 15.0


@pytest.mark.slow
def test_crashed_and_hung_runs_are_marked_and_the_study_goes_on():
    cases = [dict(SMALL) for _ in range(6)]
    cases[1]["test.fault"] = "abort"
    cases[4]["test.fault"] = "hang"
    t0 = time.perf_counter()
    # a small run (4 steps) took more than 4 s, the old deadline, on a heavily loaded machine
    runs = study.run_cases(ROBOT, cases, executor="process", workers=2, deadline=HANG_DEADLINE,
                           runner="study_faults:run_case")
    statuses = [r["status"] for r in runs.rows]
    assert statuses == ["ok", "crashed worker", "ok", "ok", "timeout", "ok"], [r["message"] for r in runs.rows]
    assert "SIGABRT" in runs.rows[1]["message"] and f"deadline of {HANG_DEADLINE:g} s" in runs.rows[4]["message"]
    assert time.perf_counter() - t0 < 120  # the hung run (an hour's sleep) was cut off


@pytest.mark.slow
def test_serial_deadline_is_a_timeout_too():
    cases = [dict(SMALL), {**SMALL, "test.fault": "hang"}]
    runs = study.run_cases(ROBOT, cases, executor="serial", deadline=HANG_DEADLINE, runner="study_faults:run_case")
    assert [r["status"] for r in runs.rows] == ["ok", "timeout"]


def test_bad_executor_arguments():
    with pytest.raises(mpfc.ConfigurationError, match="executor: expected 'serial', 'process' or 'dask'"):
        study.run_cases(ROBOT, [SMALL], executor="threads")
    with pytest.raises(mpfc.ConfigurationError, match="workers: expected an integer >= 1"):
        study.run_cases(ROBOT, [SMALL], workers=0)
    with pytest.raises(mpfc.ConfigurationError, match="scheduler: only with executor 'dask'"):
        study.run_cases(ROBOT, [SMALL], executor="process", scheduler="tcp://127.0.0.1:1")


# -- a sweep into a directory: files, resume, --only -----------------------------------------------------
@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    f = d / "s.toml"
    f.write_text(_study_text('"simulation.x0[1]" = { distribution = "uniform", low = 0.0, high = 0.6 }',
                             'name = "tiny"\nsamples = 5\nseed = 3'))
    out = d / "out"
    assert main(["sweep", str(f), "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    return f, out


@pytest.mark.slow
def test_sweep_writes_parquet_summary_and_figures(swept):
    import pyarrow.parquet as pq

    f, out = swept
    table = pq.read_table(out / "runs.parquet")
    assert table.num_rows == 5 and table.column("id").to_pylist() == list(range(5))
    assert {"simulation.x0[1]", "path_error_max", "time_to_end", "n_success", "n_fallback", "build_s", "loop_s",
            "wall_s", "seed", "spawn_key", "mpfc", "casadi", "envelope_lo"} <= set(table.column_names)
    assert json.loads(table.schema.metadata[b"mpfc.studies.study"])["executor"] == "serial"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 5 and summary["by_status"]["ok"] == 5 and summary["success_rate"] == 1.0
    errs = sorted(table.column("path_error_max").to_pylist())
    assert summary["path_error_max"]["max"] == errs[-1] and summary["worst"][0]["path_error_max"] == errs[-1]
    for png in ("summary.png", "parameters.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    info = json.loads((out / "study.json").read_text())
    assert info["cases"] == 5 and info["fingerprint"]


def test_parquet_has_one_column_per_solver_status_and_every_run_summary_metric(swept):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from mpfc.sim.summary import RunSummary

    table = pq.read_table(swept[1] / "runs.parquet")
    names = table.column_names
    assert len(names) == len(set(names))  # no column twice (loop_s is a metric and was a timing column)
    for status in mpfc.SolverStatus:
        assert table.schema.field(f"n_{status.value}").type == pa.int64()
    assert {f"n_{s.value}" for s in mpfc.SolverStatus} | {"n_fallback"} == {n for n in names if n.startswith("n_")}
    assert set(RunSummary.metric_names()) <= set(names)
    assert {"stalled", "stalled_at", "approach_steps", "safe_stop_steps", "violations", "violation_max"} <= set(names)
    rows = table.to_pylist()
    # 5 runs of 4 steps of the robot from x0[1] in [0, 0.6]: every step solved, nothing stalled or violated
    assert all(r["n_success"] == r["steps"] == 4 and r["n_solver_internal"] == 0 for r in rows)
    assert all(not r["stalled"] and r["violations"] == 0 and r["approach_steps"] == 0 for r in rows)


@pytest.mark.slow
def test_resume_reruns_only_the_missing_ids(swept, tmp_path, capsys):
    import shutil

    f, out = swept
    out2 = tmp_path / "out"
    shutil.copytree(out, out2)
    journal = out2 / "runs.jsonl"
    lines = journal.read_text().splitlines()
    kept = [ln for ln in lines if json.loads(ln)["id"] not in (1, 3)]
    journal.write_text("\n".join(kept) + "\n")
    assert main(["sweep", str(f), "--out", str(out2), "--executor", "serial", "--quiet"]) == 2  # not without --resume
    capsys.readouterr()
    assert main(["sweep", str(f), "--out", str(out2), "--executor", "serial", "--resume", "--quiet"]) == 0
    # the throughput counts the 2 runs made now, not the 3 kept from before (which took no time now)
    rate = float(re.search(r"throughput +([0-9.]+) runs/min", capsys.readouterr().out).group(1))
    timing = json.loads((out2 / "summary.json").read_text())["timing"]
    assert timing["runs"] == 2 and rate == pytest.approx(60 * 2 / timing["wall_s"], abs=0.06)
    new = [json.loads(ln)["id"] for ln in journal.read_text().splitlines()[len(kept):]]
    assert sorted(new) == [1, 3]
    import pyarrow.parquet as pq

    a, b = pq.read_table(out / "runs.parquet").to_pylist(), pq.read_table(out2 / "runs.parquet").to_pylist()
    assert _comparable(a) == _comparable(b)
    # a study whose cases changed is not resumed into the old directory
    f2 = tmp_path / "changed.toml"
    f2.write_text(f.read_text().replace("seed = 3", "seed = 4"))
    assert main(["sweep", str(f2), "--out", str(out2), "--resume", "--quiet"]) == 2


@pytest.mark.slow
def test_only_reruns_one_case_with_its_trajectory(swept, tmp_path):
    import pyarrow.parquet as pq

    f, out = swept
    assert main(["sweep", str(f), "--out", str(tmp_path), "--only", "2"]) == 0
    res = mpfc.SimulationResult.load(tmp_path / "only" / "run-000002.npz")
    row = pq.read_table(out / "runs.parquet").to_pylist()[2]
    assert res.steps == row["steps"] and res.path_error_max == row["path_error_max"]
    assert (tmp_path / "only" / "run-000002.csv").exists()
    assert main(["sweep", str(f), "--out", str(tmp_path), "--only", "9"]) == 2


# -- a real Dask cluster on 127.0.0.1 ----------------------------------------------------------------
@pytest.mark.slow
def test_dask_cluster_rows_equal_serial_bitwise(dask_cluster, monkeypatch):
    cases = [{**SMALL, "simulation.x0[1]": 0.05 * i, "plant.noise": [0.005, 0.005, 0.01] if i % 3 else [0, 0, 0]}
             for i in range(20)]
    serial = study.run_cases(ROBOT, cases, executor="serial", seed=21)
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", dask_cluster)  # the address from the environment
    on_dask = study.run_cases(ROBOT, cases, executor="dask", seed=21)
    assert len(on_dask) == 20 and all(r["status"] == "ok" for r in on_dask.rows)
    assert _comparable(on_dask.rows) == _comparable(serial.rows)
    assert len({r["worker"] for r in on_dask.rows}) == 2  # both workers ran cases
    assert on_dask.meta["executor"] == "dask" and on_dask.meta["workers"] == 2


@pytest.mark.slow
def test_a_cluster_of_your_own_is_quiet_with_the_guides_environment(dask_cluster):
    """`dask scheduler` and `dask worker` started with quiet_env() (the studies guide's recipe) run with
    Dask's bookkeeping turned down, as the LocalCluster the executor starts does."""
    import distributed

    def worker_side(dask_worker):
        return {k: pc.callback_time for k, pc in dask_worker.periodic_callbacks.items()}

    def scheduler_side(dask_scheduler):
        return ("stealing" in dask_scheduler.extensions, dask_scheduler.periodic_callbacks["tick"].callback_time,
                any(k.startswith("amm") for k in dask_scheduler.periodic_callbacks))

    with distributed.Client(dask_cluster, timeout=30) as client:
        got = client.run(worker_side)
        sched = client.run_on_scheduler(scheduler_side)
    assert len(got) == 2
    for pcs in got.values():
        assert not {"profile", "profile-cycle"} & set(pcs)
        assert (pcs["tick"], pcs["monitor"], pcs["memory_monitor"]) == (500, 5000, 1000)
    assert sched == (False, 500, False)


@pytest.mark.slow
def test_dask_workers_survive_crashed_and_hung_runs(dask_cluster):
    cases = [dict(SMALL), {**SMALL, "test.fault": "abort"}, {**SMALL, "test.fault": "hang"}, dict(SMALL)]
    runs = study.run_cases(ROBOT, cases, executor="dask", scheduler=dask_cluster, deadline=HANG_DEADLINE,
                           runner="study_faults:run_case")
    assert [r["status"] for r in runs.rows] == ["ok", "crashed worker", "timeout", "ok"], [r["message"] for r in runs.rows]
    assert "SIGABRT" in runs.rows[1]["message"]


def _descendants() -> set[int]:
    """This process's descendants, but multiprocessing's resource tracker (one per interpreter, kept for its life)."""
    import psutil

    out = set()
    for p in psutil.Process().children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(p.cmdline()):
                out.add(p.pid)
        except psutil.Error:  # exited meanwhile
            continue
    return out


@pytest.mark.slow
def test_dask_without_a_scheduler_starts_and_stops_a_local_cluster(serial_rows, monkeypatch):
    """No --scheduler and no DASK_SCHEDULER_ADDRESS: a real LocalCluster (2 workers, each with a child
    process running the cases) is started, gives the serial rows bitwise, and is gone afterwards."""
    pytest.importorskip("distributed")
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    before = _descendants()
    runs = study.run_cases(ROBOT, [{**SMALL, **c} for c in NOISY], executor="dask", workers=2, seed=11)
    assert runs.meta["executor"] == "dask" and runs.meta["workers"] == 2
    assert _comparable(runs.rows) == _comparable(serial_rows)
    pids = {int(r["worker"].rsplit(":", 1)[1]) for r in runs.rows}
    assert len(pids) == 2 and not pids & ({os.getpid()} | before)  # the runs ran in two new processes
    assert len(runs.meta["startup_s"]) == 2  # one child per Dask worker, started before the clock
    deadline = time.time() + 30
    while _descendants() - before and time.time() < deadline:  # the cluster's processes exit on close
        time.sleep(0.2)
    assert not _descendants() - before


@pytest.mark.parametrize("processes", [False, True], ids=["threads", "processes"])
@pytest.mark.slow
def test_the_local_cluster_is_quiet_and_its_workers_are_threads_by_default(processes, monkeypatch):
    """The LocalCluster the dask executor starts. By default its workers are threads of the study's process:
    a run executes in a slot's child process either way, so worker processes would only add Dask's messages
    over TCP and four processes' bookkeeping. Either way Dask's periodic bookkeeping is turned down
    (QUIET_DASK: no stack sampler every 10 ms, a 500 ms tick, 5 s system and 1 s memory monitors, no work
    stealing, no active memory manager), and the client fetches results straight from the workers, not
    relayed by the scheduler."""
    pytest.importorskip("distributed")
    from mpfc.studies import executors as _executors

    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    ex = _executors.DaskExecutor(2, processes=None if not processes else True)  # None: the default

    def worker_side(dask_worker):
        return os.getpid(), {k: pc.callback_time for k, pc in dask_worker.periodic_callbacks.items()}

    def scheduler_side(dask_scheduler):
        return (os.getpid(), dask_scheduler.periodic_callbacks["tick"].callback_time, "stealing" in dask_scheduler.extensions,
                any(k.startswith("amm") for k in dask_scheduler.periodic_callbacks))  # the memory manager each 2 s

    try:
        got = ex.client.run(worker_side)
        sched = ex.client.run_on_scheduler(scheduler_side)
        direct = ex.client.direct_to_workers
    finally:
        ex.close()
    assert ex.workers == 2 and len(got) == 2
    pids = {pid for pid, _ in got.values()}
    assert pids == {os.getpid()} if not processes else (len(pids) == 2 and os.getpid() not in pids)
    for _, pcs in got.values():
        assert not {"profile", "profile-cycle"} & set(pcs)  # Dask's default samples each task thread's stack
        assert (pcs["tick"], pcs["monitor"]) == (500, 5000)  # defaults 20 and 500 ms
        # worker processes: a memory monitor each 1 s (default 100 ms); threads: no memory limit, so no monitor
        assert pcs.get("memory_monitor") == (1000 if processes else None)
    assert sched == (os.getpid(), 500, False, False) and direct is True


@pytest.mark.slow
def test_a_failed_dask_task_marks_its_run_and_the_study_goes_on(monkeypatch):
    """A task that fails in Dask itself (not in its run: a lost worker, here a slot that cannot be had) marks
    its run "crashed worker" with Dask's error, and the other runs finish. The LocalCluster's workers are threads
    of this process, so the test can make one task fail by patching."""
    pytest.importorskip("distributed")
    from mpfc.studies import executors as _executors

    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    real = _executors._take_slot
    calls = []

    def take(runner):  # the first task to ask for a slot fails
        calls.append(runner)
        if len(calls) == 1:
            raise RuntimeError("no slot to be had")
        return real(runner)

    monkeypatch.setattr(_executors, "_take_slot", take)
    runs = study.run_cases(ROBOT, [dict(SMALL)] * 3, executor="dask", workers=2)
    status = sorted(r["status"] for r in runs.rows)
    assert status == ["crashed worker", "ok", "ok"]
    [bad] = [r for r in runs.rows if r["status"] == "crashed worker"]
    assert "the Dask task failed: RuntimeError: no slot to be had" in bad["message"]


@pytest.mark.slow
def test_thread_workers_hand_their_records_over_in_memory_and_release_their_tasks(monkeypatch):
    """The LocalCluster's thread workers put each record in the study's queue: no result is fetched from a worker
    over Dask's comms (get_data, a round trip on the event loop per run, which with the per-future release cost the
    study process 4.3-4.9 ms of CPU per robot run against 2.7 ms now), the rows are whole, and every
    task is released on the scheduler once the study has its rows."""
    distributed = pytest.importorskip("distributed")
    from mpfc.studies import executors as _executors

    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    fetched = []
    real = distributed.Worker.get_data

    async def get_data(self, comm, keys, who=None, serializers=None):  # Dask passes what the signature names
        fetched.extend(k for k in keys if str(k).startswith("mpfc-run-"))  # not the start's warm-up task
        return await real(self, comm, keys, who=who, serializers=serializers)

    monkeypatch.setattr(distributed.Worker, "get_data", get_data)
    data, base = study_run._problem_spec(ROBOT, None)
    cases = study_run._cases([dict(SMALL)] * 4, 0)
    ex = _executors.DaskExecutor(2)
    try:
        assert ex.local
        recs = list(ex.map({"problem": data, "base_dir": base, "controller": "path_following"}, cases))
        deadline = time.time() + 10
        while (left := ex.client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))) and time.time() < deadline:
            time.sleep(0.1)
    finally:
        ex.close()
    assert sorted(r["id"] for r in recs) == [0, 1, 2, 3] and {r["status"] for r in recs} == {"ok"}
    assert all(r["wall_s"] >= r["run_s"] > 0 for r in recs)
    assert fetched == []  # as_completed(with_results=True) fetched each of the 4 runs' results from its worker
    assert left == 0  # the runs' tasks (and the scattered problem) are released
    assert not _executors._LOCAL_ROWS  # the map's queue is gone with it


@pytest.mark.slow
def test_a_dask_task_hands_back_its_record_pickled_once():
    """A task returns its run's record as one bytes object: a dict would be measured (sizeof) and serialised
    item by item by Dask, each list of the envelope element by element, on the worker and again where it goes."""
    import pickle

    from mpfc.studies import executors as _executors

    data, base = study_run._problem_spec(ROBOT, None)
    [case] = study_run._cases([dict(SMALL)], 0)
    case["trajectory"] = False
    try:
        out = _executors._dask_task(case, {"problem": data, "base_dir": base, "controller": "path_following"}, None,
                                    _executors.DEFAULT_RUNNER)
    finally:
        _executors._close_slots()
    assert isinstance(out, bytes)
    rec = pickle.loads(out)
    assert rec["id"] == 0 and rec["status"] == "ok" and rec["wall_s"] >= rec["run_s"] > 0
    assert rec["startup_s"] > 0  # the slot was started for this run, and says so once


def test_the_wall_time_ends_at_the_last_row_and_the_stop_is_timed_apart(monkeypatch):
    """Throughput counts the runs, not the executor's stop (a LocalCluster of worker processes took 0.2-0.4 s
    to close, the pool 0.02 s): ``wall_s`` ends at the last row and the stop is ``stop_s``."""
    from mpfc.studies import executors as _executors

    # a clock that the executor's stop moves on by an hour: the stop is an hour whatever the
    # machine's load, and the wall time cannot contain it unless it runs until after the stop
    real, jump = time.perf_counter, [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: real() + jump[0])

    def slow_close(self):
        jump[0] += 3600.0

    monkeypatch.setattr(_executors.SerialExecutor, "close", slow_close)
    runs = study.run_cases(ROBOT, [dict(SMALL)], executor="serial")
    assert runs.meta["stop_s"] >= 3600.0
    assert runs.meta["wall_s"] < 3600.0
    assert runs.meta["wall_s"] >= runs.rows[0]["wall_s"]  # the run's own wall time lies within it


@pytest.mark.slow
def test_progress_bar_shows_eta_and_runs_per_minute(capsys):
    study.run_cases(ROBOT, [dict(SMALL)] * 3, executor="serial", progress=True)
    err = capsys.readouterr().err
    assert "3/3" in err
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d", err), err  # elapsed < remaining (the ETA)
    assert re.search(r"\d+\.\d runs/min", err), err
