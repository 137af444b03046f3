"""Tuning: Optuna's search for the weights, horizon and timing law that meet a specification, on the studies engine.

- :mod:`~mpfc.tune.tuning`: :func:`tune`, a tune file's search into a directory, and
  :func:`evaluate`, given values on given scenarios (held-out ones, say),
- :mod:`~mpfc.tune.search`: the ask-and-tell loop over trials on a studies executor,
- :mod:`~mpfc.tune.scoring`: a trial's objectives and constraints from its scenarios' records,
- :mod:`~mpfc.tune.selection`: the feasible trials, the best one or the Pareto front,
- :mod:`~mpfc.tune.results`: the tables, ``tune.json`` and the chosen trials' problem files,
- :mod:`~mpfc.tune.figures`: the figures.

The tune file itself (its schema and parsing) is :mod:`mpfc.files.tune_file`; :func:`load`
is exported here too. Optuna is the ``tune`` extra (``pip install 'mpfc[tune]'``), imported
only when a search runs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_HOMES = {"TuneSpec": "mpfc.files.tune_file", "load": "mpfc.files.tune_file", "loads": "mpfc.files.tune_file",
          "tune": "mpfc.tune.tuning", "evaluate": "mpfc.tune.tuning", "TuneResult": "mpfc.tune.tuning",
          "SearchOptions": "mpfc.tune.search"}

__all__ = ["TuneSpec", "TuneResult", "SearchOptions", "load", "loads", "tune", "evaluate"]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'mpfc.tune' has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


if TYPE_CHECKING:
    from mpfc.files.tune_file import TuneSpec, load, loads
    from mpfc.tune.search import SearchOptions
    from mpfc.tune.tuning import TuneResult, evaluate, tune
