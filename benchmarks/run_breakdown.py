"""Where a study run's CPU time goes: the robot of examples/robot.toml (rti compiled, N = 20, 150 steps,
measurement noise), run after run in this process as a study worker runs them (``mpfc.studies.worker.run_case``).

    .venv/bin/python benchmarks/run_breakdown.py --runs 40

Each part is the CPU time (``time.process_time``) of the calls named, summed per run, mean over
the runs (the first run, which loads the compiled code, is not counted):

- ``feedback, step 0``: the first step's :meth:`~mpfc.Controller.feedback`, the cold converged
  solve from the run's initial state;
- ``feedback``: the other 149 feedbacks (measurement to input);
- ``prepare``: :meth:`~mpfc.Controller.prepare` (the shift, the guard, the RTI linearization);
- ``plant``: :meth:`mpfc.Plant.advance`, the plant's 150 intervals;
- ``analysis``: what simulate computes after the loop (path errors, interval costs, frame
  errors, predicted outputs);
- ``metrics and envelope``: the worker's summary of the result for the row;
- ``rest of simulate``: the loop's own Python (noise, recording, the violation checks, the stop
  test) and the result's assembly;
- ``rest of run``: the worker around simulate (the case's problem file, the cached controller).

The wrappers cost ~1 us per call. It runs on older versions of mpfc too (PYTHONPATH), whose
analysis had one call per step (``Projector.distance``, ``_IntervalCost.__call__``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpfc.studies import worker as _worker

ROBOT = Path(__file__).resolve().parent.parent / "examples" / "robot.toml"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--out", default=None, help="also write the figures as JSON here")
    args = ap.parse_args(argv)
    sim = importlib.import_module("mpfc.simulate")
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    spec = {"problem": tomllib.loads(ROBOT.read_text()), "base_dir": str(ROBOT.parent), "controller": "path_following"}

    def case(i: int) -> dict[str, Any]:
        return {"id": i, "seed": 1, "spawn_key": [i],
                "overrides": {"solver.backend": "rti", "solver.compiled": True, "plant.noise": [0.002, 0.002, 0.005],
                              "simulation.x0": [-3.0 + 0.02 * (i % 5 - 2), 0.3 + 0.02 * (i % 7 - 3), 0.05 * (i % 3 - 1)]}}

    _worker.run_case(spec, case(0))  # loads the compiled code, fills the worker's cache
    made = _worker.build(spec, case(0))
    ctl, plant = made.controller, made.plant
    acc: dict[str, float] = {}

    def wrap(obj: Any, name: str, key: str | None) -> None:
        f = getattr(obj, name, None)
        if f is None:
            return

        def timed(*a: Any, **k: Any) -> Any:
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                part = key if key is not None else ("feedback, step 0" if a[1] == 0.0 else "feedback")
                acc[part] = acc.get(part, 0.0) + time.process_time() - c0

        setattr(obj, name, timed)

    wrap(ctl, "feedback", None)
    wrap(ctl, "prepare", "prepare")
    wrap(plant, "advance", "plant")
    for obj, name in ((ctl.projector, "distances"), (ctl.projector, "distance"), (sim._IntervalCost, "batch"),
                      (sim._IntervalCost, "__call__"), (sim, "_frame_errors"), (sim, "_predicted_outputs")):
        wrap(obj, name, "analysis")
    wrap(_worker, "_metrics", "metrics and envelope")
    wrap(sim, "simulate", "simulate")
    cpu = []
    load0 = os.getloadavg()[0]
    for i in range(args.runs):
        rec = _worker.run_case(spec, case(i + 1))
        assert rec["status"] == "ok", rec["message"]
        cpu.append(rec["cpu_s"])
    per = {k: v / args.runs for k, v in acc.items()}
    inner = ("feedback, step 0", "feedback", "prepare", "plant", "analysis")
    per["rest of simulate"] = per.pop("simulate") - sum(per.get(k, 0.0) for k in inner)
    per["rest of run"] = float(np.mean(cpu)) - per["rest of simulate"] - sum(
        per.get(k, 0.0) for k in (*inner, "metrics and envelope"))
    out = {"runs": args.runs, "run_cpu_ms_mean": 1e3 * float(np.mean(cpu)), "run_cpu_ms_median": 1e3 * float(np.median(cpu)),
           "parts_ms": {k: 1e3 * v for k, v in per.items()}, "load": [load0, os.getloadavg()[0]],
           "time": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    print(f"run CPU: mean {out['run_cpu_ms_mean']:.1f} ms, median {out['run_cpu_ms_median']:.1f} ms "
          f"({args.runs} runs, load {load0:.2f} -> {os.getloadavg()[0]:.2f})")
    for k, v in sorted(per.items(), key=lambda kv: -kv[1]):
        print(f"  {k:22s} {1e3 * v:7.1f} ms/run  {1e6 * v / 150:7.1f} us/step  {100 * v / np.mean(cpu):5.1f} %")
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
