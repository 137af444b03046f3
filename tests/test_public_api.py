"""Every public name is documented, and importing mpfc runs nothing heavy."""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import mpfc

SRC = Path(__file__).resolve().parents[1] / "src"
# every module whose dotted name has no private part (the studies' child process is a script)
MODULES = sorted(
    ".".join(p.relative_to(SRC).with_suffix("").parts[:-1] if p.name == "__init__.py" else p.relative_to(SRC).with_suffix("").parts)
    for p in (SRC / "mpfc").rglob("*.py")
    if not any(part.startswith("_") for part in p.relative_to(SRC / "mpfc").with_suffix("").parts if part != "__init__")
    and p.name != "child.py"
)


def _public(module_name: str) -> list[tuple[str, object]]:
    module = importlib.import_module(module_name)
    return [(n, getattr(module, n)) for n in getattr(module, "__all__", [])]


@pytest.mark.parametrize("module_name", MODULES)
def test_module_has_a_docstring_and_all(module_name):
    module = importlib.import_module(module_name)
    assert module.__doc__ and module.__doc__.strip(), module_name
    assert hasattr(module, "__all__"), module_name


@pytest.mark.parametrize("module_name", MODULES)
def test_every_public_name_is_documented(module_name):
    missing = []
    for name, obj in _public(module_name):
        if inspect.isclass(obj) or inspect.isfunction(obj):
            if not (obj.__doc__ and obj.__doc__.strip()):
                missing.append(name)
            if inspect.isclass(obj):
                for attr, member in vars(obj).items():
                    if attr.startswith("_") or not (inspect.isfunction(member) or isinstance(member, property)):
                        continue
                    doc = member.__doc__ if not isinstance(member, property) else member.fget.__doc__
                    if not (doc and doc.strip()):
                        missing.append(f"{name}.{attr}")
    assert not missing, f"{module_name}: undocumented {missing}"


def test_version_and_all():
    assert isinstance(mpfc.__version__, str) and mpfc.__version__.count(".") == 2
    for name in mpfc.__all__:
        assert hasattr(mpfc, name), name


def test_import_does_not_load_matplotlib_or_scipy():
    code = "import sys, mpfc; print('matplotlib' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
