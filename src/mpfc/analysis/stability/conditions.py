"""The rows of conditions (i)-(iii) of Theorem 1 (internal to :func:`~mpfc.analysis.stability.check_stability`).

(i) the terminal region is closed, contains the path and E >= 0 vanishes at the end;
(ii) the decrease condition (10) on samples of the region, and its invariance under the
inputs of (10) (short simulations); (iii) the OCP is feasible at the initial state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.analysis.stability._helpers import _cols, _fmt_vec, _fmt_where, _where
from mpfc.analysis.stability._setup import _Setup
from mpfc.analysis.stability.equilibrium import EndEquilibrium
from mpfc.analysis.stability.report import CheckResult, ConditionRow
from mpfc.analysis.stability.sampling import _Samples

__all__: list[str] = []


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
    from mpfc.control.controller import Controller
    from mpfc.solvers import SolverOptions

    p = s.problem
    if x0 is None:
        xv = s.path_states(np.array([s.ts]))[0]
        origin = f"the path's start state x_path(theta_start) = {_fmt_vec(xv)} (no x0 given)"
    else:
        xv = val.vector("x0", x0, s.nx)
        origin = f"x0 = {_fmt_vec(xv)}"
    try:
        ctrl = Controller(p, options=SolverOptions(backend="ipopt"))  # the OCP itself, solved to convergence by IPOPT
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
