"""What a plant's sensors report: y = m(x), a CasADi function of the state, and its noise.

A controller of a real plant does not see its state: it sees a few outputs (a robot's position
without its heading, an arm's joint angles without their velocities), with noise. A
:class:`Measurement` says which: a CasADi function ``m`` of the model's state, its outputs'
names and the standard deviations of their noise. The estimators (:mod:`mpfc.estimation.ekf`)
reconstruct the state from it; :func:`mpfc.simulate` draws the plant's measurements from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.problem.model import Model

__all__ = ["Measurement"]


def _noise(name: str, value: Any, size: int) -> np.ndarray:
    """Standard deviations: one number for every output, or one per output (all >= 0)."""
    arr = np.asarray(value, dtype=float) if not isinstance(value, (bool, str)) else np.asarray([np.nan])
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    out = val.vector(name, arr, size)
    if (out < 0).any():
        raise ConfigurationError(f"{name}: expected standard deviations >= 0, got {out.tolist()}")
    return out


@dataclass(frozen=True, eq=False)
class Measurement:
    """The measured outputs y = m(x) of a plant, with Gaussian noise of standard deviations ``noise``.

    Build one with :meth:`of_states` (some of the states, e.g. the positions) or
    :meth:`from_expression` (any CasADi expression of the state).

    Parameters
    ----------
    function
        ``m`` as a ``casadi.Function`` of one input, the state (nx), with one output (ny).
    names
        The outputs' names (identifiers), ny of them.
    noise
        The standard deviations of the measurement noise, one per output (>= 0), in the
        outputs' units. The estimators take their measurement weight R = diag(noise²) from it
        by default.
    indices
        The states the outputs are, where they are states (set by :meth:`of_states`; ``None``
        for other outputs).
    """

    function: ca.Function
    names: tuple[str, ...]
    noise: Any  # one number or one per output when given; a read-only array of ny after construction
    indices: tuple[int, ...] | None = field(default=None)

    def __post_init__(self) -> None:
        f = self.function
        if not isinstance(f, ca.Function) or f.n_in() != 1 or f.n_out() != 1 or f.size2_in(0) != 1:
            raise ConfigurationError(f"measurement.function: expected a casadi.Function x -> y of one column, got {f!r}")
        ny = int(f.size1_out(0))
        names = val.names("measurement.names", tuple(self.names), "y")
        if len(names) != ny:
            raise ConfigurationError(f"measurement.names: expected {ny} names (one per output), got {len(names)}")
        object.__setattr__(self, "names", names)
        noise = _noise("measurement.noise", self.noise, ny)
        noise.setflags(write=False)
        object.__setattr__(self, "noise", noise)

    @classmethod
    def of_states(cls, model: Model, indices: Sequence[int | str], *, noise: Any = 0.0) -> Measurement:
        """The states ``indices`` (positions or names) of ``model``, measured with ``noise``."""
        picked: list[int] = []
        for i in indices:
            if isinstance(i, str):
                if i not in model.state_names:
                    raise ConfigurationError(f"measurement.states: expected names of {list(model.state_names)}, got {i!r}")
                picked.append(model.state_names.index(i))
            elif isinstance(i, (int, np.integer)) and not isinstance(i, bool) and 0 <= i < model.nx:
                picked.append(int(i))
            else:
                raise ConfigurationError(f"measurement.states: expected state indices in [0, {model.nx}) or names, got {i!r}")
        if not picked or len(set(picked)) != len(picked):
            raise ConfigurationError(f"measurement.states: expected distinct states, at least one, got {list(indices)}")
        x = ca.SX.sym("x", model.nx)
        fn = ca.Function("mpfc_measurement", [x], [x[picked]], ["x"], ["y"])
        return cls(fn, tuple(model.state_names[i] for i in picked), noise, tuple(picked))

    @classmethod
    def from_expression(cls, model: Model, output: Callable[[Any], Any], *, names: Sequence[str] | None = None,
                        noise: Any = 0.0) -> Measurement:
        """The outputs ``output(x)`` (a Python function on CasADi symbols) of ``model``'s state."""
        x = ca.SX.sym("x", model.nx)
        try:
            y = output(x)
            y = ca.vertcat(*y) if isinstance(y, (list, tuple)) else ca.SX(y)
        except Exception as exc:  # the user's function failed on CasADi symbols
            raise ConfigurationError(f"measurement.output: calling it on CasADi SX symbols failed "
                                     f"({type(exc).__name__}: {exc})") from exc
        if y.size2() != 1 or y.numel() == 0:
            raise ConfigurationError(f"measurement.output: expected a non-empty column, got shape {y.shape}")
        ny = int(y.numel())
        fn = ca.Function("mpfc_measurement", [x], [y], ["x"], ["y"])
        return cls(fn, tuple(names) if names is not None else tuple(f"y{i + 1}" for i in range(ny)), noise)

    @classmethod
    def full_state(cls, model: Model, *, noise: Any = 0.0) -> Measurement:
        """Every state of ``model``, measured with ``noise``."""
        return cls.of_states(model, range(model.nx), noise=noise)

    @property
    def ny(self) -> int:
        """Number of measured outputs."""
        return len(self.names)

    @property
    def nx(self) -> int:
        """Number of states m takes."""
        return int(self.function.size1_in(0))

    def __call__(self, x: Any) -> np.ndarray:
        """m(x) for a numeric state (no noise)."""
        if self.indices is not None:
            return np.asarray(x, dtype=float).ravel()[list(self.indices)]
        return np.asarray(self.function(np.asarray(x, dtype=float)), dtype=float).ravel()

    def sample(self, x: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """m(x) plus noise drawn from ``rng`` (no noise without ``rng`` or with zero deviations)."""
        y = self(x)
        if rng is not None and self.noise.any():
            y = y + self.noise * rng.standard_normal(y.size)
        return y
