"""The ``mpfc`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path as FilePath
from typing import Any

from .errors import MPFCError

__all__ = ["main"]


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return " ".join(f"{k}={v}" for k, v in value.items() if v)
    return str(value)


def summary_table(summaries: dict[str, dict[str, Any]]) -> str:
    """A plain-text table with one column per controller."""
    keys = [
        "path_error_max", "path_error_mean", "time_to_end", "input_violation_max", "theta_monotone",
        "solve_ms_median", "solve_ms_p95", "solve_ms_max", "loop_s", "status_counts",
    ]
    names = list(summaries)
    width = max(len(k) for k in keys) + 2
    cols = [max(len(n), *(len(_fmt(summaries[n].get(k))) for k in keys)) + 3 for n in names]
    lines = ["".ljust(width) + "".join(n.rjust(c) for n, c in zip(names, cols, strict=True))]
    for k in keys:
        lines.append(k.ljust(width) + "".join(_fmt(summaries[n].get(k)).rjust(c) for n, c in zip(names, cols, strict=True)))
    return "\n".join(lines)


def run_robot(out: FilePath, *, horizon: int = 20, progress: bool = True) -> dict[str, dict[str, Any]]:
    """Run the paper's robot, path following vs tracking, and write CSVs, summary and figure."""
    from . import Controller, simulate
    from .plot import plot_comparison
    from .robot import ROBOT_DURATION, ROBOT_X0, robot_problem, robot_tracking_problem

    out.mkdir(parents=True, exist_ok=True)
    pf_problem = robot_problem(horizon=horizon)
    results = {}
    for name, problem in (("path_following", pf_problem), ("tracking", robot_tracking_problem(horizon=horizon))):
        results[name] = simulate(
            Controller(problem), ROBOT_X0, duration=ROBOT_DURATION, stop_at_end=False, progress=progress
        )
        results[name].to_csv(out / f"{name}.csv")
    summaries = {name: r.summary() for name, r in results.items()}
    (out / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
    fig = plot_comparison(
        results["path_following"],
        results["tracking"],
        pf_problem.path,
        v_bounds=(pf_problem.timing.v_min, pf_problem.timing.v_max),
        title="MPFC vs trajectory-tracking NMPC: the paper's robot (Figure 1)",
    )
    fig.savefig(out / "figure1.png", dpi=120)
    return summaries


def _cmd_robot(args: argparse.Namespace) -> int:
    out = FilePath(args.out)
    summaries = run_robot(out, horizon=args.horizon, progress=not args.quiet)
    print(summary_table(summaries))
    print(f"\nwrote {out}/path_following.csv, tracking.csv, summary.json, figure1.png")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mpfc``."""
    parser = argparse.ArgumentParser(
        prog="mpfc", description="Nonlinear model predictive path-following control (Faulwasser & Findeisen)."
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"mpfc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    robot = sub.add_parser("robot", help="the paper's robot: path following vs tracking, figure and summary")
    robot.add_argument("--out", required=True, help="output directory (created if missing)")
    robot.add_argument("--horizon", type=int, default=20, help="prediction horizon in steps (default 20)")
    robot.add_argument("--quiet", action="store_true", help="no progress bar")
    robot.set_defaults(func=_cmd_robot)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mpfc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except MPFCError as exc:
        print(f"mpfc {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
