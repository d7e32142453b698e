"""Offline datasets: load Minari datasets and D4RL-format files, write both formats.

An :class:`OfflineDataset` is a flat table of transitions in D4RL's layout
(``observations``, ``actions``, ``rewards``, ``next_observations``, ``terminals``,
``timeouts``), whatever the source:

* :func:`load_minari` reads a `Minari <https://minari.farama.org>`_ dataset through
  ``minari.load_dataset`` (from ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``;
  nothing is downloaded). Episodes are cut into transitions ``(o_t, a_t, r_t, o_{t+1})``;
  ``terminations`` become ``terminals``, ``truncations`` become ``timeouts``. Dict
  observations are flattened in the space's key order (``gymnasium.spaces.flatten``).
* :func:`load_d4rl` reads a D4RL-format ``.hdf5`` / ``.h5`` / ``.npz`` file. When
  ``next_observations`` is missing (D4RL's raw files), it is rebuilt like
  ``d4rl.qlearning_dataset``: ``o_{t+1}`` is the next row, and rows ending in a timeout
  are dropped (their successor is the next episode's first observation).
* :func:`random_dataset` makes a dataset here, in seconds, with nothing but the
  environment: ``random:<env>`` (:data:`DEFAULT_DATASET` is ``random:HalfCheetah-v5``, what
  ``python integrations/cql_ace.py`` trains on with no ``--env``) is
  :data:`RANDOM_DATASET_STEPS` uniform-random-action transitions of ``<env>`` (seed
  :data:`RANDOM_DATASET_SEED`, D4RL's "random" recipe), collected on first use and cached
  as a D4RL-format ``.npz`` under :func:`dataset_cache_dir`; later runs load the cached
  file. It is the file ``python integrations/make_dataset.py --env <env> --kind random
  --steps 20000 --seed 0 --minari-id none --d4rl-path <file>.npz`` writes, and needs neither
  Minari nor h5py (the ``[offline]`` extra).
* :func:`load_dataset` picks one of them: an existing file path goes to
  :func:`load_d4rl`, ``random:<env>`` to :func:`random_dataset`, anything else is a Minari
  dataset id.
* :func:`save_minari` and :func:`save_d4rl` write a dataset in either format (used by
  ``integrations/make_dataset.py``).

Minari and ``.hdf5`` files need the ``[offline]`` extra (``minari``, ``h5py``); without it
they are refused with one line naming the extra (``pip install -e '.[offline]'``), and
``.npz`` files and ``random:<env>`` datasets still work. A Minari id that is not there is
refused with the ``make_dataset.py`` command that makes it (:func:`make_dataset_command`).

Normalised scores (:meth:`OfflineDataset.normalized_score`) are
``100 * (R - ref_min) / (ref_max - ref_min)``, the convention of the D4RL paper (Fu et
al. 2020) and of every offline-RL table since. The reference returns are:

* Minari: the dataset's own ``ref_min_score`` / ``ref_max_score`` metadata (what
  ``minari.get_normalized_score`` uses; that function returns the fraction, here it is
  times 100);
* D4RL files: the file's ``ref_min_score`` / ``ref_max_score`` attributes when present,
  else D4RL's published reference returns (``d4rl/infos.py``, :data:`D4RL_REF_SCORES`)
  looked up from the dataset name or environment id (:func:`d4rl_reference_scores`).
  Note that D4RL's MuJoCo references were measured on the ``-v2`` environments of
  ``mujoco-py``; applied to gymnasium's ``*-v5`` they are a close but not exact scale.

Without reference returns the normalised score is ``nan``.

State normalisation (:meth:`OfflineDataset.state_stats`) follows common CQL practice
(CORL, Tarasov et al. 2022): per-dimension mean and ``std + 1e-3`` over the dataset's
observations, applied to observations and next observations alike and to the
environment's observations at evaluation time.

Bad data fails loudly with :class:`DatasetError` (a ``ValueError``) naming the dataset
and the field: missing keys, mismatched lengths or widths, NaN / inf entries, discrete
actions, an empty dataset, ``terminals`` / ``timeouts`` that are neither bool nor exactly
0 / 1 (a ``-1`` or ``2`` would turn the target's ``1 - terminal`` into 2 or -1), reference
returns that are not finite or with ``ref_max_score <= ref_min_score`` (a zero or negative
scale). A dataset that is not there raises ``FileNotFoundError`` saying where it looked.

Datasets are data, never code: D4RL ``.npz`` files are read with ``allow_pickle=False``,
and the evaluation environment is built only from a name :func:`make_env` knows (a
registered gymnasium id or a suite prefix), never from an ``entry_point`` stored in a
Minari dataset's env spec (``gym.make(EnvSpec)`` would import and call whatever the file
names, e.g. ``os:system``). A stored spec is used by its id, and only when that id is
registered with the same entry point and the spec adds no wrappers; anything else is
refused with a :class:`DatasetError` asking for the environment explicitly
(``--eval-env``). A Minari dataset whose metadata lacks its observation or action space is
refused before ``minari.load_dataset``, which would otherwise build the stored spec to
find them.
"""

from __future__ import annotations

import json
import os
import re
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

__all__ = [
    "DatasetError",
    "OfflineDataset",
    "D4RL_KEYS",
    "D4RL_REF_SCORES",
    "d4rl_reference_scores",
    "load_dataset",
    "load_minari",
    "load_d4rl",
    "save_minari",
    "save_d4rl",
    "collect",
    "random_dataset",
    "dataset_cache_dir",
    "made_dataset_id",
    "make_dataset_command",
    "DEFAULT_DATASET",
    "RANDOM_PREFIX",
    "RANDOM_DATASET_STEPS",
    "RANDOM_DATASET_SEED",
    "OFFLINE_EXTRA",
    "MAKE_DATASET_KINDS",
]

#: How to install what Minari datasets and ``.hdf5`` files need (the ``[offline]`` extra).
OFFLINE_EXTRA = "pip install -e '.[offline]'"
#: ``--env`` prefix of a dataset made here on first use: ``random:<make_env name>``.
RANDOM_PREFIX = "random:"
#: The dataset ``integrations/cql_ace.py`` trains on when no ``--env`` is given.
DEFAULT_DATASET = "random:HalfCheetah-v5"
#: Transitions and seed of a ``random:<env>`` dataset (20 HalfCheetah episodes; seconds to make).
RANDOM_DATASET_STEPS = 20_000
RANDOM_DATASET_SEED = 0
#: ``integrations/make_dataset.py --kind`` choices (who acts while the data is collected).
MAKE_DATASET_KINDS = ("random", "policy", "mixed")

#: The arrays of a D4RL-format file (``next_observations`` and ``timeouts`` optional on read).
D4RL_KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")

#: D4RL's published reference returns ``(random, expert)`` per task family
#: (``d4rl/infos.py``: ``REF_MIN_SCORE`` / ``REF_MAX_SCORE``; MuJoCo values are shared by
#: the ``-v0``/``-v1``/``-v2`` datasets, Adroit by ``-human``/``-cloned``/``-expert``,
#: maze2d are the ``-v1`` values).
D4RL_REF_SCORES: dict[str, tuple[float, float]] = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
    "antmaze": (0.0, 1.0),
    "pen": (96.262799, 3076.8331017826877),
    "hammer": (-274.856578, 12794.134825156867),
    "door": (-56.512833, 2880.5693087298737),
    "relocate": (-6.425911, 4233.877797728884),
    "maze2d-umaze": (23.85, 161.86),
    "maze2d-medium": (13.13, 277.39),
    "maze2d-large": (6.7, 273.99),
    "maze2d-umaze-dense": (68.537689, 193.66285642381482),
    "maze2d-medium-dense": (44.264742, 297.4552547777125),
    "maze2d-large-dense": (30.569041, 303.4857382709002),
}

# gymnasium ids -> D4RL task families
_ALIASES = {
    "halfcheetah": "halfcheetah", "hopper": "hopper", "walker2d": "walker2d", "ant": "ant", "antmaze": "antmaze",
    "pen": "pen", "hammer": "hammer", "door": "door", "relocate": "relocate",
    "adroithandpen": "pen", "adroithandhammer": "hammer", "adroithanddoor": "door", "adroithandrelocate": "relocate",
}


class DatasetError(ValueError):
    """A dataset that exists but cannot be used as it is (missing key, bad shape, NaN...)."""


def d4rl_reference_scores(name: str) -> tuple[float, float] | None:
    """D4RL's ``(ref_min, ref_max)`` for a dataset name or environment id, or None.

    Example:
        >>> d4rl_reference_scores("halfcheetah-medium-v2")
        (-280.178953, 12135.0)
        >>> d4rl_reference_scores("Walker2d-v5"), d4rl_reference_scores("maze2d-medium-dense-v1")
        ((1.629008, 4592.3), (44.264742, 297.4552547777125))
        >>> d4rl_reference_scores("Pendulum-v1") is None
        True
    """
    tokens = [t for t in re.split(r"[-_/\s.:]+", name.lower()) if t]
    if "maze2d" in tokens:
        size = next((t for t in tokens if t in ("umaze", "medium", "large")), None)
        if size is None:
            return None
        return D4RL_REF_SCORES[f"maze2d-{size}" + ("-dense" if "dense" in tokens else "")]
    for token in tokens:
        family = _ALIASES.get(token)
        if family is not None:
            return D4RL_REF_SCORES[family]
    return None


def _check_finite(name: str, value: np.ndarray[Any, Any]) -> None:
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        bad = np.argwhere(~np.isfinite(value.reshape(len(value), -1)))[0]
        raise DatasetError(f"{name} has NaN or inf entries (first at row {int(bad[0])}): clean the dataset first")


def _check_flags(name: str, key: str, value: np.ndarray[Any, Any]) -> None:
    """``terminals`` / ``timeouts``: bool, or numbers that are exactly 0 or 1."""
    if value.dtype.kind == "b":
        return
    if value.dtype.kind not in "iuf":
        raise DatasetError(f"dataset {name!r}: {key} has dtype {value.dtype}; it must be bool or 0/1 numbers")
    bad = ~((value == 0) | (value == 1))  # NaN is bad too
    if bad.any():
        rows = np.flatnonzero(bad)
        raise DatasetError(
            f"dataset {name!r}: {key} must be bool or exactly 0/1, but row {int(rows[0])} is {value[rows[0]].item()!r} "
            f"({len(rows)} such rows, values {np.unique(value[rows])[:5].tolist()}): a flag outside {{0, 1}} would "
            "scale the bootstrapped value by 1 - flag; fix the file"
        )


def _check_references(name: str, ref_min: Any, ref_max: Any) -> tuple[float | None, float | None]:
    """Reference returns as floats: each finite when given, ``ref_max > ref_min`` when both are."""
    out: list[float | None] = []
    for key, v in (("ref_min_score", ref_min), ("ref_max_score", ref_max)):
        if v is None:
            out.append(None)
            continue
        try:
            f = float(np.asarray(v).item()) if np.ndim(v) == 0 else float("nan")
        except (TypeError, ValueError):
            f = float("nan")
        if not np.isfinite(f):
            raise DatasetError(f"dataset {name!r}: {key} is {v!r}; a reference return must be one finite number")
        out.append(f)
    lo, hi = out
    if lo is not None and hi is not None and not hi > lo:
        raise DatasetError(
            f"dataset {name!r}: ref_max_score {hi!r} must be greater than ref_min_score {lo!r} (the normalised score "
            "divides by ref_max - ref_min); fix the references (--ref-min / --ref-max when making the dataset)"
        )
    return lo, hi


@dataclass(repr=False)
class OfflineDataset:
    """Transitions of an offline dataset in D4RL's flat layout (all arrays share length N).

    Attributes:
        observations, next_observations: float32 ``(N, S)``.
        actions: float32 ``(N, A)``.
        rewards: float32 ``(N,)``.
        terminals: float32 ``(N,)``, 1 where the episode ended in a terminal state (no
            bootstrapping through it).
        timeouts: float32 ``(N,)``, 1 where the episode was cut by a time limit.
        name: dataset id or file path.
        source: ``"minari"`` or ``"d4rl"``.
        env_id: environment to evaluate in (an :func:`~integrations.common.make_env` name),
            when known.
        env_spec: the Minari dataset's evaluation ``EnvSpec`` (used when ``env_id`` is None).
        ref_min_score, ref_max_score: reference returns of the normalised score.
        action_low, action_high: bounds of the action box, when known.
        flatten_observations: the source observations were Dict and have been flattened
            (evaluation environments get ``FlattenObservation``).
        provenance: where the data came from, as the loaders found it (the file or Minari
            id, a ``random:<env>`` dataset's recipe and cache file); :meth:`record` puts it
            in a run's ``config.json``.

    Example:
        >>> n = 4
        >>> ds = OfflineDataset(np.zeros((n, 3)), np.zeros((n, 1)), np.arange(n), np.ones((n, 3)),
        ...                     np.zeros(n), np.array([0, 1, 0, 1]), name="toy", ref_min_score=0.0, ref_max_score=10.0)
        >>> len(ds), ds.obs_dim, ds.action_dim, ds.episode_returns().tolist()
        (4, 3, 1, [1.0, 5.0])
        >>> ds.normalized_score([5.0])
        array([50.])
    """

    observations: np.ndarray[Any, Any]
    actions: np.ndarray[Any, Any]
    rewards: np.ndarray[Any, Any]
    next_observations: np.ndarray[Any, Any]
    terminals: np.ndarray[Any, Any]
    timeouts: np.ndarray[Any, Any]
    name: str = ""
    source: str = "d4rl"
    env_id: str | None = None
    env_spec: Any = field(default=None, repr=False)
    ref_min_score: float | None = None  # validated in __post_init__: finite, ref_max_score > ref_min_score
    ref_max_score: float | None = None
    action_low: np.ndarray[Any, Any] | None = None
    action_high: np.ndarray[Any, Any] | None = None
    flatten_observations: bool = False
    provenance: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        arrays = {k: np.asarray(getattr(self, k)) for k in D4RL_KEYS}
        obs, act = arrays["observations"], arrays["actions"]
        if obs.ndim != 2:
            raise DatasetError(f"observations must be (N, obs_dim), got shape {obs.shape}")
        if act.ndim == 1:
            act = act.reshape(-1, 1)
        if act.ndim != 2:
            raise DatasetError(f"actions must be (N, action_dim), got shape {act.shape}")
        if act.dtype.kind in "iub":
            raise DatasetError(f"actions are {act.dtype} (discrete?): CQL here needs continuous Box actions")
        n = len(obs)
        if n == 0:
            raise DatasetError(f"dataset {self.name!r} is empty")
        arrays["actions"] = act
        for key in ("rewards", "terminals", "timeouts"):
            v = arrays[key]
            if v.ndim == 2 and v.shape[1] == 1:
                v = v[:, 0]
            if v.ndim != 1:
                raise DatasetError(f"{key} must be (N,), got shape {v.shape}")
            arrays[key] = v
        for key, v in arrays.items():
            if len(v) != n:
                raise DatasetError(f"{key} has {len(v)} rows but observations has {n}")
        if arrays["next_observations"].shape != obs.shape:
            raise DatasetError(f"next_observations has shape {arrays['next_observations'].shape}, observations {obs.shape}")
        for key in ("terminals", "timeouts"):
            _check_flags(self.name, key, arrays[key])
        for key, v in arrays.items():
            _check_finite(key, v)
            setattr(self, key, v.astype(np.float32, copy=False))
        for key in ("action_low", "action_high"):
            v = getattr(self, key)
            if v is not None:
                setattr(self, key, np.broadcast_to(np.asarray(v, dtype=np.float32), (self.action_dim,)).copy())
        self.ref_min_score, self.ref_max_score = _check_references(self.name, self.ref_min_score, self.ref_max_score)

    def __len__(self) -> int:
        return len(self.observations)

    def __repr__(self) -> str:
        return (f"OfflineDataset({self.name!r}, source={self.source}, transitions={len(self)}, "
                f"episodes={len(self.episode_ends())}, obs_dim={self.obs_dim}, action_dim={self.action_dim}, "
                f"env={self.env_id or (self.env_spec.id if self.env_spec is not None else None)}, "
                f"ref=({self.ref_min_score}, {self.ref_max_score}))")

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    # -- episodes and scores --------------------------------------------------------
    def episode_ends(self) -> np.ndarray[Any, Any]:
        """Indices of the last transition of each episode (terminal, timeout or end of data)."""
        ends = np.flatnonzero((self.terminals > 0) | (self.timeouts > 0))
        if len(ends) == 0 or ends[-1] != len(self) - 1:
            ends = np.append(ends, len(self) - 1)
        return ends

    def iter_episodes(self) -> Iterator[slice]:
        """One ``slice`` of rows per episode, in order."""
        start = 0
        for end in self.episode_ends():
            yield slice(start, int(end) + 1)
            start = int(end) + 1

    def episode_returns(self) -> np.ndarray[Any, Any]:
        """Undiscounted return of each episode of the data (float64)."""
        return np.array([self.rewards[s].sum(dtype=np.float64) for s in self.iter_episodes()])

    def normalized_score(self, returns: Any) -> np.ndarray[Any, Any]:
        """``100 * (R - ref_min) / (ref_max - ref_min)``; ``nan`` without reference returns."""
        r = np.asarray(returns, dtype=np.float64)
        if self.ref_min_score is None or self.ref_max_score is None:
            return np.full_like(r, np.nan)
        return 100.0 * (r - self.ref_min_score) / (self.ref_max_score - self.ref_min_score)

    def state_stats(self, eps: float = 1e-3) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
        """Per-dimension ``(mean, std + eps)`` of the observations (CORL's normalisation)."""
        return self.observations.mean(0), self.observations.std(0) + eps

    # -- environment ----------------------------------------------------------------
    def make_env(self, seed: int | None = None) -> gym.Env:
        """The dataset's evaluation environment: :func:`make_env` of ``env_id``, else the
        Minari spec's id (built by id from gymnasium's registry, never from the spec's stored
        ``entry_point``, see the module docstring).

        Raises:
            DatasetError: the dataset names no environment, or only a stored spec that is not
                a registered id with the same entry point and no extra wrappers (pass the
                environment explicitly: ``--eval-env``), or the environment's observations do
                not match the data.
        """
        if self.env_id is not None:
            from integrations.common.envs import make_env

            env = make_env(self.env_id, seed)
        elif self.env_spec is not None:
            env = _env_from_stored_spec(self.name, self.env_spec, seed)
            if self.flatten_observations:
                env = gym.wrappers.FlattenObservation(env)
            env.action_space.seed(seed)
        else:
            raise DatasetError(
                f"dataset {self.name!r} names no environment to evaluate in: pass one (--eval-env)"
            )
        name = env.spec.id if env.spec else env
        shape = env.observation_space.shape  # None for spaces without one (Text, Graph, ...)
        if shape is None:
            raise DatasetError(f"environment {name} has a {type(env.observation_space).__name__} observation space "
                               "without a shape; the offline agents need vector (Box) observations")
        if int(np.prod(shape)) != self.obs_dim:
            raise DatasetError(
                f"environment {name} has observations of size {int(np.prod(shape))}, the dataset {self.obs_dim}"
            )
        return env

    def with_reference(self, ref_min: float | None, ref_max: float | None) -> OfflineDataset:
        """A shallow copy with other reference returns."""
        return replace(self, ref_min_score=ref_min, ref_max_score=ref_max)

    def record(self) -> dict[str, Any]:
        """What a run's ``config.json`` says of its dataset: name, source, size, evaluation
        environment, reference returns and :attr:`provenance` (plain JSON types).

        Example:
            >>> n = 4
            >>> ds = OfflineDataset(np.zeros((n, 3)), np.zeros((n, 1)), np.ones(n), np.ones((n, 3)), np.zeros(n),
            ...                     np.array([0, 1, 0, 1]), name="toy", env_id="Pendulum-v1")
            >>> rec = ds.record()
            >>> rec["transitions"], rec["episodes"], rec["env"], rec["mean_return"]
            (4, 2, 'Pendulum-v1', 2.0)
        """
        env = self.env_id or (self.env_spec.id if self.env_spec is not None else None)
        returns = self.episode_returns()
        return {
            "name": self.name, "source": self.source, "transitions": len(self), "episodes": len(returns),
            "mean_return": float(returns.mean()), "env": env,
            "ref_min_score": self.ref_min_score, "ref_max_score": self.ref_max_score,
            **json.loads(json.dumps(self.provenance, default=str)),
        }


# ------------------------------------------------------------------- evaluation envs
def _entry_point_name(entry_point: Any) -> str | None:
    if entry_point is None or isinstance(entry_point, str):
        return entry_point
    return f"{getattr(entry_point, '__module__', '?')}:{getattr(entry_point, '__qualname__', repr(entry_point))}"


def _env_from_stored_spec(name: str, spec: Any, seed: int | None) -> gym.Env:
    """Build a dataset's stored ``EnvSpec`` by its id from gymnasium's registry (see the
    module docstring); refuse a spec whose code would not be the registered one."""
    from integrations.common.envs import SUPPORTED_PREFIXES, ensure_registered

    env_id = getattr(spec, "id", None)
    stored_entry = _entry_point_name(getattr(spec, "entry_point", None))
    advice = ("ace-plug never builds an environment from an entry_point stored in a dataset (that would import "
              "and run code the file names); pass the evaluation environment explicitly (--eval-env NAME)")
    if isinstance(env_id, str) and env_id.startswith(SUPPORTED_PREFIXES):
        from integrations.common.envs import make_env

        return make_env(env_id, seed)  # a suite make_env builds itself, by name
    if not isinstance(env_id, str) or not env_id or ":" in env_id:
        raise DatasetError(f"dataset {name!r} names its evaluation environment by a stored env spec with id "
                           f"{env_id!r} (entry_point {stored_entry!r}), which is not a registered gymnasium id; {advice}")
    try:
        ensure_registered(env_id)
    except (ValueError, ImportError, RuntimeError) as exc:
        raise DatasetError(f"dataset {name!r} names its evaluation environment by a stored env spec with id "
                           f"{env_id!r} (entry_point {stored_entry!r}), which is not a registered gymnasium id "
                           f"({str(exc).splitlines()[0][:200]}); {advice}") from None
    registered = gym.registry[env_id]
    registered_entry = _entry_point_name(registered.entry_point)
    if stored_entry is not None and stored_entry != registered_entry:
        raise DatasetError(f"dataset {name!r}: its stored env spec {env_id!r} has entry_point {stored_entry!r}, but "
                           f"{env_id!r} is registered with {registered_entry!r}; {advice}")
    wrappers = list(getattr(spec, "additional_wrappers", ()) or ())
    if wrappers:
        names = [getattr(w, "name", None) or _entry_point_name(getattr(w, "entry_point", None)) for w in wrappers]
        raise DatasetError(f"dataset {name!r}: its stored env spec {env_id!r} adds the wrappers {names}, whose code "
                           f"the dataset names; {advice}")
    kwargs = {k: v for k, v in dict(getattr(spec, "kwargs", {}) or {}).items() if k != "render_mode"}
    max_steps = getattr(spec, "max_episode_steps", None)
    return gym.make(env_id, max_episode_steps=max_steps, **kwargs)


# ---------------------------------------------------------------------------------- Minari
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


def _h5py(path: Path) -> Any:
    """The ``h5py`` module, or an ``ImportError`` of one line naming the extra it comes with."""
    try:
        import h5py
    except ImportError:  # h5py is a dependency of the offline extra, not of [agents]
        raise ImportError(
            f"{path}: .hdf5/.h5 files need h5py, which the [offline] extra installs: {OFFLINE_EXTRA} (in the cloned "
            "folder; or pip install h5py). .npz files need nothing more"
        ) from None
    return h5py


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


# ------------------------------------------------------------------------------------ D4RL
def _read_arrays(path: Path) -> tuple[dict[str, np.ndarray[Any, Any]], dict[str, Any]]:
    suffix = path.suffix.lower()
    if suffix in (".hdf5", ".h5"):
        h5py = _h5py(path)
        with h5py.File(path, "r") as f:
            arrays = {k: np.asarray(f[k]) for k in D4RL_KEYS if k in f and isinstance(f[k], h5py.Dataset)}
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        return arrays, attrs
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: np.asarray(f[k]) for k in D4RL_KEYS if k in f.files}
            attrs = json.loads(str(f["metadata"])) if "metadata" in f.files else {}
        return arrays, attrs
    raise DatasetError(f"{path}: unknown D4RL file type {suffix!r} (use .hdf5, .h5 or .npz)")


def load_d4rl(path: str | os.PathLike[str], env_id: str | None = None) -> OfflineDataset:
    """Load a D4RL-format file (``.hdf5``/``.h5`` as D4RL ships them, or ``.npz``).

    Args:
        path: the file. Required arrays: ``observations``, ``actions``, ``rewards``,
            ``terminals``; ``timeouts`` defaults to zeros; without ``next_observations``
            they are rebuilt like ``d4rl.qlearning_dataset`` (rows ending in a timeout,
            and the last row, are dropped).
        env_id: evaluation environment (default: the file's ``env_id`` attribute).

    Reference returns: the file's ``ref_min_score`` / ``ref_max_score`` attributes, else
    :func:`d4rl_reference_scores` of the file's ``name`` attribute, the file name, then
    ``env_id``.

    Raises:
        FileNotFoundError: no such file.
        DatasetError: a required array is missing, shapes disagree, NaN entries.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no D4RL-format dataset file at {path}")
    arrays, attrs = _read_arrays(path)
    missing = [k for k in ("observations", "actions", "rewards", "terminals") if k not in arrays]
    if missing:
        raise DatasetError(f"{path} lacks the D4RL arrays {missing} (has {sorted(arrays)})")
    n = len(arrays["observations"])
    if "timeouts" not in arrays:
        arrays["timeouts"] = np.zeros(n, dtype=np.float32)
    if "next_observations" not in arrays:
        timeouts = np.asarray(arrays["timeouts"]).reshape(-1)
        if len(timeouts) != n:
            raise DatasetError(f"timeouts has {len(timeouts)} rows but observations has {n}")
        keep = np.flatnonzero(timeouts[: n - 1] == 0)
        arrays = {k: np.asarray(v)[keep] for k, v in arrays.items()} | {
            "next_observations": np.asarray(arrays["observations"])[keep + 1]
        }
    env_id = env_id or attrs.get("env_id") or None
    ref_min, ref_max = attrs.get("ref_min_score"), attrs.get("ref_max_score")
    if ref_min is None or ref_max is None:
        found = None
        for candidate in (attrs.get("name"), path.stem, env_id):
            if candidate and (found := d4rl_reference_scores(str(candidate))) is not None:
                break
        ref_min, ref_max = found if found is not None else (None, None)
    low, high = attrs.get("action_low"), attrs.get("action_high")
    return OfflineDataset(
        **cast(dict[str, Any], {k: arrays[k] for k in D4RL_KEYS}), name=str(attrs.get("name") or path), source="d4rl", env_id=env_id,
        ref_min_score=ref_min, ref_max_score=ref_max,  # checked (finite, max > min) by OfflineDataset
        action_low=None if low is None else np.asarray(low), action_high=None if high is None else np.asarray(high),
        provenance={"file": str(path.resolve()), "file_metadata": attrs},
    )


def save_d4rl(dataset: OfflineDataset, path: str | os.PathLike[str], metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``dataset`` as a D4RL-format ``.hdf5``/``.h5`` (h5py) or ``.npz`` file.

    The six arrays of :data:`D4RL_KEYS` plus metadata (``name``, ``env_id``, reference
    returns, action bounds, and the entries of ``metadata``) as HDF5 attributes (a dict
    entry of ``metadata`` as a JSON string), or as a JSON ``metadata`` entry in npz.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    h5py = _h5py(path) if suffix in (".hdf5", ".h5") else None  # refused before anything is written
    path.parent.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"name": dataset.name, "source": "ace-plug make_dataset", **dict(metadata or {})}
    for key in ("env_id", "ref_min_score", "ref_max_score"):
        if getattr(dataset, key) is not None:
            meta[key] = getattr(dataset, key)
    for key in ("action_low", "action_high"):
        if getattr(dataset, key) is not None:
            meta[key] = getattr(dataset, key).tolist()
    arrays = {k: getattr(dataset, k) for k in D4RL_KEYS}
    arrays["terminals"] = arrays["terminals"] > 0  # D4RL stores booleans
    arrays["timeouts"] = arrays["timeouts"] > 0
    if h5py is not None:
        with h5py.File(path, "w") as f:
            for k, v in arrays.items():
                f.create_dataset(k, data=v, compression="gzip")
            for k, v in meta.items():
                f.attrs[k] = json.dumps(v) if isinstance(v, dict) else v  # HDF5 attributes hold no mappings
    elif suffix == ".npz":
        np.savez_compressed(path, **arrays, metadata=np.array(json.dumps(meta)))
    else:
        raise DatasetError(f"{path}: unknown D4RL file type {suffix!r} (use .hdf5, .h5 or .npz)")
    return path


# ------------------------------------------------------------------ made here: random:<env>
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
