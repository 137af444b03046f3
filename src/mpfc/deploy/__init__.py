"""Deploy: the controller exported as a standalone C99 package, and loaded back for tests.

:func:`export` (also ``Controller.export`` and ``mpfc export``) writes the package;
:func:`load` builds it and returns a :class:`~mpfc.deploy.CController`, a controller whose
steps run in the exported C (through ctypes), so that :func:`mpfc.simulate` drives it exactly
like the Python one (software in the loop); :func:`run_example` builds and runs the
package's own example and returns its ``clock_gettime`` timings. Exported with an
:class:`~mpfc.estimation.ExtendedKalmanFilter` (``export(..., estimator=)``), the package runs
the filter between the measurement and the controller (``mpfc_ekf.h``), and
:func:`load_estimated` loads it so: a :class:`~mpfc.deploy.CEstimatedController` measures,
filters and solves in C.
"""

from mpfc.deploy._ekf_sil import CEstimatedController, load_estimated
from mpfc.deploy._export import ExportedPackage, check_exportable, export, export_problem_file
from mpfc.deploy._sil import CController, build, export_and_load, load, python_twin, run_example

__all__ = ["ExportedPackage", "CController", "CEstimatedController", "load_estimated", "check_exportable", "export", "export_problem_file", "build", "load", "python_twin", "export_and_load",
           "run_example"]
