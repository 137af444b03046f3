"""R3's delayed plants with and without dead-time compensation (``Controller(input_delay=1)``).

R3 of ``mpfc stress`` gives every 2nd perturbed plant a one-step input delay the controller
does not know about; those plants limit-cycle at a few cm. This runs the same plants (the same
seeds, so the same gains, disturbance and noise) twice in one run: the controller blind to
the delay (R3's loop) and told it. Prints, per problem, the plants that reached the path's
end and the p50 / p95 / max of their largest path error, and writes the records as JSON::

    python benchmarks/delay_compensation.py --plants 40 --backend ipopt --out delay.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mpfc.stress.loops import problem_file
from mpfc.stress.r3_plants import _r3_outcome, _r3_run

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = {"robot": "robot", "two_link_arm": str(ROOT / "examples" / "two_link_arm.toml"),
            "xy_table": str(ROOT / "examples" / "xy_table.toml")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", nargs="+", default=["xy_table", "two_link_arm", "robot"], choices=list(PROBLEMS))
    p.add_argument("--plants", type=int, default=40, help="delayed plants per problem (R3's seeds 1, 3, 5, ...)")
    p.add_argument("--backend", default="ipopt")
    p.add_argument("--out", default=None, help="write every plant's two records here (JSON)")
    args = p.parse_args(argv)
    if args.plants < 1:
        print(f"plants: expected >= 1, got {args.plants}", file=sys.stderr)
        return 2
    report: dict[str, dict[str, list[dict[str, object]]]] = {}
    for name in args.problems:
        key = PROBLEMS[name]
        duration = problem_file(key).duration
        runs: dict[str, list[dict[str, object]]] = {"blind": [], "compensated": []}
        cpu = {"blind": 0.0, "compensated": 0.0}
        for i in range(args.plants):
            seed = 2 * i + 1  # R3's delayed plants (seed % 2 == 1)
            for label, comp in (("blind", False), ("compensated", True)):
                t0 = time.process_time()
                r = _r3_run(key, args.backend, seed, duration, compensate=comp)
                cpu[label] += time.process_time() - t0
                runs[label].append({"seed": seed, **r})
        report[name] = runs
        for label, rs in runs.items():
            ok = [r for r in rs if r["crash"] is None]
            o = _r3_outcome(ok)
            print(f"{name:13s} {args.backend:8s} {label:12s} plants {len(rs):4d}  crashes {len(rs) - len(ok)}  "
                  f"silent {sum(int(r['silent']) for r in ok)}  reached {sum(bool(r['reached']) for r in ok):4d}  "
                  f"path error p50 {o['path_error_p50']:.3g} p95 {o['path_error_p95']:.3g} max {o['path_error_max']:.3g}  "
                  f"CPU {cpu[label] / len(rs):.2f} s/plant", flush=True)
        ratio = np.median([b["path_error_max"] / c["path_error_max"] for b, c in zip(runs["blind"], runs["compensated"],
                                                                                  strict=True)
                           if b["crash"] is None and c["crash"] is None and c["path_error_max"] > 0])
        print(f"{name:13s} median per plant of blind / compensated largest path error: {ratio:.3g}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
