"""R4 of ``mpfc stress``: faults injected into chosen solves (:mod:`mpfc.control.faults`).

Each fault kind, period and burst runs one short loop; the row counts crashes, non-finite inputs
applied, failed steps with a fallback, bursts recovered within 2 steps, and checks that a cold
restart is not poisoned (its first solve equals a fresh controller's).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpfc.stress import loops
from mpfc.stress.config import StressConfig
from mpfc.stress.loops import frac

__all__ = ["KINDS"]

#: The fault kinds injected (:class:`mpfc.control.faults.Fault`).
KINDS = ("max_iter", "infeasible", "nan", "nan_success", "timeout", "exception", "overrun")


def _r4_run(key: str, backend: str, kind: str, period: int, burst: int, start: int, steps: int,
            cap: float = 0.5) -> dict[str, Any]:
    from mpfc.control.faults import Fault, FaultyBackend

    s = loops.problem_file(key)
    dt = s.path_following.dt
    # overrun: max_time = cap (wide enough for a cold solve on a loaded machine), sleep cap + 0.1 s
    ctl = loops.controller(key, backend, max_time=cap if kind == "overrun" else None)
    base = ctl.backend
    faulty = FaultyBackend(base, [Fault(kind, start=start, burst=burst, period=period, overrun=cap + 0.1)])
    clock = loops.CpuClock(faulty)  # this process's CPU time per step: computation, not preemption
    ctl.backend = clock
    try:
        r = loops.run_loop(key, ctl, s.x0, steps * dt, stop_at_end=False)
    except Exception as exc:
        return {"crash": f"{type(exc).__name__}: {exc}"[:300]}
    finally:
        ctl.backend = base
    injected = sorted(n for n, _ in faulty.injected)  # solve index == step index (no guard refusals here)
    ok = np.array([v in ("success", "acceptable") for v in r.status])
    failed = ~ok
    cpu = np.asarray(clock.cpu, dtype=float)
    # a step reported over time (past the cap by the wall clock, or stopped before an iteration
    # that would pass it) whose own CPU time stayed under the cap waited for a core: the
    # machine's load, not the controller (its back-end calls computed within the cap)
    preempted = np.zeros(r.steps, dtype=bool)
    if cpu.size == r.steps and ctl.options.max_time is not None:
        preempted = (np.asarray(r.status) == "time_limit") & (cpu <= ctl.options.max_time)
    recovered = recovered_wall = total = load_steps = 0
    k_cold = ctl.policy.cold_start_after
    poison_checked = poison_bad = 0
    bursts = _bursts(injected)
    for first, last in bursts:
        nxt = [j for j in range(last + 1, r.steps) if r.action[j] == "nominal"]
        if last + 2 >= r.steps:
            continue  # the run ended before recovery could be seen
        total += 1
        # the solves succeed again after the burst and after any step the load pushed over the cap
        end = last
        while end + 1 < r.steps and preempted[end + 1]:
            end += 1
        load_steps += end - last
        if nxt and nxt[0] - last <= 2:
            recovered_wall += 1
        if nxt and nxt[0] - end <= 2:
            recovered += 1
        if nxt and last - first + 1 >= k_cold and r.cold_start[nxt[0]] and poison_checked < 2:
            j = nxt[0]
            fresh = loops.controller(key, backend, slot="fresh").step(r.x[j], r.t[j])
            poison_checked += 1
            diff = max(float(np.max(np.abs(fresh.u - r.u[j]))), abs(fresh.v - r.v[j]) if np.isfinite(r.v[j]) else 0.0)
            poison_bad += diff > 1e-9
    return {"crash": None, "nonfinite_inputs": int((~np.isfinite(r.u)).any(axis=1).sum()),
            "failed_steps": int(failed.sum()), "failed_with_fallback": int((failed & r.fallback).sum()),
            "bursts": total, "recovered": recovered, "recovered_wall": recovered_wall, "load_steps": load_steps,
            "poison_checked": poison_checked, "poison_bad": poison_bad,
            "kind": kind, "period": period, "burst": burst}


def _bursts(steps: list[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for n in steps:
        if out and n == out[-1][1] + 1:
            out[-1] = (out[-1][0], n)
        else:
            out.append((n, n))
    return out


def _row_r4(cfg: StressConfig, pool: Any) -> dict[str, Any]:
    N = loops.problem_file(cfg.problem).path_following.horizon
    periods, bursts = ((2,), (1, 3)) if cfg.quick else ((1, 2, 5, 10), (1, 3, N, 2 * N))
    kinds = KINDS
    out: dict[str, Any] = {}
    for b in cfg.backends:
        jobs = []
        for kind in kinds:
            for period in periods:
                for burst in bursts:
                    steps = 5 + burst + period + 4 if cfg.quick else 5 + 3 * (burst + period) + 6
                    jobs.append((cfg.problem, b, kind, period, burst, 5, steps, 2.0 if cfg.quick else 0.5))
        res = list(pool(_r4_run, jobs))
        ok = [r for r in res if r["crash"] is None]
        fs = sum(r["failed_steps"] for r in ok)
        out[b] = {"runs": len(res), "crashes": len(res) - len(ok), "crash_messages": [r["crash"] for r in res if r["crash"]][:5],
                  "nonfinite_inputs_applied": sum(r["nonfinite_inputs"] for r in ok),
                  "failed_steps": fs, "fallback_in_failed_steps": frac(sum(r["failed_with_fallback"] for r in ok), fs),
                  "bursts": sum(r["bursts"] for r in ok),
                  "recovered_within_2_steps": frac(sum(r["recovered"] for r in ok), sum(r["bursts"] for r in ok)),
                  # the same, counted from the burst's end even where the machine's load then kept
                  # a solve over the cap (records journaled before this figure: as above)
                  "recovered_within_2_steps_wall": frac(sum(r.get("recovered_wall", r["recovered"]) for r in ok),
                                                         sum(r["bursts"] for r in ok)),
                  "steps_over_cap_by_load": sum(r.get("load_steps", 0) for r in ok),
                  "poisoning_checks": sum(r["poison_checked"] for r in ok), "poisoned": sum(r["poison_bad"] for r in ok),
                  # per fault kind: [bursts recovered within 2 steps, bursts] (mpfc.stress.figure)
                  "recovered_by_kind": {k: [sum(r["recovered"] for r in ok if r["kind"] == k),
                                            sum(r["bursts"] for r in ok if r["kind"] == k)] for k in kinds}}
    return out
