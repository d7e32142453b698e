""":func:`make_env`: one call for every suite of the registry, behind one contract."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from integrations.common.envs.registry import (
    SUITES,
    SUPPORTED_PREFIXES,
    env_suite,
    supported_names,
)
from integrations.common.envs.spec import BuildOptions, UnknownEnvironmentError
from integrations.common.envs.wrappers import (
    Float32Observation,
    SeededFirstReset,
    SparseReward,
    SuccessInfo,
)

__all__ = ["make_env"]


def _integer(value: Any, what: str, minimum: int | None = None) -> int:
    """``value`` as an ``int``: TypeError if it is not an integer, ValueError if < ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{what} must be an integer, got {type(value).__name__} {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{what} must be >= {minimum}, got {value!r}")
    return int(value)


def _integer_or_none(value: Any, what: str, minimum: int | None = None) -> int | None:
    return None if value is None else _integer(value, what, minimum)


def make_env(
    name: str,
    seed: int | None = None,
    *,
    sparse: bool = False,
    success_threshold: float | None = None,
    normalize_actions: bool = False,
    max_episode_steps: int | None = None,
    action_repeat: int = 1,
    include_goal: bool = False,
    task_seed: int | None = None,
    render_mode: str | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """Builds an environment of the paper's suites (Appendix "Environment setup").

    Args:
        name: ``HalfCheetah-v5`` (any gymnasium id), ``metaworld/<task>``,
            ``dmc/<domain>-<task>``, ``AdroitHandDoor-v1``, ``HandManipulateBlock-v1``,
            ``panda/PandaPush-v3``, ...
            (see :func:`~integrations.common.envs.list_suites` and the README's table,
            :func:`~integrations.common.envs.suite_table_markdown`).
        seed: seeds the first ``reset()`` and the action and observation spaces; for
            Meta-World it also draws the fixed task unless ``task_seed`` is given, and for
            DeepMind Control it seeds the task (``task_kwargs={"random": seed}``).
        sparse: reward ``1.0`` on task success (``info["success"]``), ``0.0`` otherwise;
            the dense reward stays in ``info["dense_reward"]``.
        success_threshold: defines success as ``reward >= success_threshold`` on a step,
            for environments with no success signal of their own (needed for
            ``sparse=True`` on MuJoCo locomotion or DeepMind Control); it also sets
            ``info["success"]``.
        normalize_actions: wrap in ``gymnasium.wrappers.RescaleAction`` so that the action
            space is ``[-1, 1]``. Default ``False``: the suite's own action space.
        max_episode_steps: truncate episodes after this many steps instead of the suite's
            own limit (MuJoCo 1000, Meta-World 500, DMC 1000 control steps, Adroit 200,
            Shadow Hand 100, panda-gym 50, Stack 100).
        action_repeat: DeepMind Control only: control steps per agent step.
        include_goal: goal-conditioned envs (Shadow Hand) only: append ``desired_goal`` to
            the observation. Default ``False``, the paper's goal-free setting. panda-gym
            always has its goals in the observation (its goal changes every episode).
        task_seed: seed of the environment's fixed task, default ``seed``: Meta-World's
            goal and object placement. Give an evaluation environment the training env's
            seed here, ``make_env(name, seed + 10_000, task_seed=seed)``, so that it
            evaluates the task trained on. Suites without a fixed per-environment task
            (all others: their initial states are drawn anew every episode) ignore it.
        render_mode: ``"rgb_array"``: build the environment to render RGB frames
            (``env.render()``, for videos: gymnasium ids, Meta-World, DeepMind Control and
            panda-gym; MuJoCo renders off-screen through ``MUJOCO_GL``); ``None`` (default):
            the suite's own default, no rendering asked for. Another mode is passed to the
            suite's constructor as it is (panda-gym refuses ``"human"``: it runs headless).
        **env_kwargs: passed to ``gym.make`` (gymnasium ids) or to the task as
            ``task_kwargs`` (DeepMind Control, e.g. ``time_limit`` in seconds).

    Returns:
        A ``gymnasium.Env`` with a flat ``float32`` Box observation and a Box action.

    Raises:
        ValueError: unknown name (the message lists every suite's names), an option
            given for a suite that does not take it, ``max_episode_steps`` or
            ``action_repeat`` < 1, or ``sparse=True`` for a suite without a success
            signal and no ``success_threshold``.
        TypeError: ``name`` is not a string, or ``seed``, ``task_seed``,
            ``max_episode_steps`` or ``action_repeat`` is not an integer.
        SuiteUnavailableError: the suite's package is missing or broken with the
            installed versions (the message names them and the pins to install).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"environment name must be a non-empty string, got {name!r}")
    seed = _integer_or_none(seed, "seed")
    task_seed = _integer_or_none(task_seed, "task_seed")
    max_episode_steps = _integer_or_none(max_episode_steps, "max_episode_steps", minimum=1)
    action_repeat = _integer(action_repeat, "action_repeat", minimum=1)
    if render_mode is not None and render_mode != "rgb_array":  # the suite's own business (panda-gym refuses a GUI)
        env_kwargs["render_mode"] = render_mode
        render_mode = None
    suite = SUITES[env_suite(name)]
    if action_repeat != 1 and suite.name != "dmc":
        raise ValueError(f"action_repeat is only supported for DeepMind Control ('dmc/...'), not {name!r}")
    if sparse and success_threshold is None and suite.has_success is False:
        with_success = ", ".join(repr(s.pattern) for s in SUITES.values() if s.has_success)
        raise ValueError(
            f"sparse=True needs a task-success signal, and {name!r} ({suite.name}) reports none; "
            "pass success_threshold= to define success as a step reward >= threshold, or use a "
            f"suite with success ({with_success})"
        )

    options = BuildOptions(
        max_episode_steps=max_episode_steps,
        action_repeat=action_repeat,
        include_goal=include_goal,
        task_seed=task_seed,
        env_kwargs=env_kwargs,
        render_mode=render_mode,
    )
    try:
        env = suite.build(suite, name, seed, options)
    except UnknownEnvironmentError as err:
        prefixes = " and ".join(repr(p) for p in SUPPORTED_PREFIXES)
        raise UnknownEnvironmentError(
            f"{err}. Supported: {supported_names()}. Names with the prefixes {prefixes} are resolved by "
            "make_env; any other name must be a registered gymnasium id"
        ) from None
    if sparse and success_threshold is None and suite.has_success is None:
        spec = env.spec
        if spec is not None and isinstance(spec.entry_point, str) and spec.entry_point.startswith("gymnasium.envs."):
            env.close()
            raise ValueError(
                f"sparse=True needs a task-success signal, and gymnasium's {name!r} reports none; "
                "pass success_threshold= to define success as a step reward >= threshold"
            )

    if not isinstance(env.action_space, spaces.Box):
        raise ValueError(  # noqa: TRY004 - documented as ValueError: a name of the wrong kind
            f"{name!r} has a non-Box action space {env.action_space}; ace-plug needs continuous actions"
        )
    env = Float32Observation(env)
    env = SuccessInfo(env, success_threshold)
    if sparse:
        env = SparseReward(env)
    if normalize_actions:
        shape = env.action_space.shape
        env = gym.wrappers.RescaleAction(env, np.full(shape, -1.0, np.float32), np.full(shape, 1.0, np.float32))
    return SeededFirstReset(env, seed)
