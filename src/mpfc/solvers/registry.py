"""The one registry of solver back-ends: name -> class (whose ``layout`` is the transcription's).

A back-end class registers itself once with :func:`register`; :mod:`mpfc.solvers` imports
every back-end module, so the registry is complete whenever :mod:`mpfc.solvers` is.
This module imports no back-end: options (:mod:`mpfc.solvers.options`) check names against it
without an import cycle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

from mpfc.errors import ConfigurationError

if TYPE_CHECKING:  # pragma: no cover
    from mpfc.ocp.transcription import Transcription
    from mpfc.solvers.base import Backend
    from mpfc.solvers.options import SolverOptions

__all__ = ["register", "backend_names", "backend_class", "layout_of", "make_backend"]

_CLASSES: dict[str, type[Backend]] = {}
B = TypeVar("B", bound="type[Backend]")


def register(cls: B) -> B:
    """Class decorator: register a back-end under its ``name`` (once)."""
    name = cls.name
    if name in _CLASSES:
        raise ValueError(f"back-end {name!r} is registered twice ({_CLASSES[name].__name__}, {cls.__name__})")
    if cls.layout not in ("constraint", "bounds"):
        raise ValueError(f"back-end {name!r}: layout must be 'constraint' or 'bounds', got {cls.layout!r}")
    _CLASSES[name] = cls
    return cls


def backend_names() -> tuple[str, ...]:
    """The registered back-end names, in registration order."""
    return tuple(_CLASSES)


def backend_class(name: str) -> type[Backend]:
    """The class registered as ``name``."""
    if name == "auto":
        raise ConfigurationError(
            f"backend: 'auto' is resolved from the problem by the controller (mpfc.solvers.choice.choose_backend); "
            f"expected one of {list(_CLASSES)} here")
    try:
        return _CLASSES[name]
    except (KeyError, TypeError):
        raise ConfigurationError(f"backend: expected one of {list(_CLASSES)}, got {name!r}") from None


def layout_of(name: str) -> str:
    """The transcription layout the back-end ``name`` needs (``"constraint"`` or ``"bounds"``)."""
    return backend_class(name).layout


def make_backend(tr: Transcription, options: SolverOptions) -> Backend:
    """The back-end named by ``options.backend`` for transcription ``tr``."""
    cls = backend_class(options.backend)
    if tr.layout != cls.layout:
        raise ConfigurationError(
            f"transcription: back-end {options.backend!r} needs layout {cls.layout!r}, got {tr.layout!r}"
        )
    return cls.create(tr, options)
