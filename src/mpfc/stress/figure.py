"""The figure of an ``mpfc stress`` report, ``reliability.png``: where the starts that failed lie,
how the perturbed plants' path errors spread, which faults were recovered from.

- **R2**, one panel per back-end (and approach mode): every start where it lies in the path's
  plane, coloured by its outcome (:data:`mpfc.stress.outcomes.OUTCOMES`: reached the end; missed
  and reported stalled or failed; missed and *not* reported, a large red cross; no admissible
  input keeps it inside the state bounds; outside the bounds and classified
  ``infeasible_initial_state`` at step 0, or solved at step 0; crashed), its marker the kind of
  start (near ``o``, far ``^``, outside ``s``), the path drawn over them.
- **R3**: the share of plants whose largest path error is below a value (an empirical CDF),
  per back-end, without (solid) and with (dashed) the one-step input delay.
- **R4**: the share of fault bursts recovered within 2 steps, per fault kind and back-end,
  against the 99 % target.

It is drawn from the report alone (``reliability.json``: the rows' ``starts``, ``path_errors``
and ``recovered_by_kind`` and the report's ``plane``), so a report can be drawn again later.
The figure is built directly (never through pyplot). Every axes carries a label
(``Axes.get_label()``): ``"R2:<back-end>"``, ``"R3"``, ``"R4"``; an R2 scatter's ``gid`` is its
outcome, an R4 bar container's label starts with the back-end.
"""

from __future__ import annotations

from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.stress.outcomes import OUTCOMES

__all__ = ["drawable", "plot_reliability"]

_COLORS = {"reached": "tab:green", "reported": "tab:orange", "silent": "tab:red", "nonviable": "tab:gray",
           "classified": "tab:blue", "solved": "tab:cyan", "unclassified": "tab:purple", "crash": "black"}
_LABELS = {"reached": "reached the end", "reported": "missed, reported", "silent": "missed, NOT reported",
           "nonviable": "cannot be kept in bounds", "classified": "outside: classified at step 0",
           "solved": "outside: solved at step 0", "unclassified": "outside: not classified", "crash": "crashed"}
_MARKERS = {"near": "o", "far": "^", "outside": "s"}
_SERIES = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _r2_panels(rows: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    return [(who, f) for who, f in rows.get("R2", {}).items() if f.get("starts")]


def _with(rows: dict[str, Any], row: str, key: str) -> list[tuple[str, dict[str, Any]]]:
    return [(who, f) for who, f in rows.get(row, {}).items() if isinstance(f, dict) and f.get(key)]


def _panels(rows: dict[str, Any]) -> tuple[list[tuple[str, dict[str, Any]]], list[str]]:
    """The R2 panels, and which of R3 and R4 have a panel: the rows with per-run data to draw."""
    return _r2_panels(rows), [row for row, key in (("R3", "path_errors"), ("R4", "recovered_by_kind"))
                              if _with(rows, row, key)]


def drawable(report: dict[str, Any]) -> bool:
    """Whether :func:`plot_reliability` has something to draw: an R2, R3 or R4 row with per-run
    data (a row whose loops all crashed has none)."""
    r2, others = _panels(report.get("rows", {}))
    return bool(r2 or others)


def plot_reliability(report: dict[str, Any]) -> Any:
    """The figure of a report of :func:`mpfc.stress.run_stress` (see the module's text).

    Returns a :class:`matplotlib.figure.Figure`; raises :class:`~mpfc.ConfigurationError` when the
    report has no row with per-run data to draw (R2, R3 or R4 of mpfc 0.x before this figure).
    """
    from matplotlib.figure import Figure

    rows = report.get("rows", {})
    r2, others = _panels(rows)
    if not r2 and not others:
        raise ConfigurationError(f"report: expected an R2, R3 or R4 row with per-run data (starts, path_errors, "
                                 f"recovered_by_kind), got rows {sorted(rows)}")
    ncols = max(len(r2), len(others))
    nrows = int(bool(r2)) + int(bool(others))
    fig = Figure(figsize=(max(4.6 * ncols, 6.4), 4.2 * nrows + 0.4), layout="constrained")
    grid = fig.add_gridspec(nrows, ncols)
    for k, (who, f) in enumerate(r2):
        _draw_r2(fig.add_subplot(grid[0, k], label=f"R2:{who}"), who, f, report.get("plane"))
    for k, row in enumerate(others):
        ax = fig.add_subplot(grid[nrows - 1, k], label=row)
        if row == "R3":
            _draw_r3(ax, _with(rows, "R3", "path_errors"))
        else:
            _draw_r4(ax, _with(rows, "R4", "recovered_by_kind"))
    name = FilePath(str(report.get("problem", ""))).stem or "problem"
    judged = report.get("verdicts", {}).get("verdict")
    fig.suptitle(f"mpfc stress: {name} ({report.get('tier', '?')} tier, {report.get('runs_per_backend', '?')} runs "
                 f"per back-end){': ' + judged if judged else ''}\n{report.get('machine', '')}", fontsize=10)
    return fig


def _draw_r2(ax: Any, who: str, f: dict[str, Any], plane: dict[str, Any] | None) -> None:
    from matplotlib.lines import Line2D

    starts = f["starts"]
    counts = {o: sum(1 for s in starts if s[1] == o) for o in OUTCOMES}
    for outcome in OUTCOMES:
        big = outcome in ("silent", "crash")
        for cat, marker in _MARKERS.items():
            pts = np.array([s[2:4] for s in starts if s[1] == outcome and s[0] == cat], dtype=float).reshape(-1, 2)
            if pts.size:
                ax.scatter(pts[:, 0], pts[:, 1], s=60 if big else 12, marker="X" if big else marker,
                           color=_COLORS[outcome], alpha=1.0 if big else 0.55, linewidths=0, gid=outcome,
                           zorder=4 if big else 2)
    if plane is not None and plane.get("path"):
        path = np.asarray(plane["path"], dtype=float)
        ax.plot(path[:, 0], path[:, 1], "k-", lw=1.4, gid="path", zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    idx = plane.get("indices", [0, 1]) if plane is not None else [0, 1]
    ax.set_xlabel(f"output {idx[0]}")
    ax.set_ylabel(f"output {idx[1]}")
    feasible = counts["reached"] + counts["reported"] + counts["silent"]
    within = f" in {f['duration_s']:.3g} s" if isinstance(f.get("duration_s"), (int, float)) else ""
    ax.set_title(f"R2 {who}: {counts['reached']}/{feasible} feasible starts reached the end{within}", fontsize=9)
    handles = [Line2D([], [], ls="", marker="X" if o in ("silent", "crash") else "o", color=_COLORS[o],
                      label=f"{_LABELS[o]} ({counts[o]})") for o in OUTCOMES if counts[o]]
    handles += [Line2D([], [], ls="", marker=m, color="0.4", mfc="none", label=c) for c, m in _MARKERS.items()
                if any(s[0] == c for s in starts)]
    ax.legend(handles=handles, fontsize=7, loc="best", framealpha=0.8)


def _draw_r3(ax: Any, items: list[tuple[str, dict[str, Any]]]) -> None:
    silent = 0
    for k, (who, f) in enumerate(items):
        pe = np.array([[d, np.nan if e is None else e] for d, e in f["path_errors"]], dtype=float).reshape(-1, 2)
        silent += int(f.get("silent_violations", 0))
        for delay, ls, text in ((0, "-", "no delay"), (1, "--", "one-step delay")):
            v = np.sort(pe[(pe[:, 0] == delay) & np.isfinite(pe[:, 1]), 1])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", ls=ls, color=_SERIES[k % len(_SERIES)],
                        label=f"{who}, {text} ({v.size})", gid=f"{who}:{delay}")
    if any(line.get_xdata().min() > 0 for line in ax.get_lines()):
        ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("largest path error of a plant")
    ax.set_ylabel("share of plants")
    ax.set_title(f"R3 perturbed plants: {silent} silent violations", fontsize=9)
    if ax.get_lines():  # none when every plant's path error is NaN
        ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)


def _draw_r4(ax: Any, items: list[tuple[str, dict[str, Any]]]) -> None:
    kinds = list(dict.fromkeys(k for _, f in items for k in f["recovered_by_kind"]))
    x = np.arange(len(kinds))
    width = 0.8 / len(items)
    totals = {"crashes": 0, "nonfinite_inputs_applied": 0, "poisoned": 0}
    for k, (who, f) in enumerate(items):
        pairs = [f["recovered_by_kind"].get(kind, [0, 0]) for kind in kinds]
        share = [a / b if b else np.nan for a, b in pairs]
        got, of = sum(a for a, _ in pairs), sum(b for _, b in pairs)
        ax.bar(x + (k - (len(items) - 1) / 2) * width, share, width, color=_SERIES[k % len(_SERIES)],
               label=f"{who}: {got}/{of}")
        for t in totals:
            totals[t] += int(f.get(t, 0))
    ax.axhline(0.99, color="k", ls=":", lw=1, label="target 99 %")
    ax.set_xticks(x, kinds, rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("bursts recovered within 2 steps")
    ax.set_title(f"R4 faults: {totals['crashes']} crashes, {totals['nonfinite_inputs_applied']} non-finite inputs, "
                 f"{totals['poisoned']} poisoned", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
