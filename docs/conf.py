"""Sphinx configuration of the EHS stack's documentation (``docs/``).

Build (warnings are errors, as in CI)::

    .venv/bin/sphinx-build -W --keep-going -b html docs docs/_build/html

The pages are MyST Markdown; the API pages come from the installed packages' docstrings
(autodoc + napoleon), the CLI reference from the ``ehs`` parser (sphinx-argparse) and the
parameter reference from the schema (``_ext/ehs_params.py``).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "_ext"))

project = "EHS stack"
author = "EHS stack maintainers"
copyright = "EHS stack maintainers, Apache-2.0"  # noqa: A001 - Sphinx's name

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinxarg.ext",
    "ehs_params",
    "ehs_api",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build", "README.md"]
root_doc = "index"

myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

# The build needs no ROS: the ROS client libraries and message packages are mocked, so every
# module imports on a machine without them (the pure core never imports them at all).
autodoc_mock_imports = [
    "rclpy",
    "rosidl_runtime_py",
    "rosidl_parser",
    "ament_index_python",
    "launch",
    "launch_ros",
    "builtin_interfaces",
    "std_msgs",
    "std_srvs",
    "sensor_msgs",
    "trajectory_msgs",
    "diagnostic_msgs",
    "rosgraph_msgs",
    "rcl_interfaces",
    "foxglove",
]
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings name types, units and meaning; the source has the hints
napoleon_google_docstring = False
napoleon_numpy_docstring = True

html_theme = "furo"
html_title = "EHS stack"

#: pages other branches add later: listed under "Model, laws and measurements" once they exist
OPTIONAL_MODEL_PAGES = ("integrator", "robot-model", "identification")


def _pages(srcdir: Path) -> list[str]:
    """Every page's docname (Markdown or reST; the folder's README.md and ``_*`` left out)."""
    return sorted(
        p.relative_to(srcdir).with_suffix("").as_posix()
        for p in [*srcdir.rglob("*.md"), *srcdir.rglob("*.rst")]
        if not p.relative_to(srcdir).parts[0].startswith("_") and p.name != "README.md"
    )


def _fill_index(app: object, docname: str, source: list[str]) -> None:
    """The index's two placeholders: the optional model pages that exist, and every page that
    no toctree names, so a new page is in the site without an edit here."""
    if docname != root_doc:
        return
    pages = _pages(Path(app.srcdir))  # type: ignore[attr-defined]
    model = [p for p in OPTIONAL_MODEL_PAGES if p in pages]
    text = source[0].replace("%optional-model-pages%\n", "".join(p + "\n" for p in model))
    named = {line.strip() for line in text.splitlines()}
    rest = [p for p in pages if p not in named and p != root_doc]
    source[0] = text.replace("%pages-not-listed-above%\n", "".join(p + "\n" for p in rest))


_LITERAL = re.compile(r"(``.*?``|`[^`]*`)")


def _escape_bars(app: object, what: str, name: str, obj: object, options: object,
                 lines: list[str]) -> None:  # fmt: skip
    """``|x|`` in a docstring is an absolute value, not a reST substitution: escape the bars
    outside literals."""
    for i, line in enumerate(lines):
        if "|" in line:
            parts = _LITERAL.split(line)
            lines[i] = "".join(p if j % 2 else p.replace("|", r"\|") for j, p in enumerate(parts))


def setup(app: object) -> None:
    app.connect("source-read", _fill_index)  # type: ignore[attr-defined]
    app.connect("autodoc-process-docstring", _escape_bars)  # type: ignore[attr-defined]
