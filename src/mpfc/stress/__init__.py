"""``mpfc stress``: the closed-loop reliability matrix, measured.

=====  ===========================================================================================
row    what is run, and the figures recorded (the targets of issue #9)
=====  ===========================================================================================
R2     random starts: 80 % near the path, 10 % outside the state bounds (problems with state
       bounds; else near), 10 % far away. Crashes (0), typed statuses (100 %), feasible starts
       that reach the path's end (>= 99 %), infeasible starts classified at step 0 (100 %),
       stalls reported.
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

The closed loops run on a process pool (``workers``); ``quick`` is the CI tier (a few runs of
each row), the full tier the numbers above (1,000 starts and runs per back-end and problem,
unless ``runs`` says otherwise).
"""

from __future__ import annotations

from .matrix import StressConfig, run_stress, stress_table

__all__ = ["StressConfig", "run_stress", "stress_table"]
