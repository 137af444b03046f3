"""Continuous-time models x' = f(x, u) with bounds, constraints and an output y = h(x)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError

__all__ = ["Model", "output_names"]

Dynamics = Callable[[Any, Any], Any]


def _finite_somewhere(
    f: ca.Function, *, x_lb: tuple[np.ndarray, np.ndarray], u_lb: tuple[np.ndarray, np.ndarray]
) -> bool:
    """True if f is finite at one of a few points inside the box bounds."""
    for offset in (0.3183, -0.1234, 0.0):
        pts = []
        for lo, hi in (x_lb, u_lb):
            box = np.isfinite(lo) & np.isfinite(hi)
            mid = np.zeros(lo.size)
            mid[box] = 0.5 * (lo[box] + hi[box])
            pts.append(np.clip(mid + offset, lo, hi))
        if np.isfinite(np.asarray(f(*pts), dtype=float)).all():
            return True
    return False


def _parameters(raw: Mapping[str, float] | None) -> tuple[tuple[str, ...], np.ndarray]:
    if raw is None:
        return (), np.zeros(0)
    if not isinstance(raw, Mapping):
        raise ConfigurationError(f"parameters: expected a mapping of names to numbers, got {raw!r}")
    names = []
    for k in raw:
        if not isinstance(k, str) or not k.isidentifier():
            raise ConfigurationError(f"parameters: expected identifiers as names, got {k!r}")
        names.append(k)
    values = np.array([val.scalar(f"parameters.{k}", raw[k]) for k in names], dtype=float)
    return tuple(names), values


def output_names(h: ca.Function, state_names: Sequence[str]) -> tuple[str, ...]:
    """The names of the outputs y = h(x): a state's name where y_i is that state, else ``y<i+1>``.

    An output that is one of the states (the X-Y table's ``px``, ``py``, a car's position and
    heading) keeps the state's name, so figures and files say what it is; any other output
    (an arm's end-effector position) is ``y1``, ``y2``, ... by its place.
    """
    names = tuple(state_names)
    if h.n_in() != 1 or h.size_in(0) != (len(names), 1):
        raise ConfigurationError(f"output: expected a casadi.Function of one {len(names)}-vector (the states), got {h!r}")
    y = h(ca.vertcat(*[ca.SX.sym(n) for n in names]))
    return tuple(y[i].name() if y[i].is_symbolic() else f"y{i + 1}" for i in range(int(y.numel())))


def replace_model(model: Model, **changes: Any) -> Model:
    """``dataclasses.replace`` for a :class:`Model` (its derived fields are rebuilt)."""
    import dataclasses

    return dataclasses.replace(model, **changes)


@dataclass(frozen=True, eq=False)
class Model:
    """A continuous-time nonlinear system x' = f(x, u), the paper's equation (1).

    Parameters
    ----------
    dynamics
        ``f(x, u)`` as a Python function that works on CasADi symbols (``x`` and ``u`` are
        column vectors) and returns the state derivative, or a ``casadi.Function`` with two
        inputs. Use :meth:`from_expressions` when you already hold CasADi expressions.
    states, inputs
        Names of the states and inputs (identifiers), or their counts.
    state_bounds, input_bounds
        ``(lower, upper)`` box bounds; ``None`` for unbounded. Infinite entries allowed.
    constraints
        Optional ``c(x, u)`` with the general constraints ``c(x, u) <= 0``. In a
        path-following OCP a row that depends on u holds at each interval's start (x_k, u_k), a
        row of the state alone at its end (t_1..t_N, not at the measured state, which the
        controller cannot change).
    output
        Optional ``h(x)``, the output a path may live in (default: the full state).
    name
        A short label used in figures and files.
    params
        The physical parameters the model was made with (e.g. a catalogue model's link
        lengths or wheelbase), numbers by name; recorded in results and used to draw the
        system to scale (:mod:`mpfc.analysis.animate`). Not used by the dynamics.
    parameters
        Optional named constants ``{"mass": 1.5, ...}`` that enter the generated code as
        parameters (change them with :meth:`with_parameters` or ``Controller.update(parameters=...)``
        without recompiling). With parameters, ``dynamics`` and ``constraints`` take a third
        argument ``p``: a mapping from the names to CasADi scalars (``p["mass"]``); a
        ``casadi.Function`` takes the vector of the values in the order given.
    """

    dynamics: Dynamics | ca.Function
    states: Sequence[str] | int
    inputs: Sequence[str] | int
    state_bounds: tuple[Any, Any] | None = None
    input_bounds: tuple[Any, Any] | None = None
    constraints: Callable[[Any, Any], Any] | None = None
    output: Callable[[Any], Any] | None = None
    name: str = "model"
    params: Mapping[str, Any] = field(default_factory=dict)
    parameters: Mapping[str, float] | None = None
    # derived (filled in __post_init__)
    state_names: tuple[str, ...] = field(init=False)
    input_names: tuple[str, ...] = field(init=False)
    x_lb: np.ndarray = field(init=False, repr=False)
    x_ub: np.ndarray = field(init=False, repr=False)
    u_lb: np.ndarray = field(init=False, repr=False)
    u_ub: np.ndarray = field(init=False, repr=False)
    f: ca.Function = field(init=False, repr=False)
    c: ca.Function | None = field(init=False, repr=False)
    h: ca.Function = field(init=False, repr=False)
    parameter_names: tuple[str, ...] = field(init=False, repr=False)
    parameter_values: np.ndarray = field(init=False, repr=False)
    fp: ca.Function = field(init=False, repr=False)
    cp: ca.Function | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        sn = val.names("states", self.states, "x")
        un = val.names("inputs", self.inputs, "u")
        n, m = len(sn), len(un)
        set_(self, "state_names", sn)
        set_(self, "input_names", un)
        if not isinstance(self.params, Mapping):
            raise ConfigurationError(f"params: expected a mapping of parameter names to numbers, got {self.params!r}")
        set_(self, "params", dict(self.params))
        pnames, pvalues = _parameters(self.parameters)
        set_(self, "parameter_names", pnames)
        set_(self, "parameter_values", pvalues)
        set_(self, "parameters", None if self.parameters is None else dict(zip(pnames, pvalues.tolist(), strict=True)))
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", m)
        pv = ca.SX.sym("p", len(pnames))
        extra: tuple[Any, ...] = () if self.parameters is None else ({k: pv[i] for i, k in enumerate(pnames)},)
        if isinstance(self.dynamics, ca.Function):
            fn = self.dynamics
            want = 2 if self.parameters is None else 3
            if fn.n_in() != want:
                what = "(x, u)" if want == 2 else "(x, u, p)"
                raise ConfigurationError(
                    f"dynamics: expected a casadi.Function with {want} inputs {what}, got {fn.n_in()}"
                )
            xdot = fn(x, u) if want == 2 else fn(x, u, pv)
        elif callable(self.dynamics):
            xdot = val.symbolic("dynamics", self.dynamics, x, u, *extra)
        else:
            raise ConfigurationError(
                f"dynamics: expected a callable f(x, u) or casadi.Function, got {self.dynamics!r}"
            )
        if xdot.shape != (n, 1):
            raise ConfigurationError(
                f"dynamics: expected f(x, u) to return {n} entries (one per state), "
                f"got shape {xdot.shape}"
            )
        set_(self, "fp", ca.Function("fp", [x, u, pv], [xdot], ["x", "u", "p"], ["xdot"]))
        set_(self, "f", ca.Function("f", [x, u], [self.fp(x, u, pvalues)], ["x", "u"], ["xdot"]))
        if not _finite_somewhere(self.f, x_lb=val.bounds("state_bounds", self.state_bounds, n),
                                 u_lb=val.bounds("input_bounds", self.input_bounds, m)):
            raise ConfigurationError(
                "dynamics: f(x, u) is not finite at any of the test points inside the bounds; "
                "math.* functions on CasADi symbols give NaN: use casadi.sin, casadi.cos, ... instead"
            )
        xl, xu = val.bounds("state_bounds", self.state_bounds, n)
        ul, uu = val.bounds("input_bounds", self.input_bounds, m)
        set_(self, "x_lb", xl)
        set_(self, "x_ub", xu)
        set_(self, "u_lb", ul)
        set_(self, "u_ub", uu)
        if self.constraints is not None:
            cexpr = val.symbolic("constraints", self.constraints, x, u, *extra)
            if cexpr.size2() != 1:
                raise ConfigurationError(
                    f"constraints: expected a column vector, got shape {cexpr.shape}"
                )
            cp = ca.Function("cp", [x, u, pv], [cexpr], ["x", "u", "p"], ["c"])
            set_(self, "cp", cp)
            set_(self, "c", ca.Function("c", [x, u], [cp(x, u, pvalues)], ["x", "u"], ["c"]))
        else:
            set_(self, "c", None)
            set_(self, "cp", None)
        if self.output is not None:
            yexpr = val.symbolic("output", self.output, x)
            if yexpr.size2() != 1:
                raise ConfigurationError(f"output: expected a column vector, got shape {yexpr.shape}")
        else:
            yexpr = x
        set_(self, "h", ca.Function("h", [x], [yexpr], ["x"], ["y"]))

    @classmethod
    def from_expressions(
        cls,
        x: ca.SX | ca.MX,
        u: ca.SX | ca.MX,
        xdot: ca.SX | ca.MX,
        **kwargs: Any,
    ) -> Model:
        """Build a model from CasADi symbols ``x``, ``u`` and the expression ``xdot``.

        Other keyword arguments are those of :class:`Model`; ``states``/``inputs`` default
        to the symbols' sizes.
        """
        for nm, s in (("x", x), ("u", u)):
            if not isinstance(s, (ca.SX, ca.MX)) or not s.is_valid_input():
                raise ConfigurationError(f"{nm}: expected a purely symbolic CasADi vector, got {s!r}")
        kwargs.setdefault("states", x.numel())
        kwargs.setdefault("inputs", u.numel())
        return cls(dynamics=ca.Function("f", [x, u], [xdot]), **kwargs)  # type: ignore[list-item]

    def with_parameters(self, **values: float) -> Model:
        """The same model with new values of (some of) its declared parameters."""
        if self.parameters is None:
            raise ConfigurationError(f"parameters: model {self.name!r} declares no parameters")
        unknown = sorted(set(values) - set(self.parameter_names))
        if unknown:
            raise ConfigurationError(
                f"parameters: unknown names {unknown}; model {self.name!r} declares {list(self.parameter_names)}")
        merged = dict(self.parameters)
        merged.update({k: val.scalar(f"parameters.{k}", v) for k, v in values.items()})
        return replace_model(self, parameters=merged)

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def ny(self) -> int:
        """Size of the output h(x)."""
        return int(self.h.size1_out(0))

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the outputs h(x) (see :func:`output_names`): the state names without an output."""
        return self.state_names if self.output is None else output_names(self.h, self.state_names)

    def output_of(self, x: np.ndarray) -> np.ndarray:
        """h(x) for a numeric state (x itself, without a CasADi call, when there is no output)."""
        if self.output is None:
            return np.asarray(x, dtype=float).ravel()
        return np.asarray(self.h(x)).ravel()

    def rhs(self, x: Any, u: Any) -> np.ndarray:
        """Evaluate f(x, u) numerically."""
        xv = val.vector("x", x, self.nx)
        uv = val.vector("u", u, self.nu)
        return np.asarray(self.f(xv, uv)).ravel()

    def input_violation(self, u: np.ndarray) -> float:
        """Largest violation of the input bounds by the rows of ``u`` (0 if none)."""
        u = np.atleast_2d(u)
        return float(max(0.0, np.max(self.u_lb - u, initial=0.0), np.max(u - self.u_ub, initial=0.0)))

    def state_violation(self, x: np.ndarray) -> float:
        """Largest violation of the state bounds by the rows of ``x`` (0 if none)."""
        x = np.atleast_2d(x)
        return float(max(0.0, np.max(self.x_lb - x, initial=0.0), np.max(x - self.x_ub, initial=0.0)))


def _rk4(ode: Callable[..., Any], x: Any, u: Any, t0: Any, dt: float, substeps: int) -> Any:
    """``substeps`` classic RK4 steps of ``x' = ode(tau, x, u, t0)`` over [0, dt] (SX)."""
    h = dt / substeps
    z = x
    for j in range(substeps):
        tau = j * h
        k1 = ode(tau, z, u, t0)
        k2 = ode(tau + h / 2, z + h / 2 * k1, u, t0)
        k3 = ode(tau + h / 2, z + h / 2 * k2, u, t0)
        k4 = ode(tau + h, z + h * k3, u, t0)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def model_step(model: Model, dt: float, substeps: int, name: str = "mpfc_model_step", *,
               parametric: bool = False) -> ca.Function:
    """``substeps`` RK4 steps of the model's x' = f(x, u) over one interval ``dt``: (x, u) -> x_next (SX).

    ``parametric``: the step of x' = f(x, u, p) with the model's declared parameters as a third
    input ``p`` (their values in :attr:`Model.parameter_names` order): (x, u, p) -> x_next.
    """
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    if not parametric:
        x_next = _rk4(lambda tau, z, w, t0: model.f(z, w), x, u, 0.0, dt, substeps)
        return ca.Function(name, [x, u], [x_next], ["x", "u"], ["x_next"])
    p = ca.SX.sym("p", len(model.parameter_names))
    x_next = _rk4(lambda tau, z, w, t0: model.fp(z, w, p), x, u, 0.0, dt, substeps)
    return ca.Function(name, [x, u, p], [x_next], ["x", "u", "p"], ["x_next"])
