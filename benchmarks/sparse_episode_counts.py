"""Training-episode counts of a sparse-reward study: what the causal estimator had to work with.

    python benchmarks/sparse_episode_counts.py benchmarks/results/sparse/runs \
        --out benchmarks/results/sparse/episode_counts.md

For each (task, arm): seeds, training episodes, successful ones, successful ones of length 1
(the episode's first step already succeeded: the reset placed the object inside the goal's
tolerance, so no action caused it), the causal fits by outcome (the last ``train.csv`` row's
``causal/uniform_fits`` and ``causal/skipped_fits``, summed over seeds), the largest
``|w_i - 1|`` of any logged causal weight, and, for each pair of arms given with ``--same``,
the seeds whose episode logs (step, return, length, success of every training episode) are
identical: equal outcomes, not necessarily equal trajectories. The study report
(``integrations.analysis.report``) scores evaluations; this reads the training logs.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Sequence
from pathlib import Path


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _last_float(rows: list[dict[str, str]], key: str) -> float:
    """The last finite value of column ``key`` (nan when the column is absent or empty)."""
    for row in reversed(rows):
        try:
            value = float(row.get(key) or "nan")
        except ValueError:
            continue
        if math.isfinite(value):
            return value
    return math.nan


def arm_counts(arm: Path) -> dict[str, float]:
    """Counts over every ``seed_*`` run folder of one arm (``<runs>/<task>/<arm>``).

    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp()) / "task" / "ace" / "seed_0"; d.mkdir(parents=True)
    >>> _ = (d / "episodes.csv").write_text("step,return,length,success\\n1,1.0,1.0,1.0\\n51,0.0,50.0,0.0\\n"
    ...                                     "80,1.0,29.0,1.0\\n")
    >>> _ = (d / "train.csv").write_text("step,causal/uniform_fits,causal/skipped_fits\\n60,1.0,0.0\\n90,2.0,1.0\\n")
    >>> arm_counts(d.parent)
    {'seeds': 1, 'episodes': 3, 'successes': 2, 'length_1_successes': 1, 'uniform_fits': 2.0, 'skipped_fits': 1.0, \
'max_w_dev': nan}
    """
    out = {"seeds": 0, "episodes": 0, "successes": 0, "length_1_successes": 0, "uniform_fits": 0.0,
           "skipped_fits": 0.0}
    deviations: list[float] = []  # |w_i - 1| of every logged weight of every seed
    for run in sorted(arm.glob("seed_*")):
        episodes = _rows(run / "episodes.csv")
        out["seeds"] += 1
        out["episodes"] += len(episodes)
        wins = [e for e in episodes if float(e["success"]) > 0]
        out["successes"] += len(wins)
        out["length_1_successes"] += sum(float(e["length"]) == 1 for e in wins)
        train = _rows(run / "train.csv") if (run / "train.csv").is_file() else []
        deviations += [abs(float(v) - 1.0) for row in train for k, v in row.items()
                       if k.startswith("causal_weight_") and v not in ("", None)]
        for key in ("uniform_fits", "skipped_fits"):
            value = _last_float(train, f"causal/{key}")
            out[key] = out[key] + value if math.isfinite(value) else math.nan
    out["max_w_dev"] = max(deviations) if deviations else math.nan
    return out


def identical_seeds(a: Path, b: Path) -> tuple[int, int]:
    """(seeds whose ``episodes.csv`` are equal row for row, seeds both arms have)."""
    seeds = sorted({p.name for p in a.glob("seed_*")} & {p.name for p in b.glob("seed_*")})
    same = sum(_rows(a / s / "episodes.csv") == _rows(b / s / "episodes.csv") for s in seeds)
    return same, len(seeds)


def _dev(x: float) -> str:
    return "–" if math.isnan(x) else f"{x:.4f}"


def main(argv: Sequence[str] | None = None) -> str:
    """Write and return the markdown table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, help="<runs>/<task>/<arm>/seed_<k>/ folders with episodes.csv, train.csv")
    p.add_argument("--out", type=Path, default=None, help="markdown file to write (default: print only)")
    p.add_argument("--same", nargs="*", default=[], metavar="A:B",
                   help="arm pairs whose episode logs are compared seed for seed")
    args = p.parse_args(argv)
    lines = ["| task | arm | seeds | training episodes | successes | of which length 1 | successes after step 1 "
             "| causal fits uniform | causal fits skipped | largest \\|w_i - 1\\| |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    same_lines = []
    for task in sorted(p for p in args.runs.iterdir() if p.is_dir()):
        for arm in sorted(p for p in task.iterdir() if p.is_dir()):
            c = arm_counts(arm)
            fits = [("–" if math.isnan(c[k]) or "ace" not in arm.name else f"{c[k]:.0f}")
                    for k in ("uniform_fits", "skipped_fits")]
            lines.append(f"| {task.name} | {arm.name} | {c['seeds']} | {c['episodes']:,} | {c['successes']} | "
                         f"{c['length_1_successes']} | {c['successes'] - c['length_1_successes']} | "
                         f"{fits[0]} | {fits[1]} | {_dev(c.get('max_w_dev', math.nan))} |")
        for pair in args.same:
            a, _, b = pair.partition(":")
            if (task / a).is_dir() and (task / b).is_dir():
                same, n = identical_seeds(task / a, task / b)
                same_lines.append(f"- {task.name}: `{a}` and `{b}` episode logs identical in {same} of {n} seeds")
    text = "\n".join(["# Training episodes of the sparse study: what the causal estimator saw", "",
                      f"`python benchmarks/sparse_episode_counts.py {args.runs} --out {args.out} --same "
                      f"{' '.join(args.same)}`", "", *lines, "", *same_lines]) + "\n"
    if args.out is not None:
        args.out.write_text(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
