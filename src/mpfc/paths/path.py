"""Geometric paths r(theta) on an increasing interval [theta_start, theta_end] (paper eq. 3)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError, PathError, PathWarning

__all__ = ["Path", "PathData"]


@dataclass(frozen=True, eq=False)
class PathData:
    """The numbers a data path is made of, and its r(theta) as a function of them.

    Attributes
    ----------
    kind
        What the numbers mean (e.g. ``"piecewise-cubic-2d-64"``): paths of the same kind
        have the same generated code.
    values
        Name -> array (the ``path.NAME`` slices of the parameter vector).
    evaluate
        ``evaluate(theta, values)``: r(theta) for values given as numbers or CasADi symbols.
    """

    kind: str
    values: dict[str, np.ndarray]
    evaluate: Callable[[Any, dict[str, Any]], Any]

    def r(self, theta: Any, symbols: dict[str, Any] | None = None) -> Any:
        """r(theta) with the stored values, or with ``symbols`` (name -> CasADi symbol)."""
        return self.evaluate(theta, self.values if symbols is None else symbols)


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

    data
        For paths made from data (:func:`mpfc.waypoint_path`, :func:`mpfc.sample_path`): the
        numbers of the path and ``r`` as a function of them, so that they enter generated code
        as parameters (``path.NAME``) and a path of the same kind and size reuses the code.
    lap
        The theta length of one lap for a path of several laps (:meth:`laps`; ``None``: one).
    open_ended
        True for the open-ended laps of :meth:`laps` (``count="open"``): the controller takes
        theta modulo :attr:`lap` and the closed loop never reaches an end.

    Derivatives are taken by CasADi's algorithmic differentiation.
    """

    function: Callable[[Any], Any] | ca.Function
    theta_start: float
    theta_end: float
    name: str = "path"
    data: PathData | None = field(default=None, repr=False)
    lap: float | None = None
    open_ended: bool = False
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
        if self.lap is not None:
            object.__setattr__(self, "lap", val.scalar("lap", self.lap, positive=True))
        if self.open_ended is not False and (self.open_ended is not True or self.lap is None):
            raise ConfigurationError(f"open_ended: expected True (with lap, as Path.laps('open') makes it) or False, "
                                     f"got {self.open_ended!r} with lap = {self.lap!r}")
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

    def expression(self, theta: Any, symbols: dict[str, Any] | None = None) -> Any:
        """r(theta) for the OCP: with the path's data as the symbols given (name -> symbol of
        ``path.NAME``) for a data path, else r itself."""
        if self.data is not None and symbols is not None:
            return self.data.r(theta, symbols)
        return self.r(theta)

    def laps(self, count: int | str) -> Path:
        """This path driven ``count`` times: theta on ``[theta_start, theta_start + count L]``,
        ``L = theta_end - theta_start``, and r(theta) the point ``theta`` modulo ``L`` on this
        path, plus the lap's offset ``k (r(theta_end) - r(theta_start))`` on lap k (0 for the
        position of a closed track, 2 pi for its heading, which keeps growing).

        Meant for a closed path: its end point (and tangent) equal to its start. The new path's
        :attr:`lap` is ``L``, and the controller's projection searches the first lap for its
        first theta and continues from the last one (see :class:`mpfc.Projector`). A data path's
        numbers stay parameters of the generated code.

        ``count="open"``: laps without an end (:attr:`open_ended`). The path is two laps long
        and the controller takes theta modulo ``L``: once the initial theta of the next step's
        plan passes the first lap's end, it takes ``L`` off every theta of the plan and of its
        projection's memory (r is the same there, and theta's dynamics do not depend on theta),
        so theta stays on ``[theta_start, theta_start + L)`` plus one horizon, and the closed
        loop never reaches the path's end. The recorded theta falls by ``L`` at each lap's end.
        Every component of the path must come back to its start (a closed track's position,
        not a heading that grows by 2 pi a lap).
        """
        if count == "open":
            return self._open_laps()
        n = val.integer("laps", count, minimum=1)
        a, length = self.theta_start, self.length_parameter

        def wrapped(evaluate: Callable[[Any], Any]) -> Callable[[Any], Any]:
            def r(theta: Any) -> Any:
                k = ca.floor((theta - a) / length)
                k = ca.fmin(ca.fmax(k, 0), n)  # past theta_end: one more lap (a horizon running through the end)
                base = evaluate(theta - k * length)
                return base + k * (evaluate(a + length) - evaluate(a))
            return r

        data = None
        if self.data is not None:
            d = self.data
            data = PathData(f"{d.kind}-laps-{a!r}-{length!r}", d.values,
                            lambda th, values: wrapped(lambda t: d.evaluate(t, values))(th))
        own = self.r if data is None else (lambda t: self.data.r(t))  # type: ignore[union-attr]
        return Path(wrapped(lambda t: ca.vertcat(own(t))), a, a + n * length, name=f"{self.name}_laps{n}",
                    data=data, lap=length)

    def _open_laps(self) -> Path:
        """:meth:`laps` ``("open")``: two laps, :attr:`open_ended`."""
        gap = np.asarray(self(self.theta_end) - self(self.theta_start), dtype=float)
        scale = max(1.0, float(np.max(np.abs(self(self.samples(101))))))
        if np.max(np.abs(gap)) > 1e-6 * scale:
            raise ConfigurationError(
                f"laps: 'open' needs a closed path (r(theta_end) = r(theta_start) in every component), got a gap "
                f"of {np.max(np.abs(gap)):.3g} between its end and its start")
        two = self.laps(2)
        return Path(two.function, two.theta_start, two.theta_end, name=f"{self.name}_open_laps", data=two.data,
                    lap=two.lap, open_ended=True)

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

    def second_derivative(self, theta: Any) -> np.ndarray:
        """d^2 r / dtheta^2 at ``theta`` (same shapes as :meth:`__call__`)."""
        return self._eval(self.ddr, theta)

    def heading(self, theta: Any) -> Any:
        """Direction of the tangent in the plane of the first two components, in rad.

        ``atan2(r_2'(theta), r_1'(theta))`` in (-pi, pi]: a float for a scalar ``theta``, an
        array for an array. The values jump by 2 pi where the tangent crosses the negative
        first axis; ``numpy.unwrap`` them on an increasing grid, or use
        :func:`mpfc.paths.splines.with_heading` for a continuous heading as a path coordinate.
        """
        if self.dim < 2:
            raise ConfigurationError(f"path {self.name!r}: heading needs a path of dimension >= 2, got {self.dim}")
        d = self.tangent(theta)
        out = np.arctan2(d[..., 1], d[..., 0])
        return float(out) if out.ndim == 0 else out

    def curvature(self, theta: Any) -> Any:
        """Curvature ``|r' x r''| / |r'|^3`` (1/m) at ``theta``: a float for a scalar, else an array.

        The cross product is the planar one in 2-D and the vector one in 3-D; other
        dimensions use the equivalent ``sqrt(|r'|^2 |r''|^2 - (r'.r'')^2)``. Independent of the
        parametrization; infinite where r' = 0.
        """
        d1 = self.tangent(theta)
        d2 = self.second_derivative(theta)
        if self.dim == 1:
            cross = np.zeros(d1.shape[:-1])
        elif self.dim == 2:
            cross = np.abs(d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
        elif self.dim == 3:
            cross = np.linalg.norm(np.cross(d1, d2), axis=-1)
        else:
            a = np.sum(d1 * d1, axis=-1) * np.sum(d2 * d2, axis=-1) - np.sum(d1 * d2, axis=-1) ** 2
            cross = np.sqrt(np.maximum(a, 0.0))
        speed = np.linalg.norm(d1, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(speed > 0, cross / np.where(speed > 0, speed, 1.0) ** 3, np.inf)
        return float(k) if k.ndim == 0 else k

    def _where(self, theta: float) -> str:
        """``theta = ... (point (...))`` for violation messages."""
        point = ", ".join(f"{v:.6g}" for v in self(theta))
        return f"theta = {theta:.6g} (point ({point}))"

    def _peak(self, fn: Callable[[np.ndarray], np.ndarray], samples: int) -> tuple[float, float]:
        """Largest value of ``fn(theta)`` on the grid, refined by zooming into its neighbourhood."""
        th = self.samples(samples)
        vals = fn(th)
        for _ in range(2):
            bad = ~np.isfinite(vals)
            i = int(np.argmax(bad)) if bad.any() else int(np.argmax(vals))
            if bad.any():
                return float(vals[i]), float(th[i])
            lo, hi = th[max(i - 1, 0)], th[min(i + 1, th.size - 1)]
            th = np.linspace(lo, hi, 65)
            vals = fn(th)
        i = int(np.argmax(vals))
        return float(vals[i]), float(th[i])

    def check_curvature(self, max_curvature: float, *, warn: bool = False, samples: int = 2001) -> tuple[float, float]:
        """Check that the curvature stays at or below ``max_curvature`` (1/m).

        The maximum is searched on ``samples`` grid points and refined near the largest one.
        A violation raises :class:`PathError` (or, with ``warn=True``, emits a
        :class:`~mpfc.errors.PathWarning`) naming the maximum, the theta and the point where
        it occurs and the extent of the violating part.

        Returns ``(largest curvature, theta where it occurs)``.
        """
        bound = val.scalar("max_curvature", max_curvature, positive=True)
        kmax, where = self._peak(self.curvature, samples)
        if not math.isfinite(kmax):
            raise PathError(
                f"path {self.name!r}: the curvature is not finite at {self._where(where)}; "
                "the path is not regular there (r'(theta) = 0)"
            )
        if kmax > bound:
            th = self.samples(samples)
            over = th[self.curvature(th) > bound]
            extent = f"; curvature > {bound:g} for theta in [{over[0]:.6g}, {over[-1]:.6g}]" if over.size else ""
            msg = (
                f"path {self.name!r}: curvature {kmax:.6g} (radius {1 / kmax:.4g}) exceeds "
                f"max_curvature = {bound:g} (radius {1 / bound:.4g}) at {self._where(where)}{extent}"
            )
            if warn:
                warnings.warn(msg, PathWarning, stacklevel=2)
            else:
                raise PathError(msg)
        return kmax, where

    def check_monotone(self, *, samples: int = 2001, max_turn: float = math.radians(150.0)) -> float:
        """Check that theta advances along the curve and never runs back over it.

        On a grid of ``samples`` points, consecutive points must differ, and the unit tangent
        must not turn by more than ``max_turn`` (rad) between neighbours: a turn close to
        180 degrees between two close samples is a reversal (a cusp where the arc length stops
        growing, or input samples out of order), not a corner. Raises :class:`PathError`
        naming the theta interval and the point.

        Returns the largest turn between neighbouring samples (rad).
        """
        limit = val.scalar("max_turn", max_turn, positive=True)
        th = self.samples(samples)
        pts = self(th)
        chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        scale = max(1.0, float(np.abs(pts).max()))
        if (chord <= 1e-14 * scale).any():
            k = int(np.argmax(chord <= 1e-14 * scale))
            raise PathError(
                f"path {self.name!r}: the parameter does not advance along the curve: r(theta) is the same "
                f"for theta = {th[k]:.6g} and {th[k + 1]:.6g} at {self._where(float(th[k]))}"
            )
        d = self.tangent(th)
        n = np.linalg.norm(d, axis=1)
        if not (n > 0).all():
            k = int(np.argmin(n))
            raise PathError(
                f"path {self.name!r}: the parameter does not advance along the curve: r'(theta) = 0 "
                f"at {self._where(float(th[k]))}"
            )
        t = d / n[:, None]
        turn = np.arccos(np.clip(np.sum(t[:-1] * t[1:], axis=1), -1.0, 1.0))
        k = int(np.argmax(turn))
        if turn[k] > limit:
            raise PathError(
                f"path {self.name!r}: the parameter does not advance monotonically along the curve: the "
                f"tangent turns by {math.degrees(turn[k]):.1f} deg (more than max_turn = "
                f"{math.degrees(limit):.1f} deg) between theta = {th[k]:.6g} and {th[k + 1]:.6g}, "
                f"at {self._where(float(th[k]))}; the path runs back over itself there (a cusp, or "
                "samples out of order)"
            )
        return float(turn[k])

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
        """Raise :class:`PathError` if ``|r'(theta)|`` <= ``tol`` anywhere on the sample grid.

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
                f"at {self._where(float(th[i]))}"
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
        k, j = (int(i) for i in np.unravel_index(int(np.argmax(viol)), viol.shape))
        if viol[k, j] > 0:
            label = names[j] if names is not None else f"component {j}"
            raise PathError(
                f"path {self.name!r} leaves the state bounds: {label} = {pts[k, j]:.6g} "
                f"outside [{lo[j]:g}, {hi[j]:g}] at {self._where(float(th[k]))}"
            )
