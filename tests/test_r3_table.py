"""benchmarks/r3_table.py: the R3 rows of the reliability table from a stress run's journal (runs.jsonl)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "r3_table.py"


@pytest.fixture(scope="module")
def r3():
    spec = importlib.util.spec_from_file_location("r3_table", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _journal(d: Path, seeds: dict[int, dict]) -> None:
    lines = [json.dumps({"key": json.dumps(["_r3_run", "robot", "ipopt", s, 15.0]), "result": r}) for s, r in seeds.items()]
    lines.append(json.dumps({"key": json.dumps(["_r2_run", "robot", "ipopt", "near", [0, 0, 0], 30.0]), "result": {}}))
    (d / "runs.jsonl").write_text("\n".join(lines) + '\n{"key": "cut sh')  # a killed run's last line


def _rec(delay: int, err: float, reached: bool, silent: int = 0, violations: int = 0) -> dict:
    return {"crash": None, "reached": reached, "path_error_max": err, "silent": silent, "violations": violations,
            "delay": delay, "gain": [1.0, 1.0]}


def test_the_row_is_the_prefix_up_to_the_first_gap(r3, tmp_path):
    _journal(tmp_path, {0: _rec(0, 0.1, True), 2: _rec(0, 0.3, False, 0, 5), 1: _rec(1, 0.2, False),
                        4: _rec(0, 9.0, True)})  # seed 3 is missing: seed 4 is not in the row
    runs = r3.prefix(tmp_path)
    assert [r["path_error_max"] for r in runs] == [0.1, 0.2, 0.3]
    row = r3.row("robot", "ipopt", "m", runs, 1000, "HEAD")
    assert row == ("| robot | ipopt | **3** of 1,000 | 0 | **0** of 5 | 1 | 0.2 / 0.29 / 0.3 m | "
                   "1/2, 0.2 / 0.29 / 0.3 m | 0/1, 0.2 / 0.2 / 0.2 m | HEAD |")


def test_a_complete_row_and_a_crash(r3, tmp_path):
    recs = {i: _rec(i % 2, 0.01 * (i + 1), True) for i in range(4)}
    recs[1] = {"crash": "RuntimeError: boom"}
    _journal(tmp_path, recs)
    row = r3.row("xy table", "rti", "cm", r3.prefix(tmp_path), 4, "")
    assert row.startswith("| xy table | rti | **4** | 1 | **0** of 0 | 3 | ")


def test_an_empty_journal_exits_2_naming_the_argument(r3, tmp_path, capsys):
    (tmp_path / "runs.jsonl").write_text("")
    assert r3.main([f"robot:ipopt:m:{tmp_path}"]) == 2
    assert capsys.readouterr().err.startswith("rows: expected a journal with R3 loops in")
