"""The progress reward on the Gauss-Newton back-ends: its gradient in the QP, no curvature.

The reward ``-rho theta' |r'(theta)|`` has a linear outer function; ``riccati``, ``rti`` and
``sqp`` take its gradient exactly and its Hessian as zero (a generalized Gauss-Newton
Hessian), so their QPs stay convex and their converged iterates are the NLP's KKT points:
the same solution IPOPT finds.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models import unicycle
from mpfc.ocp.transcription import MultipleShooting
from mpfc.solvers import RtiSettings
from mpfc.solvers.active_set_rti import _linearization


def _sine_progress(horizon: int = 12) -> mpfc.PathFollowingProblem:
    """The unicycle on a sine (|r'(theta)| varies: the reward is not linear in theta) with a progress reward."""
    path = mpfc.Path(lambda s: ca.vertcat(s, 0.5 * ca.sin(s), ca.atan(0.5 * ca.cos(s))), 0.0, 8.0, name="sine")
    return mpfc.PathFollowingProblem(
        model=unicycle(), path=path,
        timing=mpfc.TimingLaw(lambda th, v: 0.01 * (8.0 - th) + v, v_min=0.0, v_max=1.0),
        Q=[10.0, 10.0, 1.0, 1e-4], R=[0.1, 0.1, 1.0], horizon=horizon, dt=0.1, projection_indices=(0, 1),
        progress_weight=0.5, v_ref=0.3)


X0 = np.array([0.0, 0.05, 0.3])
X1 = np.array([0.04, 0.08, 0.35])  # the second measurement: a warm-started solve to convergence


def _second_step(options: mpfc.SolverOptions) -> mpfc.ControlStep:
    c = mpfc.Controller(_sine_progress(), options=options)
    c.step(X0)
    s = c.step(X1)
    assert s.success, (options.backend, s.status)
    return s


@pytest.fixture(scope="module")
def ipopt_step() -> mpfc.ControlStep:
    return _second_step(mpfc.SolverOptions(backend="ipopt", tol=1e-12))


@pytest.mark.slow
def test_riccati_with_a_progress_reward_converges_to_ipopts_solution(ipopt_step):
    s = _second_step(mpfc.SolverOptions(backend="riccati", tol=1e-12, max_iter=100))
    np.testing.assert_allclose(s.u, ipopt_step.u, atol=1e-6)
    np.testing.assert_allclose(s.theta_pred, ipopt_step.theta_pred, atol=1e-6)
    # the reward does move the plan: the same problem without it is slower along the path
    slow = mpfc.Controller(dataclasses.replace(_sine_progress(), progress_weight=0.0), options=mpfc.SolverOptions(backend="ipopt"))
    slow.step(X0)
    # theta_N 0.498 without the reward, 0.763 with it
    assert slow.step(X1).theta_pred[-1] < ipopt_step.theta_pred[-1] - 0.1


@pytest.mark.slow
def test_rti_iterated_on_a_fixed_state_converges_to_ipopts_solution(ipopt_step):
    one = _second_step(mpfc.SolverOptions(backend="rti"))
    many = _second_step(mpfc.SolverOptions(backend="rti", rti=RtiSettings(iterations=60, tolerance=1e-11)))
    np.testing.assert_allclose(many.u, ipopt_step.u, atol=1e-6)
    # one real-time iteration is an approximation, further iterations contract onto the solution
    assert np.max(np.abs(one.u - ipopt_step.u)) > np.max(np.abs(many.u - ipopt_step.u))


@pytest.mark.slow
def test_the_active_set_rti_and_sqp_take_the_reward_too(ipopt_step):
    # sqpmethod stops on its own tolerances (measured 2.7e-6 off in u at tol 1e-9), the active-set rti converges
    for opts, atol in ((mpfc.SolverOptions(backend="sqp", tol=1e-9, max_iter=100), 1e-5),
                       (mpfc.SolverOptions(backend="rti", rti=RtiSettings(qp_solver="hpipm", iterations=60,
                                                                          tolerance=1e-11)), 1e-6)):
        s = _second_step(opts)
        np.testing.assert_allclose(s.u, ipopt_step.u, atol=atol, err_msg=opts.backend)


def test_the_exact_hessian_rti_linearizes_stage_by_stage_to_the_whole_nlps_derivatives():
    """rti.hessian = 'exact' takes its Hessian from per-stage functions (code flat in N: 9.8 s of
    compilation at N = 50 for this problem), equal to the whole NLP's Lagrangian Hessian."""
    p = _sine_progress()
    tr = MultipleShooting(p.horizon, p.dt, p.substeps, layout="bounds").transcribe(p.ocp())
    lin = _linearization(tr, mpfc.SolverOptions(backend="rti", rti=RtiSettings(hessian="exact")))
    assert not lin.is_a("SXFunction")  # MX calling the mapped stage functions
    x, pp, lg = tr.nlp["x"], tr.nlp["p"], ca.SX.sym("lam_g", tr.n_constraints)
    ref = ca.Function("ref", [x, pp, lg], [ca.hessian(tr.nlp["f"] + ca.dot(lg, tr.nlp["g"]), x)[0],
                                           ca.gradient(tr.nlp["f"], x), ca.jacobian(tr.nlp["g"], x), tr.nlp["g"], tr.nlp["f"]])
    rng = np.random.default_rng(0)
    args = rng.uniform(0, 1, x.numel()), rng.uniform(0, 1, pp.numel()), rng.uniform(-1, 1, tr.n_constraints)
    for ours, whole in zip(lin(*args), ref(*args), strict=True):
        np.testing.assert_allclose(np.asarray(ca.densify(ours)), np.asarray(ca.densify(whole)), atol=1e-12)
