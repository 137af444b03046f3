"""Studies: many closed loops of one problem file, varied, run in parallel, stored and summarized.

- :mod:`~mpfc.studies.study`: the study file, sampling, running and the report,
- :mod:`~mpfc.studies.executors`: serial, a local process pool, or Dask,
- :mod:`~mpfc.studies.worker`: one run in a worker (a case in, a record out),
- :mod:`~mpfc.studies.child`: the process pool's child process,
- :mod:`~mpfc.studies.figures`: figures of a study.
"""

__all__: list[str] = []
