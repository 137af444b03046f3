"""The default rti feedback on the robot, in C and in Python, against a baseline source tree. A script.

Both trees (``--baseline``: the ``src`` directory of the code before; the new code: this
checkout's) export ``examples/robot.toml`` with ``--backend rti`` (the default QP feedback),
build the package (``make``: the Makefile's flags) and run, alternately in each of
``--rounds`` rounds, its ``mpfc_example`` over 150 steps (its own clock around
``mpfc_feedback``, step 0 excluded) and the Python controller (``rti``, compiled, the
file's cold start) over the file's nominal loop (``Controller.feedback``: measurement to
input, step 0 excluded). Per tree also the nominal path error of the C package (loaded,
:func:`mpfc.deploy.load`) and of the Python controller, and the largest input difference
between the trees' C loops. Updates ``benchmarks/results/deploy_rti_feedback.json``::

    python benchmarks/rti_feedback.py --baseline ../old/src --rounds 3
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "robot.toml"


def quantiles(v: Any) -> dict[str, float]:
    a = np.asarray(v, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.quantile(a, 0.99)), "max": float(a.max())}


def _python_controller() -> Any:
    from dataclasses import replace

    import mpfc
    from mpfc.files import problem_file as config

    pf = config.load(EXAMPLE)
    options = replace(pf.solver.with_backend("rti"), compiled=True)
    return pf, mpfc.Controller(pf.path_following, options=options, projection=pf.projection, policy=pf.policy)


def _nominal(pf: Any, ctl: Any) -> Any:
    import mpfc

    return mpfc.simulate(ctl, pf.x0, duration=pf.duration, stop_at_end=pf.stop_at_end,
                         options=mpfc.SimulationOptions(settle_time=pf.settle_time))


def worker_build(directory: Path) -> dict[str, Any]:
    """Export and build the package into ``directory``; the path errors of C and Python."""
    from mpfc import deploy
    from mpfc.cli.commands import main as cli

    if cli(["export", str(EXAMPLE), "--out", str(directory), "--backend", "rti"]):
        raise RuntimeError(f"mpfc export into {directory} failed")
    subprocess.run(["make", "-C", str(directory)], check=True, capture_output=True)
    pf, py = _python_controller()
    cc = deploy.load(directory)
    return {"c_path_error_max": float(_nominal(pf, cc).path_error_max),
            "python_path_error_max": float(_nominal(pf, py).path_error_max)}


def worker_python() -> dict[str, Any]:
    """The Python controller's feedback times (us) over the nominal loop."""
    pf, py = _python_controller()
    r = _nominal(pf, py)
    return quantiles(1e6 * np.asarray(r.feedback_time[1:], dtype=float))


def run_c(directory: Path) -> tuple[dict[str, float], np.ndarray]:
    out = directory / "loop.csv"
    subprocess.run([str(directory / "mpfc_example"), "150", str(out)], check=True, capture_output=True)
    rows = list(csv.DictReader(out.open()))
    us = [float(r["feedback_us"]) for r in rows[1:]]
    return quantiles(us), np.array([[float(r[k]) for k in ("u1", "u2", "v")] for r in rows])


def call_worker(src: Path, *args: str) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, __file__, "--worker", *args], check=True, capture_output=True, text=True,
                       env=env)
    return dict(json.loads(p.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="the src directory of the code before")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "deploy_rti_feedback.json"))
    ap.add_argument("--tables-only", action="store_true", help="rewrite the tables of --out from its raw data")
    args = ap.parse_args()
    if args.tables_only:
        raw = json.loads(Path(args.out).read_text())["raw"]
        write(args, raw["builds"], raw["rounds"], raw["conditions"])
        return
    if args.worker:
        kind, *rest = args.worker
        print(json.dumps(worker_build(Path(rest[0])) if kind == "build" else worker_python()))
        return
    if not args.baseline:
        ap.error("--baseline is required")
    trees = {"before": Path(args.baseline).resolve(), "after": ROOT / "src"}
    with tempfile.TemporaryDirectory() as tmp:
        dirs = {side: Path(tmp) / side for side in trees}
        builds = {side: call_worker(src, "build", str(dirs[side])) for side, src in trees.items()}
        print(json.dumps(builds), flush=True)
        rounds = []
        for k in range(args.rounds):
            row: dict[str, Any] = {"round": k + 1}
            inputs = {}
            for side, src in trees.items():
                row[f"c_{side}"], inputs[side] = run_c(dirs[side])
                row[f"python_{side}"] = call_worker(src, "python")
            row["c_input_difference"] = float(np.abs(inputs["before"] - inputs["after"]).max())
            print(json.dumps(row), flush=True)
            rounds.append(row)
    write(args, builds, rounds, f"load average {os.getloadavg()[0]:.1f} at the end")


def _cells(r: dict[str, Any], kind: str) -> list[float]:
    b, a = r[f"{kind}_before"], r[f"{kind}_after"]
    return [b["median"], a["median"], a["median"] / b["median"], b["p99"], a["p99"], b["max"], a["max"]]


def worst_case(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """Per controller: the rounds' median of median, p99 and max, and p99 / median (the worst
    case's definition: p99 <= 3x the median, the maximum within the sample time, 100 ms)."""
    rows = []
    for kind, name in (("c", "C"), ("python", "Python")):
        for side in ("before", "after"):
            q = {k: float(np.median([r[f"{kind}_{side}"][k] for r in rounds])) for k in ("median", "p99", "max")}
            rows.append([f"{name} {side}", q["median"], q["p99"], q["max"], q["p99"] / q["median"],
                         "yes" if q["p99"] <= 3 * q["median"] else "no", "yes" if q["max"] <= 1e5 else "no"])
    return {"title": "Worst case of the feedback (medians over the rounds), us",
            "columns": [{"name": "feedback"}, {"name": "median", "format": ".2f"}, {"name": "p99", "format": ".1f"},
                        {"name": "max", "format": ".1f"}, {"name": "p99 / median", "format": ".1f"},
                        {"name": "p99 <= 3x median"}, {"name": "max <= 100 ms"}],
            "rows": rows}


def write(args: Any, builds: dict[str, Any], rounds: list[dict[str, Any]], conditions: str) -> None:
    import casadi

    import mpfc

    us = [{"name": "round"}] + [{"name": n, "format": f} for n, f in (
        ("median before", ".2f"), ("median after", ".2f"), ("ratio", ".3f"), ("p99 before", ".1f"),
        ("p99 after", ".1f"), ("max before", ".1f"), ("max after", ".1f"))]
    doc = {
        "title": "The default rti feedback in C and in Python, before and after the prepared solution's forward pass "
                 "(robot, N = 20)",
        "summary": "examples/robot.toml with rti (the default QP feedback). C: mpfc export --backend rti, make, its "
                   "mpfc_example over 150 steps (clock_gettime around mpfc_feedback, step 0 excluded). Python: the "
                   "compiled rti controller over the file's nominal loop (Controller.feedback, measurement to input, "
                   "step 0 excluded). The code before (the QP by the interior point after the measurement) and after "
                   "(the QP solved for the predicted state in the preparation; the feedback moves its solution along "
                   "the gains and keeps it where no row changes activity, else the interior point), built once and "
                   "run alternately in each round. Targets: <= 10 us in C, <= 50 us in Python, the same path error.",
        "date": datetime.date.today().isoformat(),
        "machine": f"2-core shared {platform.machine()} VM (other jobs beside it)",
        "command": "python benchmarks/rti_feedback.py --baseline BEFORE/src --rounds " + str(len(rounds)),
        "baseline": "BEFORE: a checkout of the code before the change",
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "conditions": conditions,
        "build": "runtime -std=c99 -O2; generated code -O2 -march=native -fno-semantic-interposition -fno-math-errno "
                 "-ffp-contract=off",
        "tables": [
            {"title": "rti feedback in C, robot N = 20, us (before / after)", "columns": us,
             "rows": [[r["round"], *_cells(r, "c")] for r in rounds]},
            {"title": "rti feedback in Python (Controller.feedback), robot N = 20, us (before / after)", "columns": us,
             "rows": [[r["round"], *_cells(r, "python")] for r in rounds]},
            {"title": "Nominal path error (max) and the C loops' largest input difference, before / after",
             "columns": [{"name": "quantity"}, {"name": "before", "format": ".4e"}, {"name": "after", "format": ".4e"}],
             "rows": [["C path error", builds["before"]["c_path_error_max"], builds["after"]["c_path_error_max"]],
                      ["Python path error", builds["before"]["python_path_error_max"],
                       builds["after"]["python_path_error_max"]],
                      ["C inputs, largest difference", 0.0, max(r["c_input_difference"] for r in rounds)]]},
            worst_case(rounds),
        ],
        "raw": {"builds": builds, "rounds": rounds, "conditions": conditions},
    }
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
