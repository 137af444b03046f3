"""A study's report: the summary of its rows (success rate, quantiles, worst cases), its throughput, and their text."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mpfc.studies.store import RUN_STATUSES

if TYPE_CHECKING:
    from mpfc.studies.run import Runs

__all__ = ["summarize", "summary_text", "timing"]


def summarize(rows: Sequence[Mapping[str, Any]], *, worst: int = 5) -> dict[str, Any]:
    """The summary of a study's rows.

    Returns a dict: ``runs``, ``by_status`` (counts per run status), ``success_rate`` (runs
    that ran and whose every solve converged, without fallback), ``reached_end_rate``,
    quantiles (``p05``, ``p50``, ``p95``, ``max``) of ``path_error_max`` and ``time_to_end``
    over the runs that ran, ``worst`` (ids and path errors of the largest path errors) and
    ``not_ok`` (ids of runs whose status is not ``ok``, at most 50).
    """
    n = len(rows)
    ran = [r for r in rows if r["status"] in ("ok", "solver error")]
    by_status = {s: sum(r["status"] == s for r in rows) for s in RUN_STATUSES}

    def quant(key: str) -> dict[str, float | None]:
        v = np.asarray([r[key] for r in ran], dtype=float)
        v = v[np.isfinite(v)]
        if not v.size:
            return {"p05": None, "p50": None, "p95": None, "max": None, "n": 0}
        q = np.quantile(v, [0.05, 0.5, 0.95])
        return {"p05": float(q[0]), "p50": float(q[1]), "p95": float(q[2]), "max": float(v.max()), "n": int(v.size)}

    err = sorted(((float(r["path_error_max"]), int(r["id"])) for r in ran if np.isfinite(r["path_error_max"])),
                 reverse=True)
    return {
        "runs": n,
        "by_status": by_status,
        "success_rate": (sum(r["status"] == "ok" and bool(r["success"]) for r in rows) / n) if n else None,
        "reached_end_rate": (sum(np.isfinite(r["time_to_end"]) for r in ran) / n) if n else None,
        "path_error_max": quant("path_error_max"),
        "time_to_end": quant("time_to_end"),
        "worst": [{"id": i, "path_error_max": e} for e, i in err[:worst]],
        "not_ok": [int(r["id"]) for r in rows if r["status"] != "ok"][:50],
    }


def timing(runs: Runs) -> dict[str, Any]:
    """Throughput and the per-run overhead apart from the closed loop itself, over the runs just made."""
    rows = [r for r in runs.rows if r["status"] in ("ok", "solver error")]

    def med(key: str) -> float | None:
        v = np.asarray([r[key] for r in rows], dtype=float)
        v = v[np.isfinite(v)]
        return float(np.median(v)) if v.size else None

    wall = runs.meta.get("wall_s", float("nan"))
    made = int(runs.meta.get("finished", len(runs.rows)))  # a resumed study's earlier rows took no time now
    builds = [r["build_s"] for r in rows if np.isfinite(r["build_s"])]
    return {
        "executor": runs.meta.get("executor"), "workers": runs.meta.get("workers"), "runs": made,
        "wall_s": wall, "runs_per_min": 60 * made / wall if wall and made else None,
        "loop_s_median": med("loop_s"),
        "run_s_median": med("run_s"),
        "build_s_median": med("build_s"),
        "build_s_max": max(builds) if builds else None,
        "transfer_s_median": (med("wall_s") or 0.0) - (med("run_s") or 0.0) if rows else None,
        "startup_s": runs.meta.get("startup_s", []),
        "start_s": runs.meta.get("start_s"), "stop_s": runs.meta.get("stop_s"),
    }


def summary_text(runs: Runs) -> str:
    """The summary of ``runs`` as a few lines of text (what ``mpfc sweep`` prints)."""
    s = runs.summary()

    def q(d: Mapping[str, Any]) -> str:
        if not d["n"]:
            return "none"
        return "  ".join(f"{k} {d[k]:.4g}" for k in ("p05", "p50", "p95", "max"))

    lines = [f"runs              {s['runs']}  ({', '.join(f'{k}: {v}' for k, v in s['by_status'].items() if v)})",
             f"success rate      {s['success_rate']:.3f}   (every solve converged, no fallback)" if s["runs"] else
             "success rate      -",
             f"reached the end   {s['reached_end_rate']:.3f}" if s["runs"] else "reached the end   -",
             f"path error max    {q(s['path_error_max'])}",
             f"time to end (s)   {q(s['time_to_end'])}",
             "worst cases       " + ", ".join(f"#{w['id']} ({w['path_error_max']:.3g})" for w in s["worst"])]
    if s["not_ok"]:
        lines.append("not ok            " + ", ".join(f"#{i}" for i in s["not_ok"]))
    t = timing(runs)
    if t["runs_per_min"]:
        lines.append(f"throughput        {t['runs_per_min']:.1f} runs/min on {t['executor']} x {t['workers']} "
                     f"(closed loop {t['loop_s_median'] or float('nan'):.3g} s, run {t['run_s_median'] or float('nan'):.3g} s "
                     "median)")
    return "\n".join(lines)
