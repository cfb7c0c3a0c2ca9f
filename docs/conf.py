"""Sphinx configuration: MyST pages, numpydoc docstrings, myst-nb for the tour, the furo theme.

Built offline with warnings as errors (``python -P -m sphinx -W --keep-going -b html docs docs/_build/html``);
nitpicky mode and MyST's heading anchors make a broken internal link or reference an error.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE / "_ext"))

# The tour lives in examples/; Sphinx reads only its source folder, so each build takes a copy
# (docs/tour.ipynb, ignored by git).
shutil.copyfile(HERE.parent / "examples" / "tour.ipynb", HERE / "tour.ipynb")

project = "swarmshape"
author = "swarmshape contributors"
copyright = "2026, swarmshape contributors"

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "swarmshape_docs",
]

root_doc = "index"
exclude_patterns = ["_build", "_data", "Thumbs.db", ".DS_Store"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}

myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 4
suppress_warnings: list[str] = []

# The tour runs at every build (about 20 s): it holds no stored outputs, and running it checks it.
nb_execution_mode = "force"
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_execution_in_temp = True

nitpicky = True
# Names the docstrings use as types in prose that are not documented objects of their own.
nitpick_ignore_regex = [
    (r"py:.*", r"(np|numpy|sp|sympy|ca|casadi|pd|pathlib|os|typing|collections\.abc|concurrent|dask|distributed)\..*"),
    (r"py:.*", r"(optional|default|array|array_like|ndarray|callable|iterable|sequence|mapping|path-like|file-like)"),
    (r"py:.*", r".*\b(of|or|and|shape|None|int|float|str|bool|dict|list|tuple)\b.*"),
]

autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()
numpydoc_xref_param_type = False

html_theme = "furo"
html_title = "swarmshape"
