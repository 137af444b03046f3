"""The active-set real-time iteration (``rti`` with a CasADi QP plugin, HPIPM by default)."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from mpfc.ocp.transcription import Transcription
from mpfc.solvers.base import Backend, SolveOutput, compiled_functions
from mpfc.solvers.qp import gauss_newton_hessian, qp_options, qp_plugin
from mpfc.solvers.stagewise import SQP_FUNCTIONS, stagewise_sqp, stagewise_sqp_supported
from mpfc.solvers.status import SolverStatus, hpipm_status

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.solvers.options import SolverOptions

__all__ = ["ActiveSetRtiBackend"]


@dataclass(frozen=True, eq=False)
class _ActiveSetQP:
    """The QP at a linearization point, solved on a guessed active set as an affine function of
    the displacement e of the initial state: dx(e) = dx[:, 0] + dx[:, 1:] e (likewise the
    multipliers)."""

    x: np.ndarray  # the linearization point (its z0 the predicted initial state)
    H: Any  # Gauss-Newton Hessian, gradient and constraint Jacobian of the QP (CasADi DMs)
    grad: Any
    A: Any
    gv: np.ndarray  # the constraint rows' values at x
    f: float  # the cost at x
    side: np.ndarray  # the active set: -1 lower bound, +1 upper bound, 0 free, per variable
    rows: np.ndarray  # ... and per constraint row
    dx: np.ndarray  # (n, 1 + nz): the solution on that active set and its sensitivity to e
    lam_a: np.ndarray  # (m, 1 + nz): the row multipliers, likewise
    lam_x: np.ndarray  # (n, 1 + nz): the bound multipliers, likewise
    lb: np.ndarray  # the step's bounds lbx - x, ubx - x at the prediction
    ub: np.ndarray
    predictor: bool = False  # the active set is optimal at e = 0: the predictor may be tried
    q: np.ndarray | None = None  # the per-interval parameters it was prepared for
    lam_g: np.ndarray | None = None  # the multipliers given with the warm start
    lam_x0: np.ndarray | None = None
    seconds: float = 0.0  # the preparation's wall time


def _linearization(tr: Transcription, options: SolverOptions) -> ca.Function:
    """``(x, p, lam_g) -> (H, grad f, A, g, f)`` at a point: the Gauss-Newton Hessian of the
    least-squares residual, or (``rti.hessian = "exact"``) the Lagrangian's Hessian. The exact
    one is built from per-stage functions called in maps (:func:`~mpfc.solvers.stagewise.stagewise_sqp`)
    where the transcription allows it: the whole horizon's Hessian as straight-line code had not
    compiled after 300 s at N = 50, the stage-wise one does not grow with N."""
    x, p = tr.nlp["x"], tr.nlp["p"]
    f, g = tr.nlp["f"], tr.nlp["g"]
    hess = gauss_newton_hessian(tr, options)
    if hess is None and stagewise_sqp_supported(tr, exact=True):
        fns = dict(zip(SQP_FUNCTIONS, stagewise_sqp(tr, exact=True), strict=True))
        X, P, L = ca.MX.sym("x", x.numel()), ca.MX.sym("p", p.numel()), ca.MX.sym("lam_g", tr.n_constraints)
        jac = fns["nlp_jac_fg"](x=X, p=P)
        H = fns["mpfc_sqp_hess"](x=X, p=P, lam_f=1.0, lam_g=L)["hess_gamma_x_x"]
        return ca.Function("mpfc_rti_lin", [X, P, L], [H, jac["grad_f_x"], jac["jac_g_x"], jac["g"], jac["f"]])
    lam = ca.SX.sym("lam_g", tr.n_constraints)
    Hs = hess(x, p, 1.0, lam) if hess is not None else ca.hessian(f + ca.dot(lam, g), x)[0]
    return ca.Function("mpfc_rti_lin", [x, p, lam], [Hs, ca.gradient(f, x), ca.jacobian(g, x), g, f])


class ActiveSetRtiBackend(Backend):
    """Real-time iteration: preparation at the shifted plan, then a fast feedback phase.

    *Preparation* (needs no measurement): one compiled CasADi call linearizes at the shifted
    previous plan (Gauss-Newton Hessian, gradient, constraint Jacobian) and solves the QP's
    KKT system on a guessed active set — the previous one, shifted by a stage — for the
    predicted initial state and for its sensitivity, which gives the QP's solution as an
    affine function dx(e) = dx0 + M e of the displacement e = measured - predicted (x, theta).
    If that guess is not optimal for e = 0, HPIPM solves the QP and supplies the active set.

    *Feedback*: evaluate dx(e) and check every bound and multiplier sign (the QP's
    optimality conditions on that active set). Where the check holds, dx(e) *is* the QP's
    solution (a parametric QP on a fixed active set); where it fails, HPIPM solves the QP
    with the measured state. Both count as the feedback phase.
    With ``rti.iterations`` > 1 further full iterations follow while the step is larger
    than ``rti.tolerance``.
    """

    name = "rti"
    layout = "bounds"
    TOL = 1e-9  # feasibility and multiplier-sign tolerance of the predictor's check
    ACTIVE = 1e-7  # a QP solution this close to a bound (relative) counts as active there

    def __init__(self, tr: Transcription, options: SolverOptions) -> None:
        super().__init__(tr, options)
        x, p = tr.nlp["x"], tr.nlp["p"]
        n, m, nz = tr.n_variables, tr.n_constraints, tr.ocp.nz
        lin = _linearization(tr, options)
        # the KKT system on an active set given by masks, with a fixed sparsity pattern
        X, Pm, Lg = ca.MX.sym("x", n), ca.MX.sym("p", p.numel()), ca.MX.sym("lam_g", m)
        fx, xfix = ca.MX.sym("fixed", n), ca.MX.sym("x_fixed", n)
        ra, rs = ca.MX.sym("row_active", m), ca.MX.sym("row_upper", m)
        Hm, gm, Am, gvm, fm = lin(X, Pm, Lg)
        Df, Dr = ca.diag(1 - fx), ca.diag(ra)
        K = ca.vertcat(
            ca.horzcat(ca.mtimes(Df, Hm) + ca.diag(fx), ca.mtimes(ca.mtimes(Df, Am.T), Dr)),
            ca.horzcat(ca.mtimes(Dr, Am), -(ca.MX.eye(m) - Dr)),
        )
        lbg = ca.DM(np.where(np.isfinite(tr.lbg), tr.lbg, 0.0))
        ubg = ca.DM(np.where(np.isfinite(tr.ubg), tr.ubg, 0.0))
        target = rs * (ubg - gvm) + (1 - rs) * (lbg - gvm)
        Re = np.zeros((n + m, nz))
        Re[tr.z_index[0], np.arange(nz)] = 1.0
        sol = ca.solve(K, ca.horzcat(ca.vertcat((1 - fx) * (-gm) + fx * xfix, ra * target), ca.DM(Re)), "qr")
        dxs, lams = sol[:n, :], sol[n:, :]
        lamx = -(ca.mtimes(Hm, dxs) + ca.horzcat(gm, ca.DM.zeros(n, nz)) + ca.mtimes(Am.T, lams))
        lamx = ca.mtimes(ca.diag(fx), lamx)
        kkt = ca.Function(
            "mpfc_rti_kkt", [X, Pm, Lg, fx, xfix, ra, rs], [Hm, gm, Am, gvm, fm, dxs, lams, lamx],
            ["x", "p", "lam_g", "fixed", "x_fixed", "row_active", "row_upper"],
            ["H", "grad", "A", "g", "f", "dx", "lam_g_qp", "lam_x_qp"],
        )
        cost = ca.Function("mpfc_rti_cost", [x, p], [tr.nlp["f"]], ["x", "p"], ["f"])  # the value of a returned plan
        (self._kkt, self._cost), self.build = compiled_functions((kkt, cost), options)
        self._qp_sparsity = {"h": lin.sparsity_out(0), "a": lin.sparsity_out(2)}
        self._qp = ca.conic("mpfc_rti_qp", qp_plugin(options), self._qp_sparsity, qp_options(tr, options))
        self._z0 = tr.z_index[0]
        self._eq = np.asarray(tr.lbg == tr.ubg)
        self._active: tuple[np.ndarray, np.ndarray] | None = None  # (bound side per variable, row side)
        self._lp: _ActiveSetQP | None = None
        self.predictor_hits = 0
        self.predictor_misses = 0

    @property
    def active_set(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The active set guessed for the next preparation (bound side per variable and per row:
        -1 lower, +1 upper, 0 free), or None at the start of a closed loop."""
        return None if self._active is None else (self._active[0].copy(), self._active[1].copy())

    # -- active sets ------------------------------------------------------------------------
    def _sides(self, dx: np.ndarray, lb: np.ndarray, ub: np.ndarray, A: Any, gv: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Active bounds (-1 lower, +1 upper, 0 free) and rows of a QP solution ``dx``."""
        t = self.ACTIVE
        side = np.zeros(dx.size)
        side[np.isfinite(lb) & (dx - lb <= t * (1 + np.abs(lb)))] = -1
        side[np.isfinite(ub) & (ub - dx <= t * (1 + np.abs(ub)))] = 1
        side[self._z0] = 0
        r = np.asarray(ca.mtimes(A, ca.DM(dx))).ravel()
        glb, gub = self.tr.lbg - gv, self.tr.ubg - gv
        rows = np.zeros(r.size)
        rows[np.isfinite(glb) & (r - glb <= t * (1 + np.abs(glb)))] = -1
        rows[np.isfinite(gub) & (gub - r <= t * (1 + np.abs(gub)))] = 1
        rows[self._eq] = 0
        return side, rows

    def _shift_sides(self, side: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The active set guessed for the next step: stage k takes stage k+1's, except at the tail.

        Bounds that hold only at the horizon's end (theta reaching theta_end at the last
        node, as the plan approaches the path's end asymptotically) stay at the end instead
        of being shifted into stage N-1.
        """
        tr = self.tr
        z, w = tr.unpack(side)
        z_new = np.vstack([z[1:-1], z[-2:]]) if len(z) > 2 else z.copy()
        w_new = np.vstack([w[1:], w[-1:]])
        new_side = tr.pack(z_new, w_new)
        new_rows = rows.copy()
        st = tr.stage_rows
        for k in range(tr.horizon):
            if st[k].size == st[k + 1].size:
                new_rows[st[k]] = rows[st[k + 1]]
        return new_side, new_rows

    def _solve_kkt(self, xg: np.ndarray, params: np.ndarray, lam_g: np.ndarray,
                   side: np.ndarray, rows: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> _ActiveSetQP:
        fixed = (side != 0).astype(float)
        fixed[self._z0] = 1.0
        x_fixed = np.where(side < 0, lb, np.where(side > 0, ub, 0.0))
        x_fixed[self._z0] = 0.0
        row_active = ((rows != 0) | self._eq).astype(float)
        H, grad, A, gv, f, dx, lam_a, lam_x = self._kkt(xg, params, lam_g, fixed, x_fixed, row_active,
                                                        (rows > 0).astype(float))
        return _ActiveSetQP(x=xg, H=H, grad=grad, A=A, gv=np.asarray(gv).ravel(), f=float(f), side=side, rows=rows,
                            dx=np.asarray(dx), lam_a=np.asarray(lam_a), lam_x=np.asarray(lam_x), lb=lb, ub=ub)

    def _check(self, lp: _ActiveSetQP, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The KKT solution at displacement ``e`` if it satisfies the QP's optimality conditions."""
        if not np.isfinite(lp.dx).all():
            return None
        t = self.TOL
        dx = lp.dx[:, 0] + lp.dx[:, 1:] @ e
        free = lp.side == 0
        free[self._z0] = False
        lb, ub = lp.lb, lp.ub
        if np.any(dx[free] < lb[free] - t) or np.any(dx[free] > ub[free] + t):
            return None
        lam_x = lp.lam_x[:, 0] + lp.lam_x[:, 1:] @ e
        if np.any(lam_x[lp.side < 0] > t) or np.any(lam_x[lp.side > 0] < -t):
            return None
        lam_a = lp.lam_a[:, 0] + lp.lam_a[:, 1:] @ e
        if not self._eq.all():
            r = np.asarray(ca.mtimes(lp.A, ca.DM(dx))).ravel()
            glb, gub = self.tr.lbg - lp.gv, self.tr.ubg - lp.gv
            ineq = ~self._eq
            if np.any((r < glb - t)[ineq]) or np.any((r > gub + t)[ineq]):
                return None
            if np.any(lam_a[lp.rows < 0] > t) or np.any(lam_a[lp.rows > 0] < -t):
                return None
        return dx, lam_x, lam_a

    def _hpipm(self, lp: _ActiveSetQP, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        gv = lp.gv
        sol = self._qp(h=lp.H, g=lp.grad, a=lp.A, lba=self.tr.lbg - gv, uba=self.tr.ubg - gv, lbx=lb, ubx=ub)
        dx = np.asarray(sol["x"]).ravel()
        ok = bool(self._qp.stats().get("success", False)) and np.isfinite(dx).all()
        return dx, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_a"]).ravel(), ok

    # -- the two phases ---------------------------------------------------------------------
    def _linearize(self, x_guess: np.ndarray, params: np.ndarray, lam_g: np.ndarray | None) -> _ActiveSetQP:
        """Linearize at ``x_guess`` (its z0 is the predicted initial state); set up the predictor.

        ``params`` supplies the per-interval parameters; its initial state is ignored.
        """
        tr = self.tr
        lg = np.zeros(tr.n_constraints) if lam_g is None else lam_g
        pred = params.copy()
        pred[: tr.ocp.nz] = x_guess[self._z0]
        lbx, ubx = tr.bounds(pred)
        lb, ub = lbx - x_guess, ubx - x_guess
        n, m = tr.n_variables, tr.n_constraints
        side, rows = self._active if self._active is not None else (np.zeros(n), np.zeros(m))
        lp = self._solve_kkt(x_guess, params, lg, side, rows, lb, ub)
        zero = np.zeros(tr.ocp.nz)
        if self._check(lp, zero) is not None:
            return replace(lp, predictor=True)
        dx, _, _, ok = self._hpipm(lp, lb, ub)
        if ok:
            side, rows = self._sides(dx, lb, ub, lp.A, lp.gv)
            lp = self._solve_kkt(x_guess, params, lg, side, rows, lb, ub)
        return replace(lp, predictor=self._check(lp, zero) is not None)

    def _qp_feedback(self, lp: _ActiveSetQP, params: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, SolverStatus, str]:
        """The QP's solution at the prepared linearization for the measured initial state."""
        tr = self.tr
        e = params[: tr.ocp.nz] - lp.x[self._z0]
        hit = self._check(lp, e) if lp.predictor else None
        if hit is not None:
            self.predictor_hits += 1
            dx, lam_x, lam_a = hit
            self._active = self._shift_sides(lp.side, lp.rows)
            return lp.x + dx, lam_x, lam_a, SolverStatus.SUCCESS, "predictor (active set unchanged)"
        self.predictor_misses += 1
        lbx, ubx = tr.bounds(params)
        lb, ub = lbx - lp.x, ubx - lp.x
        dx, lam_x, lam_a, ok = self._hpipm(lp, lb, ub)
        if ok:
            self._active = self._shift_sides(*self._sides(dx, lb, ub, lp.A, lp.gv))
            return lp.x + dx, lam_x, lam_a, SolverStatus.SUCCESS, "qp (active set changed)"
        status, text = hpipm_status(self._qp.stats().get("return_status"))
        if status.ok:  # HPIPM said success but the step is not finite
            status, text = SolverStatus.NUMERICAL_ERROR, f"{text}; non-finite QP step"
        return lp.x + dx, lam_x, lam_a, status, f"qp failed: {text}"

    def prepare(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """Linearize at the shifted plan ``x0`` (z0 the predicted state) and set up the predictor."""
        t0 = time.perf_counter()
        exact = self.options.rti.hessian == "exact"
        lp = self._linearize(x0, params, lam_g if exact else None)
        self._lp = replace(lp, q=params[self.tr.ocp.nz:].copy(), lam_g=lam_g, lam_x0=lam_x,
                           seconds=time.perf_counter() - t0)

    def feedback(self, params: np.ndarray) -> SolveOutput:
        """The predictor (or HPIPM) for the measured initial state in ``params``; with
        ``rti.iterations`` > 1 further iterations (after the measurement) while the step is large."""
        lp = self._lp
        if lp is None or lp.lam_g is None or lp.lam_x0 is None or lp.q is None:
            raise RuntimeError("ActiveSetRtiBackend.feedback: call prepare() first")
        t0 = time.perf_counter()
        exact = self.options.rti.hessian == "exact"
        lam_g, lam_x = lp.lam_g, lp.lam_x0
        if not np.array_equal(lp.q, params[self.tr.ocp.nz:]):  # per-interval parameters other than predicted
            lp = self._linearize(lp.x, params, lam_g if exact else None)
        iterations = 0
        xk = lp.x
        status, message = SolverStatus.SUCCESS, "qp"
        for _ in range(self.options.rti.iterations):
            if iterations > 0:
                lp = self._linearize(self._fix_initial(xk, params), params, lam_g if exact else None)
            x_new, lam_x, lam_g, status, message = self._qp_feedback(lp, params)
            iterations += 1
            step = float(np.max(np.abs(x_new - xk), initial=0.0))
            xk = x_new
            if not status.ok or step <= self.options.rti.tolerance:
                break
        f = float(self._cost(xk, params)) if status.ok else float("nan")
        self._lp = None
        feedback = time.perf_counter() - t0
        return SolveOutput(x=xk, lam_x=lam_x, lam_g=lam_g, f=f, status=status, iterations=iterations,
                           message=message, solve_time=lp.seconds + feedback, feedback_time=feedback)

    def solve(self, x0: np.ndarray, params: np.ndarray, lam_x: np.ndarray, lam_g: np.ndarray) -> SolveOutput:
        """:meth:`prepare` at ``x0`` then :meth:`feedback` for ``params``."""
        self.prepare(x0, params, lam_x, lam_g)
        return self.feedback(params)

    def solve_first(self, x0: np.ndarray, params: np.ndarray, *, capped: bool = False) -> SolveOutput:
        """The cold IPOPT solve; a new closed loop also forgets the previous loop's active set."""
        self._active = None
        self._lp = None
        return super().solve_first(x0, params, capped=capped)
