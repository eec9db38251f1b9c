"""The ``ehs-api`` directive: one autodoc section per module of a package, found by walking it.

Usage in a reST page::

    .. ehs-api:: ehs_control

Modules are discovered at build time (``pkgutil.walk_packages`` on the installed package), so a
module that is added, moved or renamed needs no edit here. ``:exclude:`` takes dotted prefixes
to leave out.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles


def modules_of(package: str, exclude: tuple[str, ...] = ()) -> list[str]:
    """Dotted names of ``package`` and every module below it, sorted, ``exclude`` left out."""
    pkg = importlib.import_module(package)
    names = [package]
    if hasattr(pkg, "__path__"):
        names += [m.name for m in pkgutil.walk_packages(pkg.__path__, prefix=package + ".")]
    return sorted(n for n in names if not any(n == e or n.startswith(e + ".") for e in exclude))


class EhsApi(SphinxDirective):
    """``automodule`` (members, in source order) for each module of the package."""

    required_arguments = 1
    option_spec = {"exclude": directives.unchanged}

    def run(self) -> list[nodes.Node]:
        exclude = tuple(self.options.get("exclude", "").split())
        lines = StringList()
        source = self.get_source_info()[0]
        for i, name in enumerate(modules_of(self.arguments[0], exclude)):
            for text in (name, "-" * len(name), "", f".. automodule:: {name}", ""):
                lines.append(text, source, i)
        holder = nodes.section()
        holder.document = self.state.document
        nested_parse_with_titles(self.state, lines, holder)
        return holder.children


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("ehs-api", EhsApi)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
