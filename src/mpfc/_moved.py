"""Import paths of earlier versions, kept working with a :class:`DeprecationWarning`.

Modules that used to sit side by side in the package now live in the layer they belong to
(``mpfc.splines`` is :mod:`mpfc.paths.splines`, ``mpfc.config`` is
:mod:`mpfc.files.problem_file`, ...). Importing an old path still works: a finder on
``sys.meta_path`` that answers only for the names in :data:`MOVED` warns once and hands out
the module at its new place (the same module object, so ``isinstance`` and monkeypatching
behave as before). The old paths will be removed in version 0.4.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType

#: old import path -> new import path, for every public module that moved in 0.2.
MOVED: dict[str, str] = {
    "mpfc.model": "mpfc.problem.model",
    "mpfc.timing": "mpfc.problem.timing",
    "mpfc.parameters": "mpfc.problem.parameters",
    "mpfc.soft": "mpfc.problem.soft",
    "mpfc.viability": "mpfc.problem.viability",
    "mpfc.splines": "mpfc.paths.splines",
    "mpfc.segments": "mpfc.paths.segments",
    "mpfc.projection": "mpfc.paths.projection",
    "mpfc.frame": "mpfc.paths.frame",
    "mpfc.corridor": "mpfc.paths.corridor",
    "mpfc.robot": "mpfc.models.paper_robot",
    "mpfc.codegen": "mpfc.ocp.codegen",
    "mpfc.transcription": "mpfc.ocp.transcription",
    "mpfc.controller": "mpfc.control.controller",
    "mpfc.policy": "mpfc.control.policy",
    "mpfc.guard": "mpfc.control.guard",
    "mpfc.faults": "mpfc.control.faults",
    "mpfc.approach": "mpfc.control.approach",
    "mpfc.result": "mpfc.sim.result",
    "mpfc.stability": "mpfc.analysis.stability",
    "mpfc.stability.assumptions": "mpfc.analysis.stability.assumptions",
    "mpfc.stability.check": "mpfc.analysis.stability.check",
    "mpfc.stability.conditions": "mpfc.analysis.stability.conditions",
    "mpfc.stability.design": "mpfc.analysis.stability.design",
    "mpfc.stability.equilibrium": "mpfc.analysis.stability.equilibrium",
    "mpfc.stability.report": "mpfc.analysis.stability.report",
    "mpfc.stability.sampling": "mpfc.analysis.stability.sampling",
    "mpfc.stability.certificate": "mpfc.sim.certificate",
    "mpfc.plot": "mpfc.analysis.plot",
    "mpfc.plot_corridor": "mpfc.analysis.plot_corridor",
    "mpfc.animate": "mpfc.analysis.animate",
    "mpfc.config": "mpfc.files.problem_file",
    "mpfc.expr": "mpfc.files.expressions",
    "mpfc.study": "mpfc.studies.study",
}


def warn_moved(old: str, new: str, *, stacklevel: int = 3) -> None:
    """Warn that ``old`` is deprecated in favour of ``new``."""
    warnings.warn(f"{old} has moved to {new}; import it from there ({old} will be removed in mpfc 0.4)",
                  DeprecationWarning, stacklevel=stacklevel)


class _Alias(importlib.abc.Loader):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        # 3: the import statement that named the old path (the import system's own frames are
        # skipped), so that Python's default filter shows the warning in a user's script
        warn_moved(self.old, self.new, stacklevel=3)
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        """The module at its new place is already executed."""


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object, target: object = None) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        return None if new is None else importlib.util.spec_from_loader(fullname, _Alias(fullname, new))


def install() -> None:
    """Put the finder first on ``sys.meta_path``, once (called by ``mpfc/__init__``).

    First, because an old path below a moved package (``mpfc.stability.report``) would
    otherwise be found by the path finder in the new package's folder and executed a second
    time, as a copy whose classes are not the package's own.
    """
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())
