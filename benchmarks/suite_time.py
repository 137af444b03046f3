"""What the test suite costs: CPU seconds per test file, and the wall time of the full suite, of
the fast tier and of the baseline tests run alone, on the two workers ``make test`` uses.

Usage::

    python benchmarks/suite_time.py [--sets full,baseline,fast] [--out benchmarks/results/suite_time.json]
    python benchmarks/suite_time.py --baseline-from REV     # write benchmarks/suite_baseline.txt once

The suite's time budget is set against a fixed set of tests, the baseline: the test ids listed in
``benchmarks/suite_baseline.txt`` (``--baseline-from REV`` collects them from a git revision).
A current test descends from a baseline test when its id is the same; of a baseline test function
whose ids changed (its parameters were renamed, or it moved to another file), the current ids of
that function count, at most as many as the function had in the baseline. Baseline tests whose
function no longer exists count as gone (their replacements test newer behaviour).

Each set runs as ``pytest -n 2 --dist loadscope -p no:cacheprovider --cpu-json FILE`` (the
``--cpu-json`` option of tests/conftest.py: the CPU seconds, user + system, of the test process
and the child processes it waited for, per test; and each worker's whole process). The load is
other people's business on a shared machine, so CPU seconds are the figure to compare; the wall a
quiet machine would take is estimated from the CPU seconds per file (:func:`quiet_wall`: half the
total plus the tail that whole files leave). ``--from NAME=FILE`` reuses a ``--cpu-json`` file
of an earlier run instead of running the set NAME again.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BASELINE = ROOT / "benchmarks" / "suite_baseline.txt"
PYTEST = [sys.executable, "-m", "pytest", "-n", "2", "--dist", "loadscope", "-p", "no:cacheprovider", "-q"]
SETS = {"full": [], "fast": ["-m", "not slow"], "baseline": None}  # baseline: the descendant ids


def collect(tree: Path, *args: str) -> list[str]:
    """The test ids ``pytest --collect-only`` finds in ``tree`` (with its own ``src`` first on the path)."""
    env = {**os.environ, "PYTHONPATH": str(tree / "src"), "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *args],
                         cwd=tree, env=env, capture_output=True, text=True, check=False).stdout
    return [line.strip() for line in out.splitlines() if "::" in line and not line.startswith(" ")]


def baseline_from(rev: str) -> list[str]:
    """The test ids of git revision ``rev`` (its tree exported to a temporary directory)."""
    with tempfile.TemporaryDirectory(prefix="suite_baseline_") as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        return collect(Path(tmp))


def _split(test_id: str) -> tuple[str, str]:
    """(file, function) of a test id."""
    path, rest = test_id.split("::", 1)
    return path, rest.split("[", 1)[0]


def descendants(baseline: list[str], current: list[str]) -> dict[str, Any]:
    """The current ids that descend from the baseline's (the rule in the module docstring)."""
    now = set(current)
    by_function: dict[tuple[str, str], list[str]] = defaultdict(list)
    by_name: dict[str, list[str]] = defaultdict(list)
    for test_id in current:
        by_function[_split(test_id)].append(test_id)
        by_name[_split(test_id)[1]].append(test_id)
    same = [t for t in baseline if t in now]
    changed: dict[tuple[str, str], int] = defaultdict(int)
    gone = []
    for test_id in baseline:
        if test_id in now:
            continue
        key = _split(test_id)
        if key in by_function or by_name.get(key[1]):
            changed[key] += 1
        else:
            gone.append(test_id)
    taken = set(same)
    renamed = []
    for key, count in changed.items():
        candidates = by_function.get(key) or by_name[key[1]]
        fresh = [t for t in candidates if t not in taken][:count]
        renamed += fresh
        taken.update(fresh)
    return {"same": same, "renamed": renamed, "gone": gone, "ids": [t for t in current if t in taken]}


def run_set(name: str, ids: list[str], workdir: Path) -> dict[str, Any]:
    """Run one set of tests on two workers; its ``--cpu-json`` record with the load around it."""
    out = workdir / f"{name}.json"
    args = list(SETS[name] or [])
    if SETS[name] is None:
        listing = workdir / f"{name}_ids.txt"
        listing.write_text("\n".join(ids) + "\n")
        args = [f"@{listing}"]
    proc = subprocess.run([*PYTEST, "--cpu-json", str(out), *args], cwd=ROOT, check=False,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    record = json.loads(out.read_text())
    record["returncode"] = proc.returncode
    return record


def quiet_wall(tests: dict[str, float], workers: int = 2) -> float:
    """The wall of ``tests`` on ``workers`` idle cores: ``--dist loadscope`` hands out whole files,
    the longest first (tests/conftest.py), so the estimate is that schedule's makespan of the files'
    CPU seconds (longest processing time first; the tail is the imbalance it leaves)."""
    per_file: dict[str, float] = defaultdict(float)
    for test_id, seconds in tests.items():
        per_file[test_id.split("::")[0]] += seconds
    loads = [0.0] * workers
    for seconds in sorted(per_file.values(), reverse=True):
        loads[loads.index(min(loads))] += seconds
    return max(loads)


def _row(name: str, record: dict[str, Any], subset: set[str] | None = None) -> list[Any]:
    """One set's row; the quiet wall adds each worker's share of the CPU seconds outside the tests
    (start-up and collection) to the schedule of the tests' own."""
    tests = record["tests"] if subset is None else {k: v for k, v in record["tests"].items() if k in subset}
    workers = record["worker_cpu_seconds"]
    outside = max(0.0, sum(workers.values()) - record["tests_cpu_seconds"]) / len(workers)
    load = f"{record.get('load_start', 0.0):.1f} / {record.get('load_end', 0.0):.1f}" if subset is None else ""
    return [name, len(tests), round(sum(tests.values()), 1), round(sum(workers.values()), 1) if subset is None else None,
            round(quiet_wall(tests) + outside, 1), round(record["wall_seconds"], 1) if subset is None else None, load]


def report(runs: dict[str, dict[str, Any]], lineage: dict[str, Any], command: str) -> dict[str, Any]:
    """The results file: the sets' totals and the full suite's CPU seconds per file."""
    import casadi

    import mpfc

    subset = set(lineage["ids"])
    full = runs["full"]
    per_file: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0, 0.0])
    for test_id, seconds in full["tests"].items():
        row = per_file[test_id.split("::")[0]]
        row[0] += 1
        row[1] += seconds
        if test_id in subset:
            row[2] += 1
            row[3] += seconds
    files = sorted(per_file.items(), key=lambda kv: -kv[1][1])
    totals = [_row("full suite", full), _row("baseline tests within the full run", full, subset),
              _row("fast tier within the full run", full, set(lineage["fast"]))]
    totals += [_row(f"{name}, run alone", runs[name]) for name in ("baseline", "fast") if name in runs]
    return {
        "title": "The test suite's CPU time and wall",
        "summary": (f"{len(lineage['ids'])} of today's tests descend from the {lineage['baseline']} tests of the "
                    f"baseline ({len(lineage['same'])} with the same id, {len(lineage['renamed'])} with renamed "
                    f"parameters or files; {len(lineage['gone'])} replaced). Each set ran as pytest -n 2 --dist "
                    "loadscope on a shared machine (its load at the start and end of each set is in the table); CPU seconds are user + system of the "
                    "tests and of the child processes they waited for; the quiet wall is estimated from them."),
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()} {_cpu_model()}, {os.cpu_count()} cores (a shared machine)",
        "command": command,
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version(),
                     "pytest": _version("pytest"), "pytest-xdist": _version("xdist")},
        "tables": [
            {"title": "The sets of tests",
             "columns": [{"name": "set"}, {"name": "tests", "format": "d"}, {"name": "CPU s (tests)", "format": ".1f"},
                         {"name": "CPU s (workers)", "format": ".1f"},
                         {"name": "quiet wall s (estimated)", "format": ".1f"},
                         {"name": "wall s (measured)", "format": ".1f"}, {"name": "load at start / end"}],
             "rows": totals,
             "note": "CPU s (tests): the tests' own CPU seconds, fixtures included; CPU s (workers): each "
                     "worker's whole process, collection included. Quiet wall: the files' CPU seconds scheduled "
                     "longest first on two idle cores, plus each worker's start-up and collection. The baseline row within the full run sums those tests' "
                     "CPU seconds there."},
            {"title": "CPU seconds per test file (full suite)",
             "columns": [{"name": "file"}, {"name": "tests", "format": "d"}, {"name": "CPU s", "format": ".1f"},
                         {"name": "baseline tests", "format": "d"}, {"name": "baseline CPU s", "format": ".1f"}],
             "rows": [[f, n, round(s, 1), bn, round(bs, 1)] for f, (n, s, bn, bs) in files]},
        ],
        "baseline_ids": {"gone": lineage["gone"]},
    }


def _cpu_model() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "")


def _version(module: str) -> str:
    from importlib.metadata import version

    return version({"xdist": "pytest-xdist"}.get(module, module))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", default="full,baseline,fast", help="which sets to run: full, baseline, fast")
    ap.add_argument("--from", dest="reuse", action="append", default=[], metavar="NAME=FILE",
                    help="take set NAME from an earlier run's --cpu-json FILE")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "suite_time.json"))
    ap.add_argument("--baseline-from", metavar="REV", help="write the baseline's ids from git revision REV and stop")
    a = ap.parse_args()
    if a.baseline_from:
        ids = baseline_from(a.baseline_from)
        BASELINE.write_text("# The baseline of benchmarks/suite_time.py: one test id a line.\n" + "\n".join(ids) + "\n")
        print(f"{len(ids)} ids -> {BASELINE}")
        return
    baseline = [line for line in BASELINE.read_text().splitlines() if line and not line.startswith("#")]
    lineage = {**descendants(baseline, collect(ROOT)), "baseline": len(baseline), "fast": collect(ROOT, *SETS["fast"])}
    print(f"baseline {len(baseline)}: {len(lineage['same'])} same, {len(lineage['renamed'])} renamed, "
          f"{len(lineage['gone'])} gone -> {len(lineage['ids'])} current ids", flush=True)
    runs = {name: json.loads(Path(path).read_text()) for name, path in (r.split("=", 1) for r in a.reuse)}
    if "full" not in runs and "full" not in a.sets.split(","):
        ap.error(f"--sets: expected full among the sets (the per-file table is the full run's) or --from "
                 f"full=FILE, got {a.sets!r}")
    records = Path(tempfile.mkdtemp(prefix="suite_time_"))  # kept: each set's --cpu-json, for --from
    for name in a.sets.split(","):
        if name not in runs:
            runs[name] = run_set(name, lineage["ids"], records)
            print(f"{name}: {records / name}.json", flush=True)
    command = "python " + shlex.join(["benchmarks/suite_time.py", "--sets", a.sets])
    doc = report(runs, lineage, command)
    Path(a.out).write_text(json.dumps(doc, indent=1) + "\n")
    for row in doc["tables"][0]["rows"]:
        print(row)


if __name__ == "__main__":
    main()
