"""Run a problem file from Python: the library side of ``mpfc run PROBLEM.toml --out DIR``.

    python examples/run_problem_file.py examples/xy_table.toml out/xy_table

Loads the TOML file (everything in it is validated, expressions by the safe parser), shows
what it describes, runs path following and tracking, writes the CSVs, ``summary.json`` and
the figure, and prints the path errors.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mpfc.files import problem_file as config
from mpfc.scenario import run_problem

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    file = Path(argv[0]) if argv else HERE / "custom_model.toml"
    out = Path(argv[1]) if len(argv) > 1 else Path("out") / file.stem
    problem = config.load(file)
    m = problem.model
    print(f"{problem.name}: {problem.description}")
    print(f"  model {m.name}: states {', '.join(m.state_names)}; inputs {', '.join(m.input_names)}; {m.ny} outputs")
    print(f"  path {problem.path.name}: theta in [{problem.path.theta_start:g}, {problem.path.theta_end:.4g}], "
          f"dimension {problem.path.dim}")
    results = run_problem(problem, out)
    for name, r in results.items():
        end = "not reached" if r.time_to_end is None else f"reached at t = {r.time_to_end:.1f} s"
        print(f"  {name:15s} path error max {r.path_error_max:.3g} (t >= {r.settle_time:g} s), end {end}")
    print(f"wrote {out}/path_following.csv, tracking.csv, summary.json, {problem.plot.file}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
