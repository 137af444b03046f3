"""What every back-end shares: the solve's output, the base class with the cold first solve
(IPOPT), IPOPT's options, the mapping of nlpsol statuses, and the compiled-function helpers."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import casadi as ca
import numpy as np

from mpfc.ocp.codegen import BuildInfo, build_function, build_functions
from mpfc.ocp.transcription import Transcription
from mpfc.solvers.status import STATUS_TABLES, SolverStatus, fatrop_status, ipopt_status, sqpmethod_status

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.solvers.options import SolverOptions

__all__ = ["SolveOutput", "Backend", "ipopt_options", "nlpsol_status", "compiled_function", "compiled_functions"]


@dataclass(frozen=True, eq=False)
class SolveOutput:
    """One solve: primal/dual solution, status, iterations and times (s).

    The arrays are the caller's: a back-end returns arrays it does not write again (the
    controller's record of the step reads ``x`` when its predictions are first accessed)."""

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    f: float
    status: SolverStatus
    iterations: int
    message: str
    solve_time: float
    feedback_time: float


def nlpsol_status(stats: dict[str, Any], plugin: str) -> tuple[SolverStatus, str]:
    """A :class:`SolverStatus` and message from a CasADi nlpsol's ``stats()`` (tables of
    :mod:`mpfc.solvers.status`; an unknown outcome is ``SOLVER_INTERNAL`` with the raw value)."""
    raw = stats.get("return_status", "unknown")
    message = str(raw)
    if plugin == "ipopt":
        known = message in STATUS_TABLES["ipopt"]
        return ipopt_status(message), message if known else f"unknown IPOPT status {raw!r}"
    if plugin == "fatrop":
        if not message.lstrip("-").isdigit():
            return SolverStatus.SOLVER_INTERNAL, f"unknown FATROP status {raw!r}"
        status, text = fatrop_status(int(message))
        if status is SolverStatus.SUCCESS and not stats.get("success", True):
            status = SolverStatus.FAILED
        return status, text
    status = sqpmethod_status(message, bool(stats.get("success", False)))
    known = message in STATUS_TABLES["sqpmethod"] or status.ok
    return status, message if known else f"unknown sqpmethod status {raw!r}"


def ipopt_options(options: SolverOptions, mu_init: float, *, warm: bool) -> dict[str, Any]:
    """IPOPT's nlpsol options for ``options`` (warm: start at the given primal and dual point)."""
    opts: dict[str, Any] = {
        "expand": True,
        "print_time": False,
        "error_on_fail": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": options.max_iter,
        "ipopt.tol": options.tol,
        "ipopt.mu_init": mu_init,
    }
    if warm:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_bound_frac": 1e-9,
                "ipopt.warm_start_slack_bound_push": 1e-9,
                "ipopt.warm_start_slack_bound_frac": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9,
            }
        )
    if options.max_time is not None:
        opts["ipopt.max_wall_time"] = options.max_time
    return opts


class _WallCap(ca.Callback):
    """IPOPT's intermediate callback on a capped solve (the cold start inside the loop, and the
    ``ipopt`` back-end's warm solve): it stops IPOPT (with ``User_Requested_Stop``, reported as
    ``time_limit``) at an iteration when the next one, as long as the longest interval so far
    (IPOPT's set-up before iteration 0 included), would end past ``cap``. IPOPT's own
    ``max_wall_time`` is checked only after an iteration, so a solve passed the cap by up to
    the iteration in flight (a cold set-up of ~2.5-4.4 ms at a 5 ms cap, or an iteration with
    line-search trials or inertia corrections)."""

    def __init__(self, nlp: dict[str, Any], cap: float) -> None:
        ca.Callback.__init__(self)
        self.cap = cap
        self._sizes = {"x": nlp["x"].numel(), "g": nlp["g"].numel(), "p": nlp["p"].numel() if "p" in nlp else 0}
        self.clock = time.perf_counter
        self.t0 = self.last = self.longest = 0.0
        self.stopped = False
        self.construct("mpfc_wall_cap", {})

    def start(self) -> None:
        """Reset the clock: call right before the solve."""
        self.t0 = self.last = self.clock()
        self.longest = 0.0
        self.stopped = False

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        n = ca.nlpsol_out(i)
        size = {"f": 1, "x": self._sizes["x"], "lam_x": self._sizes["x"], "g": self._sizes["g"],
                "lam_g": self._sizes["g"], "lam_p": self._sizes["p"]}[n]
        return ca.Sparsity.dense(size, 1)

    def eval(self, arg: Any) -> list[int]:
        now = self.clock()
        self.longest = max(self.longest, now - self.last)
        self.last = now
        if now - self.t0 + self.longest > self.cap:
            self.stopped = True
            return [1]
        return [0]


class Backend:
    """Base class: solves the transcription's NLP for given parameters and warm start.

    A subclass sets ``name`` and ``layout`` (the transcription layout it needs) and is
    registered once with :func:`mpfc.solvers.registry.register`.
    """

    name: ClassVar[str] = "base"
    layout: ClassVar[str] = "bounds"
    soft_constraints: ClassVar[bool] = False  # can its transcription carry the slacks of mpfc.problem.soft?

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        self.tr = tr
        self.options = options
        self.build: BuildInfo = BuildInfo(False, False, None, 0.0)
        self._warm_start: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._capped: tuple[ca.Function, _WallCap] | None = None
        if not self.ipopt_cold_start(options):
            return  # a back-end with its own cold start builds no IPOPT
        opts = ipopt_options(options, options.first_mu_init, warm=False)
        opts["ipopt.max_iter"] = options.first_max_iter
        opts.pop("ipopt.max_wall_time", None)  # the cold first solve runs before the loop: no real-time cap
        opts.update(options.raw if options.backend == "ipopt" else {})
        self._first = ca.nlpsol("mpfc_first", "ipopt", tr.nlp, opts)
        # the cold start inside the loop (after failures) has the step's max_time; built here,
        # not at its first use, so that its construction (~1 s) is never inside a step
        if options.max_time is not None:
            cap = _WallCap(tr.nlp, options.max_time)
            self._capped = (ca.nlpsol("mpfc_cold", "ipopt", tr.nlp, {**opts, "ipopt.max_wall_time": options.max_time,
                                                                   "iteration_callback": cap}), cap)

    @classmethod
    def ipopt_cold_start(cls, options: SolverOptions) -> bool:
        """Whether this back-end solves its cold starts with IPOPT (:meth:`solve_first`); a
        back-end with a cold start of its own overrides both."""
        return True

    @classmethod
    def create(cls, tr: Transcription, options: SolverOptions) -> Backend:
        """The back-end for ``tr`` and ``options`` (a subclass may pick a variant here)."""
        return cls(tr, options)

    # the cold first step, common to all back-ends
    def solve_first(self, x0: np.ndarray, params: np.ndarray, *, capped: bool = False) -> SolveOutput:
        """Solve from a cold start with IPOPT.

        ``capped``: a cold start inside the loop (after failures), which has the step's
        ``max_time`` like every other step (IPOPT's ``max_wall_time``); the loop's first
        solve, before the loop starts, is not capped.
        """
        lbx, ubx = self.tr.bounds(params)
        if not capped or self._capped is None:
            return self._call(self._first, "ipopt", x0, params, lbx, ubx, None, None)
        return self._call_capped(*self._capped, x0, params, lbx, ubx, None, None)

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """Solve warm-started from primal ``x0`` and duals ``lam_x``, ``lam_g``."""
        raise NotImplementedError

    # the real-time split; a back-end without a preparation phase solves it all in feedback()
    def prepare(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """Work before the measurement, at the warm start ``x0`` (its initial stage the predicted
        state) and the predicted parameters ``params``; by default only kept for :meth:`feedback`."""
        self._warm_start = (x0, params, lam_x, lam_g)

    def feedback(self, params: np.ndarray) -> SolveOutput:
        """The solve for the measured parameters ``params`` from the prepared warm start."""
        if self._warm_start is None:
            raise RuntimeError(f"{type(self).__name__}.feedback: call prepare() first")
        x0, _, lam_x, lam_g = self._warm_start
        return self.solve(x0, params, lam_x, lam_g)

    def _fix_initial(self, x0: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The guess with its initial stage set to the (fixed) measured z_init."""
        x = x0.copy()
        x[self.tr.z_index[0]] = params[: self.tr.ocp.nz]
        return x

    def _call_capped(self, solver: ca.Function, cap: _WallCap, x0: np.ndarray, params: np.ndarray, lbx: np.ndarray,
                     ubx: np.ndarray, lam_x: np.ndarray | None, lam_g: np.ndarray | None) -> SolveOutput:
        """An IPOPT solve with the :class:`_WallCap` ``cap`` as its iteration callback."""
        cap.start()
        out = self._call(solver, "ipopt", x0, params, lbx, ubx, lam_x, lam_g)
        if cap.stopped:
            return dataclasses.replace(
                out, status=SolverStatus.TIME_LIMIT,
                message=f"max_time (the next IPOPT iteration, as long as its longest interval so far "
                        f"{cap.longest * 1e3:.3g} ms, would pass it)")
        return out

    def _call(
        self,
        solver: ca.Function,
        plugin: str,
        x0: np.ndarray,
        params: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lam_x: np.ndarray | None,
        lam_g: np.ndarray | None,
    ) -> SolveOutput:
        tr = self.tr
        args: dict[str, Any] = {"x0": self._fix_initial(x0, params), "p": params, "lbx": lbx, "ubx": ubx, "lbg": tr.lbg, "ubg": tr.ubg}
        if lam_x is not None:
            args["lam_x0"] = lam_x
            args["lam_g0"] = lam_g
        t0 = time.perf_counter()
        sol = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        status, message = nlpsol_status(stats, plugin)
        return SolveOutput(
            x=np.asarray(sol["x"]).ravel(),
            lam_x=np.asarray(sol["lam_x"]).ravel(),
            lam_g=np.asarray(sol["lam_g"]).ravel(),
            f=float(sol["f"]),
            status=status,
            iterations=int(stats.get("iter_count", -1)),
            message=message,
            solve_time=elapsed,
            feedback_time=elapsed,
        )


def compiled_function(fn: ca.Function, options: SolverOptions) -> tuple[ca.Function, BuildInfo]:
    """``fn``, generated as C and compiled when ``options.compiled`` (see :mod:`mpfc.ocp.codegen`)."""
    return build_function(fn, compiled=options.compiled, cache_dir=options.cache_dir,
                          optimization=options.build.optimization)


def compiled_functions(fns: tuple[ca.Function, ...], options: SolverOptions) -> tuple[list[ca.Function], BuildInfo]:
    """Several functions generated into one C file and compiled into one library when
    ``options.compiled`` (their common dependencies once; see :func:`~mpfc.ocp.codegen.build_functions`)."""
    return build_functions(fns, compiled=options.compiled, cache_dir=options.cache_dir,
                           optimization=options.build.optimization)
