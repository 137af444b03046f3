"""Timing laws theta' = g(theta, v) with a virtual input v in V = [v_min, v_max] (paper eq. 8)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError, TimingLawError, warn

__all__ = ["TimingLaw", "FirstOrderTiming", "IntegratorTiming", "LapTiming", "LAP_GIVES_UP"]

LAP_GIVES_UP = ("A1", "A2", "A3/A4 equilibrium", "A5", "stabilizable", "(i)", "(ii) decrease", "(ii) invariance")
"""The rows of Theorem 1 that :class:`LapTiming` gives up: with theta' >= v_min > 0 the path's
end is no equilibrium of the augmented system (A3/A4 equilibrium), and every row anchored at
it, A1 and A2 (the end equilibrium inside X x [theta_start, theta_end] and U x V), A5 (the
terminal penalty's value there), the linearization there, and the terminal region's (i) and
(ii), has nothing to hold at. What stays: A3/A4 Lipschitz, A6 (a regular path inside X), A7
(forward motion, by construction) and (iii) (the first OCP feasible). The loop's guarantee
is no longer convergence to the path's end but forward motion at theta' >= v_min along it."""


@dataclass(frozen=True, eq=False)
class TimingLaw:
    """A user-supplied timing law theta' = g(theta, v), v in [v_min, v_max].

    Parameters
    ----------
    function
        ``g(theta, v)``, a Python function on CasADi scalar symbols returning a scalar.
    v_min, v_max
        Bounds of the virtual input (the set V, compact: both finite).
    name
        A short label.
    """

    function: Callable[[Any, Any], Any]
    v_min: float
    v_max: float
    name: str = "timing"
    g: ca.Function = field(init=False, repr=False)
    #: False for a law that never stops (:class:`LapTiming`): no warning that it cannot stop at
    #: the end, the OCP lets theta run past theta_end by a horizon (the loop stops there), and
    #: Theorem 1's rows anchored at the end are reported as given up (:data:`LAP_GIVES_UP`)
    stops: ClassVar[bool] = True
    # the warnings this law has given (check_stop warns once per law: a problem file's check and
    # every problem built with the law would repeat it)
    _warned: set[str] = field(init=False, repr=False, default_factory=set)

    def __post_init__(self) -> None:
        lo = val.scalar("v_min", self.v_min)
        hi = val.scalar("v_max", self.v_max)
        if lo > hi:
            raise ConfigurationError(f"v_min: expected at most v_max = {hi}, got {lo}")
        object.__setattr__(self, "v_min", lo)
        object.__setattr__(self, "v_max", hi)
        th = ca.SX.sym("theta")
        v = ca.SX.sym("v")
        expr = val.symbolic("function", self._expression, th, v, call="g(theta, v)", scalar=True)
        object.__setattr__(self, "g", ca.Function("g", [th, v], [expr], ["theta", "v"], ["theta_dot"]))

    def _expression(self, theta: ca.SX, v: ca.SX) -> Any:
        return self.function(theta, v)

    @property
    def constants(self) -> dict[str, float]:
        """The law's constants that enter generated code as parameters (``timing.NAME``)."""
        return {}

    def expression(self, theta: Any, v: Any, constants: dict[str, Any]) -> Any:
        """g(theta, v) with the constants given (symbols or numbers) instead of the stored ones."""
        return self._expression(theta, v)

    def __call__(self, theta: Any, v: Any) -> np.ndarray | float:
        """Evaluate g numerically (broadcasting over arrays)."""
        th, vv = np.broadcast_arrays(np.asarray(theta, float), np.asarray(v, float))
        out = np.asarray(self.g(th.reshape(1, -1), vv.reshape(1, -1))).reshape(th.shape)
        return float(out) if out.ndim == 0 else out

    def max_rate(self, theta_start: float, theta_end: float) -> float:
        """The largest theta' = g(theta, v) on [theta_start, theta_end] x V (sampled, 201 x 21; at least 0)."""
        T, V = np.meshgrid(np.linspace(theta_start, theta_end, 201), np.linspace(self.v_min, self.v_max, 21), indexing="ij")
        return max(float(np.max(np.asarray(self(T, V), dtype=float))), 0.0)

    def check_forward(
        self, theta_start: float, theta_end: float, *, samples: int = 201, v_samples: int = 21
    ) -> float:
        """Check A7: g(theta, v) > 0 on [theta_start, theta_end) for all v in V (sampled).

        Returns the smallest value of g found; raises :class:`TimingLawError` naming the
        worst (theta, v) otherwise.
        """
        th = np.linspace(theta_start, theta_end, val.integer("samples", samples, minimum=2))[:-1]
        vs = np.linspace(self.v_min, self.v_max, val.integer("v_samples", v_samples, minimum=1))
        T, V = np.meshgrid(th, vs, indexing="ij")
        G = np.asarray(self(T, V))
        i, j = np.unravel_index(int(np.argmin(G)), G.shape)
        if not G[i, j] > 0:
            raise TimingLawError(
                f"timing law {self.name!r} violates A7 (forward motion): g(theta, v) = {G[i, j]:.6g} "
                f"<= 0 at theta = {T[i, j]:.6g}, v = {V[i, j]:.6g}; need g > 0 on "
                f"[{theta_start:g}, {theta_end:g}) for every v in [{self.v_min:g}, {self.v_max:g}]"
            )
        return float(G[i, j])

    def check_stop(self, theta_end: float, *, v_samples: int = 201) -> float:
        """Check that theta can come to rest at the path end: g(theta_end, v) <= 0 for some v in V.

        Otherwise theta' > 0 at theta_end for every admissible v, and the bound
        theta <= theta_end makes the OCP infeasible once the horizon reaches the end (fine
        for a loop that stops before the end, e.g. ``theta' = v`` with ``v_min > 0``).
        Returns min_v g(theta_end, v); emits an :class:`~mpfc.errors.MPFCWarning` if it is positive,
        once per law and path end (a problem file's check and each problem built with the law
        would otherwise repeat it).
        """
        vs = np.linspace(self.v_min, self.v_max, val.integer("v_samples", v_samples, minimum=1))
        G = np.asarray(self(np.full_like(vs, theta_end), vs))
        j = int(np.argmin(G))
        if G[j] > 1e-12 and self.stops:
            message = (
                f"timing law {self.name!r} cannot stop at the path end: g(theta_end={theta_end:g}, v) >= "
                f"{G[j]:.6g} > 0 for every v in [{self.v_min:g}, {self.v_max:g}] (smallest at v = {vs[j]:g}); "
                "the OCP would become infeasible once the horizon reaches the end. Widen V so that "
                "g(theta_end, v) = 0 is admissible, or stop the loop before the end"
            )
            if message not in self._warned:
                self._warned.add(message)
                warn(message)
        return float(G[j])


@dataclass(frozen=True, eq=False)
class FirstOrderTiming(TimingLaw):
    """The paper's timing law theta' = -lam*theta + c - v (Section 3).

    Parameters
    ----------
    lam
        The (small) decay rate lambda (1/s).
    c
        The constant offset; with v = 0 the path speed is c - lam*theta.
    v_min, v_max
        Bounds of v.
    """

    function: Callable[[Any, Any], Any] = field(default=None, repr=False)  # type: ignore[assignment]
    v_min: float = 0.0
    v_max: float = 0.6
    lam: float = 1e-3
    c: float = 0.6
    name: str = "first_order"

    def __post_init__(self) -> None:
        object.__setattr__(self, "lam", val.scalar("lam", self.lam))
        object.__setattr__(self, "c", val.scalar("c", self.c))
        super().__post_init__()

    def _expression(self, theta: ca.SX, v: ca.SX) -> Any:
        return -self.lam * theta + self.c - v

    @property
    def constants(self) -> dict[str, float]:
        """``lam`` and ``c``."""
        return {"lam": self.lam, "c": self.c}

    def expression(self, theta: Any, v: Any, constants: dict[str, Any]) -> Any:
        """-lam theta + c - v with the given lam and c."""
        return -constants["lam"] * theta + constants["c"] - v


@dataclass(frozen=True, eq=False)
class IntegratorTiming(TimingLaw):
    """The plain integrator theta' = v, v in [v_min, v_max].

    A7 (forward motion) needs ``v_min > 0``, and then theta cannot come to rest at the
    path's end: no setting of this law both passes A7 and stops at the end (g(theta_end, v)
    = v is 0 only at v = 0, where A7 fails). A problem with ``v_min > 0`` warns, and is meant
    for loops that stop before the end. For v as the path speed on a loop that ends at the
    path's end, add a creep that vanishes there: ``TimingLaw(lambda th, v: v + eps * (theta_end
    - th), v_min=0, v_max=...)`` (``kind = "expression"``, ``"v + 0.01*(theta_end - theta)"``
    in a problem file) passes A7 (g >= eps (theta_end - theta) > 0 before the end) and stops
    at the end with v = 0.
    """

    function: Callable[[Any, Any], Any] = field(default=None, repr=False)  # type: ignore[assignment]
    v_min: float = 0.0
    v_max: float = 1.0
    name: str = "integrator"

    def _expression(self, theta: ca.SX, v: ca.SX) -> Any:
        return v


@dataclass(frozen=True, eq=False)
class LapTiming(TimingLaw):
    """A timing law for laps that never stop: theta' = v, v in [v_min, v_max] with v_min > 0.

    v is the speed along the path (``theta' |r'|`` on an arc-length path such as
    :func:`mpfc.waypoint_path`'s). It passes A7 for every v (g = v >= v_min > 0) and never
    comes to rest: a racing lap, or laps of a closed path (:meth:`mpfc.Path.laps`), run
    through the path's end. The OCP lets theta run past ``theta_end`` by one horizon at
    ``v_max`` (the path continues there: the next lap of a path of laps, else r's extension),
    so that the horizon reaching the end does not make it infeasible, and the closed loop stops
    at ``theta_end``. Theorem 1's rows anchored at the end equilibrium are given up
    (:data:`LAP_GIVES_UP`); :func:`mpfc.check_stability` reports them as not checkable, naming this law.
    """

    function: Callable[[Any, Any], Any] = field(default=None, repr=False)  # type: ignore[assignment]
    v_min: float = 0.1
    v_max: float = 1.0
    name: str = "lap"
    stops: ClassVar[bool] = False

    def __post_init__(self) -> None:
        lo = val.scalar("v_min", self.v_min)
        if not lo > 0:
            raise ConfigurationError(f"v_min: expected a positive speed for a lap timing law (it never stops), got {lo}")
        super().__post_init__()

    def _expression(self, theta: ca.SX, v: ca.SX) -> Any:
        return v
