"""MkDocs hooks of the site (``mkdocs.yml``: ``hooks``): what a page cannot do by itself.

* ``<!-- flags: integrations.sac_ace:SACConfig -->`` in a page becomes that config class's
  flags table (:func:`integrations.common.config.flags_table_markdown`), so an agent page
  lists exactly the flags its ``--help`` has, with defaults, ranges and preset values.
* The committed plots of ``benchmarks/results/`` (outside ``docs/``) are published under
  ``results/`` (``benchmarks/results/sparse/sparse.png`` as ``results/sparse/sparse.png``),
  so the evidence and benchmark pages can embed them.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
FLAGS = re.compile(r"^<!-- flags: ([\w.]+):(\w+) -->$", re.MULTILINE)


def flags_tables(markdown: str) -> str:
    """``markdown`` with each ``<!-- flags: module:Class -->`` line replaced by the table."""
    from integrations.common.config import flags_table_markdown

    def table(match: re.Match[str]) -> str:
        cls = getattr(importlib.import_module(match.group(1)), match.group(2))
        return flags_table_markdown(cls)

    return FLAGS.sub(table, markdown)


def on_files(files: Files, config: Any) -> Files:
    """Publish every committed plot of ``benchmarks/results/`` (not the per-run ones) under ``results/``."""
    for png in sorted(RESULTS.rglob("*.png")):
        rel = png.relative_to(RESULTS)
        if "runs" in rel.parts:
            continue
        files.append(File.generated(config, f"results/{rel.as_posix()}", abs_src_path=str(png)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    """Expand the flags tables of a page."""
    return flags_tables(markdown)
