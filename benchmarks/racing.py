"""The LMS race car (examples/race_cars.toml): lap time, corridor, failures and step times.

Runs the example's closed loop (rti compiled, N = 50, dt = 20 ms: a run-up from rest 2 m
before the line, then the flying lap) for every speed reference in ``--speeds`` and horizon in
``--horizons``, and reports per run:

- the flying lap's time: the instants theta crosses the line (one lap length) and the lap's
  end (two), interpolated between samples;
- the largest lateral deviation, recomputed from the logged positions against a dense centre
  line (20,001 points of the track's spline), against the 0.12 m corridor;
- the failed steps, those of the launch (the first 0.5 s, from rest) apart, and the largest
  violation of |a_long|, |a_lat| <= 4 m/s^2 the independent check finds on the plant;
- the Python feedback time (measurement to input) and the whole step (preparation + feedback),
  on the wall clock and, for the whole step, in the loop thread's CPU time (``time.thread_time``:
  on a loaded machine a step that needs more than the scheduler's slice waits a slice of
  others' work, which the wall clock counts and the CPU time does not).

With ``--export`` the example's controller is exported (:func:`mpfc.deploy.export`) and its
package's own example, the closed loop in C on the nominal model for 150 steps, is timed
(``clock_gettime`` inside C): the exported controller's preparation and feedback per step. It
starts flying, at the Python run's state on the line: from rest, the package's cold first solve
(its own Riccati SQP from the path's guess) did not converge in 500 iterations on this problem,
and every step of its example fell back.

With ``--profile`` it also times, for v_ref 3.0 and N = 50, each generated function of the
compiled rti on its own (the linearization, the QP warm and cold, the sensitivity's gains and
correction) against the controller's whole feedback (the Python around them), and the QP's
time per interior-point iteration with the corridor and the acceleration rows taken out in
turn (what each costs the generated QP).

::

    python benchmarks/racing.py --export --profile --results benchmarks/results/racing.json
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "race_cars.toml"
LAUNCH = 0.5  # s: the launch from rest (failures before it are counted apart)
DENSE = 20_001  # points of the dense centre line the lateral deviation is recomputed against


def lap_figures(r: Any, path: Any) -> dict[str, Any]:
    """The flying lap's time, the largest lateral deviation (logged positions against a dense
    centre line) and the failures of one run of the example."""
    L = float(path.lap)
    th, t = np.asarray(r.theta), np.asarray(r.t)
    line = float(np.interp(L, th, t)) if th.max() >= L else float("nan")
    end = float(np.interp(2 * L, th, t)) if th.max() >= 2 * L - 0.03 else float("nan")
    dense = path(np.linspace(0.0, L, DENSE))[:, :2]
    pos = np.vstack([r.x[:, :2], r.x_final[None, :2]])
    deviation = np.array([np.sqrt(np.min(np.sum((dense - p) ** 2, axis=1))) for p in pos])
    failed = np.array([s != "success" for s in r.status])
    from mpfc.sim.summary import verdict

    goal = verdict(r)  # what `mpfc run` exits by (0: passed)
    return {"passed": goal.passed, "verdict": goal.reason,"lap_s": end - line, "line_s": line, "finished": bool(np.isfinite(end)),
            "max_deviation_m": float(deviation.max()),
            # the independent check of c(x, u) <= 0 on the plant (|a_long|, |a_lat| <= 4 m/s^2)
            "constraint_violation_max": float(r.violation_max), "violations": len(r.violations),
            "failures_launch": int(failed[t < LAUNCH].sum()), "failures_after_launch": int(failed[t >= LAUNCH].sum()),
            "failed_at_s": [round(float(v), 2) for v in t[failed]]}


def cpu_timed(controller: Any) -> dict[str, list[float]]:
    """Record the CPU time (``time.thread_time``: the loop's own thread, not the wall clock a loaded
    machine stretches) of each ``controller.prepare()`` and ``feedback()``; returns the lists it fills (s)."""
    cpu: dict[str, list[float]] = {"prepare": [], "feedback": []}

    def timer(call: Any, into: list[float]) -> Any:
        def timed(*args: Any, **kw: Any) -> Any:
            t0 = time.thread_time()
            out = call(*args, **kw)
            into.append(time.thread_time() - t0)
            return out
        return timed

    for name, into in cpu.items():
        setattr(controller, name, timer(getattr(controller, name), into))
    return cpu


def step_times(r: Any, cpu: dict[str, list[float]] | None = None) -> dict[str, Any]:
    """Python feedback and whole-step (preparation + feedback) times in ms: median, p99, max, step 0
    (the cold first solve, before the loop) left out; with ``cpu`` (:func:`cpu_timed`'s) the whole
    step's CPU time too."""
    fb = np.asarray(r.feedback_time)[1:] * 1e3
    whole = fb + np.nan_to_num(np.asarray(r.preparation_time)[1:]) * 1e3
    series = [("feedback", fb), ("whole", whole)]
    if cpu is not None:
        n = min(len(cpu["prepare"]), len(cpu["feedback"]))
        series.append(("whole_cpu", (np.asarray(cpu["prepare"][1:n]) + np.asarray(cpu["feedback"][1:n])) * 1e3))
    out = {}
    for name, a in series:
        a = a[np.isfinite(a)]
        out[name] = {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}
    return out


def run(speed: float, horizon: int, *, keep: dict[str, Any] | None = None) -> dict[str, Any]:
    """One closed loop of the example with ``v_ref = speed`` and ``horizon`` (``keep``: where to put
    the state on the line and the problem file, for :func:`exported`)."""
    import mpfc
    from mpfc.files import problem_file

    data = problem_file.with_overrides(problem_file.read(EXAMPLE), {"path_following.v_ref": speed,
                                                                     "controller.horizon": horizon})
    pf = problem_file.from_dict(data, base_dir=EXAMPLE.parent, source=EXAMPLE)
    t0 = time.perf_counter()
    controller = pf.controller()
    build = time.perf_counter() - t0
    cpu = cpu_timed(controller)
    # the previous runs' controllers are freed by the cyclic garbage collector: once in a loop's
    # step, that took 530 ms (a generation-1 pass at the fourth run), so it runs before the loop
    gc.collect()
    t0 = time.perf_counter()
    r = mpfc.simulate(controller, pf.x0, duration=pf.duration,
                      options=mpfc.SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance))
    if keep is not None:
        keep["x_line"] = r.x[int(np.searchsorted(r.theta, pf.path_following.path.lap))]
        keep["file"] = pf
    return {"speed_reference": speed, "horizon": horizon, "build_s": build, "loop_s": time.perf_counter() - t0,
            **lap_figures(r, pf.path_following.path), "times_ms": step_times(r, cpu)}


def exported(pf: Any, x0: np.ndarray) -> dict[str, Any]:
    """The example's controller exported as C and its package's own closed loop from ``x0`` timed
    (microseconds)."""
    from mpfc.deploy import export, run_example

    with tempfile.TemporaryDirectory(prefix="mpfc_race_") as d:
        export(pf.controller(), d, x0=x0, steps=150, source=EXAMPLE)
        return run_example(d)


def _median_us(call: Any, n: int) -> float:
    """The median wall time of ``call()`` over ``n`` calls, in microseconds."""
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e6)


def _qp_per_iteration(backend: Any) -> dict[str, float]:
    """The QP of ``backend``'s last linearization solved cold: interior-point iterations and the
    fastest of 15 solves per iteration (us), and the linearization's median (us)."""
    times = []
    for _ in range(15):
        backend._warm_in[0] = 0.0  # WarmStart.COLD
        t0 = time.perf_counter()
        backend._fb.call()
        times.append(time.perf_counter() - t0)
    its = int(backend._out.ipm_iterations[0])
    return {"ipm_iterations": its, "us_per_iteration": min(times) / its * 1e6,
            "preparation_us": _median_us(backend._prep_call.call, 30)}


PROFILE_VARIANTS = {  # the example with parts taken out (problem-file overrides)
    "the example": {},
    "hard corridor and rows": {"corridor.soft": "(remove)", "soft": "(remove)"},
    "no corridor": {"corridor": "(remove)"},
    "no acceleration rows": {"model.constraints": "(remove)", "soft": "(remove)",
                             "path_following.constraint_limits": "(remove)"},
    "neither": {"corridor": "(remove)", "model.constraints": "(remove)", "soft": "(remove)",
                "path_following.constraint_limits": "(remove)"},
    "no progress term": {"path_following.progress_weight": "(remove)"},
}


def profile() -> dict[str, Any]:
    """Where the example's step goes (v_ref 3.0, N = 50): each generated function of the compiled
    rti timed alone at the loop's last linearization, the controller's feedback around them, and
    the QP's cost per interior-point iteration for :data:`PROFILE_VARIANTS` (rti_feedback = qp,
    1.5 s from the start)."""
    import mpfc
    from mpfc.files import problem_file

    def loop(overrides: dict[str, Any], duration: float) -> tuple[Any, Any]:
        data = problem_file.with_overrides(problem_file.read(EXAMPLE), overrides)
        pf = problem_file.from_dict(data, base_dir=EXAMPLE.parent, source=EXAMPLE)
        controller = pf.controller()
        r = mpfc.simulate(controller, pf.x0, duration=duration, options=mpfc.SimulationOptions(settle_time=0.0))
        return controller, r

    controller, r = loop({}, 12.0)
    be = controller.backend
    its = np.asarray(be.ipm_iterations_used)
    parts = {"controller feedback (Python, measurement to input)": float(np.median(r.feedback_time[1:]) * 1e6),
             "correction (generated, the feedback's own work)": _median_us(be._correct_call.call, 200),
             "gains (generated, in the preparation)": _median_us(be._gains_call.call, 200),
             "linearization (generated, in the preparation)": _median_us(be._prep_call.call, 100)}
    be._warm_in[0] = 1.0  # WarmStart.SHIFTED: from the last QP's interior point
    parts["QP warm (generated, in the preparation)"] = _median_us(be._fb.call, 50)
    parts["controller preparation (Python, all of it)"] = float(np.median(r.preparation_time[1:]) * 1e6)
    variants = {}
    for name, overrides in PROFILE_VARIANTS.items():
        variant, _ = loop({"solver.rti_feedback": "qp", **overrides}, 1.5)
        variants[name] = _qp_per_iteration(variant.backend)
    return {"parts_us": parts, "ipm_iterations": {"median": float(np.median(its)), "p99": float(np.percentile(its, 99)),
                                                  "max": int(its.max())}, "variants": variants}


def _profile_tables(prof: dict[str, Any]) -> list[dict[str, Any]]:
    its = prof["ipm_iterations"]
    return [
        {"title": "Where the race car's step goes (v_ref 3.0, N = 50, rti compiled, sensitivity feedback)",
         "columns": [{"name": "part"}, {"name": "median us", "format": ".1f"}],
         "rows": [[k, v] for k, v in prof["parts_us"].items()],
         "note": f"each generated function timed alone at the loop's last linearization; the QP took "
                 f"{its['median']:.0f} interior-point iterations per step (median; p99 {its['p99']:.0f}, max {its['max']})."},
        {"title": "The generated QP per interior-point iteration, parts of the race car taken out",
         "columns": [{"name": "problem"}, {"name": "iterations (cold QP)", "format": "d"},
                     {"name": "us per iteration", "format": ".1f"}, {"name": "linearization us", "format": ".1f"}],
         "rows": [[k, v["ipm_iterations"], v["us_per_iteration"], v["preparation_us"]] for k, v in prof["variants"].items()],
         "note": "rti_feedback = qp, the QP at 1.5 s from the start solved cold 15 times (the fastest per iteration); "
                 "the corridor is 2 rows a stage, the accelerations 4."}]


def results_file(runs: list[dict[str, Any]], c: dict[str, Any] | None, command: str, machine: str,
                 conditions: str, prof: dict[str, Any] | None = None) -> dict[str, Any]:
    """The measurement file the docs render."""
    import casadi

    import mpfc

    rows = [[r["speed_reference"], r["horizon"], r["lap_s"] if r["finished"] else "did not finish",
             r["max_deviation_m"], r["constraint_violation_max"], r["failures_launch"], r["failures_after_launch"],
             r["times_ms"]["feedback"]["median"], r["times_ms"]["feedback"]["max"],
             r["times_ms"]["whole"]["median"], r["times_ms"]["whole"]["p99"], r["times_ms"]["whole"]["max"],
             r["times_ms"]["whole_cpu"]["median"], r["times_ms"]["whole_cpu"]["p99"], r["times_ms"]["whole_cpu"]["max"]]
            for r in runs]
    fmt = [None, "d", ".3f", ".4f", ".1e", "d", "d", ".2f", ".2f", ".2f", ".2f", ".2f", ".2f", ".2f", ".2f"]
    names = ["speed reference m/s", "N", "flying lap s", "max lateral deviation m", "acceleration over 4 m/s^2",
             "failures at launch",
             "failures after launch", "feedback median ms", "feedback max ms", "whole step median ms",
             "whole step p99 ms", "whole step max ms", "whole step CPU median ms", "CPU p99 ms", "CPU max ms"]
    tables = [{"title": "The LMS race car, rti compiled (Python): every speed reference and horizon",
               "columns": [{"name": n} if f is None else {"name": n, "format": f} for n, f in zip(names, fmt, strict=True)],
               "rows": rows,
               "note": "acados' race_cars on this machine: 5.32 s (SQP_RTI; 5.26 s with full SQP), 0.1247 m "
                       "against its soft 0.12 m, 0.87 / 1.22 ms C solver time median / max. The controller's "
                       "corridor 0.118 m and a_max 4 - 1e-3 m/s^2, both soft (weights 1000 and 10), the deviation "
                       "and the accelerations checked against 0.12 m and 4 m/s^2; rti_feedback = sensitivity "
                       "(the QP solved in the preparation)."}]
    if c is not None:
        tables.append({
            "title": "The example exported as C (mpfc export), its package's own closed loop",
            "columns": [{"name": "phase"}, {"name": "median us", "format": ".1f"}, {"name": "p99 us", "format": ".1f"},
                        {"name": "max us", "format": ".1f"}],
            "rows": [[name, c[name]["median"], c[name]["p99"], c[name]["max"]] for name in ("prepare", "feedback")],
            "note": f"v_ref 3.0, N = 50, from the Python run's state on the line: {c['steps']} steps, "
                    f"{c['fallbacks']} fallbacks; the whole step is preparation + feedback (medians "
                    f"{c['prepare']['median'] + c['feedback']['median']:.1f} us together)."})
    if prof is not None:
        tables.extend(_profile_tables(prof))
    return {
        "title": "Racing: the LMS race car against acados' race_cars",
        "summary": "benchmarks/racing.py: examples/race_cars.toml (acados' race car and LMS track, a 0.12 m corridor, "
                   "|a_long|, |a_lat| <= 4 m/s^2, progress reward, lap timing law, rti compiled) from rest 2 m "
                   "before the line; the flying lap's time from theta, the deviation recomputed from the logged "
                   "positions against a dense centre line.",
        "date": datetime.date.today().isoformat(),
        "machine": machine,
        "command": command,
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "conditions": conditions,
        "tables": tables,
        "data": {"runs": runs, "exported_c_us": c, "profile": prof},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--speeds", nargs="+", type=float, default=[2.5, 3.0, 3.5])
    p.add_argument("--horizons", nargs="+", type=int, default=[35, 50])
    p.add_argument("--export", action="store_true", help="also time the exported C package's own closed loop")
    p.add_argument("--profile", action="store_true", help="also time each generated function and the QP's parts")
    p.add_argument("--results", default=None, help="write the measurement file the docs render here (JSON)")
    p.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip(),
                   help="the machine, as the measurement file names it")
    args = p.parse_args(argv)
    load0 = os.getloadavg()[0]
    runs = []
    keep: dict[str, Any] = {}
    for speed in args.speeds:
        for horizon in args.horizons:
            r = run(speed, horizon, keep=keep if (speed, horizon) == (3.0, 50) else None)
            runs.append(r)
            print(f"v_ref {speed:.1f} N {horizon}: lap {r['lap_s']:.3f} s (finished {r['finished']}), max deviation "
                  f"{r['max_deviation_m']:.4f} m, failures {r['failures_launch']} at launch / "
                  f"{r['failures_after_launch']} after, feedback median {r['times_ms']['feedback']['median']:.2f} ms",
                  flush=True)
    c = exported(keep["file"], keep["x_line"]) if args.export and keep else None
    if c is not None:
        print(f"exported C: prepare median {c['prepare']['median']:.1f} us, feedback median {c['feedback']['median']:.1f} us, "
              f"{c['fallbacks']} fallbacks in {c['steps']} steps", flush=True)
    prof = profile() if args.profile else None
    if prof is not None:
        for k, v in prof["parts_us"].items():
            print(f"{k}: {v:.1f} us", flush=True)
        for k, v in prof["variants"].items():
            print(f"{k}: {v['ipm_iterations']} iterations, {v['us_per_iteration']:.1f} us each, linearization "
                  f"{v['preparation_us']:.1f} us", flush=True)
    if args.results:
        command = "python benchmarks/racing.py " + " ".join(sys.argv[1:] if argv is None else argv)
        conditions = (f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores, "
                      "shared): the step times are the machine's, the laps and deviations are not")
        Path(args.results).write_text(json.dumps(results_file(runs, c, command, args.machine, conditions, prof),
                                                 indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
