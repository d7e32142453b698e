"""The site's table of environment suites is the suite registry's own table.

``integrations.common.envs.suite_table_markdown()`` renders the registry (names, shapes,
success signal, pinned versions of each suite); the "Environments" page (``docs/suites.md``,
where the table moved from the README) must contain it verbatim, so a suite added, a shape
fixed or a pin moved in the registry shows up here until the page is regenerated.
"""

from __future__ import annotations

from pathlib import Path

from integrations.common.envs import SUITES, suite_table_markdown

PAGE = Path(__file__).parents[1] / "docs" / "suites.md"


def _table_rows(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("|")]


def test_the_environments_page_holds_the_registry_table() -> None:
    text = PAGE.read_text(encoding="utf-8")
    table = suite_table_markdown()
    assert table in text, (
        "docs/suites.md's suite table differs from the registry; paste this into it:\n\n"
        f"{table}\n"
    )
    # and it is the page's only table: no second, hand-written copy next to it
    assert len(_table_rows(text)) == 2 + len(SUITES)


def test_the_row_finder_keeps_only_table_lines() -> None:
    assert _table_rows("text\n| a |\n|---|\nmore | not a row\n| b |\n") == ["| a |", "|---|", "| b |"]
