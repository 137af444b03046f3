"""Small helpers of the stability package (internal): number and point formatting, batch evaluation."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np


def _fmt_complex(s: complex) -> str:
    s = complex(s)
    if abs(s.imag) < 1e-12:
        return f"{s.real:.4g}"
    return f"{s.real:.4g}{s.imag:+.4g}j"


def _fmt_eigs(eigs: np.ndarray) -> str:
    return "[" + ", ".join(_fmt_complex(s) for s in eigs) + "]"


def _fmt_vec(a: np.ndarray) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in np.ravel(a)) + ")"


def _where(nx: tuple[str, ...], nu: tuple[str, ...], x: Any, theta: float, u: Any = None, v: float | None = None
           ) -> dict[str, float]:
    out = {n: float(a) for n, a in zip(nx, np.ravel(x), strict=True)}
    out["theta"] = float(theta)
    if u is not None:
        out.update({n: float(a) for n, a in zip(nu, np.ravel(u), strict=True)})
    if v is not None:
        out["v"] = float(v)
    return out


def _fmt_where(where: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in where.items())


def _cols(f: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    """Evaluate ``f`` on rows of the (N, k) arrays ``args``; outputs as (N, ...) arrays."""
    n = args[0].shape[0]
    if n == 0:
        return [np.zeros((0, f.size1_out(i))) for i in range(f.n_out())]
    out = f(*(np.ascontiguousarray(a.T) for a in args))
    if not isinstance(out, (list, tuple)):
        out = [out]
    return [np.asarray(o).T.reshape(n, -1) if np.asarray(o).size else np.zeros((n, 0)) for o in out]
