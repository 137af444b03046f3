# The symbolic code below reuses one builder for SX and MX expressions and indexes optional
# model functions checked in check_supported; CasADi's stubs type SX and MX apart.
# mypy: disable-error-code="assignment,misc,list-item,call-overload,return-value"
"""A Gauss-Newton SQP iteration whose QP is solved by a Riccati interior point, as one Function.

The per-step OCP in the ``"bounds"`` layout has, after linearization at a guess
``(z_k, w_k)``, the QP of an optimal control problem with stage variables ``y_k = (dz_k, dw_k)``::

    min   sum_k 1/2 y_k' H_k y_k + h_k' y_k  (+ terminal 1/2 dz_N' H_N dz_N + h_N' dz_N)
    s.t.  dz_{k+1} = A_k dz_k + B_k dw_k + b_k,   dz_0 = z_init - z_0,
          lb_k <= y_k + (z_k, w_k) <= ub_k,       c_k + C_k y_k <= c_ub (and >= c_lb)

with ``H_k = 2 J_k' J_k`` from the least-squares residual (Gauss-Newton; the gradient of terms
whose outer function is linear, the progress reward, is added to ``h_k`` with no curvature: a
generalized Gauss-Newton Hessian, see ``OCP.linear_terms``). This module solves
it by Mehrotra's predictor-corrector interior point, each Newton system by a Riccati recursion
over the stages (factorized once per iteration, used for both the predictor and the
corrector), so that one iteration costs O(N) small dense operations. One interior-point
iteration is an MX function whose per-stage SX functions (the sparsity of A, B, H and C kept
inside them) are called by ``map`` and ``mapaccum``: each is generated once and called in a
loop, so that the generated code does not grow with the horizon (up to N = 30 the iteration
is expanded to SX instead, every stage inlined: 1.7-1.9x faster per step); an SQP iteration — the QP, up to ``ipm_iterations``
interior-point iterations (a CasADi Switch skips the rest once the QP is solved), the update
of the guess and the linearization at the new point — is one MX Function, generated as C and
compiled: one call from Python per SQP iteration. The interior point can start from an
earlier QP's slacks and multipliers (the previous SQP iteration's, or the previous step's
shifted by a stage).

Inequalities are written per stage as ``G_k y_k <= g_k`` with ``G_k = [I; -I; C_k; -C_k]``;
rows with an infinite bound are masked out (mask 0: slack 1, multiplier 0, no contribution).
The terminal stage is padded to the shape of the others (a dummy input with zero weight,
masked), so that all stage arrays have ``N + 1`` columns.

Soft constraints (:mod:`mpfc.problem.soft`) are rows ``c_s + C_s y - sigma <= 0`` below the
hard ones, each with its own slack ``sigma >= 0`` and the linear cost ``w sigma``: two more
rows of the interior point per soft row (the row, and sigma's bound), eliminated in their stage
(see ``_barrier_functions``), so that the Riccati recursion is the same size with and without
them. The QP's cost and the SQP's merit function include ``w max(h, 0)``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.ocp.transcription import Transcription

__all__ = [
    "RiccatiSQP", "WarmStart", "LinearizeOut", "ShiftedOut", "IterateOut", "PreparationOut", "FeedbackOut", "FastOut", "StageFunctions",
    "build_sqp_iteration", "build_stage_functions", "build_ipm_iteration", "check_supported",
]

TAU = 0.995  # fraction to the boundary
SLACK_MIN = 1e-2  # initial slacks are at least this
MU0 = 1e-2  # initial multipliers are MU0 / slack
WARM_PUSH = 1e-3  # a warm-started slack or multiplier is at least this
NEAR_PUSH = 1e-9  # ... and at least this where the SQP is near its solution (WarmStart.NEAR)
MU_FLOOR = 1e-9  # the centering target never goes below this (see below)
QP_MU_STOP = 2e-9  # the interior point stops when the mean complementarity is below this
QP_RESIDUAL_STOP = 1e-12  # ... and this fraction of the initial residuals is left
FIRST_BLOCK = 4  # interior-point iterations in the first block; the rest in nested blocks of
# FIRST_BLOCK, then twice the previous block's size, each entered only while the QP is unsolved
# Why a floor: at an active bound the barrier weight lam/s grows like lam^2/mu; in the Riccati
# recursion P = Q + A'PA - S'R^-1 S it cancels against itself, with an error of about
# eps * lam^2 / mu. At mu = 1e-13 (lam ~ 300 on the robot's theta bound) that error is O(100)
# and the QP's solution is no longer a descent direction; at mu >= 1e-9 it is below 1e-2
# against P's entries of 1e2-1e5, and the constraints hold to s = mu / lam.


class WarmStart(enum.IntEnum):
    """Where the interior point starts: the ``warm`` input of ``iterate`` and ``rti_feedback``."""

    COLD = 0  #: slacks from the constraints (at least SLACK_MIN), multipliers MU0 / slack
    AS_GIVEN = 1  #: from ``ipm_start`` (the previous SQP iteration's interior point)
    SHIFTED = 2  #: from ``ipm_start`` shifted by a stage (the previous step's interior point)
    NEAR = 3  #: as AS_GIVEN, pushed off the boundary by NEAR_PUSH instead of WARM_PUSH (near the solution)
    SHIFTED_NEAR = 4  #: as SHIFTED, pushed off by NEAR_PUSH (the previous step ended near its solution)


# The outputs of the generated functions, by name: each NamedTuple's fields are the Function's
# output names (``name_out()``), in order, so that ``Out(*fn(*args))`` reads them by name.
class LinearizeOut(NamedTuple):
    """``linearize(x, p, m)``: the QP data at ``x`` and the cost, infeasibility and KKT residuals."""

    data: Any  #: the nonzeros of H, h, C, c, A, B, b and the stage costs per stage, packed
    f: Any  #: cost at x
    infeas: Any  #: l1 infeasibility (dynamics and general rows)
    pr: Any  #: largest constraint violation
    du: Any  #: largest entry of the Lagrangian's gradient for the stage-form multipliers m


class ShiftedOut(NamedTuple):
    """``linearize_shifted(x, p, data_prev)``: ``linearize``'s data, cost and infeasibility at ``x``,
    the shift of the point ``data_prev`` was made at (its middle stages taken from it)."""

    data: Any
    f: Any
    infeas: Any


class IterateOut(NamedTuple):
    """``iterate(x, p, data, ipm_start, warm)``: one SQP iteration (the QP, then ``linearize`` at x_next)."""

    x_next: Any  #: x + d, d the QP's solution
    m: Any  #: the QP's multipliers in stage form (the ``m`` input of ``linearize``)
    lam_x: Any  #: bound multipliers, CasADi's convention (> 0 at an upper bound)
    lam_g: Any  #: constraint multipliers (the costates on the dynamics rows)
    ipm_state: Any  #: slacks and multipliers of the last interior-point iterate
    mu: Any  #: mean complementarity of the last iterate (the QP is solved when it is small)
    slope: Any  #: grad f' d
    lam_max: Any  #: largest multiplier (for the merit function's penalty)
    step: Any  #: largest entry of d
    rho: Any  #: fraction of the interior point's initial residuals left
    ipm_iterations: Any  #: interior-point iterations run
    f: Any  #: ``linearize``'s outputs at x_next ...
    infeas: Any
    pr: Any
    du: Any
    data_next: Any


class PreparationOut(NamedTuple):
    """``rti_preparation(x, p)``: the QP data at the guess (no measurement needed)."""

    data: Any


class FastOut(NamedTuple):
    """``parts["fast"](x, p, data, ipm_state, K, plan, dz0)``: a solved QP's plan moved to the
    measured initial state along its gains, and whether that is the QP's solution there."""

    x_next: Any
    ipm_next: Any  #: the slacks and multipliers of the full Newton step
    f: Any  #: cost at x_next (the value of the returned plan)
    mu: Any  #: their mean complementarity
    ratio: Any  #: the largest ``abs(d slack / slack)`` and ``abs(d multiplier / multiplier)``: below 1, all stay positive


class FeedbackOut(NamedTuple):
    """``rti_feedback(x, p, data, ipm_start, warm)``: the QP alone, for the measured initial state in ``p``."""

    x_next: Any
    lam_x: Any
    lam_g: Any
    ipm_state: Any
    f: Any  #: cost at x_next (the value of the returned plan)
    mu: Any
    step: Any
    rho: Any
    ipm_iterations: Any


@dataclass(frozen=True, eq=False)
class RiccatiSQP:
    """The generated functions of the Gauss-Newton SQP (compile them with
    :func:`~mpfc.ocp.codegen.build_function`); each one's outputs are named as in its NamedTuple.

    ``linearize(x, p, m) ->`` :class:`LinearizeOut`
        The QP data at guess ``x`` (transcription layout; ``p`` the parameters).
    ``linearize_shifted(x, p, data_prev) ->`` :class:`ShiftedOut`
        The same at a guess ``x`` whose stages 1 .. N-2 (with z_{N-1}) are stages 2 .. N-1
        (with z_N) of the point ``data_prev`` was made at, bit for bit, and whose per-interval
        parameters are shifted the same way (the shifted plan of the next step): only stages
        0, N-1 and the terminal stage are linearized, the others are taken from ``data_prev``. The
        outputs are bitwise ``linearize``'s (the same stage function on the same numbers).
    ``iterate(x, p, data, ipm_start, warm) ->`` :class:`IterateOut`
        Solves the QP by at most ``ipm_iterations`` Mehrotra interior-point iterations
        (started as :class:`WarmStart` says) and linearizes at ``x_next``.
    ``merit(x, p) -> (f, infeas)``
        Cost and l1 infeasibility at ``x`` (for a backtracking line search).
    ``rti_preparation(x, p) ->`` :class:`PreparationOut`
        The preparation phase of a real-time iteration: the QP data at the shifted plan
        (whose initial stage is the predicted state). Uses only ``p``'s per-interval part.
    ``rti_feedback(x, p, data, ipm_start, warm) ->`` :class:`FeedbackOut`
        The feedback phase: ``iterate``'s QP without the linearization at ``x_next``; the
        measured initial state enters through ``p``.
    ``parts["gains"](data, ipm_state) -> K``, ``parts["correct"](x, data, K, dz0) -> x``
        The first-order sensitivity of a solved QP to its initial state (``rti.feedback=
        "sensitivity"``; see ``_Builder.sensitivity``).
    ``parts["fast"](x, p, data, ipm_state, K, plan, dz0) ->`` :class:`FastOut`
        The QP feedback's forward pass (``rti.feedback="qp"``; see ``_Builder.fast_feedback``).
    """

    linearize: ca.Function
    iterate: ca.Function
    merit: ca.Function
    rti_preparation: ca.Function
    rti_feedback: ca.Function
    parts: dict[str, ca.Function]
    linearize_shifted: ca.Function  # building blocks, for inspection (e.g. "ipm_iteration")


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




def _sx_function(name: str, inputs: list[ca.SX], outputs: list[ca.SX]) -> ca.Function:
    """An SX Function with common subexpressions merged (``cse``): the same values, fewer
    operations. AD of the model repeats sin/cos nodes: the robot's stage linearization has 46
    sines and 46 cosines, 14 of each after merging (3243 -> 2747 operations); merged nodes
    compute the same operation on the same operands, so every output is bitwise the same."""
    return ca.Function(name, inputs, outputs, {"cse": True})


INLINE_MAX_HORIZON = 30
"""Up to this horizon the interior-point iteration is expanded (stages inlined); above it, the
per-stage functions are called in loops: the default of the interpreted back-ends and the C
export (:attr:`BuildSettings.inline_max_horizon <mpfc.solvers.options.BuildSettings.inline_max_horizon>`)."""


def inline_stages(horizon: int, inline_max: int | None = None) -> bool:
    """Whether the interior point's per-stage functions are inlined: up to ``inline_max``
    (default :data:`INLINE_MAX_HORIZON`)."""
    return horizon <= (INLINE_MAX_HORIZON if inline_max is None else inline_max)


def check_supported(tr: Transcription) -> None:
    """Raise :class:`~mpfc.ConfigurationError` if the Riccati SQP cannot take this problem."""
    if tr.layout != "bounds":
        raise ConfigurationError(f"transcription: the Riccati SQP needs layout 'bounds', got {tr.layout!r}")
    if tr.residual is None or tr.ocp.Ls is None or tr.ocp.Es is None:
        raise ConfigurationError(
            "backend: 'riccati' needs a least-squares cost (the default quadratic cost) for its "
            f"Gauss-Newton Hessian; this problem has {tr.ocp.not_least_squares or 'a user stage or terminal cost'}: "
            "use 'sqp' with sqp.hessian='exact', or 'ipopt'"
        )
    ocp = tr.ocp
    if ocp.ce is not None and ocp.ce_lb is not None and np.any(np.asarray(ocp.ce_lb) >= 0):
        raise ConfigurationError(
            "backend: 'riccati' handles inequality constraints only; this problem has terminal "
            "equality constraints (terminal_on_path): use 'ipopt', 'fatrop' or 'sqp'"
        )


@dataclass(frozen=True)
class _Dims:
    """Sizes of the stage-wise QP: ``ny = nz + nw`` per stage, ``ncp`` hard general rows (padded),
    ``nsr = nss + nsw`` soft rows (the state groups' rows, then the others'), ``nC = ncp + nsr``
    rows of C, and ``ni = 2 ny + 2 ncp + 2 nsr`` inequality rows per stage (``nh`` hard ones, then
    the soft rows, then their slacks' rows ``sigma >= 0``)."""

    N: int
    nz: int
    nw: int
    nq: int
    nc: int
    nce: int
    nss: int = 0
    nsw: int = 0

    @property
    def ny(self) -> int:
        return self.nz + self.nw

    @property
    def ncp(self) -> int:
        return max(self.nc, self.nce)

    @property
    def nsr(self) -> int:
        return self.nss + self.nsw

    @property
    def nC(self) -> int:
        return self.ncp + self.nsr

    @property
    def nh(self) -> int:
        return 2 * self.ny + 2 * self.ncp

    @property
    def ni(self) -> int:
        return self.nh + 2 * self.nsr


@dataclass(frozen=True, eq=False)
class StageFunctions:
    """The per-stage SX functions that the QP and its interior point are built from.

    ``lin(z, w, q, d)`` / ``lin_n(z, d)``: the stage / terminal linearization (next state and its
    Jacobians A, B; Gauss-Newton Hessian H and gradient h; cost; general rows c and their
    Jacobian C). ``cost(z, w, q, d)`` / ``cost_n(z, d)``: the costs alone. ``modify``: the Newton
    system's Hessian and gradient with the barrier terms; ``recover``: slack and multiplier
    steps from a stage point, with the inverse step lengths to the boundary; ``initial``: cold
    slacks and multipliers; ``factor``, ``vector``, ``forward``: one stage of the Riccati
    factorization, of its vector recursion and of the forward sweep; ``grad``: the
    Lagrangian's gradient per stage without the dynamics; ``adjoint``: one stage of the
    costate recursion; ``adj_a``, ``adj_b``: A' pi and B' pi.
    """

    lin: ca.Function
    lin_n: ca.Function
    cost: ca.Function
    cost_n: ca.Function
    modify: ca.Function
    recover: ca.Function
    initial: ca.Function
    factor: ca.Function
    vector: ca.Function
    forward: ca.Function
    grad: ca.Function
    adjoint: ca.Function
    adj_a: ca.Function
    adj_b: ca.Function


def _dims(tr: Transcription) -> _Dims:
    ocp = tr.ocp
    nc = 0 if ocp.c is None else int(ocp.c.size1_out(0))
    nce = 0 if ocp.ce is None else int(ocp.ce.size1_out(0))
    nss = sum(g.rows for g in ocp.soft if g.state_only)
    nsw = sum(g.rows for g in ocp.soft if not g.state_only)
    return _Dims(tr.horizon, ocp.nz, ocp.nw, ocp.nq, nc, nce, nss, nsw)


def _soft_stage_rows(tr: Transcription, d: _Dims, z: ca.SX, w: ca.SX | None, dd: ca.SX) -> ca.SX:
    """The soft rows h <= 0 of a stage (``w`` None: the terminal stage, whose input groups' rows are 0):
    the state groups' (in the OCP's order), then the others'."""
    soft = tr.ocp.soft
    rows = [g.fn(z, dd) for g in soft if g.state_only]
    rows += [g.fn(z, w, dd) if w is not None else ca.SX.zeros(g.rows) for g in soft if not g.state_only]
    return ca.vertcat(*rows) if rows else ca.SX(0, 1)


def _lower_mirrored(M: ca.SX) -> ca.SX:
    """The symmetric matrix of ``M``'s lower triangle (its upper entries are never read, so the
    SX graph does not compute them)."""
    H = ca.SX(M.sparsity())
    rows, cols = M.sparsity().get_triplet()
    for i, j in zip(rows, cols, strict=True):
        H[i, j] = M[max(i, j), min(i, j)]
    return H


def _gauss_newton(J: ca.SX) -> ca.SX:
    """2 J'J from its lower triangle, mirrored: the same doubles as the full product (entry
    (i, j) and (j, i) sum the same products in the same order), with the upper triangle's
    products never formed (the robot's stage, a 56 x 7 residual Jacobian: 2,620 -> 2,115 operations)."""
    return _lower_mirrored(2 * ca.mtimes(J.T, J))


class _GaussNewton(NamedTuple):
    """A stage's Gauss-Newton Hessian 2 J'J and gradient 2 J' r of its residual r."""

    H: ca.SX
    grad: ca.SX


def _direct_gauss_newton(res: ca.SX, y: ca.SX) -> _GaussNewton:
    """From the stacked residual's Jacobian."""
    Jr = ca.jacobian(res, y)
    return _GaussNewton(_gauss_newton(Jr), 2 * ca.mtimes(Jr.T, res))


def _pointwise_gauss_newton(tr: Transcription, z: ca.SX, w: ca.SX, q: ca.SX, dd: ca.SX) -> _GaussNewton | None:
    """Point by point through the cost's quadrature (None without one): the residual stacks
    sqrt(c_i) Ls(v_i) at the points v_i = (z_i, w), so that 2 J'J = sum_i c_i T_i' G_i T_i with
    G_i = 2 Jl' Jl, the Gauss-Newton matrix of Ls in its own variables at v_i, and T_i = dv_i / dy.

    Ls depends on few of its variables (an arm's outputs on the joint positions and theta, not
    the velocities) and T_i is sparse (for a kinematic model, blocks of identities and step
    lengths): the Panda's stage, 224 residual rows over 23 variables, 65,232 -> about 20,000
    operations. The sum is in another order than the direct product's (equal to rounding)."""
    ocp, quad = tr.ocp, tr.quadrature
    if quad is None or ocp.Ls is None:
        return None
    nz = ocp.nz
    point = ca.SX.sym("point", nz)
    v = ca.vertcat(point, w)
    r = ocp.Ls(point, w, q, dd)
    Jl = ca.jacobian(r, v)
    local = ca.Function("rc_point", [point, w, q, dd], [2 * ca.mtimes(Jl.T, Jl), 2 * ca.mtimes(Jl.T, r)])
    y = ca.vertcat(z, w)
    P = quad.points(z, w, q, dd)
    H, g = ca.SX(y.numel(), y.numel()), ca.SX(y.numel(), 1)
    for i, c in enumerate(quad.weights):
        Gi, gi = local(P[:, i], w, q, dd)
        T = ca.jacobian(ca.vertcat(P[:, i], w), y)
        H = H + c * ca.mtimes(ca.mtimes(T.T, Gi), T)
        g = g + c * ca.mtimes(T.T, gi)
    return _GaussNewton(_lower_mirrored(H), g)


def _stage_gauss_newton(tr: Transcription, res: ca.SX, z: ca.SX, w: ca.SX, q: ca.SX, dd: ca.SX) -> _GaussNewton:
    """The stage's 2 J'J and 2 J' r, by whichever of :func:`_direct_gauss_newton` and
    :func:`_pointwise_gauss_newton` takes fewer operations (the arms': point by point; a model
    whose points depend densely on (z, w) may be cheaper directly)."""
    y = ca.vertcat(z, w)
    direct = _direct_gauss_newton(res, y)
    pointwise = _pointwise_gauss_newton(tr, z, w, q, dd)
    if pointwise is None:
        return direct

    def size(gn: _GaussNewton) -> int:  # (before merging subexpressions: the Panda's 1.4 s of cse, not 0.04 s)
        return int(ca.Function("rc_gn", [z, w, q, dd], [gn.H, gn.grad]).n_instructions())

    return pointwise if size(pointwise) < size(direct) else direct


def _linearization_functions(tr: Transcription, d: _Dims) -> tuple[ca.Function, ...]:
    """``lin``, ``lin_n``, ``cost``, ``cost_n`` of :class:`StageFunctions`."""
    ocp = tr.ocp
    nz, nw, ncp, ny = d.nz, d.nw, d.ncp, d.ny
    # (the design parameters dd, the same at every stage, are every function's last input)
    z, w, q, dd = ca.SX.sym("z", nz), ca.SX.sym("w", nw), ca.SX.sym("q", d.nq), ca.SX.sym("d", ocp.nd)
    y = ca.vertcat(z, w)
    zn, quad, res = tr.F(z, w, q, dd)
    gn = _stage_gauss_newton(tr, res, z, w, q, dd)
    if ocp.linear_terms:  # |res|^2 + linear terms: their gradient exact, their curvature zero (OCP.linear_terms)
        grad, stage_cost = ca.densify(ca.gradient(quad, y)), quad
    else:
        grad, stage_cost = gn.grad, ca.sumsqr(res)
    if d.nc:
        cv = ocp.c(z, w, dd)
        Cj = ca.jacobian(cv, y)
        cv = ca.vertcat(cv, ca.SX.zeros(ncp - d.nc))
        Cj = ca.vertcat(Cj, ca.SX(ncp - d.nc, ny))
    else:
        cv, Cj = ca.SX.zeros(ncp), ca.SX(ncp, ny)
    if d.nsr:  # the soft rows below the hard ones (C has nC = ncp + nsr rows)
        hs = _soft_stage_rows(tr, d, z, w, dd)
        cv, Cj = ca.vertcat(cv, hs), ca.vertcat(Cj, ca.jacobian(hs, y))
    lin = _sx_function(
        "rc_lin", [z, w, q, dd],
        [zn, ca.vec(ca.jacobian(zn, z)), ca.vec(ca.jacobian(zn, w)), ca.vec(gn.H),
         grad, stage_cost, cv, ca.vec(Cj)],
    )
    cost = _sx_function("rc_cost", [z, w, q, dd], [stage_cost])
    es = ocp.Es(z, dd)
    Je = ca.jacobian(es, z)
    HN = ca.diagcat(_gauss_newton(Je), ca.SX.zeros(nw, nw))
    hN = ca.vertcat(2 * ca.mtimes(Je.T, es), ca.SX.zeros(nw))
    if d.nce:
        ce = ocp.ce(z, dd)
        Ce = ca.horzcat(ca.jacobian(ce, z), ca.SX(d.nce, nw))
        ce = ca.vertcat(ce, ca.SX.zeros(ncp - d.nce))
        Ce = ca.vertcat(Ce, ca.SX(ncp - d.nce, ny))
    else:
        ce, Ce = ca.SX.zeros(ncp), ca.SX(ncp, ny)
    if d.nsr:
        hn = _soft_stage_rows(tr, d, z, None, dd)
        ce, Ce = ca.vertcat(ce, hn), ca.vertcat(Ce, ca.horzcat(ca.jacobian(hn, z), ca.SX(d.nsr, nw)))
    lin_n = _sx_function("rc_lin_n", [z, dd], [ca.vec(HN), hN, ca.sumsqr(es), ce, ca.vec(Ce)])
    cost_n = _sx_function("rc_cost_n", [z, dd], [ca.sumsqr(es)])
    return lin, lin_n, cost, cost_n


def build_stage_functions(tr: Transcription) -> StageFunctions:
    """The per-stage functions of ``tr``'s QP and its interior point (see :class:`StageFunctions`)."""
    d = _dims(tr)
    nz, nw, ny = d.nz, d.nw, d.ny
    lin, lin_n, cost, cost_n = _linearization_functions(tr, d)
    # per-stage functions, called by the MX interior-point iteration (generated once each: inlined
    # for N <= 30, the code grows with N: 1.2 MB of C at N = 20 against 0.35 MB, and is slower
    # per stage at N = 80, out of the instruction cache)
    # the Newton system's modified Hessian and gradient: H + G' S G, h + G'(lam + t/s - S g);
    # the data keep the sparsity of the linearization (stage and terminal patterns united)
    modify, recover, initial = _barrier_functions(lin, lin_n, d)
    factor, vector, forward = _riccati_functions(lin, d)
    # the Lagrangian's gradient per stage without the dynamics: H y + h + lam_y + C' lam_c
    nC = d.nC
    # (C with the sparsity of the linearization: the padding of the general rows is structural zeros)
    Hg, hg = ca.SX.sym("H", ny * ny), ca.SX.sym("h", ny)
    Cg = ca.SX.sym("C", lin.sparsity_out(7).unite(lin_n.sparsity_out(4)))
    yg, lyg, lcg = ca.SX.sym("y", ny), ca.SX.sym("lam_y", ny), ca.SX.sym("lam_c", nC)
    grad = _sx_function(
        "rc_grad_stage", [Hg, hg, Cg, yg, lyg, lcg],
        [ca.mtimes(ca.reshape(Hg, ny, ny), yg) + hg + lyg + ca.mtimes(ca.reshape(Cg, nC, ny).T, lcg)],
    )
    pig, gzg, Ag = ca.SX.sym("pi", nz), ca.SX.sym("gz", nz), ca.SX.sym("A", nz * nz)
    adjoint = _sx_function("rc_adjoint", [pig, gzg, Ag], [gzg + ca.mtimes(ca.reshape(Ag, nz, nz).T, pig)])
    Aa, Ba, pa = ca.SX.sym("A", nz * nz), ca.SX.sym("B", nz * nw), ca.SX.sym("pi", nz)
    adj_a = _sx_function("rc_adj_a", [Aa, pa], [ca.mtimes(ca.reshape(Aa, nz, nz).T, pa)])
    adj_b = _sx_function("rc_adj_b", [Ba, pa], [ca.mtimes(ca.reshape(Ba, nz, nw).T, pa)])
    return StageFunctions(lin, lin_n, cost, cost_n, modify, recover, initial, factor, vector, forward, grad,
                          adjoint, adj_a, adj_b)


def _barrier_functions(lin: ca.Function, lin_n: ca.Function, d: _Dims) -> tuple[ca.Function, ca.Function, ca.Function]:
    """``modify``, ``recover`` and ``initial`` of :class:`StageFunctions`.

    Rows ``G y <= g`` with slack ``s = g - G y >= 0`` and multiplier ``lam`` (complementarity
    ``s lam = t``, the centering target) are the hard rows, ``G = [I; -I; C_h; -C_h]``. A soft
    row ``c_s + C_s y <= sigma`` has its own slack variable ``sigma >= 0`` (multiplier ``nu``,
    ``sigma nu = t``) with the linear cost ``w sigma`` (``w``: the ``g`` entry of its slack's
    row). Its Newton step is eliminated row by row: with ``sig = lam / s`` and ``rho = nu /
    sigma``, the row enters the stage's Hessian with the weight ``sig rho / (sig + rho)`` (and its
    gradient with the matching term), so that the Riccati recursion keeps its size (as HPIPM's
    soft constraints); ``recover`` then gives ``d sigma`` and ``d nu`` per row.
    """
    ny, ncp, nh, nsr, ni = d.ny, d.ncp, d.nh, d.nsr, d.ni
    # the Newton system's modified Hessian and gradient: H + G' S G, h + G'(lam + t/s - S g);
    # the data keep the sparsity of the linearization (stage and terminal patterns united)
    Hs = ca.SX.sym("H", lin.sparsity_out(3).unite(lin_n.sparsity_out(0)))
    hs = ca.SX.sym("h", ny)
    Cs = ca.SX.sym("C", lin.sparsity_out(7).unite(lin_n.sparsity_out(4)))
    gs, ms, ss, ls, ts = (ca.SX.sym(n, ni) for n in ("g", "m", "s", "lam", "t"))
    C = ca.reshape(Cs, d.nC, ny)
    Ch = C[:ncp, :] if nsr else C
    G = ca.vertcat(ca.SX.eye(ny), -ca.SX.eye(ny), Ch, -Ch)
    # each row's 1/s, once per interior-point iteration (the expanded iteration merges the
    # four stage calls' copies), multiplied where a division by s was: 2 divisions per row and
    # iteration instead of 8 (2,134 -> ~600 at N = 20)
    inv_s = _reciprocal(ss)
    sig = ms * ls * inv_s

    def hard(v: ca.SX) -> ca.SX:  # the hard rows of a row vector (all of them without soft rows)
        return v[:nh] if nsr else v

    gh, mh, sh, lh, th, inv_sh, sigh = (hard(v) for v in (gs, ms, ss, ls, ts, inv_s, sig))
    Ht = ca.reshape(Hs, ny, ny) + ca.mtimes(ca.mtimes(G.T, ca.diag(sigh)), G)
    ht = hs + ca.mtimes(G.T, mh * (lh + th * inv_sh - sigh * gh))
    yp = ca.SX.sym("y_plus", ny)
    # recover the slack and multiplier steps from the new stage point y+
    ds = mh * (gh - ca.mtimes(G, yp) - sh)
    dl = mh * (th * inv_sh - lh - sigh * ds)  # (t - s lam - lam ds) / s
    # the initial slacks for the stage point y (0 for masked rows: slack 1, multiplier 0)
    init_s = mh * ca.fmax(gh - ca.mtimes(G, yp), SLACK_MIN) + (1 - mh)
    if nsr:
        i, j = slice(nh, nh + nsr), slice(nh + nsr, ni)  # the soft rows and their slacks' rows
        Cso, m, s, lam, sg, nu, gi, w = C[ncp:, :], ms[i], ss[i], ls[i], ss[j], ls[j], gs[i], gs[j]
        ti, tj, inv_si, inv_sg, sig_i, rho = ts[i], ts[j], inv_s[i], inv_s[j], sig[i], sig[j]
        inv_den = _reciprocal(sig_i + rho + (1 - m))  # a masked row: sig = rho = 0, 1 / 1
        Ht = Ht + ca.mtimes(ca.mtimes(Cso.T, ca.diag(sig_i * rho * inv_den)), Cso)
        ht = ht + ca.mtimes(Cso.T, m * ((ti * inv_si - sig_i * (gi - s + sg)) * rho + sig_i * (w - tj * inv_sg)) * inv_den)
        r = gi - ca.mtimes(Cso, yp) - s + sg
        dsg = m * (ti * inv_si + tj * inv_sg - w - sig_i * r) * inv_den
        ds_i = m * (r + dsg)
        ds = ca.vertcat(ds, ds_i, dsg)
        dl = ca.vertcat(dl, m * (ti * inv_si - lam - sig_i * ds_i), m * (tj * inv_sg - nu - rho * dsg))
        # the row's slack s starts at its margin (at least SLACK_MIN), sigma at its violation (at least
        # SLACK_MIN / w); the row's multiplier at MU0 / s, sigma's at w minus it (at least MU0 / sigma):
        # sigma's stationarity w - lam - nu = 0 holds from the start
        v = ca.mtimes(Cso, yp) - gi
        s0 = m * (ca.fmax(-v, 0) + SLACK_MIN) + (1 - m)
        sg0 = m * (ca.fmax(v, 0) + SLACK_MIN * _reciprocal(ca.fmax(w, 1))) + (1 - m)
        init_s = ca.vertcat(init_s, s0, sg0)
        init_l = ca.vertcat(mh * MU0 / hard(init_s), m * MU0 / s0, m * ca.fmax(w - MU0 / s0, MU0 / sg0))
    else:
        init_l = ms * MU0 / init_s
    nz = d.nz
    modify = _sx_function("rc_modify", [Hs, hs, Cs, gs, ms, ss, ls, ts],
                          [ca.vec(Ht[:nz, :nz]), ca.vec(Ht[nz:, :nz]), ca.vec(Ht[nz:, nz:]), ht[:nz], ht[nz:]])
    # the step to the boundary, as its inverse: the largest -ds/s (and -dl/lam) over the rows,
    # at least 0, so that the step length is 1 / max(r, 1) without a division by zero, a
    # branch or a guard per row (was min over ds < 0 of -s/ds: 9 operations per row, 2 of them
    # fmin, a libm call in the generated C; now 3, one of them fmax). A masked row has ds =
    # dl = 0 and lam = 0: its denominator is 1.
    rp = ca.mmax(ca.vertcat(-ds * inv_s, 0))
    rd = ca.mmax(ca.vertcat(-dl * _reciprocal(ls + (1 - ms)), 0))
    recover = _sx_function("rc_recover", [yp, gs, Cs, ms, ss, ls, ts], [ds, dl, rp, rd])
    initial = _sx_function("rc_initial", [yp, gs, Cs, ms], [init_s, init_l])
    return modify, recover, initial


def _reciprocal(x: ca.SX) -> ca.SX:
    """1/x, written 2/(2x) (the same double: both are one rounding of the same quotient, 2x
    is exact), so that CasADi keeps it as a node: it simplifies y*(1/x) back into y/x."""
    return 2 / (2 * x)


def _ldl(M: ca.SX) -> tuple[ca.SX, list[ca.SX]]:
    """Unit lower L and the reciprocals of D's entries, M = L D L', from M's lower triangle."""
    n = M.size1()
    L = ca.SX.eye(n)
    d: list[ca.SX] = []
    inv_d: list[ca.SX] = []
    for j in range(n):
        dj = M[j, j] - sum((L[j, k] * L[j, k] * d[k] for k in range(j)), ca.SX(0))
        d.append(dj)
        inv_d.append(_reciprocal(dj))
        for i in range(j + 1, n):
            L[i, j] = (M[i, j] - sum((L[i, k] * L[j, k] * d[k] for k in range(j)), ca.SX(0))) * inv_d[j]
    return L, inv_d


def _forward_substitution(L: ca.SX, B: ca.SX) -> ca.SX:
    """L^-1 B for unit lower triangular L."""
    X = ca.SX(B.shape[0], B.shape[1])
    for i in range(L.size1()):
        X[i, :] = B[i, :] - sum((L[i, k] * X[k, :] for k in range(i)), ca.SX.zeros(1, B.shape[1]))
    return X


def _backward_substitution(L: ca.SX, B: ca.SX) -> ca.SX:
    """L'^-1 B for unit lower triangular L."""
    n = L.size1()
    X = ca.SX(B.shape[0], B.shape[1])
    for i in range(n - 1, -1, -1):
        X[i, :] = B[i, :] - sum((L[k, i] * X[k, :] for k in range(i + 1, n)), ca.SX.zeros(1, B.shape[1]))
    return X


def _riccati_functions(lin: ca.Function, d: _Dims) -> tuple[ca.Function, ...]:
    """One stage of the Riccati factorization (matrix sweep), of its vector sweep (backwards)
    and of the forward sweep."""
    nz, nw = d.nz, d.nw
    Pv, pv = ca.SX.sym("P", nz * nz), ca.SX.sym("p", nz)
    Qv, Sv, Rv = ca.SX.sym("Q", nz * nz), ca.SX.sym("S", nw * nz), ca.SX.sym("R", nw * nw)
    Av, Bv, bv = ca.SX.sym("A", lin.sparsity_out(1)), ca.SX.sym("B", lin.sparsity_out(2)), ca.SX.sym("b", nz)
    qv, rv = ca.SX.sym("q", nz), ca.SX.sym("r", nw)
    P, A, B = ca.reshape(Pv, nz, nz), ca.reshape(Av, nz, nz), ca.reshape(Bv, nz, nw)
    PA, PB = ca.mtimes(P, A), ca.mtimes(P, B)
    # only the lower triangles of the symmetric Re, Qe and P_next are computed (the upper
    # entries of the products are never read, so the SX graph drops them), and P_next is
    # symmetric by construction (was: the full products, symmetrized by (M + M')/2)
    Re = ca.reshape(Rv, nw, nw) + ca.mtimes(B.T, PB)
    Se = ca.reshape(Sv, nw, nz) + ca.mtimes(B.T, PA)
    Qe = ca.reshape(Qv, nz, nz) + ca.mtimes(A.T, PA)
    # Re = L D L' (unit lower L, no pivoting: Re is positive definite, the Gauss-Newton
    # Hessian's input block plus barrier terms), 3 divisions for nw = 3 where the symbolic
    # solve for Re^-1 had 27; then V = L^-1 Se, K = -L'^-1 D^-1 V, P_next = Qe - V' D^-1 V
    L, inv_d = _ldl(Re)
    V = _forward_substitution(L, Se)
    W = ca.mtimes(ca.diag(ca.vertcat(*inv_d)), V)  # D^-1 V
    K = -_backward_substitution(L, W)
    VW = Qe - ca.mtimes(V.T, W)
    Pn = ca.SX(nz, nz)
    for i in range(nz):
        for j in range(i + 1):
            Pn[i, j] = Pn[j, i] = VW[i, j]
    Lf = ca.vertcat(*[L[i, j] for i in range(nw) for j in range(i)], *inv_d)  # the factors of Re
    factor = _sx_function("rc_factor", [Pv, Qv, Sv, Rv, Av, Bv], [ca.vec(Pn), ca.vec(K), Lf])
    Kv, Lv = ca.SX.sym("K", nw * nz), ca.SX.sym("Lf", Lf.numel())
    tt = ca.mtimes(P, bv) + pv
    re = rv + ca.mtimes(B.T, tt)
    qe = qv + ca.mtimes(A.T, tt)
    Ls = ca.SX.eye(nw)
    pos = 0
    for i in range(nw):
        for j in range(i):
            Ls[i, j] = Lv[pos]
            pos += 1
    kff = -_backward_substitution(Ls, ca.mtimes(ca.diag(Lv[pos:]), _forward_substitution(Ls, re)))  # -Re^-1 re
    pn = qe + ca.mtimes(ca.reshape(Kv, nw, nz).T, re)
    vector = _sx_function("rc_vector", [pv, Pv, qv, rv, Av, Bv, bv, Kv, Lv], [pn, kff])
    zs, kv = ca.SX.sym("z", nz), ca.SX.sym("kff", nw)
    wf = ca.mtimes(ca.reshape(Kv, nw, nz), zs) + kv
    forward = _sx_function("rc_forward", [zs, Kv, kv, Av, Bv, bv], [ca.mtimes(A, zs) + ca.mtimes(B, wf) + bv, wf])
    return factor, vector, forward


@dataclass(frozen=True, eq=False)
class _Masks:
    """Which inequality rows exist per stage (mask, ni x (N+1)) and their bounds."""

    mask: ca.DM
    ubm: ca.DM  # upper bounds of y (0 where none)
    lbm: ca.DM
    has_ub: ca.DM  # 1 where y has an upper bound (ny x (N+1))
    has_lb: ca.DM
    cub: ca.DM  # general rows: c <= c_ub (stages 0..N-1), ce <= 0 (stage N)
    clb: ca.DM  # ce_lb <= ce (stage N)
    mc_ub: ca.DM
    mc_lb: ca.DM
    count: float  # number of rows that exist (at least 1)
    soft: ca.DM  # which soft rows exist (nsr x (N+1): the state groups' at stages 1..N, the others' at 0..N-1)


def _masks(tr: Transcription, d: _Dims) -> _Masks:
    ocp, N, nz, ncp = tr.ocp, d.N, d.nz, d.ncp
    lb, ub, has_lb, has_ub, nc, nce = _stage_arrays(tr)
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
    soft = np.zeros((d.nsr, N + 1))
    soft[:d.nss, 1:] = 1.0  # never at stage 0: the measured state may violate anything
    soft[d.nss:, :N] = 1.0
    mask = np.vstack([has_ub, has_lb, m_cub, m_clb, soft, soft]).astype(float)
    mask[:nz, 0] = 0.0  # z0 is fixed by dz_0 = e0, its bounds do not apply
    mask[d.ny:d.ny + nz, 0] = 0.0
    return _Masks(ca.DM(mask), ca.DM(np.where(has_ub, ub, 0.0)), ca.DM(np.where(has_lb, lb, 0.0)),
                  ca.DM(has_ub.astype(float)), ca.DM(has_lb.astype(float)), ca.DM(cub),
                  ca.DM(clb), ca.DM(m_cub.astype(float)), ca.DM(m_clb.astype(float)), max(float(mask.sum()), 1.0),
                  ca.DM(soft))


def build_ipm_iteration(st: StageFunctions, tr: Transcription, inline: bool | None = None) -> ca.Function:
    """One Mehrotra predictor-corrector iteration of the QP as an MX Function.

    ``(y, s, lam, rho, H, h, C, g, A, B, b, e0) -> (y, s, lam, rho, go)``: stage points, slacks,
    multipliers and the fraction of the initial residuals left, for the QP data per stage
    (``g``: the inequality rows' right-hand sides); ``go`` is 1 while the QP is not solved
    (mean complementarity above QP_MU_STOP or residuals above QP_RESIDUAL_STOP). The stage functions are called in loops
    (``map``, ``mapaccum``), so its code is the same size at every horizon above
    :data:`INLINE_MAX_HORIZON`; up to it the iteration is expanded to straight-line SX (faster
    per call, larger code); each Newton system
    is solved by one Riccati factorization, used for the predictor and the corrector.
    """
    d = _dims(tr)
    N, nz, nw, ny, ni = d.N, d.nz, d.nw, d.ny, d.ni
    mk = _masks(tr, d)
    factor_sweep = st.factor.mapaccum("rc_factor_sweep", N, 1)
    vector_sweep = st.vector.mapaccum("rc_vector_sweep", N, 1)
    forward_sweep = st.forward.mapaccum("rc_forward_sweep", N, 1)
    modify_all = st.modify.map(N + 1)
    recover_all = st.recover.map(N + 1)
    lin_all = st.lin.map(N)
    sym = ca.MX.sym
    # the data keep the sparsity of the linearization (A, B, H, C): the stage functions'
    # inputs have it, and SX drops their products with structural zeros
    Hd = sym("H", ca.horzcat(lin_all.sparsity_out(3), st.lin_n.sparsity_out(0)))
    Cd = sym("C", ca.horzcat(lin_all.sparsity_out(7), st.lin_n.sparsity_out(4)))
    Ad, Bd = sym("A", lin_all.sparsity_out(1)), sym("B", lin_all.sparsity_out(2))
    hd, gd, bd, e0d = sym("h", ny, N + 1), sym("g", ni, N + 1), sym("b", nz, N), sym("e0", nz)
    Yd, Sd, Ld = sym("y", ny, N + 1), sym("s", ni, N + 1), sym("lam", ni, N + 1)
    Zero = ca.MX.zeros(ni, N + 1)
    rev = list(range(N - 1, -1, -1))
    mask, nmask = mk.mask, mk.count

    def newton(Qt: ca.MX, St: ca.MX, Rt: ca.MX, qt: ca.MX, rt: ca.MX, factors: tuple[ca.MX, ca.MX, ca.MX] | None
               ) -> tuple[ca.MX, tuple[ca.MX, ca.MX, ca.MX]]:
        """The stage points y+ of the Newton system, and the factors (computed if not given)."""
        if factors is None:
            factors = factor_sweep(Qt[:, N], Qt[:, rev], St[:, rev], Rt[:, rev], Ad[:, rev], Bd[:, rev])
        Ps, Ks, Lfs = factors  # Lfs: the L D L' factors of each stage's Re
        # P_{k+1} for k = N-1..0: P_N then the sweep's outputs P_{N-1}..P_1
        Pnext = ca.horzcat(Qt[:, N], Ps[:, : N - 1])
        _, kffs = vector_sweep(qt[:, N], Pnext, qt[:, rev], rt[:, rev], Ad[:, rev], Bd[:, rev], bd[:, rev],
                                Ks, Lfs)
        # back to the stage order 0..N-1 (the reversal is its own inverse)
        zsx, ws = forward_sweep(e0d, Ks[:, rev], kffs[:, rev], Ad, Bd, bd)
        Yp = ca.vertcat(ca.horzcat(e0d, zsx), ca.horzcat(ws, ca.MX.zeros(nw, 1)))
        return Yp, factors

    mu = ca.sum1(ca.sum2(Sd * Ld)) / nmask
    Qt, St, Rt, qt, rt = modify_all(Hd, hd, Cd, gd, mask, Sd, Ld, Zero)
    Yp, factors = newton(Qt, St, Rt, qt, rt, None)
    dS, dL, rp, rd = recover_all(Yp, gd, Cd, mask, Sd, Ld, Zero)
    # the longest steps in [0, 1] that keep s and lam nonnegative: 1 / max(1, largest -ds/s)
    a_p = 1.0 / ca.fmax(ca.mmax(rp), 1.0)
    a_d = 1.0 / ca.fmax(ca.mmax(rd), 1.0)
    mu_aff = ca.sum1(ca.sum2(mask * (Sd + a_p * dS) * (Ld + a_d * dL))) / nmask
    sigma = ca.fmin(1.0, (mu_aff / ca.fmax(mu, 1e-300)) ** 3)
    T = mask * (ca.fmax(sigma * mu, MU_FLOOR) - dS * dL)
    _, _, _, qt, rt = modify_all(Hd, hd, Cd, gd, mask, Sd, Ld, T)
    Yp, _ = newton(Qt, St, Rt, qt, rt, factors)
    dS, dL, rp, rd = recover_all(Yp, gd, Cd, mask, Sd, Ld, T)
    # ... a fraction TAU of the way to the boundary: min(1, TAU / r)
    a_p = TAU / ca.fmax(ca.mmax(rp), TAU)
    a_d = TAU / ca.fmax(ca.mmax(rd), TAU)
    rho = sym("rho")  # how much of the initial residuals is left: prod (1 - alpha)
    S_next, L_next, rho_next = Sd + a_p * dS, Ld + a_d * dL, rho * (1 - ca.fmin(a_p, a_d))
    # whether the next iteration is needed (computed here, in the iteration's own code, rather
    # than by MX reductions between the calls)
    mu_next = ca.sum1(ca.sum2(mask * S_next * L_next)) / nmask
    go = ca.logic_or(mu_next > QP_MU_STOP, rho_next > QP_RESIDUAL_STOP)
    fn = ca.Function("rc_ipm_iteration", [Yd, Sd, Ld, rho, Hd, hd, Cd, gd, Ad, Bd, bd, e0d],
                     [Yd + a_p * (Yp - Yd), S_next, L_next, rho_next, go],
                     ["y", "s", "lam", "rho", "H", "h", "C", "g", "A", "B", "b", "e0"],
                     ["y_next", "s_next", "lam_next", "rho_next", "go"])
    # short horizons: expanded to straight-line SX (every stage inlined), which runs 1.7-1.9x
    # faster per step at N = 20 than the loops (rti feedback 0.27-0.30 against 0.51 ms)
    # and compiles in ~20 s instead of ~5 s; long horizons keep the loops,
    # so that their code and compile time stay flat in N
    return fn.expand("rc_ipm_iteration", {"cse": True}) if (inline_stages(N) if inline is None else inline) else fn


@dataclass(frozen=True, eq=False)
class _QPData:
    """The QP at a guess, per stage (N+1 columns for H, h, C, c; N for A, B, b), and the
    stage costs (N+1 columns, the terminal cost last; not read by the QP: they let the next
    step's ``linearize_shifted`` sum the cost without evaluating the stages it takes over)."""

    H: ca.MX
    h: ca.MX
    C: ca.MX
    c: ca.MX
    A: ca.MX
    B: ca.MX
    b: ca.MX
    costs: ca.MX

    def items(self) -> list[ca.MX]:
        return [self.H, self.h, self.C, self.c, self.A, self.B, self.b, self.costs]


class _Solution(NamedTuple):
    """The QP's solution as the SQP functions read it (:meth:`_Builder.finish`)."""

    x_next: ca.MX
    lam_y: ca.MX
    lam_c: ca.MX
    costate: ca.MX
    lam_x: ca.MX
    lam_g: ca.MX
    m: ca.MX
    state: ca.MX  #: slacks and multipliers
    mu: ca.MX
    step: ca.MX
    slope: ca.MX  #: h' y
    lam_max: ca.MX


@dataclass(frozen=True, eq=False)
class _Point:
    """The QP data at a point, its cost, l1 infeasibility and largest violation."""

    qp: _QPData
    f: ca.MX
    infeas: ca.MX
    pr: ca.MX


class _Builder:
    """The MX expressions of the SQP functions for one transcription (see :func:`build_sqp_iteration`)."""

    def __init__(self, tr: Transcription, ipm_iterations: int, inline_max: int | None = None) -> None:
        self.tr = tr
        self.d = d = _dims(tr)
        self.mk = _masks(tr, d)
        self.ipm_iterations = ipm_iterations
        self.st = st = build_stage_functions(tr)
        N = d.N
        self.lin_all = st.lin.map(N)
        self.cost_all = st.cost.map(N)
        self.grad_all = st.grad.map(N + 1)
        self.adjoint_sweep = st.adjoint.mapaccum("rc_adjoint_sweep", max(N - 1, 1), 1)
        self.adj_a, self.adj_b = st.adj_a.map(N), st.adj_b.map(N)
        self.initial_all = st.initial.map(N + 1)
        self.inline = inline_stages(N, inline_max)
        self.ipm = build_ipm_iteration(st, tr, self.inline)
        self.ipm_chain = self._ipm_chain()
        self._stationarity_fn: ca.Function | None = None

    def _ipm_chain(self) -> ca.Function:
        """``(go, y, s, lam, rho, H, h, C, g, A, B, b, e0) -> (y, s, lam, rho, count)``: up to
        ``ipm_iterations`` interior-point iterations, each run only while ``go`` (a Switch: the
        generated code branches). A skipped call still copies its arguments, so the iterations
        come in nested blocks, each entered (one Switch) only while the QP is unsolved: a QP
        solved in 4 iterations costs one skipped block. Their sizes double (4, 4, 8, 16, ...):
        each level of nesting keeps its own work arrays (with blocks of 4 the iterate
        function's work was 53,160 doubles at N = 20 against 19,674 before; 12 levels), so the
        depth grows with the logarithm of ``ipm_iterations``."""
        ins = self.ipm.mx_in()
        zero = ca.MX(0)
        skip = ca.Function("rc_ipm_skip", ins, [*ins[:4], zero])
        maybe = ca.Function.conditional("rc_ipm_maybe", [skip], self.ipm)
        total = self.ipm_iterations
        sizes = [min(total, FIRST_BLOCK)]
        while sum(sizes) < total:
            sizes.append(min(FIRST_BLOCK if len(sizes) == 1 else 2 * sizes[-1], total - sum(sizes)))
        inner: ca.Function | None = None
        for j in range(len(sizes) - 1, -1, -1):  # the innermost block first
            go = ca.MX.sym("go")
            syms = [go, *(ca.MX.sym(f"a{i}", v.sparsity()) for i, v in enumerate(ins))]
            Y, S, L, rho = syms[1:5]
            data = syms[5:]
            count = ca.MX(0)
            for _ in range(sizes[j]):
                count = count + go
                Y, S, L, rho, go = maybe(go, Y, S, L, rho, *data)
            if inner is not None:
                keep = ca.Function(f"rc_ipm_block{j + 1}_skip", syms, [*syms[1:5], zero])
                Y, S, L, rho, n_in = ca.Function.conditional(f"rc_ipm_block{j + 1}_maybe", [keep], inner)(
                    go, go, Y, S, L, rho, *data)
                count = count + n_in
            inner = ca.Function(f"rc_ipm_block{j}", syms, [Y, S, L, rho, count])
        assert inner is not None
        return inner

    def block(self, name: str, inputs: list[ca.MX], outputs: list[ca.MX], args: list[ca.MX] | None = None
              ) -> list[ca.MX]:
        """``outputs`` as one Function of the symbols ``inputs``, called on ``args`` (default:
        the symbols themselves): expanded to SX
        (with merged subexpressions) where the stages are inlined, so that the MX operations
        on whole stage arrays (masks, copies, reshapes, dense products) become straight-line
        code on the nonzeros."""
        fn = ca.Function(name, inputs, outputs)
        if self.inline:
            fn = fn.expand(name, {"cse": True})
        return list(fn.call(inputs if args is None else args))

    # -- the stage view of a point, its linearization and KKT residual ------------------------
    def stages(self, X: ca.MX, Pp: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
        """Z (nz x N+1), W (nz x N), the per-interval parameters and e0 = measured - z_0."""
        d, tr = self.d, self.tr
        Zm = ca.reshape(X[tr.z_index.ravel().tolist()], d.nz, d.N + 1)
        Wm = ca.reshape(X[tr.w_index.ravel().tolist()], d.nw, d.N)
        return Zm, Wm, ca.reshape(Pp[d.nz:tr.d_start], d.nq, d.N), Pp[:d.nz] - Zm[:, 0]

    def bounds(self, Pp: ca.MX, side: str) -> ca.MX:
        """The bounds of y_k per stage (ny x (N+1)) from the design parameters in ``Pp`` (0 where
        there is none: which bounds are finite is in the mask, structure)."""
        design, N = self.tr.design, self.d.N
        if f"z_{side}" not in design:  # a bound OCP: the bounds are constants
            return self.mk.ubm if side == "ub" else self.mk.lbm
        Dp = Pp[self.tr.d_start:]
        zb, wb = Dp[design.index(f"z_{side}")], Dp[design.index(f"w_{side}")]
        finite = self.mk.has_ub if side == "ub" else self.mk.has_lb
        return finite * ca.vertcat(ca.repmat(zb, 1, N + 1), ca.repmat(wb, 1, N + 1))

    def linearize(self, X: ca.MX, Pp: ca.MX) -> _Point:
        """The QP data at X, the cost, the l1 infeasibility and the largest violation."""
        Zm, Wm, Qm, _ = self.stages(X, Pp)
        Dp = Pp[self.tr.d_start:]
        Fz, Avs, Bvs, Hv, hv, costs, cvs, Cvs = self.lin_all(Zm[:, :-1], Wm, Qm, Dp)
        HvN, hvN, costN, ceN, CeN = self.st.lin_n(Zm[:, -1], Dp)
        return self._point(_QPData(ca.horzcat(Hv, HvN), ca.horzcat(hv, hvN), ca.horzcat(Cvs, CeN),
                                   ca.horzcat(cvs, ceN), Avs, Bvs, Fz - Zm[:, 1:], ca.horzcat(costs, costN)), Pp)

    def linearize_shifted(self, X: ca.MX, Pp: ca.MX, prev: _QPData) -> _Point:
        """:meth:`linearize` at X, the shift of the point ``prev`` was made at: stages 0 and
        N-1 and the terminal stage linearized, stages 1 .. N-2 taken from ``prev``'s 2 .. N-1
        (18 of the robot's 20 stage linearizations skipped at N = 20)."""
        N = self.d.N
        Zm, Wm, Qm, _ = self.stages(X, Pp)
        Dp = Pp[self.tr.d_start:]
        ends = [0] if N == 1 else [0, N - 1]
        new = [self.st.lin(Zm[:, k], Wm[:, k], Qm[:, k], Dp) for k in ends]
        HvN, hvN, costN, ceN, CeN = self.st.lin_n(Zm[:, -1], Dp)

        def stages(j: int, old: ca.MX) -> ca.MX:  # lin's output j at stages 0 .. N-1
            return new[0][j] if N == 1 else ca.horzcat(new[0][j], old[:, 2:N], new[1][j])

        b_ends = [new[i][0] - Zm[:, k + 1] for i, k in enumerate(ends)]
        b = b_ends[0] if N == 1 else ca.horzcat(b_ends[0], prev.b[:, 2:N], b_ends[1])
        H, C, c = stages(3, prev.H[:, :N]), stages(7, prev.C[:, :N]), stages(6, prev.c[:, :N])
        return self._point(_QPData(ca.horzcat(H, HvN), ca.horzcat(stages(4, prev.h[:, :N]), hvN),
                                   ca.horzcat(C, CeN), ca.horzcat(c, ceN), stages(1, prev.A), stages(2, prev.B), b,
                                   ca.horzcat(stages(5, prev.costs[:, :N]), costN)), Pp)

    def _point(self, qp: _QPData, Pp: ca.MX) -> _Point:
        """The cost, l1 infeasibility and largest violation of the QP data ``qp``; with soft rows the
        cost includes their exact penalty ``w max(h, 0)`` (the cost with the slacks at their least)."""
        mk, d, N = self.mk, self.d, self.d.N
        ncp = d.ncp
        bdyn, cv = qp.b, (qp.c[:ncp, :] if d.nsr else qp.c)
        cviol = ca.fmax(mk.mc_ub * (cv - mk.cub), 0) + ca.fmax(mk.mc_lb * (mk.clb - cv), 0)
        infeas = ca.sum1(ca.sum2(ca.fabs(bdyn))) + ca.sum1(ca.sum2(cviol))
        pr = ca.fmax(ca.mmax(ca.fabs(bdyn)), ca.mmax(cviol)) if ncp else ca.mmax(ca.fabs(bdyn))
        f = ca.sum2(qp.costs[:, :N]) + qp.costs[:, N]
        if d.nsr:
            f = f + self.soft_penalty(qp.c[ncp:, :], Pp)
        return _Point(qp, f, infeas, pr)

    def soft_weights(self, Pp: ca.MX) -> ca.MX:
        """The L1 weight of each soft row per stage (nsr x (N+1), 0 where the row does not exist):
        the design parameter ``soft.NAME`` where the OCP has one, else the group's weight."""
        design, D = self.tr.design, Pp[self.tr.d_start:]
        soft = self.tr.ocp.soft
        order = [g for g in soft if g.state_only] + [g for g in soft if not g.state_only]
        col = ca.vertcat(*[ca.repmat(D[design.index(f"soft.{g.name}")] if f"soft.{g.name}" in design
                                     else ca.MX(g.weight), g.rows, 1) for g in order])
        return self.mk.soft * ca.repmat(col, 1, self.d.N + 1)

    def soft_penalty(self, h: ca.MX, Pp: ca.MX) -> ca.MX:
        """sum of w max(h, 0) over the soft rows ``h`` (nsr x (N+1)) that exist."""
        return ca.sum1(ca.sum2(self.soft_weights(Pp) * ca.fmax(h, 0)))

    def cost(self, X: ca.MX, Pp: ca.MX) -> ca.MX:
        """The cost at X alone (no derivatives), with the soft rows' penalty."""
        Zm, Wm, Qm, _ = self.stages(X, Pp)
        Dp = Pp[self.tr.d_start:]
        f = ca.sum2(self.cost_all(Zm[:, :-1], Wm, Qm, Dp)) + self.st.cost_n(Zm[:, -1], Dp)
        if self.d.nsr:
            f = f + self.soft_penalty(self.soft_rows_at(X, Pp), Pp)
        return f

    def soft_rows_at(self, X: ca.MX, Pp: ca.MX) -> ca.MX:
        """The soft rows h at X (nsr x (N+1), nonlinear, not their linearization)."""
        d, tr = self.d, self.tr
        Zm, Wm, _, _ = self.stages(X, Pp)
        Dp = Pp[tr.d_start:]
        z, w, dd = ca.SX.sym("z", d.nz), ca.SX.sym("w", d.nw), ca.SX.sym("d", tr.ocp.nd)
        rows = _sx_function("rc_soft_rows", [z, w, dd], [_soft_stage_rows(tr, d, z, w, dd)])
        rows_n = _sx_function("rc_soft_rows_n", [z, dd], [_soft_stage_rows(tr, d, z, None, dd)])
        return ca.horzcat(rows.map(d.N)(Zm[:, :-1], Wm, Dp), rows_n(Zm[:, -1], Dp))

    def stationarity(self, qp: _QPData, lam_y: ca.MX, lam_c: ca.MX, costate: ca.MX) -> ca.MX:
        """Largest entry of the Lagrangian's gradient (z0's entries left out: z0 is fixed); one
        block (see :meth:`block`) of the packed QP data and the multipliers."""
        if self._stationarity_fn is None:
            Dv, qs = self.data_symbol(qp)
            ms = [ca.MX.sym(n, v.sparsity()) for n, v in (("lam_y", lam_y), ("lam_c", lam_c), ("costate", costate))]
            fn = ca.Function("rc_stationarity", [Dv, *ms], [self._stationarity(qs, *ms)])
            self._stationarity_fn = fn.expand("rc_stationarity", {"cse": True}) if self.inline else fn
        return self._stationarity_fn(self.pack(qp), lam_y, lam_c, costate)

    def _stationarity(self, qp: _QPData, lam_y: ca.MX, lam_c: ca.MX, costate: ca.MX) -> ca.MX:
        d = self.d
        nz, N = d.nz, d.N
        g0 = self.grad_all(qp.H, qp.h, qp.C, ca.MX.zeros(d.ny, N + 1), lam_y, lam_c)  # at the point: y = 0
        dyn_z = ca.horzcat(self.adj_a(qp.A, costate), ca.MX.zeros(nz, 1)) - ca.horzcat(ca.MX.zeros(nz, 1), costate)
        dyn_w = ca.horzcat(self.adj_b(qp.B, costate), ca.MX.zeros(d.nw, 1))
        rz = g0[:nz, :] + dyn_z
        rw = g0[nz:, :] + dyn_w
        return ca.fmax(ca.mmax(ca.fabs(rz[:, 1:])), ca.mmax(ca.fabs(rw[:, :N])))

    # -- the data vector: inputs and outputs are packed into a few vectors (each DM crossing the
    # Python boundary costs microseconds) ---------------------------------------------------
    def data_symbol(self, like: _QPData) -> tuple[ca.MX, _QPData]:
        """A symbol for the packed nonzeros of QP data shaped like ``like``, and its unpacked view."""
        shapes = [v.sparsity() for v in like.items()]
        Dv = ca.MX.sym("data", sum(sp.nnz() for sp in shapes))
        parts, pos = [], 0
        for sp in shapes:
            n = sp.nnz()
            parts.append(ca.MX(sp, Dv[pos:pos + n]) if n else ca.MX(sp))
            pos += n
        return Dv, _QPData(*parts)

    @staticmethod
    def pack(qp: _QPData) -> ca.MX:
        return ca.vertcat(*[ca.vec(v.nz[:]) if v.nnz() else ca.MX(0, 1) for v in qp.items()])

    def multiplier_symbol(self) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
        """The stage-form multipliers ``m`` (bounds, general rows, costates) and their views."""
        d = self.d
        ny, ncp, nz, N = d.ny, d.nC, d.nz, d.N
        Mv = ca.MX.sym("m", ny * (N + 1) + ncp * (N + 1) + nz * N)
        My = ca.reshape(Mv[: ny * (N + 1)], ny, N + 1)
        Mc = ca.reshape(Mv[ny * (N + 1): (ny + ncp) * (N + 1)], ncp, N + 1)
        Mp = ca.reshape(Mv[(ny + ncp) * (N + 1):], nz, N)
        return Mv, My, Mc, Mp

    # -- the QP by the interior point ------------------------------------------------------------
    def rhs(self, X: ca.MX, Pp: ca.MX, qp: _QPData) -> ca.MX:
        """The inequality rows' right-hand sides g (ni x N+1) of the QP at ``X``: G y <= g."""
        d, mk = self.d, self.mk
        Zm, Wm, _, _ = self.stages(X, Pp)
        Yg = ca.vertcat(Zm, ca.horzcat(Wm, ca.MX.zeros(d.nw, 1)))
        ch = qp.c[:d.ncp, :] if d.nsr else qp.c
        # the soft rows c_s + C_s y - sigma <= 0, and in their slacks' rows the slacks' weights
        soft = [-qp.c[d.ncp:, :], self.soft_weights(Pp)] if d.nsr else []
        return mk.mask * ca.vertcat(self.bounds(Pp, "ub") - Yg, Yg - self.bounds(Pp, "lb"), mk.cub - ch,
                                    ch - mk.clb, *soft)

    def solve_qp(self, X: ca.MX, Pp: ca.MX, Dv: ca.MX, qp: _QPData, W0: ca.MX, warm: ca.MX
                 ) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX, ca.MX, ca.MX]:
        """Stage points Y, slacks S, multipliers L, rho, iterations run and the final mu, for the
        QP data ``qp`` (the view of the packed ``Dv``)."""
        d, mk = self.d, self.mk
        N, nz, nw, ni = d.N, d.nz, d.nw, d.ni
        _, _, _, e0 = self.stages(X, Pp)
        gv = self.rhs(X, Pp, qp)
        Ys = ca.vertcat(ca.horzcat(e0, ca.MX.zeros(nz, N)), ca.MX.zeros(nw, N + 1))
        # the optional warm start from an earlier QP's slacks and multipliers (the previous
        # iteration's, or the previous step's shifted by a stage), pushed off the boundary
        nsl = ni * (N + 1)
        Sw, Lw = ca.reshape(W0[:nsl], ni, N + 1), ca.reshape(W0[nsl:], ni, N + 1)
        if N > 1:
            shifted = ca.logic_or(ca.logic_and(warm > WarmStart.SHIFTED - 0.5, warm < WarmStart.SHIFTED + 0.5),
                                  warm > WarmStart.SHIFTED_NEAR - 0.5)
            Sw = ca.if_else(shifted, ca.horzcat(Sw[:, 1:N], Sw[:, N - 1:]), Sw)
            Lw = ca.if_else(shifted, ca.horzcat(Lw[:, 1:N], Lw[:, N - 1:]), Lw)
        push = ca.if_else(warm > WarmStart.NEAR - 0.5, NEAR_PUSH, WARM_PUSH)
        if d.nsr:
            # a soft row's slack sigma is pushed by push / w: its multiplier nu is ~w where sigma is 0
            # (nu = w - lam), so that sigma nu stays ~push as s lam of the hard rows (pushed by push
            # itself, sigma nu would be ~push w: 10 at w = 1e4, and the interior point walks back from there)
            spush = ca.vertcat(ca.MX.ones(d.nh + d.nsr, N + 1), 1 / ca.fmax(self.soft_weights(Pp), 1.0))
            Sw = mk.mask * ca.fmax(Sw, push * spush) + (1 - mk.mask)
        else:
            Sw = mk.mask * ca.fmax(Sw, push) + (1 - mk.mask)
        Lw = mk.mask * ca.fmax(Lw, push)
        given = warm > WarmStart.AS_GIVEN - 0.5
        S_cold, L_cold = self.initial_all(Ys, gv, qp.C, mk.mask)
        S = ca.if_else(given, Sw, S_cold)
        L = ca.if_else(given, Lw, L_cold)
        Ys, S, L, gv, e0 = self.block("rc_qp_start", [X, Pp, Dv, W0, warm], [Ys, S, L, gv, e0])
        # the first iteration always runs (rho = 1: no step taken yet)
        Y, S, L, rho, count = self.ipm_chain(1, Ys, S, L, 1.0, qp.H, qp.h, qp.C, gv, qp.A, qp.B, qp.b, e0)
        return Y, S, L, rho, count

    def finish(self, X: ca.MX, Pp: ca.MX, Dv: ca.MX, qp: _QPData, Y: ca.MX, S: ca.MX, L: ca.MX) -> _Solution:
        """What the SQP functions read from the QP's final iterate (one block, see :meth:`block`)."""
        ys, ss, ls = (ca.MX.sym(n, v.sparsity()) for n, v in (("y", Y), ("s", S), ("lam", L)))
        Xn, lam_y, lam_c, costate, LX, LG, m = self.solution(X, Pp, qp, ys, ls)
        d = self.d
        ncp = d.nC
        lam_max = ca.fmax(ca.mmax(ca.fabs(costate)), ca.mmax(ca.fabs(lam_c))) if ncp else ca.mmax(ca.fabs(costate))
        slope = ca.sum1(ca.sum2(qp.h * ys))
        if d.nsr:  # the penalty's change: w (sigma - max(h, 0)), sigma the QP's slacks (at least max(h + C y, 0))
            sigma = ss[d.nh + d.nsr:, :]
            slope = slope + ca.sum1(ca.sum2(self.soft_weights(Pp) * (sigma - ca.fmax(qp.c[d.ncp:, :], 0))))
        outs = [Xn, lam_y, lam_c, costate, LX, LG, m, ca.vertcat(ca.vec(ss), ca.vec(ls)),
                ca.sum1(ca.sum2(self.mk.mask * ss * ls)) / self.mk.count, ca.mmax(ca.fabs(ys)),
                slope, lam_max]
        return _Solution(*self.block("rc_qp_finish", [X, Pp, Dv, ys, ss, ls], outs, [X, Pp, Dv, Y, S, L]))

    def solution(self, X: ca.MX, Pp: ca.MX, qp: _QPData, Y: ca.MX, L: ca.MX
                 ) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX, ca.MX, ca.MX, ca.MX]:
        """x_next, the multipliers (stage form lam_y, lam_c, costate; lam_x, lam_g in CasADi's
        convention: lam_x > 0 at an upper bound, lam_g = costates) from the QP's solution; with
        soft rows, x_next's slacks are its violations max(h(x_next), 0) of the soft rows, which the
        QP's slacks sigma equal where the SQP has converged (their multipliers -nu, the rows' lam):
        a real-time iteration's plan, the solution of one QP, exceeds its rows by these, not by sigma."""
        tr, d = self.tr, self.d
        N, nz, ny, ncp, nh, nsr = d.N, d.nz, d.ny, d.ncp, d.nh, d.nsr
        Zm, Wm, _, _ = self.stages(X, Pp)
        lam_y = L[:ny, :] - L[ny:2 * ny, :]
        lam_c = L[2 * ny:2 * ny + ncp, :] - L[2 * ny + ncp:nh, :]
        if nsr:
            lam_c = ca.vertcat(lam_c, L[nh:nh + nsr, :])
        # the costates by the adjoint recursion pi_{k-1} = d_z(cost_k + bounds_k) + A_k' pi_k from
        # the final multipliers (the Riccati's P z + p would carry the barrier terms lam/s, which
        # are huge at active bounds, into a cancellation)
        gl = self.grad_all(qp.H, qp.h, qp.C, Y, lam_y, lam_c)
        if N > 1:
            pis = self.adjoint_sweep(gl[:nz, N], gl[:nz, N - 1:0:-1], qp.A[:, N - 1:0:-1])  # pi_{N-2} .. pi_0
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
        soft_rows = {int(r) for _, idx in tr.soft_row_index for r in idx.ravel()}
        if nsr:  # x_next's slacks: the plan's violation of the soft rows (the QP's sigma where it is converged)
            violation = self.mk.soft * ca.fmax(self.soft_rows_at(Xn, Pp), 0)
            self._soft_solution(Xn, LX, LG, violation, L[nh + nsr:, :], L[nh:nh + nsr, :])
        if d.nc or d.nce:
            for k in range(N + 1):
                dyn = set(tr.g_dyn_index[k + 1].tolist()) if k < N else set()
                rows = [int(r) for r in tr.stage_rows[k] if int(r) not in dyn and int(r) not in soft_rows]
                cnt = d.nc if k < N else d.nce
                if cnt and rows:
                    LG[rows] = lam_c[:cnt, k]
        return Xn, lam_y, lam_c, costate, LX, LG, ca.vertcat(ca.vec(lam_y), ca.vec(lam_c), ca.vec(costate))

    def _soft_solution(self, Xn: ca.MX, LX: ca.MX, LG: ca.MX, sigma: ca.MX, nu: ca.MX, lam: ca.MX) -> None:
        """Write the soft groups' slacks, their bounds' multipliers (-nu) and their rows'
        multipliers (lam), each nsr x (N+1), into the transcription's places (in place)."""
        tr, N = self.tr, self.d.N
        slacks, rows = dict(tr.slack_index), dict(tr.soft_row_index)
        soft = tr.ocp.soft
        offset = 0
        for g in [g for g in soft if g.state_only] + [g for g in soft if not g.state_only]:
            cols = slice(1, N + 1) if g.state_only else slice(0, N)  # stages 1..N, or 0..N-1
            block = slice(offset, offset + g.rows)
            offset += g.rows
            xi, ri = slacks[g.name].ravel().tolist(), rows[g.name].ravel().tolist()
            Xn[xi] = ca.vec(sigma[block, cols])
            LX[xi] = -ca.vec(nu[block, cols])
            LG[ri] = ca.vec(lam[block, cols])


    # -- the sensitivity of a solved QP to its initial state (rti.feedback="sensitivity") ----------
    def sensitivity(self, X: ca.MX, Dv: ca.MX, qp: _QPData) -> tuple[ca.Function, ca.Function]:
        """``gains(data, ipm_state) -> K`` and ``correct(x, data, K, dz0) -> x_corrected``.

        The Riccati gains K_k of the Newton system at a solved QP's final slacks and
        multipliers (the barrier weights lam/s make its active bounds equalities), stage
        order; and the solution moved along them: ``dz_{k+1} = A_k dz_k + B_k dw_k``, ``dw_k =
        K_k dz_k`` from ``dz_0 = dz0``. The Newton system is linear in the initial state, so
        this is the QP's solution for the initial state moved by dz0, to first order (exactly
        while no bound changes activity).
        """
        d, mk, st, tr = self.d, self.mk, self.st, self.tr
        N, nz, nw, ni = d.N, d.nz, d.nw, d.ni
        rev = list(range(N - 1, -1, -1))
        nsl = ni * (N + 1)
        W = ca.MX.sym("ipm_state", 2 * nsl)
        S, L = ca.reshape(W[:nsl], ni, N + 1), ca.reshape(W[nsl:], ni, N + 1)
        zero = ca.MX.zeros(ni, N + 1)
        Qt, St, Rt, _, _ = st.modify.map(N + 1)(qp.H, qp.h, qp.C, zero, mk.mask, S, L, zero)
        _, Kr, _ = st.factor.mapaccum("rc_factor_sweep", N, 1)(Qt[:, N], Qt[:, rev], St[:, rev], Rt[:, rev],
                                                                qp.A[:, rev], qp.B[:, rev])
        gains = ca.Function("mpfc_rc_gains", [Dv, W], [Kr[:, rev]], ["data", "ipm_state"], ["K"])
        K, dz0 = ca.MX.sym("K", nw * nz, N), ca.MX.sym("dz0", nz)
        dzs, dws = st.forward.mapaccum("rc_forward_sweep", N, 1)(dz0, K, ca.MX.zeros(nw, N), qp.A, qp.B,
                                                                 ca.MX.zeros(nz, N))
        dX = ca.MX.zeros(tr.n_variables)
        dX[tr.z_index.ravel().tolist()] = ca.vec(ca.horzcat(dz0, dzs))
        dX[tr.w_index.ravel().tolist()] = ca.vec(dws)
        correct = ca.Function("mpfc_rc_correct", [X, Dv, K, dz0], [X + dX], ["x", "data", "K", "dz0"],
                              ["x_corrected"])
        if self.inline:  # straight-line code on the nonzeros, as the interior point's
            gains = gains.expand("mpfc_rc_gains", {"cse": True})
            correct = correct.expand("mpfc_rc_correct", {"cse": True})
        return gains, correct

    def fast_feedback(self, X: ca.MX, Pp: ca.MX, Dv: ca.MX, qp: _QPData) -> ca.Function:
        """``fast(x, p, data, ipm_state, K, plan, dz0) ->`` :class:`FastOut`: the feedback of
        ``rti.feedback="qp"`` when the QP linearized at ``x`` was solved (``plan``, its final
        slacks and multipliers ``ipm_state``, its gains ``K``) for a predicted initial state
        and ``p`` holds the measured one, ``dz0`` apart.

        The QP's Newton system at its solution is linear in the initial state: the plan moved
        along the gains (one forward pass) is the full Newton step of the QP for the measured
        state, the slacks follow from the rows (s+ = g - G y+, exact) and the multipliers from
        the linearized complementarity (s dl + lam ds = 0). Where every slack and multiplier
        changes by less than itself (``ratio`` < 1: no row changes activity), the step keeps
        them positive, satisfies the QP's linear conditions and lowers every product s lam by
        the factor 1 - (ds/s)^2: it meets the interior point's stopping test whenever the
        prepared QP did, and is the QP's solution for the measured state without an interior-
        point iteration. Otherwise the caller solves the QP (warm from ``ipm_state``). ``f``
        is the cost at x_next (the stage costs integrated over the substeps: on the robot
        about as long as the forward pass and the test together).
        """
        d, mk, st, tr = self.d, self.mk, self.st, self.tr
        N, nz, nw, ni = d.N, d.nz, d.nw, d.ni
        nsl = ni * (N + 1)
        W = ca.MX.sym("ipm_state", 2 * nsl)
        S, L = ca.reshape(W[:nsl], ni, N + 1), ca.reshape(W[nsl:], ni, N + 1)
        K, plan, dz0 = ca.MX.sym("K", nw * nz, N), ca.MX.sym("plan", tr.n_variables), ca.MX.sym("dz0", nz)
        dzs, dws = st.forward.mapaccum("rc_forward_sweep", N, 1)(dz0, K, ca.MX.zeros(nw, N), qp.A, qp.B,
                                                                 ca.MX.zeros(nz, N))
        dX = ca.MX.zeros(tr.n_variables)
        dX[tr.z_index.ravel().tolist()] = ca.vec(ca.horzcat(dz0, dzs))
        dX[tr.w_index.ravel().tolist()] = ca.vec(dws)
        Xn = plan + dX
        Zm, Wm, _, _ = self.stages(X, Pp)
        Zn, Wn, _, _ = self.stages(Xn, Pp)
        Y = ca.vertcat(Zn - Zm, ca.horzcat(Wn - Wm, ca.MX.zeros(nw, 1)))  # the QP's stage points
        dS, dL, rp, rd = st.recover.map(N + 1)(Y, self.rhs(X, Pp, qp), qp.C, mk.mask, S, L, mk.mask * S * L)
        # rp, rd: the largest -ds/s and -dl/lam; with dl = -lam ds / s, one of them is |ds/s| per row
        ratio = ca.fmax(ca.mmax(rp), ca.mmax(rd))
        Sn, Ln = S + dS, L + dL
        mu = ca.sum1(ca.sum2(mk.mask * Sn * Ln)) / mk.count
        fast = _function("mpfc_rti_fast", {"x": X, "p": Pp, "data": Dv, "ipm_state": W, "K": K, "plan": plan,
                                           "dz0": dz0}, FastOut,
                         {"x_next": Xn, "ipm_next": ca.vertcat(ca.vec(Sn), ca.vec(Ln)), "f": self.cost(Xn, Pp),
                          "mu": mu, "ratio": ratio})
        return fast.expand("mpfc_rti_fast", {"cse": True}) if self.inline else fast


def _function(name: str, inputs: dict[str, ca.MX], out_type: type[Any], outputs: dict[str, ca.MX]) -> ca.Function:
    """A Function with named inputs and the outputs of NamedTuple ``out_type``, in its order."""
    fields = list(out_type._fields)
    assert set(fields) == set(outputs), (name, sorted(set(fields) ^ set(outputs)))
    return ca.Function(name, list(inputs.values()), [outputs[f] for f in fields], list(inputs), fields)


def build_sqp_iteration(tr: Transcription, ipm_iterations: int = 50, *, inline_max: int | None = None) -> RiccatiSQP:
    """The Gauss-Newton SQP functions of ``tr`` with ``ipm_iterations`` interior-point iterations;
    the stages inlined up to horizon ``inline_max`` (default :data:`INLINE_MAX_HORIZON`)."""
    ipm_iterations = val.integer("ipm_iterations", ipm_iterations)
    check_supported(tr)
    b = _Builder(tr, ipm_iterations, inline_max)
    X, Pp = ca.MX.sym("x", tr.n_variables), ca.MX.sym("p", tr.n_parameters)
    at_x = b.linearize(X, Pp)
    Mv, My, Mc, Mp = b.multiplier_symbol()
    linearize = _function("mpfc_rc_linearize", {"x": X, "p": Pp, "m": Mv}, LinearizeOut, {
        "data": b.pack(at_x.qp), "f": at_x.f, "infeas": at_x.infeas, "pr": at_x.pr,
        "du": b.stationarity(at_x.qp, My, Mc, Mp)})
    merit = ca.Function("mpfc_rc_merit", [X, Pp], [at_x.f, at_x.infeas], ["x", "p"], ["f", "infeas"])
    preparation = _function("mpfc_rti_preparation", {"x": X, "p": Pp}, PreparationOut, {"data": b.pack(at_x.qp)})

    Dv, qp = b.data_symbol(at_x.qp)
    at_shift = b.linearize_shifted(X, Pp, qp)
    shifted = _function("mpfc_rc_linearize_shifted", {"x": X, "p": Pp, "data_prev": Dv}, ShiftedOut, {
        "data": b.pack(at_shift.qp), "f": at_shift.f, "infeas": at_shift.infeas})
    nsl = tr.horizon + 1
    W0 = ca.MX.sym("ipm_start", 2 * b.d.ni * nsl)
    warm = ca.MX.sym("warm")  # a WarmStart
    Y, S, L, rho, count = b.solve_qp(X, Pp, Dv, qp, W0, warm)
    sol = b.finish(X, Pp, Dv, qp, Y, S, L)
    inputs = {"x": X, "p": Pp, "data": Dv, "ipm_start": W0, "warm": warm}
    at_next = b.linearize(sol.x_next, Pp)
    iterate = _function("mpfc_rc_iterate", inputs, IterateOut, {
        "x_next": sol.x_next, "m": sol.m, "lam_x": sol.lam_x, "lam_g": sol.lam_g, "ipm_state": sol.state,
        "mu": sol.mu, "slope": sol.slope, "lam_max": sol.lam_max, "step": sol.step, "rho": rho,
        "ipm_iterations": count, "f": at_next.f, "infeas": at_next.infeas, "pr": at_next.pr,
        "du": b.stationarity(at_next.qp, sol.lam_y, sol.lam_c, sol.costate), "data_next": b.pack(at_next.qp)})
    # the feedback phase of a real-time iteration: the QP alone, and the cost of its plan
    feedback = _function("mpfc_rti_feedback", inputs, FeedbackOut, {
        "x_next": sol.x_next, "lam_x": sol.lam_x, "lam_g": sol.lam_g, "ipm_state": sol.state,
        "f": b.cost(sol.x_next, Pp), "mu": sol.mu, "step": sol.step, "rho": rho, "ipm_iterations": count})
    gains, correct = b.sensitivity(X, Dv, qp)
    return RiccatiSQP(linearize, iterate, merit, preparation, feedback,
                      {"ipm_iteration": b.ipm, "gains": gains, "correct": correct,
                       "fast": b.fast_feedback(X, Pp, Dv, qp)}, shifted)
