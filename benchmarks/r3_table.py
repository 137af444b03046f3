"""R3 rows of the reliability table (the full tier, ``benchmarks/results/reliability_full_tier.json``) from the journals of ``mpfc stress`` runs.

A stress run appends every closed loop to ``OUT/runs.jsonl`` as it finishes, so a row that was
stopped early can still be reported, as the prefix of its plants that the journal holds
without a gap (plant seeds 0, 1, ..., K-1 of the row's 1,000). The figures are computed by the
same function as ``reliability.json``'s (``mpfc.stress.r3_plants._r3_outcome``)::

    python benchmarks/r3_table.py robot:riccati:m:/tmp/runs/riccati/robot.R3 \\
        "xy table:ipopt:cm:/tmp/runs/ipopt/xy_table.R3" --commit "$(git rev-parse --short HEAD)"

Each argument is ``PROBLEM:BACKEND:UNIT:OUT`` (PROBLEM is the table's label; OUT the run's
``--out``); one markdown row is printed per argument.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from mpfc.stress.r3_plants import _r3_outcome


def prefix(out: Path, seed: int = 0) -> list[dict[str, Any]]:
    """The R3 loops of ``out``'s journal for plant seeds seed*100000 + 0, 1, ... up to the first gap."""
    by_seed: dict[int, dict[str, Any]] = {}
    for line in (out / "runs.jsonl").read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a killed run's cut last line
            continue
        key = json.loads(rec["key"])
        if key[0] == "_r3_run":
            by_seed[int(key[3])] = rec["result"]
    runs, k = [], seed * 100_000
    while k in by_seed:
        runs.append(by_seed[k])
        k += 1
    return runs


def _g(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def _errors(o: dict[str, Any], unit: str) -> str:
    return f"{_g(o['path_error_p50'])} / {_g(o['path_error_p95'])} / {_g(o['path_error_max'])} {unit}"


def _reached(runs: list[dict[str, Any]]) -> int:
    return sum(bool(r["reached"]) for r in runs)


def row(label: str, backend: str, unit: str, runs: list[dict[str, Any]], of: int, commit: str) -> str:
    ok = [r for r in runs if r["crash"] is None]
    o = _r3_outcome(ok)
    parts = []
    for d in (0, 1):
        sub = [r for r in ok if r["delay"] == d]
        parts.append(f"{_reached(sub)}/{len(sub)}, {_errors(_r3_outcome(sub), unit)}")
    n = f"**{len(runs)}**" if len(runs) >= of else f"**{len(runs)}** of {of:,}"
    return (f"| {label} | {backend} | {n} | {len(runs) - len(ok)} | **{sum(r['silent'] for r in ok)}** of "
            f"{sum(r['violations'] for r in ok):,} | {_reached(ok)} | {_errors(o, unit)} | {parts[0]} | {parts[1]} | {commit} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rows", nargs="+", help="PROBLEM:BACKEND:UNIT:OUT")
    p.add_argument("--of", type=int, default=1000, help="the row's planned plants (default 1000)")
    p.add_argument("--commit", default="", help="the commit the loops ran on (the last column)")
    args = p.parse_args(argv)
    for spec in args.rows:
        label, backend, unit, out = spec.split(":", 3)
        runs = prefix(Path(out))
        if not runs:
            print(f"rows: expected a journal with R3 loops in {out!r}, got none", file=sys.stderr)
            return 2
        print(row(label, backend, unit, runs[:args.of], args.of, args.commit))
    return 0


if __name__ == "__main__":
    sys.exit(main())
