"""Positional constructors of frozen dataclasses for the real-time path.

A frozen dataclass's ``__init__`` sets each field by ``object.__setattr__`` and, called with
keywords, first matches every keyword to a parameter. For the 20 fields of
:class:`~mpfc.ControlStep` that cost about 20 us per step on the project's machines, a fifth
of the whole feedback; :func:`positional` builds the same object (the same fields, in the
same instance dictionary, equally frozen) from its values in field order in about 1 us.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["positional"]


def positional(cls: type[T], *, omit: tuple[str, ...] = (), extra: tuple[str, ...] = ()) -> Callable[..., T]:
    """A function ``make(*values) -> cls`` taking every field of the frozen dataclass ``cls``
    positionally, in the order of :func:`dataclasses.fields`, with no defaults and no
    ``__post_init__``: the instance dictionary is set in one assignment.

    Built from the class's fields when called, so a field added to ``cls`` is part of it
    (a caller passing too few values gets a ``TypeError``). ``omit``: fields left out of the
    dictionary (the class computes them on first access, e.g. by a descriptor); ``extra``:
    further entries of the dictionary, taken after the fields.
    """
    if not dataclasses.is_dataclass(cls) or "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"positional: {cls!r} must be a dataclass without slots and without __post_init__")
    fields = [f.name for f in dataclasses.fields(cls) if f.init]
    if not set(omit) <= set(fields):
        raise TypeError(f"positional: {sorted(set(omit) - set(fields))} are not fields of {cls!r}")
    names = [n for n in fields if n not in omit] + list(extra)
    if any(not n.isidentifier() or n.startswith("_r_") for n in names):  # pragma: no cover - field names are identifiers
        raise TypeError(f"positional: unusable field names in {cls!r}")
    params = ", ".join(names)
    body = ", ".join(f"{n!r}: {n}" for n in names)
    src = (f"def make({params}):\n"
           f"    o = _r_new(_r_cls)\n"
           f"    _r_set(o, '__dict__', {{{body}}})\n"
           f"    return o\n")
    env: dict[str, Any] = {"_r_new": object.__new__, "_r_cls": cls, "_r_set": object.__setattr__}
    exec(src, env)  # noqa: S102 - a generated constructor, as dataclasses itself generates __init__
    make: Callable[..., T] = env["make"]
    make.__qualname__ = f"positional({cls.__name__})"
    make.__doc__ = f"A {cls.__name__} from its fields' values in field order ({params})."
    return make
