"""Software in the loop: build an exported package and drive it from Python through ctypes."""

from __future__ import annotations

import ctypes
import json
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path as FilePath
from types import SimpleNamespace
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.control.controller import Controller, ControlStep, control_ticks
from mpfc.control.policy import PolicyAction
from mpfc.control.projection import problem_projector
from mpfc.errors import ConfigurationError, SolverError
from mpfc.ocp.codegen import BuildInfo, compiler_available
from mpfc.ocp.transcription import MultipleShooting
from mpfc.problem.problems import PathFollowingProblem
from mpfc.solvers import RtiSettings, SolverOptions, SolverStatus

__all__ = ["CController", "build", "load", "python_twin", "export_and_load", "run_example"]

_STATUS = list(SolverStatus)  # enum mpfc_status has SolverStatus's order
MPFC_OK, MPFC_E_INPUT = 0, -1


# mpfc_info.source (mpfc.h's MPFC_FROM_*) as the Python policy's actions
_ACTION = (PolicyAction.NOMINAL, PolicyAction.PLAN, PolicyAction.SAFE_STOP)


def _info_type(nsoft: int) -> type[ctypes.Structure]:
    """mpfc.h's ``mpfc_info`` for a package with ``nsoft`` soft groups (its ``slack`` array)."""
    fields: list[tuple[str, Any]] = [(n, ctypes.c_int) for n in ("status", "fallback", "source", "cold", "iterations",
                                                                 "ipm_iterations", "shifted", "budget")]
    fields += [(n, ctypes.c_double) for n in ("theta", "v", "cost", "feedback_time", "prepare_time", "solve_time")]
    fields.append(("slack", ctypes.c_double * max(nsoft, 1)))
    return type("_Info", (ctypes.Structure,), {"_fields_": fields})


def build(directory: str | FilePath, *, gen_cflags: str | None = None, jobs: int = 2) -> FilePath:
    """Run ``make shared`` in an exported package; returns the path of ``libmpfc.so``.

    ``gen_cflags`` overrides the Makefile's ``GEN_CFLAGS`` (the generated code's optimization
    flags). Raises :class:`~mpfc.ConfigurationError` when there is no C compiler or the build fails.
    """
    d = FilePath(directory)
    if not (d / "manifest.json").exists():
        raise ConfigurationError(f"directory: expected an exported mpfc package (with manifest.json), got {str(d)!r}")
    _make(d, "shared", gen_cflags, jobs)
    return d / "libmpfc.so"


def _make(d: FilePath, target: str, gen_cflags: str | None, jobs: int) -> None:
    """``make TARGET`` in an exported package with the found compiler; a failure is a ConfigurationError."""
    cc = compiler_available()
    if cc is None:
        raise ConfigurationError("build: no C compiler found ($CC or gcc)")
    cmd = ["make", "-s", f"-j{int(jobs)}", target, f"CC={cc}"]
    if gen_cflags is not None:
        cmd.append(f"GEN_CFLAGS={gen_cflags}")
    done = subprocess.run(cmd, cwd=d, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise ConfigurationError(f"build: make failed in {d}: {(done.stderr or done.stdout).strip()[-600:]}")


def load(directory: str | FilePath, problem: PathFollowingProblem | None = None, *, gen_cflags: str | None = None,
         options: SolverOptions | None = None) -> CController:
    """Build the package in ``directory`` and load it: a :class:`CController`.

    Parameters
    ----------
    directory
        An exported package (:func:`mpfc.deploy.export`).
    problem
        The problem it was exported from; default: read from the problem file recorded in
        the package (``mpfc export PROBLEM.toml``). Checked against the package's fingerprint.
    gen_cflags
        Optimization flags of the generated code (default: the Makefile's ``-O2 -march=native``).
    options
        The :class:`~mpfc.SolverOptions` it was exported with (default: the problem file's,
        with the package's back-end); part of the fingerprint check.
    """
    d = FilePath(directory)
    manifest_file = d / "manifest.json"
    if not manifest_file.exists():
        raise ConfigurationError(f"directory: expected an exported mpfc package (with manifest.json), got {str(d)!r}")
    manifest = json.loads(manifest_file.read_text())
    projection = manifest["projection"]
    if problem is None:
        if not manifest.get("source"):
            raise ConfigurationError(
                "problem: this package was exported from a Python problem (no problem file recorded): pass it")
        from dataclasses import replace

        from mpfc.files import problem_file as config

        pf = config.load(manifest["source"])
        problem = pf.path_following
        if options is None:
            options = replace(pf.solver.with_backend(manifest["backend"]), compiled=False)
            if manifest.get("rti_feedback"):
                options = replace(options, rti=replace(options.rti, feedback=manifest["rti_feedback"]))
    if options is None:
        options = SolverOptions(backend=manifest["backend"], rti=RtiSettings(feedback=manifest.get("rti_feedback") or "qp"))
    if not isinstance(problem, PathFollowingProblem):
        raise ConfigurationError(f"problem: expected a PathFollowingProblem, got {type(problem).__name__}")
    probe = SimpleNamespace(
        transcription=MultipleShooting(problem.horizon, problem.dt, problem.substeps,
                                       layout="bounds").transcribe(problem.ocp(parametric=True)),
        options=options, projection=projection,
        projector=problem_projector(problem, manifest["projection_grid"]))
    _check_fingerprint(probe, manifest)  # before spending a build on the wrong problem
    lib = build(d, gen_cflags=gen_cflags)
    return CController(problem, lib, manifest, options=options, projection=projection)


def _check_fingerprint(controller: Any, manifest: dict[str, Any]) -> None:
    from mpfc.deploy._export import fingerprint

    if fingerprint(controller) != manifest["fingerprint"]:
        raise ConfigurationError(
            "problem: it is not the problem this package was exported from (the fingerprints of the NLP, "
            "options and projection differ); export it again")


class CController(Controller):
    """A :class:`~mpfc.Controller` whose steps run in an exported C package (through ctypes).

    Built by :func:`load`. It has the Python controller's problem, transcription and
    projector (for :func:`mpfc.simulate`'s metrics) but no Python back-end: :meth:`prepare` and
    :meth:`feedback` call ``mpfc_prepare`` and ``mpfc_feedback`` of the package, and the returned
    :class:`~mpfc.ControlStep` carries the C controller's input, prediction, status and times.
    Its cold start (the first step, or the first after :meth:`reset`) is the package's: the
    Gauss-Newton SQP from the initial guess (``first_solve="riccati"`` in Python terms).
    """

    def __init__(self, problem: PathFollowingProblem, library: str | FilePath, manifest: dict[str, Any], *,
                 options: SolverOptions, projection: str) -> None:
        # a Controller without a Python back-end: the C package solves
        if not isinstance(problem, PathFollowingProblem):
            raise ConfigurationError(f"problem: expected a PathFollowingProblem, got {type(problem).__name__}")
        self.problem = problem
        self.options = options
        self.projection = projection
        self.strict = False
        self.input_delay = int(manifest.get("input_delay", 0))  # the package predicts over it (mpfc_feedback)
        # the package's sampling period (its shift moves the plan by a fraction of an interval)
        self.control_period, self.ticks = control_ticks(manifest.get("control_period"), problem.dt)
        self.tracking = False
        self.transcription = MultipleShooting(problem.horizon, problem.dt, problem.substeps,
                                              layout="bounds").transcribe(problem.ocp(parametric=True))
        self.projector = problem_projector(problem, manifest["projection_grid"])
        self.manifest = manifest
        _check_fingerprint(self, manifest)
        self._lib = ctypes.CDLL(str(library))
        lib = self._lib
        self._soft_names = tuple(name for name, _ in self.transcription.slack_index)
        self._info_t = _info_type(len(self._soft_names))
        lib.mpfc_state_bytes.restype = ctypes.c_size_t
        lib.mpfc_table_bytes.restype = ctypes.c_size_t
        lib.mpfc_feedback.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                      ctypes.POINTER(self._info_t)]
        for name in ("mpfc_init", "mpfc_prepare"):
            getattr(lib, name).argtypes = [ctypes.c_void_p]
        lib.mpfc_reset.argtypes = [ctypes.c_void_p]
        lib.mpfc_reset.restype = None
        lib.mpfc_prediction.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        lib.mpfc_prediction.restype = None
        lib.mpfc_inject_failure.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.mpfc_inject_failure.restype = None
        lib.mpfc_set_design.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.mpfc_set_in_flight.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self.state_bytes = int(lib.mpfc_state_bytes())
        self.table_bytes = int(lib.mpfc_table_bytes())
        self._state = ctypes.create_string_buffer(self.state_bytes)
        lib.mpfc_init(self._state)
        sizes = manifest["sizes"]
        self._z = np.zeros((sizes["n"] + 1, sizes["nz"]))
        self._w = np.zeros((sizes["n"], sizes["nw"]))
        self._u = np.zeros(sizes["nu"])
        self._build = BuildInfo(True, False, FilePath(library), 0.0, "exported C package")
        self.reset()

    @property
    def build(self) -> BuildInfo:
        """The shared library that runs the steps."""
        return self._build

    @property
    def state_bytes_total(self) -> int:
        """Static memory of the package: the controller state and the constant tables (bytes)."""
        return self.state_bytes + self.table_bytes

    def reset(self, in_flight: Sequence[Any] | None = None) -> None:
        """Forget the plan, theta and the warm start (``mpfc_reset``); with an input delay d,
        ``in_flight`` are the d inputs already sent, oldest first (``mpfc_set_in_flight``;
        default: the admissible input nearest zero)."""
        d, nu = self.input_delay, self.problem.model.nu
        rows = None
        if in_flight is not None and len(in_flight) > 0:  # not `if in_flight:`, ambiguous for an array
            rows = np.asarray([np.asarray(u, dtype=float).reshape(-1) for u in in_flight], dtype=float)
            if d == 0:
                raise ConfigurationError(f"in_flight: expected none (the package has input_delay = 0), "
                                         f"got {len(in_flight)} inputs")
            if rows.shape != (d, nu) or not np.isfinite(rows).all():
                raise ConfigurationError(f"in_flight: expected {d} finite inputs of {nu} entries (input_delay), "
                                         f"got {rows.tolist()}")
        self._k = 0
        self._prepared = False
        self._lib.mpfc_reset(self._state)
        if rows is not None:
            flat = np.ascontiguousarray(rows.ravel())
            if self._lib.mpfc_set_in_flight(self._state, flat.ctypes.data) != MPFC_OK:  # pragma: no cover - checked above
                raise ConfigurationError("in_flight: refused by the package")

    def update(self, **changes: Any) -> bool:
        """:meth:`Controller.update` on the package: the new design parameters (weights, bounds,
        references, limits, the corridor, the path's data) by ``mpfc_set_design``, no rebuild.

        A change the package's code cannot take (a structural one, which the Python
        controller would rebuild for) is refused, as is a new path: the package's projection
        grid is the exported path's. Returns True."""
        from mpfc.control.rebuild import changed_problem, code_of, same_code

        if not changes:
            return True
        if "path" in changes or "projection_indices" in changes:
            raise ConfigurationError("path: the package projects onto the exported path's grid; export the new path")
        p = self.problem
        new = changed_problem(p, dict(changes))
        tr = self.transcription
        if not same_code(p, new, tr, code_of(tr.ocp), set(changes)):
            raise ConfigurationError(
                f"{sorted(changes)[0]}: a structural change (the package's generated code cannot take it); export again")
        d = np.ascontiguousarray(tr.design.pack(new.design_values()), dtype=float)
        if self._lib.mpfc_set_design(self._state, d.ctypes.data) != MPFC_OK:
            raise ConfigurationError(f"{sorted(changes)[0]}: the design parameters are not finite")
        tr.apply(d)
        self.problem = new
        return True

    def inject_failure(self, status: SolverStatus) -> None:
        """Make the next solve report ``status`` after it ran (``mpfc_inject_failure``; tests)."""
        self._lib.mpfc_inject_failure(self._state, _STATUS.index(status))

    def prepare(self) -> float:
        """``mpfc_prepare`` (once before each feedback); returns its wall time (s)."""
        t0 = time.perf_counter()
        if not self._prepared:
            self._prepared = True
            if self._lib.mpfc_prepare(self._state) != MPFC_OK:
                raise SolverError(f"step {self._k}: mpfc_prepare failed (a generated function returned an error)")
        return time.perf_counter() - t0

    def feedback(self, x: Any, t: float | None = None) -> ControlStep:
        """``mpfc_feedback`` at measured state ``x`` (time ``t``), after :meth:`prepare`.

        The step's times are the C package's own (``mpfc_info``).
        """
        if not self._prepared:
            self.prepare()
        self._prepared = False
        p = self.problem
        xv = val.vector("x", x, p.model.nx)
        tk = self._k * self.control_period if t is None else val.scalar("t", t)
        info: Any = self._info_t()
        xc = np.ascontiguousarray(xv, dtype=float)
        rc = self._lib.mpfc_feedback(self._state, xc.ctypes.data, tk, self._u.ctypes.data, ctypes.byref(info))
        if rc == MPFC_E_INPUT:
            raise ConfigurationError(f"x: the solver parameters are not finite (x = {xv.tolist()})")

        if rc != MPFC_OK:
            raise SolverError(f"step {self._k}: mpfc_feedback failed with code {rc}")
        self._lib.mpfc_prediction(self._state, self._z.ctypes.data, self._w.ctypes.data)
        nx, nu = p.model.nx, p.model.nu
        status = _STATUS[info.status]
        u = self._u.copy()
        x_pred, th_pred = self._z[:, :nx].copy(), self._z[:, nx].copy()
        u_pred, v_pred = self._w[:, :nu].copy(), self._w[:, nu].copy()
        t_pred = tk + p.dt * np.arange(p.horizon + 1)
        for a in (u, x_pred, th_pred, u_pred, v_pred, t_pred):
            a.setflags(write=False)
        self._k += 1
        kind = "cold start (Gauss-Newton SQP)" if info.cold else self.manifest["backend"]
        return ControlStep(
            u=u, v=float(info.v), theta=float(info.theta), t_pred=t_pred, x_pred=x_pred, u_pred=u_pred,
            theta_pred=th_pred, v_pred=v_pred, status=status, fallback=bool(info.fallback),
            iterations=int(info.iterations), solve_time=float(info.solve_time),
            preparation_time=float(info.prepare_time), feedback_time=float(info.feedback_time),
            cost=float(info.cost),
            message=f"C: {kind}, {info.ipm_iterations} interior-point iterations"
                    + (", the shifted linearization" if info.shifted else "")
                    + (", iteration budget" if info.budget else ""),
            action=_ACTION[info.source], cold_start=bool(info.cold),
            slack={name: float(info.slack[g]) for g, name in enumerate(self._soft_names)},
        )


def python_twin(problem: PathFollowingProblem, options: SolverOptions, *, projection: str = "closest",
                projection_grid: int | None = None, input_delay: int = 0, policy: Any = None) -> Controller:
    """The Python :class:`~mpfc.Controller` that an exported package mirrors, step 0 included.

    A package has no IPOPT: its cold start (the first step, or the first after a reset) is
    the Gauss-Newton SQP of ``riccati`` from the controller's initial guess with a cold
    interior point, up to ``first_max_iter`` iterations (``cold_start="sqp"`` of the Python
    ``riccati`` and ``rti`` controllers; their default is IPOPT's). This is that controller
    (``cold_start="sqp"`` whatever ``options`` say), so that it and the C controller solve
    the same problems from step 0: the software-in-the-loop tests compare the two.
    """
    from dataclasses import replace

    from mpfc.solvers.riccati_sqp import RiccatiBackend, RiccatiRtiBackend

    if options.backend not in ("riccati", "rti"):
        raise ConfigurationError(
            f"options.backend: expected 'riccati' or 'rti' on the Riccati QP (what a package runs), got {options.backend!r}")
    options = replace(options, **{options.backend: replace(options.settings, cold_start="sqp")})
    c = Controller(problem, options=options, projection=projection, projection_grid=projection_grid,
                   input_delay=input_delay, policy=policy)
    if not isinstance(c.backend, (RiccatiBackend, RiccatiRtiBackend)):  # pragma: no cover - sqp refuses the active set
        raise ConfigurationError(f"options.backend: expected the Riccati QP, got {type(c.backend).__name__}")
    return c


def export_and_load(controller: Controller, directory: str | FilePath, *, gen_cflags: str | None = None,
                    x0: Any = None) -> CController:
    """:func:`~mpfc.deploy.export` ``controller`` into ``directory``, then :func:`load` it (its C twin).

    ``x0`` is the package example's initial state (default zeros)."""
    from mpfc.deploy._export import export

    export(controller, directory, x0=x0)  # refuses a tracking problem
    assert isinstance(controller.problem, PathFollowingProblem)
    return load(directory, controller.problem, options=controller.options, gen_cflags=gen_cflags)


def run_example(directory: str | FilePath, *, gen_cflags: str | None = None, jobs: int = 2) -> dict[str, Any]:
    """Build (``make all``) and run an exported package's ``mpfc_example``; its timings.

    Returns the example's own figures (``clock_gettime`` inside C, step 0 excluded):
    ``feedback`` and ``prepare`` as ``{"median", "p99", "max"}`` in microseconds, ``cold_us``
    (step 0), ``steps``, ``fallbacks`` and the static memory (``state_bytes``, ``table_bytes``).
    Raises :class:`~mpfc.ConfigurationError` if the build or the run fails.
    """
    import re

    d = FilePath(directory)
    _make(d, "all", gen_cflags, jobs)
    run = subprocess.run(["./mpfc_example"], cwd=d, capture_output=True, text=True, check=False)
    if run.returncode != 0:
        raise ConfigurationError(f"run: mpfc_example failed in {d}: {(run.stderr or run.stdout).strip()[-600:]}")
    text = run.stdout
    out: dict[str, Any] = {}
    for name in ("feedback", "prepare"):
        m = re.search(rf"^{name}\s+us\s+median\s+(\S+)\s+p99\s+(\S+)\s+max\s+(\S+)", text, re.M)
        if m is None:
            raise ConfigurationError(f"run: mpfc_example in {d} printed no {name} timings: {text[-400:]!r}")
        out[name] = {"median": float(m.group(1)), "p99": float(m.group(2)), "max": float(m.group(3))}
    m = re.search(r"(\d+) steps, (\d+) fallbacks", text)
    out["steps"], out["fallbacks"] = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    m = re.search(r"cold start \(step 0\): (\S+) us", text)
    out["cold_us"] = float(m.group(1)) if m else float("nan")
    m = re.search(r"static memory: controller (\d+) bytes, tables (\d+) bytes", text)
    out["state_bytes"], out["table_bytes"] = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    return out

