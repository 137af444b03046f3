"""README, docs, sources, tests and benchmark scripts speak of the project, not of how it was made.

A measurement's date, machine and load, and the code it ran on, belong with the measurement
(``benchmarks/results/*.json``, which may carry a commit), not in the text a user reads:
commit hashes, load-average readings, issue numbers and the tags of work units go stale the
day they are written and say nothing about what the code does. This test searches every
tracked text file of those places for them.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PLACES = ("README.md", "docs", "src", "tests", "benchmarks", "examples", "Makefile", "pyproject.toml")
EXEMPT = re.compile(r"^benchmarks/results/[^/]+\.json$|^tests/test_provenance\.py$")
GENERATED = ("docs/_build/", "docs/_generated/", "docs/api/", "docs/auto_gallery/")
TEXT = {".py", ".md", ".rst", ".txt", ".toml", ".c", ".h", ".cfg", ".ini", ".csv", ".json", ".in", ""}

PATTERNS = {
    # 7 to 40 hex digits with a letter and a digit among them, not part of a longer word or number
    "commit hash": re.compile(r"(?<![\w./#-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}(?![\w-])"),
    "load reading": re.compile(r"\bload(?:\s+average)?s?\s+(?:of\s+|at\s+|was\s+|is\s+)?~?[0-9]+(?:\.[0-9]+)?\b", re.I),
    "issue number": re.compile(r"\bissues?\s*#?[0-9]+\b|(?<![\w&])#[0-9]+'s\b|\b(?:PR|pull request)\s*#?[0-9]+"
                               r"|\b(?:see|in|from|by|of|for|since|after|before|with)\s+#[0-9]+\b"
                               r"|\bthe issue(?:'s| that)", re.I),
    "work-unit tag": re.compile(r"(?<![\w\])])\((?:i|s)[0-9]{1,2}(?:\)| [0-9a-f]{7}|, (?:quiet|loaded))|\bthe (?:i|s)[0-9]{1,2} (?:full tier|run|work|branch)"
                                r"|\bsession\s+[0-9]+\b|\b(?:this|last|previous|next|the) session\b|\bsession's\b"
                                r"|\bmeasured on main\b|\bthis stop\b|\b(?:this|that|which|one) sitting\b", re.I),
}


def _files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "--", *PLACES], cwd=ROOT, capture_output=True, text=True, check=True)
        names = out.stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):  # not a checkout (an unpacked sdist): every file there
        names = [str(p.relative_to(ROOT)) for place in PLACES for p in (ROOT / place).rglob("*") if p.is_file()]
        names += [p for p in PLACES if (ROOT / p).is_file()]
    return sorted(n for n in names if (ROOT / n).is_file() and not EXEMPT.search(n) and not n.startswith(GENERATED)
                  and (Path(n).suffix in TEXT or Path(n).name == "Makefile"))


def findings(text: str) -> list[tuple[str, int, str]]:
    """(what, line number, the match) of every provenance mark in ``text``."""
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        for what, pattern in PATTERNS.items():
            found += [(what, number, m.group(0)) for m in pattern.finditer(line)]
    return found


def test_the_searched_places_are_there():
    files = _files()
    assert "README.md" in files
    for place in ("docs/", "src/mpfc/", "tests/", "benchmarks/"):
        assert any(f.startswith(place) for f in files), place


@pytest.mark.parametrize("text, what", [
    ("measured on main 4bf1c80 against 99f13d1", "commit hash"),
    ("(load 4.9-5.5, a nice-19 job beside it)", "load reading"),
    ("at load average 3.7", "load reading"),
    ("the lean feedback (issue 11)", "issue number"),
    ("with #13's in-place calls", "issue number"),
    ("(i11 78c969b, on main)", "work-unit tag"),
    ("from the s4 full tier", "work-unit tag"),
    ("bf99fbb (s5, quiet)", "work-unit tag"),
    ("the session's starting main", "work-unit tag"),
])
def test_each_kind_of_mark_is_found(text, what):
    assert what in {f[0] for f in findings(text)}, findings(text)


@pytest.mark.parametrize("text", [
    "x = s0.u_pred[1]  # the plan, one step on", "colour #1f77b4", "0x7ff8000000000000", "a 1e-12 tolerance",
    "mpfc.deploy.load(dir)", "The load average is printed with every row.", "track #1 (measured)",
    "i99 = (long)(0.99 * (double)(n - 1) + 0.5);", "@pytest.fixture(scope=\"session\")", "sha256 of 64 bytes",
])
def test_ordinary_text_is_not_a_mark(text):
    assert not findings(text)


def test_no_commit_hashes_load_readings_issue_numbers_or_work_unit_tags():
    found = []
    for name in _files():
        text = (ROOT / name).read_text(errors="replace")
        found += [f"{name}:{line}: {what}: {match!r}" for what, line, match in findings(text)]
    assert not found, "provenance in the project's text (it belongs in benchmarks/results/*.json):\n" + "\n".join(found[:40])
