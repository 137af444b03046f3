"""R6: malformed problem files exit with status 2 and one snapshot-tested line naming the key.

The cases are :data:`mpfc.stress.malformed.CASES` (more than 60 edits of one valid file).
Regenerate the snapshot after an intended message change with
``MPFC_UPDATE_SNAPSHOTS=1 pytest tests/test_malformed_files.py``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from mpfc.cli import main
from mpfc.stress.malformed import BASE, CASES, case_text

SNAPSHOT = Path(__file__).parent / "snapshots" / "r6_messages.txt"
LINE = re.compile(r"^mpfc run: error: (?P<key>[A-Za-z_][\w.\[\]]*): (?P<rest>.*)$")


def _message(tmp_path: Path, capsys, name: str, text: str, *extra: str) -> tuple[int, str]:
    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    code = main(["run", str(f), "--check", *extra])
    err = capsys.readouterr().err
    return code, err.replace(str(f), "<FILE>")


def test_the_base_file_is_valid(tmp_path, capsys):
    code, err = _message(tmp_path, capsys, "base", BASE)
    assert code == 0, err


def test_there_are_at_least_60_distinct_cases():
    assert len(CASES) >= 60
    assert len({c.name for c in CASES}) == len(CASES)
    assert len({case_text(c) for c in CASES}) == len(CASES)


@pytest.mark.slow
def test_every_case_exits_2_with_one_line_naming_the_key_and_matches_the_snapshot(tmp_path, capsys):
    got: dict[str, str] = {}
    for case in CASES:
        code, err = _message(tmp_path, capsys, case.name, case_text(case))
        assert code == 2, (case.name, err)
        assert err.endswith("\n") and err.count("\n") == 1, (case.name, err)  # one line, no traceback
        assert "Traceback" not in err
        m = LINE.match(err.rstrip("\n"))
        assert m, (case.name, err)
        assert m["key"].startswith(case.key), (case.name, case.key, err)
        assert "expected" in m["rest"] and "got" in m["rest"], (case.name, err)
        got[case.name] = err.rstrip("\n")
    text = "".join(f"{name}\t{msg}\n" for name, msg in got.items())
    if os.environ.get("MPFC_UPDATE_SNAPSHOTS"):
        SNAPSHOT.write_text(text)
    want = dict(line.split("\t", 1) for line in SNAPSHOT.read_text().splitlines())
    assert got == want


def test_absurd_horizon_is_rejected_by_check(tmp_path, capsys):
    # `mpfc run --check` accepted a horizon of 10^8 before the limit
    code, err = _message(tmp_path, capsys, "big", BASE.replace("horizon = 8", "horizon = 100000000"))
    assert code == 2 and "controller.horizon: expected an integer in 1..10000, got 100000000" in err


def test_debug_shows_the_traceback(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(BASE.replace("dt = 0.1", "dt = -0.1"))
    from mpfc.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="controller.dt"):
        main(["run", str(f), "--check", "--debug"])
    with pytest.raises(ConfigurationError, match="controller.dt"):
        main(["--debug", "run", str(f), "--check"])


def test_an_internal_error_is_one_line_with_status_3(tmp_path, capsys, monkeypatch):
    from mpfc.files import problem_file as config

    def boom(_file):
        raise KeyError("boom")

    monkeypatch.setattr(config, "load", boom)
    f = tmp_path / "ok.toml"
    f.write_text(BASE)
    assert main(["run", str(f), "--check"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: KeyError" in err and "--debug" in err
