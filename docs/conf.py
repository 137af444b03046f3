"""Sphinx configuration of the mpfc documentation.

``make docs`` builds everything (every gallery example executed, warnings are errors);
``MPFC_DOCS_QUICK=1`` (``make docs-quick``, the test suite) executes only the gallery's
quick examples, so that CI builds the whole site in well under a minute.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

import mpfc  # noqa: E402

project = "mpfc"
author = "the mpfc developers"
copyright = "2026, the mpfc developers"
release = version = mpfc.__version__

QUICK = os.environ.get("MPFC_DOCS_QUICK", "") not in ("", "0")

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "mpfc_docs",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "gallery/README.rst", "**/*.ipynb"]
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

# -- API reference ---------------------------------------------------------------------
templates_path = ["_templates"]
autosummary_generate = True
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"  # numpydoc's Parameters sections say the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
intersphinx_mapping: dict[str, tuple[str, None]] = {}  # offline build: no inventories fetched

# -- gallery ---------------------------------------------------------------------------
# The quick build executes only these; every other example runs its closed loops (the corridor
# examples race_track, agv_aisle and xy_table_feed about 10-20 s each) in the full build only.
QUICK_EXAMPLES = r"/plot_animation\.py$"  # the robot, both runs and their animation: seconds
sphinx_gallery_conf = {
    "examples_dirs": "gallery",
    "gallery_dirs": "auto_gallery",
    "filename_pattern": QUICK_EXAMPLES if QUICK else r"/plot_",
    "image_scrapers": ("mpfc_docs.figure_scraper",),
    "download_all_examples": False,
    "remove_config_comments": True,
    "show_memory": False,
    "abort_on_example_error": True,
    "within_subsection_order": "FileNameSortKey",
    "reset_modules": (),
    "min_reported_time": 0,
    "plot_gallery": "True",
}

# -- HTML ------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"mpfc {release}"
html_static_path = ["_static"]
html_show_sourcelink = False
