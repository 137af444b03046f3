"""How long the closed loops of ``mpfc stress`` run: long enough for the path of the file at hand.

R2 counts the starts that reach the path's end and R3 the plants that do, so a loop shorter than
the lap reports every start as a miss. A loop's duration therefore comes from the path and its
timing law: the *fastest lap*, the time theta needs from where the loops start to ``theta_end``
when it moves as fast as the law allows (``max_v g(theta, v)`` over V at every theta, integrated),
is a lower bound on any closed loop's lap, and the loops last :data:`LAP_MARGIN` times it plus the
file's settle time. The examples' own durations are 1.5-2.9 times their fastest laps: their
controllers trade progress against path error and inputs, and the path error settles first.
The file's own ``duration``, scaled to the part of the path the loops cover, is a floor (a file
whose author saw a slow lap says so there), and :data:`MAX_DURATION` a ceiling. A loop that
reaches the end stops there (R2), so a generous duration costs only the loops that miss.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from mpfc.stress import loops

__all__ = ["LAP_MARGIN", "MAX_DURATION", "MIN_DURATION", "LoopDuration", "loop_duration"]

#: Loops last this many fastest laps (plus the settle time): the examples need 1.5-2.9.
LAP_MARGIN = 3.0
#: No loop is shorter (s): the settle time and a stall need a few seconds to show.
MIN_DURATION = 2.0
#: No loop is longer (s), whatever the timing law: a law that barely moves must not hold a row for hours.
MAX_DURATION = 600.0


@dataclass(frozen=True)
class LoopDuration:
    """A row's loop duration and where it came from (recorded in the report).

    Attributes
    ----------
    seconds
        The duration of each closed loop (s).
    source
        ``"timing law"`` (the rule of this module), ``"file"`` (the file's own duration was longer)
        or ``"--duration"`` (given).
    theta_from
        Where on the path the loops start (theta).
    fastest_lap_s
        The time theta needs from ``theta_from`` to ``theta_end`` at the law's largest speed (s);
        None for a given duration.
    """

    seconds: float
    source: str
    theta_from: float
    fastest_lap_s: float | None

    def record(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        return asdict(self)

    def text(self) -> str:
        """One line for the table's title."""
        if self.fastest_lap_s is None:
            return f"loops of {self.seconds:.4g} s (--duration)"
        why = "the file's duration" if self.source == "file" else f"{LAP_MARGIN:g} x the timing law's fastest lap"
        return f"loops of {self.seconds:.4g} s ({why}; fastest lap {self.fastest_lap_s:.3g} s from theta {self.theta_from:.4g})"


def fastest_lap(key: str, theta_from: float, samples: int = 400) -> float:
    """The time theta needs from ``theta_from`` to the path's end at the timing law's largest speed (s).

    ``max_v g(theta, v)`` over 21 points of V at the midpoints of ``samples`` intervals of theta,
    integrated on 1 / speed by the midpoint rule (a law whose speed is 0 at the end itself, one
    that stops there, gives a finite lap); A7 keeps the speed positive before the end, and a law
    slower than 1e-9 somewhere gives an infinite lap (the caller's ceiling holds).
    """
    p = loops.problem_file(key).path_following
    law, path = p.timing, p.path
    edges = np.linspace(float(theta_from), float(path.theta_end), samples + 1)
    th = 0.5 * (edges[1:] + edges[:-1])
    vs = np.linspace(law.v_min, law.v_max, 21)
    T, V = np.meshgrid(th, vs, indexing="ij")
    speed = np.max(np.asarray(law(T, V), dtype=float), axis=1)
    if float(np.min(speed, initial=math.inf)) <= 1e-9:
        return math.inf
    return float(np.sum(np.diff(edges) / speed))


def loop_duration(key: str, theta_from: float | None = None, given: float | None = None) -> LoopDuration:
    """The duration of a row's loops on problem ``key`` that start near ``theta_from`` (default the path's start).

    ``given`` (``mpfc stress --duration``) is used as it is.
    """
    pf = loops.problem_file(key)
    path = pf.path_following.path
    start = float(path.theta_start if theta_from is None else theta_from)
    if given is not None:
        return LoopDuration(float(given), "--duration", start, None)
    lap = fastest_lap(key, start)
    by_law = LAP_MARGIN * lap + float(pf.settle_time)
    covered = (float(path.theta_end) - start) / (float(path.theta_end) - float(path.theta_start))
    by_file = float(pf.duration) * covered
    seconds = min(MAX_DURATION, max(MIN_DURATION, by_law, by_file))
    return LoopDuration(seconds, "file" if by_file > by_law and seconds == by_file else "timing law", start, lap)
