"""Study throughput: closed loops per minute on the paper's robot (rti, compiled), by executor.

    .venv/bin/python benchmarks/study_throughput.py --runs 200 --rounds 2 --out out/study_bench.json

Every executor runs the same cases: the robot of examples/robot.toml (150 steps, N = 20,
rti with compiled code from the cache) from initial states drawn around x0. "serial" runs
in this process; "process" is the local pool with 2 children; "dask" the LocalCluster the
executor starts, 2 workers of one thread each (threads of this process, each running its
cases in a child process); "dask-processes" (on request, ``--executors ... dask-processes``)
the same LocalCluster with its 2 workers as processes, each with a nanny, as mpfc started
it before. Every run is one task, a case at a time, on every executor. The executors take turns, ``--rounds`` times (the order rotates
each round), so that each sees the same machine; the figures are the medians over the
rounds and each ratio is taken within a round (the pool against the serial run just before
or after it), then its median.

Per executor it reports:

- ``runs_per_min``: runs / wall time from the first submission to the last row; the
  executor's start (the LocalCluster, the worker processes importing mpfc) is timed apart
  as ``start_s``, its stop (closing the cluster or the pool) as ``stop_s``, and each
  worker's start-up (spawn to ready) as ``startup_s``;
- the per-run parts: the controller build (``build_s``: a worker's first run loads the
  compiled code, later runs find the controller in the worker's cache), the closed loop
  (``loop_s``: controller and plant), the rest of a run in its worker (the post-loop
  analysis, metrics and envelope: ``run_s - loop_s - build_s``) and the transfer
  (``wall_s - run_s``: sending the case, scheduling, receiving the row);
- CPU accounting of every process of the study (this one and all its descendants, sampled
  with psutil): ``cpu_s_per_run`` (all of them, over the runs), ``run_cpu_s`` (the median
  CPU time of a run in its worker), ``overhead_cpu_s_per_run`` (what the rest — the parent,
  Dask's scheduler and workers — used per run) and ``cpu_share`` (the fraction of the
  machine's cores the study got: other users' processes take the rest);
- ``study_switches_per_run`` (how often this process's threads woke up, per run) and
  ``run_preemptions_per_run`` (involuntary context switches of the runs' processes), from
  Linux's ``/proc/<pid>/sched`` (NaN elsewhere): each wake-up of the study's threads on a
  2-core machine can preempt a run;
- ``busy``: the fraction of the window each worker was busy with a run (its case sent
  to the process that runs it until the record came back); the rest is the executor
  between runs (scheduling, the first task's arrival, the last run's tail).

With ``--big N`` it then runs an N-run study on the pool and extrapolates to 10,000 runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from mpfc.studies import study

ROBOT = Path(__file__).resolve().parent.parent / "examples" / "robot.toml"
FIXED = {"solver.backend": "rti", "solver.compiled": True}


def cases(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{**FIXED, "simulation.x0": [float(-3.0 + rng.uniform(-0.2, 0.2)), float(0.3 + rng.normal(0, 0.1)),
                                        float(rng.uniform(-0.3, 0.3))]} for _ in range(n)]


def _med(values: list[float]) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


class CpuMeter:
    """CPU seconds used by this process and all its descendants (psutil), read when asked."""

    def __init__(self) -> None:
        import psutil

        self.psutil = psutil
        self.me = psutil.Process()

    def total(self) -> float:
        cpu = 0.0
        for p in [self.me, *self.me.children(recursive=True)]:
            try:
                t = p.cpu_times()
            except self.psutil.Error:
                continue
            cpu += t.user + t.system
        return cpu

    def switches(self) -> tuple[float, float]:
        """Context switches so far (Linux ``/proc/<pid>/sched``; NaN elsewhere): of every thread of this process
        (how often the study's own code woke up), and the involuntary ones of its descendants' main threads
        (how often a run was preempted)."""
        def field(path: str, name: str) -> float:
            try:
                with open(path) as f:
                    for line in f:
                        if line.startswith(name):
                            return float(line.split(":", 1)[1])
            except OSError:
                pass
            return 0.0

        if not os.path.isdir(f"/proc/{self.me.pid}/task"):
            return float("nan"), float("nan")
        own = sum(field(f"/proc/{self.me.pid}/task/{t}/sched", "nr_switches") for t in os.listdir(f"/proc/{self.me.pid}/task"))
        kids = sum(field(f"/proc/{c.pid}/sched", "nr_involuntary_switches") for c in self.me.children(recursive=True))
        return own, kids


def measure(executor: str, todo: list[dict], workers: int) -> dict:
    """Run ``todo`` on ``executor``; the CPU accounting covers the runs that finished between the first row and
    the last sample (every ``len(todo) // 20``-th row), during which every process of the study was alive."""
    meter = CpuMeter()
    every = max(1, len(todo) // 20)
    samples: list[tuple[int, float]] = []  # (rows so far, CPU s of the tree)
    switches: list[tuple[float, float]] = []  # (this process's context switches, its descendants' preemptions)

    order: list[int] = []  # ids in the order the runs finished
    last = [0.0]  # when the last row arrived

    def on_row(row: dict) -> None:
        order.append(row["id"])
        if len(order) == 1 or len(order) % every == 0:
            samples.append((len(order), meter.total()))
            switches.append(meter.switches())
        last[0] = time.perf_counter()

    t_call = time.perf_counter()
    if executor == "dask-processes":  # the LocalCluster with worker processes (and their nannies)
        from mpfc.studies import executors as _executors

        old, _executors.LOCAL_PROCESSES = _executors.LOCAL_PROCESSES, True
        try:
            runs = study.run_cases(ROBOT, todo, executor="dask", workers=workers, progress=False, on_row=on_row)
        finally:
            _executors.LOCAL_PROCESSES = old
    else:
        runs = study.run_cases(ROBOT, todo, executor=executor, workers=workers, progress=False, on_row=on_row)
    t_back = time.perf_counter()
    rows = runs.rows
    ok = [r for r in rows if r["status"] == "ok"]
    # from the first submission (after the executor's start, start_s) to the last row; stopping the executor
    # comes after it (stop_s). Timed here, not taken from runs.meta, so that older mpfc (whose meta wall_s
    # included the stop) is measured the same way.
    wall = last[0] - t_call - runs.meta["start_s"]
    (n0, c0), (n1, c1) = samples[0], samples[-1]
    by_id = {r["id"]: r for r in rows}
    window = max(n1 - n0, 1)  # the runs that finished after the first sample, up to the last
    cpu = (c1 - c0) / window
    (own0, kid0), (own1, kid1) = switches[0], switches[-1]
    run_cpu = float(np.mean([by_id[i]["cpu_s"] for i in order[n0:n1]])) if n1 > n0 else float("nan")
    builds = sorted(r["build_s"] for r in ok)
    return {
        "executor": executor, "workers": workers, "runs": len(rows), "ok": len(ok), "wall_s": wall,
        "runs_per_min": 60 * len(rows) / wall,
        "start_s": runs.meta["start_s"], "stop_s": t_back - last[0],
        "startup_s_median": _med(runs.meta["startup_s"]) if runs.meta["startup_s"] else 0.0,
        "build_s_first": _med(builds[-workers:]),
        "build_s_cached": _med(builds[:-workers]),
        "loop_s_median": _med([r["loop_s"] for r in ok]),
        "rest_of_run_s_median": _med([r["run_s"] - r["loop_s"] - r["build_s"] for r in ok]),
        "transfer_s_median": _med([r["wall_s"] - r["run_s"] for r in ok]) if executor != "serial" else 0.0,
        "run_cpu_s_median": _med([r["cpu_s"] for r in ok]),
        "cpu_s_per_run": cpu,
        "overhead_cpu_s_per_run": cpu - run_cpu,
        # wake-ups of the study process per run (its threads' context switches; the pool's parent: 2, a case sent
        # and its record read) and preemptions of the runs (involuntary switches of the children's main threads:
        # the processes alive at both samples, so a replaced child's are lost)
        "study_switches_per_run": (own1 - own0) / window, "run_preemptions_per_run": (kid1 - kid0) / window,
        "cpu_share": cpu * len(rows) / (wall * (os.cpu_count() or 1)),
        # the fraction of the window the workers were busy with a run (a case sent to its process until its record
        # came back): the rest is the executor between runs
        "busy": float(np.sum([r["wall_s"] for r in rows])) / (wall * workers),
        "path_error_max_p95": float(np.quantile([r["path_error_max"] for r in ok], 0.95)),
    }


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


MEDIAN_KEYS = ("runs_per_min", "start_s", "stop_s", "startup_s_median", "build_s_first", "build_s_cached", "loop_s_median",
               "rest_of_run_s_median", "transfer_s_median", "run_cpu_s_median", "cpu_s_per_run",
               "overhead_cpu_s_per_run", "cpu_share", "busy", "study_switches_per_run", "run_preemptions_per_run")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per executor and round (default 200)")
    ap.add_argument("--serial-runs", type=int, default=None, help="runs of the serial baseline (default: --runs)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of the executors taking turns (default 2)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--executors", nargs="+", default=["serial", "process", "dask"])
    ap.add_argument("--big", type=int, default=0, help="also time a study of this many runs on the pool")
    ap.add_argument("--out", default="out/study_bench.json")
    args = ap.parse_args(argv)
    # warm the compiled-code cache so that no executor pays the compilation
    study.run_cases(ROBOT, [{**FIXED, "simulation.duration": 0.2}], executor="serial")
    todo = cases(args.runs)
    rounds: list[dict[str, dict]] = []
    for k in range(args.rounds):
        order = args.executors[k % len(args.executors):] + args.executors[:k % len(args.executors)]
        this: dict[str, dict] = {}
        for ex in order:
            n = args.serial_runs if ex == "serial" and args.serial_runs else args.runs
            load0 = _load()
            r = measure(ex, todo[:n], 1 if ex == "serial" else args.workers)
            r.update(round=k + 1, load_before=load0, load_after=_load())
            this[ex] = r
            print(json.dumps(r), flush=True)
        rounds.append(this)
    ratio_rounds = []
    for this in rounds:
        q = {}
        if "serial" in this and "process" in this:
            q["process_over_serial"] = this["process"]["runs_per_min"] / this["serial"]["runs_per_min"]
        for d in ("dask", "dask-processes"):
            if d in this and "process" in this:
                q[f"{d}_over_process"] = this[d]["runs_per_min"] / this["process"]["runs_per_min"]
        ratio_rounds.append(q)
    ratios = {key: _med([q[key] for q in ratio_rounds]) for key in ratio_rounds[0]} if ratio_rounds else {}
    medians = []
    for ex in args.executors:
        rs = [this[ex] for this in rounds]
        m = {"executor": ex, "workers": rs[0]["workers"], "runs": rs[0]["runs"], "rounds": len(rs)}
        m.update({key: _med([r[key] for r in rs]) for key in MEDIAN_KEYS})
        m["loads"] = [f"{r['load_before'].split()[0]} / {r['load_after'].split()[0]}" for r in rs]
        medians.append(m)
    big = None
    if args.big:
        load0 = _load()
        r = measure("process", cases(args.big, seed=1), args.workers)
        big = {**r, "load_before": load0, "load_after": _load(), "extrapolated_10000_min": 10000 / r["runs_per_min"]}
        print(json.dumps(big), flush=True)
    out = {"machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                       "python": platform.python_version()},
           "time": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rounds": rounds, "ratio_rounds": ratio_rounds,
           "ratios": ratios, "medians": medians, "big": big}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({"ratios": ratios, "per_round": ratio_rounds}))
    print("| executor | workers | runs x rounds | runs/min | closed loop s | rest of run s | transfer ms | run CPU s "
          "| overhead CPU ms/run | study wake-ups / run preemptions per run | CPU share | start / stop s | start-up s | build s first / cached | load before / after |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for m in medians:
        print(f"| {m['executor']} | {m['workers']} | {m['runs']} x {m['rounds']} | {m['runs_per_min']:.0f} | "
              f"{m['loop_s_median']:.3f} | {m['rest_of_run_s_median']:.3f} | {1e3 * m['transfer_s_median']:.1f} | "
              f"{m['run_cpu_s_median']:.3f} | {1e3 * m['overhead_cpu_s_per_run']:.1f} | "
              f"{m['study_switches_per_run']:.1f} / {m['run_preemptions_per_run']:.1f} | {m['cpu_share']:.2f} | "
              f"{m['start_s']:.2f} / {m['stop_s']:.2f} | {m['startup_s_median']:.2f} | {m['build_s_first']:.2f} / {1e3 * m['build_s_cached']:.1f} ms | "
              f"{', '.join(m['loads'])} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
