""":func:`value_certificate`: the decrease V_{k+1} - V_k <= -l_k checked on a closed loop."""

from __future__ import annotations

from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError

__all__ = ["value_certificate"]


def value_certificate(
    cost: np.ndarray,
    stage_cost: np.ndarray,
    *,
    t: np.ndarray | None = None,
    terminal_active: np.ndarray | None = None,
    rtol: float = 1e-3,
    atol: float = 1e-6,
) -> dict[str, Any]:
    """Check V_{k+1} - V_k <= -l_k on a closed loop (l_k: the stage cost over the applied interval).

    Step k satisfies it when ``V_{k+1} - V_k + l_k <= rtol * V_k + atol``. The paper's theorem is
    for exact continuous-time predictions; on a sampled closed loop the RK4 prediction vs the
    plant, the solver's tolerance and the re-projection of theta (8a) cause small violations,
    which the tolerance absorbs. Steps with a failed solve (V NaN) are not counted.

    Returns
    -------
    dict
        ``steps_checked``, ``satisfied``, ``fraction``, ``worst_violation`` (largest
        V_{k+1} - V_k + l_k), ``worst_relative`` (divided by V_k), ``worst_step``,
        ``worst_time``, ``rtol``, ``atol``, ``terminal_active_steps`` (steps whose
        prediction ends on the terminal constraint's boundary, or ``None``).
    """
    V = np.asarray(cost, dtype=float).ravel()
    ell = np.asarray(stage_cost, dtype=float).ravel()
    rtol = val.scalar("rtol", rtol, nonnegative=True)
    atol = val.scalar("atol", atol, nonnegative=True)
    out: dict[str, Any] = {"rtol": rtol, "atol": atol}
    if V.size != ell.size:
        raise ConfigurationError(f"stage_cost: expected {V.size} entries (one per step), got {ell.size}")
    if V.size >= 2:
        viol = V[1:] - V[:-1] + ell[:-1]
        ok = np.isfinite(viol)
        thr = rtol * np.abs(V[:-1]) + atol
        sat = ok & (viol <= thr)
        n = int(ok.sum())
        out["steps_checked"] = n
        out["satisfied"] = int(sat.sum())
        out["fraction"] = float(sat.sum() / n) if n else None
        if n:
            vv = np.where(ok, viol, -np.inf)
            k = int(np.argmax(vv))
            out["worst_violation"] = float(vv[k])
            out["worst_relative"] = float(vv[k] / max(abs(V[k]), 1e-300))
            out["worst_step"] = k
            out["worst_time"] = float(t[k]) if t is not None and len(t) > k else None
        else:
            out.update(worst_violation=None, worst_relative=None, worst_step=None, worst_time=None)
    else:
        out.update(steps_checked=0, satisfied=0, fraction=None, worst_violation=None, worst_relative=None,
                   worst_step=None, worst_time=None)
    if terminal_active is None or np.asarray(terminal_active).size == 0:
        out["terminal_active_steps"] = None
    else:
        out["terminal_active_steps"] = int(np.asarray(terminal_active, dtype=bool).sum())
    return out
