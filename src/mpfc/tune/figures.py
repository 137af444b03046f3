"""Figures of a search: the best trial or the Pareto front with the start marked, and the parameters of the trials.

- :func:`plot_result`: with one objective, each trial's value in order (feasible, infeasible,
  pruned), the best so far as a line; with several, the first two objectives of every complete
  trial with the Pareto front joined; the problem's own values (the start trial) and the chosen
  trials marked either way;
- :func:`plot_params`: parallel coordinates, one axis per tuned value (log axes where the range
  is logarithmic, the index for choices) and one for the first objective, a line per complete
  trial coloured by it, the chosen trials drawn over them.

Both return a Matplotlib figure and show nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mpfc.files.tune_file import TuneSpec
from mpfc.tune.selection import is_feasible

__all__ = ["plot_result", "plot_params"]


def _complete(trials: Sequence[Any]) -> list[Any]:
    from optuna.trial import TrialState

    return [t for t in trials if t.state == TrialState.COMPLETE and t.values is not None]


def _finite(v: Sequence[float]) -> bool:
    return bool(np.all(np.isfinite(np.asarray(v, dtype=float))))


def plot_result(spec: TuneSpec, trials: Sequence[Any], chosen: Sequence[Any], start: Any | None) -> Any:
    """The best trial's history (one objective) or the Pareto front (several), the start trial marked."""
    import matplotlib.pyplot as plt
    from optuna.trial import TrialState

    fig, ax = plt.subplots(figsize=(7.5, 5.0), layout="constrained")
    done = [t for t in _complete(trials) if _finite(t.values)]
    feas = [t for t in done if is_feasible(spec, t)]
    infeas = [t for t in done if not is_feasible(spec, t)]
    obj = spec.objectives
    if len(obj) == 1:
        for group, color, marker, label in ((feas, "tab:blue", "o", "feasible"),
                                            (infeas, "tab:red", "x", "infeasible or stopped")):
            if group:
                ax.scatter([t.number for t in group], [t.values[0] for t in group], s=18, c=color, marker=marker,
                           label=label)
        pruned = [t for t in trials if t.state == TrialState.PRUNED]
        if pruned:
            vals = [t.intermediate_values[max(t.intermediate_values)] if t.intermediate_values else np.nan for t in pruned]
            ax.scatter([t.number for t in pruned], vals, s=14, c="0.6", marker=".", label="pruned (value so far)")
        if feas:
            xs = sorted(feas, key=lambda t: t.number)
            best = np.minimum.accumulate if obj[0].direction == "minimize" else np.maximum.accumulate
            ax.step([t.number for t in xs], best(np.array([t.values[0] for t in xs])), where="post", c="tab:blue",
                    lw=1, label="best so far")
        ax.set_xlabel("trial")
        ax.set_ylabel(obj[0].name)
    else:
        for group, color, marker, label in ((feas, "tab:blue", "o", "feasible"),
                                            (infeas, "tab:red", "x", "infeasible or stopped")):
            if group:
                ax.scatter([t.values[0] for t in group], [t.values[1] for t in group], s=16, alpha=0.6, c=color,
                           marker=marker, label=label)
        front = sorted(chosen, key=lambda t: t.values[0])
        if front:
            ax.plot([t.values[0] for t in front], [t.values[1] for t in front], "-o", c="tab:green", ms=6,
                    label=f"Pareto front ({len(front)})")
        ax.set_xlabel(obj[0].name)
        ax.set_ylabel(obj[1].name)
    _mark(ax, spec, start, chosen)
    if any(o.metric.startswith("path_error") for o in obj[:2]):
        if len(obj) == 1:
            ax.set_yscale("log")
        elif obj[0].metric.startswith("path_error"):
            ax.set_xscale("log")
    ax.set_title(f"tune {spec.name}: {len(done)} complete of {len(trials)} trials, {len(spec.cases)} scenarios each")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return fig


def _mark(ax: Any, spec: TuneSpec, start: Any | None, chosen: Sequence[Any]) -> None:
    """The start trial (the problem's own values) and the chosen trial(s)."""
    single = len(spec.objectives) == 1
    if start is not None and start.values is not None and _finite(start.values):
        x, y = (start.number, start.values[0]) if single else (start.values[0], start.values[1])
        ax.scatter([x], [y], s=160, marker="*", c="tab:orange", edgecolors="k", zorder=5, label="start (the file's values)")
    if single and chosen:
        t = chosen[0]
        ax.scatter([t.number], [t.values[0]], s=120, marker="D", facecolors="none", edgecolors="tab:green", lw=2,
                   zorder=5, label=f"best (trial {t.number})")


def _axis_values(spec: TuneSpec, key: str, trials: Sequence[Any]) -> tuple[np.ndarray, list[str]]:
    """A parameter's values of ``trials`` scaled to [0, 1] (log where the range is) and the axis' end labels."""
    p = spec.parameters[key]
    if p.kind == "choice":
        idx = np.array([p.choices.index(t.params[key]) if t.params.get(key) in p.choices else np.nan for t in trials], float)
        n = max(len(p.choices) - 1, 1)
        return idx / n, [str(p.choices[0]), str(p.choices[-1])]
    v = np.array([float(t.params.get(key, np.nan)) for t in trials])
    lo, hi = float(p.low), float(p.high)  # type: ignore[arg-type]
    if p.log:
        return (np.log(v) - np.log(lo)) / (np.log(hi) - np.log(lo)), [f"{lo:.3g}", f"{hi:.3g}"]
    return (v - lo) / (hi - lo), [f"{lo:.3g}", f"{hi:.3g}"]


def plot_params(spec: TuneSpec, trials: Sequence[Any], chosen: Sequence[Any]) -> Any:
    """Parallel coordinates of the complete trials: each tuned value and the first objective, coloured by it."""
    import matplotlib.pyplot as plt

    done = [t for t in _complete(trials) if _finite(t.values)]
    keys = list(spec.parameters)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * (len(keys) + 1)), 4.8), layout="constrained")
    obj = spec.objectives[0]
    if not done:
        ax.set_title(f"tune {spec.name}: no complete trial")
        return fig
    cols = [_axis_values(spec, k, done) for k in keys]
    y = np.array([t.values[0] for t in done], float)
    logy = obj.metric.startswith("path_error") and (y > 0).all()
    yy = np.log(y) if logy else y
    span = yy.max() - yy.min()
    yn = (yy - yy.min()) / span if span > 0 else np.full_like(yy, 0.5)
    data = np.column_stack([c[0] for c in cols] + [yn])
    cmap = plt.get_cmap("viridis_r" if obj.direction == "minimize" else "viridis")
    order = np.argsort(-yn if obj.direction == "minimize" else yn)  # the best drawn last
    xs = np.arange(data.shape[1])
    for i in order:
        ax.plot(xs, data[i], c=cmap(1.0 - yn[i] if obj.direction == "minimize" else yn[i]), lw=0.8, alpha=0.5)
    picked = {t.number for t in chosen}
    for i, t in enumerate(done):
        if t.number in picked:
            ax.plot(xs, data[i], c="tab:red", lw=2.0)
    labels = [k for k in keys] + [obj.name + (" (log)" if logy else "")]
    ax.set_xticks(xs, labels, rotation=20, ha="right", fontsize=8)
    for j, (_, ends) in enumerate(cols):
        ax.annotate(ends[0], (j, 0), xytext=(3, -10), textcoords="offset points", fontsize=7)
        ax.annotate(ends[1], (j, 1), xytext=(3, 4), textcoords="offset points", fontsize=7)
    ax.annotate(f"{y.min():.3g}", (len(keys), 0), xytext=(3, -10), textcoords="offset points", fontsize=7)
    ax.annotate(f"{y.max():.3g}", (len(keys), 1), xytext=(3, 4), textcoords="offset points", fontsize=7)
    for x in xs:
        ax.axvline(float(x), c="0.3", lw=0.6)
    ax.set_yticks([])
    ax.set_ylim(-0.08, 1.08)
    ax.set_title(f"tune {spec.name}: the complete trials' values (red: " +
                 ("the best" if len(spec.objectives) == 1 else "the Pareto front") + ")")
    return fig
