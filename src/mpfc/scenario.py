"""A problem file's closed loop: the one runner that every command and study worker calls.

A :class:`Scenario` is a :class:`~mpfc.files.problem_file.ProblemFile` and which of its two
controllers to run (``"path_following"`` or ``"tracking"``); :meth:`Scenario.run` maps the file
onto :func:`mpfc.simulate` once, here: the controller the file configures (solver options,
projection, failure policy, input delay), the plant of its ``[plant]`` table (model mismatch,
disturbance, measurement noise, the plant's input delay), the ``[simulation]`` table (x0,
duration, settle time, stop at the end, end tolerance) and, where asked, the approach mode.
``mpfc run``, ``mpfc robot``, the studies' worker and ``mpfc stress`` all run their loops so.

Randomness follows one rule (:func:`noise_rng`): the measurement noise of a run is drawn from
``numpy.random.default_rng(numpy.random.SeedSequence(seed, spawn_key=spawn_key))``, where
``seed`` is the file's ``[plant] seed`` unless the caller gives one and ``spawn_key`` is empty
for a single run; a study gives run ``i`` its own ``spawn_key`` (the i-th child stream of the
study's seed), so that runs are independent and reproducible one by one. With an empty
``spawn_key`` the stream is ``default_rng(seed)``.

:func:`run_problem` runs both controllers of a file and :func:`write_run` writes the run
directory: ``path_following.csv``, ``tracking.csv``, their ``.npz`` runs, ``summary.json`` (the
:class:`~mpfc.sim.summary.RunSummary` of each), the comparison figure, the corridor figure of a
problem with a corridor or speed limit and, when asked, ``animation.gif``. :func:`robot_file`
is the paper's robot benchmark as a problem file shipped inside the package (``mpfc robot``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.control.approach import Approach, ApproachMode
from mpfc.control.controller import Controller
from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.files.problem_file import ProblemFile
from mpfc.sim.options import SimulationOptions
from mpfc.sim.result import SimulationResult
from mpfc.sim.simulate import Plant, simulate

__all__ = ["Scenario", "FROM_FILE", "noise_rng", "run_problem", "write_run", "robot_file", "robot_problem_file", "KINDS"]

#: ``Scenario(approach=FROM_FILE)``: the approach mode of the file's ``[approach]`` table.
FROM_FILE = "file"
#: The two closed loops of a problem file, in the order they are run and written.
KINDS = ("path_following", "tracking")


def noise_rng(seed: int, spawn_key: Sequence[int] = ()) -> np.random.Generator:
    """The generator of a run's measurement noise: ``default_rng(SeedSequence(seed, spawn_key=spawn_key))``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigurationError(f"seed: expected a non-negative integer, got {seed!r}")
    key = tuple(int(k) for k in spawn_key)
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))


@dataclass(frozen=True, eq=False)
class Scenario:
    """One closed loop of a problem file, ready to run.

    Parameters
    ----------
    problem
        The problem file (:func:`mpfc.files.problem_file.load`); change its run settings with
        ``dataclasses.replace(problem, x0=..., duration=...)``.
    which
        ``"path_following"`` or ``"tracking"``.
    controller
        A controller of ``which`` problem built before (a worker keeps its controllers between
        runs); ``None``: :meth:`ProblemFile.controller` builds the file's. It is reset by the run.
    plant
        A :class:`~mpfc.Plant` built before; ``None``: the ``[plant]`` table's model (or the
        controller's) with its disturbance.
    approach
        The approach mode (:mod:`mpfc.control.approach`), path following only: an
        :class:`~mpfc.ApproachMode`, an :class:`~mpfc.Approach` built on ``controller``, ``None``
        (none), or :data:`FROM_FILE` (the default): the file's ``[approach]`` table for path
        following, none for tracking.
    measurement
        ``measurement(t, x) -> x_measured``, a sensor model in place of the plant state (see
        :func:`mpfc.simulate`); the ``[plant] noise`` is added on top of it.
    estimator
        An estimator built before (:meth:`mpfc.estimation.Estimation.estimator`), given with the
        ``controller`` of its problem; ``None``: the file's ``[estimator]`` one where the file
        has a ``[measurement]`` table (built here), else none.
    """

    problem: ProblemFile
    which: str = "path_following"
    controller: Controller | None = None
    plant: Plant | None = None
    approach: ApproachMode | Approach | str | None = "file"
    measurement: Callable[[float, np.ndarray], Any] | None = None
    estimator: Any = None

    def __post_init__(self) -> None:
        if isinstance(self.approach, str):
            if self.approach != FROM_FILE:
                raise ConfigurationError(f"approach: expected an ApproachMode, an Approach, None or {FROM_FILE!r}, "
                                         f"got {self.approach!r}")
            own = self.problem.approach if isinstance(self.problem, ProblemFile) else None
            object.__setattr__(self, "approach", own if self.which == "path_following" else None)
        if not isinstance(self.problem, ProblemFile):
            raise ConfigurationError(
                f"problem: expected an mpfc.files.problem_file.ProblemFile, got {type(self.problem).__name__}")
        if self.which not in KINDS:
            raise ConfigurationError(f"which: expected 'path_following' or 'tracking', got {self.which!r}")
        if self.controller is not None and not isinstance(self.controller, Controller):
            raise ConfigurationError(f"controller: expected an mpfc.Controller or None, got {type(self.controller).__name__}")
        if self.plant is not None and not isinstance(self.plant, Plant):
            raise ConfigurationError(f"plant: expected an mpfc.Plant or None, got {type(self.plant).__name__}")
        if self.approach is not None and self.which != "path_following":
            raise ConfigurationError(f"approach: expected None for the {self.which} controller (the approach mode "
                                     f"is path following's), got {self.approach!r}")

    @classmethod
    def from_file(cls, file: str | FilePath, which: str = "path_following") -> Scenario:
        """The scenario of a problem file on disk."""
        return cls(config.load(file), which)

    def build_controller(self) -> Controller:
        """The controller the run uses: ``controller``, the nominal one of a prebuilt ``approach``, or the file's."""
        if self.controller is not None:
            return self.controller
        if isinstance(self.approach, Approach):
            return self.approach.nominal
        return self.problem.controller(self.which)

    def build_plant(self, dt: float) -> Plant:
        """The plant the run uses: ``plant``, or the ``[plant]`` table's model and disturbance at interval ``dt``."""
        if self.plant is not None:
            return self.plant
        settings = self.problem.plant
        if settings.engine == "mujoco":
            from mpfc.sim.mujoco_plant import MujocoPlant, PlantMismatch

            return MujocoPlant(self.problem.model, dt, mismatch=PlantMismatch(**settings.mismatch))
        model = settings.model if settings.model is not None else self.problem.model
        return Plant(model, dt, disturbance=settings.disturbance)

    def run(self, *, seed: int | None = None, spawn_key: Sequence[int] = (), progress: bool = False) -> SimulationResult:
        """Run the closed loop and return its result.

        Parameters
        ----------
        seed, spawn_key
            The noise stream (see the module's rule, :func:`noise_rng`); ``seed`` defaults to
            the file's ``[plant] seed``. Without ``[plant] noise`` no stream is drawn.
        progress
            Show a progress bar on stderr.

        Raises
        ------
        SolverError
            With a ``strict`` controller, or when the plant's integration fails; it carries
            ``partial_result`` (see :func:`mpfc.simulate`).
        """
        pf = self.problem
        ctl = self.build_controller()
        settings = pf.plant
        estimator = self.build_estimator()
        rng = None
        if settings.noise is not None or (estimator is not None and estimator.augmented.measurement.noise.any()):
            rng = noise_rng(settings.seed if seed is None else seed, spawn_key)
        options = SimulationOptions(settle_time=pf.settle_time, end_tolerance=pf.end_tolerance,
                                    measurement_noise=settings.noise, rng=rng, measurement=self.measurement,
                                    input_delay=settings.input_delay, progress=progress)
        assert not isinstance(self.approach, str)  # resolved by __post_init__
        return simulate(ctl, pf.x0, duration=pf.duration, plant=self.build_plant(ctl.control_period),
                        stop_at_end=pf.stop_at_end, approach=self.approach, options=options, estimator=estimator)

    def build_estimator(self) -> Any:
        """The estimator the run uses: ``estimator``, or the file's (``[measurement]``, ``[disturbance]``,
        ``[estimator]``) for ``which`` problem, or ``None``. The file's is checked for detectability
        first (``[estimator] check``, default true; :func:`check_estimation`)."""
        if self.estimator is not None or self.problem.estimation is None:
            return self.estimator
        est = self.problem.estimation
        if est.check:
            check_estimation(self.problem, self.which)
        return est.estimator(getattr(self.problem, self.which), cache_dir=self.problem.solver.cache_dir)


_CHECKED: dict[int, Any] = {}  # id(problem) -> (problem, report) of check_estimation, one per process and problem


def check_estimation(problem: ProblemFile, which: str = "path_following") -> Any:
    """The detectability test of the file's estimation along the path at its nominal speed.

    Runs the nominal closed loop of ``which`` problem (the controller given the plant's state,
    the nominal plant, the file's x0 and duration), takes the points where it moves along the
    path (:func:`mpfc.estimation.moving_points`) and tests the augmented model there
    (:func:`mpfc.estimation.check_detectable`); raises its :class:`~mpfc.ConfigurationError`
    when the disturbance model is not detectable. Done once per process and problem.
    """
    est = problem.estimation
    if est is None:
        raise ConfigurationError("problem.estimation: expected a file with a [measurement] table, got none")
    ocp = getattr(problem, which)
    hit = _CHECKED.get(id(ocp))
    if hit is not None and hit[0] is ocp:
        return hit[1]
    from mpfc.estimation import moving_points

    ctl = Controller(ocp, options=problem.solver, projection=problem.projection, policy=problem.policy)
    nominal = simulate(ctl, problem.x0, duration=problem.duration, stop_at_end=problem.stop_at_end,
                       options=SimulationOptions(settle_time=problem.settle_time, end_tolerance=problem.end_tolerance))
    idx = list(ctl.projector.indices)
    y = np.array([ocp.model.output_of(xk)[idx] for xk in nominal.x])  # what the path is compared with
    x, u = moving_points(nominal.x, nominal.u, nominal.theta, y=y)
    report = est.detectability(ocp.model, x, u, dt=ocp.dt, substeps=ocp.substeps)
    _CHECKED[id(ocp)] = (ocp, report)
    return report


# -- a run directory -------------------------------------------------------------------------------
def run_problem(problem: ProblemFile, out: str | FilePath, *, progress: bool = False, animation: bool = False,
                stride: int = 2) -> dict[str, SimulationResult]:
    """Run path following and tracking of a problem file and write the run directory ``out`` (:func:`write_run`).

    Returns the two results keyed ``"path_following"`` and ``"tracking"``.
    """
    if not isinstance(problem, ProblemFile):
        raise ConfigurationError(f"problem: expected an mpfc.files.problem_file.ProblemFile, got {type(problem).__name__}")
    results = {kind: Scenario(problem, kind).run(progress=progress) for kind in KINDS}
    write_run(problem, results, out, animation=animation, stride=stride)
    return results


def write_run(problem: ProblemFile, results: Mapping[str, SimulationResult], out: str | FilePath, *,
              animation: bool = False, stride: int = 2) -> list[str]:
    """Write the run directory of a problem file's two closed loops; returns the names of the files written.

    ``<kind>.csv`` and ``<kind>.npz`` per result, ``summary.json`` (each result's
    :meth:`~mpfc.SimulationResult.summary`), the comparison figure (``[plot] file``), with a
    corridor or a speed limit ``corridor.png``, and with ``animation`` ``animation.gif`` (every
    ``stride``-th step, :func:`mpfc.analysis.animate.animate`).
    """
    missing = [k for k in KINDS if k not in results]
    if missing:
        raise ConfigurationError(f"results: expected the runs {list(KINDS)}, got {sorted(results)}")
    outdir = FilePath(out)
    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    for kind in KINDS:
        results[kind].to_csv(outdir / f"{kind}.csv")
        results[kind].save(outdir / f"{kind}.npz")
        written += [f"{kind}.csv", f"{kind}.npz"]
    summaries = {kind: results[kind].summary() for kind in KINDS}
    (outdir / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
    written.append("summary.json")
    written += _figures(problem, results, outdir)
    if animation:
        from mpfc.analysis.animate import animate

        animate([results[k] for k in KINDS], outdir / "animation.gif", stride=stride)
        written.append("animation.gif")
    return written


def _figures(problem: ProblemFile, results: Mapping[str, SimulationResult], outdir: FilePath) -> list[str]:
    """The comparison figure and, for a problem with a corridor or speed limit, the corridor figure."""
    from mpfc.analysis.plot import plot_comparison

    pl = problem.plot
    kwargs: dict[str, Any] = {}
    if pl.space == "output" and problem.model.output is not None:
        kwargs.update(output=problem.model.h, output_names=pl.output_names)
    fig = plot_comparison(
        results["path_following"], results["tracking"], problem.path, projection_indices=pl.plane,
        heading_index=pl.heading, v_bounds=(problem.timing.v_min, problem.timing.v_max),
        title=pl.title if pl.title is not None else f"path following vs tracking: {problem.name}", **kwargs,
    )
    fig.savefig(outdir / pl.file, dpi=120)
    written = [pl.file]
    pfp = problem.path_following
    if pfp.corridor is not None or pfp.speed_limit is not None:
        from mpfc.analysis.plot_corridor import plot_corridor

        plot_corridor({"path following": results["path_following"], "tracking": results["tracking"]}, problem.path,
                      corridor=pfp.corridor, speed_limit=pfp.speed_limit,
                      output=problem.model.h if problem.model.output is not None else None,
                      projection_indices=tuple(pfp.projection_indices or (0, 1)),
                      title=f"corridor and speed: {problem.name}").savefig(outdir / "corridor.png", dpi=120)
        written.append("corridor.png")
    return written


# -- the robot benchmark ---------------------------------------------------------------------------
def robot_file() -> FilePath:
    """The paper's robot benchmark (``benchmarks/robot_paper.md``) as the problem file shipped in the package."""
    return FilePath(str(resources.files("mpfc.models") / "data" / "robot.toml"))


def robot_problem_file(*, horizon: int | None = None, backend: str | None = None,
                       compiled: bool | None = None) -> ProblemFile:
    """The robot benchmark's problem file (:func:`robot_file`), with another horizon or solver back-end if given.

    ``None`` keeps the file's value (N = 20, IPOPT, interpreted).
    """
    overrides: dict[str, Any] = {}
    if horizon is not None:
        overrides["controller.horizon"] = horizon
    if backend is not None:
        overrides["solver.backend"] = backend
    if compiled is not None:
        overrides["solver.compiled"] = bool(compiled)
    f = robot_file()
    data = config.with_overrides(config.read(f), overrides)
    return config.from_dict(data, base_dir=f.parent, source=f)
