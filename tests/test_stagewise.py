"""FATROP's NLP functions built stage by stage (mpfc.solvers.stagewise).

They must equal CasADi's own derivatives of the transcribed NLP (same sparsity, same values),
generate code that does not grow with the horizon, and give the compiled FATROP controller
the closed loop of the interpreted one.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.errors import ConfigurationError
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.ocp import codegen
from mpfc.ocp.transcription import MultipleShooting
from mpfc.solvers.stagewise import NLP_FUNCTIONS, stagewise_nlp, stagewise_supported


def _reference(tr) -> dict[str, ca.Function]:
    """What CasADi derives from the whole SX NLP (what FATROP used before)."""
    nlp = tr.nlp
    x, p = nlp["x"], nlp["p"]
    lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", nlp["g"].numel())
    gamma = lf * nlp["f"] + ca.dot(lg, nlp["g"])
    return {
        "nlp": ca.Function("r", [x, p], [nlp["f"], nlp["g"]]),
        "nlp_f": ca.Function("r", [x, p], [nlp["f"]]),
        "nlp_g": ca.Function("r", [x, p], [nlp["g"]]),
        "nlp_grad_f": ca.Function("r", [x, p], [ca.gradient(nlp["f"], x)]),
        "nlp_jac_g": ca.Function("r", [x, p], [nlp["g"], ca.jacobian(nlp["g"], x)]),
        "nlp_hess_l": ca.Function("r", [x, p, lf, lg], [ca.gradient(gamma, x), ca.hessian(gamma, x)[0]]),
        "nlp_grad": ca.Function("r", [x, p, lf, lg], [nlp["f"], nlp["g"], ca.gradient(gamma, x), ca.gradient(gamma, p)]),
    }


def _point(tr, seed: int):
    """A random point (x, p, lam_g) of ``tr``'s NLP, with the transcription's own data in p."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=tr.n_variables)
    p = np.concatenate([rng.normal(size=tr.n_parameters - tr.d.size), tr.d])
    return x, p, rng.normal(size=tr.n_constraints)


def _check_equal(tr, seed: int = 0) -> None:
    fns = stagewise_nlp(tr)
    assert tuple(f.name() for f in fns) == NLP_FUNCTIONS
    ref = _reference(tr)
    x, p, lam = _point(tr, seed)
    for f in fns:
        args = [x, p] if f.n_in() == 2 else [x, p, 0.7, lam]
        ours, theirs = f.call(args), ref[f.name()].call(args)
        for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
            a, b = ca.DM(a), ca.DM(b)
            where = f"{f.name()}.{f.name_out(i)}"
            if f.name_out(i) in ("jac_g_x", "hess_gamma_x_x"):  # the solver reads the pattern: exactly CasADi's
                assert a.sparsity() == b.sparsity(), where
            da, db = np.asarray(ca.densify(a)), np.asarray(ca.densify(b))
            np.testing.assert_allclose(da, db, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(db).max()), err_msg=where)


def test_stagewise_functions_equal_the_derivatives_of_the_whole_nlp():
    tr = MultipleShooting(6, 0.1, 2).transcribe(robot_problem(horizon=6).ocp(parametric=True))
    _check_equal(tr)


def test_stagewise_functions_with_path_and_terminal_rows(constrained_problem):
    """c(x, u) rows at every stage and the terminal row E(zN) <= alpha (the constrained unicycle)."""
    ocp = constrained_problem.ocp(parametric=True)
    assert ocp.c is not None and ocp.ce is not None
    tr = MultipleShooting(5, 0.1, 2).transcribe(ocp)
    _check_equal(tr, seed=1)


def test_stagewise_refuses_the_bounds_layout_and_soft_constraints():
    ocp = robot_problem(horizon=3).ocp(parametric=True)
    tr = MultipleShooting(3, 0.1, 2, layout="bounds").transcribe(ocp)
    assert not stagewise_supported(tr)
    with pytest.raises(ConfigurationError, match="layout"):
        stagewise_nlp(tr)


def _code_bytes(horizon: int, tmp_path) -> int:
    tr = mpfc.Controller(robot_problem(horizon=horizon), options=mpfc.SolverOptions(backend="fatrop")).transcription
    gen = ca.CodeGenerator(f"stagewise_{horizon}.c")
    for f in stagewise_nlp(tr):
        gen.add(f)
    out = tmp_path / f"stagewise_{horizon}.c"
    gen.generate(str(tmp_path) + "/")
    return out.stat().st_size


@pytest.mark.slow
def test_stagewise_code_does_not_grow_with_the_horizon(tmp_path):
    """Each stage function is generated once and called in a loop; only the index tables of
    the Jacobian's and Hessian's sparsity grow with N. Measured: 202 kB at N = 40,
    218 kB at N = 80 (1.08x; 193 kB at N = 20); the whole-NLP SX code it replaces was 3.6 MB
    at N = 20 and grows linearly."""
    n40, n80 = _code_bytes(40, tmp_path), _code_bytes(80, tmp_path)
    assert n80 < 1.2 * n40, (n40, n80)
    assert n80 < 500e3, n80


@pytest.mark.slow
def test_compiled_fatrop_builds_once_and_follows_the_path_like_the_interpreted_one(tmp_path):
    """The robot benchmark (N = 20) with the stage-wise library: the benchmark's figures, the
    interpreted FATROP's inputs, one compilation, and a second construction compiling nothing."""
    before = codegen.build_count()
    opts = mpfc.SolverOptions(backend="fatrop", compiled=True, cache_dir=str(tmp_path))
    compiled = mpfc.Controller(robot_problem(), options=opts)
    build = compiled.build
    assert build.compiled and not build.cache_hit and "nlp_hess_l" in build.functions
    assert build.code_bytes < 500e3, build.code_bytes  # measured 194 kB (the expanded NLP: 3642 kB)
    r = mpfc.simulate(compiled, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    assert r.success, r.status_counts
    assert r.path_error_max <= 0.01 and r.input_violation_max <= 1e-6 and r.theta_monotone
    interpreted = mpfc.simulate(mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="fatrop")),
                                ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    np.testing.assert_allclose(r.u, interpreted.u, atol=1e-6)
    builds = codegen.build_count() - before  # the NLP library and the compiled projection (8a)
    again = mpfc.Controller(robot_problem(), options=opts)
    assert again.build.cache_hit and codegen.build_count() - before == builds
    assert again.step(ROBOT_X0).success


# -- sqp (sqpmethod with HPIPM) on the "bounds" layout ------------------------------------------
def _check_sqp_equal(tr, exact: bool, seed: int = 0) -> None:
    """stagewise_sqp's functions against what sqp used before: the oracle's Jacobian and the
    Gauss-Newton (or exact) Hessian of the whole SX NLP."""
    from mpfc.solvers.qp import exact_hessian, gauss_newton_hessian
    from mpfc.solvers.stagewise import SQP_FUNCTIONS, stagewise_sqp

    fns = stagewise_sqp(tr, exact)
    assert tuple(f.name() for f in fns) == SQP_FUNCTIONS
    nlp = tr.nlp
    x, p = nlp["x"], nlp["p"]
    lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", nlp["g"].numel())
    gamma = lf * nlp["f"] + ca.dot(lg, nlp["g"])
    hess = exact_hessian(tr) if exact else gauss_newton_hessian(tr, mpfc.SolverOptions(backend="sqp"))
    ref = {
        "nlp_fg": ca.Function("r", [x, p], [nlp["f"], nlp["g"]]),
        "nlp_jac_fg": ca.Function("r", [x, p], [nlp["f"], ca.gradient(nlp["f"], x), nlp["g"], ca.jacobian(nlp["g"], x)]),
        "nlp_grad": ca.Function("r", [x, p, lf, lg], [nlp["f"], nlp["g"], ca.gradient(gamma, x), ca.gradient(gamma, p)]),
        "mpfc_sqp_hess": hess,
    }
    xv, pv, lam = _point(tr, seed)
    for f in fns:
        args = [xv, pv] if f.n_in() == 2 else [xv, pv, 0.7, lam]
        for i, (a, b) in enumerate(zip(f.call(args), ref[f.name()].call(args), strict=True)):
            a, b = ca.DM(a), ca.DM(b)
            where = f"{f.name()}.{f.name_out(i)} (exact={exact})"
            if f.name_out(i) in ("jac_g_x", "hess_gamma_x_x"):  # HPIPM reads the pattern: exactly CasADi's
                assert a.sparsity() == b.sparsity(), where
            da, db = np.asarray(ca.densify(a)), np.asarray(ca.densify(b))
            np.testing.assert_allclose(da, db, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(db).max()), err_msg=where)


@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("horizon", [1, 6])
def test_stagewise_sqp_functions_equal_the_whole_nlps(horizon, exact):
    tr = MultipleShooting(horizon, 0.1, 2, layout="bounds").transcribe(robot_problem(horizon=horizon).ocp(parametric=True))
    _check_sqp_equal(tr, exact)


def test_stagewise_sqp_functions_with_path_and_terminal_rows(constrained_problem):
    ocp = constrained_problem.ocp(parametric=True)
    assert ocp.c is not None and ocp.ce is not None
    tr = MultipleShooting(5, 0.1, 2, layout="bounds").transcribe(ocp)
    for exact in (False, True):
        _check_sqp_equal(tr, exact, seed=2)


def test_stagewise_sqp_refuses_the_constraint_layout_and_a_gauss_newton_hessian_without_least_squares(user_cost_problem):
    from mpfc.solvers.stagewise import stagewise_sqp, stagewise_sqp_supported

    tr = MultipleShooting(3, 0.1, 2).transcribe(robot_problem(horizon=3).ocp(parametric=True))
    assert not stagewise_sqp_supported(tr)
    with pytest.raises(ConfigurationError, match="bounds"):
        stagewise_sqp(tr)
    user = MultipleShooting(3, 0.1, 2, layout="bounds").transcribe(user_cost_problem.ocp(parametric=True))
    assert not stagewise_sqp_supported(user) and stagewise_sqp_supported(user, exact=True)


def _sqp_code_bytes(horizon: int, tmp_path) -> int:
    """The C of what a compiled sqp controller builds (generated here, not compiled)."""
    from mpfc.solvers.stagewise import stagewise_sqp

    tr = mpfc.Controller(robot_problem(horizon=horizon), options=mpfc.SolverOptions(backend="sqp")).transcription
    gen = ca.CodeGenerator(f"sqp_{horizon}.c")
    for f in stagewise_sqp(tr):
        gen.add(f)
    gen.generate(str(tmp_path) + "/")
    return (tmp_path / f"sqp_{horizon}.c").stat().st_size


@pytest.mark.slow
def test_stagewise_sqp_code_does_not_grow_with_the_horizon(tmp_path):
    """Measured: 146 kB at N = 20, 171 kB at N = 80 (the whole NLP's Jacobian and
    Gauss-Newton Hessian it replaces: 1765 kB and 7431 kB, compiled in 21 s and 119 s)."""
    n40, n80 = _sqp_code_bytes(40, tmp_path), _sqp_code_bytes(80, tmp_path)
    assert n80 < 1.2 * n40, (n40, n80)
    assert n80 < 400e3, n80


@pytest.mark.slow
def test_compiled_sqp_builds_flat_and_follows_the_path_like_the_interpreted_one(tmp_path):
    """The robot benchmark (N = 20): the stage-wise library is what a compiled sqp builds
    (146 kB of C, measured; the whole NLP's was 1765 kB), its closed loop is the interpreted
    sqp's, and a second construction compiles nothing."""
    before = codegen.build_count()
    opts = mpfc.SolverOptions(backend="sqp", compiled=True, cache_dir=str(tmp_path))
    compiled = mpfc.Controller(robot_problem(), options=opts)
    build = compiled.build
    assert build.compiled and not build.cache_hit and "nlp_jac_fg" in build.functions, build
    assert build.code_bytes < 400e3, build.code_bytes
    r = mpfc.simulate(compiled, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    assert r.success, r.status_counts
    assert r.path_error_max <= 0.01 and r.input_violation_max <= 1e-6 and r.theta_monotone
    interpreted = mpfc.simulate(mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="sqp")),
                                ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
    np.testing.assert_allclose(r.u, interpreted.u, atol=1e-6)
    builds = codegen.build_count() - before
    again = mpfc.Controller(robot_problem(), options=opts)
    assert again.build.cache_hit and codegen.build_count() - before == builds
    assert again.step(ROBOT_X0).success


@pytest.mark.parametrize("layout", ["constraint", "bounds"])
def test_the_stage_and_split_records_hold_each_symbol_in_its_own_field(layout):
    """The builders read _stage's and _split's fields by name: each field is the symbol or
    expression of its name and size (a swap of two same-sized ones shows in the names)."""
    from mpfc.solvers.stagewise import _split, _stage

    p = robot_problem(horizon=4)
    tr = MultipleShooting(4, p.dt, p.substeps, layout=layout).transcribe(p.ocp(parametric=True))
    ocp, N = tr.ocp, tr.horizon
    st = _stage(tr, +1 if layout == "constraint" else -1)
    assert [str(s[0]) for s in (st.z, st.w, st.z_next)] == ["z_0", "w_0", "z_next_0"]
    if ocp.nq:
        assert str(st.q[0]) == "q_0"
    if ocp.nd:
        assert str(st.d[0]) == "d_0"
    assert (st.z.numel(), st.w.numel(), st.q.numel(), st.d.numel(), st.z_next.numel(), st.v.numel()) == (
        ocp.nz, ocp.nw, ocp.nq, ocp.nd, ocp.nz, ocp.nz + ocp.nw)
    assert st.cost.numel() == 1 and st.terminal_cost.numel() == 1
    assert st.terminal_rows.numel() == (0 if ocp.ce is None else ocp.ce.size1_out(0))
    # the stage rows start with the dynamics, signed for the layout: +-(z_next - F) depends on z_next
    assert ca.depends_on(st.rows[0], st.z_next) and not ca.depends_on(st.cost, st.z_next)
    sp = _split(tr)
    assert [sp.x.name(), sp.p.name(), sp.lam_f.name(), sp.lam_g.name()] == ["x", "p", "lam_f", "lam_g"]
    assert sp.x.numel() == tr.n_variables and sp.p.numel() == tr.n_parameters and sp.lam_g.numel() == tr.n_constraints
    assert sp.Z.shape == (ocp.nz, N) and sp.W.shape == (ocp.nw, N) and sp.Z_next.shape == (ocp.nz, N)
    assert sp.z_N.shape == (ocp.nz, 1) and sp.Q.shape == (ocp.nq, N) and sp.D.shape == (tr.n_parameters - ocp.nz - N * ocp.nq, 1)
    probe = ca.Function("probe", [sp.x, sp.p], [sp.Z, sp.W, sp.z_N, sp.Z_next, sp.D])
    x = np.arange(tr.n_variables, dtype=float)
    Z, W, zN, Zn, D = (np.asarray(a) for a in probe(x, np.arange(tr.n_parameters, dtype=float)))
    nv = ocp.nz + ocp.nw
    np.testing.assert_array_equal(Z[:, 0], x[:ocp.nz])
    np.testing.assert_array_equal(W[:, 0], x[ocp.nz:nv])
    np.testing.assert_array_equal(Zn[:, 0], x[nv:nv + ocp.nz])
    np.testing.assert_array_equal(zN.ravel(), x[N * nv:])
    np.testing.assert_array_equal(D.ravel(), np.arange(tr.n_parameters)[ocp.nz + N * ocp.nq:])
