"""Direct multiple shooting with RK4, laid out stage by stage.

Decision variables ``[z0, w0, z1, w1, ..., z_{N-1}, w_{N-1}, zN]`` and constraints
``[z0 - z_init, z1 - F(z0, w0), c(z0, w0), z2 - F(z1, w1), c(z1, w1), ..., ce(zN)]`` (the
``"constraint"`` layout; ``"bounds"`` fixes z0 by its bounds and writes F - z_{k+1}) so that
structure-exploiting solvers (FATROP, HPIPM) see the stage-wise layout they expect.
Parameters ``[z_init, q_0, ..., q_{N-1}, d]`` with ``d`` the design parameters (weights,
references, bounds, constants: see :mod:`mpfc.problem.parameters`); :attr:`Transcription.params`
names every slice.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.ocp.codegen import InPlaceCall
from mpfc.problem.parameters import ParameterLayout, ParameterSlice
from mpfc.problem.problems import OCP
from mpfc.problem.soft import SoftGroup

__all__ = ["MultipleShooting", "Transcription", "rk4_step", "rk4_quadrature", "Quadrature"]


def _rk4(ocp: OCP, z: ca.SX, w: ca.SX, q: ca.SX, d: ca.SX, h: float, substeps: int
         ) -> tuple[ca.SX, list[tuple[float, ca.SX]]]:
    """The state at the end of ``substeps`` RK4 steps of length ``h`` from ``z``, and the stage
    cost's quadrature: (weight, point) at every RK4 stage point (weights h/6 * (1, 2, 2, 1))."""
    zk = z
    points: list[tuple[float, ca.SX]] = []
    for _ in range(substeps):
        k1 = ocp.fz(zk, w, q, d)
        k2 = ocp.fz(zk + h / 2 * k1, w, q, d)
        k3 = ocp.fz(zk + h / 2 * k2, w, q, d)
        k4 = ocp.fz(zk + h * k3, w, q, d)
        for weight, point in ((1, zk), (2, zk + h / 2 * k1), (2, zk + h / 2 * k2), (1, zk + h * k3)):
            points.append((h / 6 * weight, point))
        zk = zk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return zk, points


def rk4_step(ocp: OCP, dt: float, substeps: int) -> ca.Function:
    """``(z, w, q, d) -> (z_next, cost, residual)``: RK4 over one interval, the stage cost as quadrature.

    ``d`` are the design parameters of a parametric ``ocp``; for a bound OCP the function is
    ``(z, w, q) -> ...``.

    ``residual`` stacks sqrt(weight) * Ls at every RK4 stage point, so that
    ``cost == |residual|^2`` when the stage cost is least squares (``ocp.Ls``; plus the linear
    terms when ``ocp.linear_terms``); it is empty
    otherwise. Gauss-Newton back-ends take their Hessian from it.
    """
    bound = ocp.params is None
    if bound:
        ocp = _with_empty_parameters(ocp)
    z = ca.SX.sym("z", ocp.nz)
    w = ca.SX.sym("w", ocp.nw)
    q = ca.SX.sym("q", ocp.nq)
    d = ca.SX.sym("d", ocp.nd)
    zk, points = _rk4(ocp, z, w, q, d, dt / substeps, substeps)
    cost = ca.SX(0)
    residual: list[ca.SX] = []
    for c, point in points:
        cost = cost + c * ocp.L(point, w, q, d)
        if ocp.Ls is not None:
            residual.append(np.sqrt(c) * ocp.Ls(point, w, q, d))
    res = ca.vertcat(*residual) if residual else ca.SX(0, 1)
    if bound:
        return ca.Function("F", [z, w, q], [zk, cost, res], ["z", "w", "q"], ["z_next", "cost", "residual"])
    return ca.Function("F", [z, w, q, d], [zk, cost, res], ["z", "w", "q", "d"], ["z_next", "cost", "residual"])


@dataclass(frozen=True, eq=False)
class Quadrature:
    """Where :func:`rk4_step` evaluates the stage cost: ``points(z, w, q, d)`` gives the RK4
    stage points of an interval (nz x n, one column each), ``weights`` their n weights; the
    stage cost is ``sum_i weights[i] * L(points[:, i], w, q, d)`` and the residual stacks
    ``sqrt(weights[i]) * Ls(points[:, i], w, q, d)``. A Gauss-Newton Hessian can be formed per
    point, through each point's (sparse) Jacobian, instead of from the stacked residual."""

    points: ca.Function
    weights: tuple[float, ...]


def rk4_quadrature(ocp: OCP, dt: float, substeps: int) -> Quadrature:
    """The :class:`Quadrature` of :func:`rk4_step` (``ocp`` parametric)."""
    z, w = ca.SX.sym("z", ocp.nz), ca.SX.sym("w", ocp.nw)
    q, d = ca.SX.sym("q", ocp.nq), ca.SX.sym("d", ocp.nd)
    _, points = _rk4(ocp, z, w, q, d, dt / substeps, substeps)
    P = ca.horzcat(*(point for _, point in points))
    return Quadrature(ca.Function("rk4_points", [z, w, q, d], [P], ["z", "w", "q", "d"], ["points"]),
                      tuple(float(c) for c, _ in points))


def _with_empty_parameters(ocp: OCP) -> OCP:
    """A bound OCP as a parametric one with no parameters (every function takes an empty d)."""
    import dataclasses

    d = ca.SX.sym("d", 0)

    def lift(f: ca.Function) -> ca.Function:
        ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        return ca.Function(f.name(), [*ins, d], f.call(ins))

    def opt(f: ca.Function | None) -> ca.Function | None:
        return None if f is None else lift(f)

    soft = tuple(SoftGroup(g.name, lift(g.fn), g.weight, g.state_only, parametric=True) for g in ocp.soft)
    return dataclasses.replace(ocp, fz=lift(ocp.fz), L=lift(ocp.L), E=lift(ocp.E), c=opt(ocp.c), ce=opt(ocp.ce),
                               Ls=opt(ocp.Ls), Es=opt(ocp.Es), soft=soft, params=ParameterLayout(), d0=np.zeros(0))


@dataclass(frozen=True, eq=False)
class Transcription:
    """The NLP of one OCP: symbols, bounds and index maps (built by :class:`MultipleShooting`)."""

    ocp: OCP
    horizon: int
    dt: float
    substeps: int
    nlp: dict
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    equality: list[bool]
    z_index: np.ndarray  # (N+1, nz) positions of z_k in the decision vector
    w_index: np.ndarray  # (N, nw) positions of w_k
    g_dyn_index: np.ndarray  # (N+1, nz) rows of the initial and dynamics constraints
    stage_rows: tuple[np.ndarray, ...]  # constraint rows belonging to each stage 0..N
    F: ca.Function  # (z, w, q, d) -> (z_next, cost, residual)
    F_next: ca.Function  # (z, w, q, d) -> z_next only: F without the cost quadrature, for shifting
    layout: str  # "constraint" (z0 - z_init = 0 as the first rows) or "bounds" (z0 fixed by lbx = ubx)
    residual: ca.SX | None  # r(x, p) with f = |r|^2 (plus the soft groups' linear slack penalty) when the cost is least squares, else None
    params: ParameterLayout  # the named slices of p: z_init, q, then the design parameters d
    design: ParameterLayout  # the slices of the design parameters d (positions within d)
    d: np.ndarray  # the design parameters' current values (written in place by apply)
    # per soft group (mpfc.problem.soft): its name and the (N, rows) positions of its slacks (stages
    # 1..N for state groups, 0..N-1 otherwise)
    slack_index: tuple[tuple[str, np.ndarray], ...] = ()
    # ... and the (N, rows) positions of its rows h - s <= 0 among the constraints (the same stages)
    soft_row_index: tuple[tuple[str, np.ndarray], ...] = ()
    # where F evaluates the stage cost (None for a given step function)
    quadrature: Quadrature | None = None

    def slacks(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The slacks of a decision vector, per soft group ((N, rows) each; empty without soft groups)."""
        x = np.asarray(x, dtype=float).ravel()
        return {name: x[idx] for name, idx in self.slack_index}

    @property
    def d_start(self) -> int:
        """Where d starts in p."""
        return self.ocp.nz + self.horizon * self.ocp.nq

    def d_of(self, params: np.ndarray | ca.MX) -> np.ndarray | ca.MX:
        """The design parameters d in a parameter vector ``params``."""
        return params[self.d_start:]

    def apply(self, d: np.ndarray) -> None:
        """Make ``d`` the current design parameters: :attr:`d`, and the bounds it holds in
        :attr:`lbx`/:attr:`ubx` and the OCP's bound arrays (in place: back-ends read them at
        every call). Which bounds are finite is structure and does not change."""
        dv = np.asarray(d, dtype=float).ravel()
        if dv.size != self.d.size or not np.isfinite(dv).all():
            raise ConfigurationError(f"d: expected {self.d.size} finite design parameters, got {dv.size} values")
        changed = dv != self.d
        self.d[:] = dv
        lay = self.design
        ocp = self.ocp
        N = self.horizon
        for name, arr, out, index in (("z_lb", ocp.z_lb, self.lbx, self.z_index[1:]), ("z_ub", ocp.z_ub, self.ubx, self.z_index[1:]),
                                      ("w_lb", ocp.w_lb, self.lbx, self.w_index), ("w_ub", ocp.w_ub, self.ubx, self.w_index)):
            if name not in lay or not changed[lay.index(name)].any():
                continue
            fin = np.isfinite(arr)
            arr[fin] = dv[lay.index(name)][fin]
            out[index[:, fin]] = np.broadcast_to(arr[fin], (N, int(fin.sum())))

    @property
    def n_variables(self) -> int:
        """Number of decision variables."""
        return int(self.lbx.size)

    @property
    def n_constraints(self) -> int:
        """Number of constraint rows."""
        return int(self.lbg.size)

    @property
    def n_parameters(self) -> int:
        """Number of parameters (z_init, one q per interval, the design parameters d)."""
        return self.ocp.nz + self.horizon * self.ocp.nq + self.ocp.nd

    def bounds(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds for parameters ``params`` (fixes z0 in the ``"bounds"`` layout)."""
        if self.layout != "bounds":
            return self.lbx, self.ubx
        lbx, ubx = self.lbx.copy(), self.ubx.copy()
        lbx[self.z_index[0]] = ubx[self.z_index[0]] = params[: self.ocp.nz]
        return lbx, ubx

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split a decision vector into (z trajectory (N+1, nz), w trajectory (N, nw))."""
        x = np.asarray(x, dtype=float).ravel()
        return x[self.z_index], x[self.w_index]

    def pack(self, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`unpack`."""
        x = np.zeros(self.n_variables)
        x[self.z_index] = z
        x[self.w_index] = w
        return x

    def shift(self, x: np.ndarray) -> np.ndarray:
        """Primal warm start: drop the first stage, repeat the last input, extend the state."""
        z, w = self.unpack(x)
        z_new = np.vstack([z[1:], z[-1:]])
        w_new = np.vstack([w[1:], w[-1:]])
        # F_next called in place (the controller shifts every step: a CasADi call from Python
        # with NumPy arguments cost ~0.1 ms of CPU here, this one a few microseconds)
        call = self.__dict__.get("_next_call")
        if call is None:
            call = InPlaceCall(self.F_next)
            object.__setattr__(self, "_next_call", call)  # a cache of F_next, not state (frozen dataclass)
        args = call.args
        args[0][:] = z[-1]
        args[1][:] = w[-1]
        args[2][:] = 0.0
        args[3][:] = self.d
        call.call()
        last = call.res[0]
        z_new[-1] = last if np.isfinite(last).all() else z[-1]
        return self.pack(z_new, w_new)

    def shift_pattern(self, values: np.ndarray) -> np.ndarray:
        """Any per-variable array shifted by one stage like :meth:`shift` (last stage repeated)."""
        zl, wl = self.unpack(values)
        return self.pack(np.vstack([zl[1:], zl[-1:]]), np.vstack([wl[1:], wl[-1:]]))

    def shift_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dual warm start, shifted stage by stage like :meth:`shift`."""
        lx = self.shift_pattern(lam_x)
        lg = np.asarray(lam_g, dtype=float).ravel().copy()
        rows = self.stage_rows
        for k in range(self.horizon):  # stage k takes the multipliers of stage k+1
            lg[rows[k]] = lg[rows[k + 1]] if rows[k].size == rows[k + 1].size else lg[rows[k]]
        return lx, lg


LAYOUTS = ("constraint", "bounds")


class MultipleShooting:
    """Direct multiple shooting with RK4 (``substeps`` per interval).

    Parameters
    ----------
    horizon
        Number of intervals N.
    dt
        Interval length (s).
    substeps
        RK4 steps per interval.
    layout
        ``"constraint"``: z0 - z_init = 0 are the first constraint rows, then per stage the
        dynamics rows z_{k+1} - F(z_k, w_k) and the path constraints (IPOPT, FATROP).
        ``"bounds"``: z0 is fixed by its bounds and each stage has the dynamics rows
        F(z_k, w_k) - z_{k+1} first, then its path constraints (HPIPM's OCP-QP form).
    """

    def __init__(self, horizon: int, dt: float, substeps: int = 2, *, layout: str = "constraint") -> None:
        self.horizon = val.integer("horizon", horizon)
        self.dt = val.scalar("dt", dt, positive=True)
        self.substeps = val.integer("substeps", substeps)
        if layout not in LAYOUTS:
            raise ConfigurationError(f"layout: expected one of {list(LAYOUTS)}, got {layout!r}")
        self.layout = layout

    def transcribe(self, ocp: OCP, *, step: ca.Function | None = None) -> Transcription:
        """Build the NLP of ``ocp`` (parametric or bound).

        ``step``: a discrete-time stage function ``(z, w, q, d) -> (z_next, cost, residual)``
        in place of :func:`rk4_step` of ``ocp.fz`` and ``ocp.L`` (a parametric ``ocp`` only; its
        ``fz`` and ``L`` are then not read). A moving-horizon estimator's stages are such
        functions: their costs sit on the nodes, not on the intervals.
        """
        if ocp.params is None:
            ocp = _with_empty_parameters(ocp)
        assert ocp.params is not None
        design = ocp.params
        N, nz, nq = self.horizon, ocp.nz, ocp.nq
        F = rk4_step(ocp, self.dt, self.substeps) if step is None else step
        sym = _Symbols(
            zinit=ca.SX.sym("z_init", nz), q=ca.SX.sym("q", nq, N), d=ca.SX.sym("d", ocp.nd),
            z=[ca.SX.sym(f"z{k}", nz) for k in range(N + 1)], w=[ca.SX.sym(f"w{k}", ocp.nw) for k in range(N)],
        )
        nlp = _NLP(ocp, sym.d, N)
        stages = self._stages(nlp, F, sym)
        nlp.cost = nlp.cost + ocp.E(sym.z[N], sym.d)
        # with soft groups the cost is |r|^2 plus the slacks' linear penalty (residual: the quadratic part)
        least_squares = ocp.Ls is not None and ocp.Es is not None
        if least_squares and ocp.Es is not None:
            stages.residuals.append(ocp.Es(sym.z[N], sym.d))
        if ocp.ce is not None:
            ce = ocp.ce(sym.z[N], sym.d)
            lo = np.full(ce.numel(), -np.inf) if ocp.ce_lb is None else np.asarray(ocp.ce_lb, dtype=float)
            nlp.row(ce, lo, np.zeros(ce.numel()), N)
        z0, w0, q0 = sym.z[0], sym.w[0], sym.q[:, 0]
        return Transcription(
            ocp=ocp,
            horizon=N,
            dt=self.dt,
            substeps=self.substeps,
            nlp={"x": ca.vertcat(*nlp.xs), "p": ca.vertcat(sym.zinit, ca.vec(sym.q), sym.d), "f": nlp.cost,
                 "g": ca.vertcat(*nlp.g)},
            lbx=np.concatenate(nlp.lbx),
            ubx=np.concatenate(nlp.ubx),
            lbg=np.concatenate(nlp.lbg),
            ubg=np.concatenate(nlp.ubg),
            equality=nlp.eq,
            z_index=stages.z_index,
            w_index=stages.w_index,
            g_dyn_index=stages.g_dyn,
            stage_rows=tuple(np.asarray(r, dtype=int) for r in nlp.rows),
            F=F,
            F_next=ca.Function("F_next", [z0, w0, q0, sym.d], [F(z0, w0, q0, sym.d)[0]]),
            layout=self.layout,
            residual=ca.vertcat(*stages.residuals) if least_squares else None,
            params=ParameterLayout((ParameterSlice("z_init", 0, nz, (nz,)), ParameterSlice("q", nz, nz + N * nq, (nq, N)),
                                    *design.shifted(nz + N * nq).slices)),
            design=design,
            d=np.asarray(ocp.d0, dtype=float).copy(),
            slack_index=tuple((name, np.vstack(pos).astype(int)) for name, pos in nlp.slack_pos.items() if pos),
            soft_row_index=tuple((name, np.vstack(pos).astype(int)) for name, pos in nlp.soft_rows.items() if pos),
            quadrature=rk4_quadrature(ocp, self.dt, self.substeps) if step is None else None,
        )

    def _stages(self, nlp: _NLP, F: ca.Function, sym: _Symbols) -> _Stages:
        """Stages 0..N: each state, then (before N) its input, dynamics rows, path constraints and soft rows."""
        ocp, N = nlp.ocp, self.horizon
        by_bounds = self.layout == "bounds"
        out = _Stages(z_index=np.zeros((N + 1, ocp.nz), dtype=int), w_index=np.zeros((N, ocp.nw), dtype=int),
                      g_dyn=np.zeros((N + 1, ocp.nz), dtype=int), residuals=[])
        zero = np.zeros(ocp.nz)
        for k in range(N + 1):
            zk = sym.z[k]
            if k == 0:
                # the measured state may lie outside the bounds: z0 is fixed by equality only
                # (rows z0 - z_init = 0, or lbx = ubx = z_init filled in by bounds())
                out.z_index[0] = nlp.variable(zk, np.full(ocp.nz, -np.inf), np.full(ocp.nz, np.inf))
                out.g_dyn[0] = -1 if by_bounds else nlp.row(zk - sym.zinit, zero, zero, 0)
            else:
                out.z_index[k] = nlp.variable(zk, ocp.z_lb, ocp.z_ub)
                nlp.slacks(k, zk, None)  # never at stage 0: the measured state may violate anything
            if k == N:
                break
            wk = sym.w[k]
            out.w_index[k] = nlp.variable(wk, ocp.w_lb, ocp.w_ub)
            zn, lk, rk = F(zk, wk, sym.q[:, k], sym.d)
            nlp.cost = nlp.cost + lk
            out.residuals.append(rk)
            # each stage's dynamics rows come before its path constraints (FATROP's and
            # HPIPM's structure detection both read the Jacobian stage by stage that way)
            if by_bounds:
                out.g_dyn[k + 1] = nlp.row(zn - sym.z[k + 1], zero, zero, k)
            else:
                out.g_dyn[k + 1] = nlp.row(sym.z[k + 1] - zn, zero, zero, k + 1)
            if ocp.c is not None:
                cexpr = ocp.c(zk, wk, sym.d)
                nlp.row(cexpr, np.full(cexpr.numel(), -np.inf), ocp.c_ub, k)
            nlp.slacks(k, zk, wk)
        return out


@dataclass(frozen=True)
class _Symbols:
    """The NLP's symbols: the measured state, the stage parameters (nq x N), the design parameters, states, inputs."""

    zinit: ca.SX
    q: ca.SX
    d: ca.SX
    z: list[ca.SX]
    w: list[ca.SX]


@dataclass
class _Stages:
    """Where :meth:`MultipleShooting._stages` put each stage's variables and dynamics rows, and its residuals."""

    z_index: np.ndarray
    w_index: np.ndarray
    g_dyn: np.ndarray
    residuals: list[ca.SX]


class _NLP:
    """The NLP as it is assembled: variables with their bounds, rows with theirs and their stage, the cost.

    The lists stay inside this module; :class:`Transcription` is what leaves it.
    """

    def __init__(self, ocp: OCP, D: ca.SX, horizon: int) -> None:
        self.ocp, self.D = ocp, D
        self.xs: list[ca.SX] = []
        self.lbx: list[np.ndarray] = []
        self.ubx: list[np.ndarray] = []
        self.g: list[ca.SX] = []
        self.lbg: list[np.ndarray] = []
        self.ubg: list[np.ndarray] = []
        self.eq: list[bool] = []
        self.rows: list[list[int]] = [[] for _ in range(horizon + 1)]
        self.nvar = 0
        self.nrow = 0
        self.cost = ca.SX(0)
        self.slack_pos: dict[str, list[np.ndarray]] = {g.name: [] for g in ocp.soft}
        self.soft_rows: dict[str, list[np.ndarray]] = {g.name: [] for g in ocp.soft}

    def variable(self, sym: ca.SX, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Append the variables ``sym`` with bounds ``lo <= sym <= hi``; their indices."""
        self.xs.append(sym)
        self.lbx.append(lo)
        self.ubx.append(hi)
        idx = np.arange(self.nvar, self.nvar + sym.numel())
        self.nvar += sym.numel()
        return idx

    def row(self, expr: ca.SX, lo: np.ndarray, hi: np.ndarray, stage: int) -> np.ndarray:
        """Append the rows ``lo <= expr <= hi`` to ``stage``; their indices."""
        self.g.append(expr)
        self.lbg.append(lo)
        self.ubg.append(hi)
        self.eq.extend(bool(a == b) for a, b in zip(lo, hi, strict=True))
        idx = np.arange(self.nrow, self.nrow + expr.numel())
        self.rows[stage].extend(idx.tolist())
        self.nrow += expr.numel()
        return idx

    def slacks(self, k: int, zk: ca.SX, wk: ca.SX | None) -> None:
        """Slacks s >= 0 and rows h - s <= 0 of the soft groups of stage k: the state groups
        (``wk`` None; stages 1..N) or the others (stages 0..N-1)."""
        design = self.ocp.params
        assert design is not None
        for grp in self.ocp.soft:
            if grp.state_only != (wk is None):
                continue
            h = grp.fn(zk, self.D) if wk is None else grp.fn(zk, wk, self.D)
            s = ca.SX.sym(f"s_{grp.name}{k}", grp.rows)
            self.slack_pos[grp.name].append(self.variable(s, np.zeros(grp.rows), np.full(grp.rows, np.inf)))
            self.soft_rows[grp.name].append(self.row(h - s, np.full(grp.rows, -np.inf), np.zeros(grp.rows), k))
            weight = self.D[design.index(f"soft.{grp.name}")] if f"soft.{grp.name}" in design else grp.weight
            self.cost = self.cost + weight * ca.sum1(s)
