"""Closed-loop simulation: controller + plant, with accurate integration of the applied input."""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.control.approach import Approach, ApproachMode
from mpfc.control.controller import Controller
from mpfc.control.policy import nearest_zero
from mpfc.errors import ConfigurationError, SolverError
from mpfc.estimation.base import EstimateStep, Estimator
from mpfc.ocp.codegen import CASADI_VERSION, InPlaceCall
from mpfc.ocp.transcription import Transcription
from mpfc.problem.model import Model, _rk4
from mpfc.problem.problems import TrackingProblem
from mpfc.sim.options import SimulationOptions
from mpfc.sim.result import SimulationResult, Violation, ViolationCheck

__all__ = ["Plant", "simulate"]


class Plant:
    """The simulated system: a model (possibly not the controller's) plus an additive disturbance.

    Each interval is integrated with the input held constant, to the tolerance ``tol``: by
    default (``integrator="rk4"``) with an explicit RK4 step of ``substeps`` sub-intervals
    whose error is checked against one of half as many (step doubling: the two agree to
    ``tol * (1 + |x|)`` in every state, or the interval is integrated again by CVODES), so
    a smooth plant costs one evaluation of a CasADi function per interval and a stiff or
    discontinuous one falls back to CVODES where it needs it; ``integrator="cvodes"``
    integrates every interval by CVODES.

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
        Tolerance of the interval's integration: CVODES' relative and absolute tolerance, and
        the largest difference ``|x_fine - x_coarse| / (1 + |x_fine|)`` of the explicit step
        it accepts (the error of ``x_fine``, the result, is about a fifteenth of that).
    integrator
        ``"rk4"`` (the checked explicit step, CVODES where the check fails) or ``"cvodes"``.
    substeps
        Sub-intervals of the explicit step (even, at least 2; the check uses half as many).

    Attributes
    ----------
    cvodes_intervals
        How many intervals CVODES integrated since the plant was made (all of them with
        ``integrator="cvodes"``; with ``"rk4"`` those whose check failed).
    """

    def __init__(
        self,
        model: Model,
        dt: float,
        *,
        disturbance: Callable[[Any, Any], Any] | None = None,
        tol: float = 1e-11,
        integrator: str = "rk4",
        substeps: int = 16,
    ) -> None:
        if not isinstance(model, Model):
            raise ConfigurationError(f"model: expected an mpfc.Model, got {type(model).__name__}")
        if integrator not in _INTEGRATORS:
            raise ConfigurationError(f"integrator: expected one of {', '.join(map(repr, _INTEGRATORS))}, got {integrator!r}")
        substeps = val.integer("substeps", substeps, minimum=2)
        if substeps % 2:
            raise ConfigurationError(f"substeps: expected an even number (the check uses half as many), got {substeps}")
        self.model = model
        self.dt = val.scalar("dt", dt, positive=True)
        self.tol = tol = val.scalar("tol", tol, positive=True)
        self.integrator = integrator
        self.substeps = substeps
        self.cvodes_intervals = 0
        x = ca.SX.sym("x", model.nx)
        u = ca.SX.sym("u", model.nu)
        t0 = ca.SX.sym("t0")
        tau = ca.SX.sym("tau")
        rhs = model.f(x, u)
        if disturbance is not None:
            d = val.symbolic("disturbance", disturbance, t0 + tau, x, call="d(t, x)")
            if d.numel() != model.nx:
                raise ConfigurationError(
                    f"disturbance: expected {model.nx} entries (one per state), got shape {d.shape}"
                )
            rhs = rhs + ca.vec(d)
        dae = {"t": tau, "x": x, "p": ca.vertcat(u, t0), "ode": rhs}
        self._integrator = ca.integrator(
            "plant", "cvodes", dae, 0.0, self.dt, {"abstol": tol, "reltol": tol, "max_num_steps": 100000}
        )
        self._step: InPlaceCall | None = None
        if integrator == "rk4":
            ode = ca.Function("plant_ode", [tau, x, u, t0], [rhs])
            fine = _rk4(ode, x, u, t0, self.dt, substeps)
            coarse = _rk4(ode, x, u, t0, self.dt, substeps // 2)
            # every state agrees to tol * (1 + |x|) and is finite (a NaN or inf fails both tests)
            bad = ca.SX(0)
            for i in range(model.nx):
                ok = ca.logic_and(ca.fabs(fine[i] - coarse[i]) <= tol * (1 + ca.fabs(fine[i])), ca.fabs(fine[i]) < 1e300)
                bad = bad + ca.if_else(ok, 0, 1)
            self._step = InPlaceCall(ca.Function("plant_rk4", [x, u, t0], [fine, bad]))

    def advance(self, x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        """The state at t + dt from ``x`` at ``t`` under the constant input ``u``."""
        step = self._step
        if step is not None:
            args = step.args
            args[0][:] = x
            args[1][:] = u
            args[2][0] = t
            step.call()
            if step.res[1][0] == 0.0:
                return step.res[0].copy()
        self.cvodes_intervals += 1
        out = self._integrator(x0=x, p=np.r_[u, t])
        return np.asarray(out["xf"]).ravel()


_INTEGRATORS = ("rk4", "cvodes")


def simulate(
    controller: Controller,
    x0: Any,
    *,
    duration: float,
    plant: Plant | Model | None = None,
    stop_at_end: bool = True,
    approach: ApproachMode | Approach | None = None,
    options: SimulationOptions | None = None,
    estimator: Estimator | None = None,
) -> SimulationResult:
    """Run the closed loop from ``x0`` for ``duration`` seconds.

    Parameters
    ----------
    controller
        The controller; it is :meth:`~Controller.reset` first.
    x0
        Initial plant state.
    duration
        Simulated time (s); ``round(duration / controller.control_period)`` steps.
    plant
        The plant: a :class:`Plant`, a :class:`~mpfc.Model` (integrated like the nominal
        plant) or ``None`` for the controller's own model.
    stop_at_end
        Stop once the output is within ``options.end_tolerance`` of the path's end (and, for
        path following, theta within it of theta_end).
    approach
        Path following only: the approach mode (:mod:`mpfc.control.approach`): an
        :class:`~mpfc.ApproachMode` (its twin controller is built here) or a prebuilt
        :class:`~mpfc.Approach` of this ``controller``. Steps it made are marked in
        ``SimulationResult.approach``; their stage costs are the approach problem's.
    options
        How the loop is run and measured (:class:`~mpfc.sim.options.SimulationOptions`: the
        settle time, end tolerance and stall check of the metrics; measurement noise and a
        sensor model; the input delay; a disturbance of the plant; a progress bar). ``None``:
        the defaults.
    estimator
        An estimator (:class:`~mpfc.estimation.Estimator`, e.g. the
        :class:`~mpfc.estimation.ExtendedKalmanFilter` of :meth:`mpfc.estimation.Estimation.estimator`):
        the controller is given its estimate, not the plant's state. Each step the plant is
        measured, y = m(x_s) + noise (``m`` and the noise's deviations are the estimator's
        measurement, the noise drawn from ``options.rng``; x_s is the state the sensor model
        ``options.measurement`` and ``options.measurement_noise`` make of x, x itself without
        them), the estimator is updated with y and the input that acted over the last interval
        (as the controller knows it: the one it sent ``controller.input_delay`` steps before)
        and the controller's feedback runs at x_hat. After the input is sent, before the
        controller's preparation, the disturbance estimate is set as the controller model's
        parameters (:meth:`~mpfc.Controller.set_parameters`; the feedback of sample k predicts
        with the estimate of sample k - 1, which is also its prediction: d is constant) and the
        estimator predicts the next sample (the EKF's ``prepare``), so that measurement to input
        is the estimator's correction and the controller's feedback only.
        It starts from x0 with d = 0. The path error is still the plant's; ``x_hat``,
        ``d_hat``, ``estimator_status`` and ``estimator_time`` of the result record the estimates.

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
    if options is None:
        options = SimulationOptions()
    elif not isinstance(options, SimulationOptions):
        raise ConfigurationError(f"options: expected an mpfc.sim.options.SimulationOptions or None, "
                                 f"got {type(options).__name__}")
    model = controller.problem.model
    xk = val.vector("x0", x0, model.nx)
    duration = val.scalar("duration", duration, positive=True)
    plant = _as_plant(plant, options.disturbance, model, controller.control_period)
    noise = options.noise(model.nx)
    stepper = _stepper(controller, approach)
    sensor = _Sensor.of(estimator, controller, options, xk) if estimator is not None else None
    if sensor is not None and approach is not None:
        raise ConfigurationError("approach: expected None with an estimator (the approach mode's twin controller "
                                 "does not take the disturbance estimate), got an approach mode")
    run = _Run(controller, stepper, plant, xk, duration, stop_at_end=stop_at_end, settle_time=options.settle_time,
               end_tolerance=options.end_tolerance, stall_time=options.stall_time,
               stall_tolerance=options.stall_tolerance)
    stepper.reset()
    bar = None
    if options.progress:
        from tqdm import tqdm

        bar = tqdm(total=run.steps, desc=f"{'tracking' if run.tracking else 'path following'}", unit="step",
                   leave=False)
    try:
        return _loop(run, xk, stop_at_end=stop_at_end, options=options, noise=noise, bar=bar, sensor=sensor)
    finally:
        if bar is not None:
            bar.close()


def _loop(run: _Run, xk: np.ndarray, *, stop_at_end: bool, options: SimulationOptions, noise: np.ndarray | None,
          bar: Any, sensor: _Sensor | None = None) -> SimulationResult:
    """The closed loop itself: measure, feedback, apply (late by the input delay), check, advance the plant."""
    stepper, plant, model, dt = run.stepper, run.plant, run.model, run.controller.control_period
    measurement, rng = options.measurement, options.rng
    checker = ViolationCheck(model)
    pending = [nearest_zero(model.u_lb, model.u_ub)] * options.input_delay
    run.start()
    y = run.output(xk)
    try:
        for k in range(run.steps):
            tk = k * dt
            xm = xk if measurement is None else np.asarray(measurement(tk, xk.copy()), dtype=float)
            if noise is not None:
                xm = xm + noise * rng.standard_normal(model.nx)  # type: ignore[union-attr]
            if sensor is not None:  # the plant's outputs -> the estimate the controller is given
                xm = sensor.estimate(xm)
            try:
                # the real-time order: the measurement -> feedback -> the input is sent; the next
                # step's preparation runs while the plant moves (below, before the plant's interval)
                s = stepper.feedback(xm, tk)
            except SolverError as exc:
                exc.partial_result = run.result(xk, sensor)
                raise
            if sensor is not None:  # the next step's estimation work that needs no measurement
                sensor.sent(np.asarray(s.u))
            if pending:
                pending.append(np.asarray(s.u))
                u_applied = pending.pop(0)
            else:
                u_applied = s.u
            run.record(xk, u_applied, y, s)
            run.violations.extend(checker.input(k, xk, u_applied))
            if sensor is not None:
                sensor.prepare()  # d_hat into the controller's parameters before its preparation
            stepper.prepare()
            try:
                x_next = plant.advance(xk, u_applied, tk)
            except RuntimeError as exc:  # CVODES gave up: keep what was simulated
                raise SolverError(
                    f"the plant integration failed at step {k} (t = {tk:g} s): {str(exc).strip()[:300]}",
                    partial_result=run.result(xk, sensor),
                ) from exc
            xk = x_next
            finite = bool(np.isfinite(xk).all())
            if finite:
                run.violations.extend(checker.state(k + 1, xk))
            if bar is not None:
                bar.update(1)
            if not finite:
                raise SolverError(f"the plant state became non-finite after step {k}",
                                  partial_result=run.result(run.xs[-1], sensor))
            y = run.output(xk)  # the next step's output, computed once
            if stop_at_end and run.at_end(y, s.theta):
                break
    except KeyboardInterrupt as exc:
        # an interrupted run keeps its data: the steps recorded so far ride on the exception
        run.drop_incomplete()
        exc.partial_result = run.result(xk, sensor)  # type: ignore[attr-defined]
        raise
    return run.result(xk, sensor)


class _Sensor:
    """The estimator in the loop: the plant's outputs in, the estimate out; its record per step."""

    def __init__(self, estimator: Any, controller: Controller, rng: np.random.Generator | None,
                 x0: np.ndarray) -> None:
        self.estimator, self.controller, self.rng = estimator, controller, rng
        aug = estimator.augmented
        self.measurement = aug.measurement
        self.names = tuple(estimator.disturbance_names)
        self.in_dynamics = bool(aug.in_dynamics)
        self.delay = controller.input_delay
        self.sent_inputs: list[np.ndarray] = []
        self.u0 = nearest_zero(controller.problem.model.u_lb, controller.problem.model.u_ub)
        self.steps: list[EstimateStep] = []
        self.times: list[float] = []  # per step: the estimator's update from the measurement (s)
        estimator.reset(x0)
        if self.in_dynamics:  # the prior d = 0 is the first feedback's (not the last loop's estimate)
            controller.set_parameters(dict.fromkeys(self.names, 0.0))

    @classmethod
    def of(cls, estimator: Any, controller: Controller, options: SimulationOptions, x0: np.ndarray) -> _Sensor:
        """The sensor of ``estimator`` for ``controller``, checked."""
        if not isinstance(estimator, Estimator) or not hasattr(estimator, "augmented"):
            raise ConfigurationError(f"estimator: expected an mpfc.estimation estimator (e.g. ExtendedKalmanFilter), "
                                     f"got {type(estimator).__name__}")
        model = controller.problem.model
        aug = estimator.augmented
        if (aug.nx, aug.model.nu) != (model.nx, model.nu):
            raise ConfigurationError(f"estimator: expected one of a model with {model.nx} states and {model.nu} "
                                     f"inputs, got {aug.nx} and {aug.model.nu}")
        missing = sorted(set(aug.names) - set(model.parameter_names)) if aug.in_dynamics else []
        if missing:
            raise ConfigurationError(f"controller: expected a model with the disturbance parameters {missing} "
                                     "(build it from Estimation.problem(problem)), got one without")
        if aug.measurement.noise.any() and options.rng is None:
            raise ConfigurationError("options.rng: expected a numpy.random.Generator (the measurement noise's stream) "
                                     "with an estimator whose measurement has noise, got None")
        return cls(estimator, controller, options.rng, x0)

    def _acting(self, k: int) -> np.ndarray | None:
        """The input that acted over the interval before sample ``k``, as the controller knows it
        (the one it sent ``delay`` steps before; None at the first sample)."""
        if not k:
            return None
        j = k - 1 - self.delay
        return self.sent_inputs[j] if j >= 0 else self.u0

    def estimate(self, x: np.ndarray) -> np.ndarray:
        """Measure ``x`` (the state the sensor sees) and update the estimator: x_hat. The
        measurement-to-input share of the estimation (its time is recorded); the disturbance
        estimate reaches the controller in :meth:`prepare`, after the input is sent."""
        u = self._acting(len(self.steps))
        y = self.measurement.sample(x, self.rng)
        t0 = time.perf_counter()  # the measurement enters: the estimator's share of measurement to input
        step = self.estimator.update(y, u)
        self.steps.append(step)
        self.times.append(time.perf_counter() - t0)
        x_hat: np.ndarray = step.x_hat
        return x_hat

    def sent(self, u: np.ndarray) -> None:
        """The input the controller sent this step."""
        self.sent_inputs.append(u)

    def prepare(self) -> None:
        """After the input is sent, before the controller's preparation: the last disturbance
        estimate becomes the controller's parameters (d is constant in the augmented model, so
        it is also the prediction of the next sample's), and the estimator makes the next
        update's prediction where it can (:meth:`ExtendedKalmanFilter.prepare
        <mpfc.estimation.ExtendedKalmanFilter.prepare>`). The controller prepares for the
        parameters its feedback then uses: the measurement to input is the estimator's
        correction and the feedback only."""
        if self.in_dynamics and self.steps:
            self.controller.set_parameters(dict(zip(self.names, self.steps[-1].d_hat.tolist(), strict=True)))
        ahead = getattr(self.estimator, "prepare", None)
        if ahead is not None:
            ahead(self._acting(len(self.steps)))

    def record(self, n: int, nx: int) -> dict[str, Any]:
        """The result's estimation fields of the first ``n`` steps."""
        st = self.steps[:n]
        return {"x_hat": np.array([s.x_hat for s in st], dtype=float).reshape(len(st), nx),
                "d_hat": np.array([s.d_hat for s in st], dtype=float).reshape(len(st), len(self.names)),
                "estimator_status": tuple(s.status.value for s in st),
                "estimator_time": np.array(self.times[:n], dtype=float),
                "disturbance_names": self.names}


def _as_plant(plant: Plant | Model | None, disturbance: Callable[[Any, Any], Any] | None, model: Model, dt: float
              ) -> Plant:
    """simulate's ``plant`` (and ``options.disturbance``) as a :class:`Plant` of the controller's model's sizes and dt."""
    if plant is None:
        return Plant(model, dt, disturbance=disturbance)
    if isinstance(plant, Model):
        if (plant.nx, plant.nu) != (model.nx, model.nu):
            raise ConfigurationError(
                f"plant: expected a model with {model.nx} states and {model.nu} inputs, got {plant.nx} and {plant.nu}"
            )
        return Plant(plant, dt, disturbance=disturbance)
    if isinstance(plant, Plant):
        if disturbance is not None:
            raise ConfigurationError("options.disturbance: expected None with a Plant as plant (give the disturbance "
                                     "to the Plant itself), got a function")
        if abs(plant.dt - dt) > 1e-12:
            raise ConfigurationError(f"plant: expected dt = {dt} (the controller's control period), got {plant.dt}")
        return plant
    raise ConfigurationError(f"plant: expected a Plant, Model or None, got {type(plant).__name__}")


class _Run:
    """One closed loop's record and the :class:`SimulationResult` made from it.

    The loop records only what it has at hand (the plant's state, the applied input, the
    output and the controller's step record, see :meth:`record`); every per-step array of the
    result, the path errors and the applied intervals' costs are made from them after the
    loop, each in one call for all steps (:meth:`result`), so that ``loop_time`` is the
    closed loop's own (controller and plant).
    """

    def __init__(self, controller: Controller, stepper: Any, plant: Plant, x0: np.ndarray, duration: float, *,
                 stop_at_end: bool, settle_time: float, end_tolerance: float, stall_time: float | None, stall_tolerance: float) -> None:
        problem = controller.problem
        self.controller, self.problem, self.model, self.plant = controller, problem, problem.model, plant
        self.x0, self.duration, self.stop_at_end = x0.copy(), duration, stop_at_end
        self.steps = max(1, int(round(duration / controller.control_period)))
        self.settle_time, self.end_tolerance = settle_time, end_tolerance
        self.stall_time, self.stall_tolerance = stall_time, stall_tolerance
        self.idx = list(controller.projector.indices)
        self.end_point = problem.path(problem.theta_end)[self.idx]
        self.tracking = isinstance(problem, TrackingProblem)
        # False for a path-following loop under a timing law that never stops (mpfc.LapTiming)
        self._stops = isinstance(problem, TrackingProblem) or problem.timing.stops
        self.stepper = stepper
        self.with_approach = stepper is not controller
        self.interval_cost = _IntervalCost(controller.transcription, tracking=self.tracking)
        self.approach_cost = (_IntervalCost(stepper.approach.transcription, tracking=False) if self.with_approach
                              else self.interval_cost)
        self.cvodes0 = getattr(plant, "cvodes_intervals", 0)  # (a Plant subclass may not have run Plant.__init__)
        self.path_samples = _path_samples(problem.path)
        self.xs: list[np.ndarray] = []  # x_k, the plant's true state
        self.us: list[np.ndarray] = []  # u_k as applied (after the input delay)
        self.ys: list[np.ndarray] = []  # h(x_k) in the projection coordinates
        self.taken: list[Any] = []  # the ControlStep of step k
        self.appr: list[bool] = []  # whether the approach mode's controller made it
        self.violations: list[Violation] = []
        self.wall0 = time.perf_counter()

    def start(self) -> None:
        """Start the loop's clock (``loop_time``)."""
        self.wall0 = time.perf_counter()

    def output(self, x: np.ndarray) -> np.ndarray:
        """h(x) in the projection's coordinates."""
        return self.model.output_of(x)[self.idx]

    def at_end(self, y: np.ndarray, theta: float) -> bool:
        """Whether the output ``y`` (and, for path following, ``theta``) has reached the path's end."""
        if not self._stops:  # a lap never stops: theta at its end
            return theta >= self.problem.theta_end - self.end_tolerance
        if _distances(y, self.end_point) > self.end_tolerance:
            return False
        return self.tracking or theta >= self.problem.theta_end - self.end_tolerance

    def record(self, x: np.ndarray, u: np.ndarray, y: np.ndarray, step: Any) -> None:
        """Step k: the plant's state, the input applied, the output and the controller's record."""
        self.xs.append(x)
        self.us.append(u)
        self.ys.append(y)
        self.taken.append(step)
        self.appr.append(bool(self.stepper.approaching) if self.with_approach else False)

    def _complete(self) -> int:
        return min(len(self.xs), len(self.us), len(self.ys), len(self.taken), len(self.appr))

    def drop_incomplete(self) -> None:
        """Forget a step recorded only in part (an interrupt between two appends)."""
        n = self._complete()
        for v in (self.xs, self.us, self.ys, self.taken, self.appr):
            del v[n:]

    def result(self, x_final: np.ndarray, sensor: _Sensor | None = None) -> SimulationResult:
        """The result of the steps recorded so far, the plant at ``x_final`` after them (``sensor``:
        the estimator's record)."""
        loop_time = time.perf_counter() - self.wall0
        controller, problem, model, idx = self.controller, self.problem, self.model, self.idx
        dt = controller.control_period
        n = self._complete()
        st = self.taken[:n]
        Y = np.asarray(self.ys[:n], dtype=float).reshape(n, len(idx))
        theta_arr = np.array([s.theta for s in st], dtype=float)
        path_error = controller.projector.distances(Y)
        lateral, lag = _frame_errors(problem, idx, Y, theta_arr)
        approaching = np.asarray(self.appr[:n], dtype=bool)
        stage_cost, terminal_active = self.interval_cost.batch(st)
        if approaching.any():
            sub = [s for s, a in zip(st, approaching, strict=True) if a]
            stage_cost[approaching], terminal_active[approaching] = self.approach_cost.batch(sub)
        end_err = _distances(np.vstack([Y, self.output(x_final)[None, :]]), self.end_point)
        t_arr = np.arange(n, dtype=float) * dt
        stalled = None if self.tracking or self.stall_time is None else _stalled_at(
            t_arr, theta_arr, path_error, end_err[:-1], self.stall_time, self.stall_tolerance, self.end_tolerance)
        slack_names = tuple(name for name, _ in controller.transcription.slack_index)
        meta = _meta(controller, self.x0, self.duration) | {
            "terminal_constraint": self.interval_cost.has_terminal, "stop_at_end": self.stop_at_end,
            "plant_cvodes_intervals": getattr(self.plant, "cvodes_intervals", 0) - self.cvodes0,
            "lap": self.problem.path.lap,  # a path of several laps (mpfc.Path.laps): one lap's theta length
            "timing_stops": self._stops}  # False: a lap timing law (mpfc.LapTiming)
        return SimulationResult(
            kind="tracking" if self.tracking else "path_following",
            t=t_arr,
            x=np.asarray(self.xs[:n], dtype=float).reshape(-1, model.nx),
            u=np.asarray(self.us[:n], dtype=float).reshape(-1, model.nu),
            theta=theta_arr,
            v=np.array([s.v for s in st], dtype=float),
            path_error=path_error,
            solve_time=np.array([s.solve_time for s in st], dtype=float),
            feedback_time=np.array([s.feedback_time for s in st], dtype=float),
            preparation_time=np.array([s.preparation_time for s in st], dtype=float),
            iterations=np.array([s.iterations for s in st], dtype=int),
            cost=np.array([s.cost for s in st], dtype=float),
            status=tuple(s.status.value for s in st),
            fallback=np.array([s.fallback for s in st], dtype=bool),
            x_final=x_final,
            end_error=end_err,
            state_names=model.state_names,
            input_names=model.input_names,
            dt=dt,
            settle_time=self.settle_time,
            end_tolerance=self.end_tolerance,
            u_lb=model.u_lb,
            u_ub=model.u_ub,
            x_lb=model.x_lb,
            x_ub=model.x_ub,
            loop_time=loop_time,
            meta=meta,
            stage_cost=stage_cost,
            terminal_active=terminal_active,
            prediction=_predicted_outputs(model, st, problem.horizon),
            path_samples=self.path_samples,
            lateral_error=lateral,
            lag_error=lag,
            action=tuple(s.action.value for s in st),
            cold_start=np.array([s.cold_start for s in st], dtype=bool),
            wall_time=np.array([s.wall_time for s in st], dtype=float),
            slack=np.array([[s.slack.get(k, np.nan) for k in slack_names] for s in st], dtype=float).reshape(
                n, len(slack_names)),
            slack_names=slack_names,
            violations=tuple(self.violations),
            stalled_at=stalled,
            stall_time=self.stall_time,
            approach=approaching,
            **(sensor.record(n, model.nx) if sensor is not None else {}),
        )


_PATH_SAMPLES = 400


def _distances(points: np.ndarray, point: np.ndarray) -> Any:
    """Euclidean distance of each row of ``points`` (or of one point) from ``point``: one formula for
    the loop's stop test and the recorded end errors, so that both give the same number."""
    return np.sqrt(np.sum((points - point) ** 2, axis=-1))


def _path_samples(path: Any) -> np.ndarray:
    """Rows (theta, r(theta)) on a grid of the path, for drawing."""
    theta_grid = path.samples(_PATH_SAMPLES)
    return np.column_stack([theta_grid, path(theta_grid)])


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


def _frame_errors(problem: Any, idx: list[int], ys: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lateral and lag errors (:mod:`mpfc.paths.frame`) of the recorded outputs (K, len(idx)) at the recorded theta."""
    if len(idx) < 2 or len(ys) == 0:
        return np.full(len(ys), np.nan), np.full(len(ys), np.nan)
    from mpfc.paths.frame import frame_errors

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

    def batch(self, steps: list[Any]) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`__call__` of every step, the same numbers: one call of F (and of the terminal
        constraint) for all of them, on the columns of the steps' first and last stages."""
        K = len(steps)
        ell = np.full(K, np.nan)
        active = np.zeros(K, dtype=bool)
        if K == 0:
            return ell, active
        Z0 = np.column_stack([np.array([s.x_pred[0] for s in steps], dtype=float).reshape(K, -1),
                              np.array([s.theta_pred[0] for s in steps], dtype=float)])
        if self.tracking:
            W0 = np.array([s.u_pred[0] for s in steps], dtype=float).reshape(K, -1)
            Q = np.array([(s.theta_pred[1] - s.theta_pred[0]) / self.dt for s in steps], dtype=float).reshape(K, 1)
        else:
            W0 = np.column_stack([np.array([s.u_pred[0] for s in steps], dtype=float).reshape(K, -1),
                                  np.array([s.v_pred[0] for s in steps], dtype=float)])
            Q = np.zeros((K, 0))
        ok = np.isfinite(Z0).all(axis=1) & np.isfinite(W0).all(axis=1)
        if ok.any():
            ell[ok] = np.asarray(self.F(Z0[ok].T, W0[ok].T, Q[ok].T, self.d)[1], dtype=float).ravel()
        if self.ce is not None:
            ZN = np.column_stack([np.array([s.x_pred[-1] for s in steps], dtype=float).reshape(K, -1),
                                  np.array([s.theta_pred[-1] for s in steps], dtype=float)])
            fin = np.isfinite(ZN).all(axis=1)
            if fin.any():
                if self.eq_rows:
                    active[fin] = True
                else:
                    ce = np.asarray(self.ce(ZN[fin].T, self.d), dtype=float).reshape(-1, int(fin.sum())).T
                    rows = ce if self.ineq is None else ce[:, self.ineq]
                    if rows.shape[1]:
                        active[fin] = rows.max(axis=1) >= -1e-6 * (1.0 + np.abs(rows).max(axis=1))
        return ell, active


def _meta(controller: Controller, x0: np.ndarray, duration: float) -> dict[str, Any]:
    from mpfc._version import __version__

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
        "control_period": controller.control_period,
        "substeps": p.substeps,
        "projection": controller.projection,
        "projection_indices": [int(i) for i in controller.projector.indices],
        "output_names": list(p.model.output_names),
        "model_params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in p.model.params.items()},
        "backend": controller.options.backend,
        # why this back-end ("" for a controller that does not choose, e.g. a loaded C package)
        "backend_choice": choice.line() if (choice := getattr(controller, "backend_choice", None)) is not None else "",
        "compiled": controller.build.compiled,
        "x0": x0.tolist(),
        "duration": duration,
    }
