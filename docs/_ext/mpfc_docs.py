"""Sphinx helpers of the mpfc docs: the gallery's figure scraper and the performance page.

- :func:`figure_scraper` collects what a gallery example made without pyplot: every
  :class:`matplotlib.figure.Figure` in its namespace (mpfc's plots never touch pyplot
  state) and every animation file (``pathlib.Path`` ending ``.gif``) it wrote.
- At ``builder-inited`` the API reference's index (``docs/api/index.rst``) is written from the
  ``__all__`` of ``mpfc`` and of every public submodule: each public object is documented
  once, under the first module (``mpfc`` first) that exports it, so a name another
  engineer adds to an ``__all__`` appears without editing the docs.
- Also at ``builder-inited``, the performance page's table and figure are made from a bench JSON
  file (the rows :func:`mpfc.bench.write_json` writes): ``$MPFC_BENCH_JSON`` if set, else
  ``docs/_data/bench.json``, the committed run. They go to ``docs/_generated/`` (not in git).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent.parent
GENERATED = HERE / "_generated"
DEFAULT_BENCH = HERE / "_data" / "bench.json"


def figure_scraper(block: Any, block_vars: dict[str, Any], gallery_conf: dict[str, Any]) -> str:
    """sphinx-gallery image scraper for mpfc's pyplot-free figures and written animations."""
    from matplotlib.figure import Figure
    from sphinx_gallery.scrapers import figure_rst

    seen = block_vars.setdefault("_mpfc_seen", set())
    names: list[str] = []
    iterator = block_vars["image_path_iterator"]
    for obj in list(block_vars["example_globals"].values()):
        key = id(obj) if isinstance(obj, Figure) else (str(obj) if isinstance(obj, Path) else None)
        if key is None or key in seen:
            continue
        if isinstance(obj, Figure):
            seen.add(key)
            target = next(iterator)
            obj.savefig(target, dpi=90)
            names.append(target)
        elif obj.suffix in (".gif", ".png") and obj.is_file():
            seen.add(key)
            target = str(Path(next(iterator)).with_suffix(obj.suffix))
            shutil.copyfile(obj, target)
            names.append(target)
    return figure_rst(names, gallery_conf["src_dir"])


def _bench_file() -> Path:
    env = os.environ.get("MPFC_BENCH_JSON")
    return Path(env) if env else DEFAULT_BENCH


def _fmt(value: Any, spec: str) -> str:
    return "" if value is None else format(value, spec)


def write_performance(rows: list[dict[str, Any]], source: Path) -> None:
    """The performance page's table (Markdown) and figure from bench rows."""
    from mpfc.bench import plot_benchmark

    GENERATED.mkdir(exist_ok=True)
    head = ("backend", "N", "median ms", "p95 ms", "max ms", "prep ms", "feedback ms", "x IPOPT", "loop s",
            "err max", "err mean", "u viol", "status")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        counts = {k: v for k, v in r["status_counts"].items() if v and k != "success"}
        status = "all success" if not counts else ", ".join(f"{k} {v}" for k, v in counts.items())
        cells = [r["backend"], str(r["horizon"]), _fmt(r["median_ms"], ".3f"), _fmt(r["p95_ms"], ".3f"),
                 _fmt(r["max_ms"], ".3f"), _fmt(r.get("preparation_median_ms", float("nan")), ".3f"),
                 _fmt(r["feedback_median_ms"], ".3f"), _fmt(r["ratio_to_ipopt"], ".3f"),
                 _fmt(r["loop_s"], ".3f"), _fmt(r["path_error_max"], ".2e"), _fmt(r["path_error_mean"], ".2e"),
                 _fmt(r["input_violation_max"], ".1e"), status]
        lines.append("| " + " | ".join(cells) + " |")
    m = rows[0].get("machine", {})
    rounds = rows[0].get("rounds")
    about = (f"From `{source.name}`: {len(rows)} rows, {rounds} interleaved rounds of "
             f"{rows[0].get('steps_per_round')} steps each; Python {m.get('python')}, CasADi {m.get('casadi')}, "
             f"{m.get('cpus')} CPUs ({m.get('processor')})"
             + (f", {m['date']}" if m.get("date") else "") + "."
             + (f" Provenance: {rows[0]['source']}." if rows[0].get("source") else ""))
    (GENERATED / "bench_table.md").write_text(about + "\n\n" + "\n".join(lines) + "\n")
    fig = plot_benchmark(rows)
    fig.savefig(GENERATED / "bench.png", dpi=100)


def _public_modules() -> list[Any]:
    import importlib
    import pkgutil

    import mpfc

    names = ["mpfc"] + sorted(
        m.name for m in pkgutil.walk_packages(mpfc.__path__, "mpfc.")
        if not any(part.startswith("_") for part in m.name.split("."))
    )
    return [importlib.import_module(n) for n in names]


def _listed(lines: list[str]) -> list[str]:
    """The full names an API index lists (its currentmodule plus each autosummary entry)."""
    names, module = [], ""
    for line in lines:
        if line.startswith(".. currentmodule:: "):
            module = line.split(":: ", 1)[1]
        elif line.startswith("   ") and not line.strip().startswith(":"):
            names.append(f"{module}.{line.strip()}")
    return names


def write_api_index() -> None:
    """docs/api/index.rst: one autosummary section per public module."""
    import inspect

    seen: set[int] = set()
    out = [
        "API reference", "=============", "",
        "Generated from the docstrings. Every public object is listed once, under the first module",
        "that exports it (the names re-exported by :mod:`mpfc` itself under ``mpfc``).", "",
    ]
    for module in _public_modules():
        entries = []
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name)
            if inspect.ismodule(obj) or id(obj) in seen or name == "__version__":
                continue
            if isinstance(obj, (int, float, str, tuple, frozenset, dict)) or type(obj).__module__ == "numpy":
                seen.add(id(obj))
                entries.append(name)
                continue
            seen.add(id(obj))
            entries.append(name)
        if not entries:
            continue
        title = f"``{module.__name__}``"
        first = (inspect.getdoc(module) or "").strip().splitlines()[0]
        out += [title, "-" * len(title), "", ".. currentmodule:: " + module.__name__, "", first, "",
                ".. autosummary::", "   :toctree: generated", ""]
        out += [f"   {n}" for n in entries] + [""]
    target = HERE / "api" / "index.rst"
    target.parent.mkdir(exist_ok=True)
    listed = {f"{e}.rst" for e in _listed(out)}
    stale = [f for f in (HERE / "api" / "generated").glob("*.rst") if f.name not in listed]
    for f in stale:  # pages of objects no longer public (a module renamed by another issue)
        f.unlink()
    text = "\n".join(out) + "\n"
    if not target.exists() or target.read_text() != text:
        target.write_text(text)


def _on_builder_inited(app: Any) -> None:
    source = _bench_file()
    try:
        rows = json.loads(source.read_text())
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"MPFC_BENCH_JSON / docs/_data/bench.json: cannot read bench rows from {source} ({exc})") from exc
    write_performance(rows, source)


def setup(app: Any) -> dict[str, Any]:
    """Register the performance page's generator."""
    write_api_index()  # before autosummary reads the sources
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "version": "1"}
