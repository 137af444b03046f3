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

from mpfc.files.study_file import Distribution, Study, from_dict, load, loads
from mpfc.studies.directory import sweep
from mpfc.studies.report import summarize, summary_text
from mpfc.studies.run import Runs, run_cases
from mpfc.studies.store import RUN_STATUSES, TIMING_COLUMNS

__all__ = ["Study", "Distribution", "Runs", "load", "loads", "from_dict", "run_cases", "sweep", "summarize", "summary_text",
           "RUN_STATUSES", "TIMING_COLUMNS"]
