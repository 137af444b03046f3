"""The rows of assumptions A1-A7 of Theorem 1 (internal to :func:`~mpfc.analysis.stability.check_stability`).

A1 (X closed, end interior), A2 (U, V compact, end inputs interior), A3/A4 (f locally
Lipschitz; the path's end an equilibrium), A5 (F positive definite about the end), A6 (a
regular path inside X) and A7 (forward motion of the timing law).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from mpfc.analysis.stability._helpers import _cols, _fmt_vec, _fmt_where, _where
from mpfc.analysis.stability._setup import _Setup
from mpfc.analysis.stability.equilibrium import EndEquilibrium
from mpfc.analysis.stability.report import CheckResult, ConditionRow
from mpfc.analysis.stability.sampling import _roi
from mpfc.errors import PathError

__all__: list[str] = []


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

    from scipy import optimize  # imported here so that `import mpfc` stays light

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
