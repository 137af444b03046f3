"""``mpfc stress`` on a user's file: loops as long as its path needs, a verdict per row, exit 1 on a miss.

The closed loops run on a small problem file written here: a point (x' = u, |u| <= 1.5) on a
20 m path whose timing law moves theta at most about 1 m/s, a lap of about 22 s, with a file
duration of 5 s (shorter than the lap, as a user may write it).
"""

from __future__ import annotations

import json
import math

import pytest

from mpfc.cli import main
from mpfc.errors import ConfigurationError
from mpfc.stress import StressConfig, durations, verdict

pytestmark = pytest.mark.stress_quick

LONG_PATH = """
name = "long_line"
description = "a point on a 20 m wavy line at up to 1 m/s"

[model]
name = "point"
states = ["x", "y"]
inputs = ["ux", "uy"]
dynamics = ["ux", "uy"]
input_lower = [-1.5, -1.5]
input_upper = [1.5, 1.5]

[path]
kind = "expression"
name = "line"
start = 0.0
end = 20.0
components = ["theta", "0.5*sin(theta/4)"]

[timing]
kind = "first_order"
lam = 1e-3
c = 1.0
v_min = 0.0
v_max = 0.98

[controller]
horizon = 10
dt = 0.2

[path_following]
Q = [100.0, 100.0, 1.0]
R = [0.1, 0.1, 1.0]

[tracking]
speed = 1.0

[simulation]
x0 = [0.0, 0.2]
duration = 5.0
settle_time = 1.0
end_tolerance = 0.05
"""


@pytest.fixture
def long_path(tmp_path):
    f = tmp_path / "long_line.toml"
    f.write_text(LONG_PATH)
    return str(f)


def _stress(long_path, out, *extra):
    return main(["stress", long_path, "--quick", "--out", str(out), "--backends", "ipopt", "--rows", "R2", "R3",
                 "--workers", "1", "--quiet", *extra])


def _table(out):
    """The verdict lines of reliability.txt: between the header line and the overall verdict."""
    lines = (out / "reliability.txt").read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("row "))
    return lines[head + 1:-1], lines[-1]


def test_the_fastest_lap_of_the_first_order_law_is_its_integral(long_path):
    # theta' = c - lam theta - v is fastest at v = 0: the lap is (1/lam) ln((c - lam s) / (c - lam e))
    exact = 1e3 * math.log(1.0 / (1.0 - 1e-3 * 20.0))
    assert durations.fastest_lap(long_path, 0.0) == pytest.approx(exact, rel=1e-6)  # 20.2027 s
    assert durations.fastest_lap(long_path, 10.0) == pytest.approx(1e3 * math.log(0.99 / 0.98), rel=1e-6)
    d = durations.loop_duration(long_path)
    # 3 laps + the settle time (the file's own 5 s is shorter): 61.6 s
    assert d.source == "timing law" and d.seconds == pytest.approx(3 * exact + 1.0, rel=1e-6)
    assert durations.loop_duration(long_path, given=7.5).seconds == 7.5


@pytest.mark.slow
def test_stress_on_a_long_path_gives_no_false_miss(long_path, tmp_path, capsys):
    code = _stress(long_path, tmp_path)
    out = capsys.readouterr().out
    assert code == 0, out
    report = json.loads((tmp_path / "reliability.json").read_text())
    r2, r3 = report["rows"]["R2"]["ipopt"], report["rows"]["R3"]["ipopt"]
    assert r2["duration_s"] > 3 * 20.0 and r2["duration"]["source"] == "timing law"
    # every start reached the end, each in 112 steps of 0.2 s (measured): well inside the 61.6 s
    assert r2["feasible_starts"] == 3 and r2["feasible_reached_end"] == 1.0 and r2["crashes"] == 0
    steps = sum(r2["step_statuses"].values())
    assert 3 * 100 <= steps <= 600  # no lap beats the law's fastest (101 steps); 336 measured
    assert r3["success_rate"] == 1.0 and r3["silent_violations"] == 0  # was 0 of 3 in 6 s loops
    lines, last = _table(tmp_path)
    # R3 with estimation on the same plants is a line of its own (the same targets)
    assert [ln.split()[:2] for ln in lines] == [["R2", "ipopt"], ["R3", "ipopt"], ["R3", "ipopt+estimation"]]
    assert all(ln.endswith("PASS") for ln in lines) and last.startswith("verdict: PASS")
    assert report["verdicts"]["verdict"] == "PASS" and report["verdicts"]["missed"] == 0
    assert "loops of 61.61 s" in out  # the loops' duration is stated with its reason
    # the figure says the verdict and how long the starts had: no red cross for a start still on its way
    from mpfc.stress import plot_reliability

    fig = plot_reliability(report)
    assert fig.get_suptitle().startswith("mpfc stress: long_line (quick tier, 3 runs per back-end): PASS")
    r2_axes = next(ax for ax in fig.axes if ax.get_label() == "R2:ipopt")
    assert r2_axes.get_title() == "R2 ipopt: 3/3 feasible starts reached the end in 61.6 s"
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_a_target_made_unreachable_by_a_tiny_duration_exits_1(long_path, tmp_path, capsys):
    # 6 s loops (the quick tier's length before it came from the path): no start can reach the end
    code = _stress(long_path, tmp_path, "--duration", "6")
    captured = capsys.readouterr()
    assert code == 1
    assert "MISSED a target on" in captured.err
    lines, last = _table(tmp_path)
    r2 = next(ln for ln in lines if ln.startswith("R2"))
    assert "feasible starts that reached the end: 0/3" in r2 and r2.endswith("MISSED")
    assert last == "verdict: MISSED (2 passed, 1 missed, 0 n/a of 3 lines)"  # R3 with and without estimation pass
    report = json.loads((tmp_path / "reliability.json").read_text())
    assert report["rows"]["R2"]["ipopt"]["duration"] == {"seconds": 6.0, "source": "--duration",
                                                         "theta_from": 0.0, "fastest_lap_s": None}
    checks = report["verdicts"]["lines"][0]["checks"]  # the JSON keeps every check, not only the headline
    assert [c["figure"] for c in checks] == ["feasible_reached_end", "crashes", "typed_statuses",
                                             "outside_judged_at_step_0"]
    assert checks[0]["passed"] is False and checks[1]["passed"] is True
    assert checks[3]["shown"] == "0/0" and checks[3]["passed"] is True  # no state bounds: no start outside them


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, True, "10"])
def test_a_duration_must_be_positive_seconds(bad):
    with pytest.raises(ConfigurationError, match=r"duration: expected a finite number of seconds > 0, got"):
        StressConfig(duration=bad, rows=("R2",))


def _r2(**figures):
    base = {"runs": 100, "crashes": 0, "typed_statuses": 1.0, "outside_starts": 0, "outside_judged_at_step_0": None}
    return {**base, **figures}


def test_each_row_is_judged_against_its_own_target():
    report = {"rows": {
        # with the approach mode: 99/100 near meets >= 99 %, 94/100 far misses >= 95 %
        "R2": {"rti+approach": _r2(near_starts=100, near_reached_end=0.99, far_starts=100, far_reached_end=0.94),
               # without it, where it applies: only the misses' reporting is judged
               "rti-approach": _r2(not_reached=20, not_reached_reported_stalled_or_failed=1.0,
                                   feasible_reached_end=0.5, feasible_starts=100),
               # every start reached the end: no miss to report holds (0/0)
               "riccati-approach": _r2(not_reached=0, not_reached_reported_stalled_or_failed=None),
               # a row with nothing to count: no feasible start reached the end or missed it
               "ipopt": _r2(feasible_starts=0, feasible_reached_end=None)},
        "R3": {"rti": {"silent_violations": 1, "violations": 7, "crashes": 0}},
        "R4": {"rti": {"recovered_within_2_steps": 1.0, "bursts": 28, "crashes": 0, "nonfinite_inputs_applied": 0,
                       "fallback_in_failed_steps": 1.0, "failed_steps": 40, "poisoned": 0, "poisoning_checks": 4}},
        "R6": {"files": {"cases": 18, "exit_2_one_line": 17 / 18, "failed_cases": ["x"]}},
        # R7 over its caps: 3 + 2 steps over, all flagged; a crash at one cap is a miss
        "R7": {"rti": {"5ms": {"over_budget": 3, "flagged": 1.0}, "20ms": {"over_budget": 2, "flagged": 1.0}},
               "ipopt": {"5ms": {"over_budget": 0, "flagged": None}, "20ms": {"crash": "RuntimeError: x"}}},
    }}
    v = verdict.judge(report)
    got = {(ln["row"], ln["who"]): ln["verdict"] for ln in v["lines"]}
    assert got == {("R2", "rti+approach"): "MISSED", ("R2", "rti-approach"): "PASS",
                   ("R2", "riccati-approach"): "PASS", ("R2", "ipopt"): "n/a",
                   ("R3", "rti"): "MISSED", ("R4", "rti"): "PASS", ("R6", "files"): "MISSED",
                   ("R7", "rti"): "PASS", ("R7", "ipopt"): "MISSED"}
    assert v["verdict"] == "MISSED" and v["missed"] == 4
    table = verdict.verdict_table(report).splitlines()
    assert len(table) == 1 + len(got) + 1  # the header, one line per row and back-end, the overall verdict
    for ln in table[1:-1]:
        assert sum(ln.endswith(w) for w in ("PASS", "MISSED", "n/a")) == 1, ln
    # a missed line shows the target it missed, not the headline that passed
    assert "far starts that reached the end: 94/100" in table[1] and ">= 95 %" in table[1]
    assert "misses reported stalled or failed: 0/0" in table[3] and table[3].endswith("PASS")
    assert "silent violations: 1 of 7" in table[5]
    assert "steps over their cap flagged: 5/5" in table[8]
    assert "crashes: 1" in table[9]  # no step over the 5 ms cap (0/0 flagged), the 20 ms run crashed
    assert table[-1] == "verdict: MISSED (4 passed, 4 missed, 1 n/a of 9 lines)"


def test_the_command_line_refuses_a_duration_that_is_not_positive(long_path, tmp_path, capsys):
    assert main(["stress", long_path, "--quick", "--out", str(tmp_path), "--duration", "-3"]) == 2
    err = capsys.readouterr().err
    assert err == "mpfc stress: error: duration: expected a finite number of seconds > 0, got -3.0\n"
    assert not (tmp_path / "runs.jsonl").exists()  # refused before any loop ran
