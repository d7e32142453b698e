"""Copy a study's per-run logs (CSV and config.json, nothing else) into the repository.

A long study writes its runs outside the work tree (checkpoints and replay buffers must not
be committed); this copies what a report is rebuilt from, ``eval.csv``, ``train.csv``,
``episodes.csv``, ``fits.csv``, ``resets.csv`` and ``config.json`` of every
``<env>/<algo>/seed_<k>/`` folder, so that they can be committed as the study goes:

    python benchmarks/sync_run_logs.py /work/studies/pilot_long benchmarks/results/evidence/pilot_long/runs
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

#: What a run folder keeps that a report reads: small text files only.
LOG_FILES = ("eval.csv", "train.csv", "episodes.csv", "fits.csv", "resets.csv", "config.json")


def sync(src: Path, dst: Path) -> list[Path]:
    """Copy :data:`LOG_FILES` of every run under ``src`` to the same relative place under
    ``dst``; returns the files copied (unchanged ones are copied again: they are small)."""
    if not src.is_dir():
        raise FileNotFoundError(f"no study folder {src}")
    copied = []
    for eval_csv in sorted(src.rglob("eval.csv")):
        run = eval_csv.parent
        for name in LOG_FILES:
            if (run / name).is_file():
                target = dst / run.relative_to(src) / name
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(run / name, target)
                copied.append(target)
    return copied


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path, help="the study's --out folder")
    p.add_argument("dst", type=Path, help="the folder in the repository")
    args = p.parse_args()
    print(f"copied {len(sync(args.src, args.dst))} files to {args.dst}")


if __name__ == "__main__":
    main()
