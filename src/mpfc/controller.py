"""The receding-horizon controller: compile a problem once, then ``step(x)`` each sample."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _validate as val
from .codegen import BuildInfo
from .errors import ConfigurationError, SolverError
from .problem import PathFollowingProblem, TrackingProblem
from .projection import Projector
from .solvers import Backend, SolverOptions, SolverStatus, layout_of, make_backend
from .transcription import MultipleShooting, Transcription

__all__ = ["ControlStep", "Controller"]


@dataclass(frozen=True, eq=False)
class ControlStep:
    """The record of one controller step (immutable).

    Attributes
    ----------
    u
        The input to apply on [t_k, t_k + dt] (paper eq. 9).
    v
        The virtual input of the first interval (NaN for tracking).
    theta
        theta(t_k): the projection (8a) for path following, theta_ref(t_k) for tracking.
    t_pred, x_pred, u_pred, theta_pred, v_pred
        The predicted trajectories ((N+1,), (N+1, nx), (N, nu), (N+1,), (N,)).
    status
        The solver's outcome. ``fallback`` says whether the input came from the shifted
        previous plan (or, at the first step, the clipped solver iterate) instead.
    iterations, solve_time
        Solver iterations and wall time of the solve (s).
    feedback_time
        The part of ``solve_time`` after the measurement (s): the feedback phase of ``rti``,
        the whole solve for the other back-ends.
    cost
        The optimal value V_k of the OCP (NaN on failure).
    message
        The solver's own status text.
    """

    u: np.ndarray
    v: float
    theta: float
    t_pred: np.ndarray
    x_pred: np.ndarray
    u_pred: np.ndarray
    theta_pred: np.ndarray
    v_pred: np.ndarray
    status: SolverStatus
    fallback: bool
    iterations: int
    solve_time: float
    feedback_time: float
    cost: float
    message: str

    @property
    def success(self) -> bool:
        """True when the solve converged and its input was applied."""
        return self.status.ok and not self.fallback


def _freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


class Controller:
    """Model predictive (path-following or tracking) controller built once from a problem.

    Parameters
    ----------
    problem
        A :class:`~mpfc.PathFollowingProblem` or :class:`~mpfc.TrackingProblem`.
    options
        :class:`SolverOptions` for the per-step solve.
    projection
        How theta(t_k) is obtained (path following only): ``"closest"`` for the constrained
        projection of eq. (8a), or ``"carry"`` to take theta from the previous prediction
        (the first step projects). A problem with ``error_model = "contouring"`` always
        carries (theta is a free state of the prediction, not projected).
    strict
        Raise :class:`~mpfc.SolverError` on a failed solve instead of applying the fallback.
    projection_grid
        Grid size of the projection's global search (default: chosen from the path's
        length and curvature, see :class:`~mpfc.Projector`).
    """

    def __init__(
        self,
        problem: PathFollowingProblem | TrackingProblem,
        *,
        options: SolverOptions | None = None,
        projection: str = "closest",
        strict: bool = False,
        projection_grid: int | None = None,
    ) -> None:
        if not isinstance(problem, (PathFollowingProblem, TrackingProblem)):
            raise ConfigurationError(
                f"problem: expected a PathFollowingProblem or TrackingProblem, got {type(problem).__name__}"
            )
        if projection not in ("closest", "carry"):
            raise ConfigurationError(f"projection: expected 'closest' or 'carry', got {projection!r}")
        self.problem = problem
        self.options = options if options is not None else SolverOptions()
        if not isinstance(self.options, SolverOptions):
            raise ConfigurationError(f"options: expected SolverOptions, got {type(self.options).__name__}")
        if getattr(problem, "error_model", "projection") == "contouring":
            projection = "carry"  # the contouring model has no projection (8a)
        self.projection = projection
        self.strict = bool(strict)
        self.tracking = isinstance(problem, TrackingProblem)
        layout = layout_of(self.options.backend)
        self.transcription: Transcription = MultipleShooting(
            problem.horizon, problem.dt, problem.substeps, layout=layout
        ).transcribe(problem.ocp())
        self.projector = Projector(problem.path, indices=problem.projection_indices, grid=projection_grid)
        self.backend: Backend = make_backend(self.transcription, self.options)
        self.reset()

    def export(self, out: str | os.PathLike[str], *, x0: Any = None, steps: int = 150) -> Any:
        """Write this controller as a standalone C99 package into ``out`` (:func:`mpfc.deploy.export`).

        Back-ends ``rti`` (on the Riccati QP) and ``riccati`` only; others are refused with
        the reason. The package's cold start is the Gauss-Newton SQP (it has no IPOPT).
        Returns the :class:`mpfc.deploy.ExportedPackage`.
        """
        from .deploy import export

        return export(self, out, x0=x0, steps=steps)

    @property
    def build(self) -> BuildInfo:
        """How the back-end's solver was built: compiled or not, cache hit, construction and
        compile seconds, size of the generated C code (see :class:`~mpfc.codegen.BuildInfo`)."""
        return self.backend.build

    def reset(self) -> None:
        """Forget the previous solution and theta (start a new closed loop)."""
        self._x_opt: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._plan: tuple[np.ndarray, int] | None = None  # (w trajectory, age in steps)
        self._theta_prev: float | None = None
        self._theta_carry: float | None = None
        self._k = 0

    # -- per step -------------------------------------------------------------------------
    def initial_theta(self, x: np.ndarray, t: float) -> float:
        """theta(t_k) for state ``x`` at time ``t`` (does not change the controller)."""
        p = self.problem
        if isinstance(p, TrackingProblem):
            return float(p.theta_ref(t))
        if self.projection == "carry" and self._theta_carry is not None:
            return float(np.clip(self._theta_carry, p.theta_start, p.theta_end))
        y = p.model.output_of(x)[list(self.projector.indices)]
        return self.projector.project(y, self._theta_prev)

    def _parameters(self, x: np.ndarray, theta: float, t: float) -> np.ndarray:
        p = self.problem
        if isinstance(p, TrackingProblem):
            N, dt = p.horizon, p.dt
            grid = t + dt * np.arange(N + 1)
            th = p.theta_ref(grid)
            rates = np.diff(th) / dt
            return np.r_[x, theta, rates]
        return np.r_[x, theta]

    def _initial_guess(self, x: np.ndarray, theta: float) -> np.ndarray:
        tr = self.transcription
        N = tr.horizon
        z = np.tile(np.r_[x, theta], (N + 1, 1))
        w_mid = 0.5 * (np.where(np.isfinite(tr.ocp.w_lb), tr.ocp.w_lb, 0) + np.where(np.isfinite(tr.ocp.w_ub), tr.ocp.w_ub, 0))
        w = np.tile(w_mid, (N, 1))
        return tr.pack(z, w)

    def step(self, x: Any, t: float | None = None) -> ControlStep:
        """Solve the OCP at measured state ``x`` (time ``t`` for tracking) and return the step.

        ``t`` defaults to ``k * dt`` for the k-th call since :meth:`reset`.
        """
        p = self.problem
        tr = self.transcription
        xv = val.vector("x", x, p.model.nx)
        tk = self._k * p.dt if t is None else val.scalar("t", t)
        theta = self.initial_theta(xv, tk)
        params = self._parameters(xv, theta, tk)
        if not np.isfinite(params).all():
            raise ConfigurationError(f"x: the solver parameters are not finite: {params.tolist()}")
        # x0's initial stage is the predicted one (the shifted plan): the back-ends fix it to
        # the measurement themselves, and RTI linearizes at the prediction
        if self._x_opt is None or self._lam_x is None or self._lam_g is None:
            x0 = self._initial_guess(xv, theta)
            out = self.backend.solve_first(x0, params)
        else:
            x0 = tr.shift(self._x_opt)
            lx, lg = tr.shift_multipliers(self._lam_x, self._lam_g)
            out = self.backend.solve(x0, params, lx, lg)
        status, message, iterations, elapsed = out.status, out.message, out.iterations, out.solve_time
        xo = out.x
        if status.ok and not np.isfinite(xo).all():
            status = SolverStatus.NUMERICAL_ERROR
        if status.ok and self.options.max_time is not None and elapsed > self.options.max_time:
            status, message = SolverStatus.TIME_LIMIT, f"{message}; took {elapsed * 1e3:.3g} ms > max_time"
        if not np.isfinite(xo).all():
            xo = np.where(np.isfinite(xo), xo, x0)
        z, w = tr.unpack(xo)
        fallback = False
        cost = out.f if status.ok else float("nan")
        if status.ok:
            self._x_opt = xo
            self._lam_x = out.lam_x
            self._lam_g = out.lam_g
            # interior-point iterates may sit ~tol outside the bounds: report them clipped
            u_all = np.clip(w, tr.ocp.w_lb, tr.ocp.w_ub)
            self._plan = (u_all.copy(), 0)
        else:
            if self.strict:
                raise SolverError(
                    f"step {self._k}: the OCP solve failed with {status.value} ({message}) after "
                    f"{iterations} iterations at x = {xv.tolist()}, theta = {theta:.6g}"
                )
            fallback = True
            if self._plan is not None:
                plan, age = self._plan
                shifted = np.vstack([plan[min(age + 1, len(plan) - 1):], np.repeat(plan[-1:], age + 1, axis=0)])[: len(plan)]
                self._plan = (plan, age + 1)
                u_all = shifted
                # keep the shifted plan as the next warm start
                if self._x_opt is not None:
                    self._x_opt = tr.shift(self._x_opt)
            else:
                u_all = np.clip(np.nan_to_num(w), tr.ocp.w_lb, tr.ocp.w_ub)
        nx = p.model.nx
        nu = p.model.nu
        u = np.clip(u_all[0, :nu], p.model.u_lb, p.model.u_ub)
        v = float(u_all[0, nu]) if not self.tracking else float("nan")
        x_pred = z[:, :nx].copy()
        th_pred = z[:, nx].copy()
        u_pred = u_all[:, :nu].copy()
        v_pred = u_all[:, nu].copy() if not self.tracking else np.full(tr.horizon, np.nan)
        t_pred = tk + p.dt * np.arange(tr.horizon + 1)
        _freeze(u, x_pred, th_pred, u_pred, v_pred, t_pred)
        if not self.tracking:
            self._theta_prev = theta
            self._theta_carry = float(th_pred[1]) if status.ok else theta
        self._k += 1
        return ControlStep(
            u=u,
            v=v,
            theta=float(theta),
            t_pred=t_pred,
            x_pred=x_pred,
            u_pred=u_pred,
            theta_pred=th_pred,
            v_pred=v_pred,
            status=status,
            fallback=fallback,
            iterations=iterations,
            solve_time=elapsed,
            feedback_time=out.feedback_time,
            cost=cost,
            message=message,
        )
