"""The path's end equilibrium, the linearization there and its stabilizability (PBH test).

:func:`end_equilibrium` finds the admissible equilibrium (x_eq, u_eq, theta_end, v_eq) with
the smallest stage cost; :func:`linearize_end` linearizes the path-following dynamics there
in xi = (x - x_path(theta), theta - theta_end) and runs the PBH rank test. The errors raised
when the end is not an equilibrium (:class:`TerminalDesignError`) or not stabilizable
(:class:`NotStabilizableError`) live here too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from mpfc.analysis.stability._helpers import _fmt_complex, _fmt_eigs, _where
from mpfc.analysis.stability._setup import _Setup
from mpfc.errors import ConfigurationError
from mpfc.problem.problems import PathFollowingProblem

__all__ = [
    "EndEquilibrium",
    "Linearization",
    "NotStabilizableError",
    "TerminalDesignError",
    "end_equilibrium",
    "linearize_end",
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
    opts: dict[str, Any] = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-12,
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
"""Singular values below this times max(1, ``|[A, B]|``) count as zero in the rank tests."""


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
