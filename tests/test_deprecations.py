"""Versions users can follow: one version number, a changelog whose newest release is that
number, and every import path that moved still working, with a DeprecationWarning that names
its new place.

The old paths are imported by a script in a fresh interpreter, one import per line, under
Python's default warning filters: what a user's script sees (a warning that points at a
library's own frame instead of the import line would be hidden by those filters).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import mpfc
from mpfc._moved import MOVED

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
CHANGELOG = ROOT / "CHANGELOG.md"
ROOT_NAMES: dict[str, tuple[str, str | None]] = mpfc._OLD_ROOT_NAMES
RELEASE = re.compile(r"^## \[(\d+)\.(\d+)\.(\d+)\] - \d{4}-\d{2}-\d{2}$", re.MULTILINE)


def _releases(text: str) -> list[tuple[int, int, int]]:
    return [(int(a), int(b), int(c)) for a, b, c in RELEASE.findall(text)]


def test_the_changelogs_newest_release_is_the_packages_version():
    releases = _releases(CHANGELOG.read_text())
    assert releases, "CHANGELOG.md: expected headings '## [X.Y.Z] - YYYY-MM-DD', got none"
    assert ".".join(map(str, releases[0])) == mpfc.__version__


def test_the_changelog_lists_its_releases_newest_first_once_each():
    releases = _releases(CHANGELOG.read_text())
    assert releases == sorted(set(releases), reverse=True)


def test_the_release_pattern_reads_keep_a_changelog_headings():
    text = "# Changelog\n\n## [Unreleased]\n\n## [0.10.0] - 2027-01-02\n\n## [0.9.1] - 2026-12-31\n"
    assert _releases(text) == [(0, 10, 0), (0, 9, 1)]
    assert _releases("## 0.2.0\n## [0.2] - 2026-12-24\n") == []


def test_the_changelog_names_every_moved_path_and_its_new_place():
    text = CHANGELOG.read_text()
    missing = [f"{old} -> {new}" for old, new in MOVED.items() if f"| `{old}` | `{new}` |" not in text]
    assert missing == []
    assert [name for name in ROOT_NAMES if f"`mpfc.{name}`" not in text] == []
    assert "`mpfc.deploy.export(controller, dir" in text  # what replaces Controller.export


def test_pyproject_reads_the_version_from_the_package():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "mpfc._version.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", mpfc.__version__)


def _script() -> tuple[str, dict[str, int]]:
    """A script that names every old path on a line of its own, and the line of each
    (``mpfc.X`` for a root name read as an attribute, ``import mpfc.X`` for an import)."""
    lines = ["import importlib, json, sys", "import mpfc"]
    where: dict[str, int] = {}
    for name in ROOT_NAMES:  # attributes first: an import of mpfc.X below sets the attribute X
        lines.append(f"mpfc.{name}")
        where[lines[-1]] = len(lines)
    for old in MOVED:
        lines.append(f"import {old}")
        where[lines[-1]] = len(lines)
    lines += [
        "from mpfc._moved import MOVED",
        "same = {old: sys.modules[old] is importlib.import_module(new) for old, new in MOVED.items()}",
        "print(json.dumps(same))",
    ]
    return "\n".join(lines) + "\n", where


@pytest.fixture(scope="module")
def old_paths(tmp_path_factory) -> dict[str, object]:
    """Run the script once: its stderr (the warnings as shown), the line of each name, and
    whether each old module is the new one."""
    tmp = tmp_path_factory.mktemp("old_paths")
    text, where = _script()
    script = tmp / "user_script.py"
    script.write_text(text)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    done = subprocess.run([sys.executable, str(script)], cwd=tmp, env=env, capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return {"stderr": done.stderr, "where": where, "same": json.loads(done.stdout), "script": str(script)}


@pytest.mark.parametrize("old", list(MOVED))
def test_an_old_import_path_warns_at_the_import_and_is_the_module_at_its_new_place(old, old_paths):
    line = old_paths["where"][f"import {old}"]
    shown = f"{old_paths['script']}:{line}: DeprecationWarning: {old} has moved to {MOVED[old]}; import it from there"
    assert shown in old_paths["stderr"]
    assert old_paths["same"][old] is True


@pytest.mark.parametrize("name", list(ROOT_NAMES))
def test_an_old_root_name_warns_where_it_is_read(name, old_paths):
    module, attr = ROOT_NAMES[name]
    new = module if attr is None else f"{module}.{attr}"
    line = old_paths["where"][f"mpfc.{name}"]
    shown = f"{old_paths['script']}:{line}: DeprecationWarning: mpfc.{name} has moved to {new}; import it from there"
    assert shown in old_paths["stderr"]


def test_every_old_path_leads_to_a_module_that_exists():
    import importlib.util

    assert [new for new in MOVED.values() if importlib.util.find_spec(new) is None] == []
    assert not set(MOVED) & set(MOVED.values())  # no old path is also a new one
