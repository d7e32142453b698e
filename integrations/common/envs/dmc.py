"""DeepMind Control as gymnasium environments: :class:`DMCEnv` and the ``dmc/`` builder.

``dmc/<domain>-<task>`` names a task of ``dm_control.suite``. :class:`DMCEnv` is a thin
adapter written here rather than taken from ``shimmy`` (which would add a dependency and
still need flattening, a float32 cast and action repeat on top). The observation is the
dm_control observation dict flattened in the task's own key order; the time limit (1000
control steps for the suite's tasks) ends an episode as ``truncated``; ``action_repeat``
repeats each action and sums the rewards. Rendering is never needed here; nothing sets
``MUJOCO_GL`` (pixel observations are :mod:`integrations.common.pixels`' business).
"""

from __future__ import annotations

import difflib
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from integrations.common.envs.spec import BuildOptions, SuiteUnavailableError

if TYPE_CHECKING:
    from integrations.common.envs.spec import Suite

__all__ = ["DMC_PREFIX", "DMCEnv", "build_dmc"]

#: Name prefix of the DeepMind Control suite.
DMC_PREFIX = "dmc/"


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{what} must be an integer >= 1, got {value!r}")
    return int(value)


#: ``(height, width)`` of :meth:`DMCEnv.render`'s frames (dm_control's default size).
RENDER_SIZE: tuple[int, int] = (240, 320)


class DMCEnv(gym.Env[np.ndarray[Any, Any], np.ndarray[Any, Any]]):
    """A DeepMind Control suite task as a gymnasium environment.

    * observation: the dm_control observation dict flattened (each entry raveled,
      scalars as one number) in the task's own, fixed key order, as ``float32``;
    * action: a ``float32`` Box with the bounds of the task's action spec;
    * an episode that reaches dm_control's time limit (1000 control steps for the
      suite's tasks) ends with ``truncated=True``; ``terminated`` is only set by a task
      termination (a final discount of 0), which the standard tasks never give;
    * ``action_repeat`` applies each action that many control steps, summing rewards;
    * ``max_episode_steps`` (agent steps, after action repeat) truncates earlier;
    * seeding: ``task_kwargs={"random": seed}`` at construction, and ``reset(seed=s)``
      reseeds the task's generator, so it starts as a fresh ``DMCEnv(..., seed=s)`` does.

    Args:
        domain: dm_control domain, e.g. ``"cheetah"``.
        task: task of the domain, e.g. ``"run"``.
        seed: seed of the task's random generator (``None``: unseeded).
        action_repeat: control steps per agent step (>= 1).
        max_episode_steps: optional earlier truncation, in agent steps.
        task_kwargs: more keyword arguments for the task (e.g. ``time_limit`` in seconds).
        render_mode: ``"rgb_array"``: :meth:`render` returns the frame of camera 0
            (:data:`RENDER_SIZE`, MuJoCo's off-screen rendering: ``MUJOCO_GL``); ``None``:
            no rendering.

    Raises:
        ValueError: ``action_repeat`` or ``max_episode_steps`` is not an integer >= 1.
        SuiteUnavailableError: dm_control is not installed.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # gym.Env declares it an instance variable

    def __init__(
        self,
        domain: str,
        task: str,
        seed: int | None = None,
        *,
        action_repeat: int = 1,
        max_episode_steps: int | None = None,
        task_kwargs: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"DMCEnv renders rgb_array frames only, got render_mode={render_mode!r}")
        action_repeat = _positive_int(action_repeat, "action_repeat")
        if max_episode_steps is not None:
            max_episode_steps = _positive_int(max_episode_steps, "max_episode_steps")
        suite = _import_dm_control_suite()
        kwargs = dict(task_kwargs or {})
        kwargs["random"] = seed
        self._env = suite.load(domain, task, task_kwargs=kwargs)
        self.domain, self.task = domain, task
        self.action_repeat = action_repeat
        self.max_episode_steps = max_episode_steps
        self._obs_keys = tuple(self._env.observation_spec().keys())
        dim = sum(int(np.prod(spec.shape)) for spec in self._env.observation_spec().values())
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        a = self._env.action_spec()
        self.action_space = spaces.Box(
            np.broadcast_to(a.minimum, a.shape).astype(np.float32),
            np.broadcast_to(a.maximum, a.shape).astype(np.float32),
            dtype=np.float32,
        )
        self._steps = 0
        self._needs_reset = True
        self.render_mode = render_mode
        fps = 1.0 / (float(self._env.control_timestep()) * action_repeat)
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": max(1, round(fps))}

    @property
    def dm_env(self) -> Any:
        """The wrapped ``dm_control.rl.control.Environment``."""
        return self._env

    def _flatten(self, observation: Mapping[str, Any]) -> np.ndarray[Any, Any]:
        return np.concatenate(
            [np.asarray(observation[k], dtype=np.float32).reshape(-1) for k in self._obs_keys]
        )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray[Any, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._env.task.random.seed(seed)
        time_step = self._env.reset()
        self._steps = 0
        self._needs_reset = False
        return self._flatten(time_step.observation), {}

    def step(self, action: np.ndarray[Any, Any]) -> tuple[np.ndarray[Any, Any], float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("DMCEnv.step called before reset() or after the episode ended")
        action = np.asarray(action, dtype=np.float64)
        reward = 0.0
        for _ in range(self.action_repeat):
            time_step = self._env.step(action)
            reward += float(time_step.reward or 0.0)
            if time_step.last():
                break
        self._steps += 1
        terminated = bool(time_step.last() and time_step.discount == 0.0)
        truncated = bool(time_step.last() and not terminated)
        if self.max_episode_steps is not None and self._steps >= self.max_episode_steps and not terminated:
            truncated = True
        self._needs_reset = terminated or truncated
        info = {"discount": float(time_step.discount if time_step.discount is not None else 1.0)}
        return self._flatten(time_step.observation), reward, terminated, truncated, info

    def render(self) -> np.ndarray[Any, Any] | None:
        """The frame of camera 0, ``(height, width, 3)`` uint8 (:data:`RENDER_SIZE`), with
        ``render_mode="rgb_array"``; None otherwise."""
        if self.render_mode != "rgb_array":
            return None
        height, width = RENDER_SIZE
        return np.asarray(self._env.physics.render(height=height, width=width, camera_id=0))

    def close(self) -> None:
        self._env.close()


def _import_dm_control_suite(suite: Suite | None = None) -> Any:
    try:
        with warnings.catch_warnings():  # glfw warns that there is no display; we never render
            warnings.simplefilter("ignore")
            from dm_control import suite as dm_suite
    except ImportError as err:
        problem = "DeepMind Control needs dm_control, which cannot be imported"
        if suite is not None:
            raise suite.unavailable(problem) from err
        raise SuiteUnavailableError(f"{problem}: pip install 'ace-plug[dmc]'") from err
    return dm_suite


def build_dmc(suite: Suite, name: str, seed: int | None, options: BuildOptions) -> gym.Env:
    """Builds ``dmc/<domain>-<task>`` as a :class:`DMCEnv` (``env_kwargs`` go to the task).

    Raises:
        ValueError: not a task of ``dm_control.suite`` (the message lists close and all
            known names).
        SuiteUnavailableError: dm_control is missing.
    """
    dm_suite = _import_dm_control_suite(suite)
    spec = name[len(DMC_PREFIX):]
    domain, sep, task = spec.partition("-")
    known = [f"{d}-{t}" for d, t in dm_suite.ALL_TASKS]
    if not sep or (domain, task) not in dm_suite.ALL_TASKS:
        close = difflib.get_close_matches(spec, known, n=3)
        raise ValueError(
            f"unknown DeepMind Control task {name!r} (write dmc/<domain>-<task>)"
            + (f"; did you mean {', '.join(DMC_PREFIX + c for c in close)}?" if close else "")
            + f" Known: {', '.join(known)}"
        )
    return DMCEnv(
        domain,
        task,
        seed,
        action_repeat=options.action_repeat,
        max_episode_steps=options.max_episode_steps,
        task_kwargs=options.env_kwargs,
        render_mode=options.render_mode,
    )
