"""Problem descriptions: path following (paper eqs. 5-8) and the time-parametrized tracking baseline.

A problem is a frozen, validated description. :class:`~mpfc.Controller` compiles it.
Both kinds reduce to one internal optimal control problem (:class:`OCP`) on an augmented
state z = (x, theta) and input w, which :mod:`mpfc.ocp.transcription` discretizes.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import KW_ONLY, dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths import corridor as _corridor
from mpfc.paths.path import Path
from mpfc.problem.concerns import Constraints, Discretization, ErrorMeasure, StageCost, TerminalIngredients
from mpfc.problem.model import Model
from mpfc.problem.parameters import ParameterLayout
from mpfc.problem.soft import SoftConstraints, SoftGroup
from mpfc.problem.timing import TimingLaw
from mpfc.problem.viability import braking_rows

__all__ = ["PathFollowingProblem", "TrackingProblem", "LinearSchedule", "OCP"]


@dataclass(frozen=True, eq=False)
class OCP:
    """The continuous-time OCP both problem kinds reduce to (internal, but documented).

    ``z' = fz(z, w, q)`` with stage cost ``L(z, w, q)`` and terminal cost ``E(z)``;
    ``q`` is a per-interval parameter (empty for path following); a parametric OCP's
    functions also take the design parameters ``d`` as their last input (see
    :mod:`mpfc.problem.parameters`; :meth:`bound` substitutes their values). Path constraints
    ``lbc <= c(z, w) <= ubc`` hold at every stage, ``ce_lb <= ce(z) <= 0`` at the end
    (``ce_lb`` None: all rows one-sided, ``-inf``; rows with ``ce_lb = 0`` are equalities).
    """

    nz: int
    nw: int
    nq: int
    fz: ca.Function
    L: ca.Function
    E: ca.Function
    z_lb: np.ndarray
    z_ub: np.ndarray
    w_lb: np.ndarray
    w_ub: np.ndarray
    c: ca.Function | None
    c_ub: np.ndarray
    ce: ca.Function | None
    # least-squares structure: L = |Ls (z, w, q)|^2, E = |Es(z)|^2 (None if not least squares)
    Ls: ca.Function | None
    Es: ca.Function | None
    # lower bounds of the terminal rows ce(zN) (None: -inf for every row)
    ce_lb: np.ndarray | None = None
    # soft rows with an L1 penalty on their slacks (see mpfc.problem.soft)
    soft: tuple[SoftGroup, ...] = ()
    # why the cost is not least squares (Ls or Es None), naming the problem's keys, for the
    # Gauss-Newton back-ends' refusal ("" when it is, or not known)
    not_least_squares: str = ""
    # the design parameters d: every function above (and every soft group's) takes d as its
    # last input when ``params`` is set (a parametric OCP); None for a bound OCP (values substituted)
    params: ParameterLayout | None = None
    d0: np.ndarray | None = None

    @property
    def nd(self) -> int:
        """Number of design parameters (0 for a bound OCP)."""
        return 0 if self.params is None else self.params.size

    def bound(self, d: np.ndarray | None = None) -> OCP:
        """The OCP with the design parameters replaced by the values ``d`` (default ``d0``)."""
        if self.params is None:
            return self
        dv = ca.DM(np.asarray(self.d0 if d is None else d, dtype=float))
        values = self.params.unpack(np.asarray(dv).ravel())

        def bind(f: ca.Function) -> ca.Function:
            ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
            return ca.Function(f.name(), ins, f.call([*ins, dv]), f.name_in()[:-1], f.name_out())

        def opt(f: ca.Function | None) -> ca.Function | None:
            return None if f is None else bind(f)

        soft = tuple(
            SoftGroup(g.name, bind(g.fn), float(values[f"soft.{g.name}"][0]) if f"soft.{g.name}" in values else g.weight,
                      g.state_only)
            for g in self.soft
        )
        return dataclasses.replace(
            self, fz=bind(self.fz), L=bind(self.L), E=bind(self.E), c=opt(self.c), ce=opt(self.ce),
            Ls=opt(self.Ls), Es=opt(self.Es), soft=soft, params=None, d0=None,
        )


def _soften(ocp_kwargs: dict[str, Any], soft: SoftConstraints | None, model: Model, z: ca.SX, w: ca.SX,
            d: ca.SX, sym: dict[str, ca.SX]) -> None:
    """Move the model's state bounds and/or c(x, u) from hard to soft groups (in place).

    The groups' functions take the design parameters ``d`` last: the state bounds in them are
    the slices ``z_lb``/``z_ub`` (which entries are finite is structure), the weights are the
    slices ``soft.NAME``.
    """
    if soft is None:
        return
    groups: list[SoftGroup] = []
    n = model.nx
    if soft.state_bounds is not None:
        lo, hi = ocp_kwargs["z_lb"].copy(), ocp_kwargs["z_ub"].copy()
        rows = [z[i] - sym["z_ub"][i] for i in range(n) if np.isfinite(hi[i])]
        rows += [sym["z_lb"][i] - z[i] for i in range(n) if np.isfinite(lo[i])]
        if rows:
            groups.append(SoftGroup("state_bounds", ca.Function("h_state_bounds", [z, d], [ca.vertcat(*rows)]),
                                    soft.state_bounds, state_only=True, parametric=True))
            lo[:n], hi[:n] = -np.inf, np.inf  # theta's bounds stay hard
            ocp_kwargs["z_lb"], ocp_kwargs["z_ub"] = lo, hi
    if soft.constraints is not None and ocp_kwargs["c"] is not None:
        c = ocp_kwargs["c"]
        groups.append(SoftGroup("constraints", ca.Function("h_constraints", [z, w, d], [c(z, w, d)]),
                                soft.constraints, state_only=False, parametric=True))
        ocp_kwargs["c"], ocp_kwargs["c_ub"] = None, np.zeros(0)
    ocp_kwargs["soft"] = tuple(groups)


def _soft_values(soft: SoftConstraints | None) -> dict[str, np.ndarray]:
    """The soft groups' L1 weights as design parameters (``soft.NAME``)."""
    if soft is None:
        return {}
    return {f"soft.{k}": np.array([w]) for k in ("state_bounds", "constraints") if (w := getattr(soft, k)) is not None}


def _check_soft(soft: Any) -> None:
    if soft is not None and not isinstance(soft, SoftConstraints):
        raise ConfigurationError(f"soft: expected None or an mpfc.SoftConstraints, got {type(soft).__name__}")


def _user_scalar(name: str, fn: Callable[..., Any], *args: ca.SX) -> ca.SX:
    try:
        out = ca.SX(fn(*args))
    except ConfigurationError:
        raise
    except Exception as exc:
        raise ConfigurationError(
            f"{name}: calling it on CasADi symbols failed ({type(exc).__name__}: {exc})"
        ) from exc
    if out.shape != (1, 1):
        raise ConfigurationError(f"{name}: expected a scalar expression, got shape {out.shape}")
    return out


def _common_checks(
    model: Model, path: Path, indices: Sequence[int] | None, *, assumptions: bool = True
) -> tuple[int, ...]:
    if not isinstance(model, Model):
        raise ConfigurationError(f"model: expected an mpfc.Model, got {type(model).__name__}")
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")
    if path.dim != model.ny:
        what = "states" if model.output is None else "outputs h(x)"
        raise ConfigurationError(
            f"path: expected a path of dimension {model.ny} (the model's {what} it is compared "
            f"with), got dimension {path.dim}"
        )
    if assumptions:  # A6: regular path inside the state bounds
        path.check_regular()
        if model.output is None:
            path.check_inside(model.x_lb, model.x_ub, names=model.state_names)
    if indices is None:
        return tuple(range(path.dim))
    idx = tuple(int(i) for i in indices)
    if not idx or any(i < 0 or i >= path.dim for i in idx) or len(set(idx)) != len(idx):
        raise ConfigurationError(
            f"projection_indices: expected distinct path components in 0..{path.dim - 1}, got {list(indices)}"
        )
    return idx




class _OnPath:
    """The path parameter interval of a problem with a ``path`` field."""

    path: Path

    @property
    def theta_start(self) -> float:
        """Start of the path parameter interval."""
        return self.path.theta_start

    @property
    def theta_end(self) -> float:
        """End of the path parameter interval."""
        return self.path.theta_end


@dataclass(frozen=True, eq=False)
class PathFollowingProblem(_OnPath):
    """The MPFC optimal control problem (paper eqs. 5-8).

    ``model``, ``path`` and ``timing`` may be given by position, every other field by keyword.
    The fields are listed by concern; each concern can be read back as one record
    (:attr:`discretization`, :attr:`cost`, :attr:`terminal`, :attr:`constraints`,
    :attr:`error_measure`; see :mod:`mpfc.problem.concerns`).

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

    **Discretization**

    horizon
        Number of sampling intervals N of the prediction (T_P = N * dt).
    dt
        Sampling time delta (s).
    substeps
        RK4 steps per interval of the prediction model.

    **Stage cost**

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

    **Terminal ingredients**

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

    **Constraints**

    soft
        Which constraints are soft (an exact L1 penalty on slacks, see :mod:`mpfc.problem.soft`);
        ``None``: all hard.
    constraint_limits
        Upper limits ``l`` of the model's constraints ``c(x, u) <= l`` (default 0), one per row.
    corridor
        Optional :class:`~mpfc.Corridor`: bounds on the signed lateral error at t_1..t_N
        of every prediction (see :mod:`mpfc.paths.corridor`), hard, or soft (``Corridor(soft=weight)``:
        the soft group ``"corridor"``, IPOPT only).
    speed_limit
        Optional :class:`~mpfc.SpeedLimit`: s <= s_max(theta) for the path speed and the
        output's speed.

    **Error measure**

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
        vals.update(_bound_values(cat([m.x_lb, [self.theta_start]]), cat([m.x_ub, [self.theta_end]]),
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
            E, rp = _user_scalar("terminal_cost", self.terminal_cost, sy.x, sy.th), None
        c = None
        c_ub = np.zeros(0)
        if m.cp is not None or extra.n_rows:
            c_rows = ca.vertcat(m.cp(sy.x, sy.u, mp) - sy.sym["c_ub"] if m.cp is not None else ca.SX(0, 1), extra.rows)
            c = ca.Function("c", [sy.z, sy.w, sy.d], [c_rows])
            c_ub = np.zeros(c_rows.numel())
        ce, ce_lb, brake = self._terminal_rows(sy, E)
        kw: dict[str, Any] = {"z_lb": np.r_[m.x_lb, self.theta_start], "z_ub": np.r_[m.x_ub, self.theta_end],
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
            not_least_squares=_why_not_least_squares(self, extra.least_squares),
            **kw,
        )

    def _stage_cost(self, sy: _Symbols, extra: Any) -> tuple[ca.SX, ca.Function | None]:
        """F: the quadratic default (with its least-squares residual Ls when it is one) or the user's, plus the corridor's terms."""
        Ls = None
        if self.stage_cost is None:
            wr = ca.vertcat(sy.u - sy.sym["u_ref"], sy.v - sy.sym["v_ref"])
            L, rq = _weighted("Q", sy.y, sy.sym)
            Lr, rr = _weighted("R", wr, sy.sym)
            L = L + Lr + ca.sumsqr(extra.residual) + extra.cost
            if rq is not None and rr is not None and extra.least_squares:
                Ls = ca.Function("Ls", [sy.z, sy.w, sy.q, sy.d], [ca.vertcat(rq, rr, extra.residual)])
        else:
            L = _user_scalar("stage_cost", self.stage_cost, sy.x, sy.u, sy.th, sy.v) + ca.sumsqr(extra.residual) + extra.cost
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
            try:
                ce_expr = ca.vec(ca.SX(t.constraint(sy.x, sy.th)))
            except Exception as exc:
                raise ConfigurationError(
                    f"terminal_constraint: calling it on CasADi symbols failed ({type(exc).__name__}: {exc})"
                ) from exc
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
    y = ca.vertcat(m.h(x) - r, th - sym["z_ub"][m.nx])  # z_ub's theta entry is theta_end
    if p.error_model == "contouring":
        y = _corridor.contouring_error(p, x, th, y, sym)
    return _Symbols(x=x, th=th, u=u, v=v, q=ca.SX.sym("q", 0), z=ca.vertcat(x, th), w=ca.vertcat(u, v), d=d, sym=sym,
                    r=r, y=y)


_FAST_FIELDS = frozenset({"Q", "R", "terminal_weight", "u_ref", "v_ref", "terminal_level", "constraint_limits"})


def _replace(problem: Any, changes: dict[str, Any], fast: frozenset[str]) -> Any:
    names = [f.name for f in dataclasses.fields(problem) if f.init]
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise ConfigurationError(f"{unknown[0]}: not a field of {type(problem).__name__} (fields: {', '.join(names)})")
    if not set(changes) <= fast:
        return dataclasses.replace(problem, **changes)
    new = copy.copy(problem)
    for k, v in changes.items():
        object.__setattr__(new, k, v)
    new._derive_values()
    return new


def _weight_values(name: str, M: np.ndarray, least_squares: bool) -> dict[str, np.ndarray]:
    """``NAME_sqrt`` (the diagonal's square roots, or F with F'F = M) or ``NAME`` (M itself)."""
    if not least_squares:
        return {name: M}
    if np.count_nonzero(M - np.diag(np.diag(M))) == 0:
        return {f"{name}_sqrt": np.sqrt(np.maximum(np.diag(M), 0.0))}
    lam, V = np.linalg.eigh((M + M.T) / 2)
    return {f"{name}_sqrt": np.sqrt(np.maximum(lam, 0.0))[:, None] * V.T}


def _weighted(name: str, y: ca.SX, sym: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX | None]:
    """(y' M y, the residual F y with |F y|^2 = y' M y, or None) from the slice of the weight."""
    n = y.numel()
    if f"{name}_sqrt" in sym:
        s = sym[f"{name}_sqrt"]
        r = s * y if s.numel() == n else ca.mtimes(ca.reshape(s, n, n), y)
        return ca.sumsqr(r), r
    return ca.bilin(ca.reshape(sym[name], n, n), y, y), None


def _bound_values(z_lb: np.ndarray, z_ub: np.ndarray, w_lb: np.ndarray, w_ub: np.ndarray) -> dict[str, np.ndarray]:
    """The bounds with their infinite entries stored as 0 (which are finite is structure)."""
    return {k: np.where(np.isfinite(b), b, 0.0) for k, b in (("z_lb", z_lb), ("z_ub", z_ub), ("w_lb", w_lb), ("w_ub", w_ub))}


def _model_values(m: Model) -> dict[str, np.ndarray]:
    return {f"model.{k}": np.array([v]) for k, v in zip(m.parameter_names, m.parameter_values, strict=True)}


def _path_values(path: Path) -> dict[str, np.ndarray]:
    return {} if path.data is None else {f"path.{k}": np.asarray(v, dtype=float) for k, v in path.data.values.items()}


def _path_symbols(path: Path, sym: dict[str, ca.SX]) -> dict[str, ca.SX] | None:
    return None if path.data is None else {k: sym[f"path.{k}"] for k in path.data.values}


def _model_symbols(m: Model, sym: dict[str, ca.SX]) -> ca.SX:
    return ca.vertcat(*[sym[f"model.{k}"] for k in m.parameter_names]) if m.parameter_names else ca.SX(0, 1)


def _limits(model: Model, limits: Any) -> np.ndarray:
    nc = 0 if model.c is None else int(model.c.size1_out(0))
    if limits is None:
        return np.zeros(nc)
    if nc == 0:
        raise ConfigurationError("constraint_limits: the model has no constraints c(x, u) to limit")
    return val.vector("constraint_limits", limits, nc)



def _why_not_least_squares(p: PathFollowingProblem, extra_ls: bool) -> str:
    """The keys of ``p`` that make its cost not a sum of squares ("" if it is one)."""
    why = []
    if p.stage_cost is not None:
        why.append("a user stage_cost")
    if not extra_ls:
        why.append("progress_weight > 0 (the progress reward is linear in theta', not a sum of squares)")
    if p.terminal_cost is not None:
        why.append("a user terminal_cost")
    return "; ".join(why)



@dataclass(frozen=True, eq=False)
class LinearSchedule:
    """theta_ref(t) = min(theta_start + speed * (t - t0), theta_end): a reference timing.

    Parameters
    ----------
    speed
        Path-parameter speed (1/s), positive.
    t0
        Start time (s).
    """

    speed: float
    t0: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", val.scalar("speed", self.speed, positive=True))
        object.__setattr__(self, "t0", val.scalar("t0", self.t0))

    def __call__(self, t: np.ndarray | float, theta_start: float, theta_end: float) -> np.ndarray:
        """theta_ref at time(s) ``t``."""
        tt = np.asarray(t, dtype=float)
        return np.clip(theta_start + self.speed * (tt - self.t0), theta_start, theta_end)


@dataclass(frozen=True, eq=False)
class TrackingProblem(_OnPath):
    """Trajectory-tracking NMPC of the time-parametrized reference r(theta_ref(t)).

    The baseline of the paper's comparison: same machinery, but theta follows a fixed
    schedule instead of being a virtual state chosen by the controller.

    Parameters
    ----------
    model, path
        As in :class:`PathFollowingProblem`.
    schedule
        theta_ref(t); a :class:`LinearSchedule`.
    Q
        Weight of h(x) - r(theta_ref(t)): ny-vector or matrix.
    R
        Weight of u - u_ref: nu-vector or matrix.
    horizon, dt, substeps, terminal_weight, u_ref, projection_indices, soft
        As in :class:`PathFollowingProblem` (terminal weight defaults to Q).
    """

    model: Model
    path: Path
    schedule: LinearSchedule
    Q: Any
    R: Any
    horizon: int
    dt: float
    substeps: int = 2
    terminal_weight: Any = None
    u_ref: Any = None
    projection_indices: Sequence[int] | None = None
    soft: SoftConstraints | None = None
    Qm: np.ndarray = field(init=False, repr=False)
    Rm: np.ndarray = field(init=False, repr=False)
    Pm: np.ndarray = field(init=False, repr=False)
    u_refv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        _check_soft(self.soft)
        idx = _common_checks(self.model, self.path, self.projection_indices)
        set_(self, "projection_indices", idx)
        if not isinstance(self.schedule, LinearSchedule):
            raise ConfigurationError(
                f"schedule: expected an mpfc.LinearSchedule, got {type(self.schedule).__name__}"
            )
        set_(self, "horizon", val.integer("horizon", self.horizon))
        set_(self, "dt", val.scalar("dt", self.dt, positive=True))
        set_(self, "substeps", val.integer("substeps", self.substeps))
        self._derive_values()

    def _derive_values(self) -> None:
        set_ = object.__setattr__
        ny, nu = self.model.ny, self.model.nu
        set_(self, "Qm", val.matrix("Q", self.Q, ny))
        set_(self, "Rm", val.matrix("R", self.R, nu))
        P = self.Qm if self.terminal_weight is None else val.matrix("terminal_weight", self.terminal_weight, ny)
        set_(self, "Pm", P)
        set_(self, "u_refv", np.zeros(nu) if self.u_ref is None else val.vector("u_ref", self.u_ref, nu))

    def replace(self, **changes: Any) -> TrackingProblem:
        """A copy with the given fields changed (see :meth:`PathFollowingProblem.replace`)."""
        return _replace(self, changes, _FAST_FIELDS)

    def theta_ref(self, t: np.ndarray | float) -> np.ndarray:
        """The reference parameter theta_ref(t)."""
        return self.schedule(t, self.theta_start, self.theta_end)

    def design_values(self) -> dict[str, np.ndarray]:
        """The values of the design parameters d by slice name (see :mod:`mpfc.problem.parameters`)."""
        m = self.model
        vals = {**_weight_values("Q", self.Qm, True), **_weight_values("R", self.Rm, True), "u_ref": self.u_refv,
                **_weight_values("P", self.Pm, True)}
        vals.update(_bound_values(np.r_[m.x_lb, -np.inf], np.r_[m.x_ub, np.inf], m.u_lb, m.u_ub))
        if m.c is not None:
            vals["c_ub"] = np.zeros(int(m.c.size1_out(0)))
        vals.update(_model_values(m))
        vals.update(_soft_values(self.soft))
        vals.update(_path_values(self.path))
        return vals

    def ocp(self, *, parametric: bool = False) -> OCP:
        """The OCP on z = (x, theta_ref), w = u; q = the reference speed on each interval.

        ``parametric``: as in :meth:`PathFollowingProblem.ocp`.
        """
        m = self.model
        n, nu = m.nx, m.nu
        values = self.design_values()
        layout = ParameterLayout.of(values)
        d = ca.SX.sym("d", layout.size)
        sym = layout.symbols(d)
        x = ca.SX.sym("x", n)
        th = ca.SX.sym("theta")
        u = ca.SX.sym("u", nu)
        q = ca.SX.sym("q", 1)
        z = ca.vertcat(x, th)
        mp = _model_symbols(m, sym)
        e = m.h(x) - self.path.expression(th, _path_symbols(self.path, sym))
        ur = u - sym["u_ref"]
        Lq, rq = _weighted("Q", e, sym)
        Lr, rr = _weighted("R", ur, sym)
        E, rp = _weighted("P", e, sym)
        Ls = Es = None
        if rq is not None and rr is not None:
            Ls = ca.Function("Ls", [z, u, q, d], [ca.vertcat(rq, rr)])
        if rp is not None:
            Es = ca.Function("Es", [z, d], [rp])
        c = None
        c_ub = np.zeros(0)
        if m.cp is not None:
            c = ca.Function("c", [z, u, d], [m.cp(x, u, mp) - sym["c_ub"]])
            c_ub = np.zeros(m.cp.size1_out(0))
        kw: dict[str, Any] = {"z_lb": np.r_[m.x_lb, -np.inf], "z_ub": np.r_[m.x_ub, np.inf], "c": c, "c_ub": c_ub}
        _soften(kw, self.soft, m, z, u, d, sym)
        o = OCP(
            nz=n + 1,
            nw=nu,
            nq=1,
            fz=ca.Function("fz", [z, u, q, d], [ca.vertcat(m.fp(x, u, mp), q)]),
            L=ca.Function("L", [z, u, q, d], [Lq + Lr]),
            E=ca.Function("E", [z, d], [E]),
            w_lb=m.u_lb.copy(),
            w_ub=m.u_ub.copy(),
            ce=None,
            Ls=Ls,
            Es=Es,
            params=layout,
            d0=layout.pack(values),
            **kw,
        )
        return o if parametric else o.bound()
