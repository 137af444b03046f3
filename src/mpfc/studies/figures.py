"""Figures of a study's rows: histograms, the envelope of all runs, parameters against metrics (internal)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpfc.studies.worker import ENVELOPE_BINS

__all__ = ['plot_summary', 'plot_parameters']


def _ran(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in rows if r["status"] in ("ok", "solver error")]


def _values(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    return np.asarray([r[key] for r in rows], dtype=float)


def plot_summary(rows: Sequence[Mapping[str, Any]], path: Any, projection_indices: Sequence[int] | None = None, *,
                 title: str = "study") -> Any:
    """Four panels: the envelope of all runs in the path's plane, the lateral envelope along theta,
    and histograms of the largest path error (log scale) and of the time to the path's end.

    Returns the matplotlib figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    ran = _ran(rows)
    idx = tuple(projection_indices) if projection_indices is not None else (0, 1)
    i, j = idx[0], idx[1]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), layout="constrained")
    lo = np.asarray([r["envelope_lo"] for r in ran], dtype=float).reshape(-1, ENVELOPE_BINS)
    hi = np.asarray([r["envelope_hi"] for r in ran], dtype=float).reshape(-1, ENVELOPE_BINS)
    edges = np.linspace(path.theta_start, path.theta_end, ENVELOPE_BINS + 1)
    mid = 0.5 * (edges[:-1] + edges[1:])
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # bins no run reached are NaN
            env_lo, env_hi = np.nanmin(lo, axis=0) if lo.size else mid * np.nan, np.nanmax(hi, axis=0) if hi.size else mid * np.nan
            q_lo = np.nanquantile(lo, 0.05, axis=0) if lo.size else mid * np.nan
            q_hi = np.nanquantile(hi, 0.95, axis=0) if hi.size else mid * np.nan
    th = path.samples(400)
    pts = np.asarray(path(th), dtype=float)
    a = ax[0, 0]
    a.plot(pts[:, i], pts[:, j], "k-", lw=1, label="path")
    r = np.asarray(path(mid), dtype=float)
    d = np.asarray(path.tangent(mid), dtype=float)
    nrm = np.c_[-d[:, j], d[:, i]]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    for band, color, label in (((env_lo, env_hi), "tab:orange", "all runs"), ((q_lo, q_hi), "tab:blue", "5-95 %")):
        ok = np.isfinite(band[0]) & np.isfinite(band[1])
        if ok.any():
            p_lo = r[ok][:, [i, j]] + band[0][ok, None] * nrm[ok]
            p_hi = r[ok][:, [i, j]] + band[1][ok, None] * nrm[ok]
            poly = np.vstack([p_lo, p_hi[::-1]])
            a.fill(poly[:, 0], poly[:, 1], color=color, alpha=0.35, lw=0, label=f"envelope, {label}")
    a.set_aspect("equal", adjustable="datalim")
    a.set_title(f"envelope of {len(ran)} runs in the path's plane")
    a.set_xlabel(f"y{i + 1}")
    a.set_ylabel(f"y{j + 1}")
    a.legend(loc="best", fontsize=8)
    b = ax[0, 1]
    b.fill_between(mid, env_lo, env_hi, color="tab:orange", alpha=0.35, step="mid", label="all runs")
    b.fill_between(mid, q_lo, q_hi, color="tab:blue", alpha=0.45, step="mid", label="5-95 %")
    b.axhline(0, color="k", lw=0.8)
    b.set_xlabel("theta")
    b.set_ylabel("signed lateral offset (left +)")
    b.set_title("lateral offset from the path along theta")
    b.legend(fontsize=8)
    err = _values(ran, "path_error_max")
    err = err[np.isfinite(err) & (err > 0)]
    c = ax[1, 0]
    if err.size:
        bins = np.logspace(np.log10(err.min()), np.log10(err.max()) + 1e-9, 30)
        c.hist(err, bins=bins, color="tab:blue")
        c.set_xscale("log")
        c.xaxis.set_minor_formatter(NullFormatter())  # a range under a decade labelled every minor tick, overlapping
    c.set_xlabel("largest path error after the settle time")
    c.set_ylabel("runs")
    c.set_title("path error (P1)")
    tte = _values(ran, "time_to_end")
    e = ax[1, 1]
    reached = tte[np.isfinite(tte)]
    if reached.size:
        e.hist(reached, bins=30, color="tab:green")
    e.set_xlabel("time to the path's end (s)")
    e.set_ylabel("runs")
    e.set_title(f"time to end ({reached.size} of {len(ran)} runs reached it)")
    fig.suptitle(f"{title}: {len(rows)} runs, {sum(r['status'] == 'ok' and bool(r['success']) for r in rows)} "
                 "without a failed solve")
    return fig


def plot_parameters(rows: Sequence[Mapping[str, Any]], keys: Sequence[str], *,
                    metrics: Sequence[str] = ("path_error_max", "time_to_end")) -> Any:
    """One scatter plot per scalar varied key and metric (rows: metrics, columns: keys).

    Returns the matplotlib figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    ran = _ran(rows)
    scalar = [k for k in keys if all(isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool) for r in ran)]
    cols = max(1, len(scalar))
    fig, ax = plt.subplots(len(metrics), cols, figsize=(3.6 * cols + 1, 3.2 * len(metrics)), squeeze=False,
                           layout="constrained")
    for m, metric in enumerate(metrics):
        y = _values(ran, metric)
        for n, key in enumerate(scalar):
            a = ax[m, n]
            x = _values(ran, key)
            ok = np.isfinite(y)
            a.scatter(x[ok], y[ok], s=8, alpha=0.6)
            if (~ok).any():
                a.scatter(x[~ok], np.full((~ok).sum(), np.nanmax(y) if ok.any() else 0), marker="x", color="tab:red",
                          s=14, label="not reached / failed")
                a.legend(fontsize=7)
            if metric == "path_error_max" and ok.any() and (y[ok] > 0).all():
                a.set_yscale("log")
                a.yaxis.set_minor_formatter(NullFormatter())
            a.set_xlabel(key)
            a.set_ylabel(metric)
        if not scalar:
            ax[m, 0].set_axis_off()
    return fig
