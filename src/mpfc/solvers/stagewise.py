"""The NLP of a multiple-shooting transcription and its derivatives, evaluated stage by stage.

CasADi's nlpsol plugins (FATROP here) differentiate the whole NLP themselves: expanded to SX,
its Jacobian and Lagrangian Hessian are straight-line code that grows with the horizon (3.6 MB
of C for the robot at N = 20). This module writes the same functions from per-stage pieces
instead: one SX function per stage for the constraint Jacobian's columns, one for the
Lagrangian's gradient and Hessian block, called N times through a serial ``map``, and the
NLP-wide matrices assembled from their nonzeros without any permutation. The generated code
then holds each stage function once and a loop, so its size and compile time do not grow
with N.

Why no permutation is needed, with the decision variables ``[z0, w0, z1, w1, ..., zN]`` and
the constraint rows ``[z0 - z_init, z1 - F(z0, w0), c(z0, w0), ..., zN - F(...), c(...),
ce(zN)]`` of :class:`~mpfc.ocp.transcription.MultipleShooting` (``"constraint"`` layout):

- the columns of stage k, (z_k, w_k), meet three row blocks, in this order: the rows where
  z_k enters with +I (the initial rows for k = 0, else z_k - F(z_{k-1}, w_{k-1})), stage k's
  dynamics rows z_{k+1} - F(z_k, w_k), and its path constraints c(z_k, w_k). A per-stage
  matrix ``[I 0; d g_k / d(z_k, w_k)]`` therefore has its nonzeros in the column-compressed
  order of the NLP's Jacobian, and the stages' nonzeros follow each other;
- the Lagrangian's Hessian is block diagonal in the stages (z_{k+1} enters linearly);
- the gradient of the Lagrangian in (z_k, w_k) is stage k's own part plus the multipliers of
  the rows where z_k enters with +I.

The functions are named and shaped as CasADi's nlpsol asks for them (``nlp_f``, ``nlp_g``,
``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l``, ``nlp_grad``): compiled into one library and
loaded with ``casadi.external``, the oracle hands them to the solver instead of the ones it
would derive (CasADi's ``External.factory`` looks a requested function up by name first).
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.ocp.transcription import Transcription

__all__ = ["stagewise_nlp", "stagewise_supported", "NLP_FUNCTIONS", "stagewise_sqp", "stagewise_sqp_supported", "SQP_FUNCTIONS"]

NLP_FUNCTIONS = ("nlp", "nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l", "nlp_grad")
"""The functions :func:`stagewise_nlp` returns, in that order (``nlp`` is the oracle)."""


def _nonzeros(m: ca.SX) -> ca.SX:
    """The structural nonzeros of ``m`` as a dense column (column-compressed order)."""
    return m.nz[:] if m.nnz() else ca.SX(0, 1)


def _block_pattern(blocks: list[tuple[ca.Sparsity, np.ndarray, int]], nrow: int, ncol: int) -> ca.Sparsity:
    """The NLP-wide sparsity of blocks ``(pattern, global rows, first column)`` whose nonzeros,
    concatenated in the order given, must be the result's column-compressed order (checked)."""
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    for sp, rmap, c0 in blocks:
        r, c = sp.get_triplet()
        rows.append(np.asarray(rmap, dtype=int)[np.asarray(r, dtype=int)])
        cols.append(c0 + np.asarray(c, dtype=int))
    rr = np.concatenate(rows) if rows else np.zeros(0, dtype=int)
    cc = np.concatenate(cols) if cols else np.zeros(0, dtype=int)
    order = np.lexsort((rr, cc))
    if not np.array_equal(order, np.arange(rr.size)):  # pragma: no cover - a layout change in transcription
        raise AssertionError("stage-wise blocks are not in the NLP's column-compressed order")
    return ca.Sparsity.triplet(nrow, ncol, rr.tolist(), cc.tolist())


CSE = True
"""Merge common subexpressions of the stage functions: the robot's Hessian block 4003 -> 3210
operations, 223 -> 194 kB of C at N = 20; per step equal within noise."""


def _sx(name: str, inputs: list[ca.SX], outputs: list[ca.SX]) -> ca.Function:
    """An SX stage function, with common subexpressions merged (``cse``) when :data:`CSE`: AD
    repeats the model's sin/cos and the path's terms in every derivative."""
    return ca.Function(name, inputs, outputs, {"cse": CSE})


class _Stage(NamedTuple):
    """One stage's symbols and expressions (read by name: a field added cannot shift the others)."""

    z: ca.SX
    w: ca.SX
    q: ca.SX
    d: ca.SX
    z_next: ca.SX
    v: ca.SX  # [z; w]
    cost: ca.SX
    residual: ca.SX
    rows: ca.SX  # g_k
    terminal_rows: ca.SX  # ce(z)
    terminal_cost: ca.SX  # E(z)


class _Split(NamedTuple):
    """The NLP's MX symbols and their split into stages (read by name)."""

    x: ca.MX
    p: ca.MX
    lam_f: ca.MX
    lam_g: ca.MX
    Z: ca.MX  # states of stages 0..N-1, one column per stage
    W: ca.MX  # inputs of stages 0..N-1
    z_N: ca.MX
    Z_next: ca.MX  # each stage's successor
    Q: ca.MX  # per-stage parameters
    D: ca.MX  # the shared data


def _hessian_pattern(stage: ca.Sparsity, terminal: ca.Sparsity, tr: Transcription) -> ca.Sparsity:
    """The NLP's Hessian pattern: block diagonal, one ``stage`` block per stage's [z; w], the
    ``terminal`` block for z_N."""
    N, nz, nv = tr.horizon, tr.ocp.nz, tr.ocp.nz + tr.ocp.nw
    blocks = [(stage, k * nv + np.arange(nv), k * nv) for k in range(N)]
    blocks.append((terminal, N * nv + np.arange(nz), N * nv))
    return _block_pattern(blocks, tr.n_variables, tr.n_variables)


def _constraint_jacobian_pattern(stage: ca.Sparsity, terminal: ca.Sparsity, tr: Transcription, ng_k: int) -> ca.Sparsity:
    """The Jacobian pattern of the 'constraint' layout's rows (z0 - z_init, then per stage its
    ``ng_k`` rows, then the terminal rows): stage k's columns meet the previous stage's
    dynamics rows (+I in z_k) and its own rows (``stage``), z_N's the last dynamics rows and
    the terminal rows (``terminal``)."""
    N, nz, nv = tr.horizon, tr.ocp.nz, tr.ocp.nz + tr.ocp.nw
    nce = tr.n_constraints - nz - N * ng_k
    blocks = []
    prev = np.arange(nz)
    for k in range(N):
        own = nz + k * ng_k + np.arange(ng_k)
        blocks.append((stage, np.concatenate([prev, own]), k * nv))
        prev = own[:nz]
    blocks.append((terminal, np.concatenate([prev, nz + N * ng_k + np.arange(nce)]), N * nv))
    return _block_pattern(blocks, tr.n_constraints, tr.n_variables)


def _stage(tr: Transcription, sign: int) -> _Stage:
    """One stage's symbols and expressions, shared by both stage-wise builders: ``z, w, q, d``,
    ``z_next``, ``v = [z; w]``, the stage cost and least-squares residual, the stage rows
    ``g_k = [sign * (z_next - F(z, w)); c(z, w)]`` (``+1`` for the 'constraint' layout's rows,
    ``-1`` for sqp's), the terminal rows ``ce(z)`` and the terminal cost ``E(z)``."""
    ocp = tr.ocp
    z, w = ca.SX.sym("z", ocp.nz), ca.SX.sym("w", ocp.nw)
    q, d = ca.SX.sym("q", ocp.nq), ca.SX.sym("d", ocp.nd)
    zn = ca.SX.sym("z_next", ocp.nz)
    F_next, cost, residual = tr.F(z, w, q, d)
    gk = ca.vertcat(zn - F_next if sign > 0 else F_next - zn, ocp.c(z, w, d) if ocp.c is not None else ca.SX(0, 1))
    ce = ocp.ce(z, d) if ocp.ce is not None else ca.SX(0, 1)
    return _Stage(z=z, w=w, q=q, d=d, z_next=zn, v=ca.vertcat(z, w), cost=cost, residual=residual, rows=gk,
                  terminal_rows=ce, terminal_cost=ocp.E(z, d))


def _mapped(f: ca.Function, N: int, repeated: list[int], summed: list[int]) -> ca.Function:
    """``f`` called once per stage in a serial ``map`` over ``N`` stages (the inputs ``repeated``
    are the same for every stage, the outputs ``summed`` are added up)."""
    return f.map(f.name() + "_map", "serial", N, repeated, summed)


def _split(tr: Transcription) -> _Split:
    """The NLP's MX symbols ``x, p, lam_f, lam_g`` and their split into stages (matrices with
    one column per stage): ``Z, W`` (states and inputs of stages 0..N-1), ``z_N``, ``Z_next``
    (each stage's successor), ``Q`` (per-stage parameters) and ``D`` (the shared data)."""
    ocp, N = tr.ocp, tr.horizon
    nz, nv, nq = ocp.nz, ocp.nz + ocp.nw, ocp.nq
    x = ca.MX.sym("x", tr.n_variables)
    p = ca.MX.sym("p", tr.n_parameters)
    lf = ca.MX.sym("lam_f")
    lg = ca.MX.sym("lam_g", tr.n_constraints)
    V = ca.reshape(x[: N * nv], nv, N)
    Z, W = V[:nz, :], V[nz:, :]
    zN = x[N * nv:]
    Zn = ca.horzcat(Z[:, 1:], zN) if N > 1 else zN
    Q = ca.reshape(p[nz: nz + N * nq], nq, N)
    return _Split(x=x, p=p, lam_f=lf, lam_g=lg, Z=Z, W=W, z_N=zN, Z_next=Zn, Q=Q, D=p[nz + N * nq:])


def stagewise_supported(tr: Transcription) -> bool:
    """True when :func:`stagewise_nlp` takes ``tr``: the ``"constraint"`` layout, no slacks."""
    return tr.layout == "constraint" and not tr.ocp.soft and not tr.slack_index and tr.horizon >= 1


def stagewise_nlp(tr: Transcription) -> list[ca.Function]:
    """The NLP of ``tr`` and the derivatives a solver asks for, built from per-stage functions.

    Parameters
    ----------
    tr
        A transcription in the ``"constraint"`` layout without soft constraints (the layout
        FATROP takes).

    Returns
    -------
    list of casadi.Function
        MX functions named as in :data:`NLP_FUNCTIONS`, with nlpsol's input and output names:
        ``nlp(x, p) -> (f, g)``, ``nlp_f``, ``nlp_g``, ``nlp_grad_f(x, p) -> grad_f_x`` (dense),
        ``nlp_jac_g(x, p) -> (g, jac_g_x)``, ``nlp_hess_l(x, p, lam_f, lam_g) -> (grad_gamma_x,
        hess_gamma_x_x)`` (the full symmetric Hessian of ``lam_f f + lam_g' g``) and
        ``nlp_grad(x, p, lam_f, lam_g) -> (f, g, grad_gamma_x, grad_gamma_p)``. They equal
        the derivatives of ``tr.nlp`` (tested to rounding).
    """
    ocp = tr.ocp
    if tr.layout != "constraint":
        raise ConfigurationError(f"stage-wise NLP: expected the 'constraint' layout, got {tr.layout!r}")
    if ocp.soft or tr.slack_index:
        raise ConfigurationError("stage-wise NLP: soft constraints (slack variables) are not supported")
    N, nz, nw = tr.horizon, ocp.nz, ocp.nw
    nv = nz + nw
    st = _stage(tr, +1)
    z, w, q, d, zn, v = st.z, st.w, st.q, st.d, st.z_next, st.v
    cost, gk, ce, E = st.cost, st.rows, st.terminal_rows, st.terminal_cost
    ng_k = gk.numel()
    nce = ce.numel()
    lam_f = ca.SX.sym("lam_f")
    lam_prev = ca.SX.sym("lam_prev", nz)  # multipliers of the rows where z_k enters with +I
    lam_k = ca.SX.sym("lam", ng_k)
    lam_ce = ca.SX.sym("lam_ce", nce)

    # per stage: objective and rows; the Jacobian's columns; the gradients; the Hessian block
    jac_k = ca.jacobian(gk, v)
    cols_k = ca.vertcat(ca.horzcat(ca.SX.eye(nz), ca.SX(nz, nw)), jac_k)  # rows [+I rows; g_k]
    lag_k = lam_f * cost + ca.dot(lam_k, gk)
    hess_k = ca.hessian(lag_k, v)[0]
    grad_lag_k = ca.densify(ca.gradient(lag_k, v)) + ca.vertcat(lam_prev, ca.SX.zeros(nw))
    # the objective and the rows apart: a generated function computes every output even if
    # the caller asks for one (nlp_g would pay for the cost quadrature)
    stage_f = _sx("mpfc_stage_f", [z, w, q, d], [cost])
    stage_g = _sx("mpfc_stage_g", [z, w, zn, q, d], [gk])
    stage_jac = _sx("mpfc_stage_jac", [z, w, zn, q, d], [gk, _nonzeros(cols_k)])
    stage_grad_f = _sx("mpfc_stage_grad_f", [z, w, q, d], [ca.densify(ca.gradient(cost, v))])
    stage_hess = _sx("mpfc_stage_hess", [z, w, q, d, lam_f, lam_prev, lam_k],
                             [grad_lag_k, _nonzeros(hess_k)])
    # the terminal stage: z_N, E(z_N) and the terminal rows ce(z_N)
    cols_N = ca.vertcat(ca.SX.eye(nz), ca.jacobian(ce, z))
    lag_N = lam_f * E + ca.dot(lam_ce, ce)
    hess_N = ca.hessian(lag_N, z)[0]
    term_f = _sx("mpfc_term_f", [z, d], [E])
    term_g = _sx("mpfc_term_g", [z, d], [ce])
    term_jac = _sx("mpfc_term_jac", [z, d], [ce, _nonzeros(cols_N)])
    term_grad_f = _sx("mpfc_term_grad_f", [z, d], [ca.densify(ca.gradient(E, z))])
    term_hess = _sx("mpfc_term_hess", [z, d, lam_f, lam_prev, lam_ce],
                            [ca.densify(ca.gradient(lag_N, z)) + lam_prev, _nonzeros(hess_N)])

    # the NLP's symbols, split into stages (matrices with one column per stage)
    nx, ng = tr.n_variables, tr.n_constraints
    sp = _split(tr)
    x, p, lf, lg, Z, W, zN, Zn, Q, D = sp.x, sp.p, sp.lam_f, sp.lam_g, sp.Z, sp.W, sp.z_N, sp.Z_next, sp.Q, sp.D
    z_init = p[:nz]
    L_init, L_st, L_ce = lg[:nz], ca.reshape(lg[nz: nz + N * ng_k], ng_k, N), lg[nz + N * ng_k:]
    L_prev = ca.horzcat(L_init, L_st[:nz, : N - 1]) if N > 1 else L_init
    if nx != N * nv + nz or ng != nz + N * ng_k + nce:  # pragma: no cover - a layout change in transcription
        raise AssertionError("stage-wise NLP: the transcription's layout is not the one assumed")

    f = _mapped(stage_f, N, [3], [0])(Z, W, Q, D) + term_f(zN, D)
    g = ca.vertcat(x[:nz] - z_init, ca.vec(_mapped(stage_g, N, [4], [])(Z, W, Zn, Q, D)), term_g(zN, D))

    G2, Jnz = _mapped(stage_jac, N, [4], [])(Z, W, Zn, Q, D)
    ce2, Jnz_N = term_jac(zN, D)
    g2 = ca.vertcat(x[:nz] - z_init, ca.vec(G2), ce2)
    J = ca.MX(_constraint_jacobian_pattern(cols_k.sparsity(), cols_N.sparsity(), tr, ng_k),
              ca.vertcat(ca.vec(Jnz), Jnz_N))

    gradf_st = _mapped(stage_grad_f, N, [3], [])(Z, W, Q, D)
    grad_f = ca.vertcat(ca.vec(gradf_st), term_grad_f(zN, D))

    glag_st, Hnz = _mapped(stage_hess, N, [3, 4], [])(Z, W, Q, D, lf, L_prev, L_st)
    glag_N, Hnz_N = term_hess(zN, D, lf, L_st[:nz, N - 1] if N > 0 else L_init, L_ce)
    grad_lag = ca.vertcat(ca.vec(glag_st), glag_N)
    H = ca.MX(_hessian_pattern(hess_k.sparsity(), hess_N.sparsity(), tr), ca.vertcat(ca.vec(Hnz), Hnz_N))

    gamma = lf * f + ca.dot(lg, g)
    xp, lam = ["x", "p"], ["x", "p", "lam_f", "lam_g"]
    return [
        ca.Function("nlp", [x, p], [f, g], xp, ["f", "g"]),
        ca.Function("nlp_f", [x, p], [f], xp, ["f"]),
        ca.Function("nlp_g", [x, p], [g], xp, ["g"]),
        ca.Function("nlp_grad_f", [x, p], [grad_f], xp, ["grad_f_x"]),
        ca.Function("nlp_jac_g", [x, p], [g2, J], xp, ["g", "jac_g_x"]),
        ca.Function("nlp_hess_l", [x, p, lf, lg], [grad_lag, H], lam, ["grad_gamma_x", "hess_gamma_x_x"]),
        ca.Function("nlp_grad", [x, p, lf, lg], [f, g, grad_lag, ca.densify(ca.gradient(gamma, p))], lam,
                    ["f", "g", "grad_gamma_x", "grad_gamma_p"]),
    ]


SQP_FUNCTIONS = ("nlp_fg", "nlp_jac_fg", "nlp_grad", "mpfc_sqp_hess")
"""The functions :func:`stagewise_sqp` returns, in that order."""


def stagewise_sqp_supported(tr: Transcription, exact: bool = False) -> bool:
    """True when :func:`stagewise_sqp` takes ``tr``: the ``"bounds"`` layout, no slacks, and for
    the Gauss-Newton Hessian (``exact`` False) a least-squares cost."""
    return (tr.layout == "bounds" and not tr.ocp.soft and not tr.slack_index and tr.horizon >= 1
            and (exact or (tr.residual is not None and tr.ocp.Es is not None)))


def stagewise_sqp(tr: Transcription, exact: bool = False) -> list[ca.Function]:
    """The functions CasADi's sqpmethod evaluates for ``tr``, built from per-stage functions.

    Parameters
    ----------
    tr
        A transcription in the ``"bounds"`` layout (``sqp``'s: z0 fixed by its bounds, the
        dynamics rows ``F(z_k, w_k) - z_{k+1}`` of stage k followed by its path constraints,
        the terminal rows last) without soft constraints.
    exact
        The Hessian of the Lagrangian (``SqpSettings(hessian="exact")``) instead of the Gauss-Newton
        ``2 J'J`` of the least-squares residual.

    Returns
    -------
    list of casadi.Function
        MX functions named as in :data:`SQP_FUNCTIONS`, with nlpsol's input and output names:
        ``nlp_fg(x, p) -> (f, g)``, ``nlp_jac_fg(x, p) -> (f, grad_f_x, g, jac_g_x)``,
        ``nlp_grad(x, p, lam_f, lam_g) -> (f, g, grad_gamma_x, grad_gamma_p)`` (found by name
        in the compiled library) and ``mpfc_sqp_hess(x, p, lam_f, lam_g) -> hess_gamma_x_x``
        (sqpmethod's ``hess_lag``). Each stage's Jacobian columns and Hessian block are SX
        functions called in a serial ``map``, so that the generated code does not grow with
        the horizon; the values equal the whole NLP's derivatives (tested to rounding).
    """
    ocp = tr.ocp
    if not stagewise_sqp_supported(tr, exact):
        raise ConfigurationError(
            f"stage-wise sqp: expected the 'bounds' layout without soft constraints{'' if exact else ' and a least-squares cost'}, "
            f"got layout {tr.layout!r}")
    N, nz, nw = tr.horizon, ocp.nz, ocp.nw
    nv = nz + nw
    st = _stage(tr, -1)
    z, w, q, d, zn, v = st.z, st.w, st.q, st.d, st.z_next, st.v
    cost, residual, gk, ce, E = st.cost, st.residual, st.rows, st.terminal_rows, st.terminal_cost
    ng_k = gk.numel()
    nce = ce.numel()
    # the Jacobian's columns of stage k >= 1: the previous stage's dynamics rows (-I in z_k),
    # then its own rows; stage 0 has only its own (z0 is fixed by its bounds, no rows)
    jac_k = ca.jacobian(gk, v)
    cols_k = ca.vertcat(ca.horzcat(-ca.SX.eye(nz), ca.SX(nz, nw)), jac_k)
    cols_N = ca.vertcat(-ca.SX.eye(nz), ca.jacobian(ce, z))
    lam_f = ca.SX.sym("lam_f")
    lam_k = ca.SX.sym("lam", ng_k)
    lam_ce = ca.SX.sym("lam_ce", nce)
    if exact:
        hess_k = ca.hessian(lam_f * cost + ca.dot(lam_k, gk), v)[0]
        hess_N = ca.hessian(lam_f * E + ca.dot(lam_ce, ce), z)[0]
    else:  # 2 J'J of the residual, stage by stage (each residual row depends on one stage's z, w)
        assert ocp.Es is not None  # stagewise_sqp_supported
        jr = ca.jacobian(residual, v)
        jrN = ca.jacobian(ocp.Es(z, d), z)
        hess_k = 2 * lam_f * ca.mtimes(jr.T, jr)
        hess_N = 2 * lam_f * ca.mtimes(jrN.T, jrN)
    stage_fg = _sx("mpfc_sqp_stage_fg", [z, w, zn, q, d], [cost, gk])
    stage_jac = _sx("mpfc_sqp_stage_jac", [z, w, zn, q, d],
                    [cost, ca.densify(ca.gradient(cost, v)), gk, _nonzeros(cols_k)])
    stage_hess = _sx("mpfc_sqp_stage_hess", [z, w, q, d, lam_f, lam_k], [_nonzeros(hess_k)])
    term_fg = _sx("mpfc_sqp_term_fg", [z, d], [E, ce])
    term_jac = _sx("mpfc_sqp_term_jac", [z, d], [E, ca.densify(ca.gradient(E, z)), ce, _nonzeros(cols_N)])
    term_hess = _sx("mpfc_sqp_term_hess", [z, d, lam_f, lam_ce], [_nonzeros(hess_N)])

    nx, ng = tr.n_variables, tr.n_constraints
    if nx != N * nv + nz or ng != N * ng_k + nce:  # pragma: no cover - a layout change in transcription
        raise AssertionError("stage-wise sqp: the transcription's layout is not the one assumed")
    sp = _split(tr)
    x, p, lf, lg, Z, W, zN, Zn, Q, D = sp.x, sp.p, sp.lam_f, sp.lam_g, sp.Z, sp.W, sp.z_N, sp.Z_next, sp.Q, sp.D
    L_st, L_ce = ca.reshape(lg[: N * ng_k], ng_k, N), lg[N * ng_k:]

    fs, gs = _mapped(stage_fg, N, [4], [0])(Z, W, Zn, Q, D)
    fN, gN = term_fg(zN, D)
    f = fs + fN
    g = ca.vertcat(ca.vec(gs), gN)

    f2, gf, g2, Jk = _mapped(stage_jac, N, [4], [0])(Z, W, Zn, Q, D)
    own = np.flatnonzero(np.asarray(cols_k.sparsity().get_triplet()[0]) >= nz)  # stage 0: jac_k's nonzeros
    f2N, gfN, g2N, JN = term_jac(zN, D)
    jac_blocks = [(jac_k.sparsity(), np.arange(ng_k), 0)]
    for k in range(1, N):
        jac_blocks.append((cols_k.sparsity(), np.r_[(k - 1) * ng_k + np.arange(nz), k * ng_k + np.arange(ng_k)], k * nv))
    jac_blocks.append((cols_N.sparsity(), np.r_[(N - 1) * ng_k + np.arange(nz), N * ng_k + np.arange(nce)], N * nv))
    J = ca.MX(_block_pattern(jac_blocks, ng, nx),
              ca.vertcat(Jk[own.tolist(), 0], ca.vec(Jk[:, 1:]) if N > 1 else ca.MX(0, 1), JN))
    grad_f = ca.vertcat(ca.vec(gf), gfN)

    Hnz = _mapped(stage_hess, N, [3, 4], [])(Z, W, Q, D, lf, L_st)
    HnzN = term_hess(zN, D, lf, L_ce)
    H = ca.MX(_hessian_pattern(hess_k.sparsity(), hess_N.sparsity(), tr), ca.vertcat(ca.vec(Hnz), HnzN))

    gamma = lf * f + ca.dot(lg, g)  # one reverse sweep through the maps (no colored directions)
    xp, lam = ["x", "p"], ["x", "p", "lam_f", "lam_g"]
    return [
        ca.Function("nlp_fg", [x, p], [f, g], xp, ["f", "g"]),
        ca.Function("nlp_jac_fg", [x, p], [f2 + f2N, grad_f, ca.vertcat(ca.vec(g2), g2N), J], xp,
                    ["f", "grad_f_x", "g", "jac_g_x"]),
        ca.Function("nlp_grad", [x, p, lf, lg], [f, g, ca.densify(ca.gradient(gamma, x)), ca.densify(ca.gradient(gamma, p))],
                    lam, ["f", "g", "grad_gamma_x", "grad_gamma_p"]),
        ca.Function("mpfc_sqp_hess", [x, p, lf, lg], [H], lam, ["hess_gamma_x_x"]),
    ]
