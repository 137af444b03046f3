""":func:`design_terminal`: a Riccati terminal penalty and the largest level on which (10) holds.

The candidates are the Riccati penalty and separable ones (the paper's closing remark); the
level alpha of {E <= alpha} is searched by doubling and bisection on samples and re-checked
on fresh ones.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.analysis.stability._helpers import _cols, _fmt_eigs, _fmt_vec, _fmt_where, _where
from mpfc.analysis.stability._setup import _Setup
from mpfc.analysis.stability.assumptions import _row_a5
from mpfc.analysis.stability.equilibrium import (
    EndEquilibrium,
    Linearization,
    NotStabilizableError,
    TerminalDesignError,
    _end_equilibrium,
    _linearize,
)
from mpfc.analysis.stability.sampling import _sample_region
from mpfc.errors import ConfigurationError
from mpfc.problem.problems import PathFollowingProblem

__all__ = ["design_terminal"]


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
    cap = None if alpha_max is None else val.scalar("alpha_max", alpha_max, positive=True)
    if rng is None:
        rng = np.random.default_rng(1)
    s = _Setup(problem)
    eq, lin = _end_linearization(s, tolerance, rng)
    P, K = _riccati(lin)
    w_eq = np.r_[eq.u, eq.v]
    seed = int(rng.integers(2**31))
    tried: list[str] = []
    first_fail: tuple[_Setup, float] | None = None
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
            first_fail = (sc, found[1])
    assert first_fail is not None
    raise _no_penalty_error(*first_fail, w_eq, samples, tolerance, seed, tried)


def _end_linearization(s: _Setup, tolerance: float, rng: np.random.Generator) -> tuple[EndEquilibrium, Linearization]:
    """Steps 1 and 2: the path's end equilibrium (A3, A5) and the stabilizable linearization there."""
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
    return eq, lin


def _riccati(lin: Linearization) -> tuple[np.ndarray, np.ndarray]:
    """Step 3: the stabilizing solution P of the continuous-time Riccati equation and its gain K."""
    from scipy import linalg  # imported here so that `import mpfc` stays light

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
    return P, K


def _no_penalty_error(sc: _Setup, a_need: float, w_eq: np.ndarray, samples: int, tolerance: float, seed: int,
                      tried: list[str]) -> TerminalDesignError:
    """The error when no candidate works: the level up to which (10) holds with the first one (bisection) against the need."""
    lo, hi = 0.0, a_need
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        if _level_holds(sc, w_eq, mid, samples, tolerance, seed)[0]:
            lo = mid
        else:
            hi = mid
    return TerminalDesignError(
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
    from scipy import optimize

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
