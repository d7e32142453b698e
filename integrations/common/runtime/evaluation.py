"""Evaluation: deterministic-policy episodes of one agent (:func:`evaluate`) or of several at
once (:func:`evaluate_together`, a population's members in one batched forward pass per
step), and the reset seed of each episode (:func:`episode_seed`, ``--episode-seeding``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from integrations.common.envs import success_from_info
from integrations.common.runtime.configs import EPISODE_SEEDINGS

__all__ = ["episode_seed", "evaluate", "evaluate_together"]

class _Acts(Protocol):
    """What :func:`evaluate` needs from an agent (an :class:`OffPolicyAgent`, an offline agent)."""

    def act(self, obs: np.ndarray[Any, Any], deterministic: bool = False) -> np.ndarray[Any, Any]: ...


def _success(info: dict[str, Any]) -> bool | None:
    """The step's success flag, or None when the environment reports no success."""
    if "success" in info or "is_success" in info:
        return success_from_info(info)
    return None


def episode_seed(seed: int, episode: int, seeding: str = "per-episode") -> int:
    """The reset seed of episode ``episode`` (0-based) of a run of seed ``seed``: a new one per
    episode (``"per-episode"``), or ``seed`` itself for every episode (``"fixed"``, the
    authors' ``gymnasium2gymEnv.reset``: ``env.reset(seed=self.seed)``, ``envs/gymnasium_env.py``
    lines 12-14).

    Example:
        >>> episode_seed(3, 0) != episode_seed(3, 1), episode_seed(3, 0, "fixed"), episode_seed(3, 7, "fixed")
        (True, 3, 3)
    """
    if seeding == "fixed":
        return seed
    if seeding != "per-episode":
        raise ValueError(f"episode seeding must be one of {EPISODE_SEEDINGS}, got {seeding!r}")
    return (seed * 1_000_003 + episode) % 2**31


def evaluate(agent: _Acts, env: gym.Env, episodes: int, seed: int, seeding: str = "per-episode") -> dict[str, float]:
    """Deterministic-policy episodes: mean/std return, mean length, success rate (nan if
    the environment reports no success). Episode ``k`` resets with
    ``episode_seed(seed, k, seeding)``: ``seeding="fixed"`` starts every one from ``seed``.
    (:func:`evaluate_together` of one environment.)"""
    def act(observations: Sequence[np.ndarray[Any, Any]]) -> list[np.ndarray[Any, Any]]:
        return [agent.act(observations[0], deterministic=True)]

    return evaluate_together(act, [env], episodes, [seed], seeding)[0]


def evaluate_together(act: Callable[[Sequence[np.ndarray[Any, Any]]], Sequence[np.ndarray[Any, Any]]],
                      envs: Sequence[gym.Env], episodes: int, seeds: Sequence[int],
                      seeding: str = "per-episode") -> list[dict[str, float]]:
    """:func:`evaluate` of several policies at once, policy ``k`` on ``envs[k]`` with seed
    ``seeds[k]``: each step ``act`` gets every environment's current observation and returns
    one deterministic action per environment, so a population's policies act in one batched
    forward pass (:meth:`integrations.common.population.Population.act_deterministic`)
    instead of one call per member and step.

    Each environment runs its own ``episodes`` episodes one after the other, as
    :func:`evaluate` runs them; episodes may end at different steps in different
    environments. An environment whose episodes are all done keeps passing its last
    observation, and the action ``act`` returns for it is dropped (the policies are
    deterministic and independent, so this changes nothing in the others). Returns one
    :func:`evaluate` summary per environment.

    Example:
        >>> import gymnasium as gym
        >>> envs = [gym.make("Pendulum-v1", max_episode_steps=5) for _ in range(2)]
        >>> out = evaluate_together(lambda obs: [np.zeros(1, np.float32) for _ in obs], envs, 2, [0, 1])
        >>> [r["length_mean"] for r in out], out[0] == evaluate_together(
        ...     lambda obs: [np.zeros(1, np.float32)], envs[:1], 2, [0])[0]
        ([5.0, 5.0], True)
    """
    n = len(envs)
    if len(seeds) != n:
        raise ValueError(f"evaluate_together: {n} environments but {len(seeds)} seeds")
    returns: list[list[float]] = [[] for _ in range(n)]
    lengths: list[list[int]] = [[] for _ in range(n)]
    successes: list[list[bool | None]] = [[] for _ in range(n)]
    obs = [env.reset(seed=episode_seed(s, 0, seeding))[0] for env, s in zip(envs, seeds, strict=True)]
    ret: list[float] = [0.0] * n
    length: list[int] = [0] * n
    success: list[bool | None] = [None] * n
    live = [episodes > 0] * n
    while any(live):
        actions = act(obs)
        if len(actions) != n:
            raise ValueError(f"evaluate_together: act returned {len(actions)} actions for {n} environments")
        for k in range(n):
            if not live[k]:
                continue
            obs[k], reward, terminated, truncated, info = envs[k].step(actions[k])
            ret[k] += float(reward)
            length[k] += 1
            s = _success(info)
            if s is not None:
                success[k] = bool(success[k]) or s
            if terminated or truncated:
                returns[k].append(ret[k])
                lengths[k].append(length[k])
                successes[k].append(success[k])
                ret[k], length[k], success[k] = 0.0, 0, None
                if len(returns[k]) == episodes:
                    live[k] = False
                else:
                    obs[k] = envs[k].reset(seed=episode_seed(seeds[k], len(returns[k]), seeding))[0]
    return [_eval_summary(returns[k], lengths[k], successes[k]) for k in range(n)]


def _eval_summary(returns: Sequence[float], lengths: Sequence[int], successes: Sequence[bool | None]) -> dict[str, float]:
    known = [float(s) for s in successes if s is not None]
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "length_mean": float(np.mean(lengths)),
        "success_rate": float(np.mean(known)) if known else math.nan,
    }
