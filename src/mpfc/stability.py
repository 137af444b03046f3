"""Theorem 1 of the paper checked on a problem, terminal ingredients designed, a closed-loop certificate.

Faulwasser & Findeisen (2008) give sufficient conditions for the path error of MPFC to
converge: assumptions A1-A7 and the conditions (i)-(iii) on the terminal region, the
terminal penalty E and the decrease condition (10). This module makes them checkable:

- :func:`check_stability` evaluates every condition on a :class:`~mpfc.PathFollowingProblem`
  (exactly where it can, by sampling where it must) and returns a :class:`StabilityReport`,
  one row per condition, each ``pass``, ``fail`` or ``not_checkable`` with its number and,
  on failure, where.
- :func:`design_terminal` linearizes the problem at its path's end equilibrium, tests
  stabilizability (PBH), solves the Riccati equation with the problem's weights for a
  quadratic terminal penalty and finds the largest level alpha of {E <= alpha} on which (10)
  holds with admissible inputs.
- :func:`value_certificate` checks V_{k+1} - V_k <= -(stage cost of the applied interval) on a
  closed loop (it backs :meth:`mpfc.SimulationResult.certificate`).

Coordinates follow the paper's proof: xi = (x - x_path(theta), theta - theta_end) and
w = (u, v), where x_path(theta) is the state on the path: r(theta) itself for a path in the
state space, ``x_eq + H^+ (r(theta) - r(theta_end))`` for an output-space path
(H = dh/dx at the end equilibrium x_eq; velocities and the like at their equilibrium values).

Sampling is not proof: a ``pass`` of a sampled row says that no counterexample was found
among the stated number of samples; a ``fail`` gives a counterexample.
"""

from __future__ import annotations

import enum
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from scipy import linalg, optimize

from . import _validate as val
from .errors import ConfigurationError, PathError
from .problem import PathFollowingProblem

__all__ = [
    "CheckResult",
    "ConditionRow",
    "StabilityReport",
    "EndEquilibrium",
    "Linearization",
    "NotStabilizableError",
    "TerminalDesignError",
    "end_equilibrium",
    "linearize_end",
    "check_stability",
    "design_terminal",
    "value_certificate",
]


class NotStabilizableError(ConfigurationError):
    """The linearization at the path's end equilibrium is not stabilizable (PBH rank test).

    Attributes
    ----------
    linearization
        The :class:`Linearization` with the ranks and the uncontrollable eigenvalues.
    """

    def __init__(self, message: str, linearization: Linearization) -> None:
        super().__init__(message)
        self.linearization = linearization


class TerminalDesignError(ConfigurationError):
    """Terminal ingredients satisfying Theorem 1 could not be designed (the message says why)."""


class CheckResult(str, enum.Enum):
    """Outcome of one condition of the report."""

    PASS = "pass"
    FAIL = "fail"
    NOT_CHECKABLE = "not_checkable"


@dataclass(frozen=True)
class ConditionRow:
    """One condition of a :class:`StabilityReport` (immutable).

    Attributes
    ----------
    condition
        Its name: ``"A1"``, ..., ``"A7"``, ``"(i)"``, ``"(ii) decrease"``, ...
    result
        :class:`CheckResult`.
    value
        The number the result rests on (a margin, a residual, a worst value; its meaning is
        stated in ``detail``), or ``None``.
    detail
        What was checked, the numbers and, on failure, where.
    where
        On failure (or for the worst sample), the point as a mapping of names to values
        (states by the model's names, ``theta``, inputs, ``v``), else ``None``.
    """

    condition: str
    result: CheckResult
    value: float | None
    detail: str
    where: Mapping[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"condition", "result", "value", "detail"}`` (JSON-ready; non-finite values as None)."""
        return {"condition": self.condition, "result": self.result.value, "value": _json_number(self.value),
                "detail": self.detail}


@dataclass(frozen=True)
class StabilityReport:
    """The conditions of Theorem 1 on one problem, one :class:`ConditionRow` each.

    Attributes
    ----------
    rows
        The rows in the paper's order.
    equilibrium
        The path's end equilibrium found (``None`` if there is none).
    settings
        Sample sizes and tolerances the report was computed with.
    """

    rows: tuple[ConditionRow, ...]
    equilibrium: EndEquilibrium | None
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True when every row passed."""
        return all(r.result is CheckResult.PASS for r in self.rows)

    @property
    def failed(self) -> tuple[ConditionRow, ...]:
        """The rows that failed."""
        return tuple(r for r in self.rows if r.result is CheckResult.FAIL)

    def __getitem__(self, condition: str) -> ConditionRow:
        for r in self.rows:
            if r.condition == condition:
                return r
        raise KeyError(f"no condition {condition!r}; the report has {[r.condition for r in self.rows]}")

    def to_json(self) -> list[dict[str, Any]]:
        """The rows as a list of ``{"condition", "result", "value", "detail"}`` objects."""
        return [r.to_dict() for r in self.rows]

    def dumps(self) -> str:
        """:meth:`to_json` as a JSON text."""
        return json.dumps(self.to_json(), indent=2)

    def table(self, *, width: int = 100) -> str:
        """A plain-text table: condition, result, value, detail (wrapped to ``width``)."""
        import textwrap

        c1 = max(len(r.condition) for r in self.rows) if self.rows else 9
        c1 = max(c1, len("condition"))
        c2 = len("not_checkable")
        c3 = 11
        indent = c1 + c2 + c3 + 6
        lines = [f"{'condition':<{c1}}  {'result':<{c2}}  {'value':>{c3}}  detail", "-" * width]
        for r in self.rows:
            value = "" if r.value is None else f"{r.value:.4g}"
            wrapped = textwrap.wrap(r.detail, max(20, width - indent)) or [""]
            lines.append(f"{r.condition:<{c1}}  {r.result.value:<{c2}}  {value:>{c3}}  {wrapped[0]}")
            lines.extend(" " * indent + w for w in wrapped[1:])
        verdict = "all conditions pass" if self.passed else (
            f"{len(self.failed)} fail, "
            f"{sum(r.result is CheckResult.NOT_CHECKABLE for r in self.rows)} not checkable"
        )
        lines.append("-" * width)
        lines.append(f"Theorem 1: {verdict}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()


@dataclass(frozen=True, eq=False)
class EndEquilibrium:
    """The equilibrium at the path's end: f(x_eq, u_eq) = 0, h(x_eq) = r(theta_end), g(theta_end, v_eq) = 0.

    Among the admissible equilibria the one with the smallest stage cost is taken (it is
    unique for the usual systems). ``residual`` is the largest violation of those equations,
    ``stage_cost`` the value F(x_eq, u_eq, theta_end, v_eq) (A5 needs 0).
    """

    x: np.ndarray
    u: np.ndarray
    theta: float
    v: float
    residual: float
    stage_cost: float
    found: bool
    message: str

    def point(self, names_x: tuple[str, ...], names_u: tuple[str, ...]) -> dict[str, float]:
        """The equilibrium as a name -> value mapping."""
        return _where(names_x, names_u, self.x, self.theta, self.u, self.v)


@dataclass(frozen=True, eq=False)
class Linearization:
    """The linearization xi' = A xi + B (w - w_eq) at the path's end in xi = (x - x_path(theta), theta - theta_end).

    Attributes
    ----------
    A, B
        (n+1, n+1) and (n+1, m+1) matrices.
    Q, R, N
        Second-order expansion of the stage cost: F = xi' Q xi + 2 xi' N dw + dw' R dw + ...
    eigenvalues
        Eigenvalues of A.
    pbh_ranks
        rank [A - s I, B] for each eigenvalue s with Re(s) >= 0 (the modes that must be
        controllable), as ``(s, rank)`` pairs.
    controllability_rank
        rank [B, AB, ..., A^n B].
    stabilizable
        True if every eigenvalue with Re(s) >= 0 has full PBH rank n+1.
    uncontrollable
        ``(s, left null vector)`` of each failing eigenvalue: the direction in xi-space the
        inputs cannot move.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray
    eigenvalues: np.ndarray
    pbh_ranks: tuple[tuple[complex, int], ...]
    controllability_rank: int
    stabilizable: bool
    uncontrollable: tuple[tuple[complex, np.ndarray], ...]
    names: tuple[str, ...]

    @property
    def size(self) -> int:
        """n + 1, the dimension of xi."""
        return int(self.A.shape[0])

    def describe(self) -> str:
        """One sentence with the rank test's numbers."""
        n1 = self.size
        if self.stabilizable:
            return (
                f"every eigenvalue of A with Re >= 0 has PBH rank {n1} = n+1 "
                f"(controllability-matrix rank {self.controllability_rank} of {n1}; "
                f"eigenvalues {_fmt_eigs(self.eigenvalues)})"
            )
        parts = []
        for s, vec in self.uncontrollable:
            rank = dict(self.pbh_ranks)[s]
            big = np.argsort(-np.abs(vec))[:3]
            direction = ", ".join(f"{vec[i]:+.3g} {self.names[i]}" for i in big if abs(vec[i]) > 1e-6)
            parts.append(f"rank [A - sI, B] = {rank} < {n1} at s = {_fmt_complex(s)} (uncontrollable direction {direction})")
        return (
            "not stabilizable: " + "; ".join(parts)
            + f"; controllability-matrix rank {self.controllability_rank} of {n1}"
        )


# ------------------------------------------------------------------------------------------
# helpers


def _json_number(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _fmt_complex(s: complex) -> str:
    s = complex(s)
    if abs(s.imag) < 1e-12:
        return f"{s.real:.4g}"
    return f"{s.real:.4g}{s.imag:+.4g}j"


def _fmt_eigs(eigs: np.ndarray) -> str:
    return "[" + ", ".join(_fmt_complex(s) for s in eigs) + "]"


def _fmt_vec(a: np.ndarray) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in np.ravel(a)) + ")"


def _where(nx: tuple[str, ...], nu: tuple[str, ...], x: Any, theta: float, u: Any = None, v: float | None = None
           ) -> dict[str, float]:
    out = {n: float(a) for n, a in zip(nx, np.ravel(x), strict=True)}
    out["theta"] = float(theta)
    if u is not None:
        out.update({n: float(a) for n, a in zip(nu, np.ravel(u), strict=True)})
    if v is not None:
        out["v"] = float(v)
    return out


def _fmt_where(where: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in where.items())


def _cols(f: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    """Evaluate ``f`` on rows of the (N, k) arrays ``args``; outputs as (N, ...) arrays."""
    n = args[0].shape[0]
    if n == 0:
        return [np.zeros((0, f.size1_out(i))) for i in range(f.n_out())]
    out = f(*(np.ascontiguousarray(a.T) for a in args))
    if not isinstance(out, (list, tuple)):
        out = [out]
    return [np.asarray(o).T.reshape(n, -1) if np.asarray(o).size else np.zeros((n, 0)) for o in out]


# ------------------------------------------------------------------------------------------
# the compiled pieces of one problem


class _Setup:
    """CasADi functions of one problem on the augmented z = (x, theta), w = (u, v) (internal)."""

    def __init__(self, problem: PathFollowingProblem) -> None:
        if not isinstance(problem, PathFollowingProblem):
            raise ConfigurationError(
                f"problem: expected an mpfc.PathFollowingProblem, got {type(problem).__name__}"
            )
        self.problem = problem
        m = self.model = problem.model
        self.nx, self.nu = m.nx, m.nu
        self.nz, self.nw = m.nx + 1, m.nu + 1
        self.ts, self.te = problem.theta_start, problem.theta_end
        ocp = self.ocp = problem.ocp()
        z = ca.SX.sym("z", self.nz)
        w = ca.SX.sym("w", self.nw)
        q = ca.SX.sym("q", 0)
        fz = ocp.fz(z, w, q)
        L = ocp.L(z, w, q)
        E = ocp.E(z)
        phi = ca.dot(ca.gradient(E, z), fz) + L
        Hw, gw = ca.hessian(phi, w)
        self.phi_newton = ca.Function("phi_newton", [z, w], [phi, gw, Hw])
        self.phi = ca.Function("phi", [z, w], [phi, L])
        self.fz = ca.Function("fz", [z, w], [fz])
        self.L = ca.Function("L", [z, w], [L])
        self.E = ca.Function("E", [z], [E])
        self.gradE = ca.Function("gradE", [z], [ca.gradient(E, z)])
        self.c = ocp.c
        self.c_ub = ocp.c_ub
        self.ce_ineq: ca.Function | None = None
        self.ce_eq: ca.Function | None = None
        if ocp.ce is not None:
            ce = ocp.ce(z)
            lb = np.full(ce.numel(), -np.inf) if ocp.ce_lb is None else np.asarray(ocp.ce_lb, float)
            ineq = np.nonzero(~np.isfinite(lb))[0].tolist()
            eq = np.nonzero(np.isfinite(lb))[0].tolist()
            if ineq:
                self.ce_ineq = ca.Function("ce_ineq", [z], [ce[ineq]])
            if eq:
                self.ce_eq = ca.Function("ce_eq", [z], [ce[eq]])
        self.x_lb, self.x_ub = m.x_lb, m.x_ub
        self.w_lb, self.w_ub = ocp.w_lb.copy(), ocp.w_ub.copy()
        x = ca.SX.sym("x", self.nx)
        self.Jh = ca.Function("Jh", [x], [ca.jacobian(m.h(x), x)])
        th = ca.SX.sym("theta")
        v = ca.SX.sym("v")
        gexpr = problem.timing.g(th, v)
        self.g_grad = ca.Function("g_grad", [th, v], [gexpr, ca.jacobian(gexpr, ca.vertcat(th, v))])
        self.patterns = np.array(list(itertools.product((-1, 0, 1), repeat=self.nw)), dtype=int)
        self.r_end = problem.path(self.te)
        # anchor of the path states (replaced by the equilibrium once it is known)
        self.x_anchor = np.clip(np.zeros(self.nx), m.x_lb, m.x_ub)
        if m.output is None:
            self.x_anchor = self.r_end.copy()
        self.H_pinv = np.linalg.pinv(np.asarray(self.Jh(self.x_anchor)))
        self.h_anchor = np.asarray(m.h(self.x_anchor)).ravel()
        self.level: float | None = None  # an extra row E <= level (the terminal design's trial levels)

    @property
    def names_x(self) -> tuple[str, ...]:
        return self.model.state_names

    @property
    def names_u(self) -> tuple[str, ...]:
        return self.model.input_names

    def set_anchor(self, x_eq: np.ndarray) -> None:
        self.x_anchor = np.asarray(x_eq, float).copy()
        self.H_pinv = np.linalg.pinv(np.asarray(self.Jh(self.x_anchor)))
        self.h_anchor = np.asarray(self.model.h(self.x_anchor)).ravel()

    # -- path states ---------------------------------------------------------------------
    def path_states(self, theta: np.ndarray, *, refine: bool = True) -> np.ndarray:
        """States on the path, (N, nx): r(theta) or the anchor moved onto r(theta)."""
        th = np.atleast_1d(np.asarray(theta, float))
        r = self.problem.path(th).reshape(th.size, -1)
        if self.model.output is None:
            return r
        x = self.x_anchor[None, :] + (r - self.h_anchor[None, :]) @ self.H_pinv.T
        if not refine:
            return x
        for _ in range(20):  # Gauss-Newton onto h(x) = r(theta), for a nonlinear output
            res = _cols(self.model.h, x)[0] - r
            if not np.isfinite(res).all() or np.abs(res).max(initial=0.0) < 1e-12:
                break
            J = _cols(self.Jh, x)[0].reshape(th.size, self.nx, -1).transpose(0, 2, 1)
            x = x - np.einsum("nij,nj->ni", np.linalg.pinv(J), res)
        return x

    # -- evaluation ----------------------------------------------------------------------
    def inside(self, x: np.ndarray, theta: np.ndarray, *, tol: float = 0.0) -> np.ndarray:
        """Membership of the effective terminal set: inequality rows of ce, X and [theta_start, theta_end]."""
        Z = np.column_stack([x, theta])
        ok = np.all((x >= self.x_lb - tol) & (x <= self.x_ub + tol), axis=1)
        ok &= (theta >= self.ts - tol) & (theta <= self.te + tol)
        if self.ce_ineq is not None:
            ce = _cols(self.ce_ineq, Z)[0]
            ok &= np.all(ce <= tol, axis=1) & np.isfinite(ce).all(axis=1)
        if self.level is not None:
            ok &= _cols(self.E, Z)[0].ravel() <= self.level + tol
        return ok

    def region_violation(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Largest violation of the effective terminal set's constraints (<= 0 inside)."""
        Z = np.column_stack([x, theta])
        parts = [np.max(np.c_[self.x_lb - x, x - self.x_ub], axis=1), self.ts - theta, theta - self.te]
        if self.ce_ineq is not None:
            parts.append(np.max(_cols(self.ce_ineq, Z)[0], axis=1))
        if self.ce_eq is not None:
            parts.append(np.max(np.abs(_cols(self.ce_eq, Z)[0]), axis=1))
        if self.level is not None:
            parts.append(_cols(self.E, Z)[0].ravel() - self.level)
        out = np.max(np.column_stack(parts), axis=1)
        return np.where(np.isfinite(out), out, np.inf)

    def phi_values(self, Z: np.ndarray, W: np.ndarray, *, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
        """phi = grad E . (f, g) + F and F at (Z, W); phi = inf where the model constraint fails."""
        phi, L = (a.ravel() for a in _cols(self.phi, Z, W))
        bad = ~np.isfinite(phi)
        if self.c is not None:
            c = _cols(self.c, Z, W)[0]
            bad |= np.any(c > self.c_ub + tol, axis=1)
        return np.where(bad, np.inf, phi), L

    def v_bounds(self, theta: np.ndarray, cap: np.ndarray, *, grid: int = 201) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bounds of v keeping theta <= theta_end: {v in V: g(theta, v) <= cap} (hull; per sample)."""
        tm = self.problem.timing
        n = theta.size
        lo = np.full(n, tm.v_min)
        hi = np.full(n, tm.v_max)
        ok = np.ones(n, dtype=bool)
        idx = np.nonzero(np.isfinite(cap))[0]
        if idx.size == 0 or tm.v_max <= tm.v_min:
            if idx.size and tm.v_max <= tm.v_min:
                ok[idx] = np.asarray(tm(theta[idx], tm.v_min)) <= cap[idx] + 1e-12
            return lo, hi, ok
        vs = np.linspace(tm.v_min, tm.v_max, grid)
        G = np.asarray(tm(theta[idx, None] * np.ones((1, grid)), np.ones((idx.size, 1)) * vs[None, :]))
        feas = G <= cap[idx, None] + 1e-12
        has = feas.any(axis=1)
        ok[idx] = has
        first = np.argmax(feas, axis=1)
        last = grid - 1 - np.argmax(feas[:, ::-1], axis=1)

        def edge(i_in: np.ndarray, i_out: np.ndarray, rows: np.ndarray) -> np.ndarray:
            a = vs[i_in].copy()  # feasible
            b = vs[i_out].copy()  # infeasible
            th = theta[idx[rows]]
            cp = cap[idx[rows]]
            for _ in range(40):
                mid = 0.5 * (a + b)
                f = np.asarray(tm(th, mid)) <= cp + 1e-12
                a = np.where(f, mid, a)
                b = np.where(f, b, mid)
            return a

        rows = np.nonzero(has & (first > 0))[0]
        lo_v = vs[first].copy()
        if rows.size:
            lo_v[rows] = edge(first[rows], first[rows] - 1, rows)
        rows = np.nonzero(has & (last < grid - 1))[0]
        hi_v = vs[last].copy()
        if rows.size:
            hi_v[rows] = edge(last[rows], last[rows] + 1, rows)
        lo[idx] = np.where(has, lo_v, lo[idx])
        hi[idx] = np.where(has, hi_v, hi[idx])
        return lo, hi, ok

    def minimize_phi(
        self, Z: np.ndarray, lb: np.ndarray, ub: np.ndarray, w0: np.ndarray, *, iterations: int = 3
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """min over the box [lb, ub] of phi(z, .) for each row of Z: (phi_min, w_argmin, F there).

        Newton's local quadratic model of phi in w, minimized on every face of the box (all
        3^(m+1) patterns of lower / free / upper per input), each candidate evaluated exactly;
        exact in one iteration when phi is quadratic in w (control-affine f, quadratic F).
        """
        n = Z.shape[0]
        nw = self.nw
        w = np.clip(w0, lb, ub)
        best, bestL = self.phi_values(Z, w)
        best_w = w.copy()
        P = len(self.patterns)
        ZP = np.repeat(Z, P, axis=0)
        for _ in range(iterations):
            _, g, H = _cols(self.phi_newton, Z, w)
            H = H.reshape(n, nw, nw)
            g = np.where(np.isfinite(g), g, 0.0)
            H = np.where(np.isfinite(H), H, 0.0)
            cands = np.empty((n, P, nw))
            for k, pat in enumerate(self.patterns):
                wc = w.copy()
                lo_m, hi_m, free = pat == -1, pat == 1, pat == 0
                if lo_m.any():
                    wc[:, lo_m] = np.where(np.isfinite(lb[:, lo_m]), lb[:, lo_m], w[:, lo_m])
                if hi_m.any():
                    wc[:, hi_m] = np.where(np.isfinite(ub[:, hi_m]), ub[:, hi_m], w[:, hi_m])
                if free.any():
                    d = wc - w
                    Hff = H[:, free][:, :, free]
                    rhs = -g[:, free]
                    if (~free).any():
                        rhs = rhs - np.einsum("nij,nj->ni", H[:, free][:, :, ~free], d[:, ~free])
                    wc[:, free] = w[:, free] + np.einsum("nij,nj->ni", np.linalg.pinv(Hff), rhs)
                cands[:, k] = np.clip(wc, lb, ub)
            vals, Ls = self.phi_values(ZP, cands.reshape(n * P, nw))
            vals = vals.reshape(n, P)
            j = np.argmin(vals, axis=1)
            vj = vals[np.arange(n), j]
            finite = np.isfinite(best)
            better = vj < np.where(finite, best - 1e-12 * (1.0 + np.abs(np.where(finite, best, 0.0))), best)
            if not better.any():
                break
            best = np.where(better, vj, best)
            bestL = np.where(better, Ls.reshape(n, P)[np.arange(n), j], bestL)
            best_w[better] = cands[better, j[better]]
            w = best_w.copy()
        return best, best_w, bestL

    def decrease(self, x: np.ndarray, theta: np.ndarray, w_eq: np.ndarray, *, step: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """min over admissible (u, v) of (10) at (x, theta); v restricted so that theta stays <= theta_end.

        ``step`` > 0: v such that theta + step * g <= theta_end (a sampled-data version).
        """
        n = theta.size
        if step > 0:
            cap = (self.te - theta) / step
        else:
            cap = np.where(theta >= self.te - 1e-12, 0.0, np.inf)
        vlo, vhi, ok = self.v_bounds(theta, cap)
        lb = np.tile(self.w_lb, (n, 1))
        ub = np.tile(self.w_ub, (n, 1))
        lb[:, -1] = vlo
        ub[:, -1] = vhi
        Z = np.column_stack([x, theta])
        phi, w, L = self.minimize_phi(Z, lb, ub, np.tile(w_eq, (n, 1)))
        phi = np.where(ok, phi, np.inf)
        return phi, w, L


# ------------------------------------------------------------------------------------------
# the end equilibrium and the linearization


def end_equilibrium(problem: PathFollowingProblem, *, tolerance: float = 1e-6) -> EndEquilibrium:
    """The admissible equilibrium at the path's end with the smallest stage cost.

    Solves min F(x, u, theta_end, v) subject to f(x, u) = 0, h(x) = r(theta_end),
    g(theta_end, v) = 0 and the bounds of x, u and v (a small NLP, IPOPT); ``found`` says
    whether the residual of those equations is below ``tolerance``.
    """
    return _end_equilibrium(_Setup(problem), tolerance)


def _end_equilibrium(s: _Setup, tol: float) -> EndEquilibrium:
    p, m = s.problem, s.model
    x = ca.SX.sym("x", s.nx)
    u = ca.SX.sym("u", s.nu)
    v = ca.SX.sym("v")
    te = s.te
    F = s.L(ca.vertcat(x, te), ca.vertcat(u, v))
    res = ca.vertcat(m.f(x, u), m.h(x) - p.path.r(te), p.timing.g(te, v))
    res_f = ca.Function("res", [x, u, v], [res])
    cons = [res]
    eps = 1e-3 * tol  # the equations as a thin band: no count of equalities against unknowns
    lbg = [np.full(res.numel(), -eps)]
    ubg = [np.full(res.numel(), eps)]
    if m.c is not None:
        cc = m.c(x, u)
        cons.append(cc)
        lbg.append(np.full(cc.numel(), -np.inf))
        ubg.append(np.zeros(cc.numel()))
    g_all = ca.vertcat(*cons)
    lbg_all, ubg_all = np.concatenate(lbg), np.concatenate(ubg)
    opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-12,
            "ipopt.max_iter": 500, "error_on_fail": False}
    xuv = ca.vertcat(x, u, v)
    solver = ca.nlpsol("end_equilibrium", "ipopt", {"x": xuv, "f": F, "g": g_all}, opts)
    tm = p.timing
    x0 = s.r_end.copy() if m.output is None else s.x_anchor.copy()
    lbx = np.r_[m.x_lb, m.u_lb, tm.v_min]
    ubx = np.r_[m.x_ub, m.u_ub, tm.v_max]
    mid_u = 0.5 * (np.nan_to_num(m.u_lb, posinf=0, neginf=0) + np.nan_to_num(m.u_ub, posinf=0, neginf=0))
    starts = [np.clip(np.r_[x0, p.u_refv, p.v_ref], lbx, ubx),
              np.clip(np.r_[x0, mid_u, 0.5 * (tm.v_min + tm.v_max)], lbx, ubx)]

    def measure(xs: np.ndarray) -> tuple[float, float]:
        r = float(np.max(np.abs(np.asarray(res_f(xs[: s.nx], xs[s.nx: s.nx + s.nu], xs[-1])))))
        return r, float(s.L(np.r_[xs[: s.nx], te], xs[s.nx:]))

    best: tuple[tuple[bool, float], float, float, np.ndarray, str] | None = None
    for start in starts:
        sol = solver(x0=start, lbx=lbx, ubx=ubx, lbg=lbg_all, ubg=ubg_all)
        xs = np.clip(np.asarray(sol["x"]).ravel(), lbx, ubx)
        if not np.isfinite(xs).all():
            continue
        r, fval = measure(xs)
        # interior-point iterates stop just off active bounds: snap them where that keeps the residual
        for i in range(xs.size):
            for bnd in (lbx[i], ubx[i]):
                if np.isfinite(bnd) and 0 < abs(xs[i] - bnd) <= 1e-6 * (1.0 + abs(bnd)):
                    trial = xs.copy()
                    trial[i] = bnd
                    rt, ft = measure(trial)
                    if rt <= max(r, 1e-3 * tol):
                        xs, r, fval = trial, rt, ft
            if 0 < abs(xs[i]) <= 1e-10 and lbx[i] <= 0 <= ubx[i]:  # solver noise about an exact zero
                trial = xs.copy()
                trial[i] = 0.0
                rt, ft = measure(trial)
                if rt <= max(r, 1e-3 * tol) and ft <= fval + 1e-12:
                    xs, r, fval = trial, rt, ft
        key = (r > tol, fval if r <= tol else r)  # feasible first, then the smallest F
        if best is None or key < best[0]:
            best = (key, r, fval, xs, str(solver.stats().get("return_status", "unknown")))
    if best is None or best[1] > tol:  # no equilibrium: the smallest residual, for the report
        ls = ca.nlpsol("end_equilibrium_ls", "ipopt", {"x": xuv, "f": ca.sumsqr(res), "g": g_all[res.numel():]}, opts)
        for start in starts:
            sol = ls(x0=start, lbx=lbx, ubx=ubx, lbg=lbg_all[res.numel():], ubg=ubg_all[res.numel():])
            xs = np.clip(np.asarray(sol["x"]).ravel(), lbx, ubx)
            if not np.isfinite(xs).all():
                continue
            r, fval = measure(xs)
            if best is None or r < best[1]:
                best = ((True, r), r, fval, xs, str(ls.stats().get("return_status", "unknown")))
    if best is None:
        return EndEquilibrium(np.full(s.nx, np.nan), np.full(s.nu, np.nan), te, float("nan"), float("inf"),
                              float("nan"), False, "the equilibrium search returned non-finite values")
    _, r, fval, xs, status = best
    found = r <= tol
    msg = (f"f(x, u) = 0, h(x) = r(theta_end), g(theta_end, v) = 0 up to {r:.2e}"
           if found else f"no admissible equilibrium: smallest residual of f(x, u) = 0, h(x) = r(theta_end), "
           f"g(theta_end, v) = 0 is {r:.3g} > {tol:g} (IPOPT: {status})")
    return EndEquilibrium(xs[: s.nx].copy(), xs[s.nx: s.nx + s.nu].copy(), te, float(xs[-1]), r, fval, found, msg)


def linearize_end(problem: PathFollowingProblem, *, equilibrium: EndEquilibrium | None = None) -> Linearization:
    """Linearize the path-following dynamics at the path's end in xi = (x - x_path(theta), theta - theta_end).

    Includes the PBH test of stabilizability (each eigenvalue of A with Re >= 0 must have
    rank [A - s I, B] = n + 1) and the second-order expansion of the stage cost.
    """
    s = _Setup(problem)
    eq = equilibrium if equilibrium is not None else _end_equilibrium(s, 1e-6)
    if not eq.found:
        raise TerminalDesignError(f"the path's end is not an equilibrium: {eq.message}")
    s.set_anchor(eq.x)
    return _linearize(s, eq)


_RANK_TOL = 1e-7
"""Singular values below this times max(1, |[A, B]|) count as zero in the rank tests."""


def _xpath_symbolic(s: _Setup, th: ca.SX) -> ca.SX:
    if s.model.output is None:
        return s.problem.path.r(th)
    return ca.DM(s.x_anchor) + ca.mtimes(ca.DM(s.H_pinv), s.problem.path.r(th) - ca.DM(s.h_anchor))


def _linearize(s: _Setup, eq: EndEquilibrium, *, tol: float = 1e-9) -> Linearization:
    xi = ca.SX.sym("xi", s.nx)
    eta = ca.SX.sym("eta")
    w = ca.SX.sym("w", s.nw)
    th = s.te + eta
    xp = _xpath_symbolic(s, th)
    x = xp + xi
    z = ca.vertcat(x, th)
    zdot = s.fz(z, w)
    dxp = ca.jacobian(xp, eta)
    xidot = ca.vertcat(zdot[: s.nx] - dxp * zdot[s.nx], zdot[s.nx])
    state = ca.vertcat(xi, eta)
    F = s.L(z, w)
    Hs = ca.hessian(F, ca.vertcat(state, w))[0]
    fun = ca.Function("lin", [state, w], [ca.jacobian(xidot, state), ca.jacobian(xidot, w), Hs])
    w_eq = np.r_[eq.u, eq.v]
    A, B, H = (np.asarray(a, dtype=float) for a in fun(np.zeros(s.nz), w_eq))
    n1 = s.nz
    Q = 0.5 * H[:n1, :n1]
    R = 0.5 * H[n1:, n1:]
    N = 0.5 * H[:n1, n1:]
    eigs = np.linalg.eigvals(A)
    scale = max(1.0, float(np.linalg.norm(np.c_[A, B])))
    ranks: list[tuple[complex, int]] = []
    unc: list[tuple[complex, np.ndarray]] = []
    seen: list[complex] = []
    for lam in eigs:
        if lam.real < -tol * scale or any(abs(lam - o) < 1e-8 * scale for o in seen):
            continue
        seen.append(complex(lam))
        M = np.c_[A - lam * np.eye(n1), B]
        sv = np.linalg.svd(M, compute_uv=False)
        rank = int(np.sum(sv > _RANK_TOL * scale))
        ranks.append((complex(lam), rank))
        if rank < n1:
            U, _, _ = np.linalg.svd(M)
            vec = np.real_if_close(U[:, -1])
            vec = np.real(vec) if np.iscomplexobj(vec) else vec
            vec = vec / (np.max(np.abs(vec)) or 1.0)
            unc.append((complex(lam), np.asarray(vec, dtype=float)))
    C = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n1)])
    crank = int(np.linalg.matrix_rank(C, tol=_RANK_TOL * max(1.0, float(np.linalg.norm(C)))))
    names = tuple(f"e_{n}" for n in s.names_x) + ("theta",)
    return Linearization(A, B, Q, R, N, eigs, tuple(ranks), crank, not unc, tuple(unc), names)


# ------------------------------------------------------------------------------------------
# sampling the terminal region


@dataclass(frozen=True)
class _Samples:
    x: np.ndarray
    theta: np.ndarray
    boundary: np.ndarray
    unbounded: bool
    base_inside: np.ndarray
    theta_base: np.ndarray


def _random_directions(rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
    d = rng.standard_normal((n, dim))
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)


def _sample_region(s: _Setup, count: int, rng: np.random.Generator, *, cap: float = 1e4,
                   boundary_fraction: float = 0.25) -> _Samples:
    """Samples of the effective terminal set: rays from the path state at random theta.

    theta is drawn uniformly on [theta_start, theta_end] (a tenth exactly at theta_end, a
    twentieth at theta_start);
    from the path state x_path(theta) a random direction (in the null space of dh/dx when the
    end is constrained onto the path) is followed to the set's boundary (doubling, then
    bisection), and a point is taken uniformly along the ray, or on the boundary for a
    ``boundary_fraction`` of the samples.
    """
    n_end = max(1, count // 10)
    n_start = count // 20
    theta = np.r_[np.full(n_end, s.te), np.full(n_start, s.ts), rng.uniform(s.ts, s.te, count - n_end - n_start)]
    base = s.path_states(theta)
    base_in = s.inside(base, theta)
    if s.ce_eq is not None:  # x - x_path must keep h(x) = r(theta): directions in the null space of H
        J = _cols(s.Jh, base)[0].reshape(count, s.nx, -1).transpose(0, 2, 1)
        d = _random_directions(rng, count, s.nx)
        Pn = np.eye(s.nx)[None] - np.einsum("nij,njk->nik", np.linalg.pinv(J), J)
        d = np.einsum("nij,nj->ni", Pn, d)
        nrm = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.where(nrm > 1e-9, d / np.maximum(nrm, 1e-300), 0.0)
        dim = max(1, s.nx - s.model.ny)
    else:
        d = _random_directions(rng, count, s.nx)
        dim = s.nx
    lo = np.zeros(count)
    hi = np.full(count, 1e-3)
    active = base_in & (np.linalg.norm(d, axis=1) > 0)
    grow = active.copy()
    while grow.any():
        ins = s.inside(base + hi[:, None] * d, theta)
        move = grow & ins
        lo = np.where(move, hi, lo)
        hi = np.where(move, hi * 4.0, hi)
        grow = move & (hi <= cap)
    unbounded = bool(np.any(active & (hi > cap)))
    if s.ce_ineq is None and s.ce_eq is None and s.level is None:  # the region is X itself: bounded iff X is
        unbounded = unbounded or not (np.isfinite(s.x_lb).all() and np.isfinite(s.x_ub).all())
    hi = np.minimum(hi, cap)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ins = s.inside(base + mid[:, None] * d, theta)
        lo = np.where(active & ins, mid, lo)
        hi = np.where(active & ~ins, mid, hi)
    boundary = rng.uniform(size=count) < boundary_fraction
    frac = np.where(boundary, 1.0, rng.uniform(size=count) ** (1.0 / dim))
    x = base + (lo * frac)[:, None] * d
    keep = base_in
    return _Samples(x[keep], theta[keep], boundary[keep] & (lo[keep] > 0), unbounded, base_in, theta)


# ------------------------------------------------------------------------------------------
# the report


def check_stability(
    problem: PathFollowingProblem,
    *,
    x0: Any = None,
    samples: int = 1000,
    tolerance: float = 1e-6,
    theta_samples: int = 201,
    v_samples: int = 21,
    invariance_samples: int = 24,
    invariance_time: float | None = None,
    rng: np.random.Generator | None = None,
) -> StabilityReport:
    """Check the conditions of Theorem 1 (A1-A7, (i)-(iii)) on ``problem``.

    Parameters
    ----------
    problem
        The path-following problem (build it with ``validate=False`` to report on a problem
        whose path or timing law would be rejected at construction).
    x0
        Initial state for (iii); default: the path's start state x_path(theta_start).
    samples
        Number of samples of the terminal region for (ii) and (i), and of the
        region of interest for the Jacobian bound of A3 (default 1000).
    tolerance
        ``a <= 0`` passes when ``a <= tolerance * (1 + scale)``, the scale stated per row
        (the stage cost for (10)); equations hold when their residual is below it
        (default 1e-6).
    theta_samples, v_samples
        Grid of [theta_start, theta_end) x V for A7 (default 201 x 21), refined locally.
    invariance_samples
        Trajectories simulated from samples of the terminal region for the invariance
        part of (ii) (default 24).
    invariance_time
        Simulated time of each (s); default the horizon T_P = horizon * dt.
    rng
        Source of the samples; default ``numpy.random.default_rng(0)`` (reproducible).

    Returns
    -------
    StabilityReport
        Rows A1, A2, A3/A4 Lipschitz, A3/A4 equilibrium, A5, A6, A7, stabilizable, (i),
        (ii) decrease, (ii) invariance, (iii).
    """
    s = _Setup(problem)
    samples = val.integer("samples", samples)
    tolerance = val.scalar("tolerance", tolerance, positive=True)
    theta_samples = val.integer("theta_samples", theta_samples, minimum=2)
    v_samples = val.integer("v_samples", v_samples, minimum=1)
    invariance_samples = val.integer("invariance_samples", invariance_samples, minimum=0)
    T_inv = problem.horizon * problem.dt if invariance_time is None else val.scalar(
        "invariance_time", invariance_time, positive=True)
    if rng is None:
        rng = np.random.default_rng(0)
    elif not isinstance(rng, np.random.Generator):
        raise ConfigurationError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    rows: list[ConditionRow] = []
    eq = _end_equilibrium(s, tolerance)
    if eq.found:
        s.set_anchor(eq.x)
    w_eq = np.r_[eq.u, eq.v] if eq.found else np.clip(np.r_[problem.u_refv, problem.v_ref], s.w_lb, s.w_ub)
    rows.append(_row_a1(s, eq, tolerance))
    rows.append(_row_a2(s, eq, tolerance))
    rows.append(_row_a3(s, samples, rng))
    rows.append(_row_equilibrium(s, eq))
    rows.append(_row_a5(s, eq, samples, rng, tolerance))
    rows.append(_row_a6(s))
    rows.append(_row_a7(s, theta_samples, v_samples, tolerance))
    lin = None
    if eq.found:
        lin = _linearize(s, eq)
        rows.append(ConditionRow(
            "stabilizable", CheckResult.PASS if lin.stabilizable else CheckResult.FAIL,
            float(min((r for _, r in lin.pbh_ranks), default=lin.size)),
            f"end linearization in (x - x_path(theta), theta - theta_end), {lin.describe()}"
            + ("" if lin.stabilizable else "; no smooth quadratic terminal penalty can satisfy (10) with a "
               "positive definite F here, and design_terminal refuses"),
        ))
    else:
        rows.append(ConditionRow("stabilizable", CheckResult.NOT_CHECKABLE, None, "no end equilibrium to linearize at"))
    smp = _sample_region(s, samples, rng)
    rows.append(_row_i(s, eq, smp, tolerance))
    dec_row, dec = _row_decrease(s, eq, smp, w_eq, tolerance)
    rows.append(dec_row)
    rows.append(_row_invariance(s, dec, w_eq, invariance_samples, T_inv, tolerance, rng))
    rows.append(_row_iii(s, x0))
    settings = {"samples": samples, "tolerance": tolerance, "theta_samples": theta_samples, "v_samples": v_samples,
                "invariance_samples": invariance_samples, "invariance_time": T_inv}
    return StabilityReport(tuple(rows), eq if eq.found else None, settings)


def _region_text(s: _Setup) -> str:
    p = s.problem
    parts = []
    if p.terminal_level is not None:
        parts.append(f"E <= {p.terminal_level:.4g}")
    if p.terminal_constraint is not None:
        parts.append("e(x, theta) <= 0")
    if p.terminal_on_path:
        parts.append("h(x) = r(theta)")
    parts.append("x in X")
    return "{" + ", ".join(parts) + f", theta in [{s.ts:g}, {s.te:g}]}}"


def _row_a1(s: _Setup, eq: EndEquilibrium, tol: float) -> ConditionRow:
    if not eq.found:
        return ConditionRow("A1", CheckResult.NOT_CHECKABLE, None, "no end equilibrium: " + eq.message)
    margin = np.minimum(eq.x - s.x_lb, s.x_ub - eq.x)
    i = int(np.argmin(margin))
    text = "X is a box (closed, connected)"
    if not np.isfinite(s.x_lb).any() and not np.isfinite(s.x_ub).any():
        return ConditionRow("A1", CheckResult.PASS, None, text + ", unbounded: the end state is interior")
    if margin[i] > tol:
        return ConditionRow("A1", CheckResult.PASS, float(margin[i]),
                            f"{text}; the end state x_eq is interior, closest bound: {s.names_x[i]} at distance "
                            f"{margin[i]:.4g}")
    return ConditionRow("A1", CheckResult.FAIL, float(margin[i]),
                        f"{text}; the end state is not interior: {s.names_x[i]} = {eq.x[i]:.6g} on its bound "
                        f"[{s.x_lb[i]:g}, {s.x_ub[i]:g}]", eq.point(s.names_x, s.names_u))


def _row_a2(s: _Setup, eq: EndEquilibrium, tol: float) -> ConditionRow:
    m, tm = s.model, s.problem.timing
    notes = []
    fail = []
    if not (np.isfinite(m.u_lb).all() and np.isfinite(m.u_ub).all()):
        bad = [n for n, a, b in zip(s.names_u, m.u_lb, m.u_ub, strict=True) if not (np.isfinite(a) and np.isfinite(b))]
        fail.append(f"U is not compact (unbounded: {', '.join(bad)})")
    if not eq.found:
        if fail:
            return ConditionRow("A2", CheckResult.FAIL, None, "; ".join(fail))
        return ConditionRow("A2", CheckResult.NOT_CHECKABLE, None, "U, V compact; no end equilibrium: " + eq.message)
    mu = np.minimum(eq.u - m.u_lb, m.u_ub - eq.u)
    mv = min(eq.v - tm.v_min, tm.v_max - eq.v)
    margin = float(min(np.min(mu, initial=np.inf), mv))
    for i, d in enumerate(mu):
        if d <= tol:
            fail.append(f"u_eq: {s.names_u[i]} = {eq.u[i]:.4g} on the boundary of [{m.u_lb[i]:g}, {m.u_ub[i]:g}]")
    if mv <= tol:
        fail.append(f"v_eq = {eq.v:.4g} on the boundary of V = [{tm.v_min:g}, {tm.v_max:g}]")
    if m.c is not None:
        cval = np.asarray(m.c(eq.x, eq.u)).ravel()
        if cval.size and cval.max() >= -tol:
            fail.append(f"the constraint c(x, u) <= 0 is active at the equilibrium (max {cval.max():.3g})")
        notes.append("c(x_eq, u_eq) < 0")
    if fail:
        return ConditionRow("A2", CheckResult.FAIL, margin,
                            "the end equilibrium's inputs must lie in the interior of U and V: " + "; ".join(fail),
                            eq.point(s.names_x, s.names_u))
    return ConditionRow("A2", CheckResult.PASS, margin,
                        f"U, V compact boxes; u_eq = {_fmt_vec(eq.u)}, v_eq = {eq.v:.4g} interior "
                        f"(smallest distance to a bound {margin:.4g})" + (f"; {notes[0]}" if notes else ""))


def _roi(s: _Setup, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the region of interest: a box around the path, inputs in U."""
    th = np.linspace(s.ts, s.te, 101)
    xs = s.path_states(th)
    lo, hi = xs.min(axis=0), xs.max(axis=0)
    pad = 0.2 * (hi - lo) + 0.5
    lo = np.maximum(lo - pad, s.x_lb)
    hi = np.minimum(hi + pad, s.x_ub)
    X = lo + (hi - lo) * rng.uniform(size=(n, s.nx))
    ulo = np.where(np.isfinite(s.w_lb), s.w_lb, -10.0)
    uhi = np.where(np.isfinite(s.w_ub), s.w_ub, 10.0)
    W = ulo + (uhi - ulo) * rng.uniform(size=(n, s.nw))
    return np.column_stack([X, rng.uniform(s.ts, s.te, n)]), W


def _row_a3(s: _Setup, n: int, rng: np.random.Generator) -> ConditionRow:
    x = ca.SX.sym("x", s.nx)
    u = ca.SX.sym("u", s.nu)
    J = ca.Function("J", [x, u], [ca.jacobian(s.model.f(x, u), ca.vertcat(x, u)), s.model.f(x, u)])
    Z, W = _roi(s, n, rng)
    Jv, fv = _cols(J, Z[:, : s.nx], W[:, : s.nu])
    norms = np.linalg.norm(Jv, axis=1)
    if not (np.isfinite(norms).all() and np.isfinite(fv).all()):
        k = int(np.argmax(~np.isfinite(norms) | ~np.isfinite(fv).all(axis=1)))
        where = _where(s.names_x, s.names_u, Z[k, : s.nx], Z[k, -1], W[k, : s.nu])
        return ConditionRow("A3/A4 Lipschitz", CheckResult.FAIL, None,
                            f"f or its Jacobian is not finite at {_fmt_where(where)}", where)
    return ConditionRow("A3/A4 Lipschitz", CheckResult.PASS, float(norms.max()),
                        f"f is a CasADi expression (continuous where finite); its Jacobian [df/dx, df/du] is finite "
                        f"on {n} samples of a box around the path x U, largest Frobenius norm {norms.max():.4g} "
                        "(a local Lipschitz bound; unique solutions, A4, follow)")


def _row_equilibrium(s: _Setup, eq: EndEquilibrium) -> ConditionRow:
    if not eq.found:
        return ConditionRow("A3/A4 equilibrium", CheckResult.FAIL, eq.residual,
                            "the path's end is not an equilibrium for any admissible (u, v): " + eq.message)
    return ConditionRow("A3/A4 equilibrium", CheckResult.PASS, eq.residual,
                        f"the path's end is an equilibrium: x_eq = {_fmt_vec(eq.x)}, u_eq = {_fmt_vec(eq.u)}, "
                        f"v_eq = {eq.v:.4g} at theta_end = {eq.theta:g}; {eq.message}")


def _row_a5(s: _Setup, eq: EndEquilibrium, n: int, rng: np.random.Generator, tol: float) -> ConditionRow:
    p = s.problem
    if p.stage_cost is None:
        eq_min = min(np.linalg.eigvalsh(p.Qm).min(), np.linalg.eigvalsh(p.Rm).min())
        nonneg = eq_min >= -tol
        pd = eq_min > 0
        form = (f"F = y'Qy + w'Rw with Q, R {'positive definite' if pd else 'positive semidefinite' if nonneg else 'indefinite'}"
                f" (smallest eigenvalue {eq_min:.3g})")
    else:
        Z, W = _roi(s, n, rng)
        Lv = _cols(s.L, Z, W)[0].ravel()
        nonneg = bool(np.all(Lv >= -tol))
        pd = nonneg
        form = f"user F >= {Lv.min():.4g} on {n} samples"
    if not nonneg:
        return ConditionRow("A5", CheckResult.FAIL, None, form + ": F takes negative values")
    if not eq.found:
        return ConditionRow("A5", CheckResult.NOT_CHECKABLE, None, form + "; no end equilibrium to evaluate F at")
    Fe = eq.stage_cost
    if abs(Fe) <= tol:
        return ConditionRow("A5", CheckResult.PASS, Fe, form + f"; F vanishes at the end equilibrium (F = {Fe:.3g})"
                            + ("" if pd else "; not positive definite"))
    fix = []
    if p.stage_cost is None:
        du = eq.u - p.u_refv
        dv = eq.v - p.v_ref
        wr = np.r_[du, dv]
        Fu = float(wr[:-1] @ p.Rm[:-1, :-1] @ wr[:-1])
        Fv = float(p.Rm[-1, -1] * dv * dv)
        if abs(dv) > 0:
            fix.append(
                f"R pulls v to v_ref = {p.v_ref:g} while g(theta_end, v) = 0 needs v = {eq.v:.4g} "
                f"(the v-part of F is {Fv:.4g}); v_ref = {eq.v:.4g} would make F vanish there"
            )
        if Fu > tol:
            fix.append(f"u_ref = {_fmt_vec(eq.u)} (the u-part of F is {Fu:.4g}) would remove the input part")
    detail = (form + f"; but F = {Fe:.6g} > 0 at the end equilibrium x_eq = {_fmt_vec(eq.x)}, u_eq = {_fmt_vec(eq.u)}, "
              f"v_eq = {eq.v:.4g}: F is not positive definite about the end, the value function cannot decrease to 0")
    if fix:
        detail += ". " + "; ".join(fix)
    return ConditionRow("A5", CheckResult.FAIL, Fe, detail, eq.point(s.names_x, s.names_u))


def _row_a6(s: _Setup) -> ConditionRow:
    path = s.problem.path
    try:
        tmin = path.check_regular()
    except PathError as exc:
        return ConditionRow("A6", CheckResult.FAIL, None, str(exc))
    th = path.samples(2001)
    xs = s.path_states(th)
    viol = np.maximum(s.x_lb - xs, xs - s.x_ub)
    k, j = np.unravel_index(int(np.argmax(viol)), viol.shape)
    what = "r(theta)" if s.model.output is None else "the path states x_path(theta) (h(x) = r(theta))"
    if viol[k, j] > 0:
        return ConditionRow("A6", CheckResult.FAIL, float(viol[k, j]),
                            f"{what} leaves X: {s.names_x[j]} = {xs[k, j]:.6g} outside [{s.x_lb[j]:g}, {s.x_ub[j]:g}] "
                            f"at theta = {th[k]:.6g}", {"theta": float(th[k])})
    if s.model.output is not None:
        res = np.abs(_cols(s.model.h, xs)[0] - path(th)).max()
        if res > 1e-6:
            return ConditionRow("A6", CheckResult.FAIL, float(res),
                                f"no state on the path found near theta (residual |h(x) - r(theta)| = {res:.3g})")
    return ConditionRow("A6", CheckResult.PASS, tmin,
                        f"regular: |r'(theta)| >= {tmin:.4g} on 2001 samples; {what} inside X; ends at "
                        f"r(theta_end) = {_fmt_vec(s.r_end)} (uniqueness of the closest point is not checked)")


def _row_a7(s: _Setup, nt: int, nv: int, tol: float) -> ConditionRow:
    tm = s.problem.timing
    th = np.linspace(s.ts, s.te, nt + 1)[:-1]
    vs = np.linspace(tm.v_min, tm.v_max, nv)
    T, V = np.meshgrid(th, vs, indexing="ij")
    G = np.asarray(tm(T, V))
    if not np.isfinite(G).all():
        i, j = np.unravel_index(int(np.argmax(~np.isfinite(G))), G.shape)
        return ConditionRow("A7", CheckResult.FAIL, None, f"g is not finite at theta = {T[i, j]:.6g}, v = {V[i, j]:.6g}",
                            {"theta": float(T[i, j]), "v": float(V[i, j])})
    step = (s.te - s.ts) / nt
    t_hi = s.te - step  # the interval is open at theta_end, where g may vanish
    best = (float(G.min()), float(T.flat[int(np.argmin(G))]), float(V.flat[int(np.argmin(G))]))
    dv = (tm.v_max - tm.v_min) / max(nv - 1, 1)

    def fun(a: np.ndarray) -> tuple[float, np.ndarray]:
        gval, jac = s.g_grad(a[0], a[1])
        return float(gval), np.asarray(jac, dtype=float).ravel()

    for k in np.argsort(G, axis=None)[:5]:
        i, j = np.unravel_index(int(k), G.shape)
        bounds = [(max(s.ts, T[i, j] - step), max(min(t_hi, T[i, j] + step), max(s.ts, T[i, j] - step))),
                  (max(tm.v_min, V[i, j] - dv), min(tm.v_max, V[i, j] + dv))]
        res = optimize.minimize(fun, np.array([min(T[i, j], bounds[0][1]), V[i, j]]), jac=True, method="L-BFGS-B",
                                bounds=bounds)
        if np.isfinite(res.fun) and res.fun < best[0]:
            best = (float(res.fun), float(res.x[0]), float(res.x[1]))
    _, J = _cols(s.g_grad, T.reshape(-1, 1), V.reshape(-1, 1))
    lip = float(np.abs(J).max()) if np.isfinite(J).all() else float("inf")
    gmin, tmin, vmin = best
    where = {"theta": tmin, "v": vmin}
    if not gmin > tol:
        return ConditionRow("A7", CheckResult.FAIL, gmin,
                            f"forward motion fails: g(theta, v) = {gmin:.4g} <= {tol:g} at theta = {tmin:.6g}, v = {vmin:.6g}; "
                            f"A7 needs g > 0 on [{s.ts:g}, {s.te:g}) for every v in [{tm.v_min:g}, {tm.v_max:g}]", where)
    if not math.isfinite(lip):
        return ConditionRow("A7", CheckResult.FAIL, None, "the Jacobian of g is not finite on the grid")
    return ConditionRow("A7", CheckResult.PASS, gmin,
                        f"g(theta, v) >= {gmin:.4g} > 0 on a {nt} x {nv} grid of [{s.ts:g}, {t_hi:.4g}] x V refined "
                        f"locally (smallest at theta = {tmin:.4g}, v = {vmin:.4g}); |dg/d(theta, v)| <= {lip:.4g}; "
                        f"V = [{tm.v_min:g}, {tm.v_max:g}] compact", where)


def _row_i(s: _Setup, eq: EndEquilibrium, smp: _Samples, tol: float) -> ConditionRow:
    p = s.problem
    th = np.linspace(s.ts, s.te, 201)
    xs = s.path_states(th)
    viol = s.region_violation(xs, th)
    k = int(np.argmax(viol))
    x_end = eq.x if eq.found else s.path_states(np.array([s.te]))[0]
    E_end = float(s.E(np.r_[x_end, s.te]))
    if p.terminal_cost is None:
        emin = float(np.linalg.eigvalsh(p.Pm).min())
        e_nonneg = emin >= -tol
        e_text = f"E = y'Py with P {'positive semidefinite' if e_nonneg else 'indefinite'} (smallest eigenvalue {emin:.3g})"
    else:
        Ev = _cols(s.E, np.column_stack([smp.x, smp.theta]))[0].ravel() if smp.x.size else np.zeros(0)
        Ep = _cols(s.E, np.column_stack([xs, th]))[0].ravel()
        emin = float(min(Ev.min(initial=np.inf), Ep.min()))
        e_nonneg = emin >= -tol
        e_text = f"user E >= {emin:.4g} on the region's samples and the path"
    region = _region_text(s)
    problems = []
    if viol[k] > tol:
        problems.append(f"the path leaves the terminal region {region} at theta = {th[k]:.6g} "
                        f"(constraint violated by {viol[k]:.4g})")
    if not e_nonneg:
        problems.append(e_text + ": E takes negative values")
    if abs(E_end) > tol:
        problems.append(f"E = {E_end:.4g} != 0 at the end (x_eq, theta_end)")
    if problems:
        where = _where(s.names_x, s.names_u, xs[k], th[k]) if viol[k] > tol else None
        return ConditionRow("(i)", CheckResult.FAIL, float(max(viol[k], -emin, abs(E_end))), "; ".join(problems), where)
    return ConditionRow("(i)", CheckResult.PASS, float(viol[k]),
                        f"terminal region {region} is closed (continuous constraints) and contains the path "
                        f"(largest constraint value on it {viol[k]:.4g}); {e_text}; E = {E_end:.2g} at the end")


def _row_decrease(s: _Setup, eq: EndEquilibrium, smp: _Samples, w_eq: np.ndarray, tol: float
                  ) -> tuple[ConditionRow, dict[str, Any]]:
    path_pts = np.linspace(s.ts, s.te, 51)
    xp = s.path_states(path_pts)
    xe = eq.x if eq.found else s.path_states(np.array([s.te]))[0]
    if smp.unbounded:  # only the path itself (it must lie in any terminal region) and the end
        X = np.vstack([xe[None, :], xp])
        TH = np.r_[s.te, path_pts]
        B = np.zeros(TH.size, dtype=bool)
    else:
        X = np.vstack([xe[None, :], xp, smp.x])
        TH = np.r_[s.te, path_pts, smp.theta]
        B = np.r_[np.zeros(1 + path_pts.size, dtype=bool), smp.boundary]
    inside = s.inside(X, TH, tol=1e-9)  # path points outside the region are (i)'s business
    X, TH, B = X[inside], TH[inside], B[inside]
    phi, W, L = s.decrease(X, TH, w_eq)
    margin = phi - tol * (1.0 + np.abs(L))
    k = int(np.argmax(np.where(np.isfinite(margin), margin, np.inf)))
    info = {"x": X, "theta": TH, "phi": phi, "w": W, "boundary": B}
    where = _where(s.names_x, s.names_u, X[k], TH[k], W[k, : s.nu], W[k, -1])
    n = int(TH.size)
    region = _region_text(s)
    if not np.isfinite(phi[k]):
        return ConditionRow("(ii) decrease", CheckResult.FAIL, None,
                            f"at {_fmt_where(where)} no admissible v keeps theta <= theta_end (or every input violates "
                            "the model's constraints)", where), info
    if margin[k] > 0:
        detail = (f"(10) fails: min over admissible (u, v) of grad E . (f, g) + F = {phi[k]:.6g} > 0 at "
                  f"{_fmt_where(where)} (F = {L[k]:.4g} there)")
        if TH[k] >= s.te - 1e-12:
            detail += "; at theta_end only inputs with g(theta_end, v) <= 0 keep theta in its interval"
        detail += f"; {n} samples of {region}"
        return ConditionRow("(ii) decrease", CheckResult.FAIL, float(phi[k]), detail, where), info
    if smp.unbounded:
        return ConditionRow("(ii) decrease", CheckResult.NOT_CHECKABLE, float(phi[k]),
                            f"the terminal region {region} is unbounded: (10) holds on the path and its end "
                            f"({n} points, worst {phi[k]:.4g}) but cannot be sampled off it; set terminal_level "
                            "or terminal_constraint (design_terminal computes both)", where), info
    # the sample closest to failing relative to its stage cost (the end itself has 0 = 0)
    pos = L > 1e-12
    rel_text = ""
    if pos.any():
        ratio = np.where(pos, phi / np.where(pos, L, 1.0), -np.inf)
        j = int(np.argmax(ratio))
        where = _where(s.names_x, s.names_u, X[j], TH[j], W[j, : s.nu], W[j, -1])
        rel_text = (f"; closest to failing relative to F: grad E . (f, g) = {phi[j] - L[j]:.4g} against F = {L[j]:.4g} "
                    f"(phi/F = {ratio[j]:.3g}) at {_fmt_where(where)}")
    return ConditionRow("(ii) decrease", CheckResult.PASS, float(phi[k]),
                        f"(10) holds on {n} samples of {region} (boundary included): largest min over admissible "
                        f"(u, v) of grad E . (f, g) + F = {phi[k]:.3g}{rel_text}", where), info


def _row_invariance(s: _Setup, dec: dict[str, Any], w_eq: np.ndarray, count: int, T: float, tol: float,
                    rng: np.random.Generator) -> ConditionRow:
    if count == 0:
        return ConditionRow("(ii) invariance", CheckResult.NOT_CHECKABLE, None, "invariance_samples = 0")
    X0, TH0 = dec["x"], dec["theta"]
    if X0.shape[0] == 0:
        return ConditionRow("(ii) invariance", CheckResult.NOT_CHECKABLE, None, "no samples of the terminal region")
    # half from the region's boundary (where leaving is possible), half from anywhere
    finite = np.isfinite(dec["phi"])
    bnd = rng.permutation(np.nonzero(finite & dec["boundary"])[0])[: count // 2]
    rest = rng.permutation(np.setdiff1d(np.nonzero(finite)[0], bnd))[: count - bnd.size]
    pick = np.r_[bnd, rest].astype(int)
    if pick.size == 0:
        return ConditionRow("(ii) invariance", CheckResult.NOT_CHECKABLE, None,
                            "no sample of the terminal region with admissible inputs for (10)")
    Z = np.column_stack([X0[pick], TH0[pick]])
    h = s.problem.dt / (4 * s.problem.substeps)  # the feedback held over steps this short
    steps = max(1, int(math.ceil(T / h)))
    slack = max(10 * tol, _INVARIANCE_RTOL)
    n = Z.shape[0]
    alive = np.ones(n, dtype=bool)
    first_exit: tuple[int, float, np.ndarray, float] | None = None
    E0 = _cols(s.E, Z)[0].ravel()
    Emax_rel = 0.0
    for k in range(steps):
        _, W, _ = s.decrease(Z[:, : s.nx], Z[:, -1], w_eq, step=h)
        k1 = _cols(s.fz, Z, W)[0]
        k2 = _cols(s.fz, Z + 0.5 * h * k1, W)[0]
        k3 = _cols(s.fz, Z + 0.5 * h * k2, W)[0]
        k4 = _cols(s.fz, Z + h * k3, W)[0]
        Z = Z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        viol = s.region_violation(Z[:, : s.nx], Z[:, -1])
        scale = 1.0 + np.abs(_cols(s.E, Z)[0].ravel())
        out = alive & (viol > slack * scale)
        if out.any() and first_exit is None:
            j = int(np.argmax(np.where(out, viol, -np.inf)))
            first_exit = (j, (k + 1) * h, Z[j].copy(), float(viol[j]))
        alive &= ~out
        Ek = _cols(s.E, Z)[0].ravel()
        Emax_rel = max(Emax_rel, float(np.max((Ek - E0) / (1.0 + np.abs(E0)))))
    region = _region_text(s)
    if first_exit is not None:
        j, t, z, vv = first_exit
        where = _where(s.names_x, s.names_u, z[: s.nx], z[-1])
        start = _where(s.names_x, s.names_u, X0[pick][j], TH0[pick][j])
        return ConditionRow("(ii) invariance", CheckResult.FAIL, vv,
                            f"{int((~alive).sum())} of {n} trajectories under the inputs of (10) leave {region}; first from "
                            f"{_fmt_where(start)}, leaving at t = {t:.3g} s by {vv:.3g} at {_fmt_where(where)}", where)
    return ConditionRow("(ii) invariance", CheckResult.PASS, Emax_rel,
                        f"{n} trajectories from samples of {region} under the inputs of (10) (recomputed every "
                        f"{h:.3g} s, theta kept <= theta_end) stay inside (up to {slack:.0e} relative) for {T:.3g} s; "
                        f"largest relative increase of E {Emax_rel:.3g}")


_INVARIANCE_RTOL = 1e-4
"""Relative slack of the invariance simulation: the inputs of (10) are held over short steps
(zero-order hold), so a trajectory started on the boundary may cross it by O(step^2)."""


def _row_iii(s: _Setup, x0: Any) -> ConditionRow:
    from .controller import Controller

    p = s.problem
    if x0 is None:
        xv = s.path_states(np.array([s.ts]))[0]
        origin = f"the path's start state x_path(theta_start) = {_fmt_vec(xv)} (no x0 given)"
    else:
        xv = val.vector("x0", x0, s.nx)
        origin = f"x0 = {_fmt_vec(xv)}"
    try:
        ctrl = Controller(p)
        step = ctrl.step(xv, 0.0)
    except Exception as exc:  # a failed build is a result here, not a crash of the report
        return ConditionRow("(iii)", CheckResult.FAIL, None, f"the OCP at {origin} could not be solved: "
                            f"{type(exc).__name__}: {exc}")
    active = ""
    zN = np.r_[step.x_pred[-1], step.theta_pred[-1]]
    if p.terminal_level is not None:
        active = f"; at the horizon's end E = {float(s.E(zN)):.4g} <= alpha = {p.terminal_level:.4g}"
    if s.ce_ineq is not None or s.ce_eq is not None:
        ce = np.asarray(s.ocp.ce(zN), dtype=float).ravel()  # type: ignore[misc]
        active += f"; terminal rows ce(z_N) = {_fmt_vec(ce)} (<= 0{', equalities = 0' if s.ce_eq is not None else ''})"
    if step.status.ok:
        return ConditionRow("(iii)", CheckResult.PASS, step.cost,
                            f"the OCP is feasible at {origin}: {step.status.value} in {step.iterations} iterations, "
                            f"V_0 = {step.cost:.6g}{active}")
    return ConditionRow("(iii)", CheckResult.FAIL, None,
                        f"the OCP at {origin} was not solved: {step.status.value} ({step.message}) after "
                        f"{step.iterations} iterations{active}", _where(s.names_x, s.names_u, xv, step.theta))


# ------------------------------------------------------------------------------------------
# terminal design


def design_terminal(
    problem: PathFollowingProblem,
    *,
    margin: float = 0.5,
    samples: int = 600,
    tolerance: float = 1e-6,
    safety: float = 0.5,
    alpha_max: float | None = None,
    rng: np.random.Generator | None = None,
) -> PathFollowingProblem:
    """Terminal ingredients for ``problem`` by Theorem 1: a Riccati terminal penalty and its level.

    1. The path's end equilibrium (x_eq, u_eq, theta_end, v_eq) is found and F must vanish
       there (A5).
    2. The dynamics are linearized in xi = (x - x_path(theta), theta - theta_end) and w; the
       linearization must be stabilizable (PBH test), else :class:`NotStabilizableError`.
    3. With the stage cost's second-order expansion (Q, R, N) at the end (the problem's own
       weights, theta's included) the continuous-time algebraic Riccati equation gives P;
       the penalty is E = (1 + margin) xi' P xi. The timing law enters through the theta row
       of the linearization: the paper's closing remark -- choose g and E2(theta) so that (10)
       holds -- is this design when g(theta_end, .) = 0 makes theta_end an equilibrium for
       every v and the theta-mode stable (uncontrollable, but stabilizable).
    4. The level alpha: the largest value (doubling, then bisection on fixed samples) for which
       (10) holds on {E <= alpha} ∩ X with admissible inputs, times ``safety`` (sampling finds
       the edge of that set only roughly), re-checked on three times as many fresh samples;
       it must be at least max E along the path ((i): the path inside the terminal region).

    Parameters
    ----------
    problem
        A path-following problem; its stage cost, bounds, horizon and timing law are kept.
    margin
        E is (1 + margin) times the Riccati solution, so that (10) holds with slack
        ``margin * F`` for the linearization (room for nonlinearity and sampling).
    samples
        Samples of {E <= alpha} per trial level.
    tolerance
        As in :func:`check_stability`.
    safety
        Factor (<= 1) applied to the largest level found (default 0.5), never below the level
        the path needs.
    alpha_max
        Upper end of the level search (default: 1e4 times the level the path needs).
    rng
        Source of the samples (default ``numpy.random.default_rng(1)``).

    Returns
    -------
    PathFollowingProblem
        ``dataclasses.replace(problem, ...)`` with the terminal penalty (``terminal_weight``
        for a path in the state space, ``terminal_cost`` for an output-space path) and
        ``terminal_level`` = alpha.

    Raises
    ------
    NotStabilizableError
        The end linearization is not stabilizable (with the PBH ranks).
    TerminalDesignError
        No end equilibrium, F not vanishing there, the Riccati equation without stabilizing
        solution, or (10) failing on every region that contains the path.
    """
    margin = val.scalar("margin", margin, positive=True)
    samples = val.integer("samples", samples)
    tolerance = val.scalar("tolerance", tolerance, positive=True)
    safety = val.scalar("safety", safety, positive=True)
    if safety > 1:
        raise ConfigurationError(f"safety: expected a factor in (0, 1], got {safety}")
    if rng is None:
        rng = np.random.default_rng(1)
    s = _Setup(problem)
    eq = _end_equilibrium(s, tolerance)
    if not eq.found:
        raise TerminalDesignError(f"the path's end is not an equilibrium (A3): {eq.message}")
    s.set_anchor(eq.x)
    lin = _linearize(s, eq)
    if not lin.stabilizable:
        raise NotStabilizableError(
            f"the linearization at the path's end (x_eq = {_fmt_vec(eq.x)}, u_eq = {_fmt_vec(eq.u)}, "
            f"theta_end = {eq.theta:g}, v_eq = {eq.v:.4g}) is {lin.describe()}; no quadratic terminal penalty "
            "can satisfy (10) there", lin)
    if abs(eq.stage_cost) > tolerance:
        row = _row_a5(s, eq, 10, rng, tolerance)
        raise TerminalDesignError(f"A5 fails, (10) cannot hold at the path's end: {row.detail}")
    Rw = 0.5 * (lin.R + lin.R.T)
    if np.linalg.eigvalsh(Rw).min() <= 0:
        raise TerminalDesignError(
            f"the stage cost's input weight at the end is not positive definite (eigenvalues "
            f"{_fmt_vec(np.linalg.eigvalsh(Rw))}); the Riccati design needs R > 0")
    Qx = 0.5 * (lin.Q + lin.Q.T)
    try:
        P = linalg.solve_continuous_are(lin.A, lin.B, Qx, Rw, s=lin.N)
    except (linalg.LinAlgError, ValueError) as exc:
        raise TerminalDesignError(f"the Riccati equation at the path's end has no stabilizing solution: {exc}") from exc
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(Rw, lin.B.T @ P + lin.N.T)
    cl = np.linalg.eigvals(lin.A - lin.B @ K)
    if not np.all(cl.real < 0) or np.linalg.eigvalsh(P).min() < -1e-9 * max(1.0, np.abs(P).max()):
        raise TerminalDesignError(f"the Riccati solution does not stabilize the linearization (closed-loop "
                                  f"eigenvalues {_fmt_eigs(cl)})")
    w_eq = np.r_[eq.u, eq.v]
    seed = int(rng.integers(2**31))
    cap = None if alpha_max is None else val.scalar("alpha_max", alpha_max, positive=True)
    tried: list[str] = []
    first_fail: tuple[PathFollowingProblem, _Setup, float] | None = None
    for label, PE in _penalty_candidates(lin, P, K, margin):
        candidate, sc = _with_penalty(problem, s, eq, PE)
        found = _level_search(sc, eq, w_eq, samples, tolerance, safety, cap, seed)
        if found[0]:
            alpha = _verified_level(sc, w_eq, found[1], samples, tolerance, seed + 1)
            if alpha is not None:
                return replace(candidate, terminal_level=float(alpha))
            found = (False, found[1], float("nan"), None)
        tried.append(f"{label}: (10) fails at alpha = {found[1]:.4g} (the level the path needs), worst sample "
                     f"{found[2]:.4g} > 0 at {_fmt_where(found[3] or {})}")
        if first_fail is None:
            first_fail = (candidate, sc, found[1])
    assert first_fail is not None
    _, sc, a_need = first_fail
    lo, hi = 0.0, a_need
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        if _level_holds(sc, w_eq, mid, samples, tolerance, seed)[0]:
            lo = mid
        else:
            hi = mid
    raise TerminalDesignError(
        f"no quadratic terminal penalty found whose region {{E <= alpha}} both contains the path ((i)) and "
        f"satisfies (10): with the Riccati penalty (10) holds only up to alpha ~ {lo:.4g} but the path needs "
        f"alpha >= {a_need:.4g}. Tried " + "; ".join(tried) + ". Shorten the path, reduce its curvature near the "
        "end, weaken the weight of theta, or raise the input bounds")


def _penalty_candidates(lin: Linearization, P: np.ndarray, K: np.ndarray, margin: float
                        ) -> list[tuple[str, np.ndarray]]:
    """The Riccati penalty (1 + margin) P, then separable ones gamma P_xx (+) p2 (paper's closing remark).

    E = E1(x - x_path(theta)) + E2(theta) has no cross term, so its sublevel sets are tubes
    centred on the path; p2 is the smallest weight of (theta - theta_end)^2 for which
    A_cl' P_E + P_E A_cl + (1 + margin) Q_cl <= 0 with the Riccati feedback (the linearized
    decrease with slack ``margin`` F), for a few scales gamma.
    """
    out = [("Riccati penalty (1 + margin) P", (1.0 + margin) * P)]
    n1 = P.shape[0]
    if n1 < 2:
        return out
    Acl = lin.A - lin.B @ K
    Qcl = lin.Q - lin.N @ K - K.T @ lin.N.T + K.T @ lin.R @ K
    Qcl = 0.5 * (Qcl + Qcl.T)
    Pxx = P[:-1, :-1]

    def lmax(gamma: float, p2: float) -> float:
        PE = np.zeros((n1, n1))
        PE[:-1, :-1] = gamma * Pxx
        PE[-1, -1] = p2
        M = Acl.T @ PE + PE @ Acl + (1.0 + margin) * Qcl
        return float(np.linalg.eigvalsh(0.5 * (M + M.T)).max())

    top = 1e6 * max(1.0, float(np.abs(P).max()))
    for factor in (1.0, 3.0, 10.0, 100.0):
        gamma = (1.0 + margin) * factor
        res = optimize.minimize_scalar(lambda q, g=gamma: lmax(g, q), bounds=(0.0, top), method="bounded",
                                       options={"xatol": 1e-12 * top})
        if not res.fun <= 0:
            continue
        lo, hi = 0.0, float(res.x)  # lmax is convex in p2: bisect for the smallest feasible p2
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if lmax(gamma, mid) <= 0:
                hi = mid
            else:
                lo = mid
        PE = np.zeros((n1, n1))
        PE[:-1, :-1] = gamma * Pxx
        PE[-1, -1] = hi * (1.0 + 1e-6)
        out.append((f"separable penalty {gamma:.3g} P_xx + {PE[-1, -1]:.4g} (theta - theta_end)^2", PE))
    return out


def _with_penalty(problem: PathFollowingProblem, s: _Setup, eq: EndEquilibrium, PE: np.ndarray
                  ) -> tuple[PathFollowingProblem, _Setup]:
    if problem.model.output is None:
        candidate = replace(problem, terminal_weight=PE, terminal_cost=None, terminal_level=None)
    else:
        candidate = replace(problem, terminal_cost=_quadratic_penalty(s, PE), terminal_weight=None,
                            terminal_level=None)
    sc = _Setup(candidate)
    sc.set_anchor(eq.x)
    return candidate, sc


def _level_holds(sc: _Setup, w_eq: np.ndarray, alpha: float, samples: int, tolerance: float, seed: int
                 ) -> tuple[bool, float, dict[str, float] | None]:
    """Does (10) hold on the samples of {E <= alpha} (and on the path points inside it)?"""
    sc.level = alpha
    path_th = np.linspace(sc.ts, sc.te, 51)
    smp = _sample_region(sc, samples, np.random.default_rng(seed), boundary_fraction=0.5)
    X = np.vstack([sc.path_states(path_th), smp.x])
    TH = np.r_[path_th, smp.theta]
    keep = sc.inside(X, TH, tol=1e-9)
    X, TH = X[keep], TH[keep]
    sc.level = None
    if TH.size == 0:
        return False, float("inf"), None
    phi, _, L = sc.decrease(X, TH, w_eq)
    mrg = phi - tolerance * (1.0 + np.abs(L))
    k = int(np.argmax(np.where(np.isfinite(mrg), mrg, np.inf)))
    return bool(mrg[k] <= 0 and not smp.unbounded), float(phi[k]), _where(sc.names_x, sc.names_u, X[k], TH[k])


def _verified_level(sc: _Setup, w_eq: np.ndarray, alpha: float, samples: int, tolerance: float, seed: int
                    ) -> float | None:
    """Re-check alpha on fresh samples (three times as many), shrinking it while they find a counterexample."""
    th = np.linspace(sc.ts, sc.te, 401)
    xs = sc.path_states(th)
    a_need = max(float(np.max(_cols(sc.E, np.column_stack([xs, th]))[0])) * (1 + 1e-6), 1e-12)
    for k in range(8):
        if _level_holds(sc, w_eq, alpha, 3 * samples, tolerance, seed + k)[0]:
            return alpha
        if alpha <= a_need:
            return None
        alpha = max(a_need, 0.7 * alpha)
    return None


def _level_search(sc: _Setup, eq: EndEquilibrium, w_eq: np.ndarray, samples: int, tolerance: float,
                  safety: float, cap: float | None, seed: int) -> tuple[bool, float, float, dict[str, float] | None]:
    """The largest alpha >= (the level the path needs) with (10) on {E <= alpha}: (ok, alpha, worst, where)."""
    th = np.linspace(sc.ts, sc.te, 401)
    xs = sc.path_states(th)
    a_need = max(float(np.max(_cols(sc.E, np.column_stack([xs, th]))[0])) * (1 + 1e-6), 1e-12)
    ok, worst, where = _level_holds(sc, w_eq, a_need, samples, tolerance, seed)
    if not ok:
        return False, a_need, worst, where
    a_cap = 1e4 * a_need if cap is None else max(cap, a_need)
    lo, hi, a = a_need, None, a_need
    while a < a_cap:
        a = min(4.0 * a, a_cap)
        if _level_holds(sc, w_eq, a, samples, tolerance, seed)[0]:
            lo = a
        else:
            hi = a
            break
    if hi is None:
        return True, lo, worst, where
    while hi / lo > 1.1:  # the edge is known only up to sampling; safety shrinks it anyway
        mid = math.sqrt(lo * hi)
        if _level_holds(sc, w_eq, mid, samples, tolerance, seed)[0]:
            lo = mid
        else:
            hi = mid
    return True, max(a_need, safety * lo), worst, where


def _quadratic_penalty(s: _Setup, P: np.ndarray) -> Any:
    te = s.te
    x_anchor = s.x_anchor.copy()
    h_anchor = s.h_anchor.copy()
    Hp = s.H_pinv.copy()
    r = s.problem.path.r
    Pm = ca.DM(P)

    def E(x: Any, theta: Any) -> Any:
        xp = ca.DM(x_anchor) + ca.mtimes(ca.DM(Hp), r(theta) - ca.DM(h_anchor))
        xi = ca.vertcat(x - xp, theta - te)
        return ca.bilin(Pm, xi, xi)

    return E


# ------------------------------------------------------------------------------------------
# closed-loop certificate


def value_certificate(
    cost: np.ndarray,
    stage_cost: np.ndarray,
    *,
    t: np.ndarray | None = None,
    terminal_active: np.ndarray | None = None,
    rtol: float = 1e-3,
    atol: float = 1e-6,
) -> dict[str, Any]:
    """Check V_{k+1} - V_k <= -l_k on a closed loop (l_k: the stage cost over the applied interval).

    Step k satisfies it when ``V_{k+1} - V_k + l_k <= rtol * V_k + atol``. The paper's theorem is
    for exact continuous-time predictions; on a sampled closed loop the RK4 prediction vs the
    plant, the solver's tolerance and the re-projection of theta (8a) cause small violations,
    which the tolerance absorbs. Steps with a failed solve (V NaN) are not counted.

    Returns
    -------
    dict
        ``steps_checked``, ``satisfied``, ``fraction``, ``worst_violation`` (largest
        V_{k+1} - V_k + l_k), ``worst_relative`` (divided by V_k), ``worst_step``,
        ``worst_time``, ``rtol``, ``atol``, ``terminal_active_steps`` (steps whose
        prediction ends on the terminal constraint's boundary, or ``None``).
    """
    V = np.asarray(cost, dtype=float).ravel()
    ell = np.asarray(stage_cost, dtype=float).ravel()
    rtol = val.scalar("rtol", rtol, nonnegative=True)
    atol = val.scalar("atol", atol, nonnegative=True)
    out: dict[str, Any] = {"rtol": rtol, "atol": atol}
    if V.size != ell.size:
        raise ConfigurationError(f"stage_cost: expected {V.size} entries (one per step), got {ell.size}")
    if V.size >= 2:
        viol = V[1:] - V[:-1] + ell[:-1]
        ok = np.isfinite(viol)
        thr = rtol * np.abs(V[:-1]) + atol
        sat = ok & (viol <= thr)
        n = int(ok.sum())
        out["steps_checked"] = n
        out["satisfied"] = int(sat.sum())
        out["fraction"] = float(sat.sum() / n) if n else None
        if n:
            vv = np.where(ok, viol, -np.inf)
            k = int(np.argmax(vv))
            out["worst_violation"] = float(vv[k])
            out["worst_relative"] = float(vv[k] / max(abs(V[k]), 1e-300))
            out["worst_step"] = k
            out["worst_time"] = float(t[k]) if t is not None and len(t) > k else None
        else:
            out.update(worst_violation=None, worst_relative=None, worst_step=None, worst_time=None)
    else:
        out.update(steps_checked=0, satisfied=0, fraction=None, worst_violation=None, worst_relative=None,
                   worst_step=None, worst_time=None)
    if terminal_active is None or np.asarray(terminal_active).size == 0:
        out["terminal_active_steps"] = None
    else:
        out["terminal_active_steps"] = int(np.asarray(terminal_active, dtype=bool).sum())
    return out
