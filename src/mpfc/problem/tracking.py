"""Trajectory tracking, the paper's baseline: theta follows a fixed schedule instead of being chosen by the controller."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths.path import Path
from mpfc.problem.augmented import (
    _FAST_FIELDS,
    OCP,
    _bound_values,
    _check_soft,
    _common_checks,
    _model_symbols,
    _model_values,
    _OnPath,
    _path_symbols,
    _path_values,
    _replace,
    _soft_values,
    _soften,
    _weight_values,
    _weighted,
)
from mpfc.problem.model import Model
from mpfc.problem.parameters import ParameterLayout
from mpfc.problem.soft import SoftConstraints

__all__ = ["TrackingProblem", "LinearSchedule"]


@dataclass(frozen=True, eq=False)
class LinearSchedule:
    """theta_ref(t) = min(theta_start + speed * (t - t0), theta_end): a reference timing.

    Parameters
    ----------
    speed
        Path-parameter speed (1/s), positive.
    t0
        Start time (s).
    """

    speed: float
    t0: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", val.scalar("speed", self.speed, positive=True))
        object.__setattr__(self, "t0", val.scalar("t0", self.t0))

    def __call__(self, t: np.ndarray | float, theta_start: float, theta_end: float) -> np.ndarray:
        """theta_ref at time(s) ``t``."""
        tt = np.asarray(t, dtype=float)
        return np.clip(theta_start + self.speed * (tt - self.t0), theta_start, theta_end)


@dataclass(frozen=True, eq=False)
class TrackingProblem(_OnPath):
    """Trajectory-tracking NMPC of the time-parametrized reference r(theta_ref(t)).

    The baseline of the paper's comparison: same machinery, but theta follows a fixed
    schedule instead of being a virtual state chosen by the controller.

    Parameters
    ----------
    model, path
        As in :class:`PathFollowingProblem`.
    schedule
        theta_ref(t); a :class:`LinearSchedule`.
    Q
        Weight of h(x) - r(theta_ref(t)): ny-vector or matrix.
    R
        Weight of u - u_ref: nu-vector or matrix.
    horizon, dt, substeps, terminal_weight, u_ref, projection_indices, soft
        As in :class:`PathFollowingProblem` (terminal weight defaults to Q).
    """

    model: Model
    path: Path
    schedule: LinearSchedule
    Q: Any
    R: Any
    horizon: int
    dt: float
    substeps: int = 2
    terminal_weight: Any = None
    u_ref: Any = None
    projection_indices: Sequence[int] | None = None
    soft: SoftConstraints | None = None
    Qm: np.ndarray = field(init=False, repr=False)
    Rm: np.ndarray = field(init=False, repr=False)
    Pm: np.ndarray = field(init=False, repr=False)
    u_refv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        _check_soft(self.soft)
        idx = _common_checks(self.model, self.path, self.projection_indices)
        set_(self, "projection_indices", idx)
        if not isinstance(self.schedule, LinearSchedule):
            raise ConfigurationError(
                f"schedule: expected an mpfc.LinearSchedule, got {type(self.schedule).__name__}"
            )
        set_(self, "horizon", val.integer("horizon", self.horizon))
        set_(self, "dt", val.scalar("dt", self.dt, positive=True))
        set_(self, "substeps", val.integer("substeps", self.substeps))
        self._derive_values()

    def _derive_values(self) -> None:
        set_ = object.__setattr__
        ny, nu = self.model.ny, self.model.nu
        set_(self, "Qm", val.matrix("Q", self.Q, ny))
        set_(self, "Rm", val.matrix("R", self.R, nu))
        P = self.Qm if self.terminal_weight is None else val.matrix("terminal_weight", self.terminal_weight, ny)
        set_(self, "Pm", P)
        set_(self, "u_refv", np.zeros(nu) if self.u_ref is None else val.vector("u_ref", self.u_ref, nu))

    def replace(self, **changes: Any) -> TrackingProblem:
        """A copy with the given fields changed (see :meth:`PathFollowingProblem.replace`)."""
        return _replace(self, changes, _FAST_FIELDS)

    def theta_ref(self, t: np.ndarray | float) -> np.ndarray:
        """The reference parameter theta_ref(t)."""
        return self.schedule(t, self.theta_start, self.theta_end)

    def design_values(self) -> dict[str, np.ndarray]:
        """The values of the design parameters d by slice name (see :mod:`mpfc.problem.parameters`)."""
        m = self.model
        vals = {**_weight_values("Q", self.Qm, True), **_weight_values("R", self.Rm, True), "u_ref": self.u_refv,
                **_weight_values("P", self.Pm, True)}
        vals.update(_bound_values(np.r_[m.x_lb, -np.inf], np.r_[m.x_ub, np.inf], m.u_lb, m.u_ub))
        if m.c is not None:
            vals["c_ub"] = np.zeros(int(m.c.size1_out(0)))
        vals.update(_model_values(m))
        vals.update(_soft_values(self.soft))
        vals.update(_path_values(self.path))
        return vals

    def ocp(self, *, parametric: bool = False) -> OCP:
        """The OCP on z = (x, theta_ref), w = u; q = the reference speed on each interval.

        ``parametric``: as in :meth:`PathFollowingProblem.ocp`.
        """
        m = self.model
        n, nu = m.nx, m.nu
        values = self.design_values()
        layout = ParameterLayout.of(values)
        d = ca.SX.sym("d", layout.size)
        sym = layout.symbols(d)
        x = ca.SX.sym("x", n)
        th = ca.SX.sym("theta")
        u = ca.SX.sym("u", nu)
        q = ca.SX.sym("q", 1)
        z = ca.vertcat(x, th)
        mp = _model_symbols(m, sym)
        e = m.h(x) - self.path.expression(th, _path_symbols(self.path, sym))
        ur = u - sym["u_ref"]
        Lq, rq = _weighted("Q", e, sym)
        Lr, rr = _weighted("R", ur, sym)
        E, rp = _weighted("P", e, sym)
        Ls = Es = None
        if rq is not None and rr is not None:
            Ls = ca.Function("Ls", [z, u, q, d], [ca.vertcat(rq, rr)])
        if rp is not None:
            Es = ca.Function("Es", [z, d], [rp])
        c = None
        c_ub = np.zeros(0)
        if m.cp is not None:
            c = ca.Function("c", [z, u, d], [m.cp(x, u, mp) - sym["c_ub"]])
            c_ub = np.zeros(m.cp.size1_out(0))
        kw: dict[str, Any] = {"z_lb": np.r_[m.x_lb, -np.inf], "z_ub": np.r_[m.x_ub, np.inf], "c": c, "c_ub": c_ub}
        _soften(kw, self.soft, m, z, u, d, sym)
        o = OCP(
            nz=n + 1,
            nw=nu,
            nq=1,
            fz=ca.Function("fz", [z, u, q, d], [ca.vertcat(m.fp(x, u, mp), q)]),
            L=ca.Function("L", [z, u, q, d], [Lq + Lr]),
            E=ca.Function("E", [z, d], [E]),
            w_lb=m.u_lb.copy(),
            w_ub=m.u_ub.copy(),
            ce=None,
            Ls=Ls,
            Es=Es,
            params=layout,
            d0=layout.pack(values),
            **kw,
        )
        return o if parametric else o.bound()
