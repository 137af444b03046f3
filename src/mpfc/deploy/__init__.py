"""Deploy: the controller exported as a standalone C99 package, and loaded back for tests.

:func:`export` (also ``Controller.export`` and ``mpfc export``) writes the package;
:func:`load` builds it and returns a :class:`~mpfc.deploy.CController`, a controller whose
steps run in the exported C (through ctypes), so that :func:`mpfc.simulate` drives it exactly
like the Python one (software in the loop).
"""

from ._export import ExportedPackage, check_exportable, export, export_problem_file
from ._sil import CController, build, export_and_load, load, python_twin

__all__ = ["ExportedPackage", "CController", "check_exportable", "export", "export_problem_file", "build", "load", "python_twin", "export_and_load"]
