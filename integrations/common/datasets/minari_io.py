"""Minari datasets: load one (:func:`load_minari`), write one (:func:`save_minari`), name one.

* :func:`load_minari` reads a `Minari <https://minari.farama.org>`_ dataset through
  ``minari.load_dataset`` (from ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``;
  nothing is downloaded). Episodes are cut into transitions ``(o_t, a_t, r_t, o_{t+1})``;
  ``terminations`` become ``terminals``, ``truncations`` become ``timeouts``. Dict
  observations are flattened in the space's key order (``gymnasium.spaces.flatten``).
* :func:`save_minari` writes a dataset as a Minari dataset (used by
  ``integrations/make_dataset.py``).
* :func:`made_dataset_id` is the id ``make_dataset.py`` gives the dataset it writes, and
  :func:`make_dataset_command` the command that writes a given id: a Minari id that is not
  there is refused with it.

Minari needs the ``[offline]`` extra (``minari``); without it Minari datasets are refused
with one line naming the extra (``pip install -e '.[offline]'``). A Minari dataset whose
metadata lacks its observation or action space is refused before ``minari.load_dataset``,
which would otherwise build the stored env spec (its ``entry_point``) to find them; the
evaluation environment is never built from a stored spec's code (see
:mod:`~integrations.common.datasets.core`).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from integrations.common.datasets.core import (
    D4RL_KEYS,
    DEFAULT_DATASET,
    MAKE_DATASET_KINDS,
    OFFLINE_EXTRA,
    RANDOM_PREFIX,
    DatasetError,
    OfflineDataset,
)

__all__ = ["load_minari", "save_minari", "made_dataset_id", "make_dataset_command"]

def _minari(what: str = "loading a Minari dataset") -> Any:
    """The ``minari`` module, or an ``ImportError`` of one line naming the extra it comes with."""
    try:
        import minari
    except ImportError:  # minari is a dependency of the offline extra, not of [agents]
        raise ImportError(
            f"{what} needs Minari, which the [offline] extra installs: {OFFLINE_EXTRA} (in the cloned folder; "
            f"or pip install minari). Without it: a D4RL-format .npz file, or {RANDOM_PREFIX}<env> (made here)"
        ) from None
    return minari



def made_dataset_id(env: str, kind: str) -> str:
    """The Minari id ``integrations/make_dataset.py --minari-id auto`` (its default) writes:
    ``ace/<env, lower case, without its version>/<kind>-v0``.

    Example:
        >>> made_dataset_id("HalfCheetah-v5", "policy"), made_dataset_id("dmc/cheetah-run", "random")
        ('ace/halfcheetah/policy-v0', 'ace/dmc-cheetah-run/random-v0')
    """
    return f"ace/{_slug(env)}/{kind}-v0"


def _slug(env: str) -> str:
    return env.lower().replace("/", "-").rsplit("-v", 1)[0]


def _env_of_slug(slug: str) -> str | None:
    """The newest registered gymnasium id whose :func:`_slug` is ``slug`` (``halfcheetah`` ->
    ``HalfCheetah-v5``), or None."""
    def version(env_id: str) -> int:
        tail = env_id.rsplit("-v", 1)[-1]
        return int(tail) if tail.isdigit() else -1

    found = [env_id for env_id in gym.registry if "/" not in env_id and ":" not in env_id and _slug(env_id) == slug]
    return max(found, key=version) if found else None


def make_dataset_command(dataset_id: str) -> str:
    """The ``integrations/make_dataset.py`` command that writes the Minari dataset ``dataset_id``.

    An id of the form ``make_dataset.py`` gives by default (:func:`made_dataset_id`) gets the
    command with ``--kind`` and without ``--minari-id``; any other gets it with ``--minari-id``. The environment
    is the newest registered gymnasium id of the id's middle part, else ``ENV``.

    Example:
        >>> make_dataset_command("ace/halfcheetah/policy-v0")
        'python integrations/make_dataset.py --env HalfCheetah-v5 --kind policy'
        >>> make_dataset_command("ace/halfcheetah/medium-v0")
        'python integrations/make_dataset.py --env HalfCheetah-v5 --minari-id ace/halfcheetah/medium-v0'
        >>> make_dataset_command("mujoco/hopper/expert-v0")
        'python integrations/make_dataset.py --env Hopper-v5 --minari-id mujoco/hopper/expert-v0'
        >>> make_dataset_command("D4RL/door/human-v2")
        'python integrations/make_dataset.py --env ENV --minari-id D4RL/door/human-v2'
    """
    parts = dataset_id.split("/")
    env = _env_of_slug(parts[-2]) if len(parts) >= 2 else None
    command = f"python integrations/make_dataset.py --env {env or 'ENV'}"
    kind = parts[-1].rsplit("-v", 1)[0] if parts else ""
    if env is not None and kind in MAKE_DATASET_KINDS and made_dataset_id(env, kind) == dataset_id:
        return command + f" --kind {kind}"
    return command + f" --minari-id {dataset_id}"


def _flat_obs(obs: Any, space: gym.Space[Any]) -> np.ndarray[Any, Any]:
    if isinstance(space, gym.spaces.Dict):
        return np.concatenate([_flat_obs(obs[k], s) for k, s in space.spaces.items()], axis=1)
    if isinstance(space, gym.spaces.Box):
        arr = np.asarray(obs)
        return arr.reshape(arr.shape[0], -1)
    raise DatasetError(f"observation space {space} is not supported (Box or Dict of Box)")


def _check_minari_metadata(dataset_id: str) -> None:
    """Refuse, before ``minari.load_dataset`` reads it, a dataset whose metadata lacks its
    spaces: Minari would then ``gym.make`` the stored env spec (its entry_point) to learn them."""
    from minari.storage.datasets_root_dir import get_dataset_path

    meta_path = Path(get_dataset_path(dataset_id)) / "data" / "metadata.json"
    if not meta_path.is_file():
        return  # minari.load_dataset reports the missing dataset
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"Minari dataset {dataset_id!r}: {meta_path} is not readable JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"Minari dataset {dataset_id!r}: {meta_path} holds no metadata object")
    missing = [k for k in ("observation_space", "action_space") if k not in meta]
    if missing:
        raise DatasetError(
            f"Minari dataset {dataset_id!r}: {meta_path} lacks {missing}, so minari.load_dataset would build the stored "
            "env spec (importing and running its entry_point) to find them; refusing to load it. Re-create the "
            "dataset with its spaces stored (integrations/make_dataset.py does)"
        )


def load_minari(dataset_id: str) -> OfflineDataset:
    """Load a local Minari dataset through ``minari.load_dataset`` (no download).

    Evaluation environment: the ``ace_plug_env`` metadata written by :func:`save_minari`
    (a :func:`make_env` name) when present, else the dataset's ``eval_env_spec`` / ``env_spec``.

    Raises:
        FileNotFoundError: no such dataset under the Minari root.
        DatasetError: discrete actions, bad shapes or NaN entries.
    """
    minari = _minari(f"loading the Minari dataset {dataset_id!r} (an --env that is not a .hdf5/.h5/.npz file)")
    _check_minari_metadata(dataset_id)
    from minari.storage.datasets_root_dir import get_dataset_path

    try:
        ds = minari.load_dataset(dataset_id)
    except FileNotFoundError:
        local = sorted(minari.list_local_datasets())
        raise FileNotFoundError(
            f"no Minari dataset {dataset_id!r} under {get_dataset_path()} (MINARI_DATASETS_PATH sets where to look; "
            f"local datasets: {local or 'none'}). Make it with `{make_dataset_command(dataset_id)}`"
            + ("" if dataset_id.startswith("ace/") else f" (or, with network, fetch a published one: minari download "
                                                        f"{dataset_id})")
            + f", or leave --env out for {DEFAULT_DATASET}, made here in seconds"
        ) from None
    obs_space, act_space = ds.observation_space, ds.action_space
    if not isinstance(act_space, gym.spaces.Box):
        raise DatasetError(f"Minari dataset {dataset_id!r} has {act_space} actions: CQL here needs a Box")
    cols: dict[str, list[np.ndarray[Any, Any]]] = {k: [] for k in D4RL_KEYS}
    for ep in ds.iterate_episodes():
        o = _flat_obs(ep.observations, obs_space)
        t = len(ep.rewards)
        if len(o) != t + 1:
            raise DatasetError(f"episode {ep.id} of {dataset_id!r} has {len(o)} observations for {t} steps")
        cols["observations"].append(o[:-1])
        cols["next_observations"].append(o[1:])
        cols["actions"].append(np.asarray(ep.actions).reshape(t, -1))
        cols["rewards"].append(np.asarray(ep.rewards, dtype=np.float64))
        cols["terminals"].append(np.asarray(ep.terminations))
        cols["timeouts"].append(np.asarray(ep.truncations))
    if not cols["rewards"]:
        raise DatasetError(f"Minari dataset {dataset_id!r} has no episodes")
    meta = ds.storage.metadata
    spec = None
    if meta.get("eval_env_spec"):
        spec = gym.envs.registration.EnvSpec.from_json(meta["eval_env_spec"])
    elif ds.env_spec is not None:
        spec = ds.env_spec
    ref_min, ref_max = meta.get("ref_min_score"), meta.get("ref_max_score")
    return OfflineDataset(
        **{k: np.concatenate(v) for k, v in cols.items()},
        name=dataset_id, source="minari", env_id=meta.get("ace_plug_env"), env_spec=spec,
        ref_min_score=ref_min, ref_max_score=ref_max,  # checked (finite, max > min) by OfflineDataset
        action_low=act_space.low, action_high=act_space.high,
        flatten_observations=isinstance(obs_space, gym.spaces.Dict),
        provenance={"minari_id": dataset_id, "path": str(get_dataset_path(dataset_id)),
                    "algorithm": meta.get("algorithm_name"), "description": meta.get("description")},
    )


def save_minari(
    dataset: OfflineDataset,
    dataset_id: str,
    *,
    algorithm_name: str = "ace-plug make_dataset",
    description: str | None = None,
    author: str = "ace-plug",
) -> Any:
    """Write ``dataset`` as a Minari dataset (``minari.create_dataset_from_buffers``).

    Episodes are cut at terminals and timeouts (the data must be contiguous within an
    episode: ``next_observations[t] == observations[t + 1]``). The environment spec is
    ``gym.spec(env_id)`` when ``env_id`` is a registered gymnasium id, and ``env_id``
    itself is stored as ``ace_plug_env`` metadata for :func:`load_minari`. Reference
    scores are stored only when both are known (Minari would otherwise roll out 100
    random episodes to fill in the minimum).

    Returns:
        The ``minari.MinariDataset``.
    """
    minari = _minari(f"writing the Minari dataset {dataset_id!r}")
    from minari.data_collector.episode_buffer import EpisodeBuffer

    episodes = []
    for i, rows in enumerate(dataset.iter_episodes()):
        obs = np.concatenate([dataset.observations[rows], dataset.next_observations[rows][-1:]])
        if not np.allclose(dataset.next_observations[rows][:-1], dataset.observations[rows][1:]):
            raise DatasetError(f"episode {i} is not contiguous (next_observations[t] != observations[t+1])")
        episodes.append(EpisodeBuffer(
            id=i, observations=obs, actions=dataset.actions[rows], rewards=dataset.rewards[rows].astype(np.float64),
            terminations=dataset.terminals[rows] > 0, truncations=dataset.timeouts[rows] > 0, infos={},
        ))
    env_spec = None
    if dataset.env_id is not None:
        try:
            env_spec = gym.spec(dataset.env_id)
        except gym.error.Error:
            env_spec = None
    low = dataset.action_low if dataset.action_low is not None else -np.ones(dataset.action_dim, np.float32)
    high = dataset.action_high if dataset.action_high is not None else np.ones(dataset.action_dim, np.float32)
    refs = {}
    if dataset.ref_min_score is not None and dataset.ref_max_score is not None:
        refs = {"ref_min_score": float(dataset.ref_min_score), "ref_max_score": float(dataset.ref_max_score)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # optional metadata left out (email, permalink)
        ds = minari.create_dataset_from_buffers(
            dataset_id, episodes, env=env_spec, eval_env=env_spec,
            observation_space=gym.spaces.Box(-np.inf, np.inf, (dataset.obs_dim,), np.float32),
            action_space=gym.spaces.Box(low, high, (dataset.action_dim,), np.float32),
            algorithm_name=algorithm_name, author=author, author_email="n/a",
            code_permalink="integrations/make_dataset.py", description=description or dataset.name, **refs,
        )
    if dataset.env_id is not None:
        ds.storage.update_metadata({"ace_plug_env": dataset.env_id})
    return ds
