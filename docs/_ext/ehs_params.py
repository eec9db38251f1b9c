"""The ``ehs-parameters`` directive: the parameter reference, generated from the schema.

One table per schema section (``ehs_control.core.params.SCHEMA``, third-party sections added with
``register_section`` included): key, default, unit, allowed range, description. Usage in a MyST
page::

    ```{ehs-parameters}
    ```

or ``:sections: plant controller`` for a subset. The tables are the schema itself, so they cannot
drift from what the nodes declare and ``config/ehs.yaml`` holds.
"""

from __future__ import annotations

from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective

COLUMNS = (("key", 22), ("default", 12), ("unit", 8), ("range", 16), ("description", 42))


def _schema() -> dict[str, dict[str, Any]]:
    """Every declared section, driver plugins' included (``load_config`` registers them)."""
    from ehs_control.core import params

    params.defaults()  # whatever the schema builds or registers on first use
    return params.SCHEMA


def _default_text(spec: Any) -> str:
    value = spec.default
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    return repr(value) if isinstance(value, str) else str(value)


def _row(cells: list[str]) -> nodes.row:
    row = nodes.row()
    for i, text in enumerate(cells):
        entry = nodes.entry()
        para = nodes.paragraph()
        para += nodes.literal(text, text) if i in (0, 1) and text else nodes.Text(text)
        entry += para
        row += entry
    return row


def _table(section: str, specs: dict[str, Any]) -> nodes.table:
    table = nodes.table(classes=["ehs-parameters"])
    group = nodes.tgroup(cols=len(COLUMNS))
    table += group
    for _, width in COLUMNS:
        group += nodes.colspec(colwidth=width)
    head = nodes.thead()
    head += _row([name for name, _ in COLUMNS])
    group += head
    body = nodes.tbody()
    for name in sorted(specs):
        spec = specs[name]
        body += _row(
            [f"{section}.{name}", _default_text(spec), spec.unit, spec.range_text(),
             spec.description]
        )  # fmt: skip
    group += body
    return table


class EhsParameters(SphinxDirective):
    """One section (title, table) per schema section."""

    option_spec = {"sections": directives.unchanged}

    def run(self) -> list[nodes.Node]:
        schema = _schema()
        wanted = self.options.get("sections", "").split() or list(schema)
        out: list[nodes.Node] = []
        for section in wanted:
            if section not in schema:
                raise self.error(f"no parameter section {section!r} in the schema")
            sect = nodes.section(ids=[f"parameters-{section}"])
            sect += nodes.title(f"``{section}``", section)
            sect += nodes.paragraph(text=f"{len(schema[section])} parameters.")
            sect += _table(section, schema[section])
            out.append(sect)
        return out


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("ehs-parameters", EhsParameters)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
