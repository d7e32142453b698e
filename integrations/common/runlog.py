"""Run logging: CSV files (one per stream) and TensorBoard, resumable."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["RunLogger", "read_csv"]


def read_csv(path: str | os.PathLike[str]) -> list[dict[str, float]]:
    """Rows of a CSV written by :class:`RunLogger`, values as floats (empty -> nan)."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return [{k: (float(v) if v not in ("", None) else math.nan) for k, v in row.items()} for row in csv.DictReader(fh)]


def _complete_rows(path: Path) -> list[dict[str, float]]:
    """Like :func:`read_csv`, without rows that lack fields: the torn last line of a process
    killed while appending (its step would be a prefix of the real one, e.g. ``35`` of ``350``)."""
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return [{k: (float(v) if v != "" else math.nan) for k, v in row.items()} for row in reader
                if None not in row and None not in row.values()]


class RunLogger:
    """Writes ``<out>/<stream>.csv`` and TensorBoard scalars under ``<out>/tb``.

    Args:
        out_dir: run directory.
        resume_step: when resuming, rows logged after this step (after the checkpoint the
            run restarts from) are dropped, so the files read as one uninterrupted run; so is
            a torn last row (a process killed while appending it). Files are rewritten
            atomically.
        tensorboard: also write TensorBoard events (needs the ``tensorboard`` package).
    """

    def __init__(self, out_dir: str | os.PathLike[str], resume_step: int | None = None, tensorboard: bool = True) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._columns: dict[str, list[str]] = {}
        if resume_step is not None:
            for path in self.out_dir.glob("*.csv"):
                rows = [r for r in _complete_rows(path) if r.get("step", 0) <= resume_step]
                cols = list(rows[0].keys()) if rows else []
                self._rewrite(path, cols, rows)
                if cols:
                    self._columns[path.stem] = cols
        elif any(self.out_dir.glob("*.csv")):
            for path in self.out_dir.glob("*.csv"):
                path.unlink()
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # pragma: no cover - tensorboard is an optional extra
                self.writer = None
            else:
                self.writer = SummaryWriter(str(self.out_dir / "tb"), purge_step=resume_step)

    @staticmethod
    def _rewrite(path: Path, cols: list[str], rows: list[dict[str, float]]) -> None:
        """Replace ``path`` atomically (a kill while rewriting must not lose the rows)."""
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as fh:
            if cols:
                writer = csv.DictWriter(fh, fieldnames=cols)
                writer.writeheader()
                writer.writerows(rows)
        os.replace(tmp, path)

    def log(self, stream: str, step: int, values: Mapping[str, Any]) -> None:
        """Append one row ``{step, **values}`` to ``<stream>.csv`` and to TensorBoard."""
        row = {"step": step, **{k: float(v) for k, v in values.items()}}
        path = self.out_dir / f"{stream}.csv"
        cols = self._columns.get(stream)
        if cols is None or any(k not in cols for k in row):
            old = read_csv(path) if cols is not None else []
            cols = list(dict.fromkeys([*(cols or []), *row.keys()]))
            self._rewrite(path, cols, old)  # new columns: rewrite the header once
            self._columns[stream] = cols
        with open(path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=cols).writerow(row)
        if self.writer is not None:
            for k, v in row.items():
                if k != "step" and math.isfinite(v):
                    self.writer.add_scalar(f"{stream}/{k}", v, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
