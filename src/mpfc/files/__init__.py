"""Problem files: their schema and parsing into problems (TOML in, :class:`ProblemFile` out).

- :mod:`~mpfc.files.problem_file`: the ``[model]``, ``[path]``, ``[timing]`` ... tables,
- :mod:`~mpfc.files.tables`: checked reading of one TOML table,
- :mod:`~mpfc.files.corridor_tables`: the ``[corridor]`` and ``[speed_limit]`` tables,
- :mod:`~mpfc.files.expressions`: a safe parser of arithmetic expressions into CasADi.
"""

__all__: list[str] = []
