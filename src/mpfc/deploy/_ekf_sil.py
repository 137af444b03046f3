"""Software in the loop with the package's EKF: the C filter and the C controller, driven from Python.

:func:`load_estimated` builds a package exported with an estimator and returns a
:class:`CEstimatedController`: a :class:`~mpfc.deploy.CController` whose ``feedback`` takes the
plant's state, measures its outputs y = m(x) (noise-free: the measurement's function), runs
the package's filter (``mpfc_ekf_update``) and solves at its state estimate (``mpfc_feedback``):
what ``mpfc_ekf_feedback`` does on a target; its ``prepare`` gives the controller the
disturbance estimate (``mpfc_ekf_to_controller``) and predicts the next sample
(``mpfc_ekf_predict``) before ``mpfc_prepare``: what ``mpfc_ekf_prepare`` does.
:func:`mpfc.simulate` drives it like a controller that measures the state; the Python loop to
compare it with is ``simulate`` with the Python filter (``estimator=``), which measures,
filters, sets the parameters and predicts in the same order.
"""

from __future__ import annotations

import ctypes
import json
import time
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.control.controller import ControlStep
from mpfc.deploy._sil import CController, build, load
from mpfc.errors import ConfigurationError, SolverError
from mpfc.problem.problems import PathFollowingProblem
from mpfc.solvers import SolverOptions

__all__ = ["CEstimatedController", "load_estimated", "EKF_STATUS"]

EKF_STATUS = ("corrected", "predicted", "failed")
"""enum mpfc_ekf_status's names (mpfc.estimation.EstimatorStatus's values, in its order)."""
MPFC_E_GENERATED = -2


class CEstimatedController(CController):
    """A loaded package with its EKF: ``feedback(x)`` measures x, filters and solves in C.

    :attr:`estimates` holds each step's (x_hat, d_hat, status) since the last :meth:`reset`.
    """

    def __init__(self, problem: PathFollowingProblem, library: str | FilePath, manifest: dict[str, Any], *,
                 options: SolverOptions, projection: str, measurement: Any) -> None:
        super().__init__(problem, library, manifest, options=options, projection=projection)
        lib = self._lib
        lib.mpfc_ekf_state_bytes.restype = ctypes.c_size_t
        lib.mpfc_ekf_init.argtypes = [ctypes.c_void_p]
        lib.mpfc_ekf_reset.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        lib.mpfc_ekf_reset.restype = None
        lib.mpfc_ekf_update.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        lib.mpfc_ekf_estimate.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        lib.mpfc_ekf_estimate.restype = None
        lib.mpfc_ekf_to_controller.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.mpfc_ekf_predict.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self.measurement = measurement
        self.ekf_bytes = int(lib.mpfc_ekf_state_bytes())
        self._ekf = ctypes.create_string_buffer(self.ekf_bytes)
        lib.mpfc_ekf_init(self._ekf)
        est = manifest["estimator"]
        self._x_hat, self._d_hat = np.zeros(problem.model.nx), np.zeros(max(int(est["nd"]), 1))
        self._nd = int(est["nd"])
        self.estimates: list[tuple[np.ndarray, np.ndarray, str]] = []
        self._u_last: np.ndarray | None = None
        self._restart = True

    def reset(self, in_flight: Any = None) -> None:
        """``mpfc_reset``; the filter starts anew at the next feedback's state (as the closed loop's)."""
        super().reset(in_flight)
        self._restart = True

    def prepare(self) -> float:
        """``mpfc_ekf_to_controller`` and ``mpfc_ekf_predict`` (with the input sent last), then
        ``mpfc_prepare`` (once before each feedback); returns its wall time (s)."""
        t0 = time.perf_counter()
        if self._prepared:
            return time.perf_counter() - t0
        lib = self._lib
        if not self._restart and self._u_last is not None:
            if lib.mpfc_ekf_to_controller(self._ekf, self._state) != 0:
                raise SolverError("mpfc_ekf_to_controller failed (a generated function returned an error)")
            if lib.mpfc_ekf_predict(self._ekf, self._u_last.ctypes.data) != 0:
                raise SolverError("mpfc_ekf_predict failed (a generated function returned an error)")
        super().prepare()
        return time.perf_counter() - t0

    def feedback(self, x: Any, t: float | None = None) -> ControlStep:
        """Measure the plant's state ``x``, filter, and ``mpfc_feedback`` at x_hat."""
        xv = np.ascontiguousarray(np.asarray(x, dtype=float).ravel())
        lib = self._lib
        if self._restart:  # the closed loop's estimator.reset(x0): the prior at the first state, d = 0 ...
            lib.mpfc_ekf_reset(self._ekf, xv.ctypes.data, None)
            if lib.mpfc_ekf_to_controller(self._ekf, self._state) != 0:  # ... the controller's too
                raise SolverError("mpfc_ekf_to_controller failed (a generated function returned an error)")
            self._restart, self._u_last = False, None
            self.estimates = []
        if not self._prepared:  # the controller's preparation only (the filter's comes after an input)
            CController.prepare(self)
        y = np.ascontiguousarray(self.measurement(xv), dtype=float)
        u = None if self._u_last is None else self._u_last.ctypes.data
        status = int(lib.mpfc_ekf_update(self._ekf, y.ctypes.data, u))
        if status == MPFC_E_GENERATED:
            raise SolverError("mpfc_ekf_update failed (a generated function returned an error)")
        lib.mpfc_ekf_estimate(self._ekf, self._x_hat.ctypes.data, self._d_hat.ctypes.data, None)
        self.estimates.append((self._x_hat.copy(), self._d_hat[:self._nd].copy(), EKF_STATUS[status]))
        step = super().feedback(self._x_hat, t)
        self._u_last = np.ascontiguousarray(step.u, dtype=float).copy()
        return step


def load_estimated(directory: str | FilePath, problem: PathFollowingProblem, measurement: Any, *,
                   gen_cflags: str | None = None, options: SolverOptions | None = None) -> CEstimatedController:
    """Build the package in ``directory`` (exported with an estimator) and load it with its filter.

    ``problem`` is the one it was exported from (the controller's, with the disturbance
    parameters: :meth:`mpfc.estimation.Estimation.problem`), ``measurement`` the filter's
    :class:`~mpfc.estimation.Measurement` (what ``feedback`` measures); ``gen_cflags`` and
    ``options`` as :func:`~mpfc.deploy.load`'s.
    """
    manifest = json.loads((FilePath(directory) / "manifest.json").read_text())
    if not manifest.get("estimator"):
        raise ConfigurationError(f"directory: expected a package exported with an estimator, got {str(directory)!r} "
                                 "(export(..., estimator=ekf))")
    plain = load(directory, problem, gen_cflags=gen_cflags, options=options)  # checks the fingerprint, builds
    lib = build(directory, gen_cflags=gen_cflags)
    return CEstimatedController(problem, lib, manifest, options=plain.options, projection=plain.projection,
                                measurement=measurement)
