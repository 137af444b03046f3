"""The Riccati interior point: its QP solution against qpOASES, multipliers, limits, line search."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.ocp.transcription import MultipleShooting
from mpfc.solvers import RiccatiSettings, RtiSettings, SqpSettings
from mpfc.solvers.qp import gauss_newton_hessian
from mpfc.solvers.riccati_qp import WarmStart, build_sqp_iteration


@pytest.fixture(scope="module")
def robot_tr():
    p = robot_problem(horizon=8)
    return MultipleShooting(p.horizon, p.dt, p.substeps, layout="bounds").transcribe(p.ocp())


def _qp_reference(tr, x, p):
    """The same Gauss-Newton QP at x, solved by qpOASES (a dense active-set solver)."""
    hess = gauss_newton_hessian(tr, mpfc.SolverOptions(backend="sqp"))
    X, P = tr.nlp["x"], tr.nlp["p"]
    lin = ca.Function("lin", [X, P], [hess(X, P, 1, 0), ca.gradient(tr.nlp["f"], X),
                                      ca.jacobian(tr.nlp["g"], X), tr.nlp["g"]])
    H, g, A, gv = (np.asarray(v) for v in lin(x, p))
    lbx, ubx = tr.bounds(p)
    qp = ca.conic("ref", "qpoases", {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()}, {"printLevel": "none"})
    sol = qp(h=H, g=g, a=A, lba=tr.lbg - gv.ravel(), uba=tr.ubg - gv.ravel(), lbx=lbx - x, ubx=ubx - x)
    return np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_a"]).ravel()


def _guess(tr, rng, p):
    """A guess inside the bounds with inputs spread over their range (some at the bounds)."""
    lbx, ubx = tr.bounds(p)
    lo = np.where(np.isfinite(lbx), lbx, -1.0)
    hi = np.where(np.isfinite(ubx), ubx, 1.0)
    x = lo + (hi - lo) * rng.uniform(0.2, 0.8, size=lo.size)
    w = tr.w_index.ravel()
    x[w] = np.clip(x[w] + rng.choice([-10.0, 0.0, 10.0], size=w.size), lbx[w], ubx[w])  # some at bounds
    x[tr.z_index[0]] = p[: tr.ocp.nz]
    return x


@pytest.mark.parametrize("seed", range(4))
def test_qp_solution_and_multipliers_match_qpoases(robot_tr, seed):
    tr = robot_tr
    rng = np.random.default_rng(seed)
    p = np.r_[ROBOT_X0 + rng.normal(0, 0.1, 3), -5.5]
    x = _guess(tr, rng, p)
    it = build_sqp_iteration(tr, 30)
    data = it.linearize(x=x, p=p, m=0)["data"]
    out = it.iterate(x=x, p=p, data=data, ipm_start=0, warm=WarmStart.COLD)
    d_ref, lam_x_ref, lam_g_ref = _qp_reference(tr, x, p)
    d = np.asarray(out["x_next"]).ravel() - x
    assert float(out["mu"]) < 1e-8  # the interior point converged
    np.testing.assert_allclose(d, d_ref, atol=1e-6)
    free = np.ones(tr.n_variables, dtype=bool)
    free[tr.z_index[0]] = False  # z0 is fixed: its multiplier is not part of the QP here
    scale = 1 + np.abs(lam_x_ref).max()
    # the barrier stops at mu ~ 1e-9: multipliers agree to 3e-4 relative (measured, seeds 0-3:
    # 1.0e-6 to 1.1e-4; seed 1's largest moved from 5e-5 to 1.1e-4 with the rounding of the
    # step-length and expansion changes, same iterations and mu: at an active bound
    # the multiplier carries rounding of order eps * lam^2 / mu)
    np.testing.assert_allclose(np.asarray(out["lam_x"]).ravel()[free], lam_x_ref[free], atol=3e-4 * scale)
    np.testing.assert_allclose(np.asarray(out["lam_g"]).ravel(), lam_g_ref, atol=3e-4 * scale)
    assert np.sum(np.abs(lam_x_ref[tr.w_index.ravel()]) > 1e-6) >= 1  # the test has active bounds


def test_iterates_stay_inside_the_bounds_and_converge(robot_tr):
    """Full SQP iterations from an infeasible-dynamics guess: bounds hold, KKT residuals vanish."""
    tr = robot_tr
    rng = np.random.default_rng(7)
    p = np.r_[ROBOT_X0, -5.8]
    x = ca.DM(_guess(tr, rng, p))
    it = build_sqp_iteration(tr, 30)
    lbx, ubx = tr.bounds(p)
    data = it.linearize(x=x, p=p, m=0)["data"]
    pr = du = np.inf
    ipm, warm = ca.DM.zeros(it.iterate.size1_in(3)), WarmStart.COLD
    for _ in range(40):
        out = it.iterate(x=x, p=p, data=data, ipm_start=ipm, warm=warm)
        x, data, ipm = out["x_next"], out["data_next"], out["ipm_state"]
        warm = WarmStart.AS_GIVEN  # later QPs start from the previous one's interior point
        xv = np.asarray(x).ravel()
        free = np.isfinite(lbx) & (lbx < ubx)
        assert np.all(xv[free] >= lbx[free] - 1e-9)
        assert np.all(xv[np.isfinite(ubx)] <= ubx[np.isfinite(ubx)] + 1e-9)
        pr, du = float(out["pr"]), float(out["du"])
        if pr < 1e-10 and du < 1e-6:
            break
    assert pr < 1e-10 and du < 1e-6


@pytest.mark.parametrize("warm", [WarmStart.AS_GIVEN, WarmStart.SHIFTED, WarmStart.NEAR])
def test_a_warm_started_interior_point_finds_the_same_qp_solution(robot_tr, warm):
    """Started from another QP's slacks and multipliers (as given, or shifted by a stage)."""
    tr = robot_tr
    rng = np.random.default_rng(11)
    it = build_sqp_iteration(tr, 40)
    cold = ca.DM.zeros(it.iterate.size1_in(3))
    p1 = np.r_[ROBOT_X0, -5.9]
    x1 = _guess(tr, rng, p1)
    d1 = it.linearize(x=x1, p=p1, m=0)["data"]
    state = it.iterate(x=x1, p=p1, data=d1, ipm_start=cold, warm=WarmStart.COLD)["ipm_state"]  # another QP's
    p2 = np.r_[ROBOT_X0 + 0.05, -5.7]
    x2 = _guess(tr, rng, p2)
    d2 = it.linearize(x=x2, p=p2, m=0)["data"]
    ref = np.asarray(it.iterate(x=x2, p=p2, data=d2, ipm_start=cold, warm=WarmStart.COLD)["x_next"]).ravel()
    out = it.iterate(x=x2, p=p2, data=d2, ipm_start=state, warm=warm)
    assert float(out["mu"]) < 1e-8
    np.testing.assert_allclose(np.asarray(out["x_next"]).ravel(), ref, atol=1e-6)


def _riccati_loop(monkeypatch, near_step=None):
    from mpfc.solvers.riccati_sqp import RiccatiBackend

    if near_step is not None:
        monkeypatch.setattr(RiccatiBackend, "NEAR_STEP", near_step)
    c = mpfc.Controller(robot_problem(horizon=20), options=mpfc.SolverOptions(backend="riccati", compiled=False))
    r = mpfc.simulate(c, ROBOT_X0, duration=15.0, stop_at_end=False)
    ipm, its = np.asarray(c.backend.ipm_iterations_used), np.asarray(r.iterations)
    ends = np.cumsum(its)
    return r, np.array([ipm[a:b].sum() for a, b in zip(ends - its, ends, strict=True)])


@pytest.mark.slow
def test_near_the_solution_the_next_qp_starts_with_the_small_push(monkeypatch):
    """RiccatiBackend._next_warm: once a QP's step is small, the next QP (the next SQP
    iteration's, or the next step's first, shifted) starts from its interior point pushed off
    the boundary by NEAR_PUSH (1e-9), not WARM_PUSH (1e-3). The nominal robot loop (N = 20):
    the same SQP iterations and inputs, a third of the interior-point iterations per step
    (median 4, measured; 12 with the large push everywhere)."""
    r, per_step = _riccati_loop(monkeypatch)
    big, per_step_big = _riccati_loop(monkeypatch, -1.0)  # never near: WARM_PUSH for every QP
    assert r.status_counts["success"] == big.status_counts["success"] == 150
    assert list(r.iterations) == list(big.iterations)
    np.testing.assert_allclose(r.u, big.u, rtol=0, atol=1e-9)  # measured 1.2e-10
    assert np.median(per_step_big[1:]) >= 10  # measured 12
    assert np.median(per_step[1:]) <= 6  # measured 4 (6 with the large push on each step's first QP)
    assert per_step[1:].sum() <= 0.65 * per_step_big[1:].sum()  # measured 1,467 against 2,913


@pytest.mark.parametrize("horizon", [2, 8])
def test_the_shifted_linearization_is_bitwise_the_full_one(horizon):
    """linearize_shifted at the next step's shifted plan (a new measured z0) takes stages
    1 .. N-2 from the last point's QP data and gives linearize's data, cost and infeasibility
    bit for bit; at N = 2 it takes nothing over (other data_prev: the same outputs)."""
    from mpfc.solvers.riccati_qp import IterateOut, LinearizeOut, ShiftedOut

    problem = robot_problem(horizon=horizon)
    tr = MultipleShooting(problem.horizon, problem.dt, problem.substeps, layout="bounds").transcribe(problem.ocp())
    it = build_sqp_iteration(tr, 30)
    p = np.r_[ROBOT_X0, -5.8]
    x = _guess(tr, np.random.default_rng(3), p)
    data, ipm, warm = it.linearize(x, p, 0)[0], ca.DM.zeros(it.iterate.size1_in(3)), WarmStart.COLD
    for _ in range(10):
        out = IterateOut(*it.iterate(x, p, data, ipm, warm))
        x, data, ipm, warm = out.x_next, out.data_next, out.ipm_state, WarmStart.AS_GIVEN
    xs = tr.shift(np.asarray(x).ravel())
    p2 = p.copy()
    p2[:4] = xs[tr.z_index[0]] + 0.01  # the measurement is not the prediction
    xs[tr.z_index[0]] = p2[:4]
    full = LinearizeOut(*it.linearize(xs, p2, 0))
    shifted = ShiftedOut(*it.linearize_shifted(xs, p2, data))
    np.testing.assert_array_equal(np.asarray(shifted.data), np.asarray(full.data))
    assert float(shifted.f) == float(full.f) and float(shifted.infeas) == float(full.infeas)
    other = np.asarray(ShiftedOut(*it.linearize_shifted(xs, p2, 1.001 * np.asarray(data))).data)
    assert np.array_equal(other, np.asarray(full.data)) == (horizon == 2)


@pytest.mark.slow
def test_the_sqp_starts_from_the_shifted_linearization_with_the_same_inputs(monkeypatch):
    """RiccatiBackend._is_shift: every warm solve after the first starts from the last solve's
    QP data (its shifted plan is bitwise the shift); the inputs are bitwise those of the full
    linearization."""
    from mpfc.solvers.riccati_sqp import RiccatiBackend

    def loop():
        c = mpfc.Controller(robot_problem(horizon=8), options=mpfc.SolverOptions(backend="riccati", compiled=False))
        return c, mpfc.simulate(c, ROBOT_X0, duration=6.0, stop_at_end=False)

    c, r = loop()
    assert c.backend.shifted_starts == r.steps - 2  # step 0 is IPOPT's, step 1 has no last point
    monkeypatch.setattr(RiccatiBackend, "_is_shift", lambda self, x, params: False)
    c_full, r_full = loop()
    assert c_full.backend.shifted_starts == 0
    np.testing.assert_array_equal(r.u, r_full.u)
    assert list(r.iterations) == list(r_full.iterations)


def test_riccati_backend_matches_ipopt_on_a_step():
    """The converged step equals IPOPT's solution of the same NLP."""
    plans = {}
    for backend in ("ipopt", "riccati"):
        c = mpfc.Controller(robot_problem(horizon=10), options=mpfc.SolverOptions(backend=backend))
        c.step(ROBOT_X0)
        s = c.step(ROBOT_X0 + np.array([0.02, -0.01, 0.03]))
        assert s.success, backend
        plans[backend] = s
    np.testing.assert_allclose(plans["riccati"].u_pred, plans["ipopt"].u_pred, atol=1e-4)
    np.testing.assert_allclose(plans["riccati"].theta_pred, plans["ipopt"].theta_pred, atol=1e-5)


def test_the_sqp_calls_its_functions_in_place_and_returns_its_own_arrays(monkeypatch):
    """Regression (speed): each SQP iteration called its functions from Python with DM
    arguments, converting iterate's 5 inputs and 16 outputs (~240 us a call at N = 20, the call
    itself ~130 us); now they run in place on NumPy buffers (mpfc.ocp.codegen.InPlaceCall), and
    the arrays a solve returns are copies that the next solve does not rewrite."""
    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="riccati"))
    c.step(ROBOT_X0)  # the cold IPOPT step
    called: list[str] = []
    real = ca.Function.__call__

    def counting(self, *args, **kwargs):
        called.append(self.name())
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ca.Function, "__call__", counting)
    x = np.asarray(ROBOT_X0, dtype=float)
    steps = []
    for k in range(4):
        s = c.step(x + np.array([0.01, -0.01, 0.02]) * (k % 2))
        assert s.success and s.iterations >= 1, s.message
        steps.append((s, np.array(s.x_pred), np.array(s.u_pred)))
        x = np.asarray(s.x_pred[1])
    assert not [n for n in called if n.startswith("mpfc_rc")], called
    for s, x_pred, u_pred in steps:  # read again after the later solves: unchanged
        np.testing.assert_array_equal(s.x_pred, x_pred)
        np.testing.assert_array_equal(s.u_pred, u_pred)


def test_riccati_needs_a_least_squares_cost(user_cost_problem):
    with pytest.raises(mpfc.ConfigurationError, match="least-squares"):
        mpfc.Controller(user_cost_problem, options=mpfc.SolverOptions(backend="riccati"))
    with pytest.raises(mpfc.ConfigurationError, match="least-squares"):
        mpfc.Controller(user_cost_problem, options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="riccati")))


def test_riccati_rejects_terminal_equalities(unicycle_model, line_path):
    problem = mpfc.PathFollowingProblem(
        model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
        Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1, terminal_on_path=True,
    )
    with pytest.raises(mpfc.ConfigurationError, match="equality"):
        mpfc.Controller(problem, options=mpfc.SolverOptions(backend="riccati"))


def test_ipm_iterations_is_validated(robot_tr):
    with pytest.raises(mpfc.ConfigurationError, match="ipm_iterations"):
        build_sqp_iteration(robot_tr, 0)
    with pytest.raises(mpfc.ConfigurationError, match="ipm_iterations"):
        RiccatiSettings(ipm_iterations=0)


def test_too_few_interior_point_iterations_are_reported():
    """With 2 interior-point iterations the QPs are not solved: the step says so, the fallback applies."""
    opts = mpfc.SolverOptions(backend="riccati", riccati=RiccatiSettings(ipm_iterations=2), max_iter=3)
    c = mpfc.Controller(robot_problem(horizon=10), options=opts)
    c.step(ROBOT_X0)
    s = c.step(ROBOT_X0 + np.array([0.05, -0.05, 0.05]))
    assert s.status is mpfc.SolverStatus.MAX_ITER
    assert s.fallback


# -- the real-time iteration on the Riccati QP --------------------------------------------------


def test_rti_takes_the_riccati_qp_by_default_and_hpipm_when_asked():
    from mpfc.solvers.active_set_rti import ActiveSetRtiBackend
    from mpfc.solvers.riccati_sqp import RiccatiRtiBackend

    default = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti"))
    hpipm = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="hpipm")))
    assert isinstance(default.backend, RiccatiRtiBackend)
    assert type(hpipm.backend) is ActiveSetRtiBackend
    for c in (default, hpipm):
        c.step(ROBOT_X0)
    a = default.step(ROBOT_X0 + np.array([0.01, -0.01, 0.02]))
    b = hpipm.step(ROBOT_X0 + np.array([0.01, -0.01, 0.02]))
    assert a.success and b.success and a.iterations == 1
    # the same QP, solved by both: the same input (up to the interior point's mu ~ 1e-9)
    np.testing.assert_allclose(a.u_pred, b.u_pred, atol=1e-5)


def test_rti_falls_back_to_hpipm_where_the_riccati_qp_cannot_go(unicycle_model, line_path):
    from mpfc.solvers.active_set_rti import ActiveSetRtiBackend

    problem = mpfc.PathFollowingProblem(
        model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
        Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1, terminal_on_path=True,
    )
    c = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="rti"))
    assert type(c.backend) is ActiveSetRtiBackend  # terminal equalities: the active-set RTI with HPIPM
    with pytest.raises(mpfc.ConfigurationError, match="equality"):
        mpfc.Controller(problem, options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="riccati")))


def test_qp_solver_names_are_checked():
    with pytest.raises(mpfc.ConfigurationError, match="qp_solver"):
        RtiSettings(qp_solver="no_such_qp")
    with pytest.raises(mpfc.ConfigurationError, match="qp_solver: 'riccati'"):
        mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="sqp", sqp=SqpSettings(qp_solver="riccati")))
    with pytest.raises(mpfc.ConfigurationError, match="Gauss-Newton"):
        mpfc.Controller(robot_problem(horizon=4),
                        options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="riccati", hessian="exact")))


def test_the_generated_code_does_not_grow_with_long_horizons():
    """Above INLINE_MAX_HORIZON each stage function is generated once and called in a loop
    (map, mapaccum): the C of all the Riccati functions at N = 80 is little more than at N = 40
    (measured 441 and 507 kB, ratio 1.15: the index tables grow; with the stages inlined the
    code grows linearly in N)."""
    import mpfc.solvers.riccati_qp as riccati

    assert not riccati.inline_stages(40)
    sizes = {}
    for N in (40, 80):
        p = robot_problem(horizon=N)
        tr = MultipleShooting(N, p.dt, p.substeps, layout="bounds").transcribe(p.ocp(parametric=True))
        it = build_sqp_iteration(tr, 30)
        gen = ca.CodeGenerator("mpfc_size_probe")
        for fn in (it.linearize, it.iterate, it.merit, it.rti_preparation, it.rti_feedback):
            gen.add(fn)
        sizes[N] = len(gen.dump())
    assert sizes[80] < 1.5 * sizes[40], sizes


def test_called_and_inlined_stage_functions_agree(robot_tr):
    """Short horizons expand the interior point to straight-line SX (faster per step), long ones
    call the per-stage functions in loops: the same QP step either way."""
    tr = robot_tr
    rng = np.random.default_rng(5)
    p = np.r_[ROBOT_X0, -5.6]
    x = _guess(tr, rng, p)
    outs = []
    for limit in (100, 0):  # inlined, then called
        it = build_sqp_iteration(tr, 30, inline_max=limit)
        assert it.parts["ipm_iteration"].is_a("SXFunction") == (limit == 100)
        data = it.linearize(x=x, p=p, m=0)["data"]
        outs.append(np.asarray(it.iterate(x=x, p=p, data=data, ipm_start=0, warm=WarmStart.COLD)["x_next"]).ravel())
    np.testing.assert_allclose(outs[0], outs[1], atol=1e-9)


@pytest.mark.slow
def test_rti_on_the_jerk_limited_xy_table():
    """State bounds active over many stages: QPs that need more than FIRST_BLOCK interior-point
    iterations (the block entered only then), solved on every step."""
    from pathlib import Path

    from mpfc.files import problem_file as config
    from mpfc.solvers.riccati_qp import FIRST_BLOCK

    pf = config.load(Path(__file__).resolve().parent.parent / "examples" / "xy_table.toml")
    c = mpfc.Controller(pf.path_following, options=mpfc.SolverOptions(backend="rti"), projection=pf.projection)
    r = mpfc.simulate(c, pf.x0, duration=pf.duration, stop_at_end=pf.stop_at_end, options=mpfc.SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance))
    assert r.success, r.status_counts
    assert r.path_error_max < 0.002  # IPOPT: 0.00079
    assert max(c.backend.ipm_iterations_used) > FIRST_BLOCK


def test_the_generated_functions_have_named_outputs_read_by_name(robot_tr):
    """Regression (solver layer): build_sqp_iteration's outputs were positional vectors,
    unpacked by position elsewhere; now each Function names its outputs and a NamedTuple
    with the same fields, in the same order, reads them."""
    from mpfc.solvers.riccati_qp import FeedbackOut, IterateOut, LinearizeOut, PreparationOut

    it = build_sqp_iteration(robot_tr, 20)
    for fn, out in ((it.linearize, LinearizeOut), (it.iterate, IterateOut), (it.rti_preparation, PreparationOut),
                    (it.rti_feedback, FeedbackOut)):
        assert tuple(fn.name_out()) == out._fields, fn.name()
    assert tuple(it.rti_feedback.name_in()) == ("x", "p", "data", "ipm_start", "warm")
    # the warm-start mode is an enum, not a float with magic values
    assert [(w.name, int(w)) for w in WarmStart] == [("COLD", 0), ("AS_GIVEN", 1), ("SHIFTED", 2), ("NEAR", 3),
                                                     ("SHIFTED_NEAR", 4)]


def test_the_active_set_rti_keeps_its_prepared_qp_as_a_dataclass():
    """Regression (solver layer): the active-set RTI passed a 14-key dict between its methods."""
    import dataclasses

    c = mpfc.Controller(robot_problem(horizon=6), options=mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="hpipm")))
    c.step(ROBOT_X0)
    c.prepare()
    lp = c.backend._lp
    assert dataclasses.is_dataclass(lp) and not isinstance(lp, dict)
    assert lp.x.shape == (c.transcription.n_variables,) and lp.seconds >= 0
