"""The path-following problem, equations (5)-(8) of the paper, as a frozen, validated description.

:class:`~mpfc.Controller` compiles it. It reduces to the optimal control problem
:class:`~mpfc.problem.augmented.OCP` on the augmented state z = (x, theta) and input
w = (u, v), which :mod:`mpfc.ocp.transcription` discretizes. The tracking baseline
(:mod:`mpfc.problem.tracking`) reduces to the same kind of OCP; this module exports it and
the OCP too, where the code that reads problems has always found them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import KW_ONLY, dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths import corridor as _corridor
from mpfc.paths.path import Path
from mpfc.problem.augmented import (
    _FAST_FIELDS,
    OCP,
    _bound_values,
    _check_soft,
    _common_checks,
    _model_symbols,
    _model_values,
    _OnPath,
    _path_symbols,
    _path_values,
    _replace,
    _soft_values,
    _soften,
    _weight_values,
    _weighted,
)
from mpfc.problem.concerns import Constraints, Discretization, ErrorMeasure, StageCost, TerminalIngredients
from mpfc.problem.model import Model
from mpfc.problem.parameters import ParameterLayout
from mpfc.problem.soft import SoftConstraints, SoftGroup
from mpfc.problem.timing import TimingLaw
from mpfc.problem.tracking import LinearSchedule, TrackingProblem
from mpfc.problem.viability import braking_rows

__all__ = ["PathFollowingProblem", "TrackingProblem", "LinearSchedule", "OCP"]


@dataclass(frozen=True, eq=False)
class PathFollowingProblem(_OnPath):
    """The MPFC optimal control problem: equations (5)-(8) of the paper.

    ``model``, ``path`` and ``timing`` may be given by position, every other field by keyword.
    The fields are listed by concern, and each concern can be read back as one record (see
    :mod:`mpfc.problem.concerns`): the discretization (``horizon``, ``dt``, ``substeps``;
    :attr:`discretization`), the stage cost (``Q`` to ``progress_weight``; :attr:`cost`),
    the terminal ingredients (the ``terminal_*`` fields; :attr:`terminal`), the constraints
    (``soft`` to ``speed_limit``; :attr:`constraints`) and the error measure
    (``projection_indices``, ``error_model``, ``lag_weight``; :attr:`error_measure`).

    Parameters
    ----------
    model, path, timing
        The system, the path r(theta) compared with the model's output h(x), and the
        timing law theta' = g(theta, v).
    validate
        Check assumptions A6 (regular path inside the state bounds) and A7 (forward timing
        law that can stop at the path's end) at construction, raising
        :class:`~mpfc.PathError` / :class:`~mpfc.TimingLawError` (default). ``False`` builds
        the problem anyway so that :func:`mpfc.check_stability` can report every violated
        condition at once; sizes and types are always checked.

    horizon
        Number of sampling intervals N of the prediction (T_P = N * dt).
    dt
        Sampling time delta (s).
    substeps
        RK4 steps per interval of the prediction model.

    Q
        Weight of y = (h(x) - r(theta), theta - theta_end): (ny+1)-vector (diagonal) or matrix.
    R
        Weight of w = (u - u_ref, v - v_ref): (nu+1)-vector or matrix.
    u_ref, v_ref
        References subtracted from u and v in the default cost (default 0).
    stage_cost
        Optional user stage cost F(x, u, theta, v) replacing the quadratic default.
    speed_reference, speed_weight
        Optional desired path speed s_ref(theta) (number, function of theta or table
        ``(theta, values)``) and the weight of ``(theta' |r'| - s_ref)^2`` in the stage cost.
    progress_weight
        Weight of the progress reward ``-progress_weight * theta' |r'|`` in the stage cost (0: none).

    terminal_weight
        Weight P of the terminal penalty E = y' P y at the horizon's end (default: Q).
    terminal_cost
        Optional user terminal penalty E(x, theta) replacing the quadratic default.
    terminal_level
        Optional level alpha > 0 of the terminal region {(x, theta): E(x, theta) <= alpha}
        (a sublevel set of the terminal penalty; combined with ``terminal_constraint`` when
        both are given). :func:`mpfc.design_terminal` computes one.
    terminal_constraint
        Optional terminal region {(x, theta): e(x, theta) <= 0}.
    terminal_on_path
        Constrain the end of the horizon onto the path: h(x_N) = r(theta_N).
    terminal_braking
        Optional ratio in (0, 1]: constrain the end of the horizon to the braking set of the
        model's bounded chains of integrators, assuming this fraction of the braking input
        (:func:`mpfc.problem.viability.braking_rows`; 0.8 is :data:`mpfc.problem.viability.DEFAULT_RATIO`).
        It makes the problem recursively feasible where the horizon is shorter than the
        braking time (the two-link arm's joints). With soft state bounds the rows are soft
        too (the group ``"terminal_braking"``, at stages 1..N, with the state bounds' weight).
        Raises :class:`~mpfc.ConfigurationError` for a model without such a chain.

    soft
        Which constraints are soft (an exact L1 penalty on slacks, see :mod:`mpfc.problem.soft`);
        ``None``: all hard.
    constraint_limits
        Upper limits ``l`` of the model's constraints ``c(x, u) <= l`` (default 0), one per row.
    corridor
        Optional :class:`~mpfc.Corridor`: bounds on the signed lateral error at t_1..t_N
        of every prediction (see :mod:`mpfc.paths.corridor`), hard, or soft (``Corridor(soft=weight)``:
        the soft group ``"corridor"``; ipopt, riccati and rti).
    speed_limit
        Optional :class:`~mpfc.SpeedLimit`: s <= s_max(theta) for the path speed and the
        output's speed.

    projection_indices
        Path components used by the projection (8a) and the path error (default: all);
        the robot uses (0, 1), its position.
    error_model
        ``"projection"`` (the paper, default) or ``"contouring"``: the position error as
        (lateral, lag) at a free theta carried from the previous prediction (no projection).
    lag_weight
        Contouring only: the weight of the lag error (default: Q's entry of the second
        planar component).
    """

    model: Model
    path: Path
    timing: TimingLaw
    _: KW_ONLY
    validate: bool = True
    # discretization
    horizon: int
    dt: float
    substeps: int = 2
    # stage cost
    Q: Any
    R: Any
    u_ref: Any = None
    v_ref: float = 0.0
    stage_cost: Callable[[Any, Any, Any, Any], Any] | None = None
    speed_reference: Any = None
    speed_weight: float = 0.0
    progress_weight: float = 0.0
    # terminal ingredients
    terminal_weight: Any = None
    terminal_cost: Callable[[Any, Any], Any] | None = None
    terminal_level: float | None = None
    terminal_constraint: Callable[[Any, Any], Any] | None = None
    terminal_on_path: bool = False
    terminal_braking: float | None = None
    # constraints
    soft: SoftConstraints | None = None
    constraint_limits: Any = None
    corridor: Any = None
    speed_limit: Any = None
    # error measure
    projection_indices: Sequence[int] | None = None
    error_model: str = "projection"
    lag_weight: float | None = None
    # the checked arrays of Q, R, terminal_weight, u_ref, constraint_limits, and the corridor's checked terms
    Qm: np.ndarray = field(init=False, repr=False)
    Rm: np.ndarray = field(init=False, repr=False)
    Pm: np.ndarray = field(init=False, repr=False)
    u_refv: np.ndarray = field(init=False, repr=False)
    _extras: dict[str, Any] = field(init=False, repr=False)
    constraint_limitsv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.validate, bool):
            raise ConfigurationError(f"validate: expected True or False, got {self.validate!r}")
        idx = _common_checks(self.model, self.path, self.projection_indices, assumptions=self.validate)
        set_(self, "projection_indices", idx)
        if not isinstance(self.timing, TimingLaw):
            raise ConfigurationError(f"timing: expected an mpfc.TimingLaw, got {type(self.timing).__name__}")
        if self.validate:
            self.timing.check_forward(self.path.theta_start, self.path.theta_end)
            self.timing.check_stop(self.path.theta_end)
        if self.terminal_level is not None:
            set_(self, "terminal_level", val.scalar("terminal_level", self.terminal_level, positive=True))
        if not isinstance(self.terminal_on_path, bool):
            raise ConfigurationError(f"terminal_on_path: expected True or False, got {self.terminal_on_path!r}")
        _check_soft(self.soft)
        set_(self, "horizon", val.integer("horizon", self.horizon))
        set_(self, "dt", val.scalar("dt", self.dt, positive=True))
        set_(self, "substeps", val.integer("substeps", self.substeps))
        self._derive_values()
        self.ocp(parametric=True)  # build once so that user callables fail here, at construction

    def _derive_values(self) -> None:
        """Check the weights, references and limits and store their arrays."""
        set_ = object.__setattr__
        ny, nu = self.model.ny, self.model.nu
        set_(self, "Qm", val.matrix("Q", self.Q, ny + 1))
        set_(self, "Rm", val.matrix("R", self.R, nu + 1))
        P = self.Qm if self.terminal_weight is None else val.matrix("terminal_weight", self.terminal_weight, ny + 1)
        set_(self, "Pm", P)
        uref = np.zeros(nu) if self.u_ref is None else val.vector("u_ref", self.u_ref, nu)
        set_(self, "u_refv", uref)
        set_(self, "v_ref", val.scalar("v_ref", self.v_ref))
        if self.terminal_level is not None:
            set_(self, "terminal_level", val.scalar("terminal_level", self.terminal_level, positive=True))
        set_(self, "constraint_limitsv", _limits(self.model, self.constraint_limits))
        set_(self, "_extras", _corridor.check_problem(self))

    @property
    def discretization(self) -> Discretization:
        """Horizon, sampling time and RK4 steps as one record."""
        return Discretization.of(self)

    @property
    def cost(self) -> StageCost:
        """The stage cost's weights, references, user function and speed terms as one record."""
        return StageCost.of(self)

    @property
    def terminal(self) -> TerminalIngredients:
        """The terminal penalty, region and end constraints as one record."""
        return TerminalIngredients.of(self)

    @property
    def constraints(self) -> Constraints:
        """Soft constraints, constraint limits, corridor and speed limit as one record."""
        return Constraints.of(self)

    @property
    def error_measure(self) -> ErrorMeasure:
        """The compared path components and the error model as one record."""
        return ErrorMeasure.of(self)

    def replace(self, **changes: Any) -> PathFollowingProblem:
        """A copy with the given fields changed, checked like a new problem.

        Changes of weights, references and limits only (``Q``, ``R``, ``terminal_weight``,
        ``u_ref``, ``v_ref``, ``terminal_level``, ``constraint_limits``) skip the rest of the
        construction: this is what ``Controller.update`` calls between steps.
        """
        return _replace(self, changes, _FAST_FIELDS)

    def design_values(self) -> dict[str, np.ndarray]:
        """The values of the design parameters d by slice name (see :mod:`mpfc.problem.parameters`)."""
        m = self.model
        vals: dict[str, np.ndarray] = {}
        if self.stage_cost is None or self.lag_weight is not None:  # (the contouring lag row's scale uses Q)
            vals.update(_weight_values("Q", self.Qm, True))
        if self.stage_cost is None:  # weights are positive semidefinite (checked): least squares
            vals.update(_weight_values("R", self.Rm, True))
            vals["u_ref"] = self.u_refv
            vals["v_ref"] = np.array([self.v_ref])
        if self.terminal_cost is None:
            vals.update(_weight_values("P", self.Pm, True))
        cat = np.concatenate
        vals.update(_bound_values(cat([m.x_lb, [self.theta_start]]), cat([m.x_ub, [self.theta_bound]]),
                                  cat([m.u_lb, [self.timing.v_min]]), cat([m.u_ub, [self.timing.v_max]])))
        if m.c is not None:
            vals["c_ub"] = self.constraint_limitsv
        if self.terminal_level is not None:
            vals["terminal_level"] = np.array([self.terminal_level])
        vals.update({f"timing.{k}": np.array([v]) for k, v in self.timing.constants.items()})
        vals.update(_model_values(m))
        vals.update(_soft_values(self.soft))
        vals.update(_corridor.design_values(self))
        vals.update(_path_values(self.path))
        return vals

    def ocp(self, *, parametric: bool = False) -> OCP:
        """The augmented OCP on z = (x, theta), w = (u, v).

        ``parametric``: the weights, references, bounds, limits and constants as the design
        parameters d (the last input of every function); otherwise their values are substituted.
        """
        o = self._parametric_ocp()
        return o if parametric else o.bound()

    @property
    def theta_bound(self) -> float:
        """The OCP's upper bound on theta: ``theta_end``, or for a timing law that never stops
        (:class:`~mpfc.LapTiming`) ``theta_end`` plus one horizon at its largest rate, so that
        the horizon reaching the end does not make the OCP infeasible (the theta row of y then
        measures theta against this bound: give it a small weight)."""
        if self.timing.stops:
            return self.theta_end
        return self.theta_end + self.horizon * self.dt * self.timing.max_rate(self.theta_start, self.theta_end)

    def _parametric_ocp(self) -> OCP:
        m = self.model
        n, nu = m.nx, m.nu
        values = self.design_values()
        layout = ParameterLayout.of(values)
        sy = _symbols(self, layout)
        mp = _model_symbols(m, sy.sym)
        timing = {k: sy.sym[f"timing.{k}"] for k in self.timing.constants}
        zdot = ca.vertcat(m.fp(sy.x, sy.u, mp), ca.SX(self.timing.expression(sy.th, sy.v, timing)))

        def rates(xx: ca.SX, uu: ca.SX, tt: ca.SX, vv: ca.SX) -> tuple[ca.SX, ca.SX]:
            return m.fp(xx, uu, mp), ca.SX(self.timing.expression(tt, vv, timing))

        # corridor, speed and progress terms
        extra = _corridor.stage_terms(self, sy.x, sy.u, sy.th, sy.v, rates=rates, sym=sy.sym)
        L, Ls = self._stage_cost(sy, extra)
        if self.terminal_cost is None:
            E, rp = _weighted("P", sy.y, sy.sym)
        else:
            E, rp = val.symbolic("terminal_cost", self.terminal_cost, sy.x, sy.th, scalar=True), None
        c = None
        c_ub = np.zeros(0)
        if m.cp is not None or extra.n_rows:
            c_rows = ca.vertcat(self._model_rows(sy, mp, rates) - sy.sym["c_ub"] if m.cp is not None else ca.SX(0, 1),
                                extra.rows)
            c = ca.Function("c", [sy.z, sy.w, sy.d], [c_rows])
            c_ub = np.zeros(c_rows.numel())
        ce, ce_lb, brake = self._terminal_rows(sy, E)
        kw: dict[str, Any] = {"z_lb": np.r_[m.x_lb, self.theta_start], "z_ub": np.r_[m.x_ub, self.theta_bound],
                              "c": c, "c_ub": c_ub}
        _soften(kw, self.soft, m, sy.z, sy.w, sy.d, sy.sym)
        kw["soft"] = (*kw.get("soft", ()), *self._own_soft_groups(sy, brake, extra.soft_rows))
        z, w, q, d = sy.z, sy.w, sy.q, sy.d
        return OCP(
            nz=n + 1,
            nw=nu + 1,
            nq=0,
            fz=ca.Function("fz", [z, w, q, d], [zdot]),
            L=ca.Function("L", [z, w, q, d], [L]),
            E=ca.Function("E", [z, d], [E]),
            w_lb=np.r_[m.u_lb, self.timing.v_min],
            w_ub=np.r_[m.u_ub, self.timing.v_max],
            ce=ce,
            Ls=Ls,
            Es=None if rp is None else ca.Function("Es", [z, d], [rp]),
            ce_lb=ce_lb,
            params=layout,
            d0=layout.pack(values),
            not_least_squares=_why_not_least_squares(self),
            linear_terms=Ls is not None and not extra.least_squares,
            **kw,
        )

    def _model_rows(self, sy: _Symbols, mp: Any, rates: Any) -> ca.SX:
        """The model's c(x, u) at a stage: a row that depends on the input at the interval's start
        (x_k, u_k), a row of the state alone at the interval's end (the RK4 step from x_k), so that
        it holds at t_1..t_N and never at the measured t_0, which the controller cannot change
        (a plant a little past a state-only limit, an acceleration it reached, would make the
        OCP infeasible there; the corridor's rows hold the same way)."""
        m = self.model
        assert m.cp is not None  # called only for a model with constraints
        start = m.cp(sy.x, sy.u, mp)
        if all(ca.depends_on(start[i], sy.u) for i in range(start.numel())):
            return start
        end = m.cp(_corridor.interval_end(self, sy.x, sy.th, sy.u, sy.v, rates), sy.u, mp)
        return ca.vertcat(*[start[i] if ca.depends_on(start[i], sy.u) else end[i] for i in range(start.numel())])

    def _stage_cost(self, sy: _Symbols, extra: Any) -> tuple[ca.SX, ca.Function | None]:
        """F: the quadratic default (with its least-squares residual Ls when it is one) or the user's, plus the corridor's terms."""
        Ls = None
        if self.stage_cost is None:
            wr = ca.vertcat(sy.u - sy.sym["u_ref"], sy.v - sy.sym["v_ref"])
            L, rq = _weighted("Q", sy.y, sy.sym)
            Lr, rr = _weighted("R", wr, sy.sym)
            L = L + Lr + ca.sumsqr(extra.residual) + extra.cost
            if rq is not None and rr is not None:  # the progress reward: OCP.linear_terms
                Ls = ca.Function("Ls", [sy.z, sy.w, sy.q, sy.d], [ca.vertcat(rq, rr, extra.residual)])
        else:
            L = val.symbolic("stage_cost", self.stage_cost, sy.x, sy.u, sy.th, sy.v, scalar=True) + ca.sumsqr(extra.residual) + extra.cost
        return L, Ls

    def _terminal_rows(self, sy: _Symbols, E: ca.SX) -> tuple[ca.Function | None, np.ndarray | None, ca.SX | None]:
        """ce(z_N) and its lower bounds (None: no rows), and the braking rows (soft with soft state bounds, so not in ce)."""
        m, t = self.model, self.terminal
        rows: list[ca.SX] = []
        lbs: list[np.ndarray] = []
        if t.level is not None:  # sublevel set E(x_N, theta_N) <= alpha
            rows.append(E - sy.sym["terminal_level"])
            lbs.append(np.full(1, -np.inf))
        if t.constraint is not None:
            ce_expr = ca.vec(val.symbolic("terminal_constraint", t.constraint, sy.x, sy.th))
            rows.append(ce_expr)
            lbs.append(np.full(ce_expr.numel(), -np.inf))
        if t.on_path:  # h(x_N) = r(theta_N): equality rows
            rows.append(m.h(sy.x) - sy.r)
            lbs.append(np.zeros(m.ny))
        brake = None
        if t.braking is not None:  # x_N in the braking set of the integrator chains
            n, nu = m.nx, m.nu
            brake = braking_rows(m, sy.x, ratio=t.braking, x_lb=sy.sym["z_lb"][:n], x_ub=sy.sym["z_ub"][:n],
                                 u_lb=sy.sym["w_lb"][:nu], u_ub=sy.sym["w_ub"][:nu])
            if self.soft is None or self.soft.state_bounds is None:
                rows.append(brake)
                lbs.append(np.full(brake.numel(), -np.inf))
        if not rows:
            return None, None, brake
        return ca.Function("ce", [sy.z, sy.d], [ca.vertcat(*rows)]), np.concatenate(lbs), brake

    def _own_soft_groups(self, sy: _Symbols, brake: ca.SX | None, corridor_rows: ca.SX | None) -> list[SoftGroup]:
        """The soft groups besides the model's (mpfc.problem.soft): the braking rows and a soft corridor."""
        groups = []
        if brake is not None and self.soft is not None and self.soft.state_bounds is not None:
            # soft state bounds: the braking rows derived from them are soft too, with their weight
            groups.append(SoftGroup("terminal_braking", ca.Function("h_terminal_braking", [sy.z, sy.d], [brake]),
                                    self.soft.state_bounds, state_only=True, parametric=True))
        if corridor_rows is not None:  # a soft corridor: its own group, weight slice soft.corridor
            groups.append(SoftGroup("corridor", ca.Function("h_corridor", [sy.z, sy.w, sy.d], [corridor_rows]),
                                    self.corridor.soft, state_only=False, parametric=True))
        return groups


@dataclass(frozen=True)
class _Symbols:
    """The symbols of a path-following OCP: z = (x, theta), w = (u, v), q (empty), d and its slices, r(theta), y."""

    x: ca.SX
    th: ca.SX
    u: ca.SX
    v: ca.SX
    q: ca.SX
    z: ca.SX
    w: ca.SX
    d: ca.SX
    sym: dict[str, ca.SX]
    r: ca.SX
    y: ca.SX


def _symbols(p: PathFollowingProblem, layout: ParameterLayout) -> _Symbols:
    """The symbols of ``p``'s OCP; y is the contouring error where ``p`` asks for it."""
    m = p.model
    d = ca.SX.sym("d", layout.size)
    sym = layout.symbols(d)
    x, th, u, v = ca.SX.sym("x", m.nx), ca.SX.sym("theta"), ca.SX.sym("u", m.nu), ca.SX.sym("v")
    r = p.path.expression(th, _path_symbols(p.path, sym))
    y = ca.vertcat(m.h(x) - r, th - sym["z_ub"][m.nx])  # z_ub's theta entry is theta_bound (theta_end)
    if p.error_model == "contouring":
        y = _corridor.contouring_error(p, x, th, y, sym)
    return _Symbols(x=x, th=th, u=u, v=v, q=ca.SX.sym("q", 0), z=ca.vertcat(x, th), w=ca.vertcat(u, v), d=d, sym=sym,
                    r=r, y=y)


def _limits(model: Model, limits: Any) -> np.ndarray:
    nc = 0 if model.c is None else int(model.c.size1_out(0))
    if limits is None:
        return np.zeros(nc)
    if nc == 0:
        raise ConfigurationError("constraint_limits: the model has no constraints c(x, u) to limit")
    return val.vector("constraint_limits", limits, nc)



def _why_not_least_squares(p: PathFollowingProblem) -> str:
    """The keys of ``p`` that make its cost not a sum of squares plus linear terms ("" if it is one)."""
    why = []
    if p.stage_cost is not None:
        why.append("a user stage_cost")
    if p.terminal_cost is not None:
        why.append("a user terminal_cost")
    return "; ".join(why)
