"""Sphinx configuration of the reference site (``make docs``).

The source folder is the repository's root, so that the links in README.md,
docs/*.md and the notebooks resolve here as they do on a forge; only the files
in ``include_patterns`` are read.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent / "_ext"))

import drake_deepmpc  # noqa: E402

project = "drake_deepmpc"
release = version = drake_deepmpc.__version__
root_doc = "docs/index"
include_patterns = [
    "README.md",
    "CHANGELOG.md",
    "docs/**",
    "notebooks/*.ipynb",
]
exclude_patterns = ["docs/_build/**", "docs/_ext/**"]

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "pydrake_system",
]

# The notebooks are committed without outputs and executed by
# tests/test_notebooks.py; the site shows their source.
nb_execution_mode = "off"
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False

html_theme = "alabaster"
html_title = f"drake_deepmpc {release}"
html_static_path = ["_static"]
# build/docs/index.html: the site's root page is docs/index.html.
html_extra_path = ["_root"]
