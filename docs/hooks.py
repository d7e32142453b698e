"""MkDocs hooks of the site (``mkdocs.yml``: ``hooks``): what a page cannot do by itself.

* ``<!-- flags: integrations.sac_ace:SACConfig -->`` in a page becomes that config class's
  flags table (:func:`integrations.common.config.flags_table_markdown`), so an agent page
  lists exactly the flags its ``--help`` has, with defaults, ranges and preset values.
* The committed plots of ``benchmarks/results/`` (outside ``docs/``) are published under
  ``results/`` (``benchmarks/results/sparse/sparse.png`` as ``results/sparse/sparse.png``),
  so the evidence and benchmark pages can embed them.
* ``<!-- readme: evidence -->`` becomes the README's generated Evidence block (between its
  ``<!-- evidence:start -->`` and ``<!-- evidence:end -->``, which
  ``benchmarks/evidence_report.py`` writes), its link to a study's report pointing at the
  site's page of that study.
* ``<!-- speed: NAME -->`` becomes a table of absolute speeds read from the committed
  ``benchmarks/results/*.json`` (:data:`SPEED_TABLES`; ``history``: :data:`HISTORY`): every
  number is one the results file's own table shows, with the file named in its row.
"""

from __future__ import annotations

import importlib
import json
import posixpath
import re
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
FLAGS = re.compile(r"^<!-- flags: ([\w.]+):(\w+) -->$", re.MULTILINE)
README_PART = re.compile(r"^<!-- readme: (\w+) -->$", re.MULTILINE)
SPEED = re.compile(r"^<!-- speed: (\w+) -->$", re.MULTILINE)


def flags_tables(markdown: str) -> str:
    """``markdown`` with each ``<!-- flags: module:Class -->`` line replaced by the table."""
    from integrations.common.config import flags_table_markdown

    def table(match: re.Match[str]) -> str:
        cls = getattr(importlib.import_module(match.group(1)), match.group(2))
        return flags_table_markdown(cls)

    return FLAGS.sub(table, markdown)


def readme_part(name: str, page_uri: str = "index.md") -> str:
    """The README's generated block ``name`` (``<!-- name:start -->`` ... ``<!-- name:end -->``)
    for the page ``page_uri``: a link to ``benchmarks/results/evidence/<study>/report.md``
    points at the site's page ``evidence/<study>.md`` instead (relative to ``page_uri``).

    Example:
        >>> block = readme_part("evidence")
        >>> "P(ACE > SAC)" in block and "](evidence/long.md)" in block
        True
    """
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    if start not in readme or end not in readme:
        raise ValueError(f"README.md has no block {start} ... {end}")
    block = readme.split(start, 1)[1].split(end, 1)[0].strip()

    def to_page(match: re.Match[str]) -> str:
        study = match.group(1)
        if not (ROOT / "docs" / "evidence" / f"{study}.md").is_file():
            return match.group(0)  # left as it is: the strict build reports the broken link
        rel = posixpath.relpath(f"evidence/{study}.md", posixpath.dirname(page_uri) or ".")
        return f"]({rel})"

    return re.sub(r"\]\(benchmarks/results/evidence/([\w-]+)/report\.md\)", to_page, block)


# -- absolute speeds, from the committed results ------------------------------------------------

def _results(name: str) -> Any:
    return json.loads((RESULTS / f"{name}.json").read_text(encoding="utf-8"))


def _update(name: str, variant: str, size: str) -> float:
    """The median updates/s of ``variant`` at ``size`` in ``bench_update.py``'s ``name``.json."""
    (row,) = [s for s in _results(name)["sizes"] if s["size"] == size]
    return float(row["median_ups"][variant])


def _population(name: str, size: str, members: int) -> float:
    """The median steady seed-steps/s of ``--population members`` at ``size`` in ``bench_population.py``'s json."""
    (row,) = [r for r in _results(name)["rows"] if r["size"] == size and r["P"] == members and "new_steady" in r]
    return float(statistics.median(row["new_steady"]))


def _together(members: int) -> float:
    (row,) = [r for r in _results("evaluation")["rows"] if r["P"] == members]
    return float(row["together_seed_steps_per_s"])


def _sb3_steps(model: str) -> float:
    return float(_results("sb3")["throughput"]["median_steps_per_s"][model])


def _cpu(name: str) -> str:
    """The CPU and the day a results file was measured on, as the file records them."""
    data = _results(name)
    machine = data.get("machine") if isinstance(data.get("machine"), dict) else {}
    meta = data.get("meta", {})
    cpu = machine.get("cpu") or data.get("cpu") or meta.get("cpu") or str(data.get("machine", ""))
    date = machine.get("date") or data.get("date") or meta.get("started") or ""
    cpu = cpu.split(",")[0].replace("(R)", "").strip()
    if cpu == "x86_64":
        cpu = "x86_64, model not recorded"
    return f"{cpu}, {date[:10]}" if date else f"{cpu}, date not recorded"


#: One row: what is timed, its unit, the value at 64x2 networks / batch 128 and at 256x2 / 256
#: (None: not measured), the results file, how many decimals the file shows.
Row = tuple[str, str, Callable[[], float] | None, Callable[[], float] | None, str, int]
SMALL, LARGE = "64x2/128", "256x2/256"

def _updates(what: str, file: str, variant: str) -> Row:
    """A row of one update's rate in ``file``'s ``variant`` at both sizes."""
    return (what, "updates/s", lambda: _update(file, variant, SMALL), lambda: _update(file, variant, LARGE), file, 1)


def _training(what: str, unit: str, members: int) -> Row:
    """A row of a training run's rate with ``members`` seeds in one process at both sizes."""
    return (what, unit, lambda: _population("population", SMALL, members),
            lambda: _population("population", LARGE, members), "population", 0)


SPEED_ROWS: dict[str, Row] = {
    "sac": _updates("one SAC update, ace-plug (closed-form gradients, the default)", "update_speed", "today"),
    "sac-sb3": _updates("one SAC update, stable-baselines3 2.9.2, in the same run", "update_speed", "sb3"),
    "sac-compiled": _updates("one SAC update, ace-plug with `--compile on`", "update_speed_compile", "today-compiled"),
    "sac-eager": _updates("the same run without `--compile`", "update_speed_compile", "today"),
    "td3": _updates("one TD3 update, ace-plug", "update_speed_td3", "today"),
    "td3-sb3": _updates("one TD3 update, stable-baselines3, in the same run", "update_speed_td3", "sb3"),
    "bac": _updates("one BAC update, ace-plug", "update_speed_bac", "today"),
    "redq": _updates("one REDQ update (20 critic steps of 10 critics, one actor step), ace-plug", "update_speed_redq",
                     "today"),
    "run-1": _training("ACE training on HalfCheetah-v5, one seed (after the first update)", "env steps/s", 1),
    "run-8": _training("the same, 8 seeds in one process (`--population 8`)", "seed-steps/s", 8),
    "run-16": _training("the same, 16 seeds in one process (`--population 16`)", "seed-steps/s", 16),
    "eval-8": ("evaluation episodes of 8 seeds, played together", "seed-steps/s",
               lambda: _together(8), None, "evaluation", 0),
    "sb3-sac": ("training with stable-baselines3's `SAC` (HalfCheetah-v5)", "env steps/s",
                None, lambda: _sb3_steps("SAC"), "sb3", 1),
    "sb3-acesac": ("training with `ACESAC`, the same with ACE", "env steps/s",
                   None, lambda: _sb3_steps("ACESAC"), "sb3", 1),
}
#: The tables the pages show, by the name of their ``<!-- speed: NAME -->`` line.
SPEED_TABLES: dict[str, list[str]] = {
    "all": list(SPEED_ROWS),
    "home": ["sac", "sac-sb3", "run-1", "run-8"],
}


def speed_table(name: str, results_link: str | None = None) -> str:
    """The Markdown table ``name`` of :data:`SPEED_TABLES`, its numbers read from the results files.

    Example:
        >>> table = speed_table("home")
        >>> table.splitlines()[0]
        '| what is timed | unit | 64x2 networks, batch 128 | 256x2 networks, batch 256 | CPU, day | results file |'
        >>> len(table.splitlines())
        6
    """
    lines = ["| what is timed | unit | 64x2 networks, batch 128 | 256x2 networks, batch 256 | CPU, day | results file |",
             "|---|---|---:|---:|---|---|"]
    for key in SPEED_TABLES[name]:
        what, unit, small, large, results, decimals = SPEED_ROWS[key]
        cells = [f"{get():.{decimals}f}" if get is not None else "-" for get in (small, large)]
        lines.append(f"| {what} | {unit} | {cells[0]} | {cells[1]} | {_cpu(results)} | `{results}.md` |")
    return "\n".join(lines) + "\n"


#: The first measurements of the SAC update against stable-baselines3's (``bench_throughput.py``),
#: on older code: results file -> what the code was at the time.
HISTORY = {
    "throughput": "the first agent",
    "throughput_updates": "after removing a host synchronisation per update",
    "throughput_small": "the same code, at 64x2 networks and batch 64",
    "throughput_fused": "after fused Adam and a frozen critic in the actor's step",
}


def history_table() -> str:
    """The :data:`HISTORY` measurements as one table, read from their JSON files.

    Example:
        >>> history_table().splitlines()[2].split(" | ")[2:5]
        ['44.2', '44.8', '0.84x']
    """
    lines = ["| code measured | networks, batch | ace-plug (updates/s) | stable-baselines3 (updates/s) "
             "| ratio, median of rounds | rounds | load average at the start | results file |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for name, code in HISTORY.items():
        data = _results(name)
        (row,) = data["updates"]
        hidden, batch = row.get("hidden", 256), row.get("batch", 256)  # the script's defaults
        load = data["machine"]["load_average_at_start"][0]
        lines.append(f"| {code} | {hidden}x2, {batch} | {row['ours_ups_median']:.1f} | {row['sb3_ups_median']:.1f} "
                     f"| {row['ratio_median']:.2f}x | {row['rounds']} | {load:.2f} | `{name}.md` |")
    return "\n".join(lines) + "\n"


def _speed(name: str) -> str:
    return history_table() if name == "history" else speed_table(name)


def on_files(files: Files, config: Any) -> Files:
    """Publish every committed plot of ``benchmarks/results/`` (not the per-run ones) under ``results/``."""
    for png in sorted(RESULTS.rglob("*.png")):
        rel = png.relative_to(RESULTS)
        if "runs" in rel.parts:
            continue
        files.append(File.generated(config, f"results/{rel.as_posix()}", abs_src_path=str(png)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    """Expand the flags tables, README parts and speed tables of a page."""
    uri = page.file.src_uri
    markdown = README_PART.sub(lambda m: readme_part(m.group(1), uri), markdown)
    markdown = SPEED.sub(lambda m: _speed(m.group(1)), markdown)
    return flags_tables(markdown)
