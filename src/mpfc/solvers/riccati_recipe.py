"""The cache key of the Riccati back-ends' generated functions, computed without building them.

:func:`mpfc.solvers.riccati_qp.build_sqp_iteration` expands the interior point to SX and
merges its subexpressions (1.2-1.9 s at N = 20); hashing the result for
the cache key costs another 0.3 s. A construction that finds the compiled library in the cache
needs neither: :func:`sqp_recipe` hashes what the functions are made from instead (see
:func:`mpfc.ocp.codegen.build_recipe`):

- the source of :mod:`mpfc.solvers.riccati_qp` (its code and constants) and whether the
  stages are inlined;
- the number of interior-point iterations;
- the transcription's stage function ``F``, its quadrature points and weights, and the OCP's
  constraint and terminal functions (serialized: every constant in them), the dimensions, the index maps, the layout of the
  design parameters;
- the bounds that are constants of the code: the values of the state and input bounds that
  are not design parameters, and the general rows' limits; of design-parameter bounds only
  which entries are finite (the values are parameters, the same code serves them all).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from mpfc.ocp.transcription import Transcription
from mpfc.solvers import riccati_qp

__all__ = ["sqp_recipe"]


def sqp_recipe(tr: Transcription, ipm_iterations: int, inline_max: int | None = None) -> bytes:
    """What :func:`~mpfc.solvers.riccati_qp.build_sqp_iteration` (``tr``, ``ipm_iterations``,
    ``inline_max=inline_max``) is made from, as bytes (equal bytes: equal functions)."""
    ocp = tr.ocp
    h = hashlib.sha256()

    def put(*items: object) -> None:
        for item in items:
            if isinstance(item, np.ndarray):
                a = np.ascontiguousarray(item)
                h.update(f"{a.dtype}{a.shape}".encode())
                h.update(a.tobytes())
            elif isinstance(item, bytes):
                h.update(len(item).to_bytes(8, "little"))
                h.update(item)
            else:
                put(repr(item).encode())

    put(Path(riccati_qp.__file__).read_bytes(), riccati_qp.inline_stages(tr.horizon, inline_max), int(ipm_iterations))
    for fn in (tr.F, ocp.c, ocp.ce, ocp.Es, ocp.Ls):
        put(b"-" if fn is None else fn.serialize().encode())
    quad = tr.quadrature
    put(b"-" if quad is None else quad.points.serialize().encode(), () if quad is None else quad.weights)
    put(tr.layout, tr.horizon, tr.n_variables, tr.n_constraints, tr.n_parameters, tr.d_start,
        ocp.nz, ocp.nw, ocp.nq, ocp.nd, tr.residual is None, tr.design)
    put(tr.z_index, tr.w_index, tr.g_dyn_index, *tr.stage_rows)
    for g in ocp.soft:  # the soft groups (their rows, weights and where their slacks and rows are)
        put(g.name, g.state_only, g.weight, g.fn.serialize().encode())
    for _, idx in (*tr.slack_index, *tr.soft_row_index):
        put(idx)
    for name in ("z_lb", "z_ub", "w_lb", "w_ub"):
        arr = np.asarray(getattr(ocp, name), dtype=float)
        put(name, np.isfinite(arr) if name in tr.design else arr)
    for name in ("c_ub", "ce_lb"):
        v = getattr(ocp, name, None)
        put(name, b"-" if v is None else np.asarray(v, dtype=float))
    return h.digest()
