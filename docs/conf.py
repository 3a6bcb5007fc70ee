"""Sphinx configuration of the Π-MDP toolkit documentation (MyST Markdown, furo)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# the package is installed editable; this also lets the docs build from a plain checkout
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
# dm_control warns on import when no display is available; physics needs no OpenGL
os.environ.setdefault("MUJOCO_GL", "disable")

import pi_mdp

project = "Π-MDP toolkit"
author = "Π-MDP toolkit authors"
copyright = "2025, Π-MDP toolkit authors"
version = release = pi_mdp.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinx.ext.mathjax",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "README.md", "examples"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# docstrings use reST ``:param x:`` fields; napoleon would also read Google/NumPy style
napoleon_google_docstring = True
napoleon_numpy_docstring = False

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": True}

nitpicky = False

html_theme = "furo"
html_title = f"Π-MDP toolkit {release}"
html_static_path: list[str] = []
pygments_style = "sphinx"
pygments_dark_style = "monokai"
