"""The solver layer's structure: one registry, and imports that go one way (no cycle)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import mpfc
from mpfc.solvers import BACKENDS, Backend, backend_class, layout_of, register

SOLVERS = Path(mpfc.__file__).parent / "solvers"


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module imported, inside a function?) for every import statement of a module."""
    tree = ast.parse(path.read_text())
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.ImportFrom):
                found.append(("." * child.level + (child.module or ""), in_function))
            elif isinstance(child, ast.Import):
                found.extend((a.name, in_function) for a in child.names)
            visit(child, nested)

    visit(tree, False)
    return found


@pytest.mark.parametrize("path", sorted(SOLVERS.glob("*.py")), ids=lambda p: p.name)
def test_the_solver_layer_never_imports_the_controller_and_imports_nothing_lazily(path):
    """Regression: backends.py imported SolverOptions/SolverStatus from the controller inside functions."""
    for module, in_function in _imports(path):
        assert "controller" not in module, (path.name, module)
        assert not (in_function and module.startswith((".", "mpfc"))), (path.name, module)


def test_one_registry_names_each_backend_once_with_its_layout():
    assert BACKENDS == ("ipopt", "fatrop", "sqp", "riccati", "rti")
    for name in BACKENDS:
        cls = backend_class(name)
        assert issubclass(cls, Backend) and cls.name == name
        assert layout_of(name) == cls.layout
    with pytest.raises(mpfc.ConfigurationError, match=r"backend: expected one of \['ipopt'"):
        layout_of("acados")
    with pytest.raises(mpfc.ConfigurationError, match="backend"):
        mpfc.SolverOptions(backend=["ipopt"])  # type: ignore[arg-type]


def test_a_name_cannot_be_registered_twice():
    class Again(Backend):
        name = "ipopt"
        layout = "constraint"

    with pytest.raises(ValueError, match="registered twice"):
        register(Again)
    assert backend_class("ipopt").__name__ == "IpoptBackend"
