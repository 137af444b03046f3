"""Functions a reader can hold: none in src/mpfc is over MAX_LINES lines, except those listed with a reason.

A function's length runs from its ``def`` line to its last line, docstring included
(methods and nested functions count on their own). Over about 100 lines a function is
usually several steps that want names. An entry of ALLOWED that is no longer too long
fails too, so that the list only ever shrinks.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "mpfc"
MAX_LINES = 100

#: "path/in/mpfc.py:qualified.name" -> why it is still longer than MAX_LINES.
ALLOWED = {
    "analysis/plot.py:plot_comparison": "one figure's panels drawn in sequence; a helper per panel is the split",
    "cli/commands.py:build_parser": "every subcommand's arguments in one function: one builder per command is the split",
}


def _lengths(root: Path = SRC) -> dict[str, int]:
    """Every function's length under ``root`` by "path:qualified.name"."""
    out: dict[str, int] = {}
    for file in sorted(root.rglob("*.py")):
        rel = file.relative_to(root).as_posix()

        def visit(node: ast.AST, prefix: str, rel: str = rel) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    name = f"{prefix}{child.name}"
                    if not isinstance(child, ast.ClassDef):
                        assert child.end_lineno is not None
                        out[f"{rel}:{name}"] = child.end_lineno - child.lineno + 1
                    visit(child, f"{name}.")
                else:
                    visit(child, prefix)

        visit(ast.parse(file.read_text(encoding="utf-8")), "")
    return out


def test_the_lengths_are_measured(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(
        "import os\n"
        "def three(a):\n"
        '    """Doc."""\n'
        "    return a\n"
        "class K:\n"
        "    @property\n"
        "    def p(self):\n"
        "        def inner():\n"
        "            return 1\n"
        "        return inner()\n"
        "if os.name:\n"
        "    def under_if(): pass\n"
    )
    assert _lengths(tmp_path) == {"pkg/m.py:three": 3, "pkg/m.py:K.p": 4, "pkg/m.py:K.p.inner": 2,
                                  "pkg/m.py:under_if": 1}
    assert len(_lengths()) > 500  # the package itself is read (about 900 functions)


def test_no_function_is_over_the_limit_unless_allowed():
    lengths = _lengths()
    over = {k: n for k, n in lengths.items() if n > MAX_LINES}
    new = {k: n for k, n in over.items() if k not in ALLOWED}
    assert not new, f"functions over {MAX_LINES} lines: {new}; split them into named steps"
    shrunk = {k: lengths.get(k) for k in ALLOWED if k not in over}
    assert not shrunk, f"no longer over {MAX_LINES} lines (or gone), remove them from ALLOWED: {shrunk}"
    assert all(reason.strip() for reason in ALLOWED.values())
