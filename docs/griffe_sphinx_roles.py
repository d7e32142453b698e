"""Griffe extension for the site: render the docstrings' Sphinx habits as mkdocstrings expects.

The docstrings are Google style (``Args:``, ``Returns:``) with two Sphinx habits that
mkdocstrings would print raw:

* cross-reference roles (``:func:`causal_log_prob```, ``:class:`~ace_plug.causal.CausalWeights```)
  become optional autorefs links (a link where the target is rendered on the site, plain code
  where it is not, never a broken link);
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

    return EXAMPLE.sub(r"\1Examples:", ROLE.sub(link, text))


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
