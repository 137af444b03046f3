"""The quick tier of ``mpfc stress`` (marker ``stress_quick``, part of ``make test``).

It runs the fault matrix (R4: 7 kinds x period 2 x burst {1, 3}) and the NaN/Inf sites (R5) on
the paper's robot with IPOPT, through the command line, and checks the rows' targets on
the figures it writes (R6, the malformed files, is ``tests/test_malformed_files.py``).
"""

from __future__ import annotations

import json
import re

import pytest

from mpfc.cli import main

pytestmark = pytest.mark.stress_quick


@pytest.mark.slow
def test_quick_tier_meets_the_targets(tmp_path, capsys):
    code = main(["stress", "--robot", "--quick", "--out", str(tmp_path), "--backends", "ipopt",
                 "--rows", "R4", "R5", "--workers", "1", "--quiet"])
    assert code == 0
    out = capsys.readouterr().out
    assert out.startswith("mpfc stress: robot (quick tier")
    report = json.loads((tmp_path / "reliability.json").read_text())
    r4 = report["rows"]["R4"]["ipopt"]
    assert r4["runs"] == 14 and r4["crashes"] == 0 and r4["nonfinite_inputs_applied"] == 0
    assert r4["failed_steps"] >= 14 and r4["fallback_in_failed_steps"] == 1.0
    assert r4["recovered_within_2_steps"] == 1.0
    assert r4["poisoned"] == 0
    r5 = report["rows"]["R5"]["ipopt"]
    assert r5["sites"] >= 12 and r5["caught_fraction"] == 1.0, r5["missed"]
    # the title, the table's header, one verdict line each for R4 and R5, the overall verdict
    text = (tmp_path / "reliability.txt").read_text().splitlines()
    assert len(text) == 5 and text[1].split() == ["row", "back-end", "key", "figure", "target", "verdict"]
    assert [ln.split()[:2] + ln.split()[-1:] for ln in text[2:4]] == [["R4", "ipopt", "PASS"], ["R5", "ipopt", "PASS"]]
    assert text[-1] == "verdict: PASS (2 passed, 0 missed, 0 n/a of 2 lines)"
    # and the figure, with the R4 panel (R5 has no per-run data to draw)
    assert (tmp_path / "reliability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    by_kind = r4["recovered_by_kind"]  # [recovered, bursts] per fault kind: the row's totals split up
    assert len(by_kind) == 7 and sum(b for _, b in by_kind.values()) == r4["bursts"] > 0
    assert sum(a for a, _ in by_kind.values()) == round(r4["recovered_within_2_steps"] * r4["bursts"])


@pytest.mark.slow
def test_r2_runs_on_the_study_executors_with_and_without_the_approach_mode(tmp_path, capsys):
    # two child processes of mpfc.studies.study's process executor; the robot's 3 quick starts, each
    # with the approach mode (ipopt+approach) and without it (ipopt-approach)
    code = main(["stress", "--robot", "--quick", "--out", str(tmp_path), "--backends", "ipopt", "--rows", "R2",
                 "--workers", "2", "--quiet"])
    assert code == 0
    report = json.loads((tmp_path / "reliability.json").read_text())
    assert report["executor"] == "process (2 workers)"
    rows = report["rows"]["R2"]
    assert set(rows) == {"ipopt+approach", "ipopt-approach"}
    for name, r in rows.items():
        assert r["runs"] == 3 and r["crashes"] == 0 and r["typed_statuses"] == 1.0, (name, r["crash_messages"])
    assert rows["ipopt+approach"]["approach_mode"] is True and rows["ipopt-approach"]["approach_mode"] is False
    capsys.readouterr()


@pytest.mark.parametrize("argv, match", [
    (["--full", "--robot"], "--full runs the robot and the examples itself"),
    (["--full", "--quick"], "--full runs the robot and the examples itself"),
    ([], "give either a problem file"),
])
def test_stress_refuses_conflicting_selections(tmp_path, capsys, argv, match):
    assert main(["stress", *argv, "--out", str(tmp_path)]) == 2
    assert match in capsys.readouterr().err


@pytest.mark.slow
def test_a_stopped_run_resumes_with_the_loops_it_kept(tmp_path, capsys):
    # R2 quick on rti without the approach mode: 3 robot starts, each loop journaled in runs.jsonl
    argv = ["stress", "--robot", "--quick", "--out", str(tmp_path), "--backends", "rti", "--rows", "R2",
            "--approach", "off", "--workers", "1", "--quiet"]
    assert main(argv) == 0
    first = json.loads((tmp_path / "reliability.json").read_text())["rows"]["R2"]["rti"]
    journal = tmp_path / "runs.jsonl"
    lines = journal.read_text().splitlines()
    assert len(lines) == 3 and first["runs"] == 3
    # the same directory again without --resume is refused: it would mix two runs
    assert main(argv) == 2
    assert "resume it (--resume)" in capsys.readouterr().err
    # a run stopped after its first loop, the second cut mid-line: resume runs the other two
    journal.write_text(lines[0] + "\n" + lines[1][:40])
    assert main([*argv, "--resume"]) == 0
    report = json.loads((tmp_path / "reliability.json").read_text())
    assert report["resumed_runs"] == 1
    again = report["rows"]["R2"]["rti"]
    assert {k: again[k] for k in ("runs", "crashes", "feasible_reached_end", "typed_statuses")} == \
        {k: first[k] for k in ("runs", "crashes", "feasible_reached_end", "typed_statuses")}
    assert len([json.loads(x) for x in journal.read_text().splitlines()]) == 3  # the kept loop and the two re-run
    capsys.readouterr()


def _frames(err: str) -> list[str]:
    """The frames a tqdm bar drew on stderr (each starts with a carriage return), blank ones left out."""
    return [f.strip() for f in err.split("\r") if f.strip()]


@pytest.mark.slow
def test_a_row_shows_a_progress_bar_with_the_time_left_and_loops_per_minute(capsys):
    from mpfc.stress import StressConfig, run_stress

    lines: list[str] = []
    cfg = StressConfig(problem="robot", backends=("rti",), quick=True, rows=("R2",), approach="off", workers=1)
    report = run_stress(cfg, progress=lines.append, bar=True)
    assert report["rows"]["R2"]["rti"]["runs"] == 3
    frames = _frames(capsys.readouterr().err)
    # the first frame and the last are drawn whatever the loops' speed; those between depend on it
    assert frames[0].startswith("R2:") and "0/3" in frames[0], frames
    last = frames[-1]
    assert last.startswith("R2:") and "3/3" in last, frames
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d", last), last  # elapsed < remaining (the time left)
    assert re.search(r"\d+\.\d loops/min", last), last
    assert lines[0] == "R2 ..." and lines[-1].startswith("R2 done in ")
    # without a bar (bar=False, or None off a terminal, as under pytest) nothing goes to stderr
    run_stress(cfg, progress=lines.append, bar=None)
    assert capsys.readouterr().err == ""


def test_the_bars_last_frame_is_drawn_however_fast_the_loops_end(capsys):
    """Loops that end within tqdm's refresh interval (0.1 s) still leave their final count on the bar."""
    from mpfc.stress.runner import _Ticker

    said: list[str] = []
    ticker = _Ticker("R9", 5, True, said.append)
    for _ in range(5):  # microseconds apart: tqdm alone would draw only the first of these
        ticker.tick()
    ticker.close()
    frames = _frames(capsys.readouterr().err)
    assert "5/5" in frames[-1] and "loops/min" in frames[-1], frames
    assert not any("5/5" in f for f in frames[:-1]), frames  # drawn once, at the end
    assert said == []  # a bar, not lines
