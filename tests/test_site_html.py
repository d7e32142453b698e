"""The built site as a reader sees it: lists render as lists, the evidence and
benchmark pages show their plots, and no page speaks in the project's internal terms.

``mkdocs build --strict`` passes a page whose bullet list collapsed into one paragraph (the
site's Markdown needs a blank line before a list; GitHub's does not), a page that names a
PNG without showing it, and a title such as "(issue 14)". These tests read the built HTML:

* every bullet or numbered item of a page's source (snippets expanded, code blocks and front
  matter left out) must be the start of an ``<li>`` of the rendered page;
* every committed results plot (``benchmarks/results/**/*.png`` but the per-run ones) must be
  an ``<img>`` of the page that includes its results file (``X.md`` shows ``X*.png``), and
  every ``<img>`` must point at a file of the site;
* no page's text may hold internal wording (:data:`INTERNAL`).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from tests.test_docs import DOCS, PAGES, ROOT, _page_text

RESULTS = ROOT / "benchmarks" / "results"

#: Wording that belongs to the project's own work, not to a reader's page: issue numbers,
#: the machine and round a number was measured in as "this", dated status lines.
INTERNAL = {
    "an issue number": re.compile(r"\bissues? \d+\b", re.IGNORECASE),
    "'this machine'": re.compile(r"\bthis (?:\d+-core )?machine\b", re.IGNORECASE),
    "'this round'": re.compile(r"\bthis round\b", re.IGNORECASE),
    "'this session'": re.compile(r"\bthis session\b", re.IGNORECASE),
    "a dated status line": re.compile(r"\bStatus \(\d{4}-\d\d-\d\d"),
}


ITEM = re.compile(r"^\s{0,8}(?:[-*+]|\d+\.)\s+(\S.*)$")
FENCE = re.compile(r"^\s*(`{3,}|~{3,})")


class _Article(HTMLParser):
    """The text of a rendered page's article (the content, not the navigation), the text
    of each ``<li>`` in it, and the ``src`` of each ``<img>``."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.depth = 0  # inside <article> when > 0
        self.text: list[str] = []
        self.items: list[list[str]] = []
        self.open_items: list[list[str]] = []
        self.images: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "article":
            self.depth += 1
        if not self.depth:
            return
        if tag == "li":
            self.open_items.append([])
        elif tag == "img":
            self.images.append(dict(attrs).get("src") or "")

    def handle_endtag(self, tag: str) -> None:
        if tag == "article" and self.depth:
            self.depth -= 1
        elif tag == "li" and self.depth and self.open_items:
            self.items.append(self.open_items.pop())

    def handle_data(self, data: str) -> None:
        if not self.depth:
            return
        self.text.append(data)
        for item in self.open_items:
            item.append(data)


def _words(text: str) -> str:
    return " ".join(text.split())


def plain(markdown: str) -> str:
    """The words of a line of Markdown as rendered: links by their text, no emphasis or code marks.

    Example:
        >>> plain("**When to call** [`ACE`](api.md#x) and *it*")
        'When to call ACE and it'
    """
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", markdown)
    text = re.sub(r"(\*\*|__|`|(?<!\w)\*(?!\s)|(?<=\S)\*(?!\w))", "", text)
    return _words(text)


def source_items(markdown: str) -> list[str]:
    """The start (first six words) of every list item of a page's Markdown source, outside
    code blocks, front matter, HTML comments and ``:::`` API blocks.

    Example:
        >>> source_items("---\\nhide:\\n  - toc\\n---\\nText:\\n\\n- **one** item\\n```\\n- code\\n```\\n1. two\\n")
        ['one item', 'two']
    """
    lines = markdown.split("\n")
    if lines and lines[0].strip() == "---":
        end = next((i for i, line in enumerate(lines[1:], 1) if line.strip() == "---"), 0)
        lines = lines[end + 1:]
    items, fence, api = [], None, False
    for line in lines:
        m = FENCE.match(line)
        if m and (fence is None or m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence)):
            fence = m.group(1) if fence is None else None
            continue
        if fence is not None:
            continue
        if line.startswith(":::"):
            api = True
            continue
        if api and (line.startswith(" ") or not line.strip()):
            continue
        api = False
        m = ITEM.match(line)
        if m and not line.lstrip().startswith("<!--"):
            items.append(" ".join(plain(m.group(1)).split()[:6]))
    return [item for item in items if item]


def _url_of(page: Path) -> Path:
    rel = page.relative_to(DOCS).with_suffix("")
    return rel.parent / "index.html" if rel.name == "index" else rel / "index.html"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    out = tmp_path_factory.mktemp("site") / "site"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


def _article(site: Path, page: Path) -> _Article:
    parser = _Article()
    parser.feed((site / _url_of(page)).read_text(encoding="utf-8"))
    return parser


def _ids(pages: list[Path]) -> list[str]:
    return [str(p.relative_to(DOCS)) for p in pages]


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=_ids(PAGES))
def test_every_list_item_of_the_source_is_a_list_item_on_the_page(site: Path, page: Path) -> None:
    article = _article(site, page)
    rendered = [_words("".join(item)) for item in article.items]
    collapsed = [item for item in source_items(_page_text(page)) if not any(r.startswith(item) for r in rendered)]
    assert not collapsed, f"{page.relative_to(DOCS)}: items rendered as running text (a blank line missing before the list?): {collapsed}"


def _results_plots() -> list[Path]:
    return sorted(p for p in RESULTS.rglob("*.png") if "runs" not in p.relative_to(RESULTS).parts)


@pytest.mark.slow
def test_every_results_plot_is_shown_by_the_page_that_includes_its_results(site: Path) -> None:
    expected: dict[Path, set[Path]] = {}
    for page in PAGES:
        for included in re.findall(r'--8<-- "benchmarks/results/([^":]+)\.md', page.read_text(encoding="utf-8")):
            stem = RESULTS / included
            expected.setdefault(page, set()).update(p for p in _results_plots()
                                                    if p.parent == stem.parent and p.name.startswith(stem.name))
    shown: set[Path] = set()
    for page in PAGES:
        html = site / _url_of(page)
        images = {(html.parent / src).resolve() for src in _article(site, page).images}
        for image in images:
            assert image.is_file(), f"{page.relative_to(DOCS)}: <img> of a missing file {image}"
        published = {(site / "results" / p.relative_to(RESULTS)).resolve(): p for p in _results_plots()}
        on_page = {published[i] for i in images if i in published}
        missing = expected.get(page, set()) - on_page
        assert not missing, f"{page.relative_to(DOCS)} includes its results but not their plots: {sorted(map(str, missing))}"
        shown |= on_page
    assert shown == set(_results_plots()), f"plots on no page: {sorted(map(str, set(_results_plots()) - shown))}"
    assert len(shown) >= 7  # the evidence (2), sparse (2) and earlier studies' (3) plots


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=_ids(PAGES))
def test_no_page_speaks_in_internal_terms(site: Path, page: Path) -> None:
    text = _words("".join(_article(site, page).text))
    found = {what: m.group(0) for what, rx in INTERNAL.items() if (m := rx.search(text))}
    assert not found, f"{page.relative_to(DOCS)}: internal wording {found}"


AGENT_PAGES = {"integrations/sac.md": ("integrations.sac_ace", "SACConfig"),
               "integrations/td3.md": ("integrations.td3_ace", "TD3Config"),
               "integrations/redq.md": ("integrations.redq_ace", "REDQConfig"),
               "integrations/bac.md": ("integrations.bac_ace", "BACConfig"),
               "integrations/cql.md": ("integrations.cql_ace", "CQLConfig"),
               "integrations/drm.md": ("integrations.drm_ace", "DrMConfig")}


@pytest.mark.slow
def test_the_home_page_shows_the_evidence_and_the_speeds(site: Path) -> None:
    from tests.test_docs import _hooks, _numbers

    hooks = _hooks()
    article = _article(site, DOCS / "index.md")
    text = _words("".join(article.text))
    evidence = plain(hooks.readme_part("evidence"))
    assert "P(ACE > SAC)" in text
    for number in _numbers(evidence)[:20]:  # the study's numbers, as the README states them
        assert number in text, number
    items = [_words("".join(item)) for item in article.items]
    assert sum("IQM" in item for item in items) >= 2  # the block's bullets (one per task) are a list
    for line in hooks.speed_table("home").splitlines()[2:]:
        for cell in [c.strip() for c in line.strip("|").split("|")][2:4]:
            assert f" {cell} " in f" {text} ", cell
    assert "<!--" not in text


@pytest.mark.slow
@pytest.mark.parametrize("page", sorted(AGENT_PAGES))
def test_agent_pages_have_a_flags_table_not_the_config_source(site: Path, page: str) -> None:
    import importlib

    from integrations.common.config import build_parser

    module, name = AGENT_PAGES[page]
    parser = build_parser(getattr(importlib.import_module(module), name))
    flags = {opt for action in parser._actions for opt in action.option_strings
             if opt.startswith("--") and opt != "--help" and not opt.startswith("--no-")}
    text = _words("".join(_article(site, DOCS / page).text))
    missing = sorted(f for f in flags if f"{f} " not in text and f"--[no-]{f[2:]} " not in text)
    assert not missing, f"{page}: flags missing from its table: {missing}"
    assert len(flags) >= 15
    assert "flag(" not in text  # the config class's raw source (its flag(...) calls) is not on the page


def test_the_checks_catch_what_they_are_for() -> None:
    # a list without its blank line is one paragraph: no <li>, so the item is reported
    parser = _Article()
    parser.feed("<article><p>Rules:\n- <strong>one</strong> rule</p><ul><li>two</li></ul></article>")
    rendered = [_words("".join(item)) for item in parser.items]
    assert rendered == ["two"]
    assert [i for i in source_items("Rules:\n- **one** rule\n\n- two\n") if not any(r.startswith(i) for r in rendered)] == ["one rule"]
    # navigation outside the article does not count, images inside it do
    parser = _Article()
    parser.feed('<nav><li>menu</li></nav><article><img src="../a.png"></article>')
    assert parser.items == [] and parser.images == ["../a.png"]
    for text in ("Sparse study (issue 14)", "measured on this 2-core machine", "in this round",
                 "Status (2026-12-16 17:40 UTC): done"):
        assert any(rx.search(text) for rx in INTERNAL.values()), text
    assert not any(rx.search("runs on one machine or a cluster") for rx in INTERNAL.values())
