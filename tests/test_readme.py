"""The README's Python examples run as written (the first-use example and the back-end lines)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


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


@pytest.mark.parametrize("heading", ["## Documentation", "## The paper's robot", "## Solver back-ends", "## Performance",
                                     "## Paths", "## Problem files", "## Stability"])
def test_sections_exist(heading):
    assert heading in README


def test_readme_starts_with_the_two_commands():
    first_block = README.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert first_block[0].startswith("make demo") and first_block[1].startswith("make test")


def test_readme_links_to_the_docs_pages_and_they_exist():
    root = Path(__file__).resolve().parent.parent
    links = re.findall(r"\]\(([^)#]+)\)", README)
    local = [link for link in links if not link.startswith(("http://", "https://"))]
    assert not [link for link in local if not (root / link).exists()], local
    # every guide and the getting-started and concepts pages are linked
    pages = {f"docs/guides/{p.name}" for p in (root / "docs" / "guides").glob("*.md")}
    assert pages | {"docs/getting_started.md", "docs/concepts.md"} <= set(local)
