"""The Riccati QP's stage functions keep the OCP's structure: the Gauss-Newton Hessian point by point
through the cost's quadrature, and the general rows' padding as structural zeros."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models.double_integrator import double_integrator
from mpfc.models.paper_robot import robot_problem
from mpfc.ocp.transcription import MultipleShooting, rk4_quadrature
from mpfc.solvers.riccati_qp import (
    _dims,
    _direct_gauss_newton,
    _pointwise_gauss_newton,
    _stage_gauss_newton,
    build_stage_functions,
)


def _kinematic_problem(substeps: int = 2) -> mpfc.PathFollowingProblem:
    """A planar double integrator (positions, velocities; accelerations in) on a sine, with a terminal region."""
    path = mpfc.Path(lambda s: ca.vertcat(s, 0.3 * ca.sin(s)), 0.0, 4.0)
    return mpfc.PathFollowingProblem(
        model=double_integrator(axes=2, a_max=2.0), path=path,
        timing=mpfc.FirstOrderTiming(lam=0.01, c=0.84, v_min=0.0, v_max=0.8),
        Q=[1e3, 1e3, 1.0], R=[0.1, 0.1, 1.0], v_ref=0.5, horizon=6, dt=0.05, substeps=substeps,
        terminal_level=20.0, projection_indices=(0, 1),
    )


def _transcription(problem: mpfc.PathFollowingProblem):
    return MultipleShooting(problem.horizon, problem.dt, problem.substeps, layout="bounds").transcribe(
        problem.ocp(parametric=True))


CASES = {"unicycle": lambda: robot_problem(horizon=4), "double integrator": _kinematic_problem,
         "double integrator, one substep": lambda: _kinematic_problem(substeps=1)}


def _stage_symbols(tr):
    ocp = tr.ocp
    return (ca.SX.sym("z", ocp.nz), ca.SX.sym("w", ocp.nw), ca.SX.sym("q", ocp.nq), ca.SX.sym("d", ocp.nd))


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_pointwise_gauss_newton_equals_the_stacked_residuals(case):
    tr = _transcription(CASES[case]())
    z, w, q, d = _stage_symbols(tr)
    _, _, res = tr.F(z, w, q, d)
    direct = _direct_gauss_newton(res, ca.vertcat(z, w))
    pointwise = _pointwise_gauss_newton(tr, z, w, q, d)
    assert pointwise is not None
    fn = ca.Function("gn", [z, w, q, d], [direct.H, direct.grad, pointwise.H, pointwise.grad])
    rng = np.random.default_rng(3)
    for _ in range(5):
        args = [rng.normal(size=tr.ocp.nz), rng.normal(size=tr.ocp.nw), rng.normal(size=tr.ocp.nq), tr.d]
        H1, g1, H2, g2 = (np.asarray(v) for v in fn(*args))
        np.testing.assert_allclose(H2, H1, rtol=1e-11, atol=1e-11 * np.abs(H1).max())
        np.testing.assert_allclose(g2, g1, rtol=1e-11, atol=1e-11 * np.abs(g1).max())
        np.testing.assert_array_equal(H2, H2.T)  # mirrored from the lower triangle: exactly symmetric


def test_a_kinematic_stage_takes_the_cheaper_pointwise_hessian():
    tr = _transcription(_kinematic_problem())
    z, w, q, d = _stage_symbols(tr)
    _, _, res = tr.F(z, w, q, d)

    def size(gn) -> int:
        return ca.Function("gn", [z, w, q, d], [gn.H, gn.grad]).n_instructions()

    direct, pointwise = size(_direct_gauss_newton(res, ca.vertcat(z, w))), size(_pointwise_gauss_newton(tr, z, w, q, d))
    assert pointwise < direct  # measured 1,277 against 1,368 operations
    assert size(_stage_gauss_newton(tr, res, z, w, q, d)) == min(direct, pointwise)


def test_the_quadrature_is_the_stage_costs():
    tr = _transcription(_kinematic_problem())
    z, w, q, d = _stage_symbols(tr)
    quad = rk4_quadrature(tr.ocp, tr.dt, tr.substeps)
    assert len(quad.weights) == 4 * tr.substeps and sum(quad.weights) == pytest.approx(tr.dt)
    P = quad.points(z, w, q, d)
    cost = sum(c * tr.ocp.L(P[:, i], w, q, d) for i, c in enumerate(quad.weights))
    fn = ca.Function("c", [z, w, q, d], [cost, tr.F(z, w, q, d)[1]])
    rng = np.random.default_rng(4)
    a, b = fn(rng.normal(size=tr.ocp.nz), rng.normal(size=tr.ocp.nw), rng.normal(size=tr.ocp.nq), tr.d)
    assert float(a) == pytest.approx(float(b), rel=1e-12)


def test_a_transcription_with_its_own_step_has_no_quadrature():
    tr = _transcription(_kinematic_problem())
    given = MultipleShooting(6, 0.05, 2, layout="bounds").transcribe(tr.ocp, step=tr.F)
    assert tr.quadrature is not None and given.quadrature is None
    z, w, q, d = _stage_symbols(given)
    assert _pointwise_gauss_newton(given, z, w, q, d) is None


def test_the_padding_of_the_general_rows_is_structural(constrained_problem):
    tr = _transcription(constrained_problem)
    dims = _dims(tr)
    assert dims.nc == 2 and dims.nce == 1  # two stage rows, one terminal row: the terminal C padded by a row
    st = build_stage_functions(tr)
    z, w, _, d = _stage_symbols(tr)
    ce_jac = ca.jacobian(tr.ocp.ce(z, d), z)
    c_jac = ca.jacobian(tr.ocp.c(z, w, d), ca.vertcat(z, w))
    assert st.lin_n.sparsity_out(4).nnz() == ce_jac.nnz()  # no entries for the padding row or the dummy input
    assert st.lin.sparsity_out(7).nnz() == c_jac.nnz()
