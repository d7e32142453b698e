"""Run logs of a study: the run folders under a study root and what their CSVs say.

Run folders are ``<out>/<env-slug>/<algo>/seed_<seed>/`` with ``eval.csv``
(``step,return_mean,...,success_rate``), ``train.csv`` and ``config.json`` (``env``,
``algo``, ``seed``); only those three small files are needed, so a report can be rebuilt
from committed logs. :func:`find_runs` reads them into :class:`RunLog` objects;
:func:`uniform_fits` counts a run's uniform and skipped causal fits from its ``train.csv``;
:func:`random_phase_episodes` reads the episodes of its random warm-up from ``episodes.csv``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: A fit whose weights are all within this of 1 is uniform (ACE's entropy is SAC's).
UNIFORM_TOL = 1e-6


def _read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file as strings (none when the file is missing)."""
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _num(value: str | None) -> float:
    """A CSV cell as a float (nan when empty or not a number)."""
    try:
        return float(value) if value not in (None, "") else math.nan
    except ValueError:
        return math.nan


@dataclass
class RunLog:
    """The logs of one run: its evaluations and the last state of its causal counters."""

    env: str
    algo: str
    seed: int
    path: Path
    steps: np.ndarray[Any, Any]
    returns: np.ndarray[Any, Any]
    success: np.ndarray[Any, Any]
    train: list[dict[str, str]] = field(default_factory=list)


def env_slug(env: str) -> str:
    """The run folder's name of an environment (``metaworld/reach`` -> ``metaworld-reach``)."""
    return env.replace("/", "-")


def find_runs(out: Path) -> list[RunLog]:
    """Every run under ``out`` (folders holding ``eval.csv``), with env / algo / seed from
    its ``config.json`` or else from the path ``<env-slug>/<algo>/seed_<seed>/``."""
    out = Path(out)
    if not out.is_dir():
        raise FileNotFoundError(f"no run folder {out}")
    runs: list[RunLog] = []
    from_path: list[bool] = []
    for path in sorted(out.rglob("eval.csv")):
        folder = path.parent
        config: dict[str, Any] = {}
        if (folder / "config.json").is_file():
            try:
                config = json.loads((folder / "config.json").read_text())
            except json.JSONDecodeError as exc:
                raise ValueError(f"{folder / 'config.json'} is not valid JSON: {exc}") from None
        env, algo, seed = config.get("env"), config.get("algo"), config.get("seed")
        if env is None or algo is None or seed is None:
            if not folder.name.startswith("seed_") or folder.parent == out:
                raise ValueError(f"{folder}: no env/algo/seed in config.json and the path is not "
                                 f"<env>/<algo>/seed_<seed>/")
            try:
                seed = int(folder.name[5:]) if seed is None else seed
            except ValueError:
                raise ValueError(f"{folder}: cannot read a seed from {folder.name!r}") from None
            algo = folder.parent.name if algo is None else algo
            env = folder.parent.parent.name if env is None else env
        from_path.append("env" not in config)
        key = (str(env), str(algo), int(seed))
        rows = _read_csv(path)
        steps = np.array([_num(r.get("step")) for r in rows])
        keep = np.isfinite(steps)
        runs.append(RunLog(
            env=key[0], algo=key[1], seed=key[2], path=folder, steps=steps[keep].astype(np.int64),
            returns=np.array([_num(r.get("return_mean")) for r in rows])[keep],
            success=np.array([_num(r.get("success_rate")) for r in rows])[keep],
            train=_read_csv(folder / "train.csv")))
    if not runs:
        raise FileNotFoundError(f"no runs under {out}: no */eval.csv found (expected <env>/<algo>/seed_<seed>/eval.csv)")
    # a run without config.json knows only its env's folder name: give it the env name of
    # the runs whose config.json has one with that folder name
    named = {env_slug(e): e for e in {r.env for r, p in zip(runs, from_path, strict=True) if not p}}
    for run, p in zip(runs, from_path, strict=True):
        if p and run.env in named:
            run.env = named[run.env]
    keys = [(r.env, r.algo, r.seed) for r in runs]
    for key in set(keys):
        if keys.count(key) > 1:
            raise ValueError(f"run {key} found twice: " + ", ".join(str(r.path) for r in runs if (r.env, r.algo, r.seed) == key))
    return runs


def random_phase_episodes(run: RunLog) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """The returns and success flags of ``run``'s training episodes that acted at random.

    An agent of ours acts with uniformly random actions for its first ``learning_starts``
    steps (``config.json``), so an episode of ``episodes.csv`` (``step`` = steps taken when
    it ended) with ``step <= learning_starts`` is one episode of the random policy: the
    study's own random reference, measured on its tasks. Empty arrays when the run has no
    ``episodes.csv``, no ``learning_starts`` or no such episode; success is nan where the
    task logs none.
    """
    try:
        starts = float(json.loads((run.path / "config.json").read_text()).get("learning_starts", math.nan))
    except (OSError, json.JSONDecodeError, TypeError, ValueError):
        starts = math.nan
    rows = [r for r in _read_csv(run.path / "episodes.csv") if _num(r.get("step")) <= starts]
    return (np.array([_num(r.get("return")) for r in rows], dtype=float),
            np.array([_num(r.get("success")) for r in rows], dtype=float))


def _last(rows: Sequence[Mapping[str, str]], column: str) -> float:
    """The last non-empty value of ``column`` (nan if none)."""
    for row in reversed(rows):
        v = _num(row.get(column))
        if math.isfinite(v):
            return v
    return math.nan


def _weight_columns(rows: Sequence[Mapping[str, str]]) -> list[str]:
    """The ``causal_weight_<i>`` columns of the rows, by ``i``."""
    cols = list(rows[0].keys()) if rows else []
    return sorted((c for c in cols if c.startswith("causal_weight_")), key=lambda c: int(c.rsplit("_", 1)[1]))


def uniform_fits(train: Sequence[Mapping[str, str]]) -> dict[str, Any]:
    """Uniform and skipped causal fits of one run from its ``train.csv`` rows.

    Reads ACE's logged keys (:data:`integrations.common.agent.LOGGED_KEYS`). Returns
    ``{"fits", "uniform", "skipped", "spread", "source"}``. With the logged counters
    (``causal/uniform_fits``, ``causal/fits``, ``causal/skipped_fits``) their last values are
    used (``source="counter"``). Otherwise the fits are detected in
    the logged rows (``source="rows"``): a row where ``causal/fits`` grew shows the newest
    fit's weights, uniform when every ``causal_weight_<i>`` is within 1e-6 of 1; fits that a
    later fit replaced before the next row are not seen, so ``fits`` counts the seen ones.
    Without even ``causal/fits`` (an agent that logs only its weights), a fit is a change of
    the logged weights (``source="weight changes"``): the changes seen and those to all 1;
    a uniform fit that follows a uniform one cannot be seen there.
    With the counters but no fit count (logs written before the agents logged ``causal/fits``), ``uniform`` and
    ``skipped`` are the counters and ``fits`` is nan (``source="counter, no fit count"``).
    Runs without causal columns (plain SAC) give ``source="none"`` and nan counts.
    ``spread`` is max/min of the last logged weights (``causal/weight_spread`` if logged).
    """
    out: dict[str, Any] = {"fits": math.nan, "uniform": math.nan, "skipped": math.nan, "spread": math.nan,
                           "source": "none"}
    if not train:
        return out
    wcols = _weight_columns(train)
    fits = _last(train, "causal/fits")
    skipped = _last(train, "causal/skipped_fits")
    spread = _last(train, "causal/weight_spread")
    if not math.isfinite(spread) and wcols:
        for row in reversed(train):
            w = np.array([_num(row.get(c)) for c in wcols])
            if np.isfinite(w).all() and w.min() > 0:
                spread = float(w.max() / w.min())
                break
    out["spread"] = spread
    uniform = _last(train, "causal/uniform_fits")
    if math.isfinite(uniform) and math.isfinite(fits):
        out.update(fits=fits, uniform=uniform, skipped=skipped if math.isfinite(skipped) else 0.0, source="counter")
        return out
    if math.isfinite(uniform):
        # the reference agents log the uniform / skipped counters but not the number of fits:
        # the counters are exact, the number of fits is unknown (nan), never guessed
        out.update(uniform=uniform, skipped=skipped if math.isfinite(skipped) else 0.0, source="counter, no fit count")
        return out
    if not wcols:
        return out
    if not math.isfinite(fits):
        # no fit counter (an agent that logs only its weights): a fit shows as a change of
        # the logged weights; a uniform fit after a uniform one (or before any change) is
        # invisible, so this counts the changes seen
        changes = n_uniform = 0
        prev: np.ndarray[Any, Any] | None = None
        for row in train:
            w = np.array([_num(row.get(c)) for c in wcols])
            if not np.isfinite(w).all():
                continue
            if prev is not None and np.any(np.abs(w - prev) > UNIFORM_TOL):
                changes += 1
                n_uniform += int(np.all(np.abs(w - 1.0) <= UNIFORM_TOL))
            prev = w
        out.update(fits=float(changes), uniform=float(n_uniform), skipped=skipped if math.isfinite(skipped) else 0.0,
                   source="weight changes")
        return out
    seen = n_uniform = 0
    previous = 0.0
    for row in train:
        count = _num(row.get("causal/fits"))
        if not math.isfinite(count) or count <= previous:
            continue
        previous = count
        w = np.array([_num(row.get(c)) for c in wcols])
        if not np.isfinite(w).all():
            continue
        seen += 1
        n_uniform += int(np.all(np.abs(w - 1.0) <= UNIFORM_TOL))
    out.update(fits=float(seen), uniform=float(n_uniform), skipped=skipped if math.isfinite(skipped) else 0.0,
               source="rows")
    return out
