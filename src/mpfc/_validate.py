"""Argument checks shared by the public constructors (internal)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError


def vector(name: str, value: Any, size: int | None = None, *, allow_inf: bool = False) -> np.ndarray:
    """Return ``value`` as a 1-D float array, checking its size and finiteness."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(
            f"{name}: expected a sequence of numbers, got {value!r}"
        ) from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ConfigurationError(f"{name}: expected a 1-D vector, got an array of shape {arr.shape}")
    if size is not None and arr.size != size:
        raise ConfigurationError(f"{name}: expected {size} entries, got {arr.size}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        kind = "NaN" if allow_inf else "finite numbers"
        what = f"no {kind}" if allow_inf else kind
        raise ConfigurationError(
            f"{name}: expected {what}, got {arr.tolist()} (entry {int(np.argmax(bad))})"
        )
    return arr


def scalar(name: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Return ``value`` as a finite float, optionally checking its sign."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigurationError(f"{name}: expected a number, got {value!r}")
    x = float(value)
    if not np.isfinite(x):
        raise ConfigurationError(f"{name}: expected a finite number, got {x}")
    if positive and x <= 0:
        raise ConfigurationError(f"{name}: expected a positive number, got {x}")
    if nonnegative and x < 0:
        raise ConfigurationError(f"{name}: expected a non-negative number, got {x}")
    return x


def integer(name: str, value: Any, *, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigurationError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ConfigurationError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def bounds(name: str, value: Any, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Parse ``value`` = None | (lower, upper) into two arrays of ``size`` (inf allowed)."""
    if value is None:
        return np.full(size, -np.inf), np.full(size, np.inf)
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ConfigurationError(
            f"{name}: expected a pair (lower, upper) of {size}-vectors, got {value!r}"
        )
    lo = vector(f"{name}[0] (lower)", value[0], size, allow_inf=True)
    hi = vector(f"{name}[1] (upper)", value[1], size, allow_inf=True)
    bad = lo > hi
    if bad.any():
        i = int(np.argmax(bad))
        raise ConfigurationError(
            f"{name}: expected lower <= upper at every entry, got {lo[i]} > {hi[i]} at entry {i}"
        )
    return lo, hi


def names(name: str, value: Sequence[str] | int, prefix: str) -> tuple[str, ...]:
    """Names given as a sequence of strings, or a count that generates prefix1..prefixN."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        n = integer(name, value)
        return tuple(f"{prefix}{i + 1}" for i in range(n))
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) == 0:
        raise ConfigurationError(
            f"{name}: expected a non-empty sequence of names or a count, got {value!r}"
        )
    out = tuple(value)
    if not all(isinstance(s, str) and s.isidentifier() for s in out):
        raise ConfigurationError(f"{name}: expected identifier strings, got {list(out)}")
    if len(set(out)) != len(out):
        raise ConfigurationError(f"{name}: names must be unique, got {list(out)}")
    return out


def matrix(name: str, value: Any, size: int) -> np.ndarray:
    """A weight given as a vector (diagonal) or a square matrix, checked PSD-symmetric."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name}: expected a {size}x{size} matrix or {size}-vector, got {value!r}") from exc
    if arr.ndim <= 1:  # a diagonal: symmetric, and semidefinite iff no entry is negative
        diag = vector(name, arr, size)
        if (diag < 0).any():  # the eigenvalues of a diagonal are its entries
            raise ConfigurationError(
                f"{name}: expected a positive semidefinite matrix, got smallest eigenvalue {float(diag.min()):.6g}"
            )
        return np.diag(diag)
    if arr.shape != (size, size):
        raise ConfigurationError(
            f"{name}: expected a {size}x{size} matrix or {size}-vector (diagonal), got shape {arr.shape}"
        )
    if not np.isfinite(arr).all():
        raise ConfigurationError(f"{name}: expected finite entries, got {arr.tolist()}")
    if not np.allclose(arr, arr.T):
        raise ConfigurationError(f"{name}: expected a symmetric matrix, got {arr.tolist()}")
    low = float(np.linalg.eigvalsh(arr).min())
    if low < -1e-12 * max(1.0, np.abs(arr).max()):
        raise ConfigurationError(f"{name}: expected a positive semidefinite matrix, got smallest eigenvalue {low:.6g}")
    return arr


def symbolic(name: str, fn: Callable[..., Any], *args: Any, call: str = "it", scalar: bool = False) -> Any:
    """Call a user's function on CasADi symbols and return its result as one ``casadi.SX``.

    The one way the library calls user code on symbols (dynamics, costs, timing laws, corridor
    profiles, disturbances, terminal constraints): a list or tuple result is stacked into a column,
    an exception becomes a ``ConfigurationError`` naming ``name`` (``call`` says what was called,
    for example ``"g(theta, v)"``), and ``scalar=True`` checks that the result is a scalar.
    """
    try:
        out = fn(*args)
        if isinstance(out, (list, tuple)):
            out = ca.vertcat(*out)
        out = out if isinstance(out, ca.SX) else ca.SX(out)
    except ConfigurationError:
        raise
    except Exception as exc:
        raise ConfigurationError(
            f"{name}: calling {call} on CasADi symbols failed ({type(exc).__name__}: {exc}); "
            "write it with casadi functions (ca.sin, ca.vertcat, ...) rather than numpy or math"
        ) from exc
    if scalar and out.shape != (1, 1):
        raise ConfigurationError(f"{name}: expected {call} to return a scalar, got shape {out.shape}")
    return out


def all_finite(a: np.ndarray) -> bool:
    """Whether every entry of the float vector ``a`` is finite: one dot product (NaN or inf
    there when not; ~1 us against ~4 us for ``isfinite(a).all()``), and that exact test only
    when the dot product overflows."""
    return math.isfinite(a.dot(a)) or bool(np.isfinite(a).all())
