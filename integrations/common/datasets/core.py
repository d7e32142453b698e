"""The offline dataset itself: :class:`OfflineDataset`, :class:`DatasetError`, the checks, the reference returns.

An :class:`OfflineDataset` is a flat table of transitions in D4RL's layout
(``observations``, ``actions``, ``rewards``, ``next_observations``, ``terminals``,
``timeouts``), whatever the source (the loaders and writers are in
:mod:`~integrations.common.datasets.minari_io`, :mod:`~integrations.common.datasets.d4rl_io`
and :mod:`~integrations.common.datasets.making`). This module also holds the constants the
others share (:data:`DEFAULT_DATASET`, :data:`RANDOM_PREFIX`, :data:`OFFLINE_EXTRA`,
:data:`MAKE_DATASET_KINDS`, :data:`D4RL_KEYS`).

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
import re
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "DatasetError",
    "OfflineDataset",
    "D4RL_KEYS",
    "D4RL_REF_SCORES",
    "d4rl_reference_scores",
    "DEFAULT_DATASET",
    "RANDOM_PREFIX",
    "OFFLINE_EXTRA",
    "MAKE_DATASET_KINDS",
]

#: How to install what Minari datasets and ``.hdf5`` files need (the ``[offline]`` extra).
OFFLINE_EXTRA = "pip install -e '.[offline]'"
#: ``--env`` prefix of a dataset made here on first use: ``random:<make_env name>``.
RANDOM_PREFIX = "random:"
#: The dataset ``integrations/cql_ace.py`` trains on when no ``--env`` is given.
DEFAULT_DATASET = "random:HalfCheetah-v5"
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
