"""Options of the per-step OCP solve (below the controller and every back-end).

:class:`SolverOptions` holds what every back-end reads (the back-end's name, compilation,
iteration caps, tolerances, the time cap, raw solver options) and one record per back-end
family for what only that back-end reads (:class:`IpoptSettings`, :class:`FatropSettings`,
:class:`SqpSettings`, :class:`RiccatiSettings`, :class:`RtiSettings`): a record that is not
at its defaults for a back-end that does not read it is refused by name, so that a setting
never silently does nothing. :class:`BuildSettings` decides what code is generated and how it
is compiled; the same options give the same code in every process.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

import casadi as ca

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.ocp.codegen import DEFAULT_OPTIMIZATION, compiler_flags
from mpfc.solvers.choice import AUTO
from mpfc.solvers.registry import backend_class, backend_names

__all__ = ["SolverOptions", "BuildSettings", "IpoptSettings", "FatropSettings", "SqpSettings", "RiccatiSettings",
           "RtiSettings", "FILE_KEYS", "options_from_keys"]

_HESSIANS = ("gauss-newton", "exact")


def _hessian(name: str, value: Any) -> None:
    if value not in _HESSIANS:
        raise ConfigurationError(f"{name}: expected 'gauss-newton' or 'exact', got {value!r}")


SQP_BUDGET: int | None = None
"""The default :attr:`RiccatiSettings.sqp_budget`."""
IPM_BUDGET: int | None = 500
"""The default :attr:`RiccatiSettings.ipm_budget`."""

COLD_STARTS = ("sqp", "ipopt")
"""How ``riccati`` and ``rti`` solve a cold start (see :attr:`RiccatiSettings.cold_start`)."""


def _cold_start(name: str, value: Any) -> None:
    if value is not None and value not in COLD_STARTS:
        raise ConfigurationError(f"{name}: expected None, 'sqp' or 'ipopt', got {value!r}")


def _qp_solver(name: str, value: Any) -> None:
    if value is not None and value != "riccati" and (not isinstance(value, str) or not ca.has_conic(value)):
        raise ConfigurationError(
            f"{name}: expected None, 'riccati' or a CasADi QP plugin name (hpipm, qrqp, ...), got {value!r}")


@dataclass(frozen=True)
class BuildSettings:
    """What code mpfc generates for a compiled solver and how the C compiler builds it.

    Each field is part of the cache key of the code it changes.

    Attributes
    ----------
    optimization
        The C compiler's optimization level: ``"-O0"``, ``"-O1"``, ``"-O2"``, ``"-O3"``
        (default) or ``"-Os"``.
    inline_max_horizon
        Up to this horizon the Riccati interior point (``riccati``, ``rti`` on the Riccati QP,
        the C export) is expanded to straight-line code with its stages inlined; above it the
        per-stage functions are called in loops, so the code is the same size at every
        horizon. For interpreted back-ends and the C export (default 30).
    compiled_inline_max_horizon
        The same limit for ``compiled=True`` (default 0: loops at every horizon). The inlined
        code steps faster (the robot at N = 20: ``riccati`` 0.33 ms against 0.44 ms per step,
        ``rti`` the same either way) but gcc needs about ten times longer to build it (the
        robot at N = 20: ``rti`` about 4 s with loops against about 50 s inlined, 1 MB of C);
        ``30`` trades the build for the faster step.
    """

    optimization: str = DEFAULT_OPTIMIZATION
    inline_max_horizon: int = 30
    compiled_inline_max_horizon: int = 0

    def __post_init__(self) -> None:
        compiler_flags(self.optimization, name="build.optimization")
        for name in ("inline_max_horizon", "compiled_inline_max_horizon"):
            object.__setattr__(self, name, val.integer(f"build.{name}", getattr(self, name), minimum=0))


@dataclass(frozen=True)
class IpoptSettings:
    """Settings only the ``ipopt`` back-end reads.

    Attributes
    ----------
    mu_init
        Initial barrier parameter of the warm-started steps; a small value keeps a warm start
        close to the previous solution.
    """

    backends: ClassVar[tuple[str, ...]] = ("ipopt",)
    mu_init: float = 1e-4

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu_init", val.scalar("ipopt.mu_init", self.mu_init, positive=True))


@dataclass(frozen=True)
class FatropSettings:
    """Settings only the ``fatrop`` back-end reads.

    Attributes
    ----------
    mu_init
        Initial barrier parameter of the warm-started steps (as :attr:`IpoptSettings.mu_init`).
    """

    backends: ClassVar[tuple[str, ...]] = ("fatrop",)
    mu_init: float = 1e-4

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu_init", val.scalar("fatrop.mu_init", self.mu_init, positive=True))


@dataclass(frozen=True)
class SqpSettings:
    """Settings only the ``sqp`` back-end reads.

    Attributes
    ----------
    hessian
        ``"gauss-newton"`` (from the least-squares cost, default) or ``"exact"`` (the Hessian
        of the Lagrangian, regularized).
    qp_solver
        The CasADi QP plugin for the QPs (``None``: HPIPM).
    """

    backends: ClassVar[tuple[str, ...]] = ("sqp",)
    hessian: str = "gauss-newton"
    qp_solver: str | None = None

    def __post_init__(self) -> None:
        _hessian("sqp.hessian", self.hessian)
        _qp_solver("sqp.qp_solver", self.qp_solver)


@dataclass(frozen=True)
class RiccatiSettings:
    """Settings only the ``riccati`` back-end reads.

    Attributes
    ----------
    ipm_iterations
        Largest number of interior-point iterations per QP (it stops earlier once the QP is
        solved; the generated code skips the remaining ones).
    cold_start
        How a cold start (the first step, and the first after ``cold_start_after`` failures)
        is solved: ``"ipopt"`` (what ``None``, the default, means) solves it with IPOPT, whose
        interior point reaches starts the Gauss-Newton SQP does not (the approach mode's switch
        from rest on the robot's far starts: with the mode, R2's first 10 far starts reach the
        end 10 of 10 times with IPOPT's cold start, 7 of 10 with the SQP's; the race car from
        rest laps with IPOPT's and does not leave the line with the SQP's); ``"sqp"`` is the exported C
        package's own, the Gauss-Newton SQP of ``riccati`` from the controller's initial guess
        with a cold interior point, up to ``first_max_iter`` iterations, so that the Python
        controller and its package solve the same problems from step 0
        (:func:`mpfc.deploy.python_twin` sets it).
    sqp_budget, ipm_budget
        The iteration budget of a step in the loop (every step but the loop's first, whose
        cold solve runs before the loop and has ``first_max_iter``): at most ``sqp_budget`` SQP
        iterations (and ``max_iter``), and no further SQP iteration once the step's QPs have
        taken ``ipm_budget`` interior-point iterations together (so a step takes at most
        ``ipm_budget + ipm_iterations - 1``). A step that hits it reports ``max_iter`` with
        the message ``iteration budget``, and the failure policy applies. The work, not the
        wall clock, is capped, so the loop is the same on any machine and load (a wall-clock
        cap is ``max_time``); ``None`` lifts a budget. Default: no SQP budget beyond
        ``max_iter`` and 500 interior-point iterations, measured on the robot
        (``benchmarks/riccati_budget.py``): its nominal loop's hardest steps (the turn onto the
        path) need up to 89 SQP / 276 interior-point iterations at N = 20, 200 / 441 at N = 40
        and 153 / 402 at N = 80, and a smaller budget changes that loop (20 / 80 at N = 20:
        path error 0.058 against 2.5e-4; 100 / 300 at N = 80: 0.049 against 1.4e-4), while
        R2's spinning steps took up to 4,920.
    """

    backends: ClassVar[tuple[str, ...]] = ("riccati",)
    ipm_iterations: int = 50
    cold_start: str | None = None
    sqp_budget: int | None = SQP_BUDGET
    ipm_budget: int | None = IPM_BUDGET

    def __post_init__(self) -> None:
        object.__setattr__(self, "ipm_iterations", val.integer("riccati.ipm_iterations", self.ipm_iterations))
        _cold_start("riccati.cold_start", self.cold_start)
        for name in ("sqp_budget", "ipm_budget"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, val.integer(f"riccati.{name}", getattr(self, name)))


@dataclass(frozen=True)
class RtiSettings:
    """Settings only the ``rti`` back-end (real-time iteration) reads.

    Attributes
    ----------
    iterations
        Largest number of SQP iterations per step (1 = plain real-time iteration).
    tolerance
        Another iteration runs while the step's largest entry exceeds this.
    feedback
        What ``rti`` on the Riccati QP does after the measurement: ``"qp"`` (default) solves
        the QP for the measured initial state (with ``iterations=1``: the preparation solves
        it for the predicted state and the feedback moves that solution along its gains,
        keeping it where no row changes activity, which makes it the QP's solution for the
        measured state, and running the interior point otherwise; see
        :class:`~mpfc.solvers.riccati_sqp.RiccatiRtiBackend`); ``"sensitivity"`` solves it in the preparation
        for the predicted initial state (the shifted plan's) and the feedback moves that
        solution along its first-order sensitivity to the initial state (the Riccati gains
        of the interior point's last Newton system: the advanced-step controller of Zavala &
        Biegler, 2009). The feedback is then a few matrix-vector products; the input is exact
        where the measurement equals the prediction and first-order accurate around it.
    hessian
        ``"gauss-newton"`` (default) or ``"exact"`` (regularized; needs a QP plugin).
    qp_solver
        ``None`` (default) takes mpfc's Riccati interior point (``"riccati"``, see
        :mod:`mpfc.solvers.riccati_qp`) where the problem allows it (least-squares cost,
        Gauss-Newton Hessian, no terminal equalities) and HPIPM otherwise; a CasADi plugin
        name (``"hpipm"``, ``"qrqp"``, ``"piqp"``, ...) gives the active-set predictor with
        that QP solver.
    ipm_iterations
        Largest number of interior-point iterations per QP of the Riccati QP.
    cold_start
        How a cold start is solved (as :attr:`RiccatiSettings.cold_start`): ``None`` (default)
        is ``"ipopt"``; ``"sqp"``, the exported package's way, needs the Riccati QP (the
        active-set RTI has no Riccati SQP and refuses it).
    """

    backends: ClassVar[tuple[str, ...]] = ("rti",)
    iterations: int = 1
    tolerance: float = 1e-3
    feedback: str = "qp"
    hessian: str = "gauss-newton"
    qp_solver: str | None = None
    ipm_iterations: int = 50
    cold_start: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        _cold_start("rti.cold_start", self.cold_start)
        set_(self, "iterations", val.integer("rti.iterations", self.iterations))
        set_(self, "tolerance", val.scalar("rti.tolerance", self.tolerance, positive=True))
        if self.feedback not in ("qp", "sensitivity"):
            raise ConfigurationError(f"rti.feedback: expected 'qp' or 'sensitivity', got {self.feedback!r}")
        if self.feedback == "sensitivity" and self.iterations != 1:
            raise ConfigurationError(
                f"rti.feedback: 'sensitivity' is one real-time iteration (rti.iterations=1), got iterations={self.iterations}")
        _hessian("rti.hessian", self.hessian)
        _qp_solver("rti.qp_solver", self.qp_solver)
        set_(self, "ipm_iterations", val.integer("rti.ipm_iterations", self.ipm_iterations))


_BACKEND_RECORDS: dict[str, Any] = {"ipopt": IpoptSettings, "fatrop": FatropSettings, "sqp": SqpSettings,
                                     "riccati": RiccatiSettings, "rti": RtiSettings}
"""The per-back-end fields of :class:`SolverOptions` and their record types."""


@dataclass(frozen=True)
class SolverOptions:
    """Options of the per-step OCP solve.

    Attributes
    ----------
    backend
        ``"auto"`` (default), ``"ipopt"``, ``"fatrop"``, ``"sqp"``, ``"riccati"`` or ``"rti"``;
        see :mod:`mpfc.solvers`. ``"auto"`` lets the controller choose from the problem's
        features: ``riccati`` where it takes all of them, ``ipopt`` otherwise
        (:func:`mpfc.solvers.choice.choose_backend`, which says why); the settings of one
        back-end (``ipopt``, ``riccati``, ...) need that back-end named. A named back-end is
        never changed.
    compiled
        Generate C code for the solver's functions, compile it with the machine's C compiler
        and cache it on disk (see :mod:`mpfc.ocp.codegen`); falls back to interpreted evaluation
        with a warning when there is no compiler.
    cache_dir
        Where compiled code is cached (default: ``$MPFC_CACHE_DIR`` or ``~/.cache/mpfc``).
    max_iter
        Iteration cap per step (IPOPT, FATROP, SQP and Riccati SQP iterations; ``rti`` has
        :attr:`RtiSettings.iterations`).
    max_time
        Wall-time cap per step in the loop (s), or ``None``. IPOPT checks it once per
        iteration, ``riccati`` once per SQP iteration; for every back-end a solve that took
        longer is reported as ``TIME_LIMIT`` and the fallback applies. The cold first solve,
        which runs before the loop, is not capped by it (``first_max_iter`` caps it).
    first_max_iter
        Iteration cap of a cold solve (IPOPT's, or the SQP's of ``riccati`` and ``rti`` with
        their default ``cold_start``).
    first_mu_init
        Initial barrier parameter of a cold IPOPT solve.
    tol
        Convergence tolerance (IPOPT/FATROP ``tol``, SQP primal tolerance).
    tol_du
        SQP dual (stationarity) tolerance (``sqp``, ``riccati``, and the cold start of an
        exported package); the robot's cost is scaled by 1e5.
    raw
        Extra options passed unchanged to the back-end's CasADi solver.
    build
        What code is generated and how it is compiled (:class:`BuildSettings`).
    ipopt, fatrop, sqp, riccati, rti
        The settings only that back-end reads (:class:`IpoptSettings`, :class:`FatropSettings`,
        :class:`SqpSettings`, :class:`RiccatiSettings`, :class:`RtiSettings`); the others
        must stay at their defaults (:meth:`with_backend` moves options to another back-end).
    """

    backend: str = AUTO
    compiled: bool = False
    cache_dir: str | None = None
    max_iter: int = 200
    max_time: float | None = None
    first_max_iter: int = 500
    first_mu_init: float = 1e-1
    tol: float = 1e-8
    tol_du: float = 1e-4
    raw: Mapping[str, Any] = field(default_factory=dict)
    build: BuildSettings = field(default_factory=BuildSettings)
    ipopt: IpoptSettings = field(default_factory=IpoptSettings)
    fatrop: FatropSettings = field(default_factory=FatropSettings)
    sqp: SqpSettings = field(default_factory=SqpSettings)
    riccati: RiccatiSettings = field(default_factory=RiccatiSettings)
    rti: RtiSettings = field(default_factory=RtiSettings)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.backend != AUTO and (not isinstance(self.backend, str) or self.backend not in backend_names()):
            raise ConfigurationError(f"backend: expected {AUTO!r} or one of {list(backend_names())}, got {self.backend!r}")
        set_(self, "compiled", bool(self.compiled))
        if self.cache_dir is not None and not isinstance(self.cache_dir, (str, os.PathLike)):
            raise ConfigurationError(f"cache_dir: expected a directory path, got {self.cache_dir!r}")
        set_(self, "max_iter", val.integer("max_iter", self.max_iter))
        set_(self, "first_max_iter", val.integer("first_max_iter", self.first_max_iter))
        if self.max_time is not None:
            set_(self, "max_time", val.scalar("max_time", self.max_time, positive=True))
        for name in ("tol", "tol_du", "first_mu_init"):
            set_(self, name, val.scalar(name, getattr(self, name), positive=True))
        if not isinstance(self.raw, Mapping):
            raise ConfigurationError(f"raw: expected a mapping of solver options, got {self.raw!r}")
        set_(self, "raw", MappingProxyType(dict(self.raw)))
        if not isinstance(self.build, BuildSettings):
            raise ConfigurationError(f"build: expected a BuildSettings, got {type(self.build).__name__}")
        for name, cls in _BACKEND_RECORDS.items():
            record = getattr(self, name)
            if not isinstance(record, cls):
                raise ConfigurationError(f"{name}: expected a {cls.__name__}, got {type(record).__name__}")
            if self.backend not in cls.backends and record != cls():
                changed = [f.name for f in dataclasses.fields(record) if getattr(record, f.name) != getattr(cls(), f.name)]
                raise ConfigurationError(
                    f"{name}: backend {self.backend!r} does not read {cls.__name__} (set {changed}); expected the "
                    f"defaults, or backend={cls.backends[0]!r} (SolverOptions.with_backend moves options to another back-end)")

    @property
    def settings(self) -> Any:
        """The record of the settings only the chosen back-end reads (e.g. ``rti`` for ``"rti"``)."""
        return getattr(self, self.backend) if self.backend in _BACKEND_RECORDS else None

    def with_backend(self, backend: str) -> SolverOptions:
        """These options for another back-end: the common fields kept, the new back-end's record
        made from the old one's fields of the same name (``hessian`` and ``qp_solver`` between
        ``sqp`` and ``rti``, ``ipm_iterations`` and ``cold_start`` between ``riccati`` and ``rti``, ``mu_init``
        between ``ipopt`` and ``fatrop``), every other record at its defaults (all of them for ``"auto"``)."""
        new: dict[str, Any] = {name: cls() for name, cls in _BACKEND_RECORDS.items()}
        if backend == AUTO:
            return dataclasses.replace(self, backend=AUTO, **new)
        backend_class(backend)
        old = self.settings
        cls = _BACKEND_RECORDS.get(backend)
        if cls is not None and old is not None:
            shared = {f.name for f in dataclasses.fields(cls)} & {f.name for f in dataclasses.fields(old)}
            new[backend] = cls(**{k: getattr(old, k) for k in shared})
        return dataclasses.replace(self, backend=backend, **new)


_COMMON_KEYS = ("backend", "compiled", "cache_dir", "max_iter", "max_time", "first_max_iter", "first_mu_init", "tol",
                "tol_du", "raw")
FILE_KEYS: Mapping[str, Mapping[str, tuple[str, str]]] = MappingProxyType({
    "mu_init": {"ipopt": ("ipopt", "mu_init"), "fatrop": ("fatrop", "mu_init")},
    "hessian": {"sqp": ("sqp", "hessian"), "rti": ("rti", "hessian")},
    "qp_solver": {"sqp": ("sqp", "qp_solver"), "rti": ("rti", "qp_solver")},
    "ipm_iterations": {"riccati": ("riccati", "ipm_iterations"), "rti": ("rti", "ipm_iterations")},
    "cold_start": {"riccati": ("riccati", "cold_start"), "rti": ("rti", "cold_start")},
    "sqp_budget": {"riccati": ("riccati", "sqp_budget")},
    "ipm_budget": {"riccati": ("riccati", "ipm_budget")},
    "rti_iterations": {"rti": ("rti", "iterations")},
    "rti_tolerance": {"rti": ("rti", "tolerance")},
    "rti_feedback": {"rti": ("rti", "feedback")},
    "optimization": {"*": ("build", "optimization")},
    "inline_max_horizon": {"*": ("build", "inline_max_horizon")},
    "compiled_inline_max_horizon": {"*": ("build", "compiled_inline_max_horizon")},
})
"""The flat keys of a problem file's ``[solver]`` table that are not :class:`SolverOptions`'
common fields: key -> {back-end (``"*"``: every one) -> (record field, its field)}."""
KEYS: tuple[str, ...] = ("backend", "compiled", "cache_dir", "max_iter", "max_time", "first_max_iter", "tol", "tol_du",
                         "mu_init", "first_mu_init", "hessian", "qp_solver", "rti_iterations", "rti_tolerance",
                         "rti_feedback", "ipm_iterations", "cold_start", "sqp_budget", "ipm_budget", "raw", "optimization", "inline_max_horizon",
                         "compiled_inline_max_horizon")
"""Every key a problem file's ``[solver]`` table takes (the common fields and :data:`FILE_KEYS`)."""


def options_from_keys(keys: Mapping[str, Any], *, name: str = "solver") -> SolverOptions:
    """:class:`SolverOptions` from the flat keys of a problem file's ``[solver]`` table (the
    common fields by their names, the others by :data:`FILE_KEYS`); a key the chosen back-end
    does not read is refused, naming it (``name.key``)."""
    unknown = sorted(set(keys) - set(KEYS))
    if unknown:
        raise ConfigurationError(f"{name}.{unknown[0]}: expected one of {list(KEYS)}, got an unknown key")
    backend = keys.get("backend", AUTO)
    if backend != AUTO and (not isinstance(backend, str) or backend not in backend_names()):
        raise ConfigurationError(f"{name}.backend: expected {AUTO!r} or one of {list(backend_names())}, got {backend!r}")
    common = {k: v for k, v in keys.items() if k in _COMMON_KEYS}
    records: dict[str, dict[str, Any]] = {}
    for key in keys.keys() & FILE_KEYS.keys():
        where = FILE_KEYS[key].get(backend) or FILE_KEYS[key].get("*")
        if where is None:
            raise ConfigurationError(
                f"{name}.{key}: backend {backend!r} does not read it (an option of {sorted(FILE_KEYS[key])}); "
                f"expected one of {[k for k in KEYS if k in _COMMON_KEYS or _reads(backend, k)]}")
        records.setdefault(where[0], {})[where[1]] = keys[key]
    try:
        built: dict[str, Any] = {rec: (BuildSettings if rec == "build" else _BACKEND_RECORDS[rec])(**fields)
                 for rec, fields in records.items()}
        return SolverOptions(**common, **built)
    except ConfigurationError as exc:  # named by the file's key (rti_feedback), not the record's (rti.feedback)
        message = str(exc)
        for key, places in FILE_KEYS.items():
            for rec, fld in places.values():
                message = message.replace(f"{rec}.{fld}:", f"{key}:")
        raise ConfigurationError(f"{name}.{message}") from exc


def _reads(backend: str, key: str) -> bool:
    where = FILE_KEYS.get(key, {})
    return backend in where or "*" in where
