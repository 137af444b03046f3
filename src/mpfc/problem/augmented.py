"""The OCP both problem kinds reduce to, on z = (x, theta) and w, and the builders they share.

:class:`OCP` is the continuous-time problem that :mod:`mpfc.ocp.transcription` discretizes:
dynamics, costs (with their least-squares residuals where they are sums of squares),
bounds, path and terminal constraints and soft groups, every function taking the design
parameters d last. The helpers turn a problem's weights, bounds and model constants into
the values and symbols of d (:mod:`mpfc.problem.parameters`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path
from mpfc.problem.model import Model
from mpfc.problem.parameters import ParameterLayout
from mpfc.problem.soft import SoftConstraints, SoftGroup

__all__ = ["OCP"]


@dataclass(frozen=True, eq=False)
class OCP:
    """The continuous-time OCP both problem kinds reduce to (internal, but documented).

    ``z' = fz(z, w, q)`` with stage cost ``L(z, w, q)`` and terminal cost ``E(z)``;
    ``q`` is a per-interval parameter (empty for path following); a parametric OCP's
    functions also take the design parameters ``d`` as their last input (see
    :mod:`mpfc.problem.parameters`; :meth:`bound` substitutes their values). Path constraints
    ``lbc <= c(z, w) <= ubc`` hold at every stage, ``ce_lb <= ce(z) <= 0`` at the end
    (``ce_lb`` None: all rows one-sided, ``-inf``; rows with ``ce_lb = 0`` are equalities).
    """

    nz: int
    nw: int
    nq: int
    fz: ca.Function
    L: ca.Function
    E: ca.Function
    z_lb: np.ndarray
    z_ub: np.ndarray
    w_lb: np.ndarray
    w_ub: np.ndarray
    c: ca.Function | None
    c_ub: np.ndarray
    ce: ca.Function | None
    # least-squares structure: L = |Ls (z, w, q)|^2, E = |Es(z)|^2 (None if not least squares)
    Ls: ca.Function | None
    Es: ca.Function | None
    # lower bounds of the terminal rows ce(zN) (None: -inf for every row)
    ce_lb: np.ndarray | None = None
    # soft rows with an L1 penalty on their slacks (see mpfc.problem.soft)
    soft: tuple[SoftGroup, ...] = ()
    # why the cost is not least squares (Ls or Es None), naming the problem's keys, for the
    # Gauss-Newton back-ends' refusal ("" when it is, or not known)
    not_least_squares: str = ""
    # L = |Ls|^2 + terms whose outer function is linear (the progress reward -rho theta' |r'|):
    # a Gauss-Newton back-end takes their gradient exactly and their curvature as zero, the
    # generalized Gauss-Newton Hessian of a linear outer function, so that its QP stays convex
    # and its fixed points are the NLP's KKT points (False: L = |Ls|^2 exactly when Ls is set)
    linear_terms: bool = False
    # the design parameters d: every function above (and every soft group's) takes d as its
    # last input when ``params`` is set (a parametric OCP); None for a bound OCP (values substituted)
    params: ParameterLayout | None = None
    d0: np.ndarray | None = None

    @property
    def nd(self) -> int:
        """Number of design parameters (0 for a bound OCP)."""
        return 0 if self.params is None else self.params.size

    def bound(self, d: np.ndarray | None = None) -> OCP:
        """The OCP with the design parameters replaced by the values ``d`` (default ``d0``)."""
        if self.params is None:
            return self
        dv = ca.DM(np.asarray(self.d0 if d is None else d, dtype=float))
        values = self.params.unpack(np.asarray(dv).ravel())

        def bind(f: ca.Function) -> ca.Function:
            ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
            return ca.Function(f.name(), ins, f.call([*ins, dv]), f.name_in()[:-1], f.name_out())

        def opt(f: ca.Function | None) -> ca.Function | None:
            return None if f is None else bind(f)

        soft = tuple(
            SoftGroup(g.name, bind(g.fn), float(values[f"soft.{g.name}"][0]) if f"soft.{g.name}" in values else g.weight,
                      g.state_only)
            for g in self.soft
        )
        return dataclasses.replace(
            self, fz=bind(self.fz), L=bind(self.L), E=bind(self.E), c=opt(self.c), ce=opt(self.ce),
            Ls=opt(self.Ls), Es=opt(self.Es), soft=soft, params=None, d0=None,
        )


def _soften(ocp_kwargs: dict[str, Any], soft: SoftConstraints | None, model: Model, z: ca.SX, w: ca.SX,
            d: ca.SX, sym: dict[str, ca.SX]) -> None:
    """Move the model's state bounds and/or c(x, u) from hard to soft groups (in place).

    The groups' functions take the design parameters ``d`` last: the state bounds in them are
    the slices ``z_lb``/``z_ub`` (which entries are finite is structure), the weights are the
    slices ``soft.NAME``.
    """
    if soft is None:
        return
    groups: list[SoftGroup] = []
    n = model.nx
    if soft.state_bounds is not None:
        lo, hi = ocp_kwargs["z_lb"].copy(), ocp_kwargs["z_ub"].copy()
        rows = [z[i] - sym["z_ub"][i] for i in range(n) if np.isfinite(hi[i])]
        rows += [sym["z_lb"][i] - z[i] for i in range(n) if np.isfinite(lo[i])]
        if rows:
            groups.append(SoftGroup("state_bounds", ca.Function("h_state_bounds", [z, d], [ca.vertcat(*rows)]),
                                    soft.state_bounds, state_only=True, parametric=True))
            lo[:n], hi[:n] = -np.inf, np.inf  # theta's bounds stay hard
            ocp_kwargs["z_lb"], ocp_kwargs["z_ub"] = lo, hi
    if soft.constraints is not None and ocp_kwargs["c"] is not None:
        c = ocp_kwargs["c"]
        groups.append(SoftGroup("constraints", ca.Function("h_constraints", [z, w, d], [c(z, w, d)]),
                                soft.constraints, state_only=False, parametric=True))
        ocp_kwargs["c"], ocp_kwargs["c_ub"] = None, np.zeros(0)
    ocp_kwargs["soft"] = tuple(groups)


def _soft_values(soft: SoftConstraints | None) -> dict[str, np.ndarray]:
    """The soft groups' L1 weights as design parameters (``soft.NAME``)."""
    if soft is None:
        return {}
    return {f"soft.{k}": np.array([w]) for k in ("state_bounds", "constraints") if (w := getattr(soft, k)) is not None}


def _check_soft(soft: Any) -> None:
    if soft is not None and not isinstance(soft, SoftConstraints):
        raise ConfigurationError(f"soft: expected None or an mpfc.SoftConstraints, got {type(soft).__name__}")


def _common_checks(
    model: Model, path: Path, indices: Sequence[int] | None, *, assumptions: bool = True
) -> tuple[int, ...]:
    if not isinstance(model, Model):
        raise ConfigurationError(f"model: expected an mpfc.Model, got {type(model).__name__}")
    if not isinstance(path, Path):
        raise ConfigurationError(f"path: expected an mpfc.Path, got {type(path).__name__}")
    if path.dim != model.ny:
        what = "states" if model.output is None else "outputs h(x)"
        raise ConfigurationError(
            f"path: expected a path of dimension {model.ny} (the model's {what} it is compared "
            f"with), got dimension {path.dim}"
        )
    if assumptions:  # A6: regular path inside the state bounds
        path.check_regular()
        if model.output is None:
            path.check_inside(model.x_lb, model.x_ub, names=model.state_names)
    if indices is None:
        return tuple(range(path.dim))
    idx = tuple(int(i) for i in indices)
    if not idx or any(i < 0 or i >= path.dim for i in idx) or len(set(idx)) != len(idx):
        raise ConfigurationError(
            f"projection_indices: expected distinct path components in 0..{path.dim - 1}, got {list(indices)}"
        )
    return idx




class _OnPath:
    """The path parameter interval of a problem with a ``path`` field."""

    path: Path

    @property
    def theta_start(self) -> float:
        """Start of the path parameter interval."""
        return self.path.theta_start

    @property
    def theta_end(self) -> float:
        """End of the path parameter interval."""
        return self.path.theta_end


_FAST_FIELDS = frozenset({"Q", "R", "terminal_weight", "u_ref", "v_ref", "terminal_level", "constraint_limits"})


def _replace(problem: Any, changes: dict[str, Any], fast: frozenset[str]) -> Any:
    names = [f.name for f in dataclasses.fields(problem) if f.init]
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise ConfigurationError(f"{unknown[0]}: not a field of {type(problem).__name__} (fields: {', '.join(names)})")
    if not set(changes) <= fast:
        return dataclasses.replace(problem, **changes)
    new = copy.copy(problem)
    for k, v in changes.items():
        object.__setattr__(new, k, v)
    new._derive_values()
    return new


def _weight_values(name: str, M: np.ndarray, least_squares: bool) -> dict[str, np.ndarray]:
    """``NAME_sqrt`` (the diagonal's square roots, or F with F'F = M) or ``NAME`` (M itself)."""
    if not least_squares:
        return {name: M}
    if np.count_nonzero(M - np.diag(np.diag(M))) == 0:
        return {f"{name}_sqrt": np.sqrt(np.maximum(np.diag(M), 0.0))}
    lam, V = np.linalg.eigh((M + M.T) / 2)
    return {f"{name}_sqrt": np.sqrt(np.maximum(lam, 0.0))[:, None] * V.T}


def _weighted(name: str, y: ca.SX, sym: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX | None]:
    """(y' M y, the residual F y with |F y|^2 = y' M y, or None) from the slice of the weight."""
    n = y.numel()
    if f"{name}_sqrt" in sym:
        s = sym[f"{name}_sqrt"]
        r = s * y if s.numel() == n else ca.mtimes(ca.reshape(s, n, n), y)
        return ca.sumsqr(r), r
    return ca.bilin(ca.reshape(sym[name], n, n), y, y), None


def _bound_values(z_lb: np.ndarray, z_ub: np.ndarray, w_lb: np.ndarray, w_ub: np.ndarray) -> dict[str, np.ndarray]:
    """The bounds with their infinite entries stored as 0 (which are finite is structure)."""
    return {k: np.where(np.isfinite(b), b, 0.0) for k, b in (("z_lb", z_lb), ("z_ub", z_ub), ("w_lb", w_lb), ("w_ub", w_ub))}


def _model_values(m: Model) -> dict[str, np.ndarray]:
    return {f"model.{k}": np.array([v]) for k, v in zip(m.parameter_names, m.parameter_values, strict=True)}


def _path_values(path: Path) -> dict[str, np.ndarray]:
    return {} if path.data is None else {f"path.{k}": np.asarray(v, dtype=float) for k, v in path.data.values.items()}


def _path_symbols(path: Path, sym: dict[str, ca.SX]) -> dict[str, ca.SX] | None:
    return None if path.data is None else {k: sym[f"path.{k}"] for k in path.data.values}


def _model_symbols(m: Model, sym: dict[str, ca.SX]) -> ca.SX:
    return ca.vertcat(*[sym[f"model.{k}"] for k in m.parameter_names]) if m.parameter_names else ca.SX(0, 1)
