"""Gymnasium wrappers that keep causal weights of the actions on the reward up to date.

:class:`CausalWeightTracker` (one environment) and :class:`VectorCausalWeightTracker`
(its ``gymnasium.vector`` twin) feed every transition ``(s_t, a_t, r_t)`` of the
environment into a :class:`~ace_plug.causal.CausalWeights` (the local buffer D_c of the
ACE paper, Algorithm 1) and refit ``B_{a->r|s}`` every ``interval`` steps. The current
weights ``w = softmax(B) * dim A`` (the ``w_i`` of Eq. 2) are exposed as
``causal_weights`` (reachable through ``env.get_wrapper_attr("causal_weights")``) and put
in ``info["causal_weights"]`` at every step.

Observations are copied when they are recorded, so environments that return (and later
overwrite) the same array, such as ``gymnasium.vector.SyncVectorEnv(..., copy=False)``,
still give the true ``s_t`` of each transition. The wrappers pickle and deep-copy (the
tracker's worker process is not copied), and ``tracker=`` is kept out of the constructor
arguments that gymnasium records (and deep-copies) for ``env.spec``, so a tracker shared
with an agent stays shared.
"""

from __future__ import annotations

import functools
import logging
from typing import Any, SupportsFloat, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.core import ActType, ObsType
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import iterate
from numpy.typing import ArrayLike, NDArray

from ace_plug.causal import CausalWeights

__all__ = ["CausalWeightTracker", "VectorCausalWeightTracker"]

_log = logging.getLogger("ace_plug.causal")

INFO_KEY = "causal_weights"


def _check_action_space(space: gym.Space[Any], where: str) -> int:
    if not isinstance(space, spaces.Box):
        raise TypeError(
            f"causal weights need a continuous (Box) action space; {where} has "
            f"{type(space).__name__} {space}. Discrete actions have no per-dimension "
            "entropy to weight."
        )
    return int(np.prod(space.shape))


def _flattener(space: gym.Space[Any]) -> Any:
    """A picklable function turning one observation of ``space`` into a flat vector (None: Box)."""
    if isinstance(space, spaces.Box):
        return None
    return functools.partial(spaces.flatten, space)


def _own_copy(obs: Any, flatten: Any) -> NDArray[np.float64]:
    """``obs`` (flattened when ``flatten`` is given) as a float64 array this wrapper owns."""
    if flatten is not None:
        obs = flatten(obs)
    return np.array(obs, dtype=np.float64)  # always a copy: the env may reuse its array


def _make_tracker(action_dim: int, tracker: CausalWeights | None, options: dict[str, Any]) -> CausalWeights:
    if tracker is None:
        return CausalWeights(action_dim, **options)
    if options:
        raise TypeError(f"pass either tracker= or tracker options, not both (got {sorted(options)})")
    if tracker.action_dim != action_dim:
        raise ValueError(f"tracker has action_dim {tracker.action_dim}, the env {action_dim}")
    return tracker


class CausalWeightTracker(
    gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs
):
    """Tracks the causal weights of the action dimensions on the reward (ACE, Eq. 1-2).

    Every :meth:`step` adds ``(observation before the step, action, reward)`` to the
    wrapped :class:`~ace_plug.causal.CausalWeights` and lets it refit when due (every
    ``interval`` steps once D_c holds ``warmup`` transitions; slow estimators fit in a
    background process). Observations of Dict / Tuple spaces are flattened with
    ``gymnasium.spaces.flatten``. Observations, rewards and actions are not changed.

    The weights are ``env.causal_weights`` (float32, all ones before the first fit),
    also reachable as ``env.get_wrapper_attr("causal_weights")`` from outer wrappers, and
    ``info["causal_weights"]`` after every step. ``env.diagnostics`` says why the last fit
    did or did not happen (also ``env.get_wrapper_attr("diagnostics")``), and ``env.tracker``
    is the :class:`~ace_plug.causal.CausalWeights` itself (history, diagnostics, state_dict).
    For a vector environment (CleanRL-style ``make_env`` thunks in a ``SyncVectorEnv``)
    wrap the vector env once with :class:`VectorCausalWeightTracker`: wrapping each
    sub-environment with this class gives each its own D_c and its own weights.

    The observation is copied when recorded (an env may return the same array, changed
    in place, at the next step). ``env.spec`` records the options but not ``tracker``
    (gymnasium deep-copies recorded arguments, which would unshare it).

    Example:
        >>> import numpy as np
        >>> from ace_plug.synthetic import SyntheticCausalEnv
        >>> env = CausalWeightTracker(SyntheticCausalEnv(state_dim=4, action_dim=3),
        ...                           sample_size=1000, interval=1000)
        >>> obs, info = env.reset(seed=0)
        >>> rng = np.random.default_rng(0)
        >>> for _ in range(1000):
        ...     obs, reward, terminated, truncated, info = env.step(env.unwrapped.policy(obs, rng))
        ...     if terminated or truncated:
        ...         obs, info = env.reset()
        >>> np.argsort(-info["causal_weights"]).tolist()
        [0, 1, 2]
        >>> env.get_wrapper_attr("causal_weights").dtype
        dtype('float32')
        >>> env.diagnostics["status"], env.diagnostics["fits"]
        ('fitted', 1)
        >>> env.close()

    Args:
        env: an environment with a Box action space.
        tracker: an existing :class:`~ace_plug.causal.CausalWeights` to feed (e.g. shared
            with an agent); otherwise one is made from ``**options``.
        info_key: the ``info`` key for the weights (None: leave ``info`` alone).
        **options: keyword arguments of :class:`~ace_plug.causal.CausalWeights`
            (``sample_size``, ``interval``, ``warmup``, ``method``, ``temperature``,
            ``magnitude``, ``standardize``, ``background``, ...).

    Raises:
        TypeError: if the action space is not a ``Box``.
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        tracker: CausalWeights | None = None,
        info_key: str | None = INFO_KEY,
        **options: Any,
    ) -> None:
        # tracker= is not recorded: gymnasium deep-copies recorded arguments
        gym.utils.RecordConstructorArgs.__init__(self, info_key=info_key, **options)
        gym.Wrapper.__init__(self, env)
        action_dim = _check_action_space(env.action_space, "the environment")
        self.tracker = _make_tracker(action_dim, tracker, options)
        self._info_key = info_key
        self._flatten = _flattener(env.observation_space)
        self._last_obs: NDArray[np.float64] | None = None

    @property
    def causal_weights(self) -> NDArray[np.float32]:
        """Current causal weights, shape ``(dim A,)``, float32."""
        return self.tracker.weights

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Why the last causal fit did or did not happen, and the counts of fits, skips and
        failures: the tracker's :attr:`CausalWeights.diagnostics
        <ace_plug.causal.CausalWeights.diagnostics>` (also ``env.tracker.diagnostics``)."""
        return self.tracker.diagnostics

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Reset the environment and remember the first observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs = _own_copy(obs, self._flatten)
        if self._info_key is not None:
            info[self._info_key] = self.tracker.weights
        return obs, info

    def step(
        self, action: ActType
    ) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the environment, record the transition, refit when due."""
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step() on CausalWeightTracker")
        obs, reward, terminated, truncated, info = self.env.step(action)
        tracker = self.tracker
        # an action of any Box-like space and a SupportsFloat reward: add() validates both
        tracker.add(self._last_obs, cast("ArrayLike", action), cast("ArrayLike", reward))
        tracker.maybe_refit()
        self._last_obs = _own_copy(obs, self._flatten)
        if self._info_key is not None:
            info[self._info_key] = tracker.weights
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Close the environment and stop the tracker's background worker."""
        self.tracker.close()
        super().close()


class VectorCausalWeightTracker(VectorWrapper, gym.utils.RecordConstructorArgs):
    """The vector twin of :class:`CausalWeightTracker`: all sub-environments feed one D_c.

    Every :meth:`step` adds the ``num_envs`` transitions as a batch, in sub-environment
    order. Autoreset modes (``envs.metadata["autoreset_mode"]``):

    * ``NEXT_STEP`` (Gymnasium's default): the step after a sub-environment ended
      returns its reset observation and a reward 0 that belongs to no transition; those
      rows are not recorded.
    * ``SAME_STEP``: every row is a transition (the returned observation of an ended
      sub-environment is its reset observation, the next row's state).
    * ``DISABLED``: a sub-environment that ended is not recorded again until it is
      reset through ``reset(options={"reset_mask": ...})`` (or a full reset).

    ``info["causal_weights"]`` holds the shared weights (shape ``(dim A,)``) and
    ``envs.diagnostics`` the tracker's diagnostics. Observations
    are copied when recorded, so ``SyncVectorEnv(..., copy=False)`` (which overwrites its
    returned array at the next step) records the true ``s_t``.

    Example:
        >>> import gymnasium as gym
        >>> from ace_plug.synthetic import SyntheticCausalEnv
        >>> envs = gym.vector.SyncVectorEnv(
        ...     [lambda: SyntheticCausalEnv(4, 3, episode_length=5) for _ in range(2)])
        >>> envs = VectorCausalWeightTracker(envs, sample_size=100, interval=100)
        >>> obs, info = envs.reset(seed=0)
        >>> for _ in range(6):  # episodes end at step 5; step 6 is the autoreset step
        ...     obs, rew, term, trunc, info = envs.step(envs.action_space.sample())
        >>> envs.tracker.steps  # 2 envs x 5 real transitions
        10
        >>> envs.close()

    Args:
        envs: a vector environment whose single action space is a Box.
        tracker: an existing :class:`~ace_plug.causal.CausalWeights` to feed.
        info_key: the ``info`` key for the weights (None: leave ``info`` alone).
        **options: keyword arguments of :class:`~ace_plug.causal.CausalWeights`.

    Raises:
        TypeError: if the single action space is not a ``Box``.
        ValueError: for an unknown autoreset mode.
    """

    def __init__(
        self,
        envs: VectorEnv,
        tracker: CausalWeights | None = None,
        info_key: str | None = INFO_KEY,
        **options: Any,
    ) -> None:
        # tracker= is not recorded: gymnasium deep-copies recorded arguments
        gym.utils.RecordConstructorArgs.__init__(self, info_key=info_key, **options)
        VectorWrapper.__init__(self, envs)
        action_dim = _check_action_space(envs.single_action_space, "the vector environment")
        mode = envs.metadata.get("autoreset_mode")
        if mode is None:
            _log.warning("vector env has no metadata['autoreset_mode']; assuming NEXT_STEP")
            mode = AutoresetMode.NEXT_STEP
        try:
            self.autoreset_mode = mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
        except ValueError:
            raise ValueError(
                f"unknown autoreset mode {mode!r}; VectorCausalWeightTracker supports "
                f"{[m.value for m in AutoresetMode]}"
            ) from None
        self.tracker = _make_tracker(action_dim, tracker, options)
        self._info_key = info_key
        self._single_obs_space = envs.single_observation_space
        self._flat_box = isinstance(self._single_obs_space, spaces.Box)
        self._last_obs: NDArray[np.float64] | None = None
        self._n = int(self.num_envs)
        self._skip = np.zeros(self._n, dtype=bool)  # rows that are not transitions
        self._any_skip = False

    @property
    def causal_weights(self) -> NDArray[np.float32]:
        """Current causal weights, shape ``(dim A,)``, float32."""
        return self.tracker.weights

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Why the last causal fit did or did not happen, and the counts of fits, skips and
        failures: the tracker's :attr:`CausalWeights.diagnostics
        <ace_plug.causal.CausalWeights.diagnostics>` (also ``env.tracker.diagnostics``)."""
        return self.tracker.diagnostics

    def _flat(self, obs: Any) -> NDArray[np.float64]:
        """One flat float64 row per sub-environment, in an array this wrapper owns."""
        if self._flat_box:
            # np.array copies: SyncVectorEnv(copy=False) overwrites obs at the next step
            return np.array(obs, dtype=np.float64).reshape(self._n, -1)
        rows = [spaces.flatten(self._single_obs_space, o) for o in iterate(self.env.observation_space, obs)]
        return np.asarray(rows, dtype=np.float64)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset (all or ``options["reset_mask"]``) sub-environments."""
        # gymnasium annotates VectorEnv.reset(seed: int | None); its vector envs take a list too
        obs, info = self.env.reset(seed=seed, options=options)  # type: ignore[arg-type]
        flat = self._flat(obs)
        mask = None if options is None else options.get("reset_mask")
        if mask is None or self._last_obs is None:
            self._last_obs = flat
            self._skip[:] = False
        else:
            mask = np.asarray(mask, dtype=bool)
            self._last_obs[mask] = flat[mask]
            self._skip[mask] = False
        self._any_skip = bool(self._skip.any())
        if self._info_key is not None:
            info[self._info_key] = self.tracker.weights
        return obs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step all sub-environments, record the real transitions, refit when due."""
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step() on VectorCausalWeightTracker")
        obs, rewards, terminations, truncations, info = self.env.step(actions)
        n = self._n
        a = np.asarray(actions, dtype=np.float64).reshape(n, -1)
        r = np.asarray(rewards, dtype=np.float64).reshape(n)
        tracker = self.tracker
        if not self._any_skip:
            tracker._add_rows(self._last_obs, a, r)
        else:
            keep = ~self._skip
            if keep.any():
                tracker.add(self._last_obs[keep], a[keep], r[keep])
        tracker.maybe_refit()
        mode = self.autoreset_mode
        if mode is AutoresetMode.NEXT_STEP:
            np.logical_or(terminations, truncations, out=self._skip)
        elif mode is AutoresetMode.SAME_STEP:
            pass  # every row is a transition: _skip stays all False
        else:  # DISABLED: ended sub-environments stay skipped until reset with a mask
            self._skip |= np.logical_or(terminations, truncations)
        self._any_skip = np.count_nonzero(self._skip) > 0  # cheaper than .any() per step
        self._last_obs = self._flat(obs)
        if self._info_key is not None:
            info[self._info_key] = self.tracker.weights
        return obs, rewards, terminations, truncations, info

    def close(self, **kwargs: Any) -> None:
        """Close the environments and stop the tracker's background worker."""
        self.tracker.close()
        super().close(**kwargs)
