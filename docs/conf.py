"""Sphinx configuration of the triaxds documentation (``make docs``; warnings are errors in CI)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import triaxds  # noqa: E402
from triaxds import schema_doc  # noqa: E402

project = "triaxds"
author = "the triaxds developers"
copyright = "2026, the triaxds developers"
version = release = triaxds.__version__

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "figures/*.md"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3
# the README's links point into the repository (data_schema/, src/...): they are files, not pages
suppress_warnings = ["myst.xref_missing"]

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
autodoc_typehints = "none"
# the docstrings as they are: numpydoc renders their sections, no autosummary tables of every member
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()
numpydoc_xref_param_type = False

html_theme = "alabaster"
html_title = f"triaxds {release}"


def _write_schema_page(app) -> None:
    """The data-schema page, generated from the registry (``data_schema/triaxds-1.0.json``)."""
    out = Path(app.srcdir) / "schema.md"
    text = schema_doc.markdown()
    if not out.exists() or out.read_text(encoding="utf-8") != text:
        out.write_text(text, encoding="utf-8")


def _dem_page_if_there(app, docname, source) -> None:
    """The DEM page (``docs/dem.md``, the DEM engineer's) is listed in the index once it exists."""
    if docname == "index" and not (Path(app.srcdir) / "dem.md").exists():
        source[0] = source[0].replace("```{toctree}\n:maxdepth: 2\n:caption: DEM\n\ndem\n```\n", "")


def _skip_inherited_matplotlib(app, what, name, obj, skip, options):
    """Figure subclasses get matplotlib's generated ``set`` (its docstring uses matplotlib's own roles): the
    reference documents triaxds' members only."""
    if name == "set" and "matplotlib" in getattr(obj, "__module__", "") + getattr(obj, "__qualname__", ""):
        return True
    return None


def setup(app):
    app.connect("builder-inited", _write_schema_page)
    app.connect("source-read", _dem_page_if_there)
    app.connect("autodoc-skip-member", _skip_inherited_matplotlib)
