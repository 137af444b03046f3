"""R7 of ``mpfc stress``: per-step time caps of 5, 20 and 100 ms.

Over-budget steps must be flagged with their wall time; the largest overshoot beyond the cap is
compared with one solver iteration + 1 ms, by the wall clock and by this process's CPU time
(:class:`~mpfc.stress.loops.CpuClock`), which takes the machine's preemption out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpfc.stress import loops
from mpfc.stress.config import StressConfig
from mpfc.stress.loops import frac

__all__: list[str] = []


def _r7_run(key: str, backend: str, cap: float, duration: float) -> dict[str, Any]:
    s = loops.problem_file(key)
    ctl = loops.controller(key, backend, max_time=cap)
    clock = loops.CpuClock(ctl.backend)
    ctl.backend = clock
    try:
        r = loops.run_loop(key, ctl, s.x0, duration, stop_at_end=False)
    except Exception as exc:
        return {"crash": f"{type(exc).__name__}: {exc}"[:300]}
    finally:
        ctl.backend = clock.backend
    cpu = np.asarray(clock.cpu, dtype=float)
    # step 0 is the cold first solve, run before the loop starts and not capped (mpfc.Controller)
    first = np.arange(r.steps) == 0
    over = (r.wall_time > cap) & ~first
    flagged = np.array([st != "success" for st in r.status]) & over
    # one iteration of this step: its solve time over its iteration count (a solve that ended
    # before its first iteration, IPOPT's set-up past a 5 ms cap, counts as one)
    per_it = r.solve_time / np.maximum(r.iterations, 1)
    excess = r.wall_time - cap
    within = excess <= per_it + 1e-3
    cold = np.asarray(r.cold_start, dtype=bool)

    def part(mask: np.ndarray) -> dict[str, Any]:
        m = over & mask
        return {"over_budget": int(m.sum()), "overshoot_max_ms": float(excess[m].max() * 1e3) if m.any() else 0.0,
                "overshoot_p50_ms": float(np.median(excess[m]) * 1e3) if m.any() else 0.0,
                "within_one_iteration_plus_1ms": int((within & m).sum())}

    return {"crash": None, "steps": r.steps, "over": int(over.sum()), "flagged": int(flagged.sum()),
            "overshoot_max_ms": float(excess[over].max() * 1e3) if over.any() else 0.0,
            "overshoot_within_one_iteration_plus_1ms": int((within & over).sum()),
            "success_steps": int(sum(st == "success" for st in r.status)),
            "warm": part(~cold), "cold": part(cold), "wall_ms_p50": float(np.median(r.wall_time) * 1e3),
            "cold_steps": int(cold.sum()),
            # the same test on this process's CPU time: what is left when preemption is taken out
            "cpu_over": int(((cpu > cap) & ~first).sum()) if cpu.size == r.steps else None,
            "cpu_within": int(((cpu > cap) & ~first & (cpu - cap <= per_it + 1e-3)).sum()) if cpu.size == r.steps else None,
            "cpu_overshoot_max_ms": float((cpu - cap)[1:].max() * 1e3) if cpu.size == r.steps > 1 else None}


def _row_r7(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    caps = (0.005, 0.02, 0.1)
    duration = 2.0 if cfg.quick else loops.problem_file(cfg.problem).duration
    out: dict[str, Any] = {}
    for b in cfg.backends:
        res = list(pool(_r7_run, [(cfg.problem, b, c, duration) for c in caps]))
        out[b] = {}
        for cap, r in zip(caps, res, strict=True):
            if r["crash"] is not None:
                out[b][f"{cap * 1e3:g}ms"] = {"crash": r["crash"]}
                continue
            out[b][f"{cap * 1e3:g}ms"] = {
                "steps": r["steps"], "over_budget": r["over"], "flagged": frac(r["flagged"], r["over"]),
                "overshoot_max_ms": r["overshoot_max_ms"],
                "overshoot_within_one_iteration_plus_1ms": frac(r["overshoot_within_one_iteration_plus_1ms"], r["over"]),
                "nominal_steps": r["success_steps"], "cold_steps": r["cold_steps"], "wall_ms_p50": r["wall_ms_p50"],
                "cpu_over_budget": r["cpu_over"], "cpu_overshoot_max_ms": r["cpu_overshoot_max_ms"],
                "cpu_within_one_iteration_plus_1ms": None if r["cpu_over"] is None else frac(r["cpu_within"], r["cpu_over"]),
                **{f"{w}.{k}": (frac(v, r[w]["over_budget"]) if k.startswith("within") else v)
                   for w in ("warm", "cold") for k, v in r[w].items()}}
    return out
