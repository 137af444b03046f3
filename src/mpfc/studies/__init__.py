"""Studies: many closed loops of one problem file, varied, run in parallel, stored and summarized.

- :mod:`~mpfc.studies.run`: one closed loop per case on an executor, into :class:`Runs`,
- :mod:`~mpfc.studies.executors`: serial, a local process pool, or Dask,
- :mod:`~mpfc.studies.worker`: one run in a worker (a case in, a record out),
- :mod:`~mpfc.studies.child`: the process pool's child process,
- :mod:`~mpfc.studies.store`: the journal and the Parquet table of the runs,
- :mod:`~mpfc.studies.report`: the summary of the runs and its text,
- :mod:`~mpfc.studies.directory`: :func:`sweep`, a study into a directory,
- :mod:`~mpfc.studies.figures`: figures of a study.

The study file itself (its schema, parsing and cases) is :mod:`mpfc.files.study_file`;
:class:`Study` and :func:`load` are exported here too, so that one import runs a study.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Each public name's module. They load when first named: a study's worker processes import
# mpfc.studies.worker, and with it this package, and need none of the executors, the store or
# the report (nor the study file) to run a case.
_HOMES = {
    "Study": "mpfc.files.study_file", "Distribution": "mpfc.files.study_file", "load": "mpfc.files.study_file",
    "loads": "mpfc.files.study_file", "from_dict": "mpfc.files.study_file", "Runs": "mpfc.studies.run",
    "run_cases": "mpfc.studies.run", "sweep": "mpfc.studies.directory", "summarize": "mpfc.studies.report",
    "summary_text": "mpfc.studies.report", "RUN_STATUSES": "mpfc.studies.store", "TIMING_COLUMNS": "mpfc.studies.store",
}

__all__ = ["Study", "Distribution", "Runs", "load", "loads", "from_dict", "run_cases", "sweep", "summarize", "summary_text",
           "RUN_STATUSES", "TIMING_COLUMNS"]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'mpfc.studies' has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


if TYPE_CHECKING:
    from mpfc.files.study_file import Distribution, Study, from_dict, load, loads
    from mpfc.studies.directory import sweep
    from mpfc.studies.report import summarize, summary_text
    from mpfc.studies.run import Runs, run_cases
    from mpfc.studies.store import RUN_STATUSES, TIMING_COLUMNS
