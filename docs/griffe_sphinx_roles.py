"""Griffe extension for the site: render the docstrings' Sphinx habits as mkdocstrings expects.

The docstrings are Google style (``Args:``, ``Returns:``) with two Sphinx habits that
mkdocstrings would print raw:

* cross-reference roles (``:func:`causal_log_prob```, ``:class:`~ace_plug.causal.CausalWeights```)
  become optional autorefs links (a link where the target is rendered on the site, plain code
  where it is not, never a broken link);
* reStructuredText's simple tables (``====  ====`` borders) become Markdown tables, a
  paragraph's closing ``::`` a ``:`` before its (indented, so still code) literal block, and
  ``.. math::`` directives their indented formula as a code block;
* an ``Example:`` section heading becomes ``Examples:``, the heading Griffe parses into
  doctest code blocks (``Example:`` alone is an admonition whose ``>>>`` lines would read
  as Markdown).

It also leaves the protocol methods (``__len__``, ``__getstate__``, ...) out of the API pages:
they are public to Python but not part of what a reader calls (``__init__`` is merged into its
class; ``__call__`` stays).

The source files are left as they are (pytest's doctests and ``help()`` read them there).
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj):`(~?)([^`<>]+)`")
KEEP = {"__init__", "__call__"}  # protocol methods a reader calls
EXAMPLE = re.compile(r"^(\s*)Example:\s*$", re.MULTILINE)
BORDER = re.compile(r"^(\s*)(=+)((?:\s+=+)+)\s*$")
LITERAL = re.compile(r"(\S)( ?)::$", re.MULTILINE)
MATH = re.compile(r"^(\s*)\.\. math::\s*$", re.MULTILINE)


def _columns(border: str) -> list[tuple[int, int]]:
    return [(m.start(), m.end()) for m in re.finditer(r"=+", border)]


def _cells(line: str, cols: list[tuple[int, int]]) -> list[str]:
    """Cells of one table line; the last column runs to the end of the line."""
    bounds = [(a, cols[i + 1][0] if i + 1 < len(cols) else len(line)) for i, (a, _) in enumerate(cols)]
    return [line[a:b].strip() for a, b in bounds]


def rst_tables_to_markdown(text: str) -> str:
    """Rewrite reStructuredText simple tables (border, header, border, rows, border) as Markdown.

    A row whose first cell is empty continues the row above it.

    >>> print(rst_tables_to_markdown("a\\n\\n==  ===\\nk   v\\n==  ===\\nx   1\\n    2\\ny   3\\n==  ===\\n"))
    a
    <BLANKLINE>
    | k | v |
    |---|---|
    | x | 1 2 |
    | y | 3 |
    <BLANKLINE>
    """
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = BORDER.match(lines[i])
        ends = [j for j in range(i + 1, len(lines)) if lines[j].strip() == lines[i].strip()][:2] if m else []
        if not m or len(ends) < 2:
            out.append(lines[i])
            i += 1
            continue
        indent, cols = m.group(1), _columns(lines[i])
        header = [_cells(line, cols) for line in lines[i + 1:ends[0]]]
        rows: list[list[str]] = []
        for line in lines[ends[0] + 1:ends[1]]:
            if not line.strip():
                continue
            cells = _cells(line, cols)
            if rows and not cells[0]:
                rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells, strict=True)]
            else:
                rows.append(cells)
        head = [" ".join(c).strip() for c in zip(*header, strict=True)] if header else [""] * len(cols)
        out.append(indent + "| " + " | ".join(head) + " |")
        out.append(indent + "|" + "---|" * len(cols))
        out.extend(indent + "| " + " | ".join(r) + " |" for r in rows)
        i = ends[1] + 1
    return "\n".join(out)


def _resolve(obj: griffe.Object, target: str) -> str | None:
    """The full path of ``target`` as seen from ``obj`` (its own members, then each enclosing scope)."""
    target = target.lstrip(".")
    if target.startswith(("ace_plug", "integrations")):
        return target
    scope: Any = obj
    while scope is not None:
        try:
            return scope[target].path
        except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            scope = scope.parent
    return None


def _rewrite(obj: griffe.Object, text: str) -> str:
    def link(match: re.Match[str]) -> str:
        short, target = match.group(1) == "~", match.group(2).strip()
        title = target.rsplit(".", 1)[-1] if short else target
        code = f"<code>{html.escape(title)}</code>"
        full = _resolve(obj, target)
        if full is None:
            return code
        return f'<autoref identifier="{html.escape(full)}" optional>{code}</autoref>'

    text = rst_tables_to_markdown(ROLE.sub(link, text))
    text = MATH.sub("", LITERAL.sub(lambda m: m.group(1) + ":", text))
    return EXAMPLE.sub(r"\1Examples:", text)


class SphinxRoles(griffe.Extension):
    """Rewrites every docstring of a loaded package once it is fully loaded (aliases resolvable)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        stack: list[griffe.Object] = [pkg]
        while stack:
            obj = stack.pop()
            if obj.docstring is not None:
                obj.docstring.value = _rewrite(obj, obj.docstring.value)
            if obj.is_class:
                for name in [n for n in obj.members if n.startswith("__") and n.endswith("__") and n not in KEEP]:
                    obj.del_member(name)
            stack.extend(m for m in obj.members.values() if not m.is_alias)
