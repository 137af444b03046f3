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


def test_a_back_ends_settings_are_refused_by_name_for_another_back_end():
    """Each back-end's own settings live in its record; a record changed for a back-end that
    does not read it is refused, naming the record, the changed fields and the back-end."""
    from mpfc.solvers import FatropSettings, IpoptSettings, RiccatiSettings, RtiSettings, SqpSettings

    for backend, record in (("ipopt", "rti"), ("rti", "sqp"), ("sqp", "riccati"), ("riccati", "ipopt"), ("ipopt", "fatrop")):
        changed = {"rti": RtiSettings(iterations=2), "sqp": SqpSettings(hessian="exact"),
                   "riccati": RiccatiSettings(ipm_iterations=7), "ipopt": IpoptSettings(mu_init=1e-3),
                   "fatrop": FatropSettings(mu_init=1e-3)}[record]
        with pytest.raises(mpfc.ConfigurationError, match=rf"^{record}: backend '{backend}' does not read .*\(set \['"):
            mpfc.SolverOptions(backend=backend, **{record: changed})
        assert getattr(mpfc.SolverOptions(backend=changed.backends[0], **{record: changed}), record) == changed
        assert mpfc.SolverOptions(backend=changed.backends[0], **{record: changed}).settings == changed
    with pytest.raises(mpfc.ConfigurationError, match="^rti: expected a RtiSettings, got dict"):
        mpfc.SolverOptions(backend="rti", rti={"iterations": 2})  # type: ignore[arg-type]
    with pytest.raises(mpfc.ConfigurationError, match="^build: expected a BuildSettings, got str"):
        mpfc.SolverOptions(build="-O2")  # type: ignore[arg-type]


def test_with_backend_keeps_the_common_options_and_the_settings_of_the_same_name():
    from mpfc.solvers import RiccatiSettings, RtiSettings, SqpSettings

    rti = mpfc.SolverOptions(backend="rti", max_iter=17, tol_du=1e-6,
                             rti=RtiSettings(iterations=3, hessian="exact", qp_solver="qrqp", ipm_iterations=9))
    riccati = rti.with_backend("riccati")
    assert (riccati.backend, riccati.max_iter, riccati.tol_du) == ("riccati", 17, 1e-6)
    assert riccati.riccati == RiccatiSettings(ipm_iterations=9) and riccati.rti == RtiSettings()
    assert rti.with_backend("sqp").sqp == SqpSettings(hessian="exact", qp_solver="qrqp")
    assert rti.with_backend("ipopt").settings == mpfc.solvers.IpoptSettings()
    with pytest.raises(mpfc.ConfigurationError, match="backend: expected one of"):
        rti.with_backend("nope")


def test_a_problem_files_solver_keys_map_onto_the_records():
    """[solver] keeps its flat keys: each lands in its back-end's record; a key the chosen
    back-end does not read is refused by the file's name for it."""
    from mpfc.solvers.options import _COMMON_KEYS, FILE_KEYS, KEYS, options_from_keys

    assert sorted(KEYS) == sorted({*_COMMON_KEYS, *FILE_KEYS})  # every key once, each either common or mapped
    o = options_from_keys({"backend": "rti", "rti_feedback": "sensitivity", "ipm_iterations": 12, "hessian": "gauss-newton",
                           "optimization": "-O2", "compiled_inline_max_horizon": 30, "tol": 1e-6})
    assert (o.rti.feedback, o.rti.ipm_iterations, o.build.optimization, o.build.compiled_inline_max_horizon, o.tol) == (
        "sensitivity", 12, "-O2", 30, 1e-6)
    assert options_from_keys({"backend": "riccati", "ipm_iterations": 12}).riccati.ipm_iterations == 12
    assert options_from_keys({"backend": "fatrop", "mu_init": 1e-3}).fatrop.mu_init == 1e-3
    assert options_from_keys({"backend": "ipopt", "mu_init": 1e-3}).ipopt.mu_init == 1e-3
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.rti_feedback: backend 'riccati' does not read it"):
        options_from_keys({"backend": "riccati", "rti_feedback": "qp"})
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.hessian: backend 'ipopt' does not read it"):
        options_from_keys({"backend": "ipopt", "hessian": "exact"})
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.mu_init: backend 'auto' does not read it"):
        options_from_keys({"mu_init": 1e-3})  # the default back-end is chosen later: its settings need it named
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.rti_iterations: expected an integer >= 1, got 0"):
        options_from_keys({"backend": "rti", "rti_iterations": 0})
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.nope: expected one of \["):
        options_from_keys({"nope": 1})
