"""Closed-loop simulation: controller + plant, with accurate integration of the applied input."""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from . import _validate as val
from .approach import Approach, ApproachMode
from .codegen import CASADI_VERSION
from .controller import Controller
from .errors import ConfigurationError, SolverError
from .model import Model
from .policy import nearest_zero
from .problem import TrackingProblem
from .result import SimulationResult, Violation, ViolationCheck
from .transcription import Transcription

__all__ = ["Plant", "simulate"]


class Plant:
    """The simulated system: a model (possibly not the controller's) plus an additive disturbance.

    Each interval is integrated by CVODES with tight tolerances, the input held constant.

    Parameters
    ----------
    model
        The plant's dynamics; states and inputs must match the controller's model.
    dt
        Interval length (s).
    disturbance
        Optional ``d(t, x)`` added to the state derivative, written with CasADi operations
        (``t`` is a scalar symbol, ``x`` a column).
    tol
        CVODES relative and absolute tolerance.
    """

    def __init__(
        self,
        model: Model,
        dt: float,
        *,
        disturbance: Callable[[Any, Any], Any] | None = None,
        tol: float = 1e-11,
    ) -> None:
        if not isinstance(model, Model):
            raise ConfigurationError(f"model: expected an mpfc.Model, got {type(model).__name__}")
        self.model = model
        self.dt = val.scalar("dt", dt, positive=True)
        tol = val.scalar("tol", tol, positive=True)
        x = ca.SX.sym("x", model.nx)
        u = ca.SX.sym("u", model.nu)
        t0 = ca.SX.sym("t0")
        tau = ca.SX.sym("tau")
        rhs = model.f(x, u)
        if disturbance is not None:
            try:
                d = ca.SX(disturbance(t0 + tau, x))
            except Exception as exc:
                raise ConfigurationError(
                    f"disturbance: calling d(t, x) on CasADi symbols failed ({type(exc).__name__}: {exc})"
                ) from exc
            if d.numel() != model.nx:
                raise ConfigurationError(
                    f"disturbance: expected {model.nx} entries (one per state), got shape {d.shape}"
                )
            rhs = rhs + ca.vec(d)
        dae = {"t": tau, "x": x, "p": ca.vertcat(u, t0), "ode": rhs}
        self._integrator = ca.integrator(
            "plant", "cvodes", dae, 0.0, self.dt, {"abstol": tol, "reltol": tol, "max_num_steps": 100000}
        )

    def advance(self, x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        """The state at t + dt from ``x`` at ``t`` under the constant input ``u``."""
        out = self._integrator(x0=x, p=np.r_[u, t])
        return np.asarray(out["xf"]).ravel()


def simulate(
    controller: Controller,
    x0: Any,
    *,
    duration: float,
    plant: Plant | Model | None = None,
    disturbance: Callable[[Any, Any], Any] | None = None,
    settle_time: float = 2.0,
    stop_at_end: bool = True,
    end_tolerance: float = 0.02,
    progress: bool = False,
    measurement_noise: Any = None,
    rng: np.random.Generator | None = None,
    measurement: Callable[[float, np.ndarray], Any] | None = None,
    input_delay: int = 0,
    stall_time: float | None = 3.0,
    stall_tolerance: float = 1e-3,
    approach: ApproachMode | Approach | None = None,
) -> SimulationResult:
    """Run the closed loop from ``x0`` for ``duration`` seconds.

    Parameters
    ----------
    controller
        The controller; it is :meth:`~Controller.reset` first.
    x0
        Initial plant state.
    duration
        Simulated time (s); ``round(duration / dt)`` steps.
    plant
        The plant: a :class:`Plant`, a :class:`~mpfc.Model` (integrated like the nominal
        plant) or ``None`` for the controller's own model.
    disturbance
        ``d(t, x)`` added to the plant's state derivative (only when ``plant`` is not a
        :class:`Plant`).
    settle_time
        Path-error metrics are taken over t >= settle_time (s).
    stop_at_end
        Stop once the output is within ``end_tolerance`` of the path's end (and, for path
        following, theta within ``end_tolerance`` of theta_end).
    end_tolerance
        Distance that counts as having reached the path's end.
    progress
        Show a progress bar on stderr.
    measurement_noise
        Standard deviations (one per state) of Gaussian noise added to the state the
        controller measures; the recorded ``x`` and path errors are the plant's true ones.
    rng
        The generator of that noise (required with ``measurement_noise``).
    measurement
        ``measurement(t, x) -> x_measured``: what the controller is given instead of the
        plant state (noise, a faulty sensor); the result records the true state.
    input_delay
        Steps by which the applied input lags the controller's (the first steps apply the
        input nearest zero).
    stall_time, stall_tolerance
        Path following only: the loop is reported *stalled* (``SimulationResult.stalled_at``)
        at the first t_k >= ``stall_time`` at which theta and the path error have both
        changed by less than ``stall_tolerance`` over the last ``stall_time`` seconds while
        the output is farther than ``end_tolerance`` from the path's end. ``None``: no check.
    approach
        Path following only: the approach mode (:mod:`mpfc.approach`): an
        :class:`~mpfc.ApproachMode` (its twin controller is built here) or a prebuilt
        :class:`~mpfc.Approach` of this ``controller``. Steps it made are marked in
        ``SimulationResult.approach``; their stage costs are the approach problem's.

    Every step, the applied input (its bounds and the model's constraints c(x, u) <= 0) and
    the plant state reached (its bounds) are checked by mpfc itself, not taken from the
    solver: ``SimulationResult.violations`` lists every violation (step, name, magnitude).

    Returns
    -------
    SimulationResult
        Also when a solve fails: failures are recorded and the fallback applied. With a
        ``strict`` controller the :class:`~mpfc.SolverError` carries ``partial_result``, the
        steps completed so far; so does the ``SolverError`` raised when the plant's
        integration fails, and a ``KeyboardInterrupt`` (Ctrl-C) during a long run.
    """
    if not isinstance(controller, Controller):
        raise ConfigurationError(f"controller: expected an mpfc.Controller, got {type(controller).__name__}")
    problem = controller.problem
    model = problem.model
    dt = problem.dt
    xk = val.vector("x0", x0, model.nx)
    duration = val.scalar("duration", duration, positive=True)
    settle_time = val.scalar("settle_time", settle_time, nonnegative=True)
    end_tolerance = val.scalar("end_tolerance", end_tolerance, positive=True)
    input_delay = val.integer("input_delay", input_delay, minimum=0)
    if stall_time is not None:
        stall_time = val.scalar("stall_time", stall_time, positive=True)
    stall_tolerance = val.scalar("stall_tolerance", stall_tolerance, positive=True)
    if measurement is not None and not callable(measurement):
        raise ConfigurationError(f"measurement: expected a function measurement(t, x) -> x, got {measurement!r}")
    if plant is None:
        plant = Plant(model, dt, disturbance=disturbance)
    elif isinstance(plant, Model):
        if (plant.nx, plant.nu) != (model.nx, model.nu):
            raise ConfigurationError(
                f"plant: expected a model with {model.nx} states and {model.nu} inputs, got {plant.nx} and {plant.nu}"
            )
        plant = Plant(plant, dt, disturbance=disturbance)
    elif isinstance(plant, Plant):
        if disturbance is not None:
            raise ConfigurationError("disturbance: give it to the Plant itself when passing a Plant")
        if abs(plant.dt - dt) > 1e-12:
            raise ConfigurationError(f"plant: expected dt = {dt} (the problem's), got {plant.dt}")
    else:
        raise ConfigurationError(f"plant: expected a Plant, Model or None, got {type(plant).__name__}")
    noise = None if measurement_noise is None else val.vector("measurement_noise", measurement_noise, model.nx)
    if noise is not None and ((noise < 0).any() or not isinstance(rng, np.random.Generator)):
        raise ConfigurationError("measurement_noise: expected non-negative standard deviations and rng = a "
                                 f"numpy.random.Generator, got {noise.tolist()} and {type(rng).__name__}")
    steps = max(1, int(round(duration / dt)))
    idx = list(controller.projector.indices)
    end_point = problem.path(problem.theta_end)[idx]
    tracking = isinstance(problem, TrackingProblem)
    stepper = _stepper(controller, approach)

    def out_of(x: np.ndarray) -> np.ndarray:
        return model.output_of(x)[idx]

    rows: dict[str, list[Any]] = {k: [] for k in ("t", "x", "u", "theta", "v", "y", "st", "pt", "ft", "it", "cost", "status", "fb",
                                                  "end", "step", "action", "cold", "slack", "wall", "appr")}
    checker = ViolationCheck(model)
    violations: list[Violation] = []
    pending = [nearest_zero(model.u_lb, model.u_ub)] * input_delay
    interval_cost = _IntervalCost(controller.transcription, tracking=tracking)
    approach_cost = interval_cost if stepper is controller else _IntervalCost(stepper.approach.transcription, tracking=False)
    stepper.reset()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"{'tracking' if tracking else 'path following'}", unit="step", leave=False)
    wall0 = time.perf_counter()

    def build(x_final: np.ndarray) -> SimulationResult:
        loop_time = time.perf_counter() - wall0
        # analysis, not control: path errors and the applied intervals' costs are evaluated
        # after the loop so that loop_time is the closed loop's own (controller and plant)
        n = min(len(rows["y"]), len(rows["step"]))
        path_error = [controller.projector.distance(y) for y in rows["y"][:n]]
        lateral, lag = _frame_errors(problem, idx, rows["y"][:n], rows["theta"][:n])
        costs = [(approach_cost if a else interval_cost)(s) for s, a in zip(rows["step"][:n], rows["appr"][:n], strict=True)]
        end_err = np.r_[np.asarray(rows["end"], dtype=float), np.linalg.norm(out_of(x_final) - end_point)]
        theta_arr = np.asarray(rows["theta"], dtype=float)
        stalled = None if tracking or stall_time is None else _stalled_at(
            np.asarray(rows["t"], dtype=float), theta_arr, np.asarray(path_error, dtype=float), end_err[:-1],
            stall_time, stall_tolerance, end_tolerance)
        slack_names = tuple(name for name, _ in controller.transcription.slack_index)
        return SimulationResult(
            kind="tracking" if tracking else "path_following",
            t=np.asarray(rows["t"], dtype=float),
            x=np.asarray(rows["x"], dtype=float).reshape(-1, model.nx),
            u=np.asarray(rows["u"], dtype=float).reshape(-1, model.nu),
            theta=np.asarray(rows["theta"], dtype=float),
            v=np.asarray(rows["v"], dtype=float),
            path_error=np.asarray(path_error, dtype=float),
            solve_time=np.asarray(rows["st"], dtype=float),
            feedback_time=np.asarray(rows["ft"], dtype=float),
            preparation_time=np.asarray(rows["pt"], dtype=float),
            iterations=np.asarray(rows["it"], dtype=int),
            cost=np.asarray(rows["cost"], dtype=float),
            status=tuple(rows["status"]),
            fallback=np.asarray(rows["fb"], dtype=bool),
            x_final=x_final,
            end_error=end_err,
            state_names=model.state_names,
            input_names=model.input_names,
            dt=dt,
            settle_time=settle_time,
            end_tolerance=end_tolerance,
            u_lb=model.u_lb,
            u_ub=model.u_ub,
            x_lb=model.x_lb,
            x_ub=model.x_ub,
            loop_time=loop_time,
            meta=_meta(controller, xk_initial, duration) | {"terminal_constraint": interval_cost.has_terminal},
            stage_cost=np.asarray([c[0] for c in costs], dtype=float),
            terminal_active=np.asarray([c[1] for c in costs], dtype=bool),
            prediction=_predicted_outputs(model, rows["step"][:n], problem.horizon),
            path_samples=path_samples,
            lateral_error=lateral,
            lag_error=lag,
            action=tuple(rows["action"]),
            cold_start=np.asarray(rows["cold"], dtype=bool),
            wall_time=np.asarray(rows["wall"], dtype=float),
            slack=np.array([[s.get(k, np.nan) for k in slack_names] for s in rows["slack"][:n]], dtype=float).reshape(
                n, len(slack_names)),
            slack_names=slack_names,
            violations=tuple(violations),
            stalled_at=stalled,
            stall_time=stall_time,
            approach=np.asarray(rows["appr"][:n], dtype=bool),
        )

    xk_initial = xk.copy()
    theta_grid = problem.path.samples(_PATH_SAMPLES)
    path_samples = np.column_stack([theta_grid, problem.path(theta_grid)])
    y = out_of(xk)
    try:
        for k in range(steps):
            tk = k * dt
            xm = xk if measurement is None else np.asarray(measurement(tk, xk.copy()), dtype=float)
            try:
                # the real-time order: the measurement -> feedback -> the input is sent; the next
                # step's preparation runs while the plant moves (below, before the plant's interval)
                s = stepper.feedback(xm if noise is None else xm + noise * rng.standard_normal(model.nx), tk)  # type: ignore[union-attr]
            except SolverError as exc:
                exc.partial_result = build(xk)
                raise
            if input_delay:
                pending.append(np.asarray(s.u))
                u_applied = pending.pop(0)
            else:
                u_applied = s.u
            rows["t"].append(tk)
            rows["x"].append(xk)
            rows["u"].append(u_applied)
            rows["theta"].append(s.theta)
            rows["v"].append(s.v)
            rows["y"].append(y)
            rows["st"].append(s.solve_time)
            rows["ft"].append(s.feedback_time)
            rows["pt"].append(s.preparation_time)
            rows["it"].append(s.iterations)
            rows["cost"].append(s.cost)
            rows["status"].append(s.status.value)
            rows["fb"].append(s.fallback)
            rows["end"].append(float(np.linalg.norm(y - end_point)))
            rows["step"].append(s)
            rows["action"].append(s.action.value)
            rows["cold"].append(s.cold_start)
            rows["wall"].append(s.wall_time)
            rows["appr"].append(bool(getattr(stepper, "approaching", False)))
            rows["slack"].append(dict(s.slack))
            violations.extend(checker.input(k, xk, u_applied))
            stepper.prepare()
            try:
                x_next = plant.advance(xk, u_applied, tk)
            except RuntimeError as exc:  # CVODES gave up: keep what was simulated
                raise SolverError(
                    f"the plant integration failed at step {k} (t = {tk:g} s): {str(exc).strip()[:300]}",
                    partial_result=build(xk),
                ) from exc
            xk = x_next
            if np.isfinite(xk).all():
                violations.extend(checker.state(k + 1, xk))
            if bar is not None:
                bar.update(1)
            if not np.isfinite(xk).all():
                raise SolverError(f"the plant state became non-finite after step {k}", partial_result=build(rows["x"][-1]))
            y = out_of(xk)  # the next step's output, computed once
            if stop_at_end and np.linalg.norm(y - end_point) <= end_tolerance:
                if tracking or s.theta >= problem.theta_end - end_tolerance:
                    break
    except KeyboardInterrupt as exc:
        # an interrupted run keeps its data: the steps recorded so far ride on the exception
        complete = min(len(v) for v in rows.values())
        for v in rows.values():
            del v[complete:]
        exc.partial_result = build(xk)  # type: ignore[attr-defined]
        raise
    finally:
        if bar is not None:
            bar.close()
    return build(xk)


_PATH_SAMPLES = 400


def _stepper(controller: Controller, approach: ApproachMode | Approach | None) -> Any:
    """What steps the loop: the controller, or the approach mode's switch around it."""
    if approach is None:
        return controller
    if isinstance(approach, ApproachMode):
        return Approach(controller, approach)
    if isinstance(approach, Approach):
        if approach.nominal is not controller:
            raise ConfigurationError("approach: expected an Approach built on this controller, got one of another")
        return approach
    raise ConfigurationError(f"approach: expected an ApproachMode, an Approach or None, got {type(approach).__name__}")


def _predicted_outputs(model: Model, steps: list[Any], horizon: int) -> np.ndarray:
    """h(x̄) at the N+1 nodes of each step's prediction, (K, N+1, ny); analysis after the loop."""
    if not steps:
        return np.zeros((0, horizon + 1, model.ny))
    X = np.stack([np.asarray(s.x_pred, dtype=float) for s in steps])  # (K, N+1, nx)
    if model.output is None:
        return X
    flat = X.reshape(-1, model.nx)
    Y = np.asarray(model.h.map(flat.shape[0])(flat.T), dtype=float).T
    return Y.reshape(X.shape[0], X.shape[1], model.ny)


def _frame_errors(problem: Any, idx: list[int], ys: list[np.ndarray], thetas: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Lateral and lag errors (:mod:`mpfc.frame`) of the recorded outputs at the recorded theta."""
    if len(idx) < 2 or not ys:
        return np.full(len(ys), np.nan), np.full(len(ys), np.nan)
    from .frame import frame_errors

    pts = np.asarray(ys, dtype=float).reshape(len(ys), -1)[:, :2]
    th = np.asarray(thetas, dtype=float)
    lateral, lag = np.full(th.size, np.nan), np.full(th.size, np.nan)
    # a step the input guard refused has no theta (NaN): its frame errors stay NaN
    ok = np.isfinite(th) & np.isfinite(pts).all(axis=1)
    if ok.any():
        lateral[ok], lag[ok] = frame_errors(problem.path, pts[ok], th[ok], idx)
    return lateral, lag


def _stalled_at(t: np.ndarray, theta: np.ndarray, err: np.ndarray, end_err: np.ndarray, window: float,
                tol: float, end_tol: float) -> float | None:
    """The first t_k >= window at which theta and the path error moved less than ``tol`` over ``window`` s."""
    for k in range(t.size):
        if t[k] < window - 1e-9 or end_err[k] <= end_tol:
            continue
        j = int(np.searchsorted(t, t[k] - window + 1e-9))
        if abs(theta[k] - theta[j]) < tol and abs(err[k] - err[j]) < tol and np.ptp(theta[j:k + 1]) < tol:
            return float(t[k])
    return None


class _IntervalCost:
    """Stage cost of a step's first (applied) interval and whether its terminal constraint is active."""

    def __init__(self, transcription: Transcription, *, tracking: bool) -> None:
        ocp = transcription.ocp
        self.tracking = tracking
        self.dt = transcription.dt
        self.F = transcription.F  # the controller's own RK4 interval: (z_next, cost, residual)
        self.d = transcription.d  # its current design parameters (updated in place)
        self.ce = ocp.ce
        self.has_terminal = ocp.ce is not None
        lb = None if ocp.ce is None else ocp.ce_lb
        self.eq_rows = bool(lb is not None and np.isfinite(lb).any())
        self.ineq = None if lb is None else ~np.isfinite(lb)

    def __call__(self, s: Any) -> tuple[float, bool]:
        z0 = np.r_[s.x_pred[0], s.theta_pred[0]]
        if self.tracking:
            w0 = np.asarray(s.u_pred[0], dtype=float)
            q = np.array([(s.theta_pred[1] - s.theta_pred[0]) / self.dt])
        else:
            w0 = np.r_[s.u_pred[0], s.v_pred[0]]
            q = np.zeros(0)
        ell = float("nan")
        if np.isfinite(z0).all() and np.isfinite(w0).all():
            ell = float(self.F(z0, w0, q, self.d)[1])
        active = False
        if self.ce is not None:
            zN = np.r_[s.x_pred[-1], s.theta_pred[-1]]
            if np.isfinite(zN).all():
                ce = np.asarray(self.ce(zN, self.d), dtype=float).ravel()
                rows = ce if self.ineq is None else ce[self.ineq]
                active = self.eq_rows or bool(rows.size and rows.max() >= -1e-6 * (1.0 + np.abs(rows).max()))
        return ell, active


def _meta(controller: Controller, x0: np.ndarray, duration: float) -> dict[str, Any]:
    from . import __version__

    p = controller.problem
    return {
        "mpfc": __version__,
        "casadi": CASADI_VERSION,
        "python": platform.python_version(),
        "problem": type(p).__name__,
        "model": p.model.name,
        "path": p.path.name,
        "horizon": p.horizon,
        "dt": p.dt,
        "substeps": p.substeps,
        "projection": controller.projection,
        "projection_indices": [int(i) for i in controller.projector.indices],
        "output_names": list(p.model.state_names) if p.model.output is None else [f"y{i + 1}" for i in range(p.model.ny)],
        "model_params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in p.model.params.items()},
        "backend": controller.options.backend,
        "compiled": controller.build.compiled,
        "x0": x0.tolist(),
        "duration": duration,
    }
