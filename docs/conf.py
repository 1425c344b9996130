"""Sphinx configuration of the lti-microbots documentation.

Build (warnings are errors, as CI does)::

    sphinx-build -W -b html docs docs/_build/html
    sphinx-build -W -b doctest docs docs/_build/doctest
"""

import os
import re
import sys

sys.path.insert(0, os.path.abspath(".."))
os.environ.setdefault("MPLBACKEND", "Agg")

import lti_microbots  # noqa: E402

project = "lti-microbots"
author = "the lti-microbots developers"
release = version = lti_microbots.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.doctest",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

# The examples gallery (examples/plot_*.py), executed headless by the html build; the
# doctest build only renders it (each example already ran in the html build).
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "plot_gallery": "False" if "doctest" in sys.argv else "True",
    "write_computation_times": False,
    "download_all_examples": False,
    "abort_on_example_error": True,
    "matplotlib_animations": False,
    "reset_modules": ("matplotlib",),
}
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "auto_examples/*.ipynb", "auto_examples/*.py", "auto_examples/*.zip"]
master_doc = "index"
html_theme = "alabaster"
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
myst_heading_anchors = 3
suppress_warnings = ["myst.header", "misc.highlighting_failure"]
doctest_global_setup = """
import numpy as np
np.set_printoptions(precision=6, suppress=False)
"""


_ABS = re.compile(r"(?<![\\`|])\|(?=[^\s|])([^|`\n]*?[^\s|\\])\|(?![|_])")


def _escape_absolute_values(app, what, name, obj, options, lines):
    """Docstrings write absolute values as ``|x|`` (readable in ``help()``);
    reST would take them for substitutions, so escape them for Sphinx only."""
    for i, line in enumerate(lines):
        if line.lstrip().startswith(("| ", "+-", "+=")):
            continue  # a line block or a grid table
        lines[i] = _ABS.sub(r"\\|\1\\|", line)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_absolute_values, priority=400)
