""":func:`check_stability`: every condition of Theorem 1 (A1-A7, (i)-(iii)) on one problem."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.analysis.stability._setup import _Setup
from mpfc.analysis.stability.assumptions import _row_a1, _row_a2, _row_a3, _row_a5, _row_a6, _row_a7, _row_equilibrium
from mpfc.analysis.stability.conditions import _row_decrease, _row_i, _row_iii, _row_invariance
from mpfc.analysis.stability.equilibrium import _end_equilibrium, _linearize
from mpfc.analysis.stability.report import CheckResult, ConditionRow, StabilityReport
from mpfc.analysis.stability.sampling import _sample_region
from mpfc.errors import ConfigurationError
from mpfc.problem.problems import PathFollowingProblem
from mpfc.problem.timing import LAP_GIVES_UP

__all__ = ["check_stability", "MAX_FACES"]

#: The most faces of the box of (u, v) that the exact minimisation of (10) visits (3^6: six inputs with v).
MAX_FACES = 729


def check_stability(
    problem: PathFollowingProblem,
    *,
    x0: Any = None,
    samples: int = 1000,
    tolerance: float = 1e-6,
    theta_samples: int = 201,
    v_samples: int = 21,
    invariance_samples: int = 24,
    invariance_time: float | None = None,
    rng: np.random.Generator | None = None,
) -> StabilityReport:
    """Check the conditions of Theorem 1 (A1-A7, (i)-(iii)) on ``problem``.

    Parameters
    ----------
    problem
        The path-following problem (build it with ``validate=False`` to report on a problem
        whose path or timing law would be rejected at construction).
    x0
        Initial state for (iii); default: the path's start state x_path(theta_start).
    samples
        Number of samples of the terminal region for (ii) and (i), and of the
        region of interest for the Jacobian bound of A3 (default 1000).
    tolerance
        ``a <= 0`` passes when ``a <= tolerance * (1 + scale)``, the scale stated per row
        (the stage cost for (10)); equations hold when their residual is below it
        (default 1e-6).
    theta_samples, v_samples
        Grid of [theta_start, theta_end) x V for A7 (default 201 x 21), refined locally.
    invariance_samples
        Trajectories simulated from samples of the terminal region for the invariance
        part of (ii) (default 24).
    invariance_time
        Simulated time of each (s); default the horizon T_P = horizon * dt.
    rng
        Source of the samples; default ``numpy.random.default_rng(0)`` (reproducible).

    Returns
    -------
    StabilityReport
        Rows A1, A2, A3/A4 Lipschitz, A3/A4 equilibrium, A5, A6, A7, stabilizable, (i),
        (ii) decrease, (ii) invariance, (iii).
    """
    s = _Setup(problem)
    samples = val.integer("samples", samples)
    tolerance = val.scalar("tolerance", tolerance, positive=True)
    theta_samples = val.integer("theta_samples", theta_samples, minimum=2)
    v_samples = val.integer("v_samples", v_samples, minimum=1)
    invariance_samples = val.integer("invariance_samples", invariance_samples, minimum=0)
    T_inv = problem.horizon * problem.dt if invariance_time is None else val.scalar(
        "invariance_time", invariance_time, positive=True)
    if rng is None:
        rng = np.random.default_rng(0)
    elif not isinstance(rng, np.random.Generator):
        raise ConfigurationError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    rows: list[ConditionRow] = []
    eq = _end_equilibrium(s, tolerance)
    if eq.found:
        s.set_anchor(eq.x)
    w_eq = np.r_[eq.u, eq.v] if eq.found else np.clip(np.r_[problem.u_refv, problem.v_ref], s.w_lb, s.w_ub)
    rows.append(_row_a1(s, eq, tolerance))
    rows.append(_row_a2(s, eq, tolerance))
    rows.append(_row_a3(s, samples, rng))
    rows.append(_row_equilibrium(s, eq))
    rows.append(_row_a5(s, eq, samples, rng, tolerance))
    rows.append(_row_a6(s))
    rows.append(_row_a7(s, theta_samples, v_samples, tolerance))
    lin = None
    if eq.found:
        lin = _linearize(s, eq)
        rows.append(ConditionRow(
            "stabilizable", CheckResult.PASS if lin.stabilizable else CheckResult.FAIL,
            float(min((r for _, r in lin.pbh_ranks), default=lin.size)),
            f"end linearization in (x - x_path(theta), theta - theta_end), {lin.describe()}"
            + ("" if lin.stabilizable else "; no smooth quadratic terminal penalty can satisfy (10) with a "
               "positive definite F here, and design_terminal refuses"),
        ))
    else:
        rows.append(ConditionRow("stabilizable", CheckResult.NOT_CHECKABLE, None, "no end equilibrium to linearize at"))
    smp = _sample_region(s, samples, rng)
    rows.append(_row_i(s, eq, smp, tolerance))
    if len(s.patterns) > MAX_FACES:
        # (10) is minimised exactly over the box of (u, v) by visiting its 3^(m+1) faces: for an arm's
        # 7 joints and v that is 6561 faces per sample and Newton iteration, hours for the invariance row
        why = (f"the exact minimisation of (10) over the box of (u, v) visits 3^{s.nw} = {len(s.patterns)} faces per "
               f"sample; above {MAX_FACES} (m + 1 = {round(math.log(MAX_FACES, 3))} inputs) it is not attempted")
        rows += [ConditionRow("(ii) decrease", CheckResult.NOT_CHECKABLE, None, why),
                 ConditionRow("(ii) invariance", CheckResult.NOT_CHECKABLE, None, why)]
    else:
        dec_row, dec = _row_decrease(s, eq, smp, w_eq, tolerance)
        rows.append(dec_row)
        rows.append(_row_invariance(s, dec, w_eq, invariance_samples, T_inv, tolerance, rng))
    rows.append(_row_iii(s, x0))
    if not problem.timing.stops:  # a lap timing law: the rows anchored at the end are given up
        rows = [_given_up(row, problem.timing.name) if row.condition in LAP_GIVES_UP else row for row in rows]
    settings = {"samples": samples, "tolerance": tolerance, "theta_samples": theta_samples, "v_samples": v_samples,
                "invariance_samples": invariance_samples, "invariance_time": T_inv}
    return StabilityReport(tuple(rows), eq if eq.found else None, settings)


def _given_up(row: ConditionRow, law: str) -> ConditionRow:
    """``row`` as given up by a timing law that never stops (:data:`~mpfc.problem.timing.LAP_GIVES_UP`)."""
    why = (f"given up by the timing law {law!r}, which never stops (theta' >= v_min > 0): the path's end is "
           "no equilibrium, and nothing is anchored there; ")
    return ConditionRow(row.condition, CheckResult.NOT_CHECKABLE, row.value, why + row.detail, row.where)
