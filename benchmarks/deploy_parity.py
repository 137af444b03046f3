"""The exported C package against the Python controller, per example and horizon. A script.

For every shipped example that ``mpfc export`` accepts, at N = 10, 20, 40, 80 (``--horizons``):
the Python controller of the file (its back-end if ``riccati`` or ``rti``, else
``rti``; ``cold_start="sqp"``, the package's own) and its exported package (built with
``--gen-cflags``, default ``-O0``: every build has -ffp-contract=off, so the flags do not change
the numbers), each closing the file's own loop (duration, stop at the end) on the nominal
model. Writes the largest differences of the inputs and of theta over the loop, whether the
statuses and iterations agree, and both path errors to ``benchmarks/results/deploy_parity.json``::

    python benchmarks/deploy_parity.py
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import casadi
import numpy as np

import mpfc

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
from test_deploy_parity import EXPORTABLE, example_loops, example_pair  # noqa: E402


def measure(name: str, horizon: int, gen_cflags: str, backend: str | None = None) -> list[Any]:
    """One row: example, back-end, N, steps, max |du|, max |dtheta|, statuses equal, path errors, seconds."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        py, cc, pf = example_pair(name, horizon, Path(tmp), gen_cflags=gen_cflags, backend=backend)
        rp, rc = example_loops(py, cc, pf)
    n = min(rp.steps, rc.steps)
    du = float(np.max(np.abs(rc.u[:n] - rp.u[:n]))) if n else float("nan")
    dth = float(np.max(np.abs(rc.theta[:n] - rp.theta[:n]))) if n else float("nan")
    same = rp.steps == rc.steps and rc.status == rp.status and list(rc.iterations) == list(rp.iterations)
    return [name, py.options.backend, horizon, rp.steps, du, dth, "yes" if same else "no", rp.path_error_max,
            rc.path_error_max, round(time.perf_counter() - t0, 1)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40, 80])
    ap.add_argument("--examples", nargs="+", default=list(EXPORTABLE))
    ap.add_argument("--gen-cflags", default="-O0")
    ap.add_argument("--backend", choices=["rti", "riccati"], default=None,
                    help="every example on this back-end (default: the file's, else rti)")
    ap.add_argument("--append", action="store_true", help="add the rows to the results file's")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "deploy_parity.json"))
    args = ap.parse_args()
    rows = []
    for horizon in args.horizons:
        for name in args.examples:
            row = measure(name, horizon, args.gen_cflags, args.backend)
            print(json.dumps(row), flush=True)
            rows.append(row)
    command = "python benchmarks/deploy_parity.py " + " ".join(sys.argv[1:])
    if args.append and Path(args.out).exists():
        old = json.loads(Path(args.out).read_text())
        rows = old["tables"][1]["rows"] + rows
        command = f"{old['command']} && {command}"
    horizons = sorted({r[2] for r in rows})
    by_n = [[n, max(r[4] for r in rows if r[2] == n), max(r[5] for r in rows if r[2] == n),
             sum(r[6] == "yes" for r in rows if r[2] == n), sum(r[2] == n for r in rows)] for n in horizons]
    doc = {
        "title": "The exported C package against the default Python controller, every exportable example",
        "summary": "Each shipped example that mpfc export accepts, its default Python controller (the file's "
                   "back-end if riccati or rti, else rti; cold_start = 'sqp', the package's Gauss-Newton SQP) "
                   "and its exported package, each closing the file's own loop on the nominal model from step 0; "
                   "the largest differences of the inputs and of theta over the loop.",
        "date": datetime.date.today().isoformat(),
        "machine": f"2-core shared {platform.machine()} VM (other jobs beside it)",
        "command": command,
        "versions": {"mpfc": mpfc.__version__, "casadi": casadi.__version__, "python": platform.python_version()},
        "build": f"generated code {args.gen_cflags} -ffp-contract=off; runtime -std=c99 -O2 -ffp-contract=off",
        "tables": [
            {"title": "Largest difference C - Python per horizon, over every example (target <= 1e-9)",
             "columns": [{"name": "N"}, {"name": "largest input difference", "format": ".2e"},
                         {"name": "largest theta difference", "format": ".2e"},
                         {"name": "loops with the same statuses and iterations"}, {"name": "loops"}],
             "rows": by_n},
            {"title": "Per example and horizon",
             "columns": [{"name": "example"}, {"name": "backend"}, {"name": "N"}, {"name": "steps"},
                         {"name": "input difference", "format": ".2e"}, {"name": "theta difference", "format": ".2e"},
                         {"name": "same statuses and iterations"},
                         {"name": "path error max, Python", "format": ".3e"},
                         {"name": "path error max, C", "format": ".3e"},
                         {"name": "seconds (export, build, both loops)", "show": False}],
             "rows": rows,
             "note": "race_track.toml is not exported: its progress reward is not a least-squares cost, which "
                     "the Gauss-Newton back-ends (and so the package) need."},
        ],
    }
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
