"""The ``mpfc`` command line."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path as FilePath
from typing import Any

from mpfc.errors import MPFCError, MPFCWarning

__all__ = ["main"]


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return " ".join(f"{k}={v}" for k, v in value.items() if v)
    return str(value)


def summary_table(summaries: dict[str, dict[str, Any]]) -> str:
    """A plain-text table with one column per controller: the metrics of :class:`~mpfc.sim.summary.RunSummary`
    (its table columns, then the status counts that are not zero)."""
    from mpfc.sim.summary import RunSummary

    keys = [*RunSummary.metric_names(), "status_counts"]
    names = list(summaries)
    width = max(len(k) for k in keys) + 2
    cols = [max(len(n), *(len(_fmt(summaries[n].get(k))) for k in keys)) + 3 for n in names]
    lines = ["".ljust(width) + "".join(n.rjust(c) for n, c in zip(names, cols, strict=True))]
    for k in keys:
        lines.append(k.ljust(width) + "".join(_fmt(summaries[n].get(k)).rjust(c) for n, c in zip(names, cols, strict=True)))
    return "\n".join(lines)


def run_robot(
    out: FilePath, *, horizon: int | None = None, backend: str | None = None, compiled: bool = False,
    progress: bool = True, animation: bool = False,
) -> dict[str, dict[str, Any]]:
    """Run the paper's robot, path following vs tracking, and write the run directory ``out``.

    The robot is the benchmark's problem file shipped in the package (:func:`mpfc.scenario.robot_file`,
    the problem of ``examples/robot.toml``), run by :func:`mpfc.scenario.run_problem`; ``horizon``
    and ``backend`` replace the file's (N = 20, IPOPT) when given. With ``animation`` also
    ``animation.gif``: both runs side by side (:func:`mpfc.analysis.animate.animate`).
    """
    from mpfc import scenario

    problem = scenario.robot_problem_file(horizon=horizon, backend=backend, compiled=compiled or None)
    results = scenario.run_problem(problem, out, progress=progress, animation=animation)
    return {name: r.summary() for name, r in results.items()}


def _cmd_robot(args: argparse.Namespace) -> int:
    out = FilePath(args.out)
    summaries = run_robot(
        out, horizon=args.horizon, backend=args.backend, compiled=args.compiled, progress=not args.quiet,
        animation=args.animate,
    )
    print(summary_table(summaries))
    print(f"\nwrote {out}/path_following.csv, tracking.csv, .npz, summary.json, figure1.png"
          + (", animation.gif" if args.animate else ""))
    return _verdicts("robot", summaries, out)


def _cmd_run(args: argparse.Namespace) -> int:
    from mpfc.errors import ConfigurationError
    from mpfc.files import problem_file as config

    if args.out is None and not args.check:
        raise ConfigurationError("--out: missing (the output directory; required unless --check)")
    problem = config.load(args.problem)
    if args.check:
        print(f"{args.problem}: ok ({problem.name}: model {problem.model.name}, path {problem.path.name}, "
              f"{problem.model.nx} states, {problem.model.nu} inputs)")
        print(f"path_following: {_backend_line(problem)}")
        return 0
    from mpfc.scenario import run_problem

    out = FilePath(args.out)
    results = run_problem(problem, out, progress=not args.quiet, animation=args.animate, stride=args.stride)
    summaries = {name: r.summary() for name, r in results.items()}
    print(summary_table(summaries))
    print(f"\nwrote {out}/path_following.csv, tracking.csv, .npz, summary.json, {problem.plot.file}"
          + (", animation.gif" if args.animate else ""))
    return _verdicts("run", summaries, out)


def _backend_line(problem: Any) -> str:
    """The back-end the path-following controller of a problem file gets and why (its ``[solver]``
    table's ``backend``, ``"auto"`` by default: :func:`mpfc.solvers.choice.choose_backend`)."""
    from mpfc.solvers.choice import choose_backend

    return choose_backend(problem.path_following.ocp(parametric=True), problem.solver).line()


def _verdicts(command: str, summaries: dict[str, dict[str, Any]], out: FilePath) -> int:
    """Print each run's verdict on one line (:func:`mpfc.sim.summary.verdict`); the exit status: 1 when
    the path-following run failed (the file's goal; the tracking run is its baseline), else 0. The run
    directory is written before, failed or not."""
    for name, summary in summaries.items():
        print(f"{name}: {summary['verdict']}")
        if summary.get("backend"):
            print(f"{name}: {summary['backend']}")
    if summaries["path_following"]["passed"]:
        return 0
    print(f"mpfc {command}: the path-following run failed (exit status 1); its data is in {out}", file=sys.stderr)
    return 1


def _cmd_bench(args: argparse.Namespace) -> int:
    from mpfc.bench import DEFAULT_HORIZONS, bench_table, plot_benchmark, run_benchmark, write_json
    from mpfc.files import problem_file as config
    from mpfc.solvers import BACKENDS

    rows = run_benchmark(
        backends=args.backends or BACKENDS,
        horizons=args.horizons or DEFAULT_HORIZONS,
        rounds=args.rounds,
        compiled=not args.interpreted,
        progress=not args.quiet,
        c_dir=FilePath(args.out).with_suffix("") / "c" if args.c else None,
        problem=None if args.problem is None else config.load(args.problem),
    )
    write_json(rows, args.out)
    figure = FilePath(args.out).with_suffix(".png")
    plot_benchmark(rows).savefig(figure, dpi=120)
    print(bench_table(rows))
    print(f"\nwrote {args.out} and {figure}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from mpfc.deploy import export_problem_file

    pkg = export_problem_file(args.problem, args.out, backend=args.backend, feedback=args.feedback)
    sizes = pkg.sizes
    kind = f"{pkg.backend} ({args.feedback} feedback)" if args.feedback else pkg.backend
    print(f"wrote {pkg.directory}: {kind}, N = {sizes['n']}, {sizes['nv']} decision variables, "
          f"{len(pkg.functions)} generated functions")
    print(f"build it: make -C {pkg.directory} && (cd {pkg.directory} && ./mpfc_example)")
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from mpfc.analysis.animate import animate
    from mpfc.sim.result import SimulationResult

    runs = [SimulationResult.load(f) for f in args.runs]
    info = animate(runs, args.out, stride=args.stride, fps=args.fps, dpi=args.dpi)
    print(f"wrote {info.path}: {info.frames} frames of {info.width} x {info.height} pixels at {info.fps:.3g} fps")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    import numpy as np

    from mpfc.analysis.stability import check_stability, design_terminal
    from mpfc.errors import ConfigurationError

    if (args.problem is None) == (not args.robot):
        raise ConfigurationError("check: give either a problem file (PROBLEM.toml) or --robot")
    if args.robot:
        from mpfc.models.paper_robot import ROBOT_X0, robot_problem

        problem, x0, label = robot_problem(), ROBOT_X0, "the paper's robot"
    else:
        from mpfc.files import problem_file as config

        pf = config.load(args.problem)
        problem, x0, label = pf.path_following, pf.x0, str(args.problem)
        print(f"{label}: {_backend_line(pf)}")
    rng = np.random.default_rng(args.seed)
    if args.design:
        problem = design_terminal(problem, rng=rng)
        print(f"{label}: designed terminal ingredients, terminal_level = {problem.terminal_level:.6g}")
    report = check_stability(problem, x0=x0, samples=args.samples, rng=rng)
    print(report.table())
    if args.json is not None:
        FilePath(args.json).write_text(report.dumps() + "\n")
        print(f"\nwrote {args.json}")
    return 1 if args.strict and not report.passed else 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from mpfc.errors import ConfigurationError
    from mpfc.studies import study as st

    s = st.load(args.study)
    if args.check:
        print(f"{args.study}: ok ({s.name}: {len(s.cases())} cases of {s.problem_file}, varying {', '.join(s.keys)})")
        return 0
    if args.out is None:
        raise ConfigurationError("--out: missing (the output directory; required unless --check)")
    if args.only is not None and (args.resume or args.trajectories):
        raise ConfigurationError("--only: reruns one case alone (with its trajectory); not with --resume or --trajectories")
    runs = st.sweep(s, args.out, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                    resume=args.resume, only=args.only, trajectories=args.trajectories, progress=not args.quiet)
    out = FilePath(args.out)
    if args.only is not None:
        row = runs.rows[0]
        print(f"case {args.only}: {row['status']} {row['message']}".rstrip())
        counts = {k[2:]: v for k, v in row.items() if k.startswith("n_") and isinstance(v, int)}
        print(summary_table({f"case {args.only}": {**row, "status_counts": counts}}))
        print(f"\nwrote {out}/only/run-{args.only:06d}.npz, .csv, .json")
        return 0
    print(st.summary_text(runs))
    if runs.meta.get("interrupted"):
        print(f"\ninterrupted: {len(runs)} of {len(s.cases())} runs kept in {out}; finish with --resume", file=sys.stderr)
        return 130
    print(f"\nwrote {out}/runs.parquet, summary.json, summary.png, parameters.png")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from mpfc.errors import ConfigurationError
    from mpfc.files import tune_file

    spec = tune_file.load(args.tune)
    if args.check:
        print(f"{args.tune}: ok ({spec.name}: {len(spec.parameters)} values of {spec.problem_file} tuned on "
              f"{len(spec.cases)} scenarios for {', '.join(o.name for o in spec.objectives)})")
        return 0
    if args.out is None:
        raise ConfigurationError("--out: missing (the output directory; required unless --check)")
    from mpfc.tune.search import SearchOptions
    from mpfc.tune.tuning import summary_text, tune

    options = SearchOptions(trials=args.trials, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                            storage=args.storage, resume=args.resume, timeout=args.timeout, progress=not args.quiet)
    result = tune(spec, args.out, options)
    print(summary_text(result))
    out = FilePath(args.out)
    if result.search.interrupted:
        print(f"\ninterrupted: the finished trials are kept in {result.search.meta['storage']}; continue with --resume",
              file=sys.stderr)
        return 130
    print(f"\nwrote {out}/" + ", ".join(result.info["written"]))
    return 0 if result.best is not None else 1


def _cmd_stress(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path as FilePath

    from mpfc.errors import ConfigurationError
    from mpfc.stress import FULL_PROBLEMS, StressConfig, run_stress, stress_table

    if args.full and (args.problem is not None or args.robot or args.quick):
        raise ConfigurationError("stress: --full runs the robot and the examples itself; expected no PROBLEM.toml, "
                                 "--robot or --quick with it")
    if not args.full and (args.problem is None) == (not args.robot):
        raise ConfigurationError("stress: give either a problem file (PROBLEM.toml), --robot or --full")
    if args.problem is not None:
        from mpfc.files import problem_file as config

        config.load(args.problem)  # a malformed file fails here, with its one-line message
    problems = list(FULL_PROBLEMS) if args.full else ["robot" if args.robot else str(args.problem)]
    say = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    reports = {}
    for problem in problems:
        cfg = StressConfig(problem=problem, backends=tuple(args.backends), quick=args.quick, runs=args.runs,
                           workers=args.workers, seed=args.seed, rows=tuple(args.rows) if args.rows else StressConfig.rows,
                           executor=args.executor, scheduler=args.scheduler, deadline=args.deadline,
                           approach=args.approach, duration=args.duration, command_line=main)
        out = FilePath(args.out) / FilePath(problem).stem if args.full else FilePath(args.out)
        if say is not None and args.full:
            say(f"== {problem} -> {out}")
        reports[problem] = run_stress(cfg, out, progress=say, resume=args.resume, bar=None if say else False)
        print(stress_table(reports[problem]))
    missed = [p for p, r in reports.items() if r["verdicts"]["verdict"] == "MISSED"]
    if args.full:
        whole = {"problems": reports, "verdict": "MISSED" if missed else "PASS", "missed": missed}
        (FilePath(args.out) / "reliability.json").write_text(json.dumps(whole, indent=2, default=float) + "\n")
    print(f"\nwrote {args.out}/reliability.json, reliability.txt and reliability.png"
          + (" (one directory per problem)" if args.full else ""))
    if missed:  # a missed target is a failed run of the matrix: exit 1, like a failed test
        print(f"mpfc stress: MISSED a target on {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


def _executor_arguments(parser: argparse.ArgumentParser, what: str, workers: str) -> None:
    """``--executor``, ``--workers`` and ``--scheduler`` of a command that runs closed loops on the
    studies' executors (``what``: what runs there; ``workers``: what ``--workers`` counts)."""
    parser.add_argument("--executor", default="process", choices=("serial", "process", "dask"),
                        help=f"where {what}: a local process pool (default), this process, or Dask")
    parser.add_argument("--workers", type=int, default=None, help=f"{workers} (default: CPU count)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                        help="Dask scheduler address (default $DASK_SCHEDULER_ADDRESS, else a LocalCluster)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mpfc``."""
    parser = argparse.ArgumentParser(
        prog="mpfc", description="Nonlinear model predictive path-following control (Faulwasser & Findeisen)."
    )
    from mpfc._version import __version__

    parser.add_argument("--version", action="version", version=f"mpfc {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    robot = sub.add_parser("robot", help="the paper's robot: path following vs tracking, figure and summary")
    robot.add_argument("--out", required=True, help="output directory (created if missing)")
    robot.add_argument("--horizon", type=int, default=None, help="prediction horizon in steps (default 20)")
    robot.add_argument("--backend", default=None, help="solver back-end: ipopt (the file's), auto, fatrop, sqp, riccati, rti")
    robot.add_argument("--compiled", action="store_true", help="compile the solver's functions (cached on disk)")
    robot.add_argument("--quiet", action="store_true", help="no progress bar")
    robot.add_argument("--animate", action="store_true", help="also write animation.gif (both runs side by side)")
    robot.set_defaults(func=_cmd_robot)
    bench = sub.add_parser("bench", help="solver back-ends on the robot benchmark: times, ratios, path errors")
    bench.add_argument("--out", required=True, help="JSON file to write (a list of rows)")
    bench.add_argument("--backends", nargs="+", default=None, help="back-ends (default: all)")
    bench.add_argument("--horizons", nargs="+", type=int, default=None, help="horizons (default: 10 20 40 80)")
    bench.add_argument("--rounds", type=int, default=3, help="interleaved rounds per configuration (default 3)")
    bench.add_argument("--interpreted", action="store_true", help="do not compile the back-ends")
    bench.add_argument("--c", action="store_true",
                       help="also run rti and riccati exported as C (mpfc.deploy; rows rti-c, riccati-c)")
    bench.add_argument("--problem", default=None, metavar="FILE",
                       help="a problem file's path following instead of the paper's robot (its x0, duration, plant)")
    bench.add_argument("--quiet", action="store_true", help="no progress bar")
    bench.set_defaults(func=_cmd_bench)
    run = sub.add_parser("run", help="run a problem file (TOML): path following vs tracking, figure and summary")
    run.add_argument("problem", help="the problem file, e.g. examples/xy_table.toml")
    run.add_argument("--out", help="output directory (created if missing); required unless --check")
    run.add_argument("--check", action="store_true", help="only read and validate the file")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--animate", action="store_true", help="also write animation.gif (both runs side by side)")
    run.add_argument("--stride", type=int, default=2, help="with --animate: every STRIDE-th step (default 2)")
    run.set_defaults(func=_cmd_run)
    export = sub.add_parser("export", help="the controller of a problem file as a standalone C99 package")
    export.add_argument("problem", help="the problem file, e.g. examples/robot.toml")
    export.add_argument("--out", required=True, help="the package directory (created; its files replaced)")
    export.add_argument("--backend", default=None, choices=["rti", "riccati"],
                        help="rti (default) or riccati: the back-ends generated as C")
    export.add_argument("--feedback", default=None, choices=["qp", "sensitivity"],
                        help="rti: what runs after the measurement, the QP (qp) or the prepared QP's sensitivity "
                             "(default: the file's [solver] rti_feedback)")
    export.set_defaults(func=_cmd_export)
    anim = sub.add_parser("animate", help="animate saved runs (.npz): the system to scale, its prediction, theta")
    anim.add_argument("runs", nargs="+", metavar="RUN.npz", help="runs saved by mpfc run/robot (side by side)")
    anim.add_argument("--out", required=True, help="the file to write: .gif or .mp4")
    anim.add_argument("--stride", type=int, default=1, help="draw every STRIDE-th step (default 1)")
    anim.add_argument("--fps", type=float, default=None, help="frames per second (default: real time, at most 30)")
    anim.add_argument("--dpi", type=int, default=80, help="pixels per inch (a panel is 5 x 4 inches; default 80)")
    anim.set_defaults(func=_cmd_animate)
    check = sub.add_parser("check", help="stability report: Theorem 1's conditions (A1-A7, (i)-(iii)) on a problem")
    check.add_argument("problem", nargs="?", default=None, help="the problem file (TOML), e.g. examples/robot.toml")
    check.add_argument("--robot", action="store_true", help="the paper's robot instead of a file")
    check.add_argument("--json", default=None, metavar="FILE",
                       help="also write the report as JSON (a list of {condition, result, value, detail})")
    check.add_argument("--design", action="store_true",
                       help="first design terminal ingredients (Riccati penalty and level, mpfc.design_terminal)")
    check.add_argument("--samples", type=int, default=1000, help="samples of the terminal region (default 1000)")
    check.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    check.add_argument("--strict", action="store_true", help="exit with status 1 unless every condition passes")
    check.set_defaults(func=_cmd_check)
    sweep = sub.add_parser("sweep", help="a study (TOML): Monte Carlo runs / parameter sweeps of whole closed loops")
    sweep.add_argument("study", help="the study file, e.g. examples/studies/robot_noise.toml")
    sweep.add_argument("--out", help="output directory (created if missing); required unless --check")
    _executor_arguments(sweep, "the runs execute", "processes / LocalCluster workers")
    sweep.add_argument("--resume", action="store_true", help="run only the cases not yet finished in --out")
    sweep.add_argument("--only", type=int, default=None, metavar="ID", help="rerun one case alone, with its trajectory")
    sweep.add_argument("--trajectories", action="store_true", help="also write every run's trajectory (NPZ)")
    sweep.add_argument("--check", action="store_true", help="only read and validate the study file")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=_cmd_sweep)
    tune = sub.add_parser("tune", help="a tune file (TOML): Optuna's search of weights, horizon, timing on scenarios")
    tune.add_argument("tune", help="the tune file, e.g. examples/tune/robot.toml")
    tune.add_argument("--out", help="output directory (created if missing); required unless --check")
    tune.add_argument("--trials", type=int, default=None, help="finished trials the study should hold (default: the file's)")
    _executor_arguments(tune, "the closed loops run", "processes / LocalCluster workers, and trials in flight")
    tune.add_argument("--storage", default=None, metavar="URL",
                      help="the Optuna storage, an SQLAlchemy URL (default sqlite:///OUT/tune.db)")
    tune.add_argument("--resume", action="store_true", help="continue the study in the storage")
    tune.add_argument("--timeout", type=float, default=None, metavar="S", help="start no new trial after S seconds")
    tune.add_argument("--check", action="store_true", help="only read and validate the tune file")
    tune.add_argument("--quiet", action="store_true", help="no progress bar")
    tune.set_defaults(func=_cmd_tune)
    stress = sub.add_parser("stress", help="the reliability matrix: random starts, perturbed plants, faults, NaN, files, budgets")
    stress.add_argument("problem", nargs="?", default=None, help="the problem file (TOML)")
    stress.add_argument("--robot", action="store_true", help="the paper's robot instead of a file")
    stress.add_argument("--out", required=True, help="output directory for reliability.json, reliability.txt and reliability.png")
    stress.add_argument("--quick", action="store_true", help="the CI tier: a few runs of each row")
    stress.add_argument("--full", action="store_true",
                        help="the whole full tier: the robot and the two example problems (examples/two_link_arm.toml, "
                             "examples/xy_table.toml), every row, 1000 runs each; DIR/<problem>/ per problem")
    stress.add_argument("--executor", choices=["process", "dask", "serial"], default="process",
                        help="where the closed loops run (mpfc.studies.study's executors; default process)")
    stress.add_argument("--scheduler", default=None, help="Dask scheduler address (with --executor dask)")
    stress.add_argument("--deadline", type=float, default=900.0, help="seconds one closed loop may take (default 900)")
    stress.add_argument("--approach", choices=["both", "on", "off"], default="both",
                        help="R2 where the approach mode applies (the robot): with and without it (default), or one")
    stress.add_argument("--backends", nargs="+", default=["ipopt", "riccati", "rti"], help="back-ends (default: ipopt riccati rti)")
    stress.add_argument("--runs", type=int, default=None, help="starts (R2) and plants (R3) per back-end (default 1000; quick 3)")
    stress.add_argument("--rows", nargs="+", default=None, help="rows to run (default: R2 R3 R4 R5 R6 R7)")
    stress.add_argument("--duration", type=float, default=None,
                        help="seconds of R2's and R3's closed loops (default: 3 x the timing law's fastest lap "
                             "+ the settle time, at least the file's duration)")
    stress.add_argument("--workers", type=int, default=2, help="processes or Dask workers (default 2)")
    stress.add_argument("--seed", type=int, default=0, help="seed of the random starts and plants")
    stress.add_argument("--resume", action="store_true",
                        help="keep the closed loops already in --out (runs.jsonl) and run only the rest")
    stress.add_argument("--quiet", action="store_true", help="no progress lines")
    stress.set_defaults(func=_cmd_stress)
    for cmd in sub.choices.values():  # `mpfc run --debug ...` as well as `mpfc --debug run ...`
        cmd.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show the traceback of an error")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mpfc`` console script.

    Exit status 0 on success, 1 for a run that failed (``mpfc run`` and ``mpfc robot``: the
    path-following run missed its goal, :func:`mpfc.sim.summary.verdict`; ``mpfc stress``: a
    target was missed; ``mpfc check --strict``: a condition failed), 2 for a bad input (a one-line ``key: expected ..., got ...``
    message on stderr), 3 for an unexpected internal error (one line; ``--debug`` shows the
    traceback of either).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    debug = bool(getattr(args, "debug", False))
    try:
        with warnings.catch_warnings():
            _warn_on_one_line()
            return int(args.func(args))
    except MPFCError as exc:
        if debug:
            raise
        print(f"mpfc {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug, not a bad input: say so in one line, keep the traceback for --debug
        if debug:
            raise
        print(f"mpfc {args.command}: internal error: {type(exc).__name__}: {_one_line(exc)} "
              "(run with --debug for the traceback)", file=sys.stderr)
        return 3


def _warn_on_one_line() -> None:
    """Show mpfc's warnings as ``mpfc: warning: ...`` on stderr, each text once and on one line (not
    Python's format with the warning's source line); other warnings as Python shows them. Called
    inside ``warnings.catch_warnings()``, which restores both afterwards."""
    shown: set[str] = set()
    python_show = warnings.showwarning

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int, file: Any = None,
             line: str | None = None) -> None:
        if not issubclass(category, MPFCWarning):
            python_show(message, category, filename, lineno, file, line)
            return
        text = _one_line(message) if isinstance(message, Warning) else " ".join(str(message).split())
        if text not in shown:
            shown.add(text)
            print(f"mpfc: warning: {text}", file=sys.stderr)

    warnings.filterwarnings("always", category=MPFCWarning)  # every one reaches show(), which keeps the first
    warnings.showwarning = show


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
