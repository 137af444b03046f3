"""Tuning: the tune file, the search (end to end, resume, pruning, constraints, Dask), and best.toml.

The closed loops are the robot of examples/robot.toml cut down (horizon 10, rti interpreted,
stopping at the path's end): a run takes ~0.2 s here. The searches are a few trials on two or
three scenarios, most of them enqueued so that what is checked does not hang on the sampler.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from mpfc.cli import main
from mpfc.errors import ConfigurationError
from mpfc.files import tune_file
from mpfc.files.problem_file import tomllib
from mpfc.studies import worker

optuna = pytest.importorskip("optuna")

from mpfc.tune import scoring  # noqa: E402  (after the importorskip: the module imports no Optuna, its users do)
from mpfc.tune.search import SearchOptions  # noqa: E402
from mpfc.tune.tuning import evaluate, tune  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ROBOT = EXAMPLES / "robot.toml"
FIXED = {"solver.backend": "rti", "controller.horizon": 10, "simulation.stop_at_end": True}
GOOD = {"path_following.Q[0]": 1e5, "path_following.R[2]": 1e3}
SLOPPY = {"path_following.Q[0]": 1e2, "path_following.R[2]": 1.0}  # leaves the path (1.1 m on scenario 0)
FAST = {"path_following.Q[0]": 1e4, "path_following.R[2]": 30.0}  # faster than GOOD, path error 0.012 (GOOD: 0.005)


def _text(*, tune: str = "", objectives: str = "", constraints: str = "", extra: str = "", samples: int = 2,
          fixed: dict | None = None) -> str:
    tune = tune or ('"path_following.Q[0]" = { low = 1e2, high = 1e6, log = true }\n'
                    '"path_following.R[2]" = { low = 1.0, high = 1e4, log = true }')
    base = {k: v for k, v in FIXED.items() if f'"{k}"' not in tune}  # a tuned key is not fixed too
    fixed_lines = "\n".join(f'"{k}" = {json.dumps(v)}' for k, v in {**base, **(fixed or {})}.items())
    objectives = objectives or '[[objectives]]\nmetric = "path_error_max"\nover = "max"'
    return (f'problem = "{ROBOT.as_posix()}"\nname = "t"\nseed = 3\n{extra}\n[tune]\n{tune}\n'
            f'[scenarios]\nsamples = {samples}\nseed = 1\n[scenarios.fixed]\n{fixed_lines}\n'
            '[scenarios.vary]\n"simulation.x0[1]" = { distribution = "uniform", low = 0.1, high = 0.5 }\n'
            f"{objectives}\n{constraints}\n")


def _spec(tmp_path: Path, **kw) -> tune_file.TuneSpec:
    f = tmp_path / "t.toml"
    f.write_text(_text(**kw))
    return tune_file.load(f)


# -- the tune file ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_tune_file_cases_values_and_start(tmp_path):
    spec = _spec(tmp_path, tune='"path_following.Q[0]" = { low = 1e2, high = 1e6, log = true }\n'
                                '"controller.horizon" = { choices = [8, 10] }')
    assert [c["id"] for c in spec.cases] == [0, 1, 2]
    assert spec.cases[0]["spawn_key"] == []  # the file as written
    assert spec.cases[0]["overrides"] == {k: v for k, v in FIXED.items() if k != "controller.horizon"}
    assert spec.cases[1]["overrides"]["simulation.x0[1]"] != spec.cases[2]["overrides"]["simulation.x0[1]"]
    assert spec.values == ("path_following.Q[0]",)  # the horizon is structure
    assert spec.start_values() == {"path_following.Q[0]": 1e5, "controller.horizon": 20}
    assert spec.parameters["path_following.Q[0]"].log and spec.parameters["controller.horizon"].kind == "choice"


@pytest.mark.parametrize("kw, message", [
    (dict(tune='"path_following.Qx" = { low = 1, high = 2 }'), r'tune\."path_following.Qx": .*path_following.Qx'),
    (dict(tune='"path_following.Q[0]" = { low = 5.0, high = 1.0 }'), r'tune\."path_following.Q\[0\]"\.high: expected a '
                                                                     r"number above low = 5.0, got 1.0"),
    (dict(tune='"path_following.Q[0]" = { low = 0.0, high = 1.0, log = true }'),
     r'tune\."path_following.Q\[0\]"\.low: expected a positive number with log = true, got 0.0'),
    (dict(tune='"path_following.Q[0]" = 3.0'), r'tune\."path_following.Q\[0\]": expected a table'),
    (dict(tune='"path_following.Q[0]" = { low = 1, hgh = 2 }'), r'tune\."path_following.Q\[0\]"\.hgh: unknown key'),
    (dict(tune='"controller.horizon" = { low = 0, high = 10 }'), r'tune\."controller.horizon": controller.horizon'),
    (dict(tune='"solver.backend" = { choices = ["rti", "nope"] }'), r'tune\."solver.backend": solver.backend'),
    (dict(objectives='[[objectives]]\nmetric = "path_eror"'), r"objectives\[0\]\.metric: expected one of .*got 'path_eror'"),
    (dict(objectives='[[objectives]]\nmetric = "path_error_max"\nover = "p100"'), r"objectives\[0\]\.over: expected"),
    (dict(objectives='[[objectives]]\nmetric = "time_to_end"\ndirection = "down"'), r"objectives\[0\]\.direction"),
    (dict(constraints='[[constraints]]\nmetric = "violation_max"'), r"constraints\[0\]: expected one of max or min"),
    (dict(extra='sampler = "nsga2"'), r"sampler: expected 'tpe' or 'random' with one objective"),
    (dict(extra="trials = 0"), r"trials: expected an integer >= 1, got 0"),
    (dict(fixed={"path_following.Q[0]": 1.0}), r'scenarios\.fixed\."path_following.Q\[0\]": also in \[tune\]'),
])
def test_bad_tune_files_name_the_key(tmp_path, kw, message):
    with pytest.raises(ConfigurationError, match=message):
        _spec(tmp_path, **kw)


def test_cli_rejects_a_bad_tune_file_with_status_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(_text(tune='"path_following.Q[0]" = { low = 1e2, high = 1e6, lg = true }'))
    assert main(["tune", str(f), "--out", str(tmp_path / "out")]) == 2
    assert 'tune."path_following.Q[0]".lg: unknown key' in capsys.readouterr().err
    f.write_text(_text().replace('"simulation.x0[1]"', '"simulation.xo[1]"'))
    assert main(["tune", str(f), "--check"]) == 2
    assert 'scenarios.vary."simulation.xo[1]"' in capsys.readouterr().err
    f.write_text(_text())
    assert main(["tune", str(f), "--check"]) == 0
    assert "2 values" in capsys.readouterr().out


@pytest.mark.slow
def test_example_tune_files_load(capsys):
    for name in ("robot", "xy_table", "car_parking"):
        assert main(["tune", str(EXAMPLES / "tune" / f"{name}.toml"), "--check"]) == 0
    assert "8 scenarios" in capsys.readouterr().out


def test_scoring_aggregates_and_certain_violations(tmp_path):
    spec = _spec(tmp_path, constraints='[[constraints]]\nmetric = "path_error_max"\nmax = 0.01\n'
                                       '[[constraints]]\nmetric = "passed"\nover = "mean"\nmin = 0.6')
    ok = {"status": "ok", "path_error_max": 0.005, "passed": True, "time_to_end": 10.0}
    assert scoring.aggregate([1.0, 2.0, 3.0, float("nan")], "p50") == 2.0
    assert scoring.constraint_values(spec, [ok, ok]) == [0.0, pytest.approx(-0.005), pytest.approx(-0.4)]
    assert scoring.certainly_violated(spec, [ok]) is None
    assert scoring.certainly_violated(spec, [{**ok, "path_error_max": 0.02}]) == "path_error_max max <= 0.01"
    # 3 scenarios, at least 60 % passed: two failures out of three cannot be made up
    assert scoring.certainly_violated(spec, [{**ok, "passed": False}]) is None
    assert scoring.certainly_violated(spec, [{**ok, "passed": False}] * 2) == "passed mean >= 0.6"
    assert scoring.certainly_violated(spec, [{**ok, "status": "error"}]) == scoring.RUNS_CONSTRAINT


def test_the_pareto_front_keeps_the_non_dominated_points_and_the_first_of_equal_ones(tmp_path):
    from types import SimpleNamespace

    from mpfc.tune.selection import choose, pareto

    spec = SimpleNamespace(objectives=(tune_file.Objective("path_error_max"), tune_file.Objective("time_to_end")))
    pts = [(1.0, 3.0), (2.0, 2.0), (3.0, 1.0), (2.0, 3.0), (2.0, 2.0), (0.5, 4.0), (3.0, 3.0)]
    trials = [SimpleNamespace(number=i, values=list(v)) for i, v in enumerate(pts)]
    assert [t.number for t in pareto(spec, trials)] == [0, 1, 2, 5]  # 3, 6 dominated; 4 repeats 1
    assert choose(spec, pareto(spec, trials)).number == 1  # nearest the ideal point (0.5, 1) once scaled
    spec_max = SimpleNamespace(objectives=(tune_file.Objective("path_error_max"),
                                           tune_file.Objective("passed", direction="maximize")))
    assert [t.number for t in pareto(spec_max, trials)] == [5]  # the least of the first, the most of the second


# -- searches -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 10-trial search (serial) with the horizon a choice of two values, run by the command line."""
    d = tmp_path_factory.mktemp("tune")
    f = d / "t.toml"
    f.write_text(_text(tune='"path_following.Q[0]" = { low = 1e2, high = 1e6, log = true }\n'
                            '"path_following.R[2]" = { low = 1.0, high = 1e4, log = true }\n'
                            '"controller.horizon" = { choices = [10, 20] }',
                       objectives='[[objectives]]\nmetric = "path_error_max"\nover = "max"\n'
                                  '[[objectives]]\nmetric = "time_to_end"\nover = "mean"',
                       constraints='[[constraints]]\nmetric = "violation_max"\nmax = 1e-6\n'
                                   '[[constraints]]\nmetric = "passed"\nover = "mean"\nmin = 1.0',
                       extra="trials = 10"))
    # the serial executor builds in this process: start from an empty worker cache, so that the
    # build count does not depend on which tests of this module ran before
    worker._CACHE.items.clear()
    assert main(["tune", str(f), "--out", str(d / "out"), "--executor", "serial", "--quiet"]) == 0
    return f, d / "out"


@pytest.mark.slow
def test_a_small_search_end_to_end(small):
    f, out = small
    info = json.loads((out / "tune.json").read_text())
    assert info["trials"] == 10 and info["states"] == {"complete": 10} and info["scenarios"] == 3
    for name in ("tune.db", "best.toml", "trials.csv", "best.csv", "front.png", "parameters.png"):
        assert (out / name).stat().st_size > 0, name
    assert info["start"]["start"] and info["start"]["trial"] == 0  # the file's own values first
    front = info["chosen"]
    assert front and all(r["feasible"] for r in front)
    assert len(list((out / "pareto").glob("trial-*.toml"))) == len(front)
    # no front point is dominated by any feasible trial
    rows = [json.loads(json.dumps(r)) for r in front]
    for a in rows:
        assert not any(b["values"][0] <= a["values"][0] and b["values"][1] <= a["values"][1] and b["values"] != a["values"]
                       for b in rows)
    # one build per horizon value on the one worker: the weights go through the controller's update
    trials = optuna.load_study(study_name="t", storage=info["storage"]).trials
    hs = {t.params["controller.horizon"] for t in trials}
    assert info["builds"] == len(hs) == info["structures"]
    assert info["runs"] == sum(t.user_attrs["evaluated"] for t in trials) <= 30  # some stopped on a violation


@pytest.mark.slow
def test_best_toml_reproduces_the_trial(small, tmp_path):
    _, out = small
    info = json.loads((out / "tune.json").read_text())
    nominal = info["best"]["scenarios"][0]  # scenario 0 is the problem file as written: what `mpfc run` runs
    assert main(["run", str(out / "best.toml"), "--out", str(tmp_path)]) in (0, 1)
    ran = json.loads((tmp_path / "summary.json").read_text())["path_following"]
    for m in ("path_error_max", "time_to_end", "violation_max", "passed", "stalled"):
        assert ran[m] == nominal[m], m
    data = tomllib.loads((out / "best.toml").read_text())
    assert data["path_following"]["Q"][0] == info["best"]["params"]["path_following.Q[0]"]
    assert data["controller"]["horizon"] == info["best"]["params"]["controller.horizon"]


@pytest.mark.slow
def test_same_seed_serial_gives_the_same_trials(tmp_path):
    spec = _spec(tmp_path, samples=1, extra="trials = 4")
    a = tune(spec, tmp_path / "a", SearchOptions(executor="serial"), figures=False)
    b = tune(spec, tmp_path / "b", SearchOptions(executor="serial"), figures=False)
    ta, tb = a.study.get_trials(), b.study.get_trials()
    assert len(ta) == 4 and [t.params for t in ta] == [t.params for t in tb]
    assert [t.values for t in ta] == [t.values for t in tb]
    assert len({json.dumps(t.params) for t in ta}) == 4


@pytest.mark.slow
def test_resume_after_an_interruption_and_a_crash(tmp_path):
    spec = _spec(tmp_path, samples=1)
    seen = []

    def stop_after_three(trial):
        seen.append(trial.number)
        if len(seen) == 3:
            raise KeyboardInterrupt

    first = tune(spec, tmp_path / "o", SearchOptions(executor="serial", trials=8), on_trial=stop_after_three,
                 figures=False)
    assert first.search.interrupted and first.info["states"] == {"complete": 3}
    before = {t.number: (t.params, t.values) for t in first.study.get_trials()}
    # a crash: a trial left running in the database, as a killed process leaves it
    crashed = first.study.ask(dict(first.study.get_trials()[0].distributions))
    crashed_params = dict(crashed.params)
    again = tune(spec, tmp_path / "o", SearchOptions(executor="serial", trials=6, resume=True), figures=False)
    trials = again.study.get_trials()
    states = [t.state.name for t in trials]
    assert states.count("COMPLETE") == 6 and states.count("FAIL") == 1 and again.search.meta["requeued"] == 1
    assert {t.number: (t.params, t.values) for t in trials if t.number in before} == before  # untouched
    rerun = [t for t in trials if t.user_attrs.get("requeued_from") == crashed.number]
    assert len(rerun) == 1 and rerun[0].params == crashed_params and rerun[0].state.name == "COMPLETE"
    assert again.search.trials_run == 3  # only what was missing
    with pytest.raises(ConfigurationError, match="storage: a study 't' with 7 trials is already in"):
        tune(spec, tmp_path / "o", SearchOptions(executor="serial", trials=6), figures=False)


@pytest.mark.slow
def test_pruning_stops_a_bad_trial(tmp_path):
    spec = _spec(tmp_path, samples=3, extra="trials = 3\nstart = false\n[pruning]\nstartup_trials = 2\nwarmup_steps = 0")
    res = tune(spec, tmp_path / "o", SearchOptions(executor="serial"), enqueue=[GOOD, {**GOOD, "path_following.Q[0]": 3e5},
                                                                               SLOPPY], figures=False)
    t = {tr.params["path_following.R[2]"]: tr for tr in res.study.get_trials()}
    bad = t[SLOPPY["path_following.R[2]"]]
    assert bad.state.name == "PRUNED" and bad.user_attrs["evaluated"] < len(spec.cases)
    assert bad.user_attrs["stopped"].startswith("pruned after")
    # on the first scenario its path error is far above the good trials' (measured: 1.08 against 0.005 and 0.11)
    good = [tr for tr in res.study.get_trials() if tr.number != bad.number]
    assert all(tr.state.name == "COMPLETE" for tr in good)
    assert bad.intermediate_values[0] > 5 * max(tr.intermediate_values[0] for tr in good)
    assert res.info["best"]["trial"] != bad.number


@pytest.mark.slow
def test_a_trial_that_breaks_a_constraint_is_never_best(tmp_path):
    spec = _spec(tmp_path, samples=2, extra="trials = 2\nstart = false\n[pruning]\nenabled = false",
                 objectives='[[objectives]]\nmetric = "time_to_end"\nover = "mean"',
                 constraints='[[constraints]]\nmetric = "path_error_max"\nmax = 0.008')
    res = tune(spec, tmp_path / "o", SearchOptions(executor="serial"), enqueue=[FAST, GOOD], figures=False)
    sloppy, good = res.study.get_trials()
    # the fast trial ends sooner (measured 9.2 s on its first scenario against 9.97 s on average) but its path
    # error there is above the bound (measured 0.0123 m; GOOD's largest 0.0054 m), so its remaining scenarios
    # are not run and it is complete but infeasible
    assert sloppy.values[0] < good.values[0]
    assert sloppy.user_attrs["stopped"].startswith("path_error_max max <= 0.008 violated after 1")
    assert sloppy.user_attrs["constraints"][1] > 0 and sloppy.user_attrs["evaluated"] == 1
    assert res.info["best"]["trial"] == good.number and res.info["feasible"] == 1
    assert (tmp_path / "o" / "best.toml").exists()


@pytest.mark.slow
def test_dask_executor_on_a_real_cluster(tmp_path, dask_cluster):
    spec = _spec(tmp_path, samples=1, extra="trials = 3")
    res = tune(spec, tmp_path / "o", SearchOptions(executor="dask", scheduler=dask_cluster), figures=False)
    trials = res.study.get_trials()
    assert [t.state.name for t in trials] == ["COMPLETE"] * 3 and res.search.workers == 2
    # the cluster's runs equal this process's runs of the same values, scenario by scenario
    serial = evaluate(spec, [t.params for t in trials])
    for t, rows in zip(trials, serial, strict=True):
        assert [s["path_error_max"] for s in t.user_attrs["scenarios"]] == [r["path_error_max"] for r in rows]
    assert res.search.builds <= 2 * 1  # a build per worker and structure at most (one structure here)


@pytest.mark.slow
def test_a_timeout_starts_no_trial_after_it(tmp_path):
    spec = _spec(tmp_path, samples=1, extra="trials = 50")
    res = tune(spec, tmp_path / "o", SearchOptions(executor="serial", timeout=1e-9))
    assert res.search.trials_run == 0 and res.info["trials"] == 1  # the start trial, queued, never asked
    assert res.best is None and not (tmp_path / "o" / "best.toml").exists()
    assert (tmp_path / "o" / "front.png").exists()  # the figures of an empty search still draw


@pytest.mark.slow
def test_a_worker_builds_once_per_structure_and_updates_the_values():
    from mpfc.files import problem_file as config
    from mpfc.studies import worker

    spec = {"problem": config.read(ROBOT), "base_dir": str(EXAMPLES), "controller": "path_following",
            "values": ["path_following.Q[0]", "timing.lam"]}

    def case(h, q):
        return {"id": 0, "overrides": {"solver.backend": "rti", "controller.horizon": h, "path_following.Q[0]": q,
                                       "timing.lam": q * 1e-6}}

    horizons = (4, 5, 6, 7, 8, 9)  # six structures, with their plants: more than eight cache entries
    first = [worker.build(spec, case(h, 1e3)) for h in horizons]
    again = [worker.build(spec, case(h, 2e3 + h)) for h in horizons]
    assert [b.built for b in first] == [True] * 6 and [b.built or b.rebuilt for b in again] == [False] * 6
    assert all(a.controller is b.controller for a, b in zip(first, again, strict=True))
    assert [float(b.controller.problem.Q[0]) for b in again] == [2e3 + h for h in horizons]  # updated, not rebuilt
    assert [b.controller.problem.timing.lam for b in again] == [(2e3 + h) * 1e-6 for h in horizons]


# -- the objective and the held-out comparison of benchmarks/tune_robot.py ----------------------------
def _benchmark():
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "tune_robot.py"
    spec = importlib.util.spec_from_file_location("tune_robot", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_a_fixed_settle_time_takes_the_start_offset_out_of_the_path_error(tmp_path):
    # the robot starts 0.1-0.5 m off the path: from t = 0 the path error max is that offset whatever
    # the weights; from t = 2 s on it is what the weights leave
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    early = _spec(tmp_path / "a", samples=2, fixed={"simulation.settle_time": 0.0})
    late = _spec(tmp_path / "b", samples=2, fixed={"simulation.settle_time": 2.0})
    assert late.problem_data(GOOD)["simulation"]["settle_time"] == 2.0  # best.toml and pareto/ files keep it
    rows_early = evaluate(early, [GOOD, FAST])
    rows_late = evaluate(late, [GOOD, FAST])
    offsets = [abs(c["overrides"].get("simulation.x0[1]", 0.3)) for c in early.cases]
    for rows in rows_early:
        # measured: equal to the offset (0.30, 0.30, 0.48 m) for both settings
        assert [r["path_error_max"] for r in rows] >= [0.9 * o for o in offsets]
    good, fast = ([r["path_error_max"] for r in rows] for rows in rows_late)
    assert max(good) < 0.02 and max(fast) < 0.05  # measured: 0.0054 and 0.0123 m
    assert max(good) < max(fast)  # the weights now tell the settings apart


@pytest.mark.slow
def test_held_out_scenarios_are_new_draws_with_the_fixed_keys_and_domination():
    bench = _benchmark()
    f = EXAMPLES / "tune" / "xy_table.toml"
    spec = tune_file.load(f)
    cases = bench.held_out(f, 101, 4)
    assert len(cases) == 4 and all(c["spawn_key"] for c in cases)  # no nominal scenario: only new draws
    assert all(c["overrides"]["simulation.settle_time"] == 1.0 for c in cases + spec.cases)
    tuned = {(c["overrides"].get("simulation.x0[0]"), c["overrides"].get("simulation.x0[3]")) for c in spec.cases}
    assert not tuned & {(c["overrides"]["simulation.x0[0]"], c["overrides"]["simulation.x0[3]"]) for c in cases}
    own = {"objectives": [1.0, 10.0], "feasible": True}
    tie = {"objectives": [1.0, 9.0], "feasible": True}
    both = {"objectives": [0.9, 9.0], "feasible": True}
    assert bench.dominates(tie, own) and not bench.dominates(tie, own, strictly=True)
    assert bench.dominates(both, own, strictly=True)
    assert not bench.dominates({**both, "feasible": False}, own) and not bench.dominates(own, own)
    # the held-out start shown by `mpfc run`: the first not passed, else the largest path error; only its varied keys
    rows = [{"passed": True, "path_error_max": 0.5}, {"passed": False, "path_error_max": 0.1},
            {"passed": False, "path_error_max": 0.3}, {"passed": True, "path_error_max": 0.9}]
    report = {"held_out": {"seed": 101, "samples": 4, "paper": {"scenarios": rows}}}
    worst = bench.worst_start(argparse.Namespace(tune=str(f), workers=1), spec, report)
    assert worst["index"] == 2
    assert worst["overrides"] == {k: v for k, v in cases[2]["overrides"].items() if k.startswith("simulation.x0")}
