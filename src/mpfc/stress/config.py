"""What ``mpfc stress`` runs: :class:`StressConfig` (the problem, back-ends, tier, rows, executor)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mpfc.errors import ConfigurationError

__all__ = ["ROWS", "StressConfig"]

#: The rows of the matrix, in the order they run (one module each: r2_starts, r3_plants, ...).
ROWS = ("R2", "R3", "R4", "R5", "R6", "R7")


@dataclass(frozen=True)
class StressConfig:
    """What ``mpfc stress`` runs.

    Parameters
    ----------
    problem
        ``"robot"`` (the paper's robot, N = 20) or the path of a problem file (its path-following
        problem, x0, duration and end tolerance).
    backends
        Back-ends to run (default ipopt, riccati, rti).
    quick
        The CI tier: a few runs per row (the robot's R2 starts within 2.5 of its path's end).
    runs
        Starts of R2 and plants of R3 per back-end (default: 1000, quick: 3).
    workers
        Processes of the pool, or Dask workers (1 with ``executor="process"``: run in this process).
    executor
        Where the closed loops run: ``"process"`` (a local pool of child processes of
        :mod:`mpfc.studies.study`'s engine: a run that crashes its process or passes ``deadline`` is
        a recorded crash, the matrix goes on), ``"dask"`` (``scheduler`` or a LocalCluster)
        or ``"serial"``.
    deadline
        Seconds one closed loop may take before it is killed and counted as a crash.
    approach
        R2 on a problem the approach mode applies to (:mod:`mpfc.control.approach`; the robot): run
        the starts ``"both"`` with and without it, only ``"on"``, or only ``"off"``.
    seed
        Seed of the random starts and plants.
    duration
        Seconds of R2's and R3's closed loops (default: from the path and its timing law,
        :func:`mpfc.stress.durations.loop_duration`).
    rows
        Which rows to run.
    command_line
        The ``mpfc`` entry point (``argv -> exit code``) that R6 feeds its malformed files to;
        the command line passes its own. Required when R6 runs.
    """

    problem: str = "robot"
    backends: tuple[str, ...] = ("ipopt", "riccati", "rti")
    quick: bool = False
    runs: int | None = None
    workers: int = 2
    seed: int = 0
    rows: tuple[str, ...] = ROWS
    max_seconds: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    executor: str = "process"
    scheduler: str | None = None
    deadline: float | None = 900.0
    approach: str = "both"
    duration: float | None = None
    command_line: Callable[[list[str]], int] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        bad = [r for r in self.rows if r not in ROWS]
        if bad:
            raise ConfigurationError(f"rows: expected a subset of {list(ROWS)}, got {bad}")
        if self.runs is not None and (isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1):
            raise ConfigurationError(f"runs: expected an integer >= 1, got {self.runs!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigurationError(f"workers: expected an integer >= 1, got {self.workers!r}")
        if self.executor not in ("process", "dask", "serial"):
            raise ConfigurationError(f"executor: expected 'process', 'dask' or 'serial', got {self.executor!r}")
        if self.approach not in ("both", "on", "off"):
            raise ConfigurationError(f"approach: expected 'both', 'on' or 'off', got {self.approach!r}")
        if self.duration is not None and (isinstance(self.duration, bool) or not isinstance(self.duration, (int, float))
                                          or not math.isfinite(self.duration) or self.duration <= 0):
            raise ConfigurationError(f"duration: expected a finite number of seconds > 0, got {self.duration!r}")
        if "R6" in self.rows and self.command_line is None:
            raise ConfigurationError("command_line: expected the mpfc entry point (argv -> exit code) for row R6, "
                                     "got None (pass mpfc.cli.main, or leave R6 out of rows)")

    @property
    def n_runs(self) -> int:
        """Runs of R2 and R3 per back-end."""
        return self.runs if self.runs is not None else (3 if self.quick else 1000)
