"""Datasets made here (``random:<env>``, :func:`collect`) and :func:`load_dataset`, which picks a source.

* :func:`random_dataset` makes a dataset here, in seconds, with nothing but the
  environment: ``random:<env>`` (:data:`~integrations.common.datasets.core.DEFAULT_DATASET`
  is ``random:HalfCheetah-v5``, what ``python integrations/cql_ace.py`` trains on with no
  ``--env``) is :data:`RANDOM_DATASET_STEPS` uniform-random-action transitions of ``<env>``
  (seed :data:`RANDOM_DATASET_SEED`, D4RL's "random" recipe), collected on first use and
  cached as a D4RL-format ``.npz`` under :func:`dataset_cache_dir`; later runs load the
  cached file. It is the file ``python integrations/make_dataset.py --env <env> --kind random
  --steps 20000 --seed 0 --minari-id none --d4rl-path <file>.npz`` writes, and needs neither
  Minari nor h5py (the ``[offline]`` extra).
* :func:`collect` rolls out the transitions (``integrations/make_dataset.py`` uses it too).
* :func:`load_dataset` picks one of the sources: an existing file path goes to
  :func:`~integrations.common.datasets.d4rl_io.load_d4rl`, ``random:<env>`` to
  :func:`random_dataset`, anything else is a Minari dataset id
  (:func:`~integrations.common.datasets.minari_io.load_minari`).

:func:`random_dataset` reads :data:`RANDOM_DATASET_STEPS` and :data:`RANDOM_DATASET_SEED` from
this module when it is called: a test that shrinks the default dataset patches them here.
"""

from __future__ import annotations

import os
import re
import time
import zipfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

from integrations.common.datasets.core import (
    DEFAULT_DATASET,
    RANDOM_PREFIX,
    DatasetError,
    OfflineDataset,
    d4rl_reference_scores,
)
from integrations.common.datasets.d4rl_io import load_d4rl, save_d4rl
from integrations.common.datasets.minari_io import load_minari

__all__ = [
    "collect",
    "random_dataset",
    "dataset_cache_dir",
    "load_dataset",
    "RANDOM_DATASET_STEPS",
    "RANDOM_DATASET_SEED",
]

#: Transitions and seed of a ``random:<env>`` dataset (20 HalfCheetah episodes; seconds to make).
RANDOM_DATASET_STEPS = 20_000
RANDOM_DATASET_SEED = 0


def collect(
    env: gym.Env,
    policy: Callable[[np.ndarray[Any, Any]], np.ndarray[Any, Any]] | None,
    steps: int,
    *,
    seed: int = 0,
    random_fraction: float = 0.0,
    progress: bool = False,
) -> dict[str, np.ndarray[Any, Any]]:
    """Roll out ``steps`` transitions in D4RL's layout.

    Each episode acts with uniform random actions with probability ``random_fraction``
    (always when ``policy`` is None), else with ``policy(obs)``. Episodes are reset with
    seeds ``seed, seed + 1, ...``; the last episode is cut at ``steps`` and marked as a
    timeout. Returns the arrays of :data:`D4RL_KEYS` (what ``integrations/make_dataset.py``
    and :func:`random_dataset` write).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    rng = np.random.default_rng(seed)
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or env.observation_space.shape is None:
        raise TypeError(f"collect needs Box actions and shaped observations, got {space} and {env.observation_space}")
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(space.shape))
    out = {
        "observations": np.zeros((steps, obs_dim), np.float32), "actions": np.zeros((steps, act_dim), np.float32),
        "rewards": np.zeros(steps, np.float32), "next_observations": np.zeros((steps, obs_dim), np.float32),
        "terminals": np.zeros(steps, np.float32), "timeouts": np.zeros(steps, np.float32),
    }
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc=f"collect {env.spec.id if env.spec else ''}", unit="step")
    episode, t = 0, 0
    while t < steps:
        obs, _ = env.reset(seed=seed + episode)
        random_episode = policy is None or rng.random() < random_fraction
        done = False
        while not done and t < steps:
            if random_episode or policy is None:
                action = rng.uniform(space.low, space.high).astype(np.float32)
            else:
                action = np.asarray(policy(obs), dtype=np.float32)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            out["observations"][t], out["actions"][t], out["rewards"][t] = np.ravel(obs), action, reward
            out["next_observations"][t] = np.ravel(next_obs)
            out["terminals"][t], out["timeouts"][t] = float(terminated), float(truncated and not terminated)
            obs, t = next_obs, t + 1
            done = terminated or truncated
            if bar is not None:
                bar.update(1)
        if not done:
            out["timeouts"][t - 1] = 1.0  # the step budget cut this episode
        episode += 1
    if bar is not None:
        bar.close()
    return out


def dataset_cache_dir() -> Path:
    """Where :func:`random_dataset` caches what it makes: ``$ACE_PLUG_CACHE_DIR/datasets``,
    else ``$XDG_CACHE_HOME/ace-plug/datasets``, else ``~/.cache/ace-plug/datasets``."""
    root = os.environ.get("ACE_PLUG_CACHE_DIR")
    if not root:
        root = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ace-plug")
    return Path(root).expanduser() / "datasets"


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for package in ("gymnasium", "mujoco"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            pass
    return out


def random_dataset(env: str, *, steps: int | None = None, seed: int | None = None, cache_dir: str | os.PathLike[str] | None = None,
                   progress: bool = False, say: Callable[[str], None] | None = None) -> OfflineDataset:
    """The ``random:<env>`` dataset: ``steps`` (default :data:`RANDOM_DATASET_STEPS`)
    transitions of uniform random actions in :func:`~integrations.common.envs.make_env`'s
    ``env``, episodes reset with seeds ``seed, seed + 1, ...`` (default
    :data:`RANDOM_DATASET_SEED`), D4RL's reference returns where it has them.

    Made on first use (:func:`collect`, as ``make_dataset.py --kind random`` does) and
    written atomically as a D4RL-format ``.npz`` under ``cache_dir`` (default
    :func:`dataset_cache_dir`), with its recipe (environment, steps, seed, gymnasium and
    MuJoCo versions) in the file's metadata; later calls load that file, and make it again
    when its recipe differs or it cannot be read. Either way the data is read back from the
    file, so a first run and a later one train on the same arrays. ``provenance`` says which
    happened (``made_here``, ``seconds``), the file, the recipe and the equivalent
    ``make_dataset.py`` command; ``say`` gets one line about it (e.g. ``print``).
    """
    steps = RANDOM_DATASET_STEPS if steps is None else int(steps)
    seed = RANDOM_DATASET_SEED if seed is None else int(seed)
    if not env:
        raise DatasetError(f"{RANDOM_PREFIX!r} needs an environment after it, e.g. {DEFAULT_DATASET}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    name = f"{RANDOM_PREFIX}{env}"
    recipe: dict[str, Any] = {"kind": "random", "env": env, "steps": steps, "seed": seed, **_versions()}
    folder = Path(cache_dir) if cache_dir is not None else dataset_cache_dir()
    path = folder / f"{re.sub(r'[^A-Za-z0-9._-]+', '_', env)}-random-{steps}-seed{seed}.npz"
    command = (f"python integrations/make_dataset.py --env {env} --kind random --steps {steps} --seed {seed} "
               f"--minari-id none --d4rl-path {path}")
    made, seconds, why = False, 0.0, "not cached yet"
    if path.is_file():
        try:
            cached = load_d4rl(path)
            found = cached.provenance.get("file_metadata", {}).get("recipe")
            why = "" if found == recipe else f"its recipe {found} is not {recipe}"
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            why = f"it could not be read ({type(exc).__name__}: {str(exc)[:120]})"
    if why:
        from integrations.common.envs import make_env

        t0 = time.perf_counter()
        made_env = make_env(env, seed)
        try:
            if not isinstance(made_env.action_space, gym.spaces.Box):
                raise DatasetError(f"{name}: {env} has {made_env.action_space} actions; offline datasets here need a Box")
            arrays = collect(made_env, None, steps, seed=seed, progress=progress)
            ref = d4rl_reference_scores(env)
            dataset = OfflineDataset(
                **cast(dict[str, Any], arrays), name=name, source="ace-plug random", env_id=env,
                ref_min_score=ref[0] if ref else None, ref_max_score=ref[1] if ref else None,
                action_low=made_env.action_space.low, action_high=made_env.action_space.high,
            )
        finally:
            made_env.close()
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        save_d4rl(dataset, tmp, metadata={"source": "ace-plug random_dataset", "recipe": recipe})
        os.replace(tmp, path)  # atomic: a run killed while writing leaves no half file
        made, seconds = True, time.perf_counter() - t0
    ds = load_d4rl(path)
    ds = replace(ds, name=name, source="ace-plug random", provenance={
        "made_here": made, "seconds": round(seconds, 2), "file": str(path), "recipe": recipe,
        "same_as": command, **({"remade_because": why} if made and why != "not cached yet" else {}),
    })
    if say is not None:
        what = f"{steps} random-action transitions of {env} (seed {seed})"
        if made:
            say(f"dataset {name}: made {what} in {seconds:.1f} s, cached in {path}"
                + ("" if why == "not cached yet" else f" (remade: {why})"))
        else:
            say(f"dataset {name}: {what}, loaded from the cache {path}")
    return ds


def load_dataset(name: str | os.PathLike[str], env_id: str | None = None,
                 say: Callable[[str], None] | None = None) -> OfflineDataset:
    """A D4RL-format file when ``name`` is a path to one (or ends in .hdf5/.h5/.npz),
    :func:`random_dataset` for ``random:<env>``, else a Minari dataset id. ``env_id``
    overrides the evaluation environment; ``say`` gets :func:`random_dataset`'s line.

    Raises:
        FileNotFoundError: no such file or local Minari dataset.
        ImportError: a Minari id or an .hdf5 file without the ``[offline]`` extra (one line).
        DatasetError: see :func:`load_d4rl` and :func:`load_minari`.
    """
    text = str(name)
    if Path(text).is_file() or Path(text).suffix.lower() in (".hdf5", ".h5", ".npz"):
        return load_d4rl(text, env_id)
    if text.startswith(RANDOM_PREFIX):
        made = random_dataset(text[len(RANDOM_PREFIX):], say=say)
        return made if env_id is None else replace(made, env_id=env_id)
    ds = load_minari(text)
    if env_id is not None:
        ds = replace(ds, env_id=env_id)
    return ds
