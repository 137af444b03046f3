"""The paper's robot with and without its approach mode: reached counts, and no start made worse.

The approach mode (:mod:`mpfc.control.approach`, ``ApproachMode(angles=(2,))``) runs the paper's
MPFC first and approaches only once its loop stalls, so a start the paper's MPFC brings to the
end is the same loop with the mode. This runs, per back-end, each start twice in one process
(the mode off, then on) and counts the starts that reached the path's end, the reported stalls
and the starts that reached the end without the mode and missed with it (``worse``, the figure
that must be 0):

- ``quick``: the 3 near starts of ``mpfc stress --robot --quick`` (R2's seed, 10 s loops);
- ``near`` and ``far``: the first ``--near`` near and ``--far`` far starts of R2's full tier
  (the same seed; a far start is every 10th), 30 s loops as in R2.

::

    python benchmarks/robot_approach.py --backends ipopt riccati rti --out robot_approach.json \
        --results benchmarks/results/robot_approach.json

``--results`` writes the measurement file the docs render (date, machine, command, versions and
the counts); ``--out`` every loop's record.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpfc.stress import loops
from mpfc.stress.r2_starts import _r2_starts


def sets(near: int, far: int, seed: int, skip: int = 0) -> dict[str, tuple[float, list[tuple[int, np.ndarray]]]]:
    """The start sets: name -> (loop duration s, [(R2's index, x0)]); ``skip``: leave out the first
    ``skip`` near and far starts (and the quick tier's), to run a larger set in parts."""
    quick = [(i, x) for i, (cat, x) in enumerate(_r2_starts("robot", 3, seed, quick=True)) if cat == "near"]
    full = list(enumerate(_r2_starts("robot", 10 * max(far + skip, 1), seed)))
    near_starts = [(i, x) for i, (cat, x) in full if cat == "near"][skip:skip + near]
    far_starts = [(i, x) for i, (cat, x) in full if cat == "far"][skip:skip + far]
    return {"quick": (10.0, [] if skip else quick), "near": (30.0, near_starts), "far": (30.0, far_starts)}


def run(backend: str, duration: float, x0: np.ndarray, mode: bool) -> dict[str, Any]:
    """One closed loop of the robot from ``x0``, the approach mode on or off."""
    ap = loops.approach("robot", backend) if mode else None
    ctl = loops.controller("robot", backend) if ap is None else ap.nominal
    cpu = time.process_time()
    r = loops.run_loop("robot", ctl, x0, duration, approach=ap)
    return {"reached": r.time_to_end is not None, "time_to_end": r.time_to_end, "stalled_at": r.stalled_at,
            "approach_steps": int(r.approach.sum()),
            "first_approach_s": float(r.t[int(np.argmax(r.approach))]) if r.approach.any() else None,
            "path_error_last": float(r.path_error[-1]), "cpu_s": time.process_time() - cpu}


def compare(backend: str, duration: float, starts: list[tuple[int, np.ndarray]]) -> dict[str, Any]:
    """Each start with the mode off and on; the counts and every loop's record."""
    rows = []
    for i, x in starts:
        off, on = run(backend, duration, x, False), run(backend, duration, x, True)
        rows.append({"i": i, "x0": np.round(x, 6).tolist(), "off": off, "on": on})
    return counts(rows, duration)


def counts(rows: list[dict[str, Any]], duration: float) -> dict[str, Any]:
    """The counts over the loops ``rows`` (:func:`compare`'s records; the parts of a run may be joined)."""
    worse = [r["i"] for r in rows if r["off"]["reached"] and not r["on"]["reached"]]
    better = [r["i"] for r in rows if r["on"]["reached"] and not r["off"]["reached"]]

    def count(mode: str, key: str) -> int:
        return sum(bool(r[mode][key]) if key == "reached" else r[mode][key] is not None for r in rows)

    ends = {m: [r[m]["time_to_end"] for r in rows if r[m]["reached"]] for m in ("off", "on")}
    return {"starts": len(rows), "duration_s": duration,
            "reached_off": count("off", "reached"), "reached_on": count("on", "reached"),
            "stalled_off": count("off", "stalled_at"), "stalled_on": count("on", "stalled_at"),
            "worse": worse, "better": better,
            "same_loop_when_no_approach": all(r["on"]["approach_steps"] > 0 or r["on"] == {**r["off"], "cpu_s": r["on"]["cpu_s"]}
                                              for r in rows),
            "median_time_to_end_off": float(np.median(ends["off"])) if ends["off"] else None,
            "median_time_to_end_on": float(np.median(ends["on"])) if ends["on"] else None,
            "loops": rows}


SETS = {"quick": "mpfc stress --robot --quick's near starts", "near": "R2's near starts", "far": "R2's far starts"}


def results_file(report: dict[str, dict[str, Any]], command: str, machine: str) -> dict[str, Any]:
    """The measurement file of ``report`` (:func:`compare`'s counts per back-end and start set)."""
    import casadi

    import mpfc

    def median(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    rows = [[backend, SETS[name], c["starts"], c["duration_s"], f"{c['reached_off']} / {c['reached_on']}",
             len(c["worse"]), f"{c['stalled_off']} / {c['stalled_on']}",
             f"{median(c['median_time_to_end_off'])} / {median(c['median_time_to_end_on'])}"]
            for backend, by_set in report.items() for name, c in by_set.items()]
    columns = ["back-end", "starts", "runs", "duration s", "reached the end (without / with)",
               "reached without, missed with", "reported stalled (without / with)", "median time to the end s"]
    return {
        "title": "The robot's approach mode: reached counts with and without it",
        "summary": "benchmarks/robot_approach.py: the paper's robot (N = 20), each start run twice in one process, "
                   "the paper's MPFC alone and with ApproachMode(angles=(2,)) (the paper's MPFC first, the approach "
                   "once its loop stalls); R2's seed 0.",
        "date": datetime.date.today().isoformat(),
        "machine": machine,
        "command": command,
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "tables": [{"title": "Starts that reached the path's end without / with the approach mode",
                    "columns": [{"name": c} for c in columns], "rows": rows,
                    "note": "a start reported stalled with the mode and reached: simulate's stall check counts "
                            "theta and the path error over 3 s, and the paper's MPFC turned on the spot first."}],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backends", nargs="+", default=["ipopt", "riccati", "rti"])
    p.add_argument("--near", type=int, default=30, help="R2's first near starts to run")
    p.add_argument("--far", type=int, default=30, help="R2's first far starts to run")
    p.add_argument("--seed", type=int, default=0, help="R2's seed (mpfc stress --seed)")
    p.add_argument("--skip", type=int, default=0, help="leave out the first SKIP near and far starts")
    p.add_argument("--out", default=None, help="write the counts and every loop's record here (JSON)")
    p.add_argument("--results", default=None, help="write the measurement file the docs render here (JSON)")
    p.add_argument("--machine", default=f"{platform.machine()} {platform.processor()}".strip(),
                   help="the machine, as the measurement file names it")
    args = p.parse_args(argv)
    if min(args.near, args.far, args.skip) < 0:
        print(f"near, far, skip: expected counts >= 0, got {args.near}, {args.far}, {args.skip}", file=sys.stderr)
        return 2
    report: dict[str, dict[str, Any]] = {}
    for backend in args.backends:
        report[backend] = {}
        for name, (duration, starts) in sets(args.near, args.far, args.seed, args.skip).items():
            if not starts:
                continue
            c = compare(backend, duration, starts)
            report[backend][name] = c
            print(f"{backend:8s} {name:5s} {c['starts']:3d} starts, {duration:4.0f} s: reached the end "
                  f"{c['reached_off']} without / {c['reached_on']} with the mode; stalls {c['stalled_off']} / "
                  f"{c['stalled_on']}; worse with the mode {c['worse']}; better {c['better']}; median time to "
                  f"the end {c['median_time_to_end_off']} / {c['median_time_to_end_on']} s", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=float) + "\n")
    if args.results:
        command = "python benchmarks/robot_approach.py " + " ".join(sys.argv[1:] if argv is None else argv)
        Path(args.results).write_text(json.dumps(results_file(report, command, args.machine), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
