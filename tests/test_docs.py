"""The documentation site: it builds strictly, and every code block on it runs.

Policy for the code blocks of the site's pages (``docs/**/*.md`` with their ``--8<--``
snippets expanded, exactly as pymdownx.snippets expands them for the build):

* a ``pycon`` block (or any block of ``>>>`` lines) is a doctest: this file runs every
  page's doctests;
* a ``python`` block must be the whole text of a file in ``examples/`` that a test runs
  (``tests/test_examples.py`` and ``tests/test_causal_example.py`` load them);
* a shell block may hold only the README's two commands (CI runs exactly those),
  ``export NAME=value`` lines, agent commands ``python integrations/<agent>.py ...`` (parsed
  by the agent's own parser, which refuses an unknown flag or an out-of-range value, and its
  ``--help`` shown) and study commands ``python -m integrations.study ...`` (run with
  ``--dry-run``, which checks the flags it passes to the agents);
* any other block fails :func:`test_every_code_block_on_the_site_is_checked`.

API pages render docstrings, whose examples pytest's ``--doctest-modules`` already runs.
"""

from __future__ import annotations

import contextlib
import doctest
import importlib
import importlib.util
import io
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

markdown = pytest.importorskip("markdown")
pytest.importorskip("pymdownx.snippets")

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# `python integrations/<script>.py`: the config class its main() parses.
AGENT_CONFIGS = {
    "sac_ace": "SACConfig",
    "td3_ace": "TD3Config",
    "redq_ace": "REDQConfig",
    "bac_ace": "BACConfig",
    "cql_ace": "CQLConfig",
    "drm_ace": "DrMConfig",
    "make_dataset": "MakeDatasetConfig",
}
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<lang>[\w+-]*)[^\n]*$")


def expand(text: str) -> str:
    """A page's source with its snippets included, as the build includes them (mkdocs.yml)."""
    md = markdown.Markdown(
        extensions=["pymdownx.snippets"],
        extension_configs={"pymdownx.snippets": {"base_path": [str(ROOT)], "check_paths": True}},
    )
    return "\n".join(md.preprocessors["snippet"].run(text.split("\n")))


@dataclass(frozen=True)
class Block:
    lang: str
    text: str
    where: str


def fenced_blocks(text: str, where: str) -> list[Block]:
    """Every fenced code block of ``text`` (backtick or tilde fences, any indentation)."""
    blocks: list[Block] = []
    lines = text.split("\n")
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m is None:
            i += 1
            continue
        indent, fence = m["indent"], m["fence"]
        close = re.compile(rf"^{re.escape(indent)}{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$")
        j = i + 1
        while j < len(lines) and not close.match(lines[j]):
            j += 1
        body = "\n".join(line[len(indent):] if line.startswith(indent) else line for line in lines[i + 1:j])
        blocks.append(Block(m["lang"].lower(), body, f"{where}:{i + 1}"))
        i = j + 1
    return blocks


def executed_examples() -> dict[str, str]:
    """``examples/*.py`` files some test loads and runs, by name -> their text."""
    names: set[str] = set()
    for test in (ROOT / "tests").glob("test_*.py"):
        if test.name == Path(__file__).name:
            continue
        src = test.read_text(encoding="utf-8")
        names |= {a or b for a, b in re.findall(r'_load\("(\w+)"\)|"(\w+)\.py"', src)}
    return {p.stem: p.read_text(encoding="utf-8") for p in (ROOT / "examples").glob("*.py") if p.stem in names}


def readme_commands() -> set[str]:
    """The README's two commands (the bash block of its install section, which CI runs)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("[start:install]", 1)[1].split("[end:install]", 1)[0]
    (block,) = [b for b in fenced_blocks(section, "README.md") if b.lang == "bash"]
    return {line for line in commands(block.text)}


def commands(shell: str) -> list[str]:
    """The commands of a shell block: continuation lines joined, comments and blanks dropped."""
    joined = re.sub(r"\\\n\s*", " ", shell)
    return [line.strip() for line in joined.split("\n") if line.strip() and not line.strip().startswith("#")]


def check_command(command: str, allowed: set[str]) -> str:
    """Check one documented shell command; returns what was checked, raises AssertionError if unchecked."""
    if command in allowed:
        return "the README's commands (CI runs them)"
    argv = shlex.split(command, comments=True)
    if argv[0] == "export" and len(argv) == 2 and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S+", argv[1]):
        return "an environment variable"
    if argv[:3] == ["python", "-m", "integrations.study"]:
        from integrations import study

        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            rc = study.main([*argv[3:], "--dry-run"])
        planned = out.getvalue().splitlines()
        assert rc == 0 and planned, f"{command!r}: --dry-run exit status {rc}, {len(planned)} runs"
        assert all("integrations." in line for line in planned)
        return f"study --dry-run ({len(planned)} runs)"
    m = re.fullmatch(r"integrations/(\w+)\.py", argv[1]) if argv[0] == "python" and len(argv) > 1 else None
    assert m is not None, f"unchecked shell command on the site: {command!r}"
    script = m.group(1)
    assert script in AGENT_CONFIGS, f"{command!r}: no parser known for integrations/{script}.py"
    from integrations.common.config import parse_config

    cls = getattr(importlib.import_module(f"integrations.{script}"), AGENT_CONFIGS[script])
    cfg = parse_config(cls, argv[2:])
    if "--env" in argv:
        assert cfg.env == argv[argv.index("--env") + 1]
    with contextlib.redirect_stdout(io.StringIO()) as text, pytest.raises(SystemExit) as exit_:
        parse_config(cls, ["--help"])
    assert exit_.value.code == 0 and "--env" in text.getvalue()
    return f"parsed by {AGENT_CONFIGS[script]}"


def check_block(block: Block, examples: dict[str, str], allowed: set[str]) -> str:
    """Why ``block`` is checked; raises AssertionError for a block nothing runs."""
    if block.lang == "pycon" or block.text.lstrip().startswith(">>>"):
        examples_found = doctest.DocTestParser().get_examples(block.text)
        assert examples_found, f"{block.where}: a pycon block without a doctest"
        return "doctest"
    if block.lang in ("python", "py"):
        for name, source in examples.items():
            if block.text.strip() == source.strip():
                return f"examples/{name}.py, run by the tests"
        raise AssertionError(f"{block.where}: a python block that is neither a doctest nor an executed example")
    if block.lang in ("bash", "sh", "shell", "console"):
        found = commands(block.text)
        assert found, f"{block.where}: an empty shell block"
        return "; ".join(check_command(c, allowed) for c in found)
    raise AssertionError(f"{block.where}: a code block of language {block.lang or '(none)'!r} that nothing runs")


def _page_text(page: Path) -> str:
    return expand(page.read_text(encoding="utf-8"))


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(DOCS)) for p in PAGES])
def test_every_code_block_on_the_site_is_checked(page: Path) -> None:
    examples, allowed = executed_examples(), readme_commands()
    for block in fenced_blocks(_page_text(page), str(page.relative_to(ROOT))):
        check_block(block, examples, allowed)


DOCTEST_PAGES = [p for p in PAGES if ">>>" in _page_text(p)]
SLOW_DOCTEST_PAGES = {"integrations/sb3.md"}  # builds and trains an SB3 model


@pytest.mark.parametrize("page", [
    pytest.param(p, id=str(p.relative_to(DOCS)),
                 marks=[pytest.mark.slow] if str(p.relative_to(DOCS)) in SLOW_DOCTEST_PAGES else [])
    for p in DOCTEST_PAGES
])
def test_doctests_of_the_page_pass(page: Path) -> None:
    name = str(page.relative_to(ROOT))
    test = doctest.DocTestParser().get_doctest(_page_text(page), {}, name, name, 0)
    out = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test, out=out.write)
    assert test.examples
    assert runner.failures == 0, out.getvalue()


def test_pages_with_doctests_are_the_ones_expected() -> None:
    # A page's doctests must not vanish silently (a broken snippet, a renamed fence).
    names = {str(p.relative_to(DOCS)) for p in DOCTEST_PAGES}
    assert {"ace-in-your-loop.md", "integrations/sac.md", "integrations/sb3.md"} <= names


@pytest.mark.parametrize("block, reason", [
    (Block("text", "some output", "x.md:1"), "language 'text'"),
    (Block("", "plain", "x.md:1"), "language '(none)'"),
    (Block("python", "import ace_plug\nace_plug.ACE(2)", "x.md:1"), "neither a doctest"),
    (Block("bash", "ray start --head", "x.md:1"), "unchecked shell command"),
    (Block("bash", "python benchmarks/bench_sb3.py", "x.md:1"), "unchecked shell command"),
    (Block("bash", "python integrations/unknown_agent.py --env X", "x.md:1"), "no parser known"),
])
def test_the_policy_refuses_an_unchecked_block(block: Block, reason: str) -> None:
    with pytest.raises(AssertionError, match=re.escape(reason)):
        check_block(block, executed_examples(), readme_commands())


def test_an_agent_command_with_a_wrong_flag_fails() -> None:
    with pytest.raises(SystemExit) as exit_, contextlib.redirect_stderr(io.StringIO()) as err:
        check_block(Block("bash", "python integrations/sac_ace.py --env Hopper-v5 --batch-size 0", "x.md:1"),
                    executed_examples(), readme_commands())
    assert exit_.value.code == 2 and "--batch-size must be >= 1, got 0" in err.getvalue()


def test_fenced_blocks_finds_indented_and_tilde_fences() -> None:
    text = "a\n```bash\necho 1\n```\n\n    ~~~~pycon\n    >>> 1 + 1\n    2\n    ~~~~\n"
    blocks = fenced_blocks(text, "t.md")
    assert [(b.lang, b.text, b.where) for b in blocks] == [
        ("bash", "echo 1", "t.md:2"), ("pycon", ">>> 1 + 1\n2", "t.md:6"),
    ]


def test_the_readme_commands_and_examples_are_found() -> None:
    found = readme_commands()
    assert len(found) == 2 and all(c.startswith("python3 -m venv .venv") for c in found)
    assert {"custom_loop", "cleanrl_sac_ace", "soft_reset_loop"} <= set(executed_examples())


def test_every_test_the_guarantees_page_names_exists() -> None:
    text = _page_text(DOCS / "guarantees.md")
    sources = {p.name: p.read_text(encoding="utf-8") for p in (ROOT / "tests").glob("test_*.py")}
    defined = {name for src in sources.values() for name in re.findall(r"^\s*(?:class|def) (\w+)", src, re.M)}
    files = set(re.findall(r"tests/(test_\w+\.py)", text))
    names = set(re.findall(r"`(?:tests/test_\w+\.py::)?((?:Test|test_)\w+)`", text))
    names |= set(re.findall(r"tests/test_\w+\.py::(\w+)", text))
    assert len(files) >= 8 and len(names) >= 20
    assert files <= set(sources), files - set(sources)
    assert names <= defined, sorted(names - defined)


@pytest.mark.slow
def test_the_site_builds_strictly(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path / "site"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    api = (site / "api" / "ace_plug" / "index.html").read_text(encoding="utf-8")
    for name in ("ACE", "CausalWeights", "CausalWeightTracker", "causal_log_prob", "causal_noise_std",
                 "soft_reset", "DormancyGuidedReset"):
        assert f'id="ace_plug.{name}"' in api, name
    assert ":class:`" not in api and ":func:`" not in api  # Sphinx roles became links
    assert "__getstate__" not in api and 'id="ace_plug._' not in api  # no protocol methods, no private names
    # The evidence page's numbers are the committed report's, included (not typed).
    report = (ROOT / "benchmarks/results/evidence/halfcheetah/evidence.md").read_text(encoding="utf-8")
    row = next(line for line in report.splitlines() if line.startswith("| ace | sac |"))
    page = (site / "evidence" / "halfcheetah" / "index.html").read_text(encoding="utf-8")
    for cell in [c.strip() for c in row.strip("|").split("|")][-2:]:
        assert cell in page, cell
    assert "--8&lt;--" not in page and "--8<--" not in page
    # So are the powered study's: its page includes the report benchmarks/evidence_report.py generates.
    report = (ROOT / "benchmarks/results/evidence/long/report.md").read_text(encoding="utf-8")
    page = (site / "evidence" / "long" / "index.html").read_text(encoding="utf-8")
    rows = [line for line in report.splitlines() if line.startswith("| HalfCheetah-v5 |")]
    assert len(rows) >= 3  # the status table's rows at least
    for row in rows:
        for cell in [c.strip() for c in row.strip("|").split("|")]:
            assert cell in page, cell
    assert "--8&lt;--" not in page and "--8<--" not in page


def _site_extension():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("griffe_sphinx_roles", DOCS / "griffe_sphinx_roles.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_site_extension_turns_rst_tables_and_roles_into_markdown() -> None:
    griffe = pytest.importorskip("griffe")
    ext = _site_extension()
    table = "==  ====\nk   v\n==  ====\nx   1\n    2\ny   3\n==  ====\n"
    assert ext.rst_tables_to_markdown(table) == "| k | v |\n|---|---|\n| x | 1 2 |\n| y | 3 |\n"
    package = griffe.load("ace_plug", search_paths=[str(ROOT)], resolve_aliases=False)
    ace = package["ace"]["ACE"]
    out = ext._rewrite(ace, "see :func:`causal_log_prob`, :class:`~ace_plug.causal.CausalWeights`, "
                            ":meth:`progress` and :func:`no_such_name`.\n\nExample:\n    >>> 1\n    1\n\nlist::\n")
    assert '<autoref identifier="ace_plug.ace.causal_log_prob" optional><code>causal_log_prob</code></autoref>' in out
    assert '<autoref identifier="ace_plug.causal.CausalWeights" optional><code>CausalWeights</code></autoref>' in out
    assert '<autoref identifier="ace_plug.ace.ACE.progress" optional><code>progress</code></autoref>' in out
    assert "<code>no_such_name</code>" in out and 'identifier="no_such_name"' not in out  # plain code, no link
    assert "\nExamples:\n" in out and out.endswith("list:\n")


# -- what a reader can check: no internal issue numbers, numbers with their source ----------------

#: "issue 28", "issues 16 and 28", "Issue #5": the project's tracker, which a reader cannot see.
ISSUE_NUMBER = re.compile(r"\bissues?\s+#?\d+", re.IGNORECASE)
RESULTS = ROOT / "benchmarks" / "results"


def user_facing_texts() -> dict[str, str]:
    """What a user reads, by file: the site's pages with their snippets (README parts, results
    files) included, the README, the changelog, the comments of ``pyproject.toml``, the
    benchmarks' README and every results file's text (``benchmarks/results/**/*.md`` but the
    per-run logs)."""
    texts = {str(p.relative_to(ROOT)): _page_text(p) for p in PAGES}
    for name in ("README.md", "CHANGELOG.md", "benchmarks/README.md"):
        texts[name] = (ROOT / name).read_text(encoding="utf-8")
    for path in sorted(RESULTS.rglob("*.md")):
        if "runs" not in path.relative_to(RESULTS).parts:
            texts[str(path.relative_to(ROOT))] = path.read_text(encoding="utf-8")
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8").splitlines()
    texts["pyproject.toml (comments)"] = "\n".join(line[line.index("#"):] for line in pyproject if "#" in line)
    return texts


def test_no_issue_numbers_in_what_users_read() -> None:
    texts = user_facing_texts()
    assert len(texts) > 60 and "CHANGELOG.md" in texts and "benchmarks/results/update_speed.md" in texts
    found = {name: sorted({m.group(0) for m in ISSUE_NUMBER.finditer(text)})
             for name, text in texts.items() if ISSUE_NUMBER.search(text)}
    assert not found, f"issue numbers a reader cannot look up: {found}"


def test_the_issue_number_check_catches_them() -> None:
    for text in ("Added (issue 28: compiled updates)", "issues 16 and 28", "see Issue #5", "issue\n31"):
        assert ISSUE_NUMBER.search(text), text
    for text in ("a known issue", "issues of the study", "issue-free 28 runs"):
        assert not ISSUE_NUMBER.search(text), text


NUMBER = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?")


def _numbers(text: str) -> list[str]:
    """The numbers written in ``text`` (``10,000``, ``0.34``, ``1.62``), without units or signs."""
    return [n.rstrip(",") for n in NUMBER.findall(text)]


def _in(number: str, text: str) -> bool:
    return re.search(rf"(?<![\d.]){re.escape(number)}(?![\d])", text) is not None


def _table_rows(markdown: str, heading: str) -> list[list[str]]:
    """The body rows of the first table under ``heading`` (a ``## `` line), as lists of cells."""
    section = markdown.split(f"\n{heading}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in row.strip("|").split("|")] for row in rows[2:]]


def test_every_number_of_the_benchmark_summary_is_in_its_results_file() -> None:
    rows = _table_rows((DOCS / "benchmarks" / "index.md").read_text(encoding="utf-8"), "## In short")
    assert len(rows) >= 12
    for question, answer, files in rows:
        names = re.findall(r"`([\w.]+\.md)`", files)
        assert names, f"{question!r}: no results file named"
        text = "\n".join((RESULTS / name).read_text(encoding="utf-8") for name in names)
        missing = [n for n in _numbers(answer) if not _in(n, text)]
        assert not missing, f"{question!r}: {missing} are in none of {names}"


def test_the_summary_check_catches_a_typed_number() -> None:
    text = (RESULTS / "update_speed.md").read_text(encoding="utf-8")
    assert _numbers("0.41 of its speed at 64x2 / batch 128, 10,000 steps") == ["0.41", "64", "128", "10,000"]
    assert _in("0.41", text) and _in("419.2", text)
    assert not _in("0.42", text) and not _in("419.3", text) and not _in("19.2", "419.2")


def _hooks():  # type: ignore[no-untyped-def]
    pytest.importorskip("mkdocs")
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_speed_tables_show_the_results_files_numbers() -> None:
    hooks = _hooks()
    tables = {"all": hooks.speed_table("all"), "home": hooks.speed_table("home"), "history": hooks.history_table()}
    assert len(tables["all"].splitlines()) == 2 + len(hooks.SPEED_ROWS) >= 14
    checked = 0
    for name, table in tables.items():
        for line in table.splitlines()[2:]:
            cells = [cell.strip() for cell in line.strip("|").split("|")]
            (results,) = re.findall(r"`(\w+\.md)`", cells[-1])
            text = (RESULTS / results).read_text(encoding="utf-8")
            values = [c for c in cells[2:-2] if re.fullmatch(r"\d+(?:\.\d+)?x?", c)]
            assert values, f"{name}: no number in {line}"
            for value in values:
                assert _in(value.rstrip("x"), text), f"{name}: {value} is not in {results}: {line}"
                checked += 1
    assert checked >= 40
    # the numbers themselves: SAC's update at 64x2 / batch 128 and at 256x2 / batch 256
    assert "| 419.2 | 61.8 | AMD EPYC, 2026-12-23 | `update_speed.md` |" in tables["home"]
    result = doctest.testmod(hooks)  # the hooks' own examples
    assert result.attempted >= 5 and result.failed == 0, result


def test_the_home_page_takes_the_readme_evidence_block() -> None:
    hooks = _hooks()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = readme.split("<!-- evidence:start -->", 1)[1].split("<!-- evidence:end -->", 1)[0].strip()
    shown = hooks.readme_part("evidence", "index.md")
    assert "](benchmarks/results/evidence/long/report.md)" in block
    assert shown == block.replace("](benchmarks/results/evidence/long/report.md)", "](evidence/long.md)")
    assert hooks.readme_part("evidence", "benchmarks/index.md").count("](../evidence/long.md)") == 1
    assert "<!-- readme: evidence -->" in (DOCS / "index.md").read_text(encoding="utf-8")
    assert "<!-- speed: home -->" in (DOCS / "index.md").read_text(encoding="utf-8")
    with pytest.raises(ValueError, match="no block"):
        hooks.readme_part("no-such-block")
