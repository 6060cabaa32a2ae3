"""Sphinx configuration of the ppc_marl documentation.

Build (from the repository root): ``sphinx-build -W --keep-going -b html docs docs/_build/html``.
The gallery scripts run during the build and the pages' doctests at its end (``ppc_docs``;
``PPC_DOCS_DOCTEST=0`` skips them); any warning or failed doctest fails it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
# the gallery scripts name shipped files relative to the repository root
os.environ.setdefault("PPC_MARL_REPO", str(ROOT))
# matplotlib without a display, one torch thread per process on a shared 2-core machine
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PPC_MARL_TORCH_THREADS", "1")

import warnings  # noqa: E402

import ppc_marl  # noqa: E402

# numpydoc also parses the raw docstrings for signatures and says so of a heading it does
# not know; ppc_docs.keep_unknown_sections keeps those headings' text in the pages
warnings.filterwarnings("ignore", message="Unknown section", category=UserWarning)
warnings.filterwarnings("ignore", message="potentially wrong underline", category=UserWarning)

project = "ppc_marl"
author = "the ppc_marl developers"
copyright = "2026, the ppc_marl developers"
release = ppc_marl.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.doctest",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "sphinxarg.ext",
    "ppc_docs",  # docs/_ext/ppc_docs.py: the scenario pages, made from envs/*.toml
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = [
    "_build",
    "_gen",  # pieces that pages include (made by ppc_docs)
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "auto_examples/*.zip",
    "auto_examples/*.json",
    "auto_examples/*.md5",
    "examples/*",
    "figures/*.py",
    "**/__pycache__",
]

# Every cross-reference must resolve (ppc_docs.resolve_short_names finds the ones written
# relative to where they stand). Not checked: other projects (no inventories are fetched:
# the build does not use the network) and the undocumented internals.
nitpicky = True
nitpick_ignore_regex = [
    (
        r"py:.*",
        r"(numpy|np|torch|stable_baselines3|pettingzoo|gymnasium|torchrl|tensordict|benchmarl|ray|matplotlib|scipy|numba)(\..*)?",
    ),
    (r"py:.*", r"ppc_marl\.(core|sim|aot_build|environments\.(engine|kernels|step))(\..*)?"),
    (r"py:.*", r"(.*\.)?_[^.]*"),  # private names
]
if not hasattr(ppc_marl, "sampling_bound"):  # named by ppc_sd's docstring; being written
    nitpick_ignore_regex.append((r"py:func", r"ppc_marl\.sampling_bound"))

# -- MyST -------------------------------------------------------------------------------
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3

# -- autodoc / numpydoc ---------------------------------------------------------------
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"
# only our own docstrings: a method inherited from PettingZoo, SB3, TorchRL or BenchMARL
# without one of ours is left out (their docstrings are not numpydoc)
autodoc_inherit_docstrings = False  # numpydoc's Parameters sections carry the types
autosummary_generate = True
autosummary_imported_members = False
# BenchMARL and Ray are only needed to *run* their integrations; their modules' pages are
# built from mocks where they are not installed (the docs extra does not install them)
autodoc_mock_imports = [
    m for m in ("benchmarl", "ray") if __import__("importlib.util").util.find_spec(m) is None
]
numpydoc_show_class_members = False  # autodoc's :members: lists them
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()  # the docstring lint is ruff's (.ci/run)
numpydoc_xref_param_type = False

# -- doctest ----------------------------------------------------------------------------
doctest_global_setup = f"""
from pathlib import Path
import numpy as np
import ppc_marl
DOCS = Path({str(DOCS)!r})
"""

# -- sphinx-gallery ---------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "reset_modules": ("matplotlib",),
    "show_memory": False,
    # a script slower than this is a failure of the "at most a minute each" rule
    "capture_repr": ("_repr_html_", "__repr__"),
}

# -- HTML -------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"ppc_marl {release}"
html_static_path: list[str] = []
