"""riccati's iteration budget per step: the work of a step in the loop is capped, the cap reported.

A step takes at most ``sqp_budget`` SQP iterations and no further one once its QPs took
``ipm_budget`` interior-point iterations together; a step stopped there reports ``max_iter``
("iteration budget") and the failure policy applies its input. The loop's first solve (before
the loop) and the cold starts have ``first_max_iter`` instead.
"""

from __future__ import annotations

import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.problem.model import model_step
from mpfc.solvers import RiccatiSettings
from mpfc.solvers.options import IPM_BUDGET, SQP_BUDGET, options_from_keys


def _loop(controller, x0, steps):
    plant = model_step(controller.problem.model, controller.problem.dt, 10)
    x, out = np.asarray(x0, dtype=float), []
    for _ in range(steps):
        n0 = len(controller.backend.ipm_iterations_used)
        s = controller.step(x)
        out.append((s, sum(controller.backend.ipm_iterations_used[n0:])))
        x = np.asarray(plant(x, s.u)).ravel()
    return out


@pytest.mark.slow
def test_a_steps_work_stays_within_its_budget_and_a_capped_step_is_reported():
    options = mpfc.SolverOptions(backend="riccati", riccati=RiccatiSettings(sqp_budget=4, ipm_budget=12))
    ctl = mpfc.Controller(robot_problem(horizon=6), options=options)
    steps = _loop(ctl, ROBOT_X0, 25)
    warm = [(s, ipm) for s, ipm in steps if not s.cold_start]
    assert all(s.iterations <= 4 and ipm <= 12 + options.riccati.ipm_iterations - 1 for s, ipm in warm)
    capped = [s for s, _ in warm if s.message.startswith("iteration budget")]
    assert capped  # the robot's first warm steps need up to 17-20 SQP iterations (N = 20, uncapped)
    assert all(s.status is mpfc.SolverStatus.MAX_ITER and s.fallback and s.action.value == "plan" for s in capped)
    assert steps[0][0].iterations > 4  # the loop's first solve has first_max_iter


@pytest.mark.slow
def test_the_default_budget_leaves_the_nominal_robot_loop_as_it_was():
    """500 interior-point iterations per step (and max_iter's 200 SQP iterations): the nominal
    loop needs up to 276 at N = 20 and 441 at N = 40."""
    assert (SQP_BUDGET, IPM_BUDGET) == (None, 500)
    assert RiccatiSettings().sqp_budget is None and RiccatiSettings().ipm_budget == 500
    ctl = mpfc.Controller(robot_problem(horizon=8), options=mpfc.SolverOptions(backend="riccati"))
    steps = _loop(ctl, ROBOT_X0, 40)
    assert all(s.status.ok for s, _ in steps)
    assert max(ipm for _, ipm in steps[1:]) < IPM_BUDGET  # measured: 150 at N = 8


def test_the_budget_is_a_file_key_and_none_lifts_it():
    opts = options_from_keys({"backend": "riccati", "sqp_budget": 10, "ipm_budget": 40})
    assert (opts.riccati.sqp_budget, opts.riccati.ipm_budget) == (10, 40)
    assert RiccatiSettings(sqp_budget=None, ipm_budget=None).ipm_budget is None
    with pytest.raises(mpfc.ConfigurationError, match=r"^riccati.ipm_budget: expected"):
        RiccatiSettings(ipm_budget=0)
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.sqp_budget: backend 'rti' does not read it"):
        options_from_keys({"backend": "rti", "sqp_budget": 10})
