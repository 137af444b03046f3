"""`mpfc bench --problem examples/panda_board.toml` in Python: rti and riccati at N = 10, 20, 40 against IPOPT.

Usage: python benchmarks/arm_bench.py [--horizons 10 20 40] [--out benchmarks/results/arm_bench.json]

The Panda's path following (7 joints, dt = 10 ms) on its MuJoCo plant, every controller built
once, interpreted (the compiled builds and their feedback times: benchmarks/arm_speed.py),
then one closed loop each; per-step medians and the ratio to IPOPT at the same horizon, measured
in the same run. ``rti-sens`` is rti with the sensitivity feedback.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
from pathlib import Path

import casadi as ca

import mpfc
from mpfc.bench import run_benchmark
from mpfc.files import problem_file as config

FILE = Path(__file__).resolve().parents[1] / "examples" / "panda_board.toml"
COLUMNS = ("backend", "horizon", "median_ms", "feedback_median_ms", "feedback_p99_ms", "preparation_median_ms",
           "ratio_to_ipopt", "path_error_max", "time_to_end")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", nargs="+", type=int, default=[10, 20, 40])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    rows = run_benchmark(backends=["rti", "riccati"], horizons=a.horizons, rounds=1, compiled=False, progress=False,
                         problem=config.load(FILE))
    for r in rows:
        print({c: r[c] for c in COLUMNS}, flush=True)
    if a.out:
        doc = {
            "title": "The Panda's controllers side by side (Python)",
            "summary": "benchmarks/arm_bench.py: mpfc bench --problem examples/panda_board.toml --interpreted, rti and "
                       "riccati at each horizon against IPOPT in the same run, one closed loop each on the MuJoCo plant.",
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores of a shared VM",
            "command": "python benchmarks/arm_bench.py --out benchmarks/results/arm_bench.json",
            "versions": {"mpfc": mpfc.__version__, "casadi": ca.__version__, "python": platform.python_version()},
            "conditions": f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end; nice 10",
            "tables": [{"title": "Per-step times (ms) and path error (m)", "columns": [{"name": c} for c in COLUMNS],
                        "rows": [[r[c] for c in COLUMNS] for r in rows]}],
        }
        Path(a.out).write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
