"""The scenario runner: one mapping of a problem file onto the closed loop, its seeding rule, its run
directory, and the run summary record whose fields are the study table's columns."""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc import scenario
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.sim.summary import RunSummary, status_columns
from mpfc.stress.malformed import BASE

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _line(**overrides):
    """The small unicycle-on-a-line file, 1 s of closed loop, with ``overrides`` (dotted keys)."""
    data = config.with_overrides(tomllib.loads(BASE), {"simulation.duration": 1.0, "simulation.settle_time": 0.0, **overrides})
    return config.from_dict(data)


# -- mpfc robot is the shipped problem file ------------------------------------------------------------
@pytest.mark.slow
def test_robot_command_and_the_robot_example_write_the_same_summary(robot_command_out, tmp_path):
    a, b = robot_command_out, tmp_path / "run"  # a: mpfc robot --out a (tests/conftest.py)
    assert main(["run", str(EXAMPLES / "robot.toml"), "--out", str(b), "--quiet"]) == 0
    timing = set(RunSummary.timing_names())
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert set(sa) == set(sb) == set(scenario.KINDS)
    for kind in scenario.KINDS:
        assert {k: v for k, v in sa[kind].items() if k not in timing} == {k: v for k, v in sb[kind].items()
                                                                          if k not in timing}
        ra, rb = (mpfc.SimulationResult.load(d / f"{kind}.npz") for d in (a, b))
        assert np.array_equal(ra.x, rb.x) and np.array_equal(ra.u, rb.u)
    assert sa["path_following"]["steps"] == 150 and sa["path_following"]["path_error_max"] <= 6e-4  # measured 2.5e-4
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())


def test_the_shipped_robot_file_is_the_robot_example():
    shipped = tomllib.loads(scenario.robot_file().read_text())
    assert shipped == tomllib.loads((EXAMPLES / "robot.toml").read_text())


def test_the_shipped_robot_file_is_package_data():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["mpfc"]
    rel = scenario.robot_file().relative_to(ROOT / "src" / "mpfc").as_posix()
    assert any(fnmatch.fnmatch(rel, p) for p in patterns), (rel, patterns)


def test_robot_overrides_reach_the_controller():
    pf = scenario.robot_problem_file(horizon=7, backend="rti")
    assert pf.path_following.horizon == pf.tracking.horizon == 7 and pf.solver.backend == "rti"
    assert scenario.robot_problem_file().path_following.horizon == 20
    with pytest.raises(mpfc.ConfigurationError, match="controller.horizon"):
        scenario.robot_problem_file(horizon=0)


# -- the seeding rule ------------------------------------------------------------------------------------
def test_noise_rng_is_the_documented_stream():
    assert np.array_equal(scenario.noise_rng(5).standard_normal(4), np.random.default_rng(5).standard_normal(4))
    child = np.random.SeedSequence(5).spawn(3)[2]
    assert np.array_equal(scenario.noise_rng(5, (2,)).standard_normal(4), np.random.default_rng(child).standard_normal(4))
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(mpfc.ConfigurationError, match="seed: expected a non-negative integer"):
            scenario.noise_rng(bad)


def test_a_noisy_run_follows_its_seed():
    pf = _line(**{"plant.noise": [0.01, 0.01, 0.0], "plant.seed": 4})
    ctl = pf.controller()
    run = scenario.Scenario(pf, controller=ctl).run
    first, again, explicit = run(), run(), run(seed=4)
    assert np.array_equal(first.x, again.x) and np.array_equal(first.x, explicit.x)
    other, spawned = run(seed=5), run(seed=4, spawn_key=(1,))
    assert not np.array_equal(first.x, other.x) and not np.array_equal(first.x, spawned.x)
    quiet = scenario.Scenario(dataclasses.replace(pf, plant=dataclasses.replace(pf.plant, noise=None)),
                              controller=ctl).run()
    # the noise moves the loop, but only by about its size (std 0.01)
    assert 0 < np.abs(first.x - quiet.x).max() < 0.1


def test_the_plant_table_reaches_the_loop():
    pf = _line(**{"plant.input_delay": 2})
    r = scenario.Scenario(pf).run()
    # the first two steps apply the input nearest zero (u1 in [0, 2], u2 in [-pi/4, pi/4]): zero
    assert np.array_equal(r.u[:2], np.zeros((2, 2))) and np.abs(r.u[2]).max() > 0


# -- the run directory -------------------------------------------------------------------------------------
def test_run_problem_writes_the_run_directory(tmp_path):
    pf = _line()
    results = scenario.run_problem(pf, tmp_path)
    assert set(results) == set(scenario.KINDS)
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"path_following.csv", "tracking.csv", "path_following.npz", "tracking.npz", "summary.json",
                     pf.plot.file}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["path_following"] == json.loads(json.dumps(results["path_following"].summary()))


def test_the_old_run_path_warns_and_runs_the_scenario():
    with pytest.warns(DeprecationWarning, match="mpfc.scenario.run_problem"):
        fn = config.run
    assert fn is scenario.run_problem
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = config.nope


def test_bad_scenarios_name_the_argument(tmp_path):
    pf = _line()
    cases = [
        (lambda: scenario.Scenario("robot.toml"), "problem: expected an mpfc.files.problem_file.ProblemFile"),
        (lambda: scenario.Scenario(pf, "mpc"), "which: expected 'path_following' or 'tracking', got 'mpc'"),
        (lambda: scenario.Scenario(pf, controller=pf.path_following), "controller: expected an mpfc.Controller"),
        (lambda: scenario.Scenario(pf, plant=pf.model), "plant: expected an mpfc.Plant"),
        (lambda: scenario.Scenario(pf, "tracking", approach=mpfc.ApproachMode()), "approach: expected None"),
        (lambda: scenario.run_problem(pf.path_following, tmp_path), "problem: expected"),
        (lambda: scenario.write_run(pf, {}, tmp_path), "results: expected the runs"),
    ]
    for make, message in cases:
        with pytest.raises(mpfc.ConfigurationError, match=message):
            make()


# -- the run summary record ----------------------------------------------------------------------------------
def test_status_columns_come_from_the_enum():
    cols = status_columns()
    assert cols == (*(f"n_{s.value}" for s in mpfc.SolverStatus), "n_fallback")
    assert {name for name, _ in RunSummary.columns()} >= set(cols)
    assert len(mpfc.SolverStatus) == 10 and len(cols) == 11


def test_run_summary_of_a_result_and_its_row():
    r = scenario.Scenario(_line()).run()
    s = RunSummary.of(r)
    assert s.steps == r.steps and s.path_error_max == r.path_error_max and s.success == r.success
    assert s.status_counts["success"] == r.steps and s.status_counts["solver_internal"] == 0
    row = s.row()
    assert list(row) == [name for name, _ in RunSummary.columns()]
    assert row["n_success"] == r.steps and row["n_invalid_input"] == 0 and row["n_fallback"] == 0
    assert row["stalled"] is False and np.isnan(row["stalled_at"])
    assert set(s.to_dict()) == {f.name for f in dataclasses.fields(RunSummary)} == set(r.summary())
    empty = RunSummary.empty_row()
    assert list(empty) == list(row) and empty["steps"] == 0 and np.isnan(empty["path_error_max"])


def test_a_status_from_elsewhere_keeps_its_count():
    r = scenario.Scenario(_line()).run()
    odd = dataclasses.replace(r, status=("lost",) + r.status[1:])
    row = RunSummary.of(odd).row()
    assert row["n_lost"] == 1 and row["n_success"] == r.steps - 1
