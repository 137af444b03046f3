"""``mpfc stress``: the closed-loop reliability matrix, measured.

=====  ===========================================================================================
row    what is run, and the figures recorded (and the targets they are held to)
=====  ===========================================================================================
R2     random starts: 80 % near the path, 10 % outside the state bounds (problems with state
       bounds; else near), 10 % far away. Crashes (0), typed statuses (100 %), feasible starts
       that reach the path's end (>= 99 %), infeasible starts classified at step 0 (100 %),
       stalls reported. Where the approach mode applies (the robot), the same starts run with
       it (``<backend>+approach``: >= 99 % of near and >= 95 % of far starts reach the end) and
       without it (``<backend>-approach``: every start that does not reach the end is reported
       stalled or failed).
R3     perturbed plants: input gains +-20 %, a one-step input delay (every 2nd run), measurement
       noise, a constant disturbance. Silent violations (0: every violation of the true plant
       found again by an independent recount is in ``result.violations``), success rate, the
       p50 / p95 / max path error.
R4     fault injection: 7 kinds x period {1, 2, 5, 10} x burst {1, 3, N, 2N}. Crashes (0),
       non-finite inputs applied (0), failed steps with a fallback (100 %), bursts recovered
       within 2 steps (>= 99 %), no poisoning (the first solve after a cold start equals a
       fresh controller's to 1e-9).
R5     NaN / +Inf / -Inf at 14 sites: caught before any solver call (100 %).
R6     the malformed problem files of :mod:`mpfc.stress.malformed`: exit status 2, one line
       ``key: expected ..., got ...`` (100 %).
R7     per-step caps {5, 20, 100} ms: over-budget steps flagged with their wall time (100 %);
       the largest overshoot beyond the cap, against one solver iteration + 1 ms.
=====  ===========================================================================================

One module per row (:mod:`~mpfc.stress.r2_starts`, :mod:`~mpfc.stress.r3_plants`,
:mod:`~mpfc.stress.r4_faults`, :mod:`~mpfc.stress.nan_sites`, :mod:`~mpfc.stress.malformed`,
:mod:`~mpfc.stress.r7_budgets`); every closed loop is a problem file's, run by
:class:`mpfc.scenario.Scenario` (:mod:`~mpfc.stress.loops`); :mod:`~mpfc.stress.runner` runs the
rows and writes the report; :mod:`~mpfc.stress.durations` sets how long R2's and R3's loops
run (from the path and its timing law) and :mod:`~mpfc.stress.verdict` judges every row against
its target (PASS / MISSED: ``mpfc stress`` exits 1 on a miss). The closed loops run on :mod:`mpfc.studies.study`'s executors (a local pool of ``workers`` child
processes, or Dask): a run that crashes its process or passes its deadline is recorded as a
crash and the matrix goes on. Besides ``reliability.json`` and ``reliability.txt`` it draws
``reliability.png`` (:func:`plot_reliability`, :mod:`mpfc.stress.figure`): R2's starts in the path's
plane coloured by outcome, R3's path errors, R4's recoveries per fault kind. ``quick`` is the CI tier (a few runs of each row), the full tier
the numbers above (1,000 starts and runs per back-end and problem, unless ``runs`` says
otherwise); ``mpfc stress --full --out DIR`` runs it on the robot and the two examples of
:data:`FULL_PROBLEMS` (about 9,000 closed loops of R2, 3,000 of R3, 1,000 of R4).
"""

from __future__ import annotations

from pathlib import Path as _FilePath

from mpfc.stress.config import StressConfig
from mpfc.stress.figure import plot_reliability
from mpfc.stress.runner import run_stress, stress_table

_EXAMPLES = _FilePath(__file__).resolve().parents[3] / "examples"
#: The problems of ``mpfc stress --full``: the paper's robot and two examples with state bounds.
FULL_PROBLEMS = ("robot", str(_EXAMPLES / "two_link_arm.toml"), str(_EXAMPLES / "xy_table.toml"))

__all__ = ["FULL_PROBLEMS", "StressConfig", "plot_reliability", "run_stress", "stress_table"]
