"""Sphinx helpers of the mpfc docs: the gallery's figure scraper and the measurement pages.

- :func:`figure_scraper` collects what a gallery example made without pyplot: every
  :class:`matplotlib.figure.Figure` in its namespace (mpfc's plots never touch pyplot
  state) and every animation file (``pathlib.Path`` ending ``.gif``) it wrote.
- At ``builder-inited`` the API reference's index (``docs/api/index.rst``) is written from the
  ``__all__`` of ``mpfc`` and of every public submodule: each public object is documented
  once, under the first module (``mpfc`` first) that exports it, so a name added to an
  ``__all__`` appears without editing the docs.
- Also at ``builder-inited``, every measurement of ``benchmarks/results/*.json`` becomes a Markdown
  fragment ``docs/_generated/results/NAME.md`` (where, when, the versions, the command that
  reproduces it, its tables and notes) and, where a table is a series, one figure per quantity
  against its x column. Pages include the fragments, so a page shows the numbers of the file
  and nothing typed again. The performance page's rows are ``performance.json``'s (the rows
  :func:`mpfc.bench.write_json` writes), or ``$MPFC_BENCH_JSON``'s, a ``mpfc bench`` output of your
  own. Everything generated goes to ``docs/_generated/`` (not in git).
- :func:`share_navigation`: furo's sidebar tree is made once per group of pages that differ in it
  only by which entry is the current page (instead of once for each of the site's ~460 pages).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent.parent
GENERATED = HERE / "_generated"
RESULTS = HERE.parent / "benchmarks" / "results"
REQUIRED = ("title", "summary", "date", "machine", "command", "versions")
VERSIONS = ("mpfc", "casadi", "python")
OPTION = re.compile(r"(?<![\w-])(--[A-Za-z][\w-]*)")
#: Wide tables scroll inside the page instead of running past its edge (the page stays
#: readable at 1280 px); numbers stay on one line, headings wrap.
TABLE_CSS = """\
article .table-wrapper, article table.docutils { max-width: 100%; overflow-x: auto; }
article table.docutils { display: block; font-size: 0.8em; }
article table.docutils td { white-space: nowrap; padding: 0.2em 0.5em; }
article table.docutils th { white-space: normal; padding: 0.2em 0.5em; }
"""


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


# -- the measurements ----------------------------------------------------------------------------


def check_result(name: str, doc: Any) -> None:
    """Raise ``ValueError`` naming the field when a results file lacks what every one carries."""
    if not isinstance(doc, dict):
        raise ValueError(f"{name}: expected a JSON object, got {type(doc).__name__}")
    missing = [k for k in REQUIRED if not doc.get(k)]
    if missing:
        raise ValueError(f"{name}: expected the fields {list(REQUIRED)}, missing {missing}")
    versions = doc["versions"]
    if not isinstance(versions, dict) or any(not versions.get(k) for k in VERSIONS):
        raise ValueError(f"{name}.versions: expected {list(VERSIONS)}, got {versions!r}")
    if not doc.get("tables") and not doc.get("rows"):
        raise ValueError(f"{name}: expected 'tables' or 'rows' (the data), got neither")
    for i, table in enumerate(doc.get("tables", [])):
        width = len(table["columns"])
        bad = [j for j, row in enumerate(table["rows"]) if len(row) != width]
        if bad:
            raise ValueError(f"{name}.tables[{i}].rows{bad}: expected {width} cells, got another count")


def load_results(directory: Path = RESULTS) -> dict[str, dict[str, Any]]:
    """Every results file by its name (the file's stem), checked."""
    out = {}
    for path in sorted(directory.glob("*.json")):
        try:
            doc = json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"{path.name}: not JSON ({exc})") from exc
        check_result(path.name, doc)
        out[path.stem] = doc
    return out


def format_cell(value: Any, spec: str | None = None) -> str:
    """A cell as the page prints it: ``spec`` when the column has one, else as few digits as say it."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if spec:
            return format(value, spec)
        if isinstance(value, int):
            return str(value)
        text = repr(value)
        return text if sum(c.isdigit() for c in text) <= 6 else format(value, ".3g")
    return prose(str(value)).replace("|", "\\|")


def prose(text: str) -> str:
    """Text of a results file for a page: command-line options (``--horizons``) set as literals.

    Outside a literal, docutils' smart quotes turn ``--`` into an en dash, and a command copied
    from the page would not run.
    """
    parts = text.split("`")
    for i in range(0, len(parts), 2):  # the even parts are outside backticks
        parts[i] = OPTION.sub(r"`\1`", parts[i])
    return "`".join(parts)


def _shown(table: dict[str, Any]) -> list[int]:
    return [i for i, c in enumerate(table["columns"]) if c.get("show", True)]


def table_markdown(table: dict[str, Any]) -> str:
    """One table of a results file as Markdown (its hidden columns left out)."""
    cols = _shown(table)
    head = [table["columns"][i]["name"] for i in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in table["rows"]:
        lines.append("| " + " | ".join(format_cell(row[i], table["columns"][i].get("format")) for i in cols) + " |")
    return "\n".join(lines)


def provenance_markdown(doc: dict[str, Any]) -> str:
    """Where, when and with what a measurement was made, and the command that makes it again."""
    v = doc["versions"]
    when = doc["date"] + (f" ({doc['date_note']})" if doc.get("date_note") else "")
    return (f"Measured {when}. Machine: {doc['machine']}. Versions: mpfc {v['mpfc']}, CasADi {v['casadi']},"
            f" Python {v['python']}. To measure it again:\n\n```sh\n{doc['command']}\n```\n")


def result_markdown(name: str, doc: dict[str, Any], figures: list[str]) -> str:
    """The fragment a page includes for one results file."""
    parts = [prose(doc["summary"]), provenance_markdown(doc)]
    for table in doc.get("tables", []):
        parts.append(f"**{prose(table['title'])}**")
        parts.append(table_markdown(table))
        if table.get("note"):
            parts.append(prose(table["note"]))
    parts += [f"![{name}: {Path(f).stem}](/_generated/results/{f})" for f in figures]
    if doc.get("notes"):
        parts.append("\n".join(f"- {prose(note)}" for note in doc["notes"]))
    return "\n\n".join(parts) + "\n"


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_series(rows: list[dict[str, Any]], x: str, y: str, group: str, *, log: bool, title: str) -> Any:
    """One quantity against ``x``, one line per ``group``: a Matplotlib figure (no pyplot state)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 3.6), layout="constrained")
    ax = fig.add_subplot()
    groups = list(dict.fromkeys(r[group] for r in rows))
    for g in groups:
        pts = sorted((r[x], r[y]) for r in rows if r[group] == g and r.get(y) is not None)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=str(g))
    xs = sorted({r[x] for r in rows})
    ax.set_xticks(xs)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def table_figures(name: str, doc: dict[str, Any], out: Path) -> list[str]:
    """The figures a results file asks for (``plot``: a table's x, group and y columns)."""
    spec = doc.get("plot")
    if not spec:
        return []
    table = doc["tables"][spec["table"]]
    names = [c["name"] for c in table["columns"]]
    rows = [dict(zip(names, row, strict=True)) for row in table["rows"]]
    files = []
    for y in spec["y"]:
        if not _numeric([r[y] for r in rows]):
            raise ValueError(f"{name}.plot.y: expected numeric columns, got {y!r} with text in it")
        fig = plot_series(rows, spec["x"], y, spec["group"], log=y in spec.get("log", ()), title=f"{y} against {spec['x']}")
        file = f"{name}-{''.join(c if c.isalnum() else '_' for c in y)}.png"
        fig.savefig(out / file, dpi=90)
        files.append(file)
    return files


#: The performance page's two tables, times and accuracy, each narrow enough for the page:
#: (heading, bench row key, format) per column.
BENCH_COLUMNS = {
    "Time per step, ms": (
        ("backend", "backend", None), ("N", "horizon", "d"), ("median", "median_ms", ".3f"), ("p95", "p95_ms", ".3f"),
        ("max", "max_ms", ".3f"), ("prep", "preparation_median_ms", ".3f"), ("feedback", "feedback_median_ms", ".3f"),
        ("prep+fb", "prep_plus_feedback_median_ms", ".3f"), ("x IPOPT", "ratio_to_ipopt", ".3f")),
    "Closed loop and accuracy": (
        ("backend", "backend", None), ("N", "horizon", "d"), ("loop s", "loop_s", ".3f"),
        ("err max", "path_error_max", ".2e"), ("err mean", "path_error_mean", ".2e"),
        ("u viol", "input_violation_max", ".1e"), ("status", "status", None)),
}
#: One figure per quantity against the horizon N: (bench row key, axis label, log scale).
BENCH_FIGURES = (
    ("median_ms", "step time, median [ms]", True), ("feedback_median_ms", "feedback (measurement to input), median [ms]", True),
    ("preparation_median_ms", "preparation, median [ms]", True), ("ratio_to_ipopt", "median step / IPOPT's", True),
    ("loop_s", "150-step closed loop [s]", True), ("path_error_max", "path error max, t >= 2 s", True),
)


def bench_status(row: dict[str, Any]) -> str:
    """A bench row's status counts in one cell: ``all success`` or the other statuses with their counts."""
    counts = {k: v for k, v in row.get("status_counts", {}).items() if v and k != "success"}
    return "all success" if not counts else ", ".join(f"{k} {v}" for k, v in counts.items())


def bench_tables(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Bench rows as results tables, ordered by horizon, then back-end as the bench ran them."""
    order = list(dict.fromkeys(r["backend"] for r in rows))
    rows = sorted(rows, key=lambda r: (r["horizon"], order.index(r["backend"])))
    tables = []
    for title, columns in BENCH_COLUMNS.items():
        cols = [{"name": h, **({"format": f} if f else {})} for h, _, f in columns]
        cells = [[bench_status(r) if k == "status" else r.get(k) for _, k, _ in columns] for r in rows]
        tables.append({"title": title, "columns": cols, "rows": cells})
    return tables


def write_performance(doc: dict[str, Any], out: Path) -> None:
    """The performance page's fragment (``performance.md``) and its figures from bench rows."""
    rows = doc["rows"]
    figures = []
    for key, label, log in BENCH_FIGURES:
        pts = [r for r in rows if r.get(key) is not None]
        if not pts:
            continue
        fig = plot_series(pts, "horizon", key, "backend", log=log, title=label)
        fig.axes[0].set_xlabel("horizon N")
        fig.axes[0].set_ylabel(label.rpartition("[")[2].rstrip("]") if "[" in label else "")
        fig.savefig(out / f"performance-{key}.png", dpi=90)
        figures.append(f"performance-{key}.png")
    tables = bench_tables(rows)
    rounds, steps = rows[0].get("rounds"), rows[0].get("steps_per_round")
    tables[-1]["note"] = (f"{len(rows)} rows: {len(set(r['backend'] for r in rows))} back-ends x horizons "
                     f"{', '.join(str(n) for n in sorted({r['horizon'] for r in rows}))}; "
                     f"{rounds} interleaved rounds of {steps} steps each.")
    (out / "performance.txt").write_text(result_markdown("performance", {**doc, "tables": tables}, figures))


def _bench_override() -> dict[str, Any] | None:
    """``$MPFC_BENCH_JSON``: the rows of a ``mpfc bench --out FILE`` run of your own, if set."""
    env = os.environ.get("MPFC_BENCH_JSON")
    if not env:
        return None
    rows = json.loads(Path(env).read_text())
    m = rows[0].get("machine", {})
    return {"title": "Robot benchmark", "summary": f"Rows of {Path(env).name}.", "date": m.get("date") or "(not recorded)",
            "machine": f"{m.get('cpus')} CPUs ({m.get('processor')})", "command": "mpfc bench --out " + env,
            "versions": {"mpfc": m.get("mpfc", "?"), "casadi": m.get("casadi", "?"), "python": m.get("python", "?")},
            "rows": rows}


def write_results(directory: Path = RESULTS) -> dict[str, dict[str, Any]]:
    """Every results file's fragment and figures into ``docs/_generated/results/``."""
    out = GENERATED / "results"
    shutil.rmtree(out, ignore_errors=True)  # nothing stale: a file removed from results/ leaves no page behind
    out.mkdir(parents=True)
    results = load_results(directory)
    for name, doc in results.items():
        if name == "performance":
            continue
        figures = table_figures(name, doc, out)
        (out / f"{name}.txt").write_text(result_markdown(name, doc, figures))
    write_performance(_bench_override() or results["performance"], out)
    return results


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


#: furo's navigation entry of the current page (``toctree-lN current current-page``, linked as ``#``).
_CURRENT = re.compile(r'(<li class="toctree-l\d+) current current-page("><a class=")current (reference internal" href=")#(")')


def share_navigation(app: Any) -> None:
    """Make furo's navigation tree once per group of pages that have the same tree but for the
    current page's entry, and the other pages' from it by moving that entry's mark.

    For every page furo asks Sphinx for the whole toctree and parses it with BeautifulSoup: on
    this site (340 API pages, 100 source pages) that was most of the build's CPU. The tree of a
    page that has no toctree of its own depends only on its directory (the links are relative),
    the branch it hangs in (its ancestors and the toctree of its parent that lists it, marked
    current and open) and its own entry (marked current, linked as ``#``); pages that share the
    first two share the tree with the current entry moved. A page whose entry is not found
    exactly once gets furo's own computation.
    """
    import posixpath

    import furo
    from sphinx import addnodes

    compute = furo._compute_navigation_tree
    groups: dict[tuple[Any, ...], tuple[str, str | None]] = {}
    in_trees: set[str] = set()
    branches: dict[str, tuple[str, int]] = {}  # page -> (its parent, which of the parent's toctrees lists it)
    relations: dict[str, Any] = {}

    def href(page: str) -> str:
        return posixpath.basename(page) + app.builder.link_suffix

    def branch(page: str) -> tuple[str, int] | None:
        if not in_trees:
            in_trees.update(doc for docs in app.env.toctree_includes.values() for doc in docs)
            relations.update(app.env.collect_relations())
        if page not in in_trees:
            return None
        if page not in branches:
            parent = relations.get(page, [None])[0]
            if parent is None:
                return None
            for k, node in enumerate(app.env.get_doctree(parent).findall(addnodes.toctree)):
                for _, ref in node["entries"]:
                    branches.setdefault(ref, (parent, k))
        return branches.get(page)

    def shared(context: dict[str, Any]) -> str:
        page = context.get("pagename")
        if not page or app.env.toctree_includes.get(page):
            return compute(context)
        where = branch(page)
        if page in in_trees and where is None:
            return compute(context)
        key = (posixpath.dirname(page), tuple(str(p.get("link")) for p in context.get("parents") or ()), where)
        if key not in groups:
            tree = compute(context)
            if len(_CURRENT.findall(tree)) == (page in in_trees):
                groups[key] = (tree, page if page in in_trees else None)
            return tree
        tree, marked = groups[key]
        if marked is not None:  # the group's first page's entry, unmarked
            tree = _CURRENT.sub(lambda m: m[1] + m[2] + m[3] + href(marked) + m[4], tree)
        if page in in_trees:
            mine = re.compile(r'(<li class="toctree-l\d+)("><a class=")(reference internal" href=")'
                              + re.escape(href(page)) + '(")')
            tree, found = mine.subn(lambda m: m[1] + " current current-page" + m[2] + "current " + m[3] + "#" + m[4], tree)
            if found != 1:
                return compute(context)
        return tree

    furo._compute_navigation_tree = shared


def _on_builder_inited(app: Any) -> None:
    write_results()
    if app.config.html_theme == "furo":
        share_navigation(app)


def setup(app: Any) -> dict[str, Any]:
    """Register the measurement pages' generator and the wide tables' style."""
    write_api_index()  # before autosummary reads the sources
    static = GENERATED / "static"
    static.mkdir(parents=True, exist_ok=True)
    (static / "mpfc_tables.css").write_text(TABLE_CSS)
    app.config.html_static_path.append(str(static))
    app.add_css_file("mpfc_tables.css")
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "version": "2"}
