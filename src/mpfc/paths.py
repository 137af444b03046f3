"""Geometric paths r(theta) on an increasing interval [theta_start, theta_end] (paper eq. 3)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from . import _validate as val
from .errors import ConfigurationError, PathError

__all__ = ["Path"]


@dataclass(frozen=True, eq=False)
class Path:
    """A regular curve r(theta) in the space of the model's output.

    Parameters
    ----------
    function
        ``r(theta)``: a Python function that works on a CasADi scalar symbol and returns a
        vector (list, tuple or CasADi column), or a ``casadi.Function`` of one scalar input.
    theta_start, theta_end
        The parameter interval; must be increasing (``theta_start < theta_end``). The
        paper's negatively parametrized path is the case ``[theta_hat, 0]``.
    name
        A short label.

    Derivatives are taken by CasADi's algorithmic differentiation.
    """

    function: Callable[[Any], Any] | ca.Function
    theta_start: float
    theta_end: float
    name: str = "path"
    r: ca.Function = field(init=False, repr=False)
    dr: ca.Function = field(init=False, repr=False)
    ddr: ca.Function = field(init=False, repr=False)

    def __post_init__(self) -> None:
        a = val.scalar("theta_start", self.theta_start)
        b = val.scalar("theta_end", self.theta_end)
        if not a < b:
            raise ConfigurationError(
                f"theta_start, theta_end: expected an increasing, non-empty interval "
                f"theta_start < theta_end, got [{a}, {b}]"
            )
        object.__setattr__(self, "theta_start", a)
        object.__setattr__(self, "theta_end", b)
        th = ca.SX.sym("theta")
        try:
            if isinstance(self.function, ca.Function):
                expr = self.function(th)
            elif callable(self.function):
                expr = self.function(th)
            else:
                raise ConfigurationError(
                    f"function: expected a callable r(theta) or casadi.Function, got {self.function!r}"
                )
            if isinstance(expr, (list, tuple)):
                expr = ca.vertcat(*expr)
            expr = ca.SX(expr)
        except ConfigurationError:
            raise
        except Exception as exc:
            raise ConfigurationError(
                f"function: calling r(theta) on a CasADi symbol failed "
                f"({type(exc).__name__}: {exc}); write it with casadi functions"
            ) from exc
        if expr.size2() != 1 or expr.numel() == 0:
            raise ConfigurationError(
                f"function: expected r(theta) to return a non-empty column vector, got shape {expr.shape}"
            )
        d1 = ca.jacobian(expr, th)
        d2 = ca.jacobian(d1, th)
        object.__setattr__(self, "r", ca.Function("r", [th], [expr], ["theta"], ["r"]))
        object.__setattr__(self, "dr", ca.Function("dr", [th], [d1], ["theta"], ["dr"]))
        object.__setattr__(self, "ddr", ca.Function("ddr", [th], [d2], ["theta"], ["ddr"]))

    @property
    def dim(self) -> int:
        """Dimension of the space the path lives in."""
        return int(self.r.size1_out(0))

    @property
    def length_parameter(self) -> float:
        """Length of the parameter interval, theta_end - theta_start."""
        return self.theta_end - self.theta_start

    def __call__(self, theta: Any) -> np.ndarray:
        """Path point(s): a ``(dim,)`` array for a scalar theta, ``(len, dim)`` for an array."""
        return self._eval(self.r, theta)

    def tangent(self, theta: Any) -> np.ndarray:
        """dr/dtheta at ``theta`` (same shapes as :meth:`__call__`)."""
        return self._eval(self.dr, theta)

    def _eval(self, fn: ca.Function, theta: Any) -> np.ndarray:
        th = np.asarray(theta, dtype=float)
        if not np.isfinite(th).all():
            raise ConfigurationError(f"theta: expected finite numbers, got {theta!r}")
        if th.ndim == 0:
            return np.asarray(fn(float(th))).ravel()
        return np.asarray(fn(th.reshape(1, -1))).T.reshape(th.size, self.dim)

    def samples(self, count: int = 1001) -> np.ndarray:
        """``count`` equally spaced theta values on the interval."""
        count = val.integer("count", count, minimum=2)
        return np.linspace(self.theta_start, self.theta_end, count)

    def check_regular(self, *, samples: int = 2001, tol: float = 1e-9) -> float:
        """Raise :class:`PathError` if |r'(theta)| <= ``tol`` anywhere on the sample grid.

        Returns the smallest tangent norm found.
        """
        th = self.samples(samples)
        norms = np.linalg.norm(self.tangent(th), axis=1)
        if not np.isfinite(norms).all():
            i = int(np.argmax(~np.isfinite(norms)))
            raise PathError(f"path {self.name!r}: r'(theta) is not finite at theta = {th[i]:.6g}")
        i = int(np.argmin(norms))
        if norms[i] <= tol:
            raise PathError(
                f"path {self.name!r} is not regular: |r'(theta)| = {norms[i]:.3g} <= {tol:g} "
                f"at theta = {th[i]:.6g}"
            )
        return float(norms[i])

    def check_inside(
        self,
        lower: Sequence[float] | np.ndarray,
        upper: Sequence[float] | np.ndarray,
        *,
        samples: int = 2001,
        names: Sequence[str] | None = None,
    ) -> None:
        """Raise :class:`PathError` if r(theta) leaves the box [lower, upper] on the grid."""
        lo = val.vector("lower", lower, self.dim, allow_inf=True)
        hi = val.vector("upper", upper, self.dim, allow_inf=True)
        th = self.samples(samples)
        pts = self(th)
        if not np.isfinite(pts).all():
            k = int(np.argmax(~np.isfinite(pts).all(axis=1)))
            raise PathError(
                f"path {self.name!r}: r(theta) is not finite at theta = {th[k]:.6g} "
                "(math.* functions on CasADi symbols give NaN: use casadi.sin, casadi.cos, ...)"
            )
        viol = np.maximum(lo - pts, pts - hi)
        k, j = np.unravel_index(int(np.argmax(viol)), viol.shape)
        if viol[k, j] > 0:
            label = names[j] if names is not None else f"component {j}"
            raise PathError(
                f"path {self.name!r} leaves the state bounds: {label} = {pts[k, j]:.6g} "
                f"outside [{lo[j]:g}, {hi[j]:g}] at theta = {th[k]:.6g}"
            )
