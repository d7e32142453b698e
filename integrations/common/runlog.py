"""Run logging: CSV files (one per stream) and TensorBoard, resumable; optionally Weights & Biases.

Weights & Biases (``--wandb``, the ``wandb`` extra) is an extra sink of the same scalars:
every ``RunLogger.log(stream, step, values)`` is ``run.log({f"{stream}/{k}": v}, step=step)``
(non-finite values skipped, as for TensorBoard), see :class:`WandbSink`. It never stops
training: an error of ``wandb.init`` or of a later ``log`` prints a warning and the CSV and
TensorBoard logs go on. Only ``--wandb`` without the package installed is an error, at start.
"""

from __future__ import annotations

import csv
import json
import math
import netrc
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

__all__ = ["RunLogger", "read_csv", "WandbOptions", "WandbSink", "WANDB_MODES", "WANDB_ID_FILE",
           "resolve_wandb_mode", "wandb_names", "wandb_options"]

#: ``--wandb-mode`` values: ``auto`` (:func:`resolve_wandb_mode`), or wandb's own modes.
WANDB_MODES: tuple[str, ...] = ("auto", "online", "offline", "disabled")

#: The file in a run directory that holds its W&B run's id, so that ``--resume`` continues it.
WANDB_ID_FILE = "wandb_run.json"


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
        wandb: also log to Weights & Biases (:class:`WandbSink`); None (the default): not.

    Raises:
        ImportError: ``wandb`` is given and the ``wandb`` package is not installed.
    """

    def __init__(self, out_dir: str | os.PathLike[str], resume_step: int | None = None, tensorboard: bool = True,
                 wandb: WandbOptions | None = None) -> None:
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
        self.wandb = WandbSink(self.out_dir, wandb, resume_step) if wandb is not None else None

    def drop_partial_row(self, stream: str, step: int, every: int) -> bool:
        """On resume at ``step``: drop ``<stream>.csv``'s row at ``step`` when ``step`` is not
        a multiple of ``every``. That row closed the previous run's last, partial logging
        interval; the resumed run goes on to the next multiple, so its log equals that of
        one uninterrupted run. Returns whether a row was dropped.

        Example:
            >>> import tempfile
            >>> log = RunLogger(tempfile.mkdtemp(), tensorboard=False)
            >>> for s in (10, 20, 25):
            ...     log.log("train", s, {"loss": 1.0})
            >>> log.drop_partial_row("train", 25, every=10), [r["step"] for r in read_csv(log.out_dir / "train.csv")]
            (True, [10.0, 20.0])
            >>> log.drop_partial_row("train", 20, every=10)
            False
        """
        path = self.out_dir / f"{stream}.csv"
        if step % every == 0 or not path.is_file():
            return False
        rows = _complete_rows(path)
        kept = [r for r in rows if r.get("step") != step]
        if len(kept) == len(rows):
            return False
        cols = self._columns.get(stream) or (list(rows[0]) if rows else [])
        self._rewrite(path, cols, kept)
        return True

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
        if self.wandb is not None:
            self.wandb.log(stream, step, row)

    def close(self) -> None:
        """Close TensorBoard's writer and finish the W&B run (with the exit status of an
        exception under way: ``SystemExit``'s code after a SIGTERM, 130 after Ctrl-C)."""
        if self.writer is not None:
            self.writer.close()
        if self.wandb is not None:
            self.wandb.finish(_exit_code(sys.exc_info()[1]))


def _exit_code(exc: BaseException | None) -> int:
    """The process exit status that ``exc`` (raised, being handled, or None) stands for."""
    if exc is None:
        return 0
    if isinstance(exc, SystemExit):
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    if isinstance(exc, KeyboardInterrupt):
        return 130
    return 1


@dataclass(frozen=True)
class WandbOptions:
    """What :class:`WandbSink` needs besides the run directory.

    Args:
        project: the W&B project; empty: :func:`wandb_names`'s.
        mode: one of :data:`WANDB_MODES` (``auto``: :func:`resolve_wandb_mode`).
        config: the run's configuration (``config.json``'s values), shown by W&B.
    """

    project: str = ""
    mode: str = "auto"
    config: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.mode not in WANDB_MODES:
            raise ValueError(f"wandb mode must be one of {', '.join(WANDB_MODES)}, got {self.mode!r}")


def wandb_options(cfg: Any, resolved: Mapping[str, Any] | None = None) -> WandbOptions | None:
    """The :class:`WandbOptions` of a run configuration (``RunConfig``'s ``wandb``,
    ``wandb_project``, ``wandb_mode``), None when ``--wandb`` is off; the config logged is
    ``config.json``'s (``dataclasses.asdict``, values JSON cannot hold as strings, and
    ``"resolved"``: what the run chose for the user, when anything)."""
    import dataclasses

    if not getattr(cfg, "wandb", False):
        return None
    record = dataclasses.asdict(cfg) | ({"resolved": dict(resolved)} if resolved else {})
    config = json.loads(json.dumps(record, default=str))
    return WandbOptions(project=cfg.wandb_project, mode=cfg.wandb_mode, config=config)


def _has_api_key(environ: Mapping[str, str]) -> bool:
    """Whether wandb would find credentials without prompting: ``WANDB_API_KEY`` or
    ``WANDB_IDENTITY_TOKEN_FILE`` set, or a netrc entry for the host (``WANDB_BASE_URL``,
    default ``https://api.wandb.ai``; the file ``NETRC`` or ``~/.netrc``), which is where
    ``wandb login`` stores the key (https://docs.wandb.ai/ref/cli/wandb-login)."""
    if environ.get("WANDB_API_KEY") or environ.get("WANDB_IDENTITY_TOKEN_FILE"):
        return True
    from urllib.parse import urlsplit

    host = urlsplit(environ.get("WANDB_BASE_URL") or "https://api.wandb.ai").hostname or "api.wandb.ai"
    path = Path(environ["NETRC"]) if environ.get("NETRC") else Path.home() / ".netrc"
    try:
        auth = netrc.netrc(str(path)).authenticators(host)
    except (OSError, netrc.NetrcParseError):
        return False
    return bool(auth and auth[2])


def resolve_wandb_mode(mode: str = "auto", environ: Mapping[str, str] | None = None) -> tuple[str, str | None]:
    """The W&B mode a run uses, and an INFO line to print (or None).

    ``auto``: ``WANDB_MODE`` when set, else ``online`` when an API key is configured
    (:func:`_has_api_key`), else ``offline`` with a line saying how to upload the run
    later (``wandb sync``). Any other mode is returned as given.

    Example:
        >>> resolve_wandb_mode("auto", {"WANDB_MODE": "disabled"})
        ('disabled', None)
        >>> resolve_wandb_mode("auto", {"WANDB_API_KEY": "x" * 40})
        ('online', None)
        >>> resolve_wandb_mode("offline", {"WANDB_API_KEY": "x" * 40})
        ('offline', None)
    """
    if mode not in WANDB_MODES:
        raise ValueError(f"wandb mode must be one of {', '.join(WANDB_MODES)}, got {mode!r}")
    if mode != "auto":
        return mode, None
    environ = os.environ if environ is None else environ
    if environ.get("WANDB_MODE"):
        return environ["WANDB_MODE"], None
    if _has_api_key(environ):
        return "online", None
    return "offline", ("INFO wandb: no API key configured (WANDB_API_KEY, or `wandb login`): logging offline; "
                       "upload later with `wandb sync <run dir>/wandb/offline-run-*`")


def wandb_names(out: str | os.PathLike[str]) -> tuple[str, str | None, str]:
    """``(project, group, name)`` of a run directory: a study's ``<root>/<env>/<algo>/seed_<k>``
    is project ``<root>``'s name, group ``<env>/<algo>``, name ``seed_<k>``; any other
    directory is project ``ace-plug``, no group, its own name.

    Example:
        >>> wandb_names("runs/paper/Hopper-v5/ace/seed_3")
        ('paper', 'Hopper-v5/ace', 'seed_3')
        >>> wandb_names("runs/ace")
        ('ace-plug', None, 'ace')
    """
    path = Path(os.path.abspath(out))
    parts = path.parts
    if re.fullmatch(r"seed_\d+", path.name) and len(parts) >= 4:
        root = parts[-4]
        return (root if root not in ("", os.sep) else "ace-plug"), f"{parts[-3]}/{parts[-2]}", path.name
    return "ace-plug", None, path.name


class WandbSink:
    """A run directory's Weights & Biases run (https://docs.wandb.ai/ref/python/init).

    The run lives under ``<out>/wandb``; its id is kept in ``<out>/wandb_run.json``
    (:data:`WANDB_ID_FILE`), and when resuming (``resume_step`` given) the same run is
    continued (``wandb.init(id=..., resume="allow")``); steps at or below the last one the
    W&B run already holds (logged after the checkpoint, before a kill: the file keeps the
    last step sent, an online run also says its ``starting_step``) are not sent again, since
    W&B steps must increase: those steps keep the values of the first attempt there, while
    the CSV has the resumed run's. In offline mode the resumed part is another
    ``offline-run-*`` folder with the same id; ``wandb sync`` appends it to the run.

    Several sinks can be open in one process (a population's members): each is its own run
    (``reinit="create_new"``).

    Raises:
        ImportError: the ``wandb`` package is not installed.
    """

    def __init__(self, out: str | os.PathLike[str], options: WandbOptions, resume_step: int | None = None) -> None:
        try:
            import wandb
        except ImportError as exc:
            raise ImportError(
                "--wandb needs the wandb package, which is not installed: pip install 'ace-plug[wandb]' "
                "(or pip install wandb), or run without --wandb"
            ) from exc
        self.out = Path(out)
        self.run: Any = None
        self.min_step = -1  # steps at or below it are not sent (the W&B run has them)
        mode, info = resolve_wandb_mode(options.mode)
        if mode == "disabled":
            return
        if info:
            print(info.replace("<run dir>", str(self.out)), file=sys.stderr)
        project, group, name = wandb_names(self.out)
        self.id_file = self.out / WANDB_ID_FILE
        saved_id, sent = None, -1  # the W&B run to continue, the last step sent to it
        if resume_step is not None and self.id_file.is_file():
            try:
                saved = json.loads(self.id_file.read_text())
                saved_id, sent = str(saved["id"]), int(saved.get("last_step", -1))
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                saved_id, sent = None, -1
        try:
            self.run = wandb.init(
                project=options.project or project, group=group, name=name, dir=str(self.out),
                mode=cast(Any, mode),  # WANDB_MODE may name wandb's other values (dryrun, run)
                config=dict(options.config or {}), id=saved_id, resume="allow",
                reinit="create_new", settings=wandb.Settings(console="off"),
            )
        except Exception as exc:  # noqa: BLE001 - W&B (network, auth, service) must never stop training
            self._warn(f"wandb.init failed ({type(exc).__name__}: {exc})")
            return
        self.last_step = -1
        if resume_step is not None:
            # the W&B run may hold steps past the checkpoint (logged before a kill): the last one
            # sent (this file; also the offline case) or the server's (``starting_step``, online)
            server = int(getattr(self.run, "starting_step", 0) or 0) - 1
            self.min_step = max(resume_step, sent, server)
            self.last_step = self.min_step
        self._save(self.last_step)

    def _save(self, last_step: int) -> None:
        """Write :data:`WANDB_ID_FILE`: the run's id, project and the last step sent."""
        self.id_file.write_text(json.dumps({"id": self.run.id, "project": self.run.project, "last_step": last_step}))

    def _warn(self, what: str) -> None:
        print(f"WARNING wandb: {what}; W&B logging is off for {self.out}, CSV and TensorBoard logs go on",
              file=sys.stderr)

    def log(self, stream: str, step: int, row: Mapping[str, float]) -> None:
        """``run.log({f"{stream}/{k}": v}, step=step)`` of the finite values but ``step``."""
        if self.run is None or step <= self.min_step:
            return
        values = {f"{stream}/{k}": v for k, v in row.items() if k != "step" and math.isfinite(v)}
        try:
            self.run.log(values, step=step)
            if step > self.last_step:  # a few writes per log interval: episodes, train, eval rows
                self.last_step = step
                self._save(step)
        except Exception as exc:  # noqa: BLE001 - see __init__
            self._warn(f"run.log failed at step {step} ({type(exc).__name__}: {exc})")
            self.finish(1)

    def finish(self, exit_code: int = 0) -> None:
        """Finish the W&B run (``run.finish(exit_code)``; non-zero marks it failed); once."""
        run, self.run = self.run, None
        if run is None:
            return
        try:
            run.finish(exit_code=exit_code)
        except Exception as exc:  # noqa: BLE001 - see __init__
            print(f"WARNING wandb: run.finish failed ({type(exc).__name__}: {exc})", file=sys.stderr)
