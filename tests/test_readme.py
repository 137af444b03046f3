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


@pytest.mark.parametrize("heading", ["## The paper's robot", "## Solver back-ends", "## Performance", "## Paths",
                                     "## Problem files", "## Stability"])
def test_sections_exist(heading):
    assert heading in README
