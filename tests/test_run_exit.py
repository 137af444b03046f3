"""A run that fails says so: ``mpfc run`` prints its verdict and exits 1, and still writes the run.

The verdict (:func:`mpfc.sim.summary.verdict`) fails a closed loop whose steps mostly failed, that
stalled, that was to stop at the path's end and did not reach it, that violated a constraint,
or whose path-error metric cannot be computed.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import mpfc
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario
from mpfc.sim.result import Violation
from mpfc.stress.malformed import BASE as _R6_BASE

# a unicycle on a 2 m line (the R6 base file, v pulled to full speed) that reaches its end in
# about 2 s of its 3 s
GOOD = _R6_BASE.split("[solver]")[0].replace("duration = 3.0\n", "duration = 3.0\nsettle_time = 1.0\nend_tolerance = 0.05\n")


def _run(tmp_path, capsys, text: str) -> tuple[int, str, str, dict]:
    f = tmp_path / "problem.toml"
    f.write_text(text)
    out = tmp_path / "out"
    code = main(["run", str(f), "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    return code, captured.out, captured.err, json.loads((out / "summary.json").read_text())


def test_a_good_run_exits_0_and_says_it_passed(tmp_path, capsys):
    code, out, err, summary = _run(tmp_path, capsys, GOOD)
    assert code == 0, out + err
    line = next(s for s in out.splitlines() if s.startswith("path_following: "))
    assert line.startswith("path_following: passed: reached the path's end at t = ")
    assert summary["path_following"]["passed"] is True
    assert summary["path_following"]["verdict"] == line.removeprefix("path_following: ")
    # the default back-end "auto" says which it chose and why, on the line after the verdict
    assert "path_following: backend: riccati (auto: riccati takes every feature of the problem" in out
    assert summary["path_following"]["backend"].startswith("backend: riccati (auto: ")


def test_a_run_that_does_not_reach_the_end_exits_1_and_keeps_its_data(tmp_path, capsys):
    code, out, err, summary = _run(tmp_path, capsys, GOOD.replace("duration = 3.0", "duration = 0.8"))
    assert code == 1
    assert "path_following: FAILED: did not reach the path's end in 0.8 s (theta = " in out
    assert "the path-following run failed (exit status 1)" in err
    assert summary["path_following"]["passed"] is False
    for name in ("path_following.csv", "path_following.npz", "tracking.csv", "tracking.npz", "figure.png"):
        assert (tmp_path / "out" / name).exists()


def test_a_run_whose_steps_mostly_fail_exits_1(tmp_path, capsys):
    # one IPOPT iteration per step: every solve stops at max_iter and the fallback is applied
    code, out, _, summary = _run(tmp_path, capsys, GOOD + '\n[solver]\nbackend = "ipopt"\nmax_iter = 1\n')
    assert code == 1
    assert "path_following: FAILED: " in out and "steps failed (the fallback input was applied)" in out
    assert summary["path_following"]["status_counts"]["fallback"] > summary["path_following"]["steps"] / 2


@pytest.fixture(scope="module")
def result() -> mpfc.SimulationResult:
    return Scenario(config.loads(GOOD), "path_following").run()


def test_the_rules_of_the_verdict(result):
    assert result.verdict.passed and result.meta["stop_at_end"] is True
    K = result.steps
    failed = dataclasses.replace(result, fallback=np.arange(K) < K // 2 + 1)
    assert failed.verdict == (False, f"{K // 2 + 1} of {K} steps failed (the fallback input was applied)")
    half = dataclasses.replace(result, fallback=np.arange(K) < K // 2)
    assert half.verdict.passed and f"{K // 2} of {K} steps with the fallback input" in half.verdict.reason
    stalled = dataclasses.replace(result, stalled_at=1.0)
    assert stalled.verdict.reason.startswith("stalled at t = 1 s (theta = ")
    missed = dataclasses.replace(result, end_error=np.full(K + 1, 1.0))
    assert not missed.verdict.passed and missed.verdict.reason.startswith("did not reach the path's end")
    # without stop_at_end, not reaching the end is no failure
    free = dataclasses.replace(missed, meta={**result.meta, "stop_at_end": False})
    assert free.verdict.passed and free.verdict.reason.startswith("ran ")
    bad = dataclasses.replace(result, violations=(Violation(3, "x_ub[1] (x2 <= 1)", 0.25),
                                                  Violation(4, "x_ub[1] (x2 <= 1)", 1e-8)))
    assert bad.verdict.reason == "1 constraint violations found, the largest 0.25 (x_ub[1] (x2 <= 1) at step 3)"
    # a solver's rounding outside a bound (1e-8) is no failure
    assert dataclasses.replace(result, violations=bad.violations[1:]).verdict.passed
    # shorter than settle_time and not at the end: no path error, and it says why
    short = dataclasses.replace(free, settle_time=100.0)
    assert np.isnan(short.path_error_max)
    assert short.verdict.reason == f"no path error: the run ended at t = {K * result.dt:g} s, before settle_time = 100 s"
    # one that reached its end before settle_time passes
    early = dataclasses.replace(result, settle_time=100.0)
    assert early.verdict.passed
    assert str(early.verdict).startswith("passed: reached the path's end at t = ")
