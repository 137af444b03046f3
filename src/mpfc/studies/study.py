"""Studies: Monte Carlo runs and parameter sweeps of whole closed loops, serial, local or on Dask, in one import.

The names live by concept (this module gathers them, as :mod:`mpfc.studies` does):

- :mod:`mpfc.files.study_file`: the study file's schema, :func:`load` into a :class:`Study`
  and its cases (:mod:`mpfc.files.sampling` draws the distributions),
- :mod:`mpfc.studies.run`: :func:`run_cases`, one closed loop per case on an executor, into :class:`Runs`,
- :mod:`mpfc.studies.store`: the journal and the Parquet table of a study's runs,
- :mod:`mpfc.studies.report`: :func:`summarize` and :func:`summary_text`,
- :mod:`mpfc.studies.directory`: :func:`sweep`, a study into a directory (``mpfc sweep STUDY.toml --out DIR``).
"""

from mpfc.files.study_file import Distribution, Study, from_dict, load, loads
from mpfc.studies.directory import sweep
from mpfc.studies.report import summarize, summary_text
from mpfc.studies.run import Runs, run_cases
from mpfc.studies.store import RUN_STATUSES, TIMING_COLUMNS

__all__ = ["Study", "Distribution", "Runs", "load", "loads", "from_dict", "run_cases", "sweep", "summarize", "summary_text",
           "RUN_STATUSES", "TIMING_COLUMNS"]
