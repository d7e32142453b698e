"""The generic wrappers behind :func:`~integrations.common.envs.make_env`'s contract.

Each works on any gymnasium environment, whatever its suite: flat ``float32``
observations (:class:`Float32Observation`), the ``observation`` part of a goal-conditioned
Dict observation (:class:`DictObservationPart`), ``info["success"]`` as a ``bool``
(:class:`SuccessInfo`, read by :func:`success_from_info`), success-only rewards
(:class:`SparseReward`, the paper's sparse-reward tasks) and a seeded first reset
(:class:`SeededFirstReset`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "DictObservationPart",
    "Float32Observation",
    "SeededFirstReset",
    "SparseReward",
    "SuccessInfo",
    "success_from_info",
]


def success_from_info(info: Mapping[str, Any], default: bool | None = None) -> bool:
    """Whether a step's ``info`` reports task success.

    Reads ``info["success"]`` (Meta-World, Adroit, and every environment of
    :func:`~integrations.common.envs.make_env` that has a success signal) or else
    ``info["is_success"]`` (gymnasium-robotics' goal-conditioned tasks, e.g. Shadow Hand),
    as ``bool``.

    Args:
        info: the ``info`` dict of one ``step``.
        default: returned when ``info`` has neither key; ``None`` (the default) raises.

    Raises:
        KeyError: ``info`` has no success key and ``default`` is ``None``.

    >>> success_from_info({"success": 1.0}), success_from_info({"is_success": 0.0})
    (True, False)
    >>> success_from_info({}, default=False)
    False
    """
    for key in ("success", "is_success"):
        if key in info:
            value = info[key]
            return bool(np.asarray(value).item()) if np.ndim(value) == 0 else bool(np.any(value))
    if default is None:
        raise KeyError(
            "info has no task-success key ('success' or 'is_success'); "
            f"keys present: {sorted(info)}"
        )
    return default


class Float32Observation(gym.ObservationWrapper):
    """Casts a Box observation to a flat ``float32`` vector (bounds cast alike)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"Float32Observation needs a Box observation space, got {space}")
        with warnings.catch_warnings():  # bounds beyond float32's range become +-inf
            warnings.simplefilter("ignore", RuntimeWarning)
            low = space.low.astype(np.float32).reshape(-1)
            high = space.high.astype(np.float32).reshape(-1)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray[Any, Any]:
        return np.asarray(observation, dtype=np.float32).reshape(-1)


class DictObservationPart(gym.ObservationWrapper):
    """Keeps the ``observation`` part of a goal-conditioned Dict observation (``float64``).

    The paper trains Shadow Hand agents without goal information; with
    ``include_goal=True`` the ``desired_goal`` part is appended. ``keys`` names the parts
    to keep, in order, instead (panda-gym keeps ``observation``, ``achieved_goal`` and
    ``desired_goal``).

    Raises:
        TypeError: the observation space is not a Dict with an ``observation`` entry, or
            a part kept is not a Box.
    """

    def __init__(self, env: gym.Env, include_goal: bool = False, keys: tuple[str, ...] | None = None) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "observation" not in space.spaces:
            raise TypeError(
                f"DictObservationPart needs a Dict observation space with an 'observation' entry, got {space}"
            )
        if keys is not None:
            self.keys: tuple[str, ...] = tuple(keys)
        else:
            self.keys = ("observation", "desired_goal") if include_goal else ("observation",)
        parts = []
        for key in self.keys:
            part = space.spaces.get(key)
            if not isinstance(part, spaces.Box):
                raise TypeError(f"observation part {key!r} is not a Box: {part}")
            parts.append(part)
        self.observation_space = spaces.Box(
            # float64 bounds: gymnasium's range check of float32 bounds against float64's
            # limits overflows (a RuntimeWarning) otherwise
            np.concatenate([p.low.astype(np.float64).reshape(-1) for p in parts]),
            np.concatenate([p.high.astype(np.float64).reshape(-1) for p in parts]),
            dtype=np.float64,
        )

    def observation(self, observation: Any) -> np.ndarray[Any, Any]:
        return np.concatenate([np.asarray(observation[k], dtype=np.float64).reshape(-1) for k in self.keys])


class SuccessInfo(gym.Wrapper):
    """Normalises each step: ``reward`` as ``float``, ``info["success"]`` as ``bool``.

    The suite's own key (``success`` or ``is_success``) is read by
    :func:`success_from_info`. With ``success_threshold`` set, success is defined instead
    as ``reward >= success_threshold`` on that step (for environments without a success
    signal). Environments that report neither are passed through without the key.
    """

    def __init__(self, env: gym.Env, success_threshold: float | None = None) -> None:
        super().__init__(env)
        self.success_threshold = success_threshold

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = float(reward)
        info = dict(info)
        if self.success_threshold is not None:
            info["success"] = reward >= self.success_threshold
        elif "success" in info or "is_success" in info:
            info["success"] = success_from_info(info)
        return obs, reward, bool(terminated), bool(truncated), info


class SparseReward(gym.Wrapper):
    """Success-only reward: ``1.0`` when ``info`` reports task success, else ``0.0``.

    The paper's sparse-reward tasks (reward = task success). Sits over
    :class:`SuccessInfo` (or any environment whose ``info`` has ``success`` /
    ``is_success``); the dense reward moves to ``info["dense_reward"]``. An environment
    that reports no success signal raises at its first step rather than silently training
    on an all-zero reward.
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        try:
            success = success_from_info(info)
        except KeyError as err:
            raise RuntimeError(
                f"sparse=True needs a task-success signal, but {self.env.spec.id if self.env.spec else self.env} "
                "reports none in its step info ('success' or 'is_success'); pass success_threshold= "
                "to make_env to define success as reward >= threshold"
            ) from err
        info = dict(info)
        info["dense_reward"] = float(reward)
        return obs, 1.0 if success else 0.0, terminated, truncated, info


class SeededFirstReset(gym.Wrapper):
    """Makes the first ``reset()`` use ``seed`` when the caller passes none.

    The action and observation spaces are seeded with ``seed`` too, so random warm-up
    actions are reproducible.
    """

    def __init__(self, env: gym.Env, seed: int | None) -> None:
        super().__init__(env)
        self._pending_seed = seed
        if seed is not None:
            self.action_space.seed(seed)
            self.observation_space.seed(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is None:
            seed = self._pending_seed
        self._pending_seed = None
        return self.env.reset(seed=seed, options=options)
