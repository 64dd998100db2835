"""Sphinx configuration of the fsmc_sym documentation (``make -C docs html``).

The API reference is built from the numpydoc docstrings (autodoc + napoleon); the
package is imported from the repository root, so no installation is needed.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = "fsmc_sym"
author = "the fsmc_sym authors"
copyright = "the fsmc_sym authors"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon"]
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "description"
autodoc_inherit_docstrings = False
exclude_patterns = ["_build", "tutorial/*.py"]
html_theme = "alabaster"
html_static_path: list[str] = []
suppress_warnings = ["ref.python"]       # re-exports make some cross references ambiguous


def _escape_pipes(line: str) -> str:
    """Every ``|`` outside inline literals as ``\\|`` (shown as ``|``)."""
    parts = line.split("``")
    return "``".join(p if i % 2 else p.replace("|", "\\|") for i, p in enumerate(parts))


def _absolute_values(app, what, name, obj, options, lines) -> None:
    """Docstrings write absolute values and norms as |e| or ||G^-1||: not substitutions."""
    for j, line in enumerate(lines):
        if not line.lstrip().startswith(("| ", "+-", "+=")):   # keep line blocks, tables
            lines[j] = _escape_pipes(line)


def setup(app) -> None:
    app.connect("autodoc-process-docstring", _absolute_values)
