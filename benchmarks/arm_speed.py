"""The Panda's compiled controllers: cold build (wall and the C compiler's CPU), code size, feedback times.

Usage: python benchmarks/arm_speed.py [--horizons 10 20] [--levels O1 O3] [--c rti:10 riccati:20]
                                     [--out benchmarks/results/arm_speed.json]

For examples/panda_board.toml (7 joints, kinematic model, dt = 10 ms) at each horizon and C
optimization level: the cold build of the compiled rti controller (a fresh cache directory: the
symbolic construction, the generated C's size, the compiler's wall and CPU time — the CPU time of
the finished child processes, which a loaded machine inflates less than the wall time) and whether
a weight change reuses the code; then one closed loop on the file's MuJoCo plant with it (feedback
and preparation medians and p99, wall and CPU time, the path error, to show the controller is the
same). In the same
run, the interpreted rti at each horizon (the baseline of the ratios) and the compiled riccati SQP
(converged steps) at the largest horizon.

With ``--c BACKEND:N ...``, the exported C packages too (``mpfc export``, ``make -j2``, its
``mpfc_example`` closing the loop on the nominal model for the file's duration): the package's
compile (wall, compiler CPU, generated C) and the whole step (preparation + feedback) per step,
its median and p99, beside the feedback alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import re
import resource
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

import mpfc
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

FILE = Path(__file__).resolve().parents[1] / "examples" / "panda_board.toml"
BUILD_COLUMNS = ("backend", "horizon", "optimization", "cold_build_s", "symbolic_s", "compile_s", "compiler_cpu_s",
                 "code_kB", "weight_change_reuses_code", "load")
C_COLUMNS = ("backend", "horizon", "code_kB", "make_s", "compiler_cpu_s", "steps", "step_us_median", "step_us_p99",
             "p99_over_median", "feedback_us_median", "prepare_us_median", "ipm_iterations_median", "steps_not_success")
LOOP_COLUMNS = ("backend", "horizon", "build", "feedback_ms_median", "feedback_ms_p99", "feedback_cpu_ms_median",
                "preparation_ms_median", "preparation_cpu_ms_median", "step_ms_median", "ratio_to_interpreted",
                "path_error_max_mm", "time_to_end_s")


def _problem(pf: config.ProblemFile, horizon: int) -> Any:
    return dataclasses.replace(pf.path_following, horizon=horizon)


def cold_build(pf: config.ProblemFile, backend: str, horizon: int, level: str, cache: str
               ) -> tuple[mpfc.Controller, dict[str, Any]]:
    """The compiled controller built into the empty ``cache``, and its build's record."""
    opts = dataclasses.replace(pf.solver.with_backend(backend), compiled=True, cache_dir=cache,
                               build=dataclasses.replace(pf.solver.build, optimization=level))
    t0 = time.perf_counter()
    c = mpfc.Controller(_problem(pf, horizon), options=opts)
    cold = time.perf_counter() - t0
    b = c.build
    q = np.asarray(pf.path_following.Q, dtype=float)
    q = np.diag(q) if q.ndim == 2 else q
    reused = c.update(Q=(1.5 * q).tolist())
    c.update(Q=q.tolist())
    return c, {"backend": backend, "horizon": horizon, "optimization": level, "cold_build_s": cold,
               "symbolic_s": cold - b.compile_seconds, "compile_s": b.compile_seconds,
               "compiler_cpu_s": b.compiler_cpu_seconds, "code_kB": b.code_bytes / 1e3,
               "weight_change_reuses_code": bool(reused), "load": os.getloadavg()[0]}


def loop(pf: config.ProblemFile, c: mpfc.Controller, backend: str, horizon: int, build: str) -> dict[str, Any]:
    """One closed loop on the file's plant with ``c``: per-step times (ms; wall, and the CPU time of the
    calling thread, which a loaded machine inflates less) and the path error."""
    cpu: dict[str, list[float]] = {"feedback": [], "prepare": []}
    for name in cpu:
        call = getattr(c, name)

        def timed(*args: Any, _call: Any = call, _out: list[float] = cpu[name], **kw: Any) -> Any:
            t0 = time.thread_time()
            out = _call(*args, **kw)
            _out.append(time.thread_time() - t0)
            return out

        setattr(c, name, timed)  # (an attribute of this instance: its methods stay as they are)
    try:
        r = Scenario(pf, controller=c).run()
    finally:
        for name in cpu:
            delattr(c, name)
    fb, prep = r.feedback_time[1:] * 1e3, r.preparation_time[1:] * 1e3
    return {"backend": backend, "horizon": horizon, "build": build, "feedback_ms_median": float(np.median(fb)),
            "feedback_ms_p99": float(np.percentile(fb, 99)),
            "feedback_cpu_ms_median": float(np.median(cpu["feedback"][1:]) * 1e3),
            "preparation_ms_median": float(np.median(prep)),
            "preparation_cpu_ms_median": float(np.median(cpu["prepare"][1:]) * 1e3) if len(cpu["prepare"]) > 1 else None,
            "step_ms_median": float(np.median(fb + prep)), "ratio_to_interpreted": None,
            "path_error_max_mm": r.path_error_max * 1e3, "time_to_end_s": r.time_to_end}


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


def c_package(backend: str, horizon: int, work: Path) -> dict[str, Any]:
    """The exported package of the file at ``horizon``: its build and its example's per-step times (us)."""
    from mpfc.deploy import export_problem_file

    text = re.sub(r"(?m)^horizon = \d+", f"horizon = {horizon}", FILE.read_text())
    problem = work / f"panda_{horizon}.toml"
    problem.write_text(text)
    out = work / f"{backend}_{horizon}"
    export_problem_file(problem, out, backend=backend)
    code = sum(f.stat().st_size for f in (out / "generated").glob("*.c"))
    cpu0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run(["make", "-j2", "-C", str(out)], check=True, capture_output=True)
    made, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    steps = int(round(config.load(problem).duration / config.load(problem).path_following.dt))
    subprocess.run([str(out / "mpfc_example"), str(steps), str(out / "loop.csv")], check=True, capture_output=True,
                   cwd=out)
    rows = np.genfromtxt(out / "loop.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")[1:]
    step = rows["feedback_us"] + rows["prepare_us"]
    med = float(np.median(step))
    return {"backend": backend, "horizon": horizon, "code_kB": code / 1e3, "make_s": made, "compiler_cpu_s": cpu,
            "steps": int(step.size), "step_us_median": med, "step_us_p99": float(np.percentile(step, 99)),
            "p99_over_median": float(np.percentile(step, 99)) / med,
            "feedback_us_median": float(np.median(rows["feedback_us"])),
            "prepare_us_median": float(np.median(rows["prepare_us"])),
            "ipm_iterations_median": float(np.median(rows["ipm_iterations"])),
            "steps_not_success": int(np.sum(rows["status"] != "success"))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", nargs="+", type=int, default=[10, 20])
    ap.add_argument("--levels", nargs="+", default=None, help="C optimization levels, O1 O3 ... (default: the file's)")
    ap.add_argument("--c", nargs="*", default=[], metavar="BACKEND:N", help="also exported C packages, e.g. rti:10")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    pf = config.load(FILE)
    levels = ["-" + lv.lstrip("-") for lv in a.levels] if a.levels else [pf.solver.build.optimization]
    load0 = os.getloadavg()[0]
    builds: list[dict[str, Any]] = []
    loops: list[dict[str, Any]] = []
    for n in a.horizons:
        base = loop(pf, mpfc.Controller(_problem(pf, n), options=pf.solver.with_backend("rti")), "rti", n, "interpreted")
        loops.append(base)
        for level in levels:
            with tempfile.TemporaryDirectory(prefix="mpfc_cold_") as cache:
                c, row = cold_build(pf, "rti", n, level, cache)
                builds.append(row)
                lp = loop(pf, c, "rti", n, f"compiled {level}")
            lp["ratio_to_interpreted"] = lp["feedback_cpu_ms_median"] / base["feedback_cpu_ms_median"]
            loops.append(lp)
            print(row, lp, sep="\n", flush=True)
    n = max(a.horizons)
    with tempfile.TemporaryDirectory(prefix="mpfc_cold_") as cache:
        c, row = cold_build(pf, "riccati", n, levels[0], cache)
        builds.append(row)
        loops.append(loop(pf, c, "riccati", n, f"compiled {levels[0]}"))
        print(row, loops[-1], sep="\n", flush=True)
    packages: list[dict[str, Any]] = []
    if a.c:
        with tempfile.TemporaryDirectory(prefix="mpfc_c_") as work:
            for spec in a.c:
                backend, n = spec.split(":")
                packages.append(c_package(backend, int(n), Path(work)))
                print(packages[-1], flush=True)
    if a.out:
        doc = {
            "title": "The Panda's compiled controllers: build and speed",
            "summary": "benchmarks/arm_speed.py: examples/panda_board.toml (7 joints, kinematic model, dt = 10 ms), "
                       "cold builds of the compiled rti (fresh cache) per horizon and C optimization level, then one "
                       "closed loop each on the MuJoCo plant; the interpreted rti at each horizon is the ratios' "
                       "baseline; riccati (converged SQP) at the largest horizon.",
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores of a shared VM",
            "command": "python benchmarks/arm_speed.py " + " ".join(
                ["--horizons", *map(str, a.horizons), *(["--levels", *a.levels] if a.levels else []), *(["--c", *a.c] if a.c else []),
                 "--out", "benchmarks/results/arm_speed.json"]),
            "versions": {"mpfc": mpfc.__version__, "casadi": ca.__version__, "python": platform.python_version()},
            "conditions": f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end; nice 10",
            "tables": [
                {"title": "Cold builds of the compiled controllers", "columns": [{"name": c} for c in BUILD_COLUMNS],
                 "rows": [[r[c] for c in BUILD_COLUMNS] for r in builds]},
                {"title": "Closed loops on the MuJoCo plant (ms per step)", "columns": [{"name": c} for c in LOOP_COLUMNS],
                 "rows": [[r[c] for c in LOOP_COLUMNS] for r in loops]},
            ],
        }
        if packages:
            doc["tables"].append({"title": "The exported C package (us per step, nominal model)",
                                  "columns": [{"name": c} for c in C_COLUMNS],
                                  "rows": [[r[c] for c in C_COLUMNS] for r in packages]})
        Path(a.out).write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
