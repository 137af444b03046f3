"""Figures of corridors and speed along the path: the race-track view of :mod:`mpfc.paths.corridor`.

:func:`plot_corridor` draws, for one or more closed loops on the same path: a) the plane
with the path, its corridor (a grey band between the edges r(theta) + w n(theta)) and the
driven lines; b) the signed lateral error against time with the corridor's bounds at the
result's theta; c) the lag error; d) the speed along the path against theta with the
speed limit. Built without pyplot, like :mod:`mpfc.analysis.plot`. Axes labels: ``"plane"``,
``"lateral"``, ``"lag"``, ``"speed"``; line gids ``"path"``, ``"corridor"``,
``"trajectory"``, ``"bound"``, ``"limit"``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import casadi as ca
import numpy as np
from matplotlib.figure import Figure

from mpfc.errors import ConfigurationError
from mpfc.paths.corridor import Corridor, SpeedLimit
from mpfc.paths.frame import frame_components, normal_offset
from mpfc.paths.path import Path
from mpfc.problem.model import output_names
from mpfc.sim.result import SimulationResult

__all__ = ["plot_corridor", "output_positions"]

_STYLES: tuple[dict[str, Any], ...] = ({"color": "black", "linestyle": "-"}, {"color": "tab:red", "linestyle": "--"},
           {"color": "tab:blue", "linestyle": "-."}, {"color": "tab:green", "linestyle": ":"})


def output_positions(result: SimulationResult, output: ca.Function | None, indices: Sequence[int]) -> np.ndarray:
    """The planar output positions (K + 1, 2) of a result's states, x_final last."""
    x = np.vstack([result.x, result.x_final[None, :]])
    i, j = indices[0], indices[1]
    if output is None:
        return x[:, [i, j]]
    y = np.asarray(output(x.T)).T.reshape(x.shape[0], -1)
    return y[:, [i, j]]


def _plane_names(result: SimulationResult, output: ca.Function | None) -> tuple[str, ...]:
    """The names of the components the plane is drawn in: the outputs' or the states'."""
    return tuple(result.state_names) if output is None else output_names(output, result.state_names)


def plot_corridor(
    results: Mapping[str, SimulationResult],
    path: Path,
    *,
    corridor: Corridor | None = None,
    speed_limit: SpeedLimit | None = None,
    output: ca.Function | None = None,
    projection_indices: Sequence[int] = (0, 1),
    title: str | None = None,
    figsize: tuple[float, float] = (12.0, 6.5),
) -> Figure:
    """The plane with the corridor, the lateral and lag errors, and the speed along the path.

    Parameters
    ----------
    results
        Closed loops by label (at most 4), all on ``path``.
    path
        The path r(theta).
    corridor, speed_limit
        Drawn when given.
    output
        The model's output function h(x) when the path lives in output space (``model.h``).
    projection_indices
        The two planar path components (default (0, 1)).
    title
        Figure title.
    figsize
        Figure size in inches.

    Returns
    -------
    matplotlib.figure.Figure
        Four axes labelled ``plane``, ``lateral``, ``lag`` and ``speed``; the plane's axes are
        named by the model's outputs (:func:`mpfc.problem.model.output_names`) or states.
    """
    if not isinstance(results, Mapping) or not results or len(results) > len(_STYLES):
        raise ConfigurationError(f"results: expected a mapping of 1 to {len(_STYLES)} labelled results, got {results!r}")
    for k, r in results.items():
        if not isinstance(r, SimulationResult) or r.steps == 0:
            raise ConfigurationError(f"results[{k!r}]: expected a SimulationResult with at least one step")
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")
    idx = frame_components(path, projection_indices)
    fig = Figure(figsize=figsize, layout="constrained")
    gs = fig.add_gridspec(3, 2, width_ratios=(1.25, 1.0))
    ax = fig.add_subplot(gs[:, 0], label="plane")
    ax_lat = fig.add_subplot(gs[0, 1], label="lateral")
    ax_lag = fig.add_subplot(gs[1, 1], label="lag", sharex=ax_lat)
    ax_s = fig.add_subplot(gs[2, 1], label="speed")
    th = path.samples(2000)
    centre = path(th)[:, list(idx)]
    if corridor is not None:
        left, right = corridor.widths(th)
        a = normal_offset(path, th, left, idx)
        b = normal_offset(path, th, -right, idx)
        ax.fill(np.r_[a[:, 0], b[::-1, 0]], np.r_[a[:, 1], b[::-1, 1]], color="0.88", zorder=0, gid="corridor",
                label="corridor")
        for edge in (a, b):
            ax.plot(edge[:, 0], edge[:, 1], color="0.45", linewidth=0.9, zorder=1, gid="corridor")
    ax.plot(centre[:, 0], centre[:, 1], color="0.6", linewidth=0.8, linestyle=(0, (6, 4)), zorder=1, gid="path",
            label="path")
    for (label, r), style in zip(results.items(), _STYLES, strict=False):
        p = output_positions(r, output, idx)
        ax.plot(p[:, 0], p[:, 1], linewidth=1.3, zorder=3, gid="trajectory", label=label, **style)
        if r.lateral_error.size == r.steps:
            ax_lat.plot(r.t, r.lateral_error, linewidth=1.2, gid="trajectory", label=label, **style)
            ax_lag.plot(r.t, r.lag_error, linewidth=1.2, gid="trajectory", **style)
        if corridor is not None:
            left, right = corridor.widths(r.theta)
            ax_lat.plot(r.t, left, color="0.5", linewidth=0.8, gid="bound", **{k: v for k, v in style.items() if k != "color"})
            ax_lat.plot(r.t, -right, color="0.5", linewidth=0.8, gid="bound", **{k: v for k, v in style.items() if k != "color"})
        if r.steps > 1:
            speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / r.dt
            ax_s.plot(r.theta, speed[: r.steps], linewidth=1.2, drawstyle="steps-post", gid="trajectory", **style)
    if speed_limit is not None:
        lim = speed_limit.limit(path, th, idx)
        top = max(float(np.max([np.max(np.linalg.norm(np.diff(output_positions(r, output, idx), axis=0), axis=1))
                                 / r.dt for r in results.values() if r.steps > 1] or [1.0])), 1e-9)
        ax_s.plot(th, np.minimum(lim, 1.25 * top), color="0.4", linewidth=1.0, gid="limit", label="speed limit")
        ax_s.legend(loc="lower right", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("driven lines in the corridor" if corridor is not None else "driven lines")
    names = _plane_names(next(iter(results.values())), output)
    ax.set_xlabel(names[idx[0]])
    ax.set_ylabel(names[idx[1]])
    ax_lat.set_ylabel("lateral error")  # in the path's length unit (m, cm, ...)
    ax_lat.legend(loc="best", fontsize=8)
    ax_lag.set_ylabel("lag error")
    ax_lag.set_xlabel("t [s]")
    ax_s.set_ylabel("speed")
    ax_s.set_xlabel("theta (path length)")
    if title is not None:
        fig.suptitle(title)
    return fig
