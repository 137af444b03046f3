"""Direct multiple shooting: RK4 accuracy, NLP sizes, stage-wise layout, pack/unpack, shift."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

import mpfc
from mpfc.models.paper_robot import robot_problem
from mpfc.ocp.transcription import MultipleShooting, rk4_step

# Timing law of the line problem: theta' = -lam theta + c - v (stops at theta_end = 5 with v = 0.5).
LAM, C = 0.1, 1.0
# A constant input w = (u1, u2, v): the unicycle drives on a circle of radius u1/u2 = 2.
W_CONST = np.array([1.0, 0.5, 0.2])


@pytest.fixture
def line_problem(unicycle_model, line_path):
    return mpfc.PathFollowingProblem(
        model=unicycle_model,
        path=line_path,
        timing=mpfc.FirstOrderTiming(lam=LAM, c=C, v_min=0.0, v_max=0.5),
        Q=[2.0, 3.0, 0.5, 0.1],
        R=[0.2, 0.3, 0.7],
        horizon=5,
        dt=0.1,
    )


def exact_z(t: float) -> np.ndarray:
    """Exact solution from z = 0 under W_CONST: (x1, x2, x3, theta)."""
    u1, om, v = W_CONST
    th_inf = (C - v) / LAM
    return np.array(
        [
            u1 * math.sin(om * t) / om,
            u1 * (1 - math.cos(om * t)) / om,
            om * t,
            th_inf * (1 - math.exp(-LAM * t)),
        ]
    )


def integrate(ocp, T: float, n: int) -> tuple[np.ndarray, float]:
    """n RK4 intervals of length T/n (one substep each) from z = 0; returns (z(T), quadrature cost)."""
    F = rk4_step(ocp, T / n, 1)
    z = np.zeros(ocp.nz)
    cost = 0.0
    for _ in range(n):
        zn, lk, _ = F(z, W_CONST, np.zeros(ocp.nq))
        z = np.asarray(zn).ravel()
        cost += float(lk)
    return z, cost


# -- RK4 ------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [4, 8])
def test_rk4_global_error_is_fourth_order(line_problem, n):
    ocp = line_problem.ocp()
    T = 4.0
    e_n = np.linalg.norm(integrate(ocp, T, n)[0] - exact_z(T))
    e_2n = np.linalg.norm(integrate(ocp, T, 2 * n)[0] - exact_z(T))
    assert e_2n < e_n
    assert 12.0 < e_n / e_2n < 20.0, (e_n, e_2n)


def test_rk4_local_error_is_fifth_order(line_problem):
    ocp = line_problem.ocp()
    h = 0.5
    errs = []
    for dt in (h, h / 2):
        z1 = np.asarray(rk4_step(ocp, dt, 1)(np.zeros(4), W_CONST, np.zeros(0))[0]).ravel()
        errs.append(np.linalg.norm(z1 - exact_z(dt)))
    assert 25.0 < errs[0] / errs[1] < 40.0, errs


def test_rk4_substeps_equal_repeated_steps(line_problem):
    ocp = line_problem.ocp()
    z_sub = np.asarray(rk4_step(ocp, 2.0, 8)(np.zeros(4), W_CONST, np.zeros(0))[0]).ravel()
    z_rep, _ = integrate(ocp, 2.0, 8)
    np.testing.assert_allclose(z_sub, z_rep, rtol=0, atol=1e-13)
    np.testing.assert_allclose(z_sub, exact_z(2.0), rtol=0, atol=1e-5)


def test_rk4_cost_is_the_integral_of_the_stage_cost(line_problem):
    """The quadrature output approximates int_0^T L(z(t), w) dt along the exact trajectory."""
    ocp = line_problem.ocp()
    T = 2.0
    L = ocp.L

    def stage(t):
        return float(L(exact_z(t), W_CONST, np.zeros(0)))

    exact_cost, _ = quad(stage, 0.0, T, epsabs=1e-13, epsrel=1e-13)
    err_10 = abs(integrate(ocp, T, 10)[1] - exact_cost)
    err_20 = abs(integrate(ocp, T, 20)[1] - exact_cost)
    assert err_20 < 1e-6 * exact_cost
    assert 12.0 < err_10 / err_20 < 20.0, (err_10, err_20)  # the quadrature is fourth order too
    # and the stage cost is the documented quadratic form y'Qy + w'Rw
    z = np.array([0.3, -0.2, 0.1, 1.0])
    y = np.r_[z[:3] - np.array([z[3], 0.0, 0.0]), z[3] - 5.0]
    expected = y @ np.diag([2.0, 3.0, 0.5, 0.1]) @ y + W_CONST @ np.diag([0.2, 0.3, 0.7]) @ W_CONST
    assert float(L(z, W_CONST, np.zeros(0))) == pytest.approx(expected, rel=1e-12)


# -- transcription layout ---------------------------------------------------------------


@pytest.fixture(params=[1, 3, 7])
def robot_tr(request):
    N = request.param
    problem = robot_problem(horizon=N)
    return N, problem, MultipleShooting(N, problem.dt, problem.substeps).transcribe(problem.ocp())


def test_sizes(robot_tr):
    N, _, tr = robot_tr
    assert tr.n_variables == (N + 1) * 4 + N * 3
    assert tr.n_constraints == (N + 1) * 4
    assert tr.n_parameters == 4
    assert tr.nlp["x"].numel() == tr.n_variables
    assert tr.nlp["g"].numel() == tr.n_constraints
    assert tr.nlp["p"].numel() == 4
    assert tr.lbx.shape == tr.ubx.shape == (tr.n_variables,)
    assert tr.lbg.shape == tr.ubg.shape == (tr.n_constraints,)
    assert tr.z_index.shape == (N + 1, 4)
    assert tr.w_index.shape == (N, 3)
    assert tr.g_dyn_index.shape == (N + 1, 4)
    assert len(tr.stage_rows) == N + 1


def test_stagewise_interleaved_layout(robot_tr):
    N, _, tr = robot_tr
    for k in range(N):
        assert tr.z_index[k].max() < tr.w_index[k].min()
        assert tr.w_index[k].max() < tr.z_index[k + 1].min()
    # z0, w0, z1, w1, ..., zN cover 0..n-1 contiguously, in order
    order = np.concatenate([np.r_[tr.z_index[k], tr.w_index[k]] for k in range(N)] + [tr.z_index[N]])
    np.testing.assert_array_equal(order, np.arange(tr.n_variables))


def test_dynamics_rows_are_equalities(robot_tr):
    N, _, tr = robot_tr
    assert len(tr.equality) == tr.n_constraints
    assert all(tr.equality)
    np.testing.assert_array_equal(tr.lbg, 0.0)
    np.testing.assert_array_equal(tr.ubg, 0.0)
    np.testing.assert_array_equal(tr.g_dyn_index, np.arange((N + 1) * 4).reshape(N + 1, 4))
    for k in range(N + 1):
        np.testing.assert_array_equal(tr.stage_rows[k], tr.g_dyn_index[k])


def test_bounds(robot_tr):
    N, problem, tr = robot_tr
    ocp = problem.ocp()
    # z0 is fixed by the initial-value constraint only
    assert np.all(np.isneginf(tr.lbx[tr.z_index[0]])) and np.all(np.isposinf(tr.ubx[tr.z_index[0]]))
    for k in range(1, N + 1):
        np.testing.assert_array_equal(tr.lbx[tr.z_index[k]], ocp.z_lb)
        np.testing.assert_array_equal(tr.ubx[tr.z_index[k]], ocp.z_ub)
        assert tr.lbx[tr.z_index[k][3]] == -6.0 and tr.ubx[tr.z_index[k][3]] == 0.0
    for k in range(N):
        np.testing.assert_array_equal(tr.lbx[tr.w_index[k]], [0.0, -math.pi / 4, 0.0])
        np.testing.assert_array_equal(tr.ubx[tr.w_index[k]], [12.5, math.pi / 4, 0.6])


def rollout(tr, z0: np.ndarray, w: np.ndarray) -> np.ndarray:
    z = [z0]
    for k in range(tr.horizon):
        z.append(np.asarray(tr.F(z[-1], w[k], np.zeros(0), tr.d)[0]).ravel())
    return np.array(z)


def test_constraints_vanish_on_a_rollout_and_localize(robot_tr):
    N, _, tr = robot_tr
    rng = np.random.default_rng(0)
    z0 = np.array([-3.0, 0.3, 0.1, -5.5])
    w = np.column_stack([rng.uniform(0, 2, N), rng.uniform(-0.5, 0.5, N), rng.uniform(0, 0.6, N)])
    z = rollout(tr, z0, w)
    nlp = tr.nlp
    g = ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"], nlp["f"]])
    x = tr.pack(z, w)
    gv, fv = (np.asarray(a).ravel() for a in g(x, z0))
    np.testing.assert_allclose(gv, 0.0, atol=1e-12)
    # the objective is the sum of the interval quadratures plus the terminal penalty
    expected_f = sum(float(tr.F(z[k], w[k], np.zeros(0), tr.d)[1]) for k in range(N)) + float(tr.ocp.E(z[N], tr.d))
    assert fv[0] == pytest.approx(expected_f, rel=1e-12)
    # perturbing z_j (j >= 1) violates exactly the rows of stage j (and j+1, if any)
    j = N
    xp = x.copy()
    xp[tr.z_index[j][1]] += 1e-3
    gp = np.asarray(g(xp, z0)[0]).ravel()
    changed = set(np.nonzero(np.abs(gp) > 1e-12)[0].tolist())
    assert tr.g_dyn_index[j][1] in changed
    allowed = set(tr.stage_rows[j].tolist()) | (set(tr.stage_rows[j + 1].tolist()) if j < N else set())
    assert changed <= allowed


def test_general_and_terminal_constraints_are_inequalities(unicycle_model, line_path):
    model = mpfc.Model(
        dynamics=unicycle_model.dynamics,
        states=3,
        inputs=2,
        input_bounds=((0.0, -1.0), (2.0, 1.0)),
        constraints=lambda x, u: ca.vertcat(u[0] + u[1] - 2.5),
    )
    N = 4
    problem = mpfc.PathFollowingProblem(
        model=model,
        path=line_path,
        timing=mpfc.FirstOrderTiming(lam=LAM, c=C, v_min=0.0, v_max=0.5),
        Q=[1.0] * 4,
        R=[1.0] * 3,
        horizon=N,
        dt=0.1,
        terminal_constraint=lambda x, th: ca.vertcat(x[1] - 0.1, -x[1] - 0.1),
    )
    tr = MultipleShooting(N, 0.1, 2).transcribe(problem.ocp())
    assert tr.n_constraints == (N + 1) * 4 + N * 1 + 2
    # rows: z0 - z_init (4), then per stage k the dynamics rows z_{k+1} - F(z_k, w_k) (4)
    # followed by stage k's general row (1), then the 2 terminal rows
    expected_eq = [True] * 4 + ([True] * 4 + [False]) * N + [False, False]
    assert tr.equality == expected_eq
    ineq = ~np.asarray(tr.equality)
    assert np.all(np.isneginf(tr.lbg[ineq])) and np.all(tr.ubg[ineq] == 0.0)
    # rows grouped by the stage they constrain: the initial rows and c(z_0, w_0) belong to stage 0,
    # the dynamics rows into z_k and c(z_k, w_k) to stage k, the terminal rows to stage N
    dyn_into = [np.arange(4 + 5 * (k - 1), 8 + 5 * (k - 1)) for k in range(1, N + 1)]
    general = [8 + 5 * k for k in range(N)]
    np.testing.assert_array_equal(tr.stage_rows[0], np.r_[0:4, general[0]])
    for k in range(1, N):
        np.testing.assert_array_equal(tr.stage_rows[k], np.r_[dyn_into[k - 1], general[k]])
    np.testing.assert_array_equal(tr.stage_rows[N], np.r_[dyn_into[N - 1], 4 + 5 * N, 5 + 5 * N])


# -- pack / unpack / shift ------------------------------------------------------------------


def test_pack_unpack_round_trip(robot_tr):
    N, _, tr = robot_tr
    rng = np.random.default_rng(1)
    z = rng.normal(size=(N + 1, 4))
    w = rng.normal(size=(N, 3))
    z2, w2 = tr.unpack(tr.pack(z, w))
    np.testing.assert_array_equal(z2, z)
    np.testing.assert_array_equal(w2, w)
    x = rng.normal(size=tr.n_variables)
    np.testing.assert_array_equal(tr.pack(*tr.unpack(x)), x)


def test_shift_drops_the_first_stage(robot_tr):
    N, _, tr = robot_tr
    rng = np.random.default_rng(2)
    z0 = np.array([-3.0, 0.3, 0.0, -6.0])
    w = np.column_stack([rng.uniform(0, 2, N), rng.uniform(-0.5, 0.5, N), rng.uniform(0, 0.6, N)])
    z = rollout(tr, z0, w)
    zs, ws = tr.unpack(tr.shift(tr.pack(z, w)))
    np.testing.assert_array_equal(zs[:-1], z[1:])
    np.testing.assert_array_equal(ws[:-1], w[1:])
    np.testing.assert_array_equal(ws[-1], w[-1])
    # the new last state continues the trajectory with the repeated last input
    np.testing.assert_allclose(zs[-1], np.asarray(tr.F(z[-1], w[-1], np.zeros(0), tr.d)[0]).ravel(), atol=1e-14)


def test_shift_keeps_the_last_state_when_its_continuation_is_not_finite(robot_tr):
    """F_next is called in place: a non-finite continuation is not used, and no result shares its buffer."""
    N, _, tr = robot_tr
    z = np.tile([-3.0, 0.3, 0.0, -6.0], (N + 1, 1))
    huge = tr.pack(z, np.tile([1e308, 0.0, 0.0], (N, 1)))  # x1' = u1 cos x3 overflows
    np.testing.assert_array_equal(tr.unpack(tr.shift(huge))[0][-1], z[-1])
    calm = tr.pack(z, np.tile([1.0, 0.0, 0.0], (N, 1)))
    first = tr.shift(calm)
    kept = first.copy()
    tr.shift(huge)
    np.testing.assert_array_equal(first, kept)
    assert tr.unpack(first)[0][-1][0] == pytest.approx(-3.0 + 0.1)  # one interval at u1 = 1 along x1


def test_shift_multipliers(robot_tr):
    N, _, tr = robot_tr
    rng = np.random.default_rng(3)
    lam_x = rng.normal(size=tr.n_variables)
    lam_g = rng.normal(size=tr.n_constraints)
    lx, lg = tr.shift_multipliers(lam_x, lam_g)
    zl, wl = tr.unpack(lam_x)
    zs, ws = tr.unpack(lx)
    np.testing.assert_array_equal(zs[:-1], zl[1:])
    np.testing.assert_array_equal(ws[:-1], wl[1:])
    for k in range(N):
        np.testing.assert_array_equal(lg[tr.stage_rows[k]], lam_g[tr.stage_rows[k + 1]])
    np.testing.assert_array_equal(lg[tr.stage_rows[N]], lam_g[tr.stage_rows[N]])
    assert lg is not lam_g


def test_residual_reproduces_the_least_squares_cost():
    """f = |r|^2: the Gauss-Newton back-ends take their Hessian from r."""
    from mpfc.models.paper_robot import robot_problem

    problem = robot_problem(horizon=4)
    for layout in ("constraint", "bounds"):
        tr = MultipleShooting(4, 0.1, 2, layout=layout).transcribe(problem.ocp())
        assert tr.residual is not None
        f = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"], ca.sumsqr(tr.residual)])
        rng = np.random.default_rng(1)
        xv = rng.normal(size=tr.n_variables)
        pv = rng.normal(size=tr.n_parameters)
        a, b = (float(v) for v in f(xv, pv))
        assert a == pytest.approx(b, rel=1e-12)


def test_bounds_layout_fixes_z0_by_bounds_and_orders_gaps_first():
    from mpfc.models.paper_robot import robot_problem

    N = 3
    tr = MultipleShooting(N, 0.1, 2, layout="bounds").transcribe(robot_problem(horizon=N).ocp())
    assert tr.n_constraints == N * 4  # no initial-condition rows
    params = np.array([1.0, 2.0, 3.0, -6.0])
    lbx, ubx = tr.bounds(params)
    np.testing.assert_array_equal(lbx[tr.z_index[0]], params)
    np.testing.assert_array_equal(ubx[tr.z_index[0]], params)
    # the gap rows of stage k are F(z_k, w_k) - z_{k+1}
    g = ca.Function("g", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["g"]])
    z = np.zeros((N + 1, 4))
    w = np.full((N, 3), 0.1)
    rows = np.asarray(g(tr.pack(z, w), params)).ravel()
    z1 = np.asarray(tr.F(z[0], w[0], np.zeros(0), tr.d)[0]).ravel()
    np.testing.assert_allclose(rows[:4], z1 - z[1])
    with pytest.raises(mpfc.ConfigurationError, match="layout"):
        MultipleShooting(N, 0.1, layout="interleaved")
