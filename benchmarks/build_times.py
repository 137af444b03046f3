"""Build times per back-end and horizon, cold and warm cache, and the per-step time (robot).

Usage: python benchmarks/build_times.py [--backends riccati,rti,sqp,fatrop] [--horizons 20,80]

Cold: a fresh, private cache directory per configuration (MPFC_CACHE_DIR is not touched);
warm: the same construction again on that directory. Besides the wall times, the C compiler's
own CPU time (user + system of its processes) is printed: on a shared, loaded machine it is the
figure that says what the build costs. The per-step time is the median over a closed loop of
the robot benchmark (step 0, the cold IPOPT initialization, excluded); ``update`` is the median
of 20 weight changes through ``Controller.update`` (no rebuild). The load average is printed
with every row.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np

import mpfc
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem


def measure(backend: str, horizon: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="mpfc_cold_") as cache:
        opts = mpfc.SolverOptions(backend=backend, compiled=True, cache_dir=cache)
        t0 = time.perf_counter()
        c = mpfc.Controller(robot_problem(horizon=horizon), options=opts)
        cold = time.perf_counter() - t0
        b = c.build
        t0 = time.perf_counter()
        warm_c = mpfc.Controller(robot_problem(horizon=horizon), options=opts)
        warm = time.perf_counter() - t0
        assert warm_c.build.cache_hit or b.note, warm_c.build
        r = mpfc.simulate(c, ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False)
        times, reused = [], True
        for k in range(20):
            t0 = time.perf_counter()
            reused = c.update(Q=[1e5, 1e5, 1e5, 10.0 + k]) and reused
            times.append(time.perf_counter() - t0)
        return {"backend": backend, "horizon": horizon, "cold_s": cold, "compile_s": b.compile_seconds,
                "compiler_cpu_s": b.compiler_cpu_seconds, "code_kB": b.code_bytes / 1e3, "warm_s": warm,
                "cache_hit": warm_c.build.cache_hit, "step_ms": float(np.median(r.solve_time[1:]) * 1e3),
                "success": bool(r.success), "update_ms": float(np.median(times) * 1e3),
                "update_reused_code": reused, "rebuilds": c.rebuilds, "load": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--backends", default="riccati,rti,sqp,fatrop")
    ap.add_argument("--horizons", default="20,80")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    rows = []
    for n in (int(h) for h in a.horizons.split(",")):
        for b in a.backends.split(","):
            row = measure(b, n)
            rows.append(row)
            print(f"{b:8s} N={n:3d} cold {row['cold_s']:6.1f} s (compile {row['compile_s']:6.1f} s, compiler CPU "
                  f"{row['compiler_cpu_s']:5.1f} s, {row['code_kB']:5.0f} kB of C)  warm {row['warm_s']:5.2f} s  "
                  f"step {row['step_ms']:6.3f} ms  update {row['update_ms']:.2f} ms (code reused: "
                  f"{row['update_reused_code']}, rebuilds {row['rebuilds']})  load {row['load']:.1f}", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
