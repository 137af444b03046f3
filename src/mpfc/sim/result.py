"""Closed-loop results: immutable time-major arrays, P1-P3 metrics, save and load."""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.sim.certificate import value_certificate
from mpfc.sim.summary import RunSummary, Verdict, verdict

__all__ = ["SimulationResult", "Violation", "ViolationCheck"]


@dataclass(frozen=True)
class Violation:
    """A constraint violation found by mpfc's own check (not the solver's claim).

    Attributes
    ----------
    step
        The step k: of the applied input u_k, or of the plant state x_k reached.
    name
        The constraint, e.g. ``"u_ub[0] (u1 <= 12.5)"``, ``"x_lb[1] (x2 >= -1)"``, ``"c[0]"``.
    magnitude
        How far it is violated (> 0, in the constraint's unit).
    """

    step: int
    name: str
    magnitude: float


class ViolationCheck:
    """Checks applied inputs (bounds, c(x, u) <= 0) and plant states (bounds) of a model.

    A violation counts when it exceeds ``tol * (1 + |bound|)``; non-finite values always count.
    A check that finds nothing (the closed loop's every step) is a few float comparisons and,
    with c, one in-place call of it; the named findings are made only when one fails.
    """

    def __init__(self, model: Any, tol: float = 1e-9) -> None:
        self.model = model
        self.tol = tol
        # the bounds and their thresholds tol * (1 + |bound|) as Python floats, for the quick test
        self._u = self._limits(model.u_lb, model.u_ub)
        self._x = self._limits(model.x_lb, model.x_ub)
        self._c = None
        if model.c is not None:
            from mpfc.ocp.codegen import InPlaceCall

            self._c = InPlaceCall(model.c)

    def _limits(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[float, float, float, float]]:
        return [(float(lo_i), float(hi_i), self.tol * (1 + abs(float(lo_i))), self.tol * (1 + abs(float(hi_i))))
                for lo_i, hi_i in zip(np.asarray(lo, dtype=float).ravel(), np.asarray(hi, dtype=float).ravel(),
                                      strict=True)]

    @staticmethod
    def _within(values: list[float], limits: list[tuple[float, float, float, float]]) -> bool:
        """True when no entry is beyond a bound by more than its threshold (NaN and inf are not within)."""
        for v, (lo, hi, tol_lo, tol_hi) in zip(values, limits, strict=True):
            # written so that a NaN anywhere fails it (comparisons with NaN are False)
            if not (v - hi <= tol_hi and lo - v <= tol_lo and math.isfinite(v)):
                return False
        return True

    def _bounds(self, k: int, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, kind: str,
                names: tuple[str, ...]) -> list[Violation]:
        out = []
        for i in range(v.size):
            if not np.isfinite(v[i]):
                out.append(Violation(k, f"{kind}[{i}] ({names[i]} not finite)", float("inf")))
                continue
            over, under = v[i] - hi[i], lo[i] - v[i]
            if over > self.tol * (1 + abs(hi[i])):
                out.append(Violation(k, f"{kind}_ub[{i}] ({names[i]} <= {hi[i]:.6g})", float(over)))
            if under > self.tol * (1 + abs(lo[i])):
                out.append(Violation(k, f"{kind}_lb[{i}] ({names[i]} >= {lo[i]:.6g})", float(under)))
        return out

    def input(self, k: int, x: np.ndarray, u: np.ndarray) -> list[Violation]:
        """Violations of the input bounds and of c(x, u) <= 0 by the input u_k applied at x_k."""
        m = self.model
        u = np.asarray(u, dtype=float).ravel()
        uv = u.tolist()
        out = [] if self._within(uv, self._u) else self._bounds(k, u, m.u_lb, m.u_ub, "u", m.input_names)
        c_call = self._c
        if c_call is not None and all(map(math.isfinite, uv)) and all(map(math.isfinite, np.ravel(x).tolist())):
            c_call.args[0][:] = np.ravel(x)
            c_call.args[1][:] = u
            c_call.call()
            c = c_call.res[0]
            # a non-finite constraint value counts too (NaN > tol is False: it would pass silently)
            tol = self.tol
            if not all(ci <= tol and math.isfinite(ci) for ci in c.tolist()):
                out += [Violation(k, f"c[{i}]", float(c[i]) if np.isfinite(c[i]) else float("inf"))
                        for i in range(c.size) if not np.isfinite(c[i]) or c[i] > tol]
        return out

    def state(self, k: int, x: np.ndarray) -> list[Violation]:
        """Violations of the state bounds by the plant state x_k."""
        m = self.model
        x = np.asarray(x, dtype=float).ravel()
        if self._within(x.tolist(), self._x):
            return []
        return self._bounds(k, x, m.x_lb, m.x_ub, "x", m.state_names)


_ARRAYS = (
    "t", "x", "u", "theta", "v", "path_error", "solve_time", "feedback_time", "iterations", "cost", "fallback", "x_final",
    "stage_cost", "terminal_active", "prediction", "path_samples", "lateral_error", "lag_error", "preparation_time",
    "x_hat", "d_hat", "estimator_time",
)


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One closed loop, one row per sampling instant t_k.

    Attributes
    ----------
    kind
        ``"path_following"`` or ``"tracking"``.
    t, x, u
        Sampling instants (K,), measured states (K, nx), applied inputs (K, nu).
    theta, v
        theta(t_k) (the reference parameter for tracking) and the virtual input (NaN for
        tracking), both (K,).
    path_error
        Distance of the output from the path curve (in the projection coordinates), (K,).
    solve_time, feedback_time, iterations, cost, status, fallback
        Per step: the back-end's wall time (s, its preparation and feedback phases together),
        the controller's measurement-to-input time (s, :meth:`~mpfc.Controller.feedback`
        from entry to return: projection, solve or QP, checks, fallback, packing),
        iterations, optimal value (for ``rti`` the cost of the returned plan), status names
        and whether the fallback input was applied.
    x_final
        The state at t_K = t[-1] + dt, after the last input.
    end_error
        Distance of each x_k's output from the path's end point, (K + 1,) with x_final last.
    state_names, input_names, dt, settle_time, end_tolerance, u_lb, u_ub, x_lb, x_ub
        Context for metrics and files.
    loop_time
        Wall time of the whole closed loop (s), solver and plant included.
    meta
        Versions and configuration (JSON-serializable).
    stage_cost
        Per step, the predicted stage cost of the applied (first) interval, the integral of F
        over [t_k, t_k + dt] by the prediction's RK4 (K,); with ``cost`` it gives the value
        decrease certificate, :meth:`certificate`.
    terminal_active
        Per step, whether the prediction ended on the terminal constraint (an active
        inequality row, or any equality row), (K,).
    prediction
        Per step, the predicted outputs h(x̄) at the horizon's nodes, (K, N+1, ny) (the states
        when the model has no output); empty for results saved before it was recorded.
    path_samples
        The path for drawing: rows (theta, r(theta)) on a grid of its interval, (M, 1 + dim).
    lateral_error, lag_error
        Per step, the path error in the path's frame at ``theta`` (:mod:`mpfc.paths.frame`): signed
        lateral (positive left of the direction of travel) and lag (positive ahead), (K,);
        NaN when the projection has fewer than two components.
    action
        Per step, where the applied input came from (:class:`~mpfc.control.policy.PolicyAction`
        values: ``"nominal"``, ``"plan"``, ``"safe_stop"``).
    cold_start
        Per step, whether its solve started cold, (K,).
    wall_time
        Per step, the wall time of the back-end call measured by the controller (s), (K,).
    slack, slack_names
        Per step and soft group (:mod:`mpfc.problem.soft`), the largest slack of the plan, (K, G).
    violations
        Every constraint violation of an applied input or a plant state, found by mpfc's
        own check (:class:`Violation`).
    stalled_at, stall_time
        The time at which the loop was found to make no progress (``None``: it did not),
        and the window of that check (see :func:`mpfc.simulate`).
    preparation_time
        Per step, the wall time of the :meth:`~mpfc.Controller.prepare` before it (s): the
        work that needs no measurement, done while the previous input was applied (K,).
    approach
        Per step, whether the approach mode's controller made it (:mod:`mpfc.control.approach`), (K,);
        all False without the approach mode (empty for results saved before it was recorded).
    x_hat, d_hat, estimator_status, estimator_time, disturbance_names
        With an estimator in the loop (:func:`mpfc.simulate`'s ``estimator``), per step: the
        estimate of the state the controller was given (K, nx), of the disturbance (K, nd,
        named by ``disturbance_names``), the estimator's status
        (:class:`~mpfc.estimation.EstimatorStatus` values) and its wall time (s, (K,): the
        estimator's update from the measurement, the estimation's share of measurement to
        input, beside ``feedback_time``; the disturbance estimate of step k is the controller's
        parameters from step k + 1 on, set before its preparation); empty without one.
    """

    kind: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    path_error: np.ndarray
    solve_time: np.ndarray
    feedback_time: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray
    status: tuple[str, ...]
    fallback: np.ndarray
    x_final: np.ndarray
    end_error: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    dt: float
    settle_time: float
    end_tolerance: float
    u_lb: np.ndarray
    u_ub: np.ndarray
    x_lb: np.ndarray
    x_ub: np.ndarray
    loop_time: float
    meta: dict[str, Any] = field(default_factory=dict)
    stage_cost: np.ndarray = field(default_factory=lambda: np.zeros(0))
    terminal_active: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    prediction: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    path_samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    lateral_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lag_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    action: tuple[str, ...] = ()
    cold_start: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    wall_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    slack: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    slack_names: tuple[str, ...] = ()
    violations: tuple[Violation, ...] = ()
    stalled_at: float | None = None
    stall_time: float | None = None
    preparation_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    approach: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    x_hat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    d_hat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    estimator_status: tuple[str, ...] = ()
    estimator_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    disturbance_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("t", "x", "u", "theta", "v", "path_error", "solve_time", "feedback_time", "iterations", "cost",
                     "fallback", "x_final", "end_error", "u_lb", "u_ub", "x_lb", "x_ub", "stage_cost",
                     "terminal_active", "prediction", "path_samples", "lateral_error", "lag_error",
                     "cold_start", "wall_time", "slack", "preparation_time", "approach", "x_hat", "d_hat",
                     "estimator_time"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "status", tuple(self.status))
        object.__setattr__(self, "action", tuple(self.action))
        object.__setattr__(self, "slack_names", tuple(self.slack_names))
        object.__setattr__(self, "violations", tuple(self.violations))
        object.__setattr__(self, "estimator_status", tuple(self.estimator_status))
        object.__setattr__(self, "disturbance_names", tuple(self.disturbance_names))

    # -- metrics --------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        """Number of sampling instants K."""
        return int(self.t.size)

    @property
    def success(self) -> bool:
        """True when every step's solve converged and no fallback was applied."""
        return all(s in ("success", "acceptable") for s in self.status) and not self.fallback.any()

    @property
    def verdict(self) -> Verdict:
        """Whether the closed loop reached its goal, and why (:func:`mpfc.sim.summary.verdict`: not most
        steps failed, no stall, the path's end reached when the loop was to stop there, no constraint
        violation, a path-error metric that can be computed)."""
        return verdict(self)

    def _settled(self) -> np.ndarray:
        return self.t >= self.settle_time - 1e-9

    @property
    def path_error_max(self) -> float:
        """Largest path error for t >= settle_time (P1)."""
        e = self.path_error[self._settled()]
        return float(e.max()) if e.size else float("nan")

    @property
    def path_error_mean(self) -> float:
        """Mean path error for t >= settle_time (P1)."""
        e = self.path_error[self._settled()]
        return float(e.mean()) if e.size else float("nan")

    @property
    def lateral_error_max(self) -> float:
        """Largest ``|lateral error|`` (:mod:`mpfc.paths.frame`) for t >= settle_time (NaN if not recorded)."""
        e = self.lateral_error[self._settled()] if self.lateral_error.size == self.t.size else np.zeros(0)
        return float(np.abs(e).max()) if e.size and np.isfinite(e).all() else float("nan")

    @property
    def theta_monotone(self) -> bool:
        """True if theta never decreased (P2, forward motion)."""
        return bool(np.all(np.diff(self.theta) >= -1e-12))

    @property
    def input_violation_max(self) -> float:
        """Largest violation of the input bounds by the applied inputs (P3)."""
        u = self.u
        if u.size == 0:
            return 0.0
        return float(max(0.0, np.max(self.u_lb - u), np.max(u - self.u_ub)))

    @property
    def state_violation_max(self) -> float:
        """Largest violation of the state bounds at the sampling instants (P3)."""
        x = np.vstack([self.x, self.x_final[None, :]])
        return float(max(0.0, np.max(self.x_lb - x), np.max(x - self.x_ub)))

    @property
    def time_to_end(self) -> float | None:
        """First sampling instant at which the output is within ``end_tolerance`` of the path's end
        (for path following, with theta past the middle of the path, or of its last lap on a path
        of several laps: on a closed path a start near the seam is near the end point too, but at
        the lap's start, as is every lap's end); for a timing law that never stops
        (:class:`~mpfc.LapTiming`), the first instant with theta at the end."""
        times = np.r_[self.t, self.t[-1] + self.dt] if self.t.size else np.zeros(1)
        near = self.end_error <= self.end_tolerance
        if self.kind == "path_following" and self.path_samples.size and self.theta.size == near.size - 1:
            theta = np.r_[self.theta, self.theta[-1]]  # x_final: the last step's theta
            a, b = self.path_samples[0, 0], self.path_samples[-1, 0]
            lap = self.meta.get("lap")
            near &= theta >= (0.5 * (a + b) if lap is None else b - 0.5 * float(lap))
            if not self.meta.get("timing_stops", True):  # a lap timing law never stops: theta at the end
                near = theta >= b - self.end_tolerance
        hit = np.nonzero(near)[0]
        return float(times[hit[0]]) if hit.size else None

    @property
    def violation_max(self) -> float:
        """Largest violation found by the independent check (0.0 if none)."""
        return max((v.magnitude for v in self.violations), default=0.0)

    @property
    def slack_max(self) -> float:
        """Largest slack of any step and soft group (0.0 without soft groups; NaN steps ignored)."""
        s = self.slack[np.isfinite(self.slack)] if self.slack.size else np.zeros(0)
        return float(s.max()) if s.size else 0.0

    @property
    def status_counts(self) -> dict[str, int]:
        """How often each solver status occurred (plus ``fallback``: inputs from the fallback)."""
        counts = dict(Counter(self.status))
        counts["fallback"] = int(self.fallback.sum())
        return counts

    def summary(self) -> dict[str, Any]:
        """The P1-P3 metrics, solve-time statistics and failure counts as a JSON-ready dict:
        the fields of :class:`~mpfc.sim.summary.RunSummary` (``RunSummary.of(self)``) by name."""
        return RunSummary.of(self).to_dict()

    def certificate(self, *, rtol: float = 1e-3, atol: float = 1e-6) -> dict[str, Any]:
        """The value-decrease certificate: V_{k+1} - V_k <= -l_k + rtol * V_k + atol for each step.

        V_k is ``cost`` (the optimal value), l_k ``stage_cost`` (the applied interval's stage
        cost). See :func:`mpfc.analysis.stability.value_certificate` for the keys and the tolerance.
        """
        active = self.terminal_active if self.terminal_active.size == self.cost.size else None
        if self.stage_cost.size != self.cost.size:  # a result saved before stage costs were recorded
            return value_certificate(np.zeros(0), np.zeros(0), rtol=rtol, atol=atol)
        out = value_certificate(self.cost, self.stage_cost, t=self.t, terminal_active=active, rtol=rtol, atol=atol)
        out["terminal_constraint"] = bool(self.meta.get("terminal_constraint", False))
        return out

    # -- files ----------------------------------------------------------------------------
    def to_csv(self, path: str | FilePath) -> None:
        """Write one row per sampling instant: t, states, inputs, theta, v, path_error, lateral_error,
        lag_error, solve_ms, status.

        ``v`` is left empty where it is NaN (tracking), and so are the frame errors where they
        were not recorded.
        """
        header = ["t", *self.state_names, *self.input_names, "theta", "v", "path_error", "lateral_error", "lag_error",
                  "solve_ms", "status"]
        frame = self.lateral_error.size == self.steps and self.lag_error.size == self.steps
        lines = [",".join(header)]
        for k in range(self.steps):
            v = "" if np.isnan(self.v[k]) else repr(float(self.v[k]))
            status = self.status[k] + ("+fallback" if self.fallback[k] else "")
            if k < len(self.action) and self.action[k] == "safe_stop":
                status += "+safe_stop"
            row = [repr(float(self.t[k])), *(repr(float(a)) for a in self.x[k]), *(repr(float(a)) for a in self.u[k]),
                   repr(float(self.theta[k])), v, repr(float(self.path_error[k])),
                   *((_num(self.lateral_error[k]), _num(self.lag_error[k])) if frame else ("", "")),
                   repr(float(self.solve_time[k] * 1e3)), status]
            lines.append(",".join(row))
        FilePath(path).write_text("\n".join(lines) + "\n")

    def save(self, path: str | FilePath) -> None:
        """Save to a ``.npz`` file (arrays plus JSON metadata); see :meth:`load`."""
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update(end_error=self.end_error, u_lb=self.u_lb, u_ub=self.u_ub, x_lb=self.x_lb, x_ub=self.x_ub,
                      cold_start=self.cold_start, wall_time=self.wall_time, slack=self.slack,
                      approach=self.approach)
        header = {
            "kind": self.kind,
            "status": list(self.status),
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "dt": self.dt,
            "settle_time": self.settle_time,
            "end_tolerance": self.end_tolerance,
            "loop_time": self.loop_time,
            "meta": self.meta,
            "action": list(self.action),
            "slack_names": list(self.slack_names),
            "violations": [[v.step, v.name, v.magnitude] for v in self.violations],
            "stalled_at": self.stalled_at,
            "stall_time": self.stall_time,
            "estimator_status": list(self.estimator_status),
            "disturbance_names": list(self.disturbance_names),
        }
        with open(path, "wb") as fh:
            np.savez(fh, header=np.array(json.dumps(header)), **arrays)

    @classmethod
    def load(cls, path: str | FilePath) -> SimulationResult:
        """Load a result written by :meth:`save`."""
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                arrays = {name: data[name] for name in data.files if name != "header"}
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigurationError(f"path: {str(path)!r} is not a result saved by SimulationResult.save ({exc})") from exc
        return cls(
            kind=header["kind"],
            status=tuple(header["status"]),
            state_names=tuple(header["state_names"]),
            input_names=tuple(header["input_names"]),
            dt=header["dt"],
            settle_time=header["settle_time"],
            end_tolerance=header["end_tolerance"],
            loop_time=header["loop_time"],
            meta=header["meta"],
            action=tuple(header.get("action", ())),
            slack_names=tuple(header.get("slack_names", ())),
            violations=tuple(Violation(int(s), str(n), float(m)) for s, n, m in header.get("violations", [])),
            stalled_at=header.get("stalled_at"),
            stall_time=header.get("stall_time"),
            estimator_status=tuple(header.get("estimator_status", ())),
            disturbance_names=tuple(header.get("disturbance_names", ())),
            **arrays,
        )


def _num(value: float) -> str:
    return "" if np.isnan(value) else repr(float(value))
