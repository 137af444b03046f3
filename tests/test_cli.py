"""The command line: ``mpfc robot --out DIR`` writes the named files, columns and keys."""

from __future__ import annotations

import csv
import json

import pytest

from mpfc.cli import main

HEADER = ["t", "x1", "x2", "x3", "u1", "u2", "theta", "v", "path_error", "lateral_error", "lag_error", "solve_ms",
          "status"]
KEYS = {
    "path_error_max", "path_error_mean", "time_to_end", "input_violation_max", "theta_monotone",
    "solve_ms_median", "solve_ms_p95", "solve_ms_max", "status_counts",
}


@pytest.fixture(scope="module")
def robot_out(robot_command_out):
    """``mpfc robot --out DIR --quiet`` (tests/conftest.py, shared with tests/test_scenario.py)."""
    return robot_command_out


@pytest.mark.slow
def test_csv_files(robot_out):
    for name in ("path_following", "tracking"):
        with open(robot_out / f"{name}.csv") as fh:
            rows = list(csv.reader(fh))
        assert rows[0] == HEADER
        assert len(rows) == 151
        body = rows[1:]
        assert all(r[-1] == "success" for r in body)
        if name == "tracking":
            assert all(r[7] == "" for r in body)
            assert float(body[-1][6]) == 0.0  # theta_ref reached the end
        else:
            assert all(0.0 <= float(r[7]) <= 0.6 for r in body)


@pytest.mark.slow
def test_summary_json(robot_out):
    data = json.loads((robot_out / "summary.json").read_text())
    assert set(data) == {"path_following", "tracking"}
    for s in data.values():
        assert KEYS <= set(s)
    assert data["path_following"]["path_error_max"] <= 6e-4  # measured 2.5e-4 m
    assert data["tracking"]["path_error_max"] >= 200 * data["path_following"]["path_error_max"]  # measured 460 times


@pytest.mark.slow
def test_figure_written(robot_out):
    png = (robot_out / "figure1.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "robot" in capsys.readouterr().out


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "usage" in capsys.readouterr().out


def test_bad_horizon_is_a_clean_error(tmp_path, capsys):
    assert main(["robot", "--out", str(tmp_path), "--horizon", "0", "--quiet"]) == 2
    assert "horizon" in capsys.readouterr().err


@pytest.mark.slow
def test_robot_with_another_backend(tmp_path):
    assert main(["robot", "--out", str(tmp_path), "--backend", "rti", "--quiet"]) == 0
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["path_following"]["path_error_max"] <= 6e-4  # measured 2.7e-4 m
    assert data["path_following"]["status_counts"].get("success") == 150


def test_unknown_backend_is_a_clean_error(tmp_path, capsys):
    assert main(["robot", "--out", str(tmp_path), "--backend", "acados", "--quiet"]) == 2
    assert "backend" in capsys.readouterr().err


BENCH_KEYS = {
    "backend", "horizon", "median_ms", "p95_ms", "max_ms", "loop_s", "path_error_max", "path_error_mean",
    "input_violation_max", "ratio_to_ipopt", "feedback_median_ms", "feedback_p95_ms", "preparation_median_ms",
    "status_counts",
}


@pytest.mark.slow
def test_bench_writes_json_rows_table_and_figure(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["bench", "--out", str(out), "--horizons", "5", "--rounds", "1", "--backends", "rti", "--interpreted", "--quiet"]
    assert main(argv) == 0
    rows = json.loads(out.read_text())
    # IPOPT: the baseline; rti-sens: rti with the sensitivity feedback, beside the QP feedback
    assert [(r["backend"], r["horizon"]) for r in rows] == [("ipopt", 5), ("rti", 5), ("rti-sens", 5)]
    for r in rows:
        assert BENCH_KEYS <= set(r)
        assert r["median_ms"] <= r["p95_ms"] <= r["max_ms"]
        assert r["input_violation_max"] <= 1e-6
    assert rows[0]["ratio_to_ipopt"] == 1.0
    assert rows[0]["preparation_median_ms"] > 0 and rows[1]["preparation_median_ms"] > 0  # shift (+ linearization)
    assert rows[1]["feedback_median_ms"] > 0
    for r in rows:  # prep + feedback per step, both >= 0: its median is at least each phase's
        assert max(r["preparation_median_ms"], r["feedback_median_ms"]) <= r["prep_plus_feedback_median_ms"]
    printed = capsys.readouterr().out
    assert "x ipopt" in printed and "rti-sens" in printed and "prep+fb" in printed
    png = out.with_suffix(".png").read_bytes()
    assert png[:4] == b"\x89PNG"


def test_bench_rejects_unknown_backends(tmp_path, capsys):
    assert main(["bench", "--out", str(tmp_path / "b.json"), "--backends", "acados", "--quiet"]) == 2
    assert "backends" in capsys.readouterr().err


def test_plot_benchmark_needs_rows():
    from mpfc.bench import plot_benchmark

    with pytest.raises(ValueError, match="rows"):
        plot_benchmark([])
