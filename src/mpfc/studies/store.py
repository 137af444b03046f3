"""What a study leaves on disk: the journal of its runs (JSON lines) and their table (Parquet).

The journal ``runs.jsonl`` gets each run's row the moment it finishes, so a study killed
half-way keeps what it did and ``resume`` redoes only the rest; the study's fingerprint (a
hash of what every run shares and of the cases) tells a resumed directory from another
study's. ``runs.parquet`` holds the same rows as one typed table, its columns in a fixed
order: the case, the varied keys, the metrics, the solver-status counts, timings and versions.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path as FilePath
from typing import TYPE_CHECKING, Any

from mpfc.sim.summary import RunSummary
from mpfc.studies.worker import versions

if TYPE_CHECKING:
    from mpfc.files.study_file import Study

__all__ = ["RUN_STATUSES", "TIMING_COLUMNS", "JOURNAL", "fingerprint", "read_journal", "table"]

#: A run's status: its closed loop ran (``ok``; solver failures inside are counted in ``n_*``), it
#: stopped with a :class:`~mpfc.SolverError` (partial metrics), raised, passed its deadline, or its
#: worker process died.
RUN_STATUSES = ("ok", "solver error", "error", "timeout", "crashed worker")
#: Columns that measure time or place, not the closed loop: they differ between executors.
TIMING_COLUMNS = ("build_s", "run_s", "cpu_s", "wall_s", "worker", *RunSummary.timing_names())
#: The journal's file name in a study's directory.
JOURNAL = "runs.jsonl"


def fingerprint(study: Study, cases: Sequence[Mapping[str, Any]]) -> str:
    """A hash of what every run shares and of the cases: equal for the same study, whatever the process."""
    text = json.dumps([study.spec(), [{k: c[k] for k in ("id", "overrides", "seed", "spawn_key")} for c in cases]],
                      sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def read_journal(file: FilePath) -> list[dict[str, Any]]:
    """The rows of a journal, in the order written; a line cut short by a kill is left out."""
    rows = []
    with open(file, encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:  # a line cut short by a kill: that run is redone
                    continue
    return rows


def _columns() -> list[tuple[str, Any]]:
    import pyarrow as pa

    cols: list[tuple[str, Any]] = [("id", pa.int64()), ("status", pa.string()), ("message", pa.string()),
                                   ("seed", pa.int64()), ("spawn_key", pa.int64())]
    kinds = {int: pa.int64(), bool: pa.bool_(), float: pa.float64()}
    cols += [(name, kinds[kind]) for name, kind in RunSummary.columns()]  # the metrics and every status's count
    cols += [(k, pa.float64()) for k in ("build_s", "run_s", "cpu_s", "wall_s")]
    cols += [("worker", pa.string()), ("envelope_lo", pa.list_(pa.float64())), ("envelope_hi", pa.list_(pa.float64()))]
    return cols


def table(rows: Sequence[Mapping[str, Any]], keys: Sequence[str], meta: Mapping[str, Any]) -> Any:
    """The rows as a ``pyarrow.Table``: the case, the varied ``keys``, metrics, counts, timings, versions; ``meta`` in its schema."""
    import pyarrow as pa

    arrays, names = [], []
    for name, typ in _columns()[:5]:
        arrays.append(pa.array([r[name] for r in rows], type=typ))
        names.append(name)
    for k in keys:  # the parameters: types as the values come (numbers, vectors, strings)
        arrays.append(pa.array([r.get(k) for r in rows]))
        names.append(k)
    for name, typ in _columns()[5:]:  # .get: a resumed journal's rows may predate a column
        arrays.append(pa.array([r.get(name) for r in rows], type=typ))
        names.append(name)
    for v in versions():
        arrays.append(pa.array([r.get(v, "") for r in rows], type=pa.string()))
        names.append(v)
    table = pa.Table.from_arrays(arrays, names=names)
    return table.replace_schema_metadata({"mpfc.studies.study": json.dumps(dict(meta), default=str)})
