"""Sphinx configuration of the lbnmpc documentation.

Build (what CI runs, warnings are errors)::

    pip install -e ".[docs]"
    python -m sphinx -W --keep-going -b html docs docs/_build/html

The API reference, the spec reference and the performance tables are generated at build
time by ``docs/_ext/lbnmpc_docs.py``; the notebooks of ``notebooks/`` are executed.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))

import lbnmpc  # noqa: E402

project = "lbnmpc"
author = "lbnmpc developers"
copyright = "2025, lbnmpc developers"  # noqa: A001 - Sphinx's name
release = lbnmpc.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "myst_nb",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax copied into the build: the math renders offline
    "lbnmpc_docs",
]

# generated/*.md are included by pages, not pages themselves.
exclude_patterns = ["_build", "**.ipynb_checkpoints", "results", "figures", "generated",
                    "jupyter_execute", "_ext"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"

# Every cross-reference must resolve: a broken one is a warning, an error with -W.
nitpicky = True
# Types named in prose that are not objects of this package (no intersphinx: the docs
# build has no network).
nitpick_ignore_regex = [
    # private names (a leading underscore at any level) are not documented
    ("py:.*", r"(.*\.)?_[A-Za-z][\w.]*"),
    ("py:.*", r"(numpy|np|scipy|casadi|ca|matplotlib|cvxpy|control|joblib|dask|"
              r"distributed|argparse|pathlib|os|collections|typing|concurrent)(\..*)?"),
    ("py:.*", r"(ndarray|array_like|ArrayLike|NDArray|Path|Figure|Axes|Client|callable|"
              r"optional|sequence|iterable|mapping|Generator)"),
    ("py:.*", r"(int|float|bool|str|dict|list|tuple|set|bytes|object|None|type|complex|"
              r"Exception|ValueError|TypeError|RuntimeError|KeyError|OSError|Warning|"
              r"UserWarning|RuntimeWarning|NotImplementedError|ImportError|"
              r"KeyboardInterrupt|FileNotFoundError|PermissionError|TimeoutError)"),
]

# --- autodoc / autosummary / numpydoc
autosummary_generate = False  # lbnmpc_docs writes the pages (one per canonical name)
autodoc_typehints = "none"  # the numpydoc sections carry the types
autodoc_member_order = "bysource"
autodoc_default_options = {"exclude-members": "__init__, __new__"}
autoclass_content = "class"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = True
# GL08: an object the reference documents has no docstring -> a warning (-W: an error).
numpydoc_validation_checks = {"GL08"}
numpydoc_validation_exclude = {r"\.__\w+__$"}

# --- MyST and notebooks
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
nb_execution_mode = os.environ.get("LBNMPC_DOCS_EXECUTE", "force")
nb_execution_timeout = 120  # per cell; each notebook runs in about 10 s
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True

# --- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"lbnmpc {release}"
html_static_path = ["_static"]
html_css_files = ["lbnmpc.css"]
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_show_sourcelink = False
html_context = {"default_mode": "light"}
