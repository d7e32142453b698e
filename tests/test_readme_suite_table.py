"""The README's table of environment suites is the suite registry's own table.

``integrations.common.envs.suite_table_markdown()`` renders the registry (names, shapes,
success signal, pinned versions of each suite); the README's "### Environments" section must
contain it verbatim, so a suite added, a shape fixed or a pin moved in the registry shows
up here until the README is regenerated.
"""

from __future__ import annotations

import re
from pathlib import Path

from integrations.common.envs import SUITES, suite_table_markdown

README = Path(__file__).parents[1] / "README.md"


def _environments_section(text: str) -> str:
    match = re.search(r"^### Environments\n(.*?)(?=^#{1,3} )", text, flags=re.MULTILINE | re.DOTALL)
    assert match, "README.md has no '### Environments' section"
    return match.group(1)


def test_readme_environments_section_holds_the_registry_table() -> None:
    section = _environments_section(README.read_text(encoding="utf-8"))
    table = suite_table_markdown()
    assert table in section, (
        "README.md's suite table differs from the registry; paste this into its '### Environments' "
        f"section:\n\n{table}\n"
    )
    # and it is the section's only table: no second, hand-written copy next to it
    rows = [line for line in section.splitlines() if line.startswith("|")]
    assert len(rows) == 2 + len(SUITES)


def test_section_finder_stops_at_the_next_heading() -> None:
    text = "## A\n\n### Environments\n\n| t |\n|---|\n\n## Measured\n\n| other |\n"
    assert _environments_section(text) == "\n| t |\n|---|\n\n"
