"""The measurement files under benchmarks/results: each says when, where, with what and how, and holds its data.

The docs pages render their tables and figures from these files (``docs/_ext/mpfc_docs.py``);
``tests/test_docs.py`` checks that the built pages show the files' numbers.
"""

from __future__ import annotations

import functools
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
FILES = sorted(RESULTS.glob("*.json"))
sys.path.insert(0, str(ROOT / "docs" / "_ext"))
import mpfc_docs  # noqa: E402  (the docs' own renderer, a plain module)


def test_there_is_a_file_per_measurement_set():
    names = {f.stem for f in FILES}
    assert {"performance", "robot_paper", "reliability_full_tier", "study_throughput", "deploy_c_timings",
            "error_models", "build_times", "feedback_time"} <= names


@functools.cache
def _commands() -> set[str]:
    """The subcommands ``mpfc --help`` lists."""
    out = subprocess.run([str(Path(sys.executable).parent / "mpfc"), "--help"], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    return set(re.findall(r"^    (\w+)\s", out, flags=re.M))


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_each_file_says_when_where_with_what_and_how(path):
    doc = json.loads(path.read_text())
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}", doc["date"]), doc["date"]
    assert isinstance(doc["machine"], str) and len(doc["machine"]) > 5
    assert set(doc["versions"]) >= {"mpfc", "casadi", "python"}
    assert all(re.fullmatch(r"\d+\.\d+(\.\d+)?", doc["versions"][k]) for k in ("mpfc", "casadi", "python"))
    assert doc["title"] and doc["summary"]
    # the command is one a reader can run: an mpfc command that exists, or a script that exists
    command = doc["command"]
    scripts = re.findall(r"python (benchmarks/\w+\.py)", command)
    commands = re.findall(r"(?:^|&& |\) )mpfc (\w+)", command)
    assert scripts or commands, command
    assert all((ROOT / s).is_file() for s in scripts), scripts
    assert all(c in _commands() for c in commands), commands
    mpfc_docs.check_result(path.name, doc)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_each_table_is_rectangular_and_its_formats_print_its_numbers(path):
    doc = json.loads(path.read_text())
    for table in doc.get("tables", []):
        width = len(table["columns"])
        assert width >= 2 and table["rows"], table["title"]
        for row in table["rows"]:
            assert len(row) == width, (table["title"], row)
            for col, value in zip(table["columns"], row, strict=True):
                text = mpfc_docs.format_cell(value, col.get("format"))
                assert text or value in ("", None), (table["title"], col, value)


def test_the_performance_file_has_every_back_end_at_every_horizon():
    rows = json.loads((RESULTS / "performance.json").read_text())["rows"]
    backends = {r["backend"] for r in rows}
    horizons = {r["horizon"] for r in rows}
    assert {"ipopt", "fatrop", "sqp", "riccati", "rti", "rti-sens"} <= backends
    assert {10, 20, 40, 80} <= horizons
    assert {(r["backend"], r["horizon"]) for r in rows} == {(b, n) for b in backends for n in horizons}
    for r in rows:
        assert r["median_ms"] > 0 and r["feedback_median_ms"] > 0 and r["path_error_max"] > 0
        statuses = {k: v for k, v in r["status_counts"].items() if k != "fallback"}
        assert sum(statuses.values()) == r["rounds"] * r["steps_per_round"], r["status_counts"]


def test_a_file_without_its_fields_is_refused_by_name():
    good = json.loads((RESULTS / "robot_paper.json").read_text())
    mpfc_docs.check_result("robot_paper.json", good)
    with pytest.raises(ValueError, match=r"bad.json: expected the fields .* missing \['machine'\]"):
        mpfc_docs.check_result("bad.json", {k: v for k, v in good.items() if k != "machine"})
    with pytest.raises(ValueError, match=r"bad.json.versions: expected \['mpfc', 'casadi', 'python'\]"):
        mpfc_docs.check_result("bad.json", {**good, "versions": {"mpfc": "0.2.0"}})
    with pytest.raises(ValueError, match=r"bad.json: expected 'tables' or 'rows'"):
        mpfc_docs.check_result("bad.json", {k: v for k, v in good.items() if k != "tables"})
    short = {**good, "tables": [{**good["tables"][0], "rows": [["metric only"]]}]}
    with pytest.raises(ValueError, match=r"bad.json.tables\[0\].rows\[0\]: expected 3 cells"):
        mpfc_docs.check_result("bad.json", short)


def test_command_line_options_in_prose_stay_pasteable():
    # outside a literal docutils would print "--horizons" with an en dash
    assert mpfc_docs.prose("run with --horizons 20 80") == "run with `--horizons` 20 80"
    assert mpfc_docs.prose("`mpfc bench --horizons 20` as is") == "`mpfc bench --horizons 20` as is"
    assert mpfc_docs.format_cell(0.0002521857951601945) == "0.000252"
    assert mpfc_docs.format_cell(0.1054) == "0.1054"
    assert mpfc_docs.format_cell(1.0, ".3f") == "1.000"
    assert mpfc_docs.format_cell(True) == "yes"


def test_every_file_is_shown_on_a_docs_page():
    pages = " ".join(p.read_text() for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts)
    unshown = [f.stem for f in FILES if f"_generated/results/{f.stem}.txt" not in pages]
    assert not unshown, f"results files no docs page includes: {unshown}"
