"""Disturbance models: the constant disturbance d that makes a model's prediction offset-free.

A controller whose model differs from its plant (an input gain 20 % off, a constant drift)
keeps an offset: its prediction says the plant is on the path while the plant sits beside it.
Offset-free MPC (Pannocchia & Rawlings 2003; Maeder, Borrelli & Morari 2009) augments the
model with a disturbance d that is constant in the model (d' = 0), estimates (x, d) from the
measurements and predicts with the estimate. Where the plant settles, the estimate of d
absorbs whatever mismatch keeps it from the model's steady state, and the prediction is right.

:class:`DisturbanceModel` is the choice of where d enters: ``"input"`` (u + d, on chosen
inputs), ``"state"`` (x' = f + d, on chosen states) or ``"output"`` (y = m(x) + d, on chosen
measured outputs). :meth:`DisturbanceModel.augment` builds the :class:`AugmentedModel` the
estimators use and the model the controller predicts with (d as the model's declared
parameters ``d_<name>``, so that it is a run-time parameter of the compiled OCP).

:func:`check_detectable` is the rank test of Pannocchia & Rawlings: the augmented pair is
detectable iff (A, C) is and ``rank [I - A, -B_d; C, C_d] = n + n_d``, which needs
``n_d <= n_y``. It is evaluated at points of a nominal trajectory moving along the path, not
at rest: a unicycle's heading is unobservable from its position while it stands still.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.estimation.measurement import Measurement
from mpfc.problem.model import Model, _rk4

__all__ = ["DISTURBANCE_KINDS", "AugmentedModel", "DetectabilityReport", "DisturbanceModel", "check_detectable",
           "moving_points"]

DISTURBANCE_KINDS = ("input", "state", "output")
"""Where a disturbance enters: the model's inputs, its state derivative, or the measured outputs."""


@dataclass(frozen=True)
class DisturbanceModel:
    """Where the constant disturbance d of the prediction model enters.

    Parameters
    ----------
    kind
        ``"input"``: x' = f(x, u + E d) (a constant input offset; default);
        ``"state"``: x' = f(x, u) + E d (a constant drift of chosen states);
        ``"output"``: y = m(x) + E d (a constant bias of chosen measured outputs; the
        controller's model is unchanged, the estimator removes the bias from x_hat).
    targets
        Which inputs, states or measured outputs (indices or names) carry a disturbance;
        ``None``: every input (``"input"``), every measured state (``"state"``, the states
        the measurement reads one to one), every measured output (``"output"``).
    """

    kind: str = "input"
    targets: tuple[int | str, ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise ConfigurationError(f"disturbance.kind: expected one of {list(DISTURBANCE_KINDS)}, got {self.kind!r}")
        if self.targets is not None:
            if isinstance(self.targets, (str, bytes)) or not isinstance(self.targets, Sequence) or not self.targets:
                raise ConfigurationError(f"disturbance.targets: expected a non-empty list of indices or names, "
                                         f"got {self.targets!r}")
            object.__setattr__(self, "targets", tuple(self.targets))

    def _picked(self, names: tuple[str, ...], what: str) -> list[int]:
        if self.targets is None:
            return list(range(len(names)))
        out: list[int] = []
        for t in self.targets:
            if isinstance(t, str) and t in names:
                out.append(names.index(t))
            elif isinstance(t, (int, np.integer)) and not isinstance(t, bool) and 0 <= t < len(names):
                out.append(int(t))
            else:
                raise ConfigurationError(f"disturbance.targets: expected {what} of {list(names)} (names or indices "
                                         f"in [0, {len(names)})), got {t!r}")
        if len(set(out)) != len(out):
            raise ConfigurationError(f"disturbance.targets: expected distinct {what}, got {list(self.targets)}")
        return out

    def augment(self, model: Model, measurement: Measurement) -> AugmentedModel:
        """The model augmented with this disturbance, measured by ``measurement``."""
        if measurement.nx != model.nx:
            raise ConfigurationError(f"measurement: expected a function of the model's {model.nx} states, "
                                     f"got one of {measurement.nx}")
        if self.kind == "input":
            picked = self._picked(model.input_names, "inputs")
            target_names = tuple(model.input_names[i] for i in picked)
            size = model.nu
        elif self.kind == "state":
            if self.targets is None and measurement.indices is None:
                raise ConfigurationError("disturbance.targets: expected the states of a 'state' disturbance (the "
                                         "measurement is not a choice of states), got None")
            names = model.state_names
            picked = (list(measurement.indices or ()) if self.targets is None else self._picked(names, "states"))
            target_names = tuple(names[i] for i in picked)
            size = model.nx
        else:
            picked = self._picked(measurement.names, "measured outputs")
            target_names = tuple(measurement.names[i] for i in picked)
            size = measurement.ny
        E = np.zeros((size, len(picked)))
        E[picked, range(len(picked))] = 1.0
        return AugmentedModel(model, measurement, self, E, tuple(f"d_{n}" for n in target_names))


@dataclass(frozen=True, eq=False)
class AugmentedModel:
    """A model with a constant disturbance d (d' = 0) and its measurement: what an estimator estimates.

    Made by :meth:`DisturbanceModel.augment` (or :meth:`plain` without a disturbance).

    Attributes
    ----------
    model
        The nominal model (the controller's problem's, without d).
    measurement
        The measured outputs y = m(x).
    disturbance
        The disturbance model, or ``None``.
    E
        Where d enters: the (nu x nd), (nx x nd) or (ny x nd) selection of its kind.
    names
        The disturbances' names ``d_<target>``: the declared parameters of :attr:`controller_model`.
    controller_model
        The model the controller predicts with: the nominal one plus d as declared parameters
        (default 0) for the kinds ``"input"`` and ``"state"``; the nominal one for ``"output"``.
    """

    model: Model
    measurement: Measurement
    disturbance: DisturbanceModel | None
    E: np.ndarray
    names: tuple[str, ...]
    controller_model: Model = field(init=False)

    def __post_init__(self) -> None:
        clash = sorted(set(self.names) & set(self.model.parameter_names))
        if clash:
            raise ConfigurationError(f"disturbance: the names {clash} are parameters of model {self.model.name!r} already")
        object.__setattr__(self, "controller_model", _disturbed(self) if self.in_dynamics else self.model)

    @classmethod
    def plain(cls, model: Model, measurement: Measurement) -> AugmentedModel:
        """``model`` measured by ``measurement``, without a disturbance (a state estimator only)."""
        return cls(model, measurement, None, np.zeros((model.nx, 0)), ())

    @property
    def kind(self) -> str | None:
        """The disturbance's kind, or ``None``."""
        return None if self.disturbance is None else self.disturbance.kind

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.model.nx

    @property
    def nd(self) -> int:
        """Number of disturbances."""
        return len(self.names)

    @property
    def ny(self) -> int:
        """Number of measured outputs."""
        return self.measurement.ny

    @property
    def in_dynamics(self) -> bool:
        """Whether d enters the dynamics (kinds ``"input"`` and ``"state"``): the controller predicts with it."""
        return self.nd > 0 and self.kind in ("input", "state")

    def xdot(self, x: Any, u: Any, d: Any, p: Any) -> Any:
        """x' of the augmented model at (x, u, d) with the nominal model's parameter values ``p`` (symbolic)."""
        m = self.model
        if self.kind == "input" and self.nd:
            return m.fp(x, u + ca.mtimes(ca.DM(self.E), d), p)
        if self.kind == "state" and self.nd:
            return m.fp(x, u, p) + ca.mtimes(ca.DM(self.E), d)
        return m.fp(x, u, p)

    def output(self, x: Any, d: Any) -> Any:
        """y = m(x) (+ E d for an output disturbance), symbolic."""
        y = self.measurement.function(x)
        if self.kind == "output" and self.nd:
            y = y + ca.mtimes(ca.DM(self.E), d)
        return y

    def step(self, dt: float, substeps: int, name: str = "mpfc_augmented_step") -> ca.Function:
        """The model's RK4 step over ``dt`` (``substeps`` of them, the OCP's integrator) with d held:
        (x, d, u, p) -> x_next."""
        x, d = ca.SX.sym("x", self.nx), ca.SX.sym("d", self.nd)
        u, p = ca.SX.sym("u", self.model.nu), ca.SX.sym("p", len(self.model.parameter_names))
        x_next = _rk4(lambda tau, z, w, t0: self.xdot(z, w, d, p), x, u, 0.0, dt, substeps)
        return ca.Function(name, [x, d, u, p], [x_next], ["x", "d", "u", "p"], ["x_next"])


def _disturbed(aug: AugmentedModel) -> Model:
    """The nominal model with d as declared parameters ``d_<target>`` (value 0): the controller's."""
    m = aug.model
    base = tuple(m.parameter_names)

    def split(p: Any) -> tuple[ca.SX, ca.SX]:
        pv = ca.vertcat(*[p[k] for k in base]) if base else ca.SX(0, 1)
        return pv, ca.vertcat(*[p[k] for k in aug.names])

    def dynamics(x: Any, u: Any, p: Any) -> Any:
        pv, d = split(p)
        return aug.xdot(x, u, d, pv)

    constraints = None
    if m.cp is not None:
        cp = m.cp

        def constraints(x: Any, u: Any, p: Any) -> Any:
            return cp(x, u, split(p)[0])

    parameters = dict(m.parameters or {}) | dict.fromkeys(aug.names, 0.0)
    # with declared parameters, dynamics and constraints take (x, u, p) (Model's docstring)
    return Model(dynamics=dynamics, states=m.state_names, inputs=m.input_names,  # type: ignore[arg-type]
                 state_bounds=(m.x_lb, m.x_ub), input_bounds=(m.u_lb, m.u_ub),
                 constraints=constraints,  # type: ignore[arg-type]
                 output=None if m.output is None else m.h, name=m.name, params=m.params, parameters=parameters)


@dataclass(frozen=True)
class DetectabilityReport:
    """The rank test of :func:`check_detectable` at each point of a nominal trajectory.

    Attributes
    ----------
    ranks
        rank [I - A, -B_d; C, C_d] at each point (K,).
    required
        n + n_d, the rank the test needs.
    nd, ny
        Disturbances and measured outputs (the test needs n_d <= n_y).
    worst
        The index of the point of the smallest rank.
    """

    ranks: np.ndarray
    required: int
    nd: int
    ny: int
    worst: int

    @property
    def detectable(self) -> bool:
        """Whether the test passed at every point (and n_d <= n_y)."""
        return self.nd <= self.ny and bool((self.ranks >= self.required).all())


def _rank_matrices(aug: AugmentedModel, dt: float, substeps: int) -> ca.Function:
    """(x, u, p) -> [(I - A)/dt, -B_d/dt; C, C_d] of the RK4 step at d = 0 (scaled by dt: the rank is
    the same and the blocks are of the same size)."""
    x, d = ca.SX.sym("x", aug.nx), ca.SX.sym("d", aug.nd)
    u, p = ca.SX.sym("u", aug.model.nu), ca.SX.sym("p", len(aug.model.parameter_names))
    F = aug.step(dt, substeps)(x, d, u, p)
    y = aug.output(x, d)
    top = ca.horzcat((ca.SX.eye(aug.nx) - ca.jacobian(F, x)) / dt, -ca.jacobian(F, d) / dt)
    bottom = ca.horzcat(ca.jacobian(y, x), ca.jacobian(y, d))
    M = ca.substitute(ca.vertcat(top, bottom), d, ca.DM.zeros(aug.nd))
    return ca.Function("mpfc_detectability", [x, u, p], [M])


def check_detectable(aug: AugmentedModel, x: Any, u: Any, *, dt: float, substeps: int, raise_error: bool = True,
                     tol: float = 1e-8) -> DetectabilityReport:
    """The detectability test of Pannocchia & Rawlings at the points ``(x[k], u[k])`` of a nominal trajectory.

    Parameters
    ----------
    aug
        The augmented model.
    x, u
        States (K, nx) and inputs (K, nu) of a nominal trajectory moving along the path
        (:func:`moving_points` picks them from a nominal closed loop).
    dt, substeps
        The controller's sampling time and RK4 substeps (the discrete model tested).
    raise_error
        Raise :class:`~mpfc.ConfigurationError` when the test fails (default); else only report.
    tol
        Singular values below ``tol * max(1, largest)`` count as zero.

    Raises
    ------
    ConfigurationError
        Naming the failed condition (n_d <= n_y, or the rank at the worst point) and the
        disturbance models that pass the test at these points.
    """
    X = np.atleast_2d(np.asarray(x, dtype=float))
    U = np.atleast_2d(np.asarray(u, dtype=float))
    if X.shape[0] == 0 or X.shape[0] != U.shape[0] or X.shape[1] != aug.nx or U.shape[1] != aug.model.nu:
        raise ConfigurationError(f"x, u: expected (K, {aug.nx}) states and (K, {aug.model.nu}) inputs with K >= 1, "
                                 f"got shapes {X.shape} and {U.shape}")
    report = _ranks(aug, X, U, dt, substeps, tol)
    if raise_error and not report.detectable:
        raise ConfigurationError(_refusal(aug, report, X, U, dt, substeps, tol))
    return report


def _ranks(aug: AugmentedModel, X: np.ndarray, U: np.ndarray, dt: float, substeps: int, tol: float
           ) -> DetectabilityReport:
    fn = _rank_matrices(aug, dt, substeps)
    pv = aug.model.parameter_values
    ranks = np.zeros(X.shape[0], dtype=int)
    for k in range(X.shape[0]):
        s = np.linalg.svd(np.asarray(fn(X[k], U[k], pv), dtype=float), compute_uv=False)
        ranks[k] = int((s > tol * max(1.0, float(s.max(initial=0.0)))).sum())
    return DetectabilityReport(ranks, aug.nx + aug.nd, aug.nd, aug.ny, int(np.argmin(ranks)))


def _alternatives(aug: AugmentedModel) -> list[DisturbanceModel]:
    """The disturbance models a refusal suggests: every input, the measured states, every output."""
    out = [DisturbanceModel("input")]
    if aug.measurement.indices is not None:
        out.append(DisturbanceModel("state"))
    out.append(DisturbanceModel("output"))
    return out


def _refusal(aug: AugmentedModel, report: DetectabilityReport, X: np.ndarray, U: np.ndarray, dt: float,
             substeps: int, tol: float) -> str:
    n, nd, ny = aug.nx, aug.nd, aug.ny
    what = f"disturbance: the {aug.kind} disturbance {list(aug.names)} is not detectable from the measured {list(aug.measurement.names)}"
    if nd > ny:
        why = f"expected n_d <= n_y (at most as many disturbances as measured outputs), got n_d = {nd} > n_y = {ny}"
    else:
        k = report.worst
        why = (f"expected rank [I - A, -B_d; C, C_d] = n + n_d = {n + nd} along the path, got {report.ranks[k]} at "
               f"point {k} of {report.ranks.size} (x = {np.round(X[k], 4).tolist()}, u = {np.round(U[k], 4).tolist()})")
    passing = []
    for alt in _alternatives(aug):
        if alt == aug.disturbance:
            continue
        try:
            other = alt.augment(aug.model, aug.measurement)
        except ConfigurationError:
            continue
        if _ranks(other, X, U, dt, substeps, tol).detectable:
            passing.append(f"kind = {alt.kind!r} on {list(other.names)}")
    hint = ("; choose " + " or ".join(passing)) if passing else (
        "; no input, state or output disturbance on every target passes: measure more outputs or disturb fewer targets")
    return f"{what}: {why}{hint}"


def moving_points(x: Any, u: Any, theta: Any, *, y: Any = None, count: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``count`` points (x_k, u_k) of a nominal closed loop where it moves along the path.

    The steps whose theta advances by between half and twice the median advance of the
    advancing steps (and, given the outputs ``y`` (K, ny) the path is compared with, whose output
    moves so too), evenly subsampled: a trajectory at its nominal speed, without its stop at
    the path's end (where a unicycle's heading is not observable) and without the first steps
    from a start off the path (a robot turning on the spot while theta is projected, or a
    tracking reference that moves on while the plant does not).
    """
    X, U = np.atleast_2d(np.asarray(x, dtype=float)), np.atleast_2d(np.asarray(u, dtype=float))
    ok = np.isfinite(X).all(axis=1) & np.isfinite(U).all(axis=1)
    th = np.asarray(theta, dtype=float).ravel()
    ok &= _steady(np.diff(th, append=th[-1]) if th.size else th)
    if y is not None:
        Y = np.asarray(y, dtype=float).reshape(X.shape[0], -1)
        ok &= _steady(np.linalg.norm(np.diff(Y, axis=0, append=Y[-1:]), axis=1))
    moving = np.nonzero(ok)[0]
    if moving.size == 0:
        raise ConfigurationError("theta: expected a nominal trajectory that moves along the path, got none that advances")
    pick = moving[np.unique(np.linspace(0, moving.size - 1, min(count, moving.size)).round().astype(int))]
    return X[pick], U[pick]


def _steady(step: np.ndarray) -> np.ndarray:
    """Which of the advances ``step`` are between half and twice the median positive one."""
    fin = np.isfinite(step)
    adv = step[fin & (step > 0)]
    if adv.size == 0:
        return np.zeros(step.size, dtype=bool)
    med = float(np.median(adv))
    return fin & (step >= 0.5 * med) & (step <= 2.0 * med)
