"""The README is a front door: short, its examples run as written, its figures are the measurements'."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)
TOML = re.findall(r"```toml\n(.*?)```", README, flags=re.S)
RESULTS = ROOT / "benchmarks" / "results"


def test_the_first_use_example_runs_and_follows_the_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # it saves run.npz
    monkeypatch.setenv("MPFC_CACHE_DIR", str(tmp_path / "cache"))  # compiled code stays in tmp
    namespace: dict = {}
    exec(compile(BLOCKS[0], "README.md (first use)", "exec"), namespace)  # our own README
    result = namespace["result"]
    assert result.success
    assert result.path_error_max < 1e-3
    assert result.theta_monotone and result.time_to_end is not None
    assert (tmp_path / "run.npz").exists()
    # the back-end lines that follow use the same problem
    exec(compile(BLOCKS[1], "README.md (back-ends)", "exec"), namespace)
    controller = namespace["controller"]
    assert controller.options.backend == "rti"
    step = controller.step([-6.0, 0.2, 0.0])
    assert step.success


def test_the_problem_file_runs_with_mpfc_run(tmp_path):
    (problem := tmp_path / "sine.toml").write_text(TOML[0])
    env = dict(os.environ, MPFC_CACHE_DIR=str(tmp_path / "cache"), MPLBACKEND="Agg")
    cmd = [str(Path(sys.executable).parent / "mpfc"), "run", str(problem)]
    check = subprocess.run([*cmd, "--check"], capture_output=True, text=True, env=env, timeout=300)
    assert check.returncode == 0, check.stderr
    run = subprocess.run([*cmd, "--out", str(tmp_path / "out"), "--quiet"], capture_output=True, text=True, env=env,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    pf = summary["path_following"]
    assert pf["success"] and pf["theta_monotone"]
    assert pf["path_error_max"] < 1e-3  # measured 3.4e-4
    assert pf["time_to_end"] is not None
    # a wrong key is refused by name, exit status 2
    (bad := tmp_path / "bad.toml").write_text(TOML[0].replace("horizon = 20", "horizn = 20"))
    refused = subprocess.run([*cmd[:2], str(bad), "--check"], capture_output=True, text=True, env=env, timeout=300)
    assert refused.returncode == 2 and "horizn" in refused.stderr


def test_readme_is_short_and_starts_with_the_commands():
    assert len(README.splitlines()) <= 200
    first_block = README.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert [line.split()[1] for line in first_block] == ["demo", "test", "test-fast"]
    assert all(line.startswith("make ") for line in first_block)


def test_readme_links_to_the_docs_pages_and_they_exist():
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
    local = [link for link in links if not link.startswith(("http://", "https://"))]
    assert not [link for link in local if not (ROOT / link).exists()], local
    assert {"docs/getting_started.md", "docs/concepts.md", "docs/performance.md", "docs/measurements.md",
            "docs/index.md"} <= set(local)
    # the feature table links a guide in each of its rows
    rows = [line for line in README.splitlines() if line.startswith("| ") and "](docs/" in line]
    assert len(rows) >= 9
    assert all("docs/guides/" in row or "docs/performance.md" in row for row in rows)


def _results(name: str) -> dict:
    return json.loads((RESULTS / f"{name}.json").read_text())


def test_the_headline_performance_figures_are_the_measurements():
    rows = {(r["backend"], r["horizon"]): r for r in _results("performance")["rows"]}
    expected = [f"{rows['riccati', 20]['median_ms']:.3f} ms", f"{rows['ipopt', 20]['median_ms']:.3f} ms",
                f"{rows['rti-sens', 20]['feedback_median_ms']:.3f} ms"]
    text = " ".join(README.split())
    assert all(figure in text for figure in expected), expected
    assert "mpfc bench --out" in README


def test_the_headline_reliability_figures_are_the_measurements():
    tables = {t["title"]: t for t in _results("reliability_full_tier")["tables"]}
    r2 = tables["R2 random starts"]
    names = [c["name"] for c in r2["columns"]]
    row = next(r for r in r2["rows"] if r[0] == "robot" and r[1] == "riccati + approach")
    reached = row[names.index("feasible starts that reached the end")]
    assert reached in README
    r3 = tables["R3 perturbed plants"]
    names = [c["name"] for c in r3["columns"]]
    silent = [r[names.index("silent violations (of the true plant's, recounted)")] for r in r3["rows"]]
    plants = [r[names.index("plants")] for r in r3["rows"]]
    # "over 1,000 perturbed plants for each of three problems and three back-ends, none unreported"
    assert len({(r[0], r[1]) for r in r3["rows"]}) == 9 and set(plants) == {1000}
    assert all(s.startswith("0 of") for s in silent), silent
    assert "mpfc stress --full" in README
