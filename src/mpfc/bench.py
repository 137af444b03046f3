"""The benchmark harness: the paper's robot (or a problem file's path following) for every back-end and horizon, interleaved.

Each (back-end, horizon) controller is built once (compiled code is cached on disk), then
the rounds run the closed loops interleaved — round 1 of every configuration, then round 2,
... — so that a shared, noisy machine slows all configurations alike. Ratios are taken
against IPOPT at the same horizon, measured in the same run. With a problem file
(``mpfc bench --problem FILE``) its path-following problem runs at each horizon from its ``x0`` for
its duration against its own plant (``[plant]``, e.g. MuJoCo for an arm).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.control.controller import Controller
from mpfc.errors import ConfigurationError
from mpfc.files.problem_file import ProblemFile
from mpfc.models.paper_robot import ROBOT_DURATION, ROBOT_X0, robot_problem
from mpfc.ocp.codegen import CASADI_VERSION
from mpfc.problem.problems import PathFollowingProblem
from mpfc.scenario import Scenario
from mpfc.sim.result import SimulationResult
from mpfc.sim.simulate import Plant, simulate
from mpfc.solvers import BACKENDS, RtiSettings, SolverOptions

__all__ = ["run_benchmark", "bench_table", "plot_benchmark", "write_json", "DEFAULT_HORIZONS"]

#: The horizons N the benchmark runs when none are given.
DEFAULT_HORIZONS = (10, 20, 40, 80)


@dataclass(frozen=True)
class _Case:
    """What the benchmark runs: the problem at a horizon, its start, duration, plant and solver options."""

    problem: Callable[[int], PathFollowingProblem]
    x0: np.ndarray
    duration: float
    plant: Callable[[float], Plant | None]
    options: SolverOptions

    @staticmethod
    def of(problem: ProblemFile | None) -> _Case:
        if problem is None:
            return _Case(lambda n: robot_problem(horizon=n), np.asarray(ROBOT_X0, dtype=float), ROBOT_DURATION,
                         lambda dt: None, SolverOptions())
        if not isinstance(problem, ProblemFile):
            raise ConfigurationError(f"problem: expected an mpfc.files.problem_file.ProblemFile or None, got "
                                     f"{type(problem).__name__}")
        return _Case(lambda n: dataclasses.replace(problem.path_following, horizon=n), problem.x0, problem.duration,
                     lambda dt: Scenario(problem).build_plant(dt), problem.solver)


def _machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "casadi": CASADI_VERSION,
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }


def run_benchmark(
    *,
    backends: Sequence[str] = BACKENDS,
    horizons: Sequence[int] = DEFAULT_HORIZONS,
    rounds: int = 3,
    compiled: bool = True,
    progress: bool = True,
    c_dir: str | os.PathLike[str] | None = None,
    problem: ProblemFile | None = None,
) -> list[dict[str, Any]]:
    """Run the robot benchmark, or a problem file's; one row per (back-end, horizon).

    Parameters
    ----------
    backends
        Back-end names (IPOPT is always included: it is the baseline of the ratios).
    horizons
        Prediction horizons N.
    rounds
        Closed loops per configuration; per-step times are pooled over the rounds.
    compiled
        Compile the non-IPOPT back-ends (IPOPT, the baseline, runs as a plain CasADi script would).
    progress
        Show a progress bar.
    c_dir
        Also export ``rti`` and ``riccati`` as C packages into this directory, build them
        (``-O2 -march=native``) and run them in the same interleaved rounds: rows
        ``rti-c`` / ``riccati-c``, whose times are the C controller's own (``clock_gettime``);
        with ``rti``, also ``rti-sens`` / ``rti-sens-c`` (``rti=RtiSettings(feedback="sensitivity")``).
        Each C row also gets ``example``: its package's ``mpfc_example`` run after the rounds
        (:func:`mpfc.deploy.run_example`: feedback and preparation median, p99, max in us).
    problem
        A problem file to run instead of the paper's robot: its path-following problem at each
        horizon, from its ``x0`` for its duration, against its ``[plant]``, with its solver
        options (the back-end replaced).
    """
    case = _Case.of(problem)
    names = list(dict.fromkeys(["ipopt", *backends]))
    _check_arguments(names, horizons, rounds)
    configs = [(b, int(n)) for n in horizons for b in names]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(configs) * (rounds + 1), desc="bench", unit="run", leave=False)
    controllers = _build_controllers(case, configs, compiled=compiled, bar=bar)
    configs = list(controllers)
    c_dirs: dict[tuple[str, int], FilePath] = {}
    if c_dir is not None:
        c_dirs = _export_c_twins(case, controllers, FilePath(c_dir))
        configs = list(controllers)
    if bar is not None:
        bar.total = len(configs) * rounds + len(names) * len(horizons)
    pooled = _run_rounds(case, controllers, rounds, bar=bar)
    # each package's own example (mpfc_example: the closed loop on the nominal model in C, no
    # Python around it), run after the rounds, one package at a time
    examples: dict[tuple[str, int], dict[str, Any]] = {}
    if c_dirs:
        from mpfc.deploy import run_example

        for c, d in c_dirs.items():
            examples[c] = run_example(d)
    if bar is not None:
        bar.close()
    medians = {c: float(np.median(np.concatenate(pooled[c].solve_time) * 1e3)) for c in configs}
    machine = _machine()
    rows = []
    for b, n in configs:
        row = _row(b, n, controllers[(b, n)], pooled[(b, n)], rounds=rounds, machine=machine)
        row["ratio_to_ipopt"] = medians[(b, n)] / medians[("ipopt", n)]
        if (b, n) in examples:
            row["example"] = examples[(b, n)]
        rows.append(row)
    return rows


def _check_arguments(names: Sequence[str], horizons: Sequence[int], rounds: int) -> None:
    for b in names:
        if b not in BACKENDS:
            raise ConfigurationError(f"backends: expected names from {list(BACKENDS)}, got {b!r}")
    if not horizons or any(int(n) < 1 for n in horizons):
        raise ConfigurationError(f"horizons: expected positive integers, got {list(horizons)}")
    if rounds < 1:
        raise ConfigurationError(f"rounds: expected an integer >= 1, got {rounds}")


def _build_controllers(case: _Case, configs: Sequence[tuple[str, int]], *, compiled: bool, bar: Any
                       ) -> dict[tuple[str, int], Controller]:
    """One controller per (back-end, horizon), then ``rti-sens`` (rti with the sensitivity feedback) beside each rti."""
    controllers: dict[tuple[str, int], Controller] = {}
    for b, n in configs:
        opts = dataclasses.replace(case.options.with_backend(b), compiled=compiled and b != "ipopt")
        controllers[(b, n)] = Controller(case.problem(n), options=opts)
        if bar is not None:
            bar.set_postfix_str(f"built {b} N={n}")
            bar.update(1)
    for n in [n for b, n in configs if b == "rti"]:
        controllers[("rti-sens", n)] = Controller(case.problem(n), options=dataclasses.replace(
            case.options.with_backend("rti"), rti=RtiSettings(feedback="sensitivity"), compiled=compiled))
    return controllers


def _export_c_twins(case: _Case, controllers: dict[tuple[str, int], Controller], c_dir: FilePath
                    ) -> dict[tuple[str, int], FilePath]:
    """Add the exported C twins of the Riccati back-ends (mpfc.deploy) to ``controllers``; their package directories."""
    from mpfc.deploy import export_and_load

    c_dirs: dict[tuple[str, int], FilePath] = {}
    for b, n in [c for c in list(controllers) if c[0] in ("rti", "riccati")]:
        c_dirs[(f"{b}-c", n)] = c_dir / f"{b}_N{n}"
        controllers[(f"{b}-c", n)] = export_and_load(controllers[(b, n)], c_dirs[(f"{b}-c", n)], x0=case.x0)
        if b == "rti":  # and rti with the sensitivity feedback in C
            c_dirs[("rti-sens-c", n)] = c_dir / f"rti-sens_N{n}"
            controllers[("rti-sens-c", n)] = export_and_load(controllers[("rti-sens", n)], c_dirs[("rti-sens-c", n)],
                                                             x0=case.x0)
    return c_dirs


@dataclass
class _Pooled:
    """One configuration's per-step times (s) and results, pooled over the rounds."""

    solve_time: list[np.ndarray] = field(default_factory=list)
    feedback_time: list[np.ndarray] = field(default_factory=list)
    preparation_time: list[np.ndarray] = field(default_factory=list)
    loop_time: list[float] = field(default_factory=list)
    results: list[SimulationResult] = field(default_factory=list)


def _run_rounds(case: _Case, controllers: dict[tuple[str, int], Controller], rounds: int, *, bar: Any
                ) -> dict[tuple[str, int], _Pooled]:
    """The closed loops, interleaved: round 1 of every configuration, then round 2, ..."""
    pooled = {c: _Pooled() for c in controllers}
    for _ in range(rounds):
        for c, ctl in controllers.items():
            res = simulate(ctl, case.x0, duration=case.duration, plant=case.plant(ctl.problem.dt), stop_at_end=False)
            p = pooled[c]
            p.solve_time.append(res.solve_time[1:])  # step 0 is the cold IPOPT initialization
            p.feedback_time.append(res.feedback_time[1:])
            p.preparation_time.append(res.preparation_time[1:])
            p.loop_time.append(res.loop_time)
            p.results.append(res)
            if bar is not None:
                bar.update(1)
    return pooled


def _row(b: str, n: int, ctl: Controller, p: _Pooled, *, rounds: int, machine: dict[str, Any]) -> dict[str, Any]:
    """The row of one configuration (``ratio_to_ipopt`` and ``example`` are added by the caller)."""
    st = np.concatenate(p.solve_time) * 1e3
    ft = np.concatenate(p.feedback_time) * 1e3
    pt = np.concatenate(p.preparation_time) * 1e3
    last = p.results[-1]
    counts: dict[str, int] = {}
    for r in p.results:
        for k, v in r.status_counts.items():
            counts[k] = counts.get(k, 0) + v
    return {
        "backend": b,
        "horizon": n,
        "compiled": ctl.build.compiled,
        "build_s": ctl.build.seconds,
        "median_ms": float(np.median(st)),
        "p95_ms": float(np.percentile(st, 95)),
        "max_ms": float(np.max(st)),
        "feedback_median_ms": float(np.median(ft)),
        "feedback_p99_ms": float(np.percentile(ft, 99)),
        "feedback_max_ms": float(np.max(ft)),
        "feedback_p95_ms": float(np.percentile(ft, 95)),
        "preparation_median_ms": float(np.median(pt)),
        # per step: the preparation before it plus its feedback
        "prep_plus_feedback_median_ms": float(np.median(pt + ft)),
        "loop_s": float(np.median(p.loop_time)),
        "path_error_max": last.path_error_max,
        "path_error_mean": last.path_error_mean,
        "input_violation_max": max(r.input_violation_max for r in p.results),
        "theta_monotone": all(r.theta_monotone for r in p.results),
        "time_to_end": last.time_to_end,
        "status_counts": counts,
        "ratio_to_ipopt": float("nan"),
        "rounds": rounds,
        "steps_per_round": last.steps,
        "machine": machine,
    }


def bench_table(rows: Sequence[dict[str, Any]]) -> str:
    """A plain-text table of :func:`run_benchmark` rows."""
    head = (
        f"{'backend':10s} {'N':>3s} {'median':>8s} {'p95':>8s} {'max':>8s} {'prep':>7s} {'feedback':>9s} {'prep+fb':>8s} "
        f"{'x ipopt':>8s} {'loop s':>7s} {'err max':>9s} {'err mean':>9s} {'u viol':>7s} status"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        bad = {k: v for k, v in r["status_counts"].items() if k != "success" and v}
        lines.append(
            f"{r['backend']:10s} {r['horizon']:3d} {r['median_ms']:8.3f} {r['p95_ms']:8.3f} {r['max_ms']:8.3f} "
            f"{r['preparation_median_ms']:7.3f} {r['feedback_median_ms']:9.3f} "
            f"{r.get('prep_plus_feedback_median_ms', float('nan')):8.3f} {r['ratio_to_ipopt']:8.3f} {r['loop_s']:7.3f} "
            f"{r['path_error_max']:9.2e} {r['path_error_mean']:9.2e} {r['input_violation_max']:7.1e} "
            f"{'all success' if not bad else bad}"
        )
    lines.append("times in ms per step, medians over all rounds, step 0 excluded: median/p95/max = the back-end's solve "
                 "(both phases);")
    lines.append("prep = Controller.prepare (before the measurement); feedback = Controller.feedback, measurement to input "
                 "(projection, solve or QP, checks, packing); prep+fb = median of their per-step sum;")
    lines.append("rti-sens = rti with RtiSettings(feedback='sensitivity') (the QP solved in prep, the feedback moves its plan "
                 "along the gains); x ipopt = median / IPOPT's")
    ex = [r for r in rows if "example" in r]
    if ex:
        lines += ["", "the C packages' own example (mpfc_example, clock_gettime in C, us, step 0 excluded):",
                  f"{'backend':10s} {'N':>3s} {'feedback median':>15s} {'p99':>8s} {'max':>8s} "
                  f"{'prepare median':>14s} {'p99':>8s} {'max':>8s} {'static bytes':>13s}"]
        for r in ex:
            e = r["example"]
            f, p = e["feedback"], e["prepare"]
            lines.append(f"{r['backend']:10s} {r['horizon']:3d} {f['median']:15.2f} {f['p99']:8.2f} {f['max']:8.2f} "
                         f"{p['median']:14.2f} {p['p99']:8.2f} {p['max']:8.2f} "
                         f"{e['state_bytes'] + e['table_bytes']:13d}")
        lines.append("riccati-c: feedback = the converged SQP step (it prepares nothing)")
    return "\n".join(lines)


def plot_benchmark(rows: Sequence[dict[str, Any]]) -> Any:
    """Per-step time against the horizon for every back-end (log-log), RTI's feedback dashed.

    Returns a :class:`matplotlib.figure.Figure` (never shown; save it with ``savefig``).
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    if not rows:
        raise ConfigurationError("rows: expected at least one benchmark row, got none")
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax_t, ax_e = fig.subplots(1, 2)
    for b in dict.fromkeys(r["backend"] for r in rows):
        mine = sorted((r for r in rows if r["backend"] == b), key=lambda r: r["horizon"])
        n = [r["horizon"] for r in mine]
        (line,) = ax_t.plot(n, [r["median_ms"] for r in mine], "o-", label=f"{b} (median per step)")
        ax_t.fill_between(n, [r["median_ms"] for r in mine], [r["p95_ms"] for r in mine], color=line.get_color(),
                          alpha=0.12)
        if b == "rti":
            ax_t.plot(n, [r["feedback_median_ms"] for r in mine], "o--", color=line.get_color(),
                      label="rti feedback (measurement to input)")
        ax_e.plot(n, [r["path_error_max"] for r in mine], "o-", color=line.get_color(), label=b)
    horizons = sorted({r["horizon"] for r in rows})
    for ax, ylabel, title in (
        (ax_t, "ms per step (band: median to p95)", "solve time on the robot benchmark"),
        (ax_e, "path error max, t >= 2 s", "accuracy"),
    ):
        ax.set(xscale="log", yscale="log", xlabel="horizon N", ylabel=ylabel, title=title)
        ax.set_xticks(horizons, labels=[str(h) for h in horizons])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    machine = rows[0].get("machine", {})
    fig.suptitle(f"mpfc bench — {machine.get('cpus', '?')} CPUs, CasADi {machine.get('casadi', '?')}", fontsize=10)
    return fig


def write_json(rows: Sequence[dict[str, Any]], path: str | FilePath) -> None:
    """Write the rows as a JSON list."""
    FilePath(path).parent.mkdir(parents=True, exist_ok=True)
    FilePath(path).write_text(json.dumps(list(rows), indent=2) + "\n")
