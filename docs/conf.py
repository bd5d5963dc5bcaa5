"""Sphinx configuration of the deltabench documentation (sources in this folder, MyST Markdown).

Build: python -m sphinx -W --keep-going -b html docs docs/_build/html
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

from deltabench import __version__  # noqa: E402 - after the path of the local extension

project = "deltabench"
author = "the deltabench authors"
copyright = "2026, the deltabench authors"
release = version = __version__

extensions = [
    "myst_parser",          # the pages are Markdown, readable on the repository's web view too
    "sphinx.ext.autodoc",   # the API reference, from the docstrings
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinxarg.ext",        # the command-line reference, from the parser itself
    "schema_table",         # the file formats' field tables, from the shipped JSON Schemas
]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3  # [text](page.md#a-heading) links resolve and are checked

autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_mock_imports: list[str] = []

html_theme = "furo"
html_title = f"deltabench {release}"
html_static_path: list[str] = []
