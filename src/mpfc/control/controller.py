"""The receding-horizon controller: compile a problem once, then ``step(x)`` each sample.

:class:`Controller` holds the compiled back-end and runs one step as two calls: :meth:`Controller.prepare`
(what needs no measurement, done while the plant moves) and :meth:`Controller.feedback`
(measurement in, input out). Its parts live beside it: the step record (:mod:`~mpfc.control.step`),
the compiled projection (:mod:`~mpfc.control.projection`), the dead-time predictor
(:mod:`~mpfc.control.delay`), the rebuild test of :meth:`Controller.update`
(:mod:`~mpfc.control.rebuild`), the input guard and the failure policy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from mpfc.control import guard
from mpfc.control.delay import PREDICTED_FIELD, DelayPredictor
from mpfc.control.faults import Fault, FaultyBackend
from mpfc.control.guard import all_finite
from mpfc.control.policy import FailurePolicy, PolicyAction, PolicyState
from mpfc.control.projection import CompiledProjection, problem_projector
from mpfc.control.rebuild import changed_problem, code_of, same_code
from mpfc.control.step import NO_SLACK, ControlStep, control_step, lazy_control_step
from mpfc.errors import ConfigurationError, SolverError
from mpfc.ocp.codegen import BuildInfo
from mpfc.ocp.transcription import MultipleShooting, Transcription
from mpfc.problem.problems import PathFollowingProblem, TrackingProblem
from mpfc.solvers import Backend, SolverOptions, SolverStatus, backend_class, backend_names, layout_of, make_backend
from mpfc.solvers.choice import BackendChoice, choose_backend

__all__ = ["ControlStep", "Controller", "control_ticks", "fractional_shift"]


def control_ticks(control_period: float | None, dt: float) -> tuple[float, int]:
    """``control_period`` checked against the OCP's interval ``dt``: (the period, dt / period).

    ``None`` is ``dt`` itself (one step per interval). Otherwise a positive number that divides
    ``dt`` (to 1e-9 of the quotient); the period returned is then ``dt / m`` exactly as
    computed, so that ``m`` periods make one interval."""
    if control_period is None:
        return float(dt), 1
    if isinstance(control_period, bool) or not isinstance(control_period, (int, float, np.integer, np.floating)):
        raise ConfigurationError(f"control_period: expected a divisor of dt = {dt:g} s, got {control_period!r}")
    period = float(control_period)
    ratio = dt / period if math.isfinite(period) and period > 0 else math.nan
    m = round(ratio) if math.isfinite(ratio) else 0
    if m < 1 or abs(ratio - m) > 1e-9 * m:
        raise ConfigurationError(f"control_period: expected a divisor of dt = {dt:g} s, got {control_period!r}")
    return (float(dt), 1) if m == 1 else (dt / m, int(m))


def fractional_shift(tr: Transcription, x: np.ndarray, shifted: np.ndarray, ticks: int) -> np.ndarray:
    """``x`` moved by 1/``ticks`` of an interval towards its one-interval ``shifted``: the stages'
    states and inputs interpolated linearly, ``x + (shifted - x) / ticks`` (every other entry is
    ``shifted``'s). The warm start of a control period that divides the interval (the C
    package's ``shift`` does the same arithmetic)."""
    out = shifted.copy()
    for index in (tr.z_index, tr.w_index):
        out[index] = x[index] + (shifted[index] - x[index]) / ticks
    return out


class Controller:
    """Model predictive (path-following or tracking) controller built once from a problem.

    Parameters
    ----------
    problem
        A :class:`~mpfc.PathFollowingProblem` or :class:`~mpfc.TrackingProblem`.
    options
        :class:`SolverOptions` for the per-step solve. With ``backend="auto"`` (the default) the
        controller chooses the back-end from the problem (``riccati`` where it takes every
        feature of the problem, else ``ipopt``; :func:`~mpfc.solvers.choice.choose_backend`):
        :attr:`options` are then the options it built, with the chosen back-end,
        :attr:`requested_options` the ones given and :attr:`backend_choice` the choice and
        its reason.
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
    policy
        What a failed step applies and when the next solve starts cold
        (:class:`~mpfc.control.policy.FailurePolicy`; default: the shifted plan for up to N - 1
        steps, a cold start after 3 consecutive failures, then the input nearest zero).
    faults
        :class:`~mpfc.control.faults.Fault` s to inject into chosen solves (tests, ``mpfc stress``);
        the back-end is wrapped in a :class:`~mpfc.control.faults.FaultyBackend`.
    input_delay
        Steps by which the plant applies this controller's input late (a known dead time,
        e.g. an actuator bus with one sample of latency; default 0). With d > 0 every feedback
        first predicts the state d steps ahead with the controller's own model (RK4, the
        problem's substeps) under the d inputs it has sent that the plant has not yet applied,
        and does everything else (the projection (8a), the guard, the solve, the failure
        policy) at that predicted state and at t + d dt: the input it returns is the one for
        the interval it will act on. Before the first d inputs arrive the plant is taken to
        apply the admissible input nearest zero (what :func:`~mpfc.simulate` applies).
    control_period
        The sampling period of the loop (s): a divisor of the problem's ``dt`` (default: ``dt``,
        one step per interval). With ``dt / control_period = m > 1`` every step solves the same
        OCP (N intervals of dt, the same compiled code) from the measurement at ``k *
        control_period``, and the warm start is the last plan shifted by ``1/m`` of an
        interval (:func:`fractional_shift`); the input applies for one control period. Not
        with an ``input_delay`` (a dead time counts in intervals).
    """

    def __init__(
        self,
        problem: PathFollowingProblem | TrackingProblem,
        *,
        options: SolverOptions | None = None,
        projection: str = "closest",
        strict: bool = False,
        projection_grid: int | None = None,
        policy: FailurePolicy | None = None,
        faults: Sequence[Fault] | None = None,
        input_delay: int = 0,
        control_period: float | None = None,
    ) -> None:
        if not isinstance(problem, (PathFollowingProblem, TrackingProblem)):
            raise ConfigurationError(
                f"problem: expected a PathFollowingProblem or TrackingProblem, got {type(problem).__name__}"
            )
        if projection not in ("closest", "carry"):
            raise ConfigurationError(f"projection: expected 'closest' or 'carry', got {projection!r}")
        self.problem = problem
        requested = options if options is not None else SolverOptions()
        if not isinstance(requested, SolverOptions):
            raise ConfigurationError(f"options: expected SolverOptions, got {type(requested).__name__}")
        self.requested_options = requested  # as given: backend "auto" stays "auto" (resolved per build)
        self.options = requested
        if getattr(problem, "error_model", "projection") == "contouring":
            projection = "carry"  # the contouring model has no projection (8a)
        self.policy = policy if policy is not None else FailurePolicy()
        if not isinstance(self.policy, FailurePolicy):
            raise ConfigurationError(f"policy: expected an mpfc.control.policy.FailurePolicy, got {type(self.policy).__name__}")
        self.projection = projection
        if isinstance(input_delay, bool) or not isinstance(input_delay, (int, np.integer)) or input_delay < 0:
            raise ConfigurationError(f"input_delay: expected a whole number of steps >= 0, got {input_delay!r}")
        self.input_delay = int(input_delay)
        self.control_period, self.ticks = control_ticks(control_period, problem.dt)
        if self.ticks > 1 and self.input_delay:
            raise ConfigurationError(f"input_delay: expected 0 with control_period = {self.control_period:g} < dt = "
                                     f"{problem.dt:g} (the dead time counts in intervals), got {self.input_delay}")
        self.strict = bool(strict)
        self.tracking = isinstance(problem, TrackingProblem)
        self._projection_grid = projection_grid
        self._faults = faults
        self.rebuilds = 0
        self._construct(problem)
        self.reset()

    def _construct(self, problem: PathFollowingProblem | TrackingProblem) -> None:
        """Transcribe ``problem`` and build the back-end (compiled code from the cache if there)."""
        ocp = problem.ocp(parametric=True)
        self.backend_choice: BackendChoice = choose_backend(ocp, self.requested_options)
        self.options = self.backend_choice.options
        if ocp.soft and not backend_class(self.options.backend).soft_constraints:
            able = [n for n in backend_names() if backend_class(n).soft_constraints]
            raise ConfigurationError(
                f"backend: {self.options.backend!r} cannot take soft constraints (the groups "
                f"{[g.name for g in ocp.soft]} of {_soft_sources(ocp.soft)}); expected one of {able}"
            )
        self.problem = problem
        layout = layout_of(self.options.backend)
        self.transcription: Transcription = MultipleShooting(
            problem.horizon, problem.dt, problem.substeps, layout=layout
        ).transcribe(ocp)
        self._code = code_of(ocp)
        self.projector = problem_projector(problem, self._projection_grid)
        backend: Any = make_backend(self.transcription, self.options)
        if self._faults is not None:
            backend = FaultyBackend(backend, self._faults)
        self.backend: Backend = backend
        tr = self.transcription
        self._policy = PolicyState(self.policy, tr.horizon, tr.ocp.w_lb, tr.ocp.w_ub, problem.model.nu, ticks=self.ticks)
        # hard state bounds of the model (checked to classify a failed first step; views of
        # the OCP's arrays, which Transcription.apply updates in place)
        self._hard_x = (tr.ocp.z_lb[: problem.model.nx], tr.ocp.z_ub[: problem.model.nx])
        self._x_shape = (problem.model.nx,)
        self._nu = problem.model.nu
        self._theta1_at = int(tr.z_index[1, problem.model.nx])  # theta of stage 1 in the decision vector
        self._bounds_as_floats()
        self._t_offsets = problem.dt * np.arange(tr.horizon + 1)  # t_pred - t_k
        self._no_v = np.full(tr.horizon, np.nan)  # tracking's v_pred
        self._no_v.setflags(write=False)
        self._delay = DelayPredictor(self.input_delay, problem.dt, problem.substeps)  # inputs in flight: reset()
        # where the model's declared parameters sit in the design parameters (set_parameters)
        self._param_at = {k: tr.design.index(f"model.{k}").start for k in problem.model.parameter_names}
        self._param_index = np.array(list(self._param_at.values()), dtype=int)
        # whether the back-end solves the QP in prepare (rti's sensitivity feedback, and the
        # Riccati rti's QP feedback with its forward pass), for the predicted theta
        self._sensitivity = bool(getattr(backend, "prepares_qp", False))
        self._compiled: CompiledProjection | None = None  # the projection (8a) as compiled code
        if self.options.compiled and not self.tracking and self.projection == "closest":
            self._compiled = CompiledProjection.build(problem.model, self.projector, cache_dir=self.options.cache_dir,
                                                      optimization=self.options.build.optimization)

    def update(self, **changes: Any) -> bool:
        """Change the problem's numbers between steps, reusing the compiled code.

        Parameters
        ----------
        **changes
            Fields of the problem: ``Q``, ``R``, ``terminal_weight``, ``u_ref``, ``v_ref``,
            ``terminal_level``, ``constraint_limits``, ``path``, ``timing`` (path following),
            ``schedule`` (tracking); and of the model: ``state_bounds``, ``input_bounds``,
            ``parameters`` (a mapping of some of the model's declared parameters to new values).
            They are checked like a new problem's.

        Returns
        -------
        bool
            True when only parameter values changed (the generated code is reused: no build,
            no cache lookup); False when the change was structural (e.g. a bound that becomes
            infinite, a path of another kind, a non-diagonal weight where the code has a
            diagonal one) and the controller was rebuilt, which :attr:`rebuilds` counts.

        The closed loop continues from the previous solution (the warm start is kept); call
        :meth:`reset` to start a new one.
        """
        if not changes:
            return True
        p = self.problem
        changes = dict(changes)
        new = changed_problem(p, changes)
        tr = self.transcription
        if not same_code(p, new, tr, self._code, set(changes)):
            self.rebuilds += 1
            self._construct(new)
            self.reset()
            return False
        self._policy.settle()  # a plan kept by the last feedback is clipped to the bounds it was solved with
        tr.apply(tr.design.pack(new.design_values()))
        self.problem = new
        self._bounds_as_floats()
        if "path" in changes or "projection_indices" in changes:
            self.projector = problem_projector(new, self._projection_grid)
            # the compiled projection has the old path's grid built in: project in Python now
            # (compiling the new one would cost seconds, which update() is there to avoid)
            self._compiled = None
        return True

    def set_parameters(self, values: Mapping[str, float]) -> None:
        """Run-time values of some of the model's declared parameters, from the next feedback on.

        The values are written into the design parameters in place: no problem is made and
        nothing is built or checked but the names and finiteness (microseconds, a call per
        step is fine). The closed loop's estimator sets the disturbance estimate so (the
        parameters ``d_<target>`` of :meth:`mpfc.estimation.Estimation.problem`); the
        input-delay prediction uses them too. :attr:`problem` keeps the declared values, and
        :meth:`update` writes those back.
        """
        d = self.transcription.d
        at = self._param_at
        for name, value in values.items():
            if name not in at:
                raise ConfigurationError(f"parameters: expected names of {list(at)}, got {name!r}")
            v = float(value)
            if not math.isfinite(v):
                raise ConfigurationError(f"parameters.{name}: expected a finite number, got {v}")
            d[at[name]] = v

    def _bounds_as_floats(self) -> None:
        """v's bounds (the OCP's w bounds after u) as floats, for the feedback's clip of the
        applied v (set when built and by :meth:`update`)."""
        m = self.problem.model
        w_lb, w_ub = self.transcription.ocp.w_lb, self.transcription.ocp.w_ub
        self._v_bounds = (float(w_lb[m.nu]), float(w_ub[m.nu])) if w_lb.size > m.nu else (math.nan, math.nan)

    @property
    def build(self) -> BuildInfo:
        """How the back-end's solver was built: compiled or not, cache hit, construction and
        compile seconds, size of the generated C code (see :class:`~mpfc.ocp.codegen.BuildInfo`)."""
        return self.backend.build

    @property
    def projection_build(self) -> BuildInfo | None:
        """How the compiled projection (8a) was built, or ``None`` where the projection runs in
        Python (interpreted options, tracking, another projection kind, no C compiler)."""
        return None if self._compiled is None else self._compiled.build_info

    def reset(self, in_flight: Sequence[Any] | None = None) -> None:
        """Forget the previous solution, theta and the failure policy's plan (start a new closed loop).

        ``in_flight``: with ``input_delay`` d > 0, the d inputs already sent that the plant has
        not applied yet, oldest first (default: d times the admissible input nearest zero).
        """
        self._forget()
        self._policy.reset()
        self._k = 0
        # the inputs sent that the plant has not applied yet (input_delay > 0), oldest first
        self._delay.reset(self.problem.model, in_flight)
        self._prepared = False  # prepare() ran since the last feedback()
        self._prep: _Prepared | None = None  # what it prepared (None: the next solve is cold)
        self._preparation_time = 0.0
        if isinstance(self.backend, FaultyBackend):
            self.backend.reset_count()

    def _forget(self) -> None:
        """Drop every solver memory and theta: the next solve is a fresh controller's."""
        self._good: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # last successful (x, lam_x, lam_g)
        self._good_copied = True  # whether _good is the controller's own copy (not the back-end's arrays)
        self._theta_prev: float | None = None
        self._theta_carry: float | None = None
        if self._compiled is not None:
            self._compiled.forget()  # the projection's local search near the predicted output

    # -- per step -------------------------------------------------------------------------
    def initial_theta(self, x: np.ndarray, t: float) -> float:
        """theta(t_k) for state ``x`` at time ``t`` (does not change the controller; NaN for
        a projection of a non-finite state)."""
        p = self.problem
        if isinstance(p, TrackingProblem):
            return float(p.theta_ref(t))
        if self.projection == "carry" and self._theta_carry is not None:
            return float(np.clip(self._theta_carry, p.theta_start, p.theta_end))
        if self._compiled is not None and self.projection == "closest":
            return self._compiled.theta(np.asarray(x, dtype=float).ravel(), self._theta_prev)
        y = p.model.output_of(x)[list(self.projector.indices)]
        if not np.isfinite(y).all():
            return float("nan")  # the guard names it
        return self.projector.project(y, self._theta_prev)

    def _parameters(self, x: np.ndarray, theta: float, t: float) -> np.ndarray:
        p = self.problem
        if isinstance(p, TrackingProblem):
            N, dt = p.horizon, p.dt
            grid = t + dt * np.arange(N + 1)
            th = p.theta_ref(grid)
            rates = np.diff(th) / dt
            return np.r_[x, theta, rates, self.transcription.d]
        # (x, theta, d) written into a new array: ~1 us against ~3 us for numpy.concatenate
        nx = x.size
        out = np.empty(nx + 1 + self.transcription.d.size)
        out[:nx] = x
        out[nx] = theta
        out[nx + 1:] = self.transcription.d
        return out

    def _initial_guess(self, x: np.ndarray, theta: float) -> np.ndarray:
        tr = self.transcription
        N = tr.horizon
        z = np.tile(np.r_[x, theta], (N + 1, 1))
        w_mid = 0.5 * (np.where(np.isfinite(tr.ocp.w_lb), tr.ocp.w_lb, 0) + np.where(np.isfinite(tr.ocp.w_ub), tr.ocp.w_ub, 0))
        w = np.tile(w_mid, (N, 1))
        return tr.pack(z, w)

    def _warm_start(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last successful solution shifted by the steps since it was solved (plus this one)."""
        assert self._good is not None
        tr = self.transcription
        x, lx, lg = self._good
        if self.ticks == 1:
            for _ in range(self._policy.age + 1):
                x = tr.shift(x)
                lx, lg = tr.shift_multipliers(lx, lg)
            return x, lx, lg
        for _ in range(self._policy.age + 1):  # one control period each: 1/ticks of an interval
            x = fractional_shift(tr, x, tr.shift(x), self.ticks)
            slx, slg = tr.shift_multipliers(lx, lg)
            lx, lg = fractional_shift(tr, lx, slx, self.ticks), lg + (slg - lg) / self.ticks
        return x, lx, lg

    def _next_lap(self, warm: Any) -> Any:
        """Open-ended laps (:meth:`mpfc.Path.laps` ``("open")``): once the last theta passed the first
        lap's end, one lap length off it, off the carried theta and off every theta of the shifted
        plan ``warm`` (x, lam_x, lam_g; None: a cold start). r and theta's dynamics are the same
        there, so the plan and its multipliers stay a solution; returns ``warm`` (a copy if moved)."""
        path = self.problem.path
        if self.tracking or not path.open_ended or self._theta_prev is None or path.lap is None:
            return warm
        lap = float(path.lap)
        if not self._theta_prev >= path.theta_start + lap:
            return warm
        self._theta_prev -= lap
        if self._theta_carry is not None:
            self._theta_carry -= lap
        if warm is None:
            return None
        x = warm[0].copy()
        x[self.transcription.z_index[:, self.problem.model.nx]] -= lap
        return (x, *warm[1:])

    def _measured(self, x: Any, t: float | None) -> tuple[np.ndarray, float]:
        """The measured state and time as numbers of the right size (finiteness is the guard's)."""
        if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == self._x_shape:
            xv = x  # already what is needed (the common case in a loop): no conversion
            if t is None:
                return xv, self._k * self.control_period
            if type(t) is float:
                return xv, t
            x = xv
        try:
            xv = np.asarray(x, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"x: expected a sequence of numbers, got {x!r}") from exc
        if xv.ndim > 1:
            raise ConfigurationError(f"x: expected a 1-D vector, got an array of shape {xv.shape}")
        xv = xv.reshape(-1)
        nx = self.problem.model.nx
        if xv.size != nx:
            raise ConfigurationError(f"x: expected {nx} entries, got {xv.size}")
        if t is None:
            return xv, self._k * self.control_period
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
            raise ConfigurationError(f"t: expected a number, got {t!r}")
        return xv, float(t)

    # -- the real-time API: prepare() after an input is sent, feedback(x, t) at the measurement ----
    def prepare(self) -> float:
        """Do the next step's work that needs no measurement; returns its wall time (s).

        Decides (by the failure policy) whether the next solve starts cold; if not, shifts the
        last successful plan (primal and dual) by the steps since it was solved, checks it
        (:mod:`mpfc.control.guard`) and lets the back-end prepare from it (``rti``: the linearization
        at the shifted plan, whose initial stage is the predicted state). Call it after the
        previous input was sent, while the plant moves; :meth:`feedback` then needs only the
        measurement. Calling it twice before a feedback does nothing the second time. A
        back-end that raises here makes the next feedback a failed step (``SOLVER_INTERNAL``).
        """
        t0 = time.perf_counter()
        if self._prepared:
            return time.perf_counter() - t0
        self._prepared = True
        self._prep = None
        if self._good is not None and not self._good_copied:  # the last feedback's solution, kept as ours
            self._good, self._good_copied = (self._good[0].copy(), self._good[1].copy(), self._good[2].copy()), True
        self._policy.settle()  # the plan the last feedback kept, clipped to the bounds
        if self._good is None or self._policy.cold_start:
            theta = self._theta_prev
            self._forget()  # the cold start is a fresh controller's solve from the next measurement
            if self.projector.reach is not None:  # on a path that passes over itself theta continues from
                self._theta_prev = theta  # the last one (a fresh projection would search the first lap)
                self._next_lap(None)
        else:
            tr = self.transcription
            x0, lx, lg = self._next_lap(self._warm_start())
            # the predicted parameters: the shifted plan's initial stage stands for the
            # measurement (path following has no others; tracking's rates follow the clock)
            z_pred = x0[tr.z_index[0]]
            t_next = self._k * self.control_period
            theta_pred = float(z_pred[-1])
            if self._compiled is not None:
                self._compiled.forget()
                if np.isfinite(z_pred).all():  # the grid points that can win near the prediction
                    self._compiled.prepare(z_pred, self._theta_prev)
            if self._sensitivity:
                # rti's QP is solved now, for theta as the feedback's projection will give it
                # for the predicted state: dz0 is then the state's prediction error alone
                projected = self.initial_theta(z_pred[:-1], t_next)
                theta_pred = projected if np.isfinite(projected) else theta_pred
            predicted = self._parameters(z_pred[:-1], theta_pred, t_next)
            # the bounds but for z0 (the measurement's, checked at the feedback) need no measurement
            lbx, ubx = tr.bounds(predicted)
            issue = guard.first_issue([("warm_start", x0, False), ("warm_start.lam_x", lx, False),
                                       ("warm_start.lam_g", lg, False), ("bounds.lower", lbx, True),
                                       ("bounds.upper", ubx, True)])
            error = ""
            t1 = time.perf_counter()
            if issue is None:
                try:
                    self.backend.prepare(x0, predicted, lx, lg)
                except (KeyboardInterrupt, SystemExit):
                    raise
                except Exception as exc:  # reported by the feedback as a failed step
                    error = f"the back-end's prepare raised {type(exc).__name__}: {exc}"
            self._prep = _Prepared(x0, lx, lg, issue, error, time.perf_counter() - t1)
        self._preparation_time = time.perf_counter() - t0
        return self._preparation_time

    def feedback(self, x: Any, t: float | None = None) -> ControlStep:
        """The input for the measured state ``x`` (time ``t`` for tracking): measurement to input.

        Checks every number the solve depends on (:mod:`mpfc.control.guard`), projects the
        measurement onto the path (8a), solves the prepared problem (a cold solve when the
        failure policy asks for one; for ``rti`` the QP at the prepared linearization),
        checks the result, applies the failure policy (:mod:`mpfc.control.policy`; or raises with
        ``strict``) and packs the step. ``feedback_time`` covers all of it, from entry to
        return. Runs :meth:`prepare` first if it has not run since the last feedback (and
        counts it as preparation). ``t`` defaults to ``k * control_period`` for the k-th step
        since :meth:`reset`.
        """
        t_entry = time.perf_counter()
        if not self._prepared:
            self.prepare()
            t_entry = time.perf_counter()
        tr = self.transcription
        xv, tk = self._measured(x, t)
        x_field = "x"
        if self.input_delay and all_finite(xv):  # the state and time at which this input will act (a known dead time)
            xv, tk = self._delay.ahead(self.problem.model, xv, tk, self.transcription.d[self._param_index])
            x_field = PREDICTED_FIELD
        self._prepared = False  # this feedback uses what was prepared
        prep = self._prep
        first = self._k == 0
        cold = prep is None
        # the guard (mpfc.control.guard): one fused test of the measurement, theta and the parameter
        # vector (x, theta, d), whose dot product is NaN or inf when any is not (x itself is
        # tested once before its projection, inside initial_theta); the named finding (x
        # first, then t, theta, the parameters) only when it fails
        issue = None
        theta = float("nan")
        x0 = None
        params = None
        if math.isfinite(tk):
            theta = self.initial_theta(xv, tk)
            params = self._parameters(xv, theta, tk)
        if params is None or not (math.isfinite(theta) and all_finite(params)):
            issue = guard.first_issue([(x_field, xv, False), ("t", [tk], False), ("theta", [theta], False),
                                       ("parameters", params, False)])
            if issue is not None and issue.field in (x_field, "t"):
                theta = float("nan")  # not projected: the measurement was refused
        if issue is None:
            assert params is not None  # set whenever t is finite (a non-finite t is an issue)
            if prep is None:
                x0 = self._initial_guess(xv, theta)
                lbx, ubx = tr.bounds(params)
                issue = guard.first_issue([("bounds.lower", lbx, True), ("bounds.upper", ubx, True)])
            else:
                # x0's initial stage is the predicted one (the shifted plan): the back-ends fix
                # it to the measurement themselves, and RTI linearized at the prediction; the
                # warm start and the bounds were checked by prepare()
                x0 = prep.x0
                issue = prep.issue
        elif issue.field not in (x_field, "t"):  # the guess the record shows (a refused theta or parameters)
            x0 = self._initial_guess(xv, theta) if prep is None else prep.x0
        out = None
        self._wall = 0.0
        if issue is not None:
            status, message, iterations, elapsed = SolverStatus.INVALID_INPUT, issue.message, 0, 0.0
        else:
            assert x0 is not None and params is not None
            out, status, message = self._solve(x0, params, prep, first)
            iterations = out.iterations if out is not None else 0
            elapsed = out.solve_time if out is not None else 0.0
            if first and not status.ok:
                violated = self._violated_bound(xv)
                if violated:
                    status, message = SolverStatus.INFEASIBLE_INITIAL_STATE, f"{violated} ({status.value}: {message})"
        if not status.ok and self.strict:
            raise SolverError(
                f"step {self._k}: the OCP solve failed with {status.value} ({message}) after "
                f"{iterations} iterations at x = {xv.tolist()}, theta = {theta:.6g}"
            )
        step = self._finish(xv, tk, theta, out, x0, status, message, iterations, elapsed, cold)
        if self.input_delay:
            self._delay.sent(step.u)
        # the clock stops where the input leaves: the record is frozen, its timer set last
        object.__setattr__(step, "feedback_time", time.perf_counter() - t_entry)
        return step

    def step(self, x: Any, t: float | None = None) -> ControlStep:
        """:meth:`prepare` (if it has not run since the last feedback) then :meth:`feedback` at ``x``.

        ``t`` defaults to ``k * control_period`` for the k-th call since :meth:`reset`. Every number the
        solve depends on is checked first (:mod:`mpfc.control.guard`); a failed or refused solve is
        handled by the failure policy (:mod:`mpfc.control.policy`), or raises with ``strict``.
        """
        self.prepare()
        return self.feedback(x, t)

    @property
    def in_flight(self) -> list[np.ndarray]:
        """The inputs sent that the plant has not applied yet (``input_delay`` of them), oldest first."""
        return [np.array(u, dtype=float) for u in self._delay.in_flight]

    def _solve(self, x0: np.ndarray, params: np.ndarray, prep: _Prepared | None, first: bool
               ) -> tuple[Any, SolverStatus, str]:
        """Call the back-end (a cold solve, or the feedback of what was prepared); its output,
        the checked status and the message (never raises)."""
        t0 = time.perf_counter()
        try:
            if prep is None:
                out = self.backend.solve_first(x0, params, capped=not first)  # a cold start in the loop has max_time
            elif prep.error:
                self._wall = prep.seconds
                return None, SolverStatus.SOLVER_INTERNAL, prep.error
            else:
                out = self.backend.feedback(params)
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # a back-end that raises is a failed step, not a lost closed loop
            self._wall = time.perf_counter() - t0 + (prep.seconds if prep is not None else 0.0)
            return None, SolverStatus.SOLVER_INTERNAL, f"the back-end raised {type(exc).__name__}: {exc}"
        # the back-end's whole time for this step: its preparation (before the measurement) too
        self._wall = wall = time.perf_counter() - t0 + (prep.seconds if prep is not None else 0.0)
        status, message = out.status, out.message
        finite = all_finite(out.x)
        if status.ok and not finite:
            status, message = SolverStatus.NUMERICAL_ERROR, f"{message}; non-finite solution reported as {out.status.value}"
        cap = self.options.max_time
        # the controller's own clock, whatever the back-end says; the cold first solve runs
        # before the loop starts and is not capped (first_max_iter caps it)
        if cap is not None and not first and wall > cap:
            note = f"took {wall * 1e3:.3g} ms > max_time = {cap * 1e3:.3g} ms"
            status, message = (SolverStatus.TIME_LIMIT, f"{message}; {note}") if status.ok else (status, f"{message}; {note}")
        return out, status, message

    def _violated_bound(self, x: np.ndarray) -> str:
        """The first hard state bound ``x`` violates, as ``x_ub[i] (name <= value): got ...``, or ''."""
        lo, hi = self._hard_x
        names = self.problem.model.state_names
        tol = 1e-9
        for i in range(x.size):
            if x[i] > hi[i] + tol * (1 + abs(hi[i])):
                return f"x_ub[{i}] ({names[i]} <= {hi[i]:.6g}): got {names[i]} = {x[i]:.6g}"
            if x[i] < lo[i] - tol * (1 + abs(lo[i])):
                return f"x_lb[{i}] ({names[i]} >= {lo[i]:.6g}): got {names[i]} = {x[i]:.6g}"
        return ""

    def _finish(self, xv: np.ndarray, tk: float, theta: float, out: Any, x0: np.ndarray | None, status: SolverStatus,
                message: str, iterations: int, elapsed: float, cold: bool) -> ControlStep:
        """Apply the failure policy and build the step's record (its ``feedback_time`` is set by the caller)."""
        tr = self.transcription
        nu = self._nu
        slack: Mapping[str, float] = NO_SLACK
        if not status.ok:
            return self._finish_failed(xv, tk, theta, x0, status, message, iterations, elapsed, cold)
        assert out is not None
        x = out.x
        # the back-end's arrays, copied by the next prepare() before the back-end runs again
        # (the copies need no measurement: they are preparation)
        self._good, self._good_copied = (x, out.lam_x, out.lam_g), False
        # the nominal policy step (PolicyState.accept, the lean half of succeeded()): the plan
        # w (a new array, fancy indexing) is kept; it is clipped to the bounds (interior-point
        # iterates may sit ~tol outside them) at its first use, by the next prepare() at the
        # latest. The applied input is its first row clipped now, u to the model's input
        # bounds (the OCP's: Transcription.apply keeps them equal), v to the timing law's.
        w = x[tr.w_index]
        pol = self._policy
        pol.accept(w)
        m = self.problem.model
        u = np.maximum(w[0, :nu], m.u_lb)  # = clip, without its wrapper's cost
        np.minimum(u, m.u_ub, out=u)
        u.setflags(write=False)
        v = float("nan")
        if not self.tracking:  # in floats (as numpy's clip: NaN stays NaN)
            v = min(max(float(w[0, nu]), self._v_bounds[0]), self._v_bounds[1])
            if math.isfinite(theta):
                self._theta_prev = theta
                self._theta_carry = float(x[self._theta1_at])  # the predicted theta at the next step
        if tr.slack_index:
            slack = MappingProxyType({name: float(np.max(s, initial=0.0)) for name, s in tr.slacks(x).items()})
        self._k += 1
        # the values of a Predicted in its field order, as a tuple (read by name when the
        # predictions are first read): a Predicted built by keyword costs ~1 us more per step,
        # 5 % of rti's sensitivity feedback; tests/test_pinned_records.py pins the order
        predicted = (tk, self._t_offsets, x, tr.z_index, self._x_shape[0], w, nu,
                     self._no_v if self.tracking else None, pol.w_lb, pol.w_ub)
        return lazy_control_step(
            u, v, float(theta), status, False, iterations, elapsed,
            self._preparation_time, float("nan"), out.f, message, PolicyAction.NOMINAL, cold, slack, self._wall,
            predicted,
        )

    def _finish_failed(self, xv: np.ndarray, tk: float, theta: float, x0: np.ndarray | None, status: SolverStatus,
                       message: str, iterations: int, elapsed: float, cold: bool) -> ControlStep:
        """:meth:`_finish` for a failed or refused step: the failure policy's input, every field made now."""
        tr = self.transcription
        m = self.problem.model
        nu = self._nu
        decision = self._policy.failed(xv)
        if decision.note:
            message = f"{message}; {decision.note}"
        guess = x0 if x0 is not None and np.isfinite(x0).all() else None
        z = tr.unpack(guess)[0] if guess is not None else np.full((tr.horizon + 1, tr.ocp.nz), np.nan)
        slack: Mapping[str, float] = NO_SLACK
        if tr.slack_index:
            slack = MappingProxyType({name: float("nan") for name, _ in tr.slack_index})
        plan, w0, action = decision.plan, decision.w, decision.action
        plan.setflags(write=False)
        u = np.maximum(w0[:nu], m.u_lb)  # = clip, without its wrapper's cost
        np.minimum(u, m.u_ub, out=u)
        v = float(w0[nu]) if not self.tracking else float("nan")
        # read-only views of arrays this step owns (z; the policy's plan, read-only itself)
        z.setflags(write=False)
        nx = self._x_shape[0]
        t_pred = tk + self._t_offsets
        u.setflags(write=False)
        t_pred.setflags(write=False)
        if not self.tracking and math.isfinite(theta):
            self._theta_prev = theta
            self._theta_carry = theta
        self._k += 1
        return control_step(
            u, v, float(theta), t_pred, z[:, :nx], plan[:, :nu], z[:, nx],
            plan[:, nu] if not self.tracking else self._no_v, status, action is not PolicyAction.NOMINAL, iterations,
            elapsed, self._preparation_time, float("nan"), float("nan"), message, action, cold, slack, self._wall,
        )


@dataclass(frozen=True, eq=False)
class _Prepared:
    """What :meth:`Controller.prepare` left for the next feedback (a warm step only)."""

    x0: np.ndarray  # the warm start: the last good plan shifted, its initial stage the prediction
    lam_x: np.ndarray
    lam_g: np.ndarray
    issue: guard.InputIssue | None  # the guard's finding in the warm start or bounds (reported at the feedback)
    error: str  # the back-end's prepare raised (reported at the feedback)
    seconds: float  # the back-end's prepare time


def _soft_sources(groups: Any) -> str:
    """Where a problem's soft groups come from: problem.soft and/or problem.corridor.soft."""
    names = {"problem.corridor.soft" if g.name == "corridor" else "problem.soft" for g in groups}
    return " and ".join(sorted(names, reverse=True))
