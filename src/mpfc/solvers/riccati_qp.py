# The symbolic code below reuses one builder for SX and MX expressions and indexes optional
# model functions checked in check_supported; CasADi's stubs type SX and MX apart.
# mypy: disable-error-code="assignment,misc,list-item,call-overload,return-value"
"""A Gauss-Newton SQP iteration whose QP is solved by a Riccati interior point, as one Function.

The per-step OCP in the ``"bounds"`` layout has, after linearization at a guess
``(z_k, w_k)``, the QP of an optimal control problem with stage variables ``y_k = (dz_k, dw_k)``::

    min   sum_k 1/2 y_k' H_k y_k + h_k' y_k  (+ terminal 1/2 dz_N' H_N dz_N + h_N' dz_N)
    s.t.  dz_{k+1} = A_k dz_k + B_k dw_k + b_k,   dz_0 = z_init - z_0,
          lb_k <= y_k + (z_k, w_k) <= ub_k,       c_k + C_k y_k <= c_ub (and >= c_lb)

with ``H_k = 2 J_k' J_k`` from the least-squares residual (Gauss-Newton). This module solves
it by Mehrotra's predictor-corrector interior point, each Newton system by a Riccati recursion
over the stages (factorized once per iteration, used for both the predictor and the
corrector), so that one iteration costs O(N) small dense operations. One interior-point
iteration is a single SX function (per-stage functions expanded over the stages, the
sparsity of A, B, H and C kept); an SQP iteration — the QP, up to ``ipm_iterations``
interior-point iterations (a CasADi Switch skips the rest once the QP is solved), the update
of the guess and the linearization at the new point — is one MX Function, generated as C and
compiled: one call from Python per SQP iteration. The interior point can start from an
earlier QP's slacks and multipliers (the previous SQP iteration's, or the previous step's
shifted by a stage).

Inequalities are written per stage as ``G_k y_k <= g_k`` with ``G_k = [I; -I; C_k; -C_k]``;
rows with an infinite bound are masked out (mask 0: slack 1, multiplier 0, no contribution).
The terminal stage is padded to the shape of the others (a dummy input with zero weight,
masked), so that all stage arrays have ``N + 1`` columns.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import _validate as val
from ..errors import ConfigurationError
from ..transcription import Transcription

__all__ = ["RiccatiSQP", "build_sqp_iteration", "check_supported"]

TAU = 0.995  # fraction to the boundary
SLACK_MIN = 1e-2  # initial slacks are at least this
MU0 = 1e-2  # initial multipliers are MU0 / slack
WARM_PUSH = 1e-3  # a warm-started slack or multiplier is at least this
MU_FLOOR = 1e-9  # the centering target never goes below this (see below)
QP_MU_STOP = 2e-9  # the interior point stops when the mean complementarity is below this
QP_RESIDUAL_STOP = 1e-12  # ... and this fraction of the initial residuals is left
FIRST_BLOCK = 12  # interior-point iterations called one by one; the rest run as one block
# Why a floor: at an active bound the barrier weight lam/s grows like lam^2/mu; in the Riccati
# recursion P = Q + A'PA - S'R^-1 S it cancels against itself, with an error of about
# eps * lam^2 / mu. At mu = 1e-13 (lam ~ 300 on the robot's theta bound) that error is O(100)
# and the QP's solution is no longer a descent direction; at mu >= 1e-9 it is below 1e-2
# against P's entries of 1e2-1e5, and the constraints hold to s = mu / lam.


@dataclass(frozen=True, eq=False)
class RiccatiSQP:
    """The functions of the Gauss-Newton SQP (compile them with :func:`~mpfc.codegen.build_function`).

    ``first(x, p, m) -> (data, info)``
        The QP data at guess ``x`` (transcription layout; ``p`` the parameters), packed:
        the nonzeros of ``H, h, C, c, A, B, b`` per stage; ``info = (f, infeas, pr, du)``:
        the cost, the l1 infeasibility, the largest constraint violation and, for the
        stage-form multipliers ``m`` (as ``iterate`` returns them), the largest entry of
        the Lagrangian's gradient.
    ``iterate(x, p, data, ipm_start, warm) -> (x_next, m, lam_x, lam_g, info, data_next, ipm_state)``
        Solves the QP by at most ``ipm_iterations`` Mehrotra interior-point iterations
        (cold for ``warm = 0``; from ``ipm_start``, a previous ``ipm_state``, for 1, shifted
        by a stage for 2) and returns ``x_next = x + d``, the QP's multipliers (stage form
        ``m``, and as ``lam_x``/``lam_g`` in CasADi's convention), ``info = (mu, slope
        grad f' d, largest multiplier, step's largest entry, rho, f, infeas, pr, du,
        interior-point iterations)`` with ``first``'s numbers at ``x_next``, and
        ``first``'s data at ``x_next``.
    ``merit(x, p)``
        Cost and l1 infeasibility at ``x`` (for a backtracking line search).
    ``feedback(x, p, data, ipm_start, warm) -> (x_next, lam_x, lam_g, info, ipm_state)``
        ``iterate`` without the linearization at ``x_next``: the feedback phase of a
        real-time iteration (``info = (mu, step, rho, interior-point iterations)``).
    """

    first: ca.Function
    iterate: ca.Function
    merit: ca.Function
    feedback: ca.Function
    parts: dict[str, ca.Function]  # building blocks, for inspection (e.g. "ipm_iteration")


def _stage_arrays(tr: Transcription) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Bounds per stage (ny x (N+1), +-inf where none), where they are finite, and the row counts."""
    ocp, N = tr.ocp, tr.horizon
    nz, nw = ocp.nz, ocp.nw
    ny = nz + nw
    lb = np.full((ny, N + 1), -np.inf)
    ub = np.full((ny, N + 1), np.inf)
    lb[:nz, 1:] = np.asarray(ocp.z_lb, dtype=float).reshape(nz, 1)
    ub[:nz, 1:] = np.asarray(ocp.z_ub, dtype=float).reshape(nz, 1)
    lb[nz:, :N] = np.asarray(ocp.w_lb, dtype=float).reshape(nw, 1)
    ub[nz:, :N] = np.asarray(ocp.w_ub, dtype=float).reshape(nw, 1)
    nc = 0 if ocp.c is None else int(ocp.c.size1_out(0))
    nce = 0 if ocp.ce is None else int(ocp.ce.size1_out(0))
    return lb, ub, np.isfinite(lb), np.isfinite(ub), nc, nce


INLINE_MAX_HORIZON = int(os.environ.get("MPFC_RICCATI_INLINE_MAX", "30"))


def inline_stages(horizon: int) -> bool:
    """Whether the interior point's per-stage functions are inlined (short horizons)."""
    return horizon <= INLINE_MAX_HORIZON


def check_supported(tr: Transcription) -> None:
    """Raise :class:`~mpfc.ConfigurationError` if the Riccati SQP cannot take this problem."""
    if tr.layout != "bounds":
        raise ConfigurationError(f"transcription: the Riccati SQP needs layout 'bounds', got {tr.layout!r}")
    if tr.residual is None or tr.ocp.Ls is None or tr.ocp.Es is None:
        raise ConfigurationError(
            "backend: 'riccati' needs a least-squares cost (the default quadratic cost) for its "
            "Gauss-Newton Hessian; this problem has a user stage or terminal cost: use 'sqp' with "
            "hessian='exact', or 'ipopt'"
        )
    ocp = tr.ocp
    if ocp.ce is not None and ocp.ce_lb is not None and np.any(np.asarray(ocp.ce_lb) >= 0):
        raise ConfigurationError(
            "backend: 'riccati' handles inequality constraints only; this problem has terminal "
            "equality constraints (terminal_on_path): use 'ipopt', 'fatrop' or 'sqp'"
        )


def build_sqp_iteration(tr: Transcription, ipm_iterations: int = 50) -> RiccatiSQP:
    """The Gauss-Newton SQP iteration of ``tr`` with ``ipm_iterations`` interior-point iterations."""
    ipm_iterations = val.integer("ipm_iterations", ipm_iterations)
    check_supported(tr)
    ocp, N = tr.ocp, tr.horizon
    nz, nw, nq = ocp.nz, ocp.nw, ocp.nq
    ny = nz + nw
    lb, ub, has_lb, has_ub, nc, nce = _stage_arrays(tr)
    ncp = max(nc, nce)  # general rows per stage, padded
    ni = 2 * ny + 2 * ncp

    # ---- per-stage SX functions ---------------------------------------------------------------
    z, w, q = ca.SX.sym("z", nz), ca.SX.sym("w", nw), ca.SX.sym("q", nq)
    y = ca.vertcat(z, w)
    zn, _cost, res = tr.F(z, w, q)
    Jr = ca.jacobian(res, y)
    if nc:
        cv = ocp.c(z, w)
        Cj = ca.jacobian(cv, y)
        cv = ca.vertcat(cv, ca.SX.zeros(ncp - nc))
        Cj = ca.vertcat(Cj, ca.SX.zeros(ncp - nc, ny))
    else:
        cv, Cj = ca.SX.zeros(ncp), ca.SX.zeros(ncp, ny)
    lin = ca.Function(
        "rc_lin", [z, w, q],
        [zn, ca.vec(ca.jacobian(zn, z)), ca.vec(ca.jacobian(zn, w)), ca.vec(2 * ca.mtimes(Jr.T, Jr)),
         2 * ca.mtimes(Jr.T, res), ca.sumsqr(res), cv, ca.vec(Cj)],
    )
    es = ocp.Es(z)
    Je = ca.jacobian(es, z)
    HN = ca.diagcat(2 * ca.mtimes(Je.T, Je), ca.SX.zeros(nw, nw))
    hN = ca.vertcat(2 * ca.mtimes(Je.T, es), ca.SX.zeros(nw))
    if nce:
        ce = ocp.ce(z)
        Ce = ca.horzcat(ca.jacobian(ce, z), ca.SX.zeros(nce, nw))
        ce = ca.vertcat(ce, ca.SX.zeros(ncp - nce))
        Ce = ca.vertcat(Ce, ca.SX.zeros(ncp - nce, ny))
    else:
        ce, Ce = ca.SX.zeros(ncp), ca.SX.zeros(ncp, ny)
    lin_n = ca.Function("rc_lin_n", [z], [ca.vec(HN), hN, ca.sumsqr(es), ce, ca.vec(Ce)])

    # per-stage functions: inlined into the interior-point iteration for short horizons
    # (straight-line code), called for long ones (compact code that stays in the instruction
    # cache; at N = 80 the inlined iteration is 120k instructions and runs 1.6x slower per stage)
    stage_opts = {"never_inline": not inline_stages(N)}
    # the Newton system's modified Hessian and gradient: H + G' S G, h + G'(lam + t/s - S g);
    # the data keep the sparsity of the linearization (stage and terminal patterns united)
    Hs = ca.SX.sym("H", lin.sparsity_out(3).unite(lin_n.sparsity_out(0)))
    hs = ca.SX.sym("h", ny)
    Cs = ca.SX.sym("C", lin.sparsity_out(7).unite(lin_n.sparsity_out(4)))
    gs, ms, ss, ls, ts = (ca.SX.sym(n, ni) for n in ("g", "m", "s", "lam", "t"))
    C = ca.reshape(Cs, ncp, ny)
    G = ca.vertcat(ca.SX.eye(ny), -ca.SX.eye(ny), C, -C)
    sig = ms * ls / ss
    Ht = ca.reshape(Hs, ny, ny) + ca.mtimes(ca.mtimes(G.T, ca.diag(sig)), G)
    ht = hs + ca.mtimes(G.T, ms * (ls + ts / ss - sig * gs))
    modify = ca.Function("rc_modify", [Hs, hs, Cs, gs, ms, ss, ls, ts],
                         [ca.vec(Ht[:nz, :nz]), ca.vec(Ht[nz:, :nz]), ca.vec(Ht[nz:, nz:]), ht[:nz], ht[nz:]], stage_opts)
    # recover the slack and multiplier steps from the new stage point y+
    yp = ca.SX.sym("y_plus", ny)
    ds = ms * (gs - ca.mtimes(G, yp) - ss)
    dl = ms * (ts - ss * ls - ls * ds) / ss
    big = 1e20
    ap = ca.mmin(ca.if_else(ds < 0, -ss / ca.fmin(ds, -1e-300), big))
    ad = ca.mmin(ca.if_else(dl < 0, -ls / ca.fmin(dl, -1e-300), big))
    recover = ca.Function("rc_recover", [yp, gs, Cs, ms, ss, ls, ts], [ds, dl, ap, ad], stage_opts)
    # the initial slacks for the stage point y (0 for masked rows: slack 1, multiplier 0)
    init_s = ms * ca.fmax(gs - ca.mtimes(G, yp), SLACK_MIN) + (1 - ms)
    initial = ca.Function("rc_initial", [yp, gs, Cs, ms], [init_s, ms * MU0 / init_s])

    # Riccati: the factor (matrix) sweep and the vector sweep, backwards over the stages
    Pv, pv = ca.SX.sym("P", nz * nz), ca.SX.sym("p", nz)
    Qv, Sv, Rv = ca.SX.sym("Q", nz * nz), ca.SX.sym("S", nw * nz), ca.SX.sym("R", nw * nw)
    Av, Bv, bv = ca.SX.sym("A", lin.sparsity_out(1)), ca.SX.sym("B", lin.sparsity_out(2)), ca.SX.sym("b", nz)
    qv, rv = ca.SX.sym("q", nz), ca.SX.sym("r", nw)
    P, A, B = ca.reshape(Pv, nz, nz), ca.reshape(Av, nz, nz), ca.reshape(Bv, nz, nw)
    PA, PB = ca.mtimes(P, A), ca.mtimes(P, B)
    Re = ca.reshape(Rv, nw, nw) + ca.mtimes(B.T, PB)
    Re = (Re + Re.T) / 2
    Se = ca.reshape(Sv, nw, nz) + ca.mtimes(B.T, PA)
    Qe = ca.reshape(Qv, nz, nz) + ca.mtimes(A.T, PA)
    Rinv = ca.solve(Re, ca.SX.eye(nw))
    K = -ca.mtimes(Rinv, Se)
    Pn = Qe + ca.mtimes(Se.T, K)
    Pn = (Pn + Pn.T) / 2
    factor = ca.Function("rc_factor", [Pv, Qv, Sv, Rv, Av, Bv], [ca.vec(Pn), ca.vec(K), ca.vec(Rinv)], stage_opts)
    Kv, Riv = ca.SX.sym("K", nw * nz), ca.SX.sym("Rinv", nw * nw)
    tt = ca.mtimes(P, bv) + pv
    re = rv + ca.mtimes(B.T, tt)
    qe = qv + ca.mtimes(A.T, tt)
    kff = -ca.mtimes(ca.reshape(Riv, nw, nw), re)
    pn = qe + ca.mtimes(ca.reshape(Kv, nw, nz).T, re)
    vector = ca.Function("rc_vector", [pv, Pv, qv, rv, Av, Bv, bv, Kv, Riv], [pn, kff], stage_opts)
    zs, kv = ca.SX.sym("z", nz), ca.SX.sym("kff", nw)
    wf = ca.mtimes(ca.reshape(Kv, nw, nz), zs) + kv
    forward = ca.Function("rc_forward", [zs, Kv, kv, Av, Bv, bv], [ca.mtimes(A, zs) + ca.mtimes(B, wf) + bv, wf],
                          stage_opts)

    factor_sweep = factor.mapaccum("rc_factor_sweep", N, 1)
    vector_sweep = vector.mapaccum("rc_vector_sweep", N, 1)
    forward_sweep = forward.mapaccum("rc_forward_sweep", N, 1)
    modify_all = modify.map(N + 1)
    recover_all = recover.map(N + 1)
    initial_all = initial.map(N + 1)
    lin_all = lin.map(N)

    # ---- constants: bounds, masks -------------------------------------------------------------
    # general rows: c <= c_ub (stages 0..N-1), ce_lb <= ce <= 0 (stage N)
    cub = np.zeros((ncp, N + 1))
    clb = np.zeros((ncp, N + 1))
    m_cub = np.zeros((ncp, N + 1), dtype=bool)
    m_clb = np.zeros((ncp, N + 1), dtype=bool)
    if nc:
        c_ub = np.asarray(ocp.c_ub, dtype=float).reshape(nc)
        m_cub[:nc, :N] = np.isfinite(c_ub)[:, None]
        cub[:nc, :N] = np.where(np.isfinite(c_ub), c_ub, 0.0)[:, None]
    if nce:
        m_cub[:nce, N] = True
        if ocp.ce_lb is not None:
            ce_lb = np.asarray(ocp.ce_lb, dtype=float).reshape(nce)
            m_clb[:nce, N] = np.isfinite(ce_lb)
            clb[:nce, N] = np.where(np.isfinite(ce_lb), ce_lb, 0.0)
    mask_np = np.vstack([has_ub, has_lb, m_cub, m_clb]).astype(float)
    mask_np[:nz, 0] = 0.0  # z0 is fixed by dz_0 = e0, its bounds do not apply
    mask_np[ny:ny + nz, 0] = 0.0
    mask = ca.DM(mask_np)
    ubm = ca.DM(np.where(has_ub, ub, 0.0))
    lbm = ca.DM(np.where(has_lb, lb, 0.0))
    mc_ub, mc_lb = ca.DM(m_cub.astype(float)), ca.DM(m_clb.astype(float))
    nmask = max(float(mask_np.sum()), 1.0)

    def stages(X: ca.MX, Pp: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
        Zm = ca.reshape(X[tr.z_index.ravel().tolist()], nz, N + 1)
        Wm = ca.reshape(X[tr.w_index.ravel().tolist()], nw, N)
        return Zm, Wm, ca.reshape(Pp[nz:], nq, N), Pp[:nz] - Zm[:, 0]

    def linearize(X: ca.MX, Pp: ca.MX) -> list[ca.MX]:
        """The QP data at X: H, h, C, c (per stage, N+1 columns), A, B, b, cost f, infeasibility."""
        Zm, Wm, Qm, _ = stages(X, Pp)
        Fz, Avs, Bvs, Hv, hv, costs, cvs, Cvs = lin_all(Zm[:, :N], Wm, Qm)
        HvN, hvN, costN, ceN, CeN = lin_n(Zm[:, N])
        cv = ca.horzcat(cvs, ceN)
        bdyn = Fz - Zm[:, 1:]
        cviol = ca.fmax(mc_ub * (cv - ca.DM(cub)), 0) + ca.fmax(mc_lb * (ca.DM(clb) - cv), 0)
        infeas = ca.sum1(ca.sum2(ca.fabs(bdyn))) + ca.sum1(ca.sum2(cviol))
        pr = ca.fmax(ca.mmax(ca.fabs(bdyn)), ca.mmax(cviol)) if ncp else ca.mmax(ca.fabs(bdyn))
        return [ca.horzcat(Hv, HvN), ca.horzcat(hv, hvN), ca.horzcat(Cvs, CeN), cv, Avs, Bvs, bdyn,
                ca.sum2(costs) + costN, infeas, pr]

    def stationarity(D: list[ca.MX], lam_y: ca.MX, lam_c: ca.MX, costate: ca.MX) -> ca.MX:
        """Largest entry of the Lagrangian's gradient (z0's entries left out: z0 is fixed)."""
        H_, h_, C_, _, A_, B_, _ = D[:7]
        g0 = grad_stage(H_, h_, C_, ca.MX.zeros(ny, N + 1), lam_y, lam_c)  # at the point itself: y = 0
        dyn_z = ca.horzcat(adj_a(A_, costate), ca.MX.zeros(nz, 1)) - ca.horzcat(ca.MX.zeros(nz, 1), costate)
        dyn_w = ca.horzcat(adj_b(B_, costate), ca.MX.zeros(nw, 1))
        rz = g0[:nz, :] + dyn_z
        rw = g0[nz:, :] + dyn_w
        return ca.fmax(ca.mmax(ca.fabs(rz[:, 1:])), ca.mmax(ca.fabs(rw[:, :N])))

    # the Lagrangian's gradient per stage without the dynamics: H y + h + lam_y + C' lam_c
    Hg, hg, Cg = ca.SX.sym("H", ny * ny), ca.SX.sym("h", ny), ca.SX.sym("C", ncp * ny)
    yg, lyg, lcg = ca.SX.sym("y", ny), ca.SX.sym("lam_y", ny), ca.SX.sym("lam_c", ncp)
    grad_stage = ca.Function(
        "rc_grad_stage", [Hg, hg, Cg, yg, lyg, lcg],
        [ca.mtimes(ca.reshape(Hg, ny, ny), yg) + hg + lyg + ca.mtimes(ca.reshape(Cg, ncp, ny).T, lcg)],
    ).map(N + 1)
    pig, gzg, Ag = ca.SX.sym("pi", nz), ca.SX.sym("gz", nz), ca.SX.sym("A", nz * nz)
    adjoint_sweep = ca.Function("rc_adjoint", [pig, gzg, Ag], [gzg + ca.mtimes(ca.reshape(Ag, nz, nz).T, pig)]
                                ).mapaccum("rc_adjoint_sweep", max(N - 1, 1), 1)
    # A_k' pi and B_k' pi per stage
    Aa, Ba, pa = ca.SX.sym("A", nz * nz), ca.SX.sym("B", nz * nw), ca.SX.sym("pi", nz)
    adj_a = ca.Function("rc_adj_a", [Aa, pa], [ca.mtimes(ca.reshape(Aa, nz, nz).T, pa)]).map(N)
    adj_b = ca.Function("rc_adj_b", [Ba, pa], [ca.mtimes(ca.reshape(Ba, nz, nw).T, pa)]).map(N)

    # one interior-point iteration as a single SX function (straight-line code over the stages,
    # or calls of the stage functions for long horizons); the MX functions below call it up
    # to ipm_iterations times
    sym = ca.SX.sym
    # the data keep the sparsity of the linearization (A, B, H, C): the stage functions below
    # are dense, and SX drops their products with structural zeros
    Hd = sym("H", ca.horzcat(lin_all.sparsity_out(3), lin_n.sparsity_out(0)))
    Cd = sym("C", ca.horzcat(lin_all.sparsity_out(7), lin_n.sparsity_out(4)))
    Ad, Bd = sym("A", lin_all.sparsity_out(1)), sym("B", lin_all.sparsity_out(2))
    hd, gd, bd, e0d = sym("h", ny, N + 1), sym("g", ni, N + 1), sym("b", nz, N), sym("e0", nz)
    Yd, Sd, Ld = sym("y", ny, N + 1), sym("s", ni, N + 1), sym("lam", ni, N + 1)
    Zero = ca.SX.zeros(ni, N + 1)
    rev = list(range(N - 1, -1, -1))

    def newton(Qt: ca.SX, St: ca.SX, Rt: ca.SX, qt: ca.SX, rt: ca.SX, factors: tuple[ca.SX, ca.SX, ca.SX] | None
               ) -> tuple[ca.SX, tuple[ca.SX, ca.SX, ca.SX]]:
        """The stage points y+ of the Newton system, and the factors (computed if not given)."""
        if factors is None:
            factors = factor_sweep(Qt[:, N], Qt[:, rev], St[:, rev], Rt[:, rev], Ad[:, rev], Bd[:, rev])
        Ps, Ks, Rinvs = factors
        # P_{k+1} for k = N-1..0: P_N then the sweep's outputs P_{N-1}..P_1
        Pnext = ca.horzcat(Qt[:, N], Ps[:, : N - 1])
        _, kffs = vector_sweep(qt[:, N], Pnext, qt[:, rev], rt[:, rev], Ad[:, rev], Bd[:, rev], bd[:, rev],
                                Ks, Rinvs)
        # back to the stage order 0..N-1 (the reversal is its own inverse)
        zsx, ws = forward_sweep(e0d, Ks[:, rev], kffs[:, rev], Ad, Bd, bd)
        Yp = ca.vertcat(ca.horzcat(e0d, zsx), ca.horzcat(ws, ca.SX.zeros(nw, 1)))
        return Yp, factors

    mu = ca.sum1(ca.sum2(Sd * Ld)) / nmask
    Qt, St, Rt, qt, rt = modify_all(Hd, hd, Cd, gd, mask, Sd, Ld, Zero)
    Yp, factors = newton(Qt, St, Rt, qt, rt, None)
    dS, dL, ap, ad = recover_all(Yp, gd, Cd, mask, Sd, Ld, Zero)
    a_p = ca.fmin(1.0, ca.mmin(ap))
    a_d = ca.fmin(1.0, ca.mmin(ad))
    mu_aff = ca.sum1(ca.sum2(mask * (Sd + a_p * dS) * (Ld + a_d * dL))) / nmask
    sigma = ca.fmin(1.0, (mu_aff / ca.fmax(mu, 1e-300)) ** 3)
    T = mask * (ca.fmax(sigma * mu, MU_FLOOR) - dS * dL)
    _, _, _, qt, rt = modify_all(Hd, hd, Cd, gd, mask, Sd, Ld, T)
    Yp, _ = newton(Qt, St, Rt, qt, rt, factors)
    dS, dL, ap, ad = recover_all(Yp, gd, Cd, mask, Sd, Ld, T)
    a_p = ca.fmin(1.0, TAU * ca.mmin(ap))
    a_d = ca.fmin(1.0, TAU * ca.mmin(ad))
    Yn = Yd + a_p * (Yp - Yd)
    Sn = Sd + a_p * dS
    Ln = Ld + a_d * dL
    rho = sym("rho")  # how much of the initial residuals is left: prod (1 - alpha)
    rho_n = rho * (1 - ca.fmin(a_p, a_d))
    ipm_args = [Yd, Sd, Ld, rho, Hd, hd, Cd, gd, Ad, Bd, bd, e0d]
    ipm_iter = ca.Function("rc_ipm_iteration", ipm_args, [Yn, Sn, Ln, rho_n])
    skip = ca.Function("rc_ipm_skip", ipm_args, [Yd, Sd, Ld, rho])
    # an iteration runs only while the QP is not solved (a Switch: the generated code branches)
    ipm_maybe = ca.Function.conditional("rc_ipm_maybe", [skip], ipm_iter)

    # ---- the MX functions ------------------------------------------------------------------------
    X, Pp = ca.MX.sym("x", tr.n_variables), ca.MX.sym("p", tr.n_parameters)
    # inputs and outputs are packed into a few vectors: each DM crossing the Python boundary
    # costs microseconds
    D0 = linearize(X, Pp)
    shapes = [d.sparsity() for d in D0[:7]]
    Dv = ca.MX.sym("data", sum(sp.nnz() for sp in shapes))  # the nonzeros of H, h, C, c, A, B, b
    D = []
    pos = 0
    for sp in shapes:
        n = sp.nnz()
        D.append(ca.MX(sp, Dv[pos:pos + n]) if n else ca.MX(sp))
        pos += n

    def pack_data(items: list[ca.MX]) -> ca.MX:
        return ca.vertcat(*[it.nz[:] if it.nnz() else ca.MX(0, 1) for it in items])

    nm = ny * (N + 1) + ncp * (N + 1) + nz * N
    Mv = ca.MX.sym("m", nm)
    My = ca.reshape(Mv[: ny * (N + 1)], ny, N + 1)
    Mc = ca.reshape(Mv[ny * (N + 1): (ny + ncp) * (N + 1)], ncp, N + 1)
    Mp = ca.reshape(Mv[(ny + ncp) * (N + 1):], nz, N)
    first = ca.Function("mpfc_rc_first", [X, Pp, Mv],
                        [pack_data(D0[:7]), ca.vertcat(D0[7], D0[8], D0[9], stationarity(D0, My, Mc, Mp))],
                        ["x", "p", "m"], ["data", "info"])
    merit = ca.Function("mpfc_rc_merit", [X, Pp], [D0[7], D0[8]], ["x", "p"], ["f", "infeas"])

    Hall, hall, Call, call, Avs, Bvs, bdyn = D[:7]
    Zm, Wm, _, e0 = stages(X, Pp)
    Yg = ca.vertcat(Zm, ca.horzcat(Wm, ca.MX.zeros(nw, 1)))
    gv = mask * ca.vertcat(ubm - Yg, Yg - lbm, ca.DM(cub) - call, call - ca.DM(clb))
    Ys = ca.vertcat(ca.horzcat(e0, ca.MX.zeros(nz, N)), ca.MX.zeros(nw, N + 1))
    S_cold, L_cold = initial_all(Ys, gv, Call, mask)
    # optional warm start of the interior point from an earlier QP's slacks and multipliers
    # (the previous iteration's, or the previous step's shifted by a stage), pushed off the
    # boundary by WARM_PUSH
    nsl = ni * (N + 1)
    W0 = ca.MX.sym("ipm_start", 2 * nsl)
    use_w = ca.MX.sym("warm")  # 0: cold start, 1: as given, 2: shifted by a stage
    Sw, Lw = ca.reshape(W0[:nsl], ni, N + 1), ca.reshape(W0[nsl:], ni, N + 1)
    if N > 1:
        Sw = ca.if_else(use_w > 1.5, ca.horzcat(Sw[:, 1:N], Sw[:, N - 1:]), Sw)
        Lw = ca.if_else(use_w > 1.5, ca.horzcat(Lw[:, 1:N], Lw[:, N - 1:]), Lw)
    Sw = mask * ca.fmax(Sw, WARM_PUSH) + (1 - mask)
    Lw = mask * ca.fmax(Lw, WARM_PUSH)
    S = ca.if_else(use_w > 0.5, Sw, S_cold)
    L = ca.if_else(use_w > 0.5, Lw, L_cold)
    Y = Ys
    rho_k = ca.MX(1.0)
    # A skipped iteration still copies its arguments (~1 us): the first FIRST_BLOCK iterations
    # are called one by one, the rest as one block that is entered only while the QP is unsolved.
    data_args = [Hall, hall, Call, gv, Avs, Bvs, bdyn, e0]

    def iterations(count: int, Y: ca.MX, S: ca.MX, L: ca.MX, rho_k: ca.MX, args: list[ca.MX]
                   ) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX, ca.MX]:
        n_run = ca.MX(0)
        for _ in range(count):
            mu = ca.sum1(ca.sum2(S * L)) / nmask
            running = ca.logic_or(mu > QP_MU_STOP, rho_k > QP_RESIDUAL_STOP)
            n_run = n_run + running
            Y, S, L, rho_k = ipm_maybe(running, Y, S, L, rho_k, *args)
        return Y, S, L, rho_k, n_run

    first_block = min(ipm_iterations, FIRST_BLOCK)
    Y, S, L, rho_k, ipm_count = iterations(first_block, Y, S, L, rho_k, data_args)
    if ipm_iterations > first_block:
        bY, bS, bL, brho = (ca.MX.sym(n, v.sparsity()) for n, v in (("y", Y), ("s", S), ("lam", L), ("rho", rho_k)))
        bargs = [ca.MX.sym(f"d{i}", v.sparsity()) for i, v in enumerate(data_args)]
        rest = ca.Function("rc_ipm_rest", [bY, bS, bL, brho, *bargs],
                           list(iterations(ipm_iterations - first_block, bY, bS, bL, brho, bargs)))
        keep = ca.Function("rc_ipm_rest_skip", [bY, bS, bL, brho, *bargs], [bY, bS, bL, brho, ca.MX(0)])
        rest_maybe = ca.Function.conditional("rc_ipm_rest_maybe", [keep], rest)
        mu = ca.sum1(ca.sum2(S * L)) / nmask
        running = ca.logic_or(mu > QP_MU_STOP, rho_k > QP_RESIDUAL_STOP)
        Y, S, L, rho_k, n_rest = rest_maybe(running, Y, S, L, rho_k, *data_args)
        ipm_count = ipm_count + n_rest
    mu = ca.sum1(ca.sum2(S * L)) / nmask
    # multipliers in CasADi's convention: lam_x > 0 at an upper bound, lam_g = costates
    lam_y = L[:ny, :] - L[ny:2 * ny, :]
    lam_c = L[2 * ny:2 * ny + ncp, :] - L[2 * ny + ncp:, :]
    # the costates by the adjoint recursion pi_{k-1} = d_z(cost_k + bounds_k) + A_k' pi_k from
    # the final multipliers (the Riccati's P z + p would carry the barrier terms lam/s, which
    # are huge at active bounds, into a cancellation)
    gl = grad_stage(Hall, hall, Call, Y, lam_y, lam_c)
    if N > 1:
        pis = adjoint_sweep(gl[:nz, N], gl[:nz, N - 1:0:-1], Avs[:, N - 1:0:-1])  # pi_{N-2} .. pi_0
        costate = ca.horzcat(pis[:, ::-1], gl[:nz, N])
    else:
        costate = gl[:nz, N:N + 1]
    Xn = ca.MX.zeros(tr.n_variables)
    Xn[tr.z_index.ravel().tolist()] = ca.vec(Zm + Y[:nz, :])
    Xn[tr.w_index.ravel().tolist()] = ca.vec(Wm + Y[nz:, :N])
    LX = ca.MX.zeros(tr.n_variables)
    LX[tr.z_index[1:].ravel().tolist()] = ca.vec(lam_y[:nz, 1:])
    LX[tr.w_index.ravel().tolist()] = ca.vec(lam_y[nz:, :N])
    LG = ca.MX.zeros(tr.n_constraints)
    LG[tr.g_dyn_index[1:].ravel().tolist()] = ca.vec(costate)
    if nc or nce:
        for k in range(N + 1):
            dyn = set(tr.g_dyn_index[k + 1].tolist()) if k < N else set()
            rows = [int(r) for r in tr.stage_rows[k] if int(r) not in dyn]
            cnt = nc if k < N else nce
            if cnt and rows:
                LG[rows] = lam_c[:cnt, k]
    D1 = linearize(Xn, Pp)
    slope = ca.sum1(ca.sum2(hall * Y))  # grad f' d
    lam_max = ca.fmax(ca.mmax(ca.fabs(costate)), ca.mmax(ca.fabs(lam_c))) if ncp else ca.mmax(ca.fabs(costate))
    iterate = ca.Function(
        "mpfc_rc_iterate", [X, Pp, Dv, W0, use_w],
        [Xn, ca.vertcat(ca.vec(lam_y), ca.vec(lam_c), ca.vec(costate)), LX, LG,
         ca.vertcat(mu, slope, lam_max, ca.mmax(ca.fabs(Y)), rho_k, D1[7], D1[8], D1[9],
                    stationarity(D1, lam_y, lam_c, costate), ipm_count),
         pack_data(D1[:7]), ca.vertcat(ca.vec(S), ca.vec(L))],
        ["x", "p", "data", "ipm_start", "warm"], ["x_next", "m", "lam_x", "lam_g", "info", "data_next", "ipm_state"],
    )
    # the feedback phase of a real-time iteration: the QP alone, no linearization at x_next
    feedback = ca.Function(
        "mpfc_rc_feedback", [X, Pp, Dv, W0, use_w],
        [Xn, LX, LG, ca.vertcat(mu, ca.mmax(ca.fabs(Y)), rho_k, ipm_count), ca.vertcat(ca.vec(S), ca.vec(L))],
        ["x", "p", "data", "ipm_start", "warm"], ["x_next", "lam_x", "lam_g", "info", "ipm_state"],
    )
    return RiccatiSQP(first, iterate, merit, feedback, {"ipm_iteration": ipm_iter})
