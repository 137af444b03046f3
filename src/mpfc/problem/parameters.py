"""The parameter vector of the generated code: named slices, their values, their symbols.

Everything a user tunes between runs enters the NLP as a parameter, not as a constant, so
that changing it reuses the compiled code. The NLP's parameter vector is::

    p = [z_init (nz) | q_0 .. q_{N-1} (nq each) | d (the design parameters)]

and ``d`` is a sequence of named slices (:class:`ParameterLayout`), in this order where
present:

======================  =====================================================================
slice                   meaning
======================  =====================================================================
``Q_sqrt`` or ``Q``     square roots of the diagonal of the stage weight Q of y = (h(x) - r,
                        theta - theta_end), or F (column-major) with F' F = Q; ``Q`` itself
                        when Q is indefinite
``R_sqrt`` or ``R``     the same for R (weight of w = (u - u_ref, v - v_ref))
``P_sqrt`` or ``P``     the same for the terminal weight P
``u_ref``, ``v_ref``    the input references
``z_lb``, ``z_ub``      bounds of z = (x, theta) at stages 1..N; infinite entries are stored
                        as 0 (which entries are finite is structure)
``w_lb``, ``w_ub``      bounds of w = (u, v) (v in [v_min, v_max] of the timing law)
``c_ub``                limits of the model's constraints c(x, u) <= c_ub (default 0)
``terminal_level``      alpha of the terminal region E(x_N, theta_N) <= alpha
``timing.NAME``         constants of the timing law (``timing.lam``, ``timing.c``)
``model.NAME``          the model's declared parameters (``Model(..., parameters={...})``)
``path.NAME``           the data of a path (:class:`mpfc.PathData`)
======================  =====================================================================

:meth:`ParameterLayout.describe` prints the slices of a given controller; an exported
solver passes the same vector.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError

__all__ = ["ParameterLayout", "ParameterSlice"]


@dataclass(frozen=True)
class ParameterSlice:
    """One named block of a parameter vector: entries ``start:stop``, reshaped to ``shape``."""

    name: str
    start: int
    stop: int
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        """Number of entries."""
        return self.stop - self.start


@dataclass(frozen=True)
class ParameterLayout:
    """The named slices of a parameter vector, in order (see the module's table)."""

    slices: tuple[ParameterSlice, ...] = ()

    @classmethod
    def of(cls, values: Mapping[str, np.ndarray], *, offset: int = 0) -> ParameterLayout:
        """The layout of ``values`` (name -> array) laid end to end from ``offset``."""
        out = []
        pos = offset
        for name, v in values.items():
            a = np.asarray(v, dtype=float)
            out.append(ParameterSlice(name, pos, pos + a.size, a.shape))
            pos += a.size
        return cls(tuple(out))

    @property
    def size(self) -> int:
        """Total number of entries (the end of the last slice)."""
        return self.slices[-1].stop if self.slices else 0

    @property
    def names(self) -> tuple[str, ...]:
        """The slice names, in order."""
        return tuple(s.name for s in self.slices)

    def __contains__(self, name: object) -> bool:
        return any(s.name == name for s in self.slices)

    def __iter__(self) -> Iterator[ParameterSlice]:
        return iter(self.slices)

    def __getitem__(self, name: str) -> ParameterSlice:
        for s in self.slices:
            if s.name == name:
                return s
        raise ConfigurationError(f"parameter: expected one of {list(self.names)}, got {name!r}")

    def index(self, name: str) -> slice:
        """The Python slice of ``name`` in the vector."""
        s = self[name]
        return slice(s.start, s.stop)

    def pack(self, values: Mapping[str, np.ndarray], size: int | None = None) -> np.ndarray:
        """The vector holding ``values`` (every slice of the layout must be given)."""
        out = np.zeros(self.size if size is None else size)
        for s in self.slices:
            if s.name not in values:
                raise ConfigurationError(f"parameters: no value for {s.name!r}")
            a = np.asarray(values[s.name], dtype=float).ravel(order="F")
            if a.size != s.size:
                raise ConfigurationError(f"parameters.{s.name}: expected {s.size} entries, got {a.size}")
            out[s.start:s.stop] = a
        return out

    def unpack(self, vector: np.ndarray) -> dict[str, np.ndarray]:
        """Name -> the slice's entries of ``vector`` (reshaped, column-major)."""
        v = np.asarray(vector, dtype=float).ravel()
        return {s.name: v[s.start:s.stop].reshape(s.shape, order="F") for s in self.slices}

    def symbols(self, vector: ca.SX) -> dict[str, ca.SX]:
        """Name -> the entries of a symbolic ``vector`` (a column)."""
        return {s.name: vector[s.start:s.stop] for s in self.slices}

    def shifted(self, offset: int) -> ParameterLayout:
        """The same slices, ``offset`` entries later."""
        return ParameterLayout(tuple(ParameterSlice(s.name, s.start + offset, s.stop + offset, s.shape)
                                     for s in self.slices))

    def describe(self) -> str:
        """A table of the slices: name, entries, shape."""
        lines = [f"{'name':20s} {'entries':>13s}  shape"]
        for s in self.slices:
            lines.append(f"{s.name:20s} {f'{s.start}:{s.stop}':>13s}  {s.shape}")
        return "\n".join(lines)
