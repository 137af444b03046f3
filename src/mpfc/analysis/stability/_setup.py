"""The compiled pieces of one problem (internal): :class:`_Setup`.

CasADi functions on the augmented state z = (x, theta) and input w = (u, v): the dynamics,
the stage cost F, the terminal penalty E, the terminal set's constraints; the states on the
path x_path(theta); membership of the terminal region; and the minimum over admissible
inputs of the decrease condition (10), grad E . (f, g) + F, on a batch of points.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from mpfc.analysis.stability._helpers import _cols
from mpfc.errors import ConfigurationError
from mpfc.problem.problems import PathFollowingProblem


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
