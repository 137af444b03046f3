"""Figures of closed-loop results, headless and without pyplot state.

:func:`plot_comparison` reproduces Figure 1 of Faulwasser & Findeisen (2008): a) the
movement in the projection plane, b) the input signals, c) tracking and d) path following,
each state against its reference. :func:`plot_result` shows one result on its own.

Both return a :class:`matplotlib.figure.Figure` built directly (never through pyplot), so
they work on any backend and leave no global state; save with ``fig.savefig(path, dpi=120)``.

The closed-loop curves are drawn from the measured states, so the path is assumed to live
in the state space (``h(x) = x`` for the plotted components), unless the model's output
function is passed as ``output=model.h``: then h(x) is drawn (paths in output space).

Every axes carries a label (``Axes.get_label()``) naming its role: ``"plane"``,
``"input:<name>"``, ``"input:v"``, ``"tracking:<state>"``, ``"path_following:<state>"``,
``"path_error"``. Lines carry a ``gid``: ``"path"``, ``"trajectory"``, ``"heading"``,
``"bound"``, ``"reference"``, ``"state"``, ``"input"``, ``"path_error"``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.gridspec import SubplotSpec

from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path
from mpfc.problem.model import output_names as _output_names
from mpfc.sim.result import SimulationResult

__all__ = ["plot_comparison", "plot_result"]

PATH_STYLE: dict[str, Any] = {"color": "0.65", "linewidth": 5.0, "solid_capstyle": "round", "zorder": 1}
"""The path and the references r_i(theta): a thick grey line."""
TRACKING_STYLE: dict[str, Any] = {"color": "black", "linestyle": "-", "linewidth": 1.4, "zorder": 3}
"""Closed loop of trajectory tracking: solid black."""
PATH_FOLLOWING_STYLE: dict[str, Any] = {"color": "black", "linestyle": "--", "linewidth": 1.4, "zorder": 4}
"""Closed loop of path following: dashed black."""
BOUND_STYLE: dict[str, Any] = {"color": "0.55", "linestyle": "-", "linewidth": 1.0, "zorder": 0}
"""Input bounds: thin solid grey."""

_HEADING_MARKERS = 8
_PATH_SAMPLES = 1000
_KIND_LABEL = {"tracking": "tracking", "path_following": "path following"}


# -- public API -----------------------------------------------------------------------------
def plot_comparison(
    path_following: SimulationResult,
    tracking: SimulationResult,
    path: Path,
    *,
    projection_indices: Sequence[int] = (0, 1),
    heading_index: int | None = 2,
    title: str | None = None,
    v_bounds: tuple[float, float] | None = None,
    figsize: tuple[float, float] = (12.0, 9.0),
    output: ca.Function | None = None,
    output_names: Sequence[str] | None = None,
) -> Figure:
    """Figure 1 of the paper: path following against trajectory tracking.

    Parameters
    ----------
    path_following, tracking
        The two closed loops; they must have the same state and input names.
        ``path_following.theta`` is theta(t_k), ``tracking.theta`` is theta_ref(t_k).
    path
        The path r(theta) both controllers were given.
    projection_indices
        The two path/state components spanning the plane of panel a (default x1, x2).
    heading_index
        State holding the heading angle (rad) used to orient the triangle markers in panel
        a, or ``None`` for no markers.
    title
        Optional figure title.
    v_bounds
        ``(v_min, v_max)`` of the virtual input, drawn in the last row of panel b (infinite
        values are skipped); ``None`` draws no bounds.
    figsize
        Figure size in inches.
    output, output_names
        For a path in output space: the model's output function ``h`` (``model.h``) and
        optional names of its components (default: :func:`mpfc.problem.model.output_names`,
        the state's name where a component is a state, else ``y1, y2, ...``). The plane and panels c
        and d then show h(x) instead of the states (and ``nx`` below reads ``ny``);
        ``projection_indices`` and ``heading_index`` refer to output components.

    Returns
    -------
    matplotlib.figure.Figure
        ``1 + (nu + 1) + 2 nx`` axes in this order: a) the plane; b) one row per input and
        one for v; c) one row per state of tracking; d) the same for path following.

    Raises
    ------
    ConfigurationError
        If an argument has the wrong type, a result has no steps, the results' state or
        input names differ, or ``projection_indices``/``heading_index``/``v_bounds`` are
        invalid.
    """
    _check_result("path_following", path_following)
    _check_result("tracking", tracking)
    _check_path(path)
    if tuple(tracking.state_names) != tuple(path_following.state_names):
        raise ConfigurationError(
            f"tracking: expected the same state names as path_following {tuple(path_following.state_names)}, "
            f"got {tuple(tracking.state_names)}"
        )
    if tuple(tracking.input_names) != tuple(path_following.input_names):
        raise ConfigurationError(
            f"tracking: expected the same input names as path_following {tuple(path_following.input_names)}, "
            f"got {tuple(tracking.input_names)}"
        )
    path_following = _output_view(path_following, output, output_names)
    tracking = _output_view(tracking, output, output_names)
    nx = path_following.x.shape[1]
    idx = _check_projection(projection_indices, path, nx)
    heading = _check_heading(heading_index, nx)
    vb = _check_v_bounds(v_bounds)

    results = (("tracking", tracking, TRACKING_STYLE), ("path_following", path_following, PATH_FOLLOWING_STYLE))
    nu = path_following.u.shape[1]

    fig = Figure(figsize=figsize, layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=(1.15, 1.0), height_ratios=(1.0, 1.0))

    # a) movement in the plane
    ax_a = fig.add_subplot(gs[0, 0], label="plane")
    _plane(ax_a, path, idx, results, heading)
    ax_a.set_title("a) movement in " + "-".join(path_following.state_names[i] for i in idx) + " plane")

    # b) input signals
    rows_b = _stack(fig, gs[0, 1], nu + 1, [f"input:{n}" for n in path_following.input_names] + ["input:v"])
    for j, ax in enumerate(rows_b[:nu]):
        for _, r, style in results:
            ax.plot(r.t, r.u[:, j], drawstyle="steps-post", gid="input", label=_KIND_LABEL.get(r.kind, r.kind), **style)
        _bounds(ax, (path_following.u_lb[j], path_following.u_ub[j]), [r.u[:, j] for _, r, _ in results])
        ax.set_ylabel(path_following.input_names[j])
    ax_v = rows_b[nu]
    ax_v.plot(path_following.t, path_following.v, drawstyle="steps-post", gid="input",
              label="path following", **PATH_FOLLOWING_STYLE)
    if vb is not None:
        _bounds(ax_v, vb, [path_following.v])
    ax_v.set_ylabel("v")
    rows_b[0].legend(loc="best", fontsize="small")
    rows_b[0].set_title("b) input signals")
    rows_b[-1].set_xlabel("t [s]")

    # c) tracking, d) path following: each state against r_i(theta(t))
    for pos, (kind, r, style), letter, name in (
        (gs[1, 0], results[0], "c", "tracking"),
        (gs[1, 1], results[1], "d", "path-following"),
    ):
        rows = _stack(fig, pos, nx, [f"{kind}:{n}" for n in r.state_names])
        _states_vs_reference(rows, r, path, style)
        rows[0].set_title(f"{letter}) {name}")

    if title is not None:
        fig.suptitle(title)
    return fig


def plot_result(
    result: SimulationResult,
    path: Path,
    *,
    projection_indices: Sequence[int] = (0, 1),
    heading_index: int | None = None,
    title: str | None = None,
    figsize: tuple[float, float] = (11.0, 6.0),
    output: ca.Function | None = None,
    output_names: Sequence[str] | None = None,
) -> Figure:
    """One closed loop: the plane view, the path error over time (log scale) and the inputs.

    Parameters
    ----------
    result
        The closed loop (path following or tracking).
    path
        The path r(theta) the controller was given.
    projection_indices
        The two path/state components spanning the plane (default x1, x2).
    heading_index
        State holding the heading angle (rad) for triangle markers in the plane, or
        ``None`` (default) for none.
    title
        Optional figure title (default: the result's kind and model).
    figsize
        Figure size in inches.
    output, output_names
        As in :func:`plot_comparison`: draw h(x) in the plane for a path in output space.

    Returns
    -------
    matplotlib.figure.Figure
        ``2 + nu`` axes (``3 + nu`` when the result has a virtual input v): the plane, the
        path error, one row per input, then v.

    Raises
    ------
    ConfigurationError
        If an argument has the wrong type, the result has no steps, or
        ``projection_indices``/``heading_index`` are invalid.
    """
    _check_result("result", result)
    _check_path(path)
    result = _output_view(result, output, output_names)
    nx, nu = result.x.shape[1], result.u.shape[1]
    idx = _check_projection(projection_indices, path, nx)
    heading = _check_heading(heading_index, nx)
    has_v = bool(np.isfinite(result.v).any())
    style = PATH_FOLLOWING_STYLE if result.kind == "path_following" else TRACKING_STYLE

    fig = Figure(figsize=figsize, layout="constrained")
    gs = fig.add_gridspec(1, 2, width_ratios=(1.2, 1.0))
    ax_a = fig.add_subplot(gs[0, 0], label="plane")
    _plane(ax_a, path, idx, [(result.kind, result, style)], heading)
    ax_a.set_title("movement in " + "-".join(result.state_names[i] for i in idx) + " plane")

    labels = ["path_error"] + [f"input:{n}" for n in result.input_names] + (["input:v"] if has_v else [])
    rows = _stack(fig, gs[0, 1], len(labels), labels)
    e = np.where(result.path_error > 0, result.path_error, np.nan)
    rows[0].plot(result.t, e, gid="path_error", **style)
    if np.isfinite(e).any():
        rows[0].set_yscale("log")
    rows[0].set_ylabel("path error")
    for j in range(nu):
        ax = rows[1 + j]
        ax.plot(result.t, result.u[:, j], drawstyle="steps-post", gid="input", **style)
        _bounds(ax, (result.u_lb[j], result.u_ub[j]), [result.u[:, j]])
        ax.set_ylabel(result.input_names[j])
    if has_v:
        rows[-1].plot(result.t, result.v, drawstyle="steps-post", gid="input", **style)
        rows[-1].set_ylabel("v")
    rows[-1].set_xlabel("t [s]")
    model = result.meta.get("model")
    fig.suptitle(title if title is not None else _KIND_LABEL.get(result.kind, result.kind) + (f" ({model})" if model else ""))
    return fig


# -- drawing helpers ------------------------------------------------------------------------
def _stack(fig: Figure, spec: SubplotSpec, rows: int, labels: Sequence[str]) -> list[Axes]:
    """``rows`` stacked axes in ``spec`` sharing the time axis; only the last one shows tick labels."""
    sub = spec.subgridspec(rows, 1, hspace=0.08)
    axes: list[Axes] = []
    for i in range(rows):
        ax = fig.add_subplot(sub[i, 0], sharex=axes[0] if axes else None, label=labels[i])
        ax.grid(True, linewidth=0.4, alpha=0.5)
        if i < rows - 1:
            ax.tick_params(labelbottom=False)
        axes.append(ax)
    return axes


def _plane(
    ax: Axes,
    path: Path,
    idx: tuple[int, int],
    results: Sequence[tuple[str, SimulationResult, dict[str, Any]]],
    heading: int | None,
) -> None:
    pts = path(path.samples(_PATH_SAMPLES))[:, list(idx)]
    ax.plot(pts[:, 0], pts[:, 1], gid="path", label="path", **PATH_STYLE)
    for kind, r, style in results:
        ax.plot(r.x[:, idx[0]], r.x[:, idx[1]], gid="trajectory", label=_KIND_LABEL.get(kind, kind), **style)
        if heading is not None:
            filled = style is TRACKING_STYLE
            k_sel = np.unique(np.round(np.linspace(0, r.steps - 1, min(_HEADING_MARKERS, r.steps))).astype(int))
            for k in k_sel:
                angle = float(np.degrees(r.x[k, heading]))
                ax.plot(
                    r.x[k, idx[0]], r.x[k, idx[1]], linestyle="none", marker=(3, 0, angle - 90.0), markersize=9,
                    markeredgecolor="black", markerfacecolor="black" if filled else "white", markeredgewidth=1.0,
                    gid="heading", label="_heading", zorder=5,
                )
    names = results[0][1].state_names
    ax.set_xlabel(names[idx[0]])
    ax.set_ylabel(names[idx[1]])
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")


def _bounds(ax: Axes, bounds: Sequence[float], data: Sequence[np.ndarray]) -> None:
    """Draw the finite ``bounds`` as horizontal lines; keep the y-range on the data.

    A bound farther from the data than the data's own span would flatten the signal, so it
    is drawn but left outside the view and noted in the corner instead.
    """
    values = np.concatenate([np.asarray(d, dtype=float).ravel() for d in data])
    values = values[np.isfinite(values)]
    lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 0.0)
    span = max(hi - lo, 1e-9 * max(1.0, abs(lo), abs(hi)))
    view_lo, view_hi, off = lo, hi, []
    for b in bounds:
        b = float(b)
        if not np.isfinite(b):
            continue
        ax.axhline(b, gid="bound", label="_bound", **BOUND_STYLE)
        if lo - span <= b <= hi + span or not values.size:
            view_lo, view_hi = min(view_lo, b), max(view_hi, b)
        else:
            off.append(b)
    pad = 0.08 * max(view_hi - view_lo, span)
    ax.set_ylim(view_lo - pad, view_hi + pad)
    if off:
        ax.text(0.995, 0.96, "bound " + ", ".join(f"{b:g}" for b in off) + " off scale", transform=ax.transAxes,
                ha="right", va="top", fontsize="x-small", color=BOUND_STYLE["color"])


def _states_vs_reference(rows: Sequence[Axes], r: SimulationResult, path: Path, style: dict[str, Any]) -> None:
    ref = path(r.theta) if np.isfinite(r.theta).all() else None
    label = _KIND_LABEL.get(r.kind, r.kind)
    for i, ax in enumerate(rows):
        if ref is not None and i < ref.shape[1]:
            ax.plot(r.t, ref[:, i], gid="reference", label="reference", **PATH_STYLE)
        ax.plot(r.t, r.x[:, i], gid="state", label=label, **style)
        ax.set_ylabel(r.state_names[i])
    rows[0].legend(loc="best", fontsize="small")
    rows[-1].set_xlabel("t [s]")


# -- argument checks ------------------------------------------------------------------------
def _output_view(result: SimulationResult, output: Any, names: Sequence[str] | None) -> SimulationResult:
    """``result`` with its states replaced by the outputs h(x_k) (for output-space paths)."""
    if output is None:
        if names is not None:
            raise ConfigurationError("output_names: given without output")
        return result
    nx = result.x.shape[1]
    if not isinstance(output, ca.Function) or output.n_in() != 1 or output.size_in(0) != (nx, 1):
        raise ConfigurationError(
            f"output: expected the model's output function h (a casadi.Function of one {nx}-vector), got {output!r}"
        )
    ny = int(output.size1_out(0))
    labels = _output_names(output, result.state_names) if names is None else tuple(names)
    if len(labels) != ny or not all(isinstance(n, str) for n in labels):
        raise ConfigurationError(f"output_names: expected {ny} names, got {names!r}")
    X = np.vstack([result.x, result.x_final[None, :]])
    Y = np.asarray(output.map(X.shape[0])(X.T)).T
    inf = np.full(ny, np.inf)
    return dataclasses.replace(result, x=Y[:-1], x_final=Y[-1], state_names=labels, x_lb=-inf, x_ub=inf)


def _check_result(name: str, result: Any) -> None:
    if not isinstance(result, SimulationResult):
        raise ConfigurationError(f"{name}: expected an mpfc.SimulationResult, got {type(result).__name__}")
    if result.steps == 0:
        raise ConfigurationError(f"{name}: expected a result with at least one step, got 0 steps")


def _check_path(path: Any) -> None:
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")


def _check_projection(indices: Any, path: Path, nx: int) -> tuple[int, int]:
    try:
        idx = tuple(indices)
    except TypeError:
        idx = ()
    limit = min(path.dim, nx)
    ok = (
        len(idx) == 2
        and all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in idx)
        and idx[0] != idx[1]
        and all(0 <= i < limit for i in idx)
    )
    if not ok:
        raise ConfigurationError(
            f"projection_indices: expected two distinct components in 0..{limit - 1} "
            f"(path dimension {path.dim}, {nx} states), got {indices!r}"
        )
    return int(idx[0]), int(idx[1])


def _check_heading(index: Any, nx: int) -> int | None:
    if index is None:
        return None
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < nx:
        raise ConfigurationError(f"heading_index: expected a state index in 0..{nx - 1} or None, got {index!r}")
    return int(index)


def _check_v_bounds(bounds: Any) -> tuple[float, float] | None:
    if bounds is None:
        return None
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"v_bounds: expected (v_min, v_max) or None, got {bounds!r}") from exc
    if np.isnan(lo) or np.isnan(hi) or lo > hi:
        raise ConfigurationError(f"v_bounds: expected v_min <= v_max, got {bounds!r}")
    return lo, hi
