"""The Gauss-Newton SQP's cold start (``cold_start="sqp"``, the exported package's own) against
IPOPT's, from the robot's far starts (R2, seed 0).

Its stationarity test is IPOPT's scaled one (the cost scaled to a largest gradient of 100 at
the first point): from these starts the SQP reaches IPOPT's solution but creeps along it
(Gauss-Newton on a cost of 1.4e6-2.9e6), with the absolute Lagrangian gradient at 0.1-0.6
after 500 iterations, so that 3 of the first 10 far starts stopped at max_iter and took the
fallback input. What the scaled test does not change: the SQP can converge to another KKT
point than IPOPT (3 of the 10 step-0 solves; the approach controller's cold start from rest
stays at rest where IPOPT turns; the race car from rest does not leave the line), so IPOPT
stays the Python default (docs/guides/deploy.md).
"""

from __future__ import annotations

import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import robot_problem
from mpfc.solvers import RiccatiSettings
from mpfc.solvers.riccati_sqp import RiccatiBackend

# R2's far starts 2, 5 and 9 of seed 0 (mpfc.stress.r2_starts): the SQP cold start ran to max_iter
CREEPING = [
    np.array([-0.5615439313555345, -4.845844697421885, 2.4592519069817955]),
    np.array([-2.3378398256940436, 2.2830434690018815, 1.6665729244493166]),
    np.array([-1.1454931857017954, -3.673758869177168, -0.9541963425947917]),
]


def test_the_cold_scale_is_ipopts_gradient_scaling():
    assert RiccatiBackend.cold_du_scale(1e6) == pytest.approx(1e-4)
    assert RiccatiBackend.cold_du_scale(4e5) == pytest.approx(2.5e-4)
    for small in (100.0, 3.0, 0.0, float("nan"), float("inf")):
        assert RiccatiBackend.cold_du_scale(small) == 1.0  # a cost already scaled, or no number: unscaled


@pytest.mark.slow
@pytest.mark.parametrize("k", range(len(CREEPING)))
def test_the_sqp_cold_start_stops_at_ipopts_solution_from_a_far_start(k):
    problem = robot_problem()
    sqp = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="riccati", riccati=RiccatiSettings(cold_start="sqp")))
    ipopt = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="riccati"))  # the default cold start
    a, b = sqp.step(CREEPING[k]), ipopt.step(CREEPING[k])
    # measured: converged after 127, 71 and 160 iterations (before: max_iter at 500, and at 5,000)
    assert a.status.ok and a.message.startswith("converged"), a.message
    assert a.iterations <= 400
    assert b.message == "Solve_Succeeded"
    # the same solution as IPOPT's (measured: plans within 1.2e-5, 1.1e-5 and 2.9e-6)
    np.testing.assert_allclose(a.u_pred, b.u_pred, atol=1e-3)
    np.testing.assert_allclose(a.x_pred, b.x_pred, atol=1e-3)
