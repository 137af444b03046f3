"""Problem and study files: their schema and parsing (TOML in, :class:`ProblemFile` or :class:`Study` out).

- :mod:`~mpfc.files.problem_file`: a whole problem file: its tables into a :class:`ProblemFile`,
- :mod:`~mpfc.files.model_table`, :mod:`~mpfc.files.path_table`, :mod:`~mpfc.files.timing_table`:
  the ``[model]``, ``[path]`` and ``[timing]`` tables,
- :mod:`~mpfc.files.tables`: checked reading of one TOML table,
- :mod:`~mpfc.files.corridor_tables`: the ``[corridor]`` and ``[speed_limit]`` tables,
- :mod:`~mpfc.files.expressions`: a safe parser of arithmetic expressions into CasADi,
- :mod:`~mpfc.files.study_file`: a study (which problem file, what varies between runs) and its cases,
- :mod:`~mpfc.files.sampling`: the draws of a study's distributions.
"""

__all__: list[str] = []
