"""Writing a problem file's data (a dict of TOML tables) back as TOML text.

:func:`dumps` writes plain data (tables, arrays, strings, numbers, booleans) so that
``tomllib.loads(dumps(data)) == data``: floats by their shortest round-trip ``repr``
(``inf`` and ``nan`` as TOML spells them), tables as ``[a.b]`` headers, arrays of tables as
``[[a.b]]``. :mod:`mpfc.tune` writes its chosen trials' problem files with it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

from mpfc.errors import ConfigurationError

__all__ = ["dumps"]

_BARE = re.compile(r"[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x, where) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(str(k))} = {_value(x, where)}" for k, x in v.items()) + " }"
    raise ConfigurationError(f"{where}: expected a TOML value (table, array, string, number, boolean), "
                             f"got {type(v).__name__} {v!r}")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _table(lines: list[str], name: str, table: Mapping[str, Any]) -> None:
    plain = {k: v for k, v in table.items() if not isinstance(v, Mapping) and not _is_table_array(v)}
    for k, v in plain.items():
        lines.append(f"{_key(str(k))} = {_value(v, f'{name}.{k}' if name else str(k))}")
    for k, v in table.items():
        sub = f"{name}.{_key(str(k))}" if name else _key(str(k))
        if isinstance(v, Mapping):
            lines.append("")
            lines.append(f"[{sub}]")
            _table(lines, sub, v)
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{sub}]]")
                _table(lines, sub, item)


def dumps(data: Mapping[str, Any], *, header: str = "") -> str:
    """``data`` (a dict of TOML tables and values) as TOML text; ``header`` lines become comments on top."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    body: list[str] = []
    _table(body, "", data)
    while body and body[0] == "":
        body.pop(0)
    return "\n".join(lines + body) + "\n"
