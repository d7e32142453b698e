"""Copy a study's per-run logs (CSV and config.json, nothing else) into the repository.

A long study writes its runs outside the work tree (checkpoints and replay buffers must not
be committed); this copies what a report is rebuilt from, ``eval.csv``, ``train.csv``,
``episodes.csv``, ``fits.csv``, ``resets.csv`` and ``config.json`` of every
``<env>/<algo>/seed_<k>/`` folder, so that they can be committed as the study goes:

    python benchmarks/sync_run_logs.py /work/studies/pilot_long benchmarks/results/evidence/pilot_long/runs

``train.csv`` headers written by code before issue 31's one vocabulary of logged keys
(``integrations.common.agent.LOGGED_KEYS``) are renamed on the way (:data:`RENAMED_KEYS`),
so the reports read one set of names; ``--rename-only DIR`` renames the logs already in a
folder of the repository.
"""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

#: What a run folder keeps that a report reads: small text files only.
LOG_FILES = ("eval.csv", "train.csv", "episodes.csv", "fits.csv", "resets.csv", "config.json")


#: Logged keys of code before issue 31 -> today's (the names the reports read).
RENAMED_KEYS: dict[str, str] = {
    "dorm": "dormancy", "resets": "reset/count", "reset_eta": "reset/eta", "reset_dormancy": "reset/dormancy",
    "causal_fits": "causal/fits", "causal_skips": "causal/skipped_fits", "causal_failures": "causal/failures",
}


def rename_keys(train_csv: Path) -> bool:
    """Rename :data:`RENAMED_KEYS` in a ``train.csv`` header in place (a column whose new
    name is already there is dropped: the same number logged twice); True if it changed."""
    with train_csv.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return False
    header = rows[0]
    new = [RENAMED_KEYS.get(c, c) for c in header]
    keep = [i for i, c in enumerate(new) if c not in new[:i]]
    if new == header and len(keep) == len(header):
        return False
    with train_csv.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerows([[row[i] for i in keep if i < len(row)] for row in [new, *rows[1:]]])
    return True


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
                if name == "train.csv":
                    rename_keys(target)
                copied.append(target)
    return copied


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path, nargs="?", help="the study's --out folder")
    p.add_argument("dst", type=Path, nargs="?", help="the folder in the repository")
    p.add_argument("--rename-only", type=Path, help="rename the old logged keys of every train.csv under this folder")
    args = p.parse_args()
    if args.rename_only is not None:
        changed = [f for f in sorted(args.rename_only.rglob("train.csv")) if rename_keys(f)]
        print(f"renamed the keys of {len(changed)} train.csv files under {args.rename_only}")
        return
    if args.src is None or args.dst is None:
        p.error("give src and dst (or --rename-only DIR)")
    print(f"copied {len(sync(args.src, args.dst))} files to {args.dst}")


if __name__ == "__main__":
    main()
