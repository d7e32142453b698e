"""Resuming a run: the checks before a checkpoint is loaded into it, and a population's
interrupted checkpoint commit finished or undone.

Resuming checks the checkpoint against the run's configuration
(:func:`check_resume_config`): a field that differs, other than those in
:data:`RESUME_MAY_DIFFER` (how long, where, how often to log, evaluate and checkpoint, on
which device and threads), is refused with an error naming each field, unless the
configuration's ``resume_override`` is true (``--resume-override``). ``--precision`` is
compared by the precision the run trains in: ``auto`` by what it resolved to (the
checkpoint's ``"resolved"``; :func:`integrations.common.precision.precision_of` now), so an
``auto`` run resumes where ``auto`` picks the same again, or with that precision given
explicitly, and is refused where it would switch (another machine). Before anything is
built, a ``--resume`` must name the ``--gym-packages`` its run recorded
(:func:`check_resume_packages`). :func:`load_into` names the checkpoint when a part of it
does not fit the run; :func:`recover_checkpoints` finishes or undoes a population's commit of
its members' checkpoints that a kill interrupted.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from integrations.common.checkpoint import CheckpointError, load_checkpoint

__all__ = ["RESUME_MAY_DIFFER", "check_resume_packages", "resume_config_differences", "check_resume_config",
           "load_into", "NEXT_CHECKPOINT", "recover_checkpoints"]

#: Configuration fields that may differ between a checkpoint and the run resuming it:
#: they say how long to train, where to write, how often to log / evaluate / checkpoint
#: and on which device and threads, not what is trained. Any other difference is refused
#: on ``--resume`` unless ``resume_override`` is set.
RESUME_MAY_DIFFER: frozenset[str] = frozenset({
    "total_steps", "resume", "resume_override", "progress", "device", "threads", "eval_every", "checkpoint_every",
    "causal_sync",  # when background fits land, not what is fitted
    "gradients",  # how the gradients are computed (closed forms or autograd: the same up to rounding), not what
    "compile",  # whether the closed forms run compiled (the same up to rounding)
    "log_every", "out", "eval_episodes", "eval_every_episodes", "eval_on",
    "capture_video",  # videos of evaluations: the numbers are the same with and without
    "wandb", "wandb_project", "wandb_mode",  # an extra log sink (integrations.common.runlog.WandbSink)
})


def check_resume_packages(cfg: Any) -> None:
    """Before ``--resume`` builds anything: refuse when the run's ``config.json`` records
    ``gym_packages`` that ``cfg`` does not import, naming them and the flag to pass.

    ``config.json`` is read as data only: a package it names is never imported from it (a
    file must not decide what code runs); the command line names the packages to import.
    A run without ``config.json`` is left to the checkpoint's own check of every setting
    (:func:`check_resume_config`).

    Raises:
        ValueError: the recorded packages are not all in ``cfg.gym_packages``.
    """
    out = Path(cfg.out)
    if not getattr(cfg, "resume", False) or not (out / "checkpoint.pt").is_file():
        return
    import json

    try:
        recorded = json.loads((out / "config.json").read_text()).get("gym_packages") or []
    except (OSError, ValueError, AttributeError):
        return
    if not isinstance(recorded, list) or not all(isinstance(p, str) for p in recorded):
        return
    given = tuple(getattr(cfg, "gym_packages", ()))
    missing = [p for p in recorded if p not in given]
    if missing:
        listed = " ".join(recorded)
        raise ValueError(
            f"refusing to resume {out}: it was trained with --gym-packages {listed} ({out / 'config.json'}), and this "
            f"command does not import {' '.join(missing)}. Pass --gym-packages {listed} to import them (a run's "
            "files never name code to import by themselves)"
        )


def _same(a: Any, b: Any) -> bool:
    """Config values equal, NaN equal to NaN, tuples equal to lists of the same items."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # values that do not compare (arrays): differ unless identical
        return a is b


def resume_config_differences(saved: dict[str, Any], cfg: Any,
                              resolved: Mapping[str, Any] | None = None) -> dict[str, tuple[Any, Any]]:
    """Fields of the dataclass ``cfg`` whose value differs from ``saved`` (a checkpoint's
    ``dataclasses.asdict`` of its run's configuration), as ``{field: (saved, now)}``.

    ``precision`` is compared by the precision trained in: ``auto`` stands for what it
    resolved to, ``resolved["precision"]`` for the checkpoint (``resolved``: its
    ``"resolved"``), :func:`~integrations.common.precision.precision_of` of ``cfg`` now; a
    difference shows both, e.g. ``('auto -> bf16', 'auto -> fp32')``.

    Fields in :data:`RESUME_MAY_DIFFER` are not compared. A field the checkpoint does not
    have (added to the configuration since) counts as its default value, so a new option
    left at its default does not block resuming; fields the checkpoint has and the
    configuration no longer has are ignored (they can have no effect).

    Example:
        >>> @dataclasses.dataclass
        ... class C:
        ...     algo: str = "ace"
        ...     total_steps: int = 10
        ...     new_option: float = 0.5
        >>> resume_config_differences({"algo": "ace", "total_steps": 5}, C(algo="sac", total_steps=99))
        {'algo': ('ace', 'sac')}
        >>> resume_config_differences({"algo": "ace"}, C(new_option=0.7))
        {'new_option': (0.5, 0.7)}
    """
    missing = object()
    diffs: dict[str, tuple[Any, Any]] = {}
    for f in dataclasses.fields(cfg):
        if f.name in RESUME_MAY_DIFFER:
            continue
        now = getattr(cfg, f.name)
        if f.name in saved:
            old = saved[f.name]
        elif f.default is not dataclasses.MISSING:
            old = f.default
        elif f.default_factory is not dataclasses.MISSING:
            old = f.default_factory()
        else:
            old = missing
        if f.name == "precision" and old is not missing and "auto" in (old, now):
            difference = _precision_difference(old, now, cfg, resolved or {})
            if difference is not None:
                diffs[f.name] = difference
            continue
        if old is missing or not _same(old, now):
            diffs[f.name] = ("<absent>" if old is missing else old, now)
    return diffs


def _precision_difference(old: Any, now: Any, cfg: Any, resolved: Mapping[str, Any]) -> tuple[Any, Any] | None:
    """``(saved, now)`` shown with what ``auto`` resolved to, when the precisions trained in
    differ; None when they are the same (an ``auto`` the checkpoint recorded no choice of
    equals only ``auto``)."""
    from integrations.common.precision import precision_of

    old_is = resolved.get("precision") if old == "auto" else old
    now_is = precision_of(cfg).precision if now == "auto" else now
    if old_is is None:  # no recorded choice: compare as written
        return None if old == now else (old, now)
    if old_is == now_is:
        return None
    return (f"auto -> {old_is}" if old == "auto" else old, f"auto -> {now_is}" if now == "auto" else now)


def check_resume_config(state: dict[str, Any], cfg: Any, path: str | Path) -> None:
    """Refuse to resume from the checkpoint ``state`` (read from ``path``) with other settings.

    With ``cfg.resume_override`` true the differences are printed to stderr instead.

    Raises:
        ValueError: the checkpoint was written with settings that differ from ``cfg`` in a
            field outside :data:`RESUME_MAY_DIFFER` (each field is named with both values),
            unless ``cfg.resume_override`` is true; or it holds no configuration.
    """
    saved = state.get("config")
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {path} holds no run configuration: it was not written by this loop")
    resolved = state.get("resolved")
    diffs = resume_config_differences(saved, cfg, resolved if isinstance(resolved, Mapping) else None)
    if not diffs:
        return
    listed = "; ".join(f"{k}: {old!r} in the checkpoint, {new!r} now" for k, (old, new) in diffs.items())
    if getattr(cfg, "resume_override", False):
        print(f"resuming {path} with other settings (--resume-override): {listed}", file=sys.stderr)
    else:
        raise ValueError(
            f"refusing to resume {path} with other settings ({listed}): the run would mix two configurations. "
            "Resume with the checkpoint's settings, start afresh in another --out, or pass --resume-override "
            f"to resume anyway (fields that may differ: {', '.join(sorted(RESUME_MAY_DIFFER))})"
        )


def load_into(what: str, load: Callable[[Any], None], value: Any, path: Path) -> None:
    """``load(value)``, with an error naming the checkpoint when it does not fit."""
    try:
        load(value)
    except (KeyError, RuntimeError, ValueError, TypeError, IndexError, AttributeError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(
            f"checkpoint {path}: its {what} does not fit this run ({type(exc).__name__}: {str(exc)[:500]})"
        ) from exc


#: A population member's checkpoint written but not yet committed (see :func:`train_runs`).
NEXT_CHECKPOINT = "checkpoint.next.pt"


def recover_checkpoints(paths: list[Path]) -> None:
    """Finish or undo a population's checkpoint commit that a kill interrupted.

    The members' new checkpoints are all written as ``checkpoint.next.pt`` before any is
    renamed over ``checkpoint.pt``. If every member has its newest state (a ``next`` file,
    or an already renamed ``checkpoint.pt``) at one step, the renames are finished;
    otherwise the writing did not finish and the ``next`` files are removed, which leaves
    the previous commit.
    """
    def step_of(path: Path) -> int | None:
        if not path.is_file():
            return None
        try:
            return int(load_checkpoint(path, require=("step",))["step"])
        except (CheckpointError, OSError, KeyError, ValueError):
            return None

    nexts = [p.with_name(NEXT_CHECKPOINT) for p in paths]
    if not any(n.exists() for n in nexts):
        return
    newest = [step_of(n) if n.exists() else step_of(p) for p, n in zip(paths, nexts, strict=True)]
    complete = None not in newest and len(set(newest)) == 1
    for p, n in zip(paths, nexts, strict=True):
        if n.exists():
            if complete:
                os.replace(n, p)
            else:
                n.unlink()
    print(("finished" if complete else "undid") + f" an interrupted checkpoint commit of {len(paths)} members",
          file=sys.stderr)
