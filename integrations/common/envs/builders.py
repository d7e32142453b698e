"""Builders of the suites that are gymnasium ids or Meta-World tasks, with the version
diagnostics of each.

* **Meta-World** (v3, ``metaworld/<task>``, with or without the ``-v3`` suffix): a single
  task with a *fixed* goal and object placement, observable goal, as in the paper
  (``gym.make("Meta-World/goal_observable", env_name=..., seed=...)``). Meta-World's own
  ``reset(seed=)`` ignores its seed, so the fixed task is drawn once from ``task_seed``
  (default: ``seed``) when the environment is built, and every reset starts from it;
  ``reset(seed=s)`` reseeds the environment's generator and spaces but keeps the task
  (so an evaluation environment built with another ``seed`` but the same ``task_seed``
  evaluates the task it trained on). Episodes are truncated at
  :data:`METAWORLD_MAX_STEPS` steps.
* **Meta-World, varied goals** (``metaworld-varied/<task>``): the same goal-observable task,
  but every reset draws a new goal and object placement from the environment's generator
  (Meta-World's own random reset space, as its MT1 benchmark varies them), so
  ``reset(seed=s)`` gives the placement of ``s`` and an evaluation over several seeded
  episodes scores a *fraction* of placements solved, not the 0 or 1 of one fixed goal.
* **gymnasium ids** (MuJoCo locomotion, Adroit, Shadow Hand, any other registered id):
  ``gym.make``, registering gymnasium-robotics' ids on demand
  (:func:`ensure_registered`).
* **Shadow Dexterous Hand** (``HandManipulate*``, ``HandReach*``): goal-conditioned
  environments with a Dict observation. As in the paper, the agent is trained *without goal
  information*: only the ``observation`` part is kept (61 numbers for the manipulation
  tasks); ``include_goal=True`` appends ``desired_goal``. Note that gymnasium-robotics'
  plain ids give the suite's own sparse reward (-1 / 0); its ``...Dense-v1`` ids are dense.
  The same applies to any other environment with a Dict observation holding
  ``observation`` (e.g. the Fetch tasks).
* **Adroit** (``AdroitHand*-v1``): gymnasium-robotics' dense-reward versions, which report
  ``info["success"]`` themselves.

Version diagnostics: Meta-World 3.0 fails from mujoco 3.17 on (its mocap weld data has
another size) and gymnasium-robotics' Shadow Hand from mujoco 3.12 on (its joint-type
check no longer matches mujoco's enums); both failures become a
:class:`~integrations.common.envs.spec.SuiteUnavailableError` that names the installed
versions and the suite's pins (:meth:`~integrations.common.envs.spec.Suite.unavailable`).
"""

from __future__ import annotations

import difflib
import re
import warnings
from typing import TYPE_CHECKING, Any

import gymnasium as gym
from gymnasium import spaces

from integrations.common.envs.spec import (
    BuildOptions,
    SuiteUnavailableError,
    UnknownEnvironmentError,
)
from integrations.common.envs.wrappers import DictObservationPart

if TYPE_CHECKING:
    from integrations.common.envs.spec import Suite

__all__ = [
    "METAWORLD_MAX_STEPS",
    "METAWORLD_VARIED_PREFIX",
    "METAWORLD_PREFIX",
    "build_gymnasium",
    "build_metaworld",
    "ensure_registered",
]

#: Name prefix of the Meta-World suite.
METAWORLD_PREFIX = "metaworld/"
#: Name prefix of the Meta-World suite with a new goal and object placement every episode.
METAWORLD_VARIED_PREFIX = "metaworld-varied/"
#: Episode length of a Meta-World task (steps; Meta-World's own ``max_path_length``).
METAWORLD_MAX_STEPS = 500
#: gymnasium ids that gymnasium-robotics registers.
_ROBOTICS_PREFIXES = ("Adroit", "Hand", "Fetch")
#: The fix for a gymnasium-robotics id outside the registry's suites (e.g. Fetch), whose
#: entry (the catch-all ``gymnasium`` suite) names no extra.
_ROBOTICS_FIX = "pip install 'ace-plug[robotics]' (gymnasium-robotics with mujoco<3.12)"


def _robotics_missing(name: str) -> str:
    return f"{name} needs gymnasium-robotics, which cannot be imported"


def _robotics_unavailable(suite: Suite, problem: str) -> SuiteUnavailableError:
    """``suite``'s own diagnosis (installed versions, its pins), or the robotics fix for a
    gymnasium-robotics id of the catch-all suite."""
    if suite.extra is not None:
        return suite.unavailable(problem)
    return SuiteUnavailableError(f"{problem}. Fix: {_ROBOTICS_FIX}")


class _MetaWorldFixedTask(gym.Wrapper):
    """Gives Meta-World's goal-observable env gymnasium seeding, keeping its fixed task.

    Meta-World's ``reset`` ignores ``seed``; here ``reset(seed=s)`` reseeds the env's own
    generator and spaces (``env.seed(s)``) while the task drawn at construction stays.
    """

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self.env.unwrapped.seed(seed)  # type: ignore[attr-defined]
        return self.env.reset(options=options)


class _MetaWorldVariedGoals(gym.Wrapper):
    """Meta-World's goal-observable env with a new goal and object placement at every
    reset, drawn from the env's seeded generator (``reset(seed=s)``: the placement of ``s``;
    an unseeded reset: the generator's next draw)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        inner = env.unwrapped
        inner._freeze_rand_vec = False  # type: ignore[attr-defined]  # draw at every reset ...
        inner.seeded_rand_vec = True  # type: ignore[attr-defined]  # ... from the env's np_random

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self.env.unwrapped.seed(seed)  # type: ignore[attr-defined]
        return self.env.reset(options=options)


def _metaworld_task(name: str) -> str:
    task = name.split("/", 1)[1]
    task = re.sub(r"-goal-(observable|hidden)$", "", task)
    if not task.endswith("-v3"):
        task += "-v3"
    return task


def build_metaworld(suite: Suite, name: str, seed: int | None, options: BuildOptions) -> gym.Env:
    """Builds ``metaworld/<task>``: the fixed-goal task drawn from ``task_seed`` (default
    ``seed``), truncated at ``max_episode_steps`` (default :data:`METAWORLD_MAX_STEPS`);
    ``metaworld-varied/<task>``: a new goal and object placement at every reset
    (:class:`_MetaWorldVariedGoals`).

    Raises:
        ValueError: ``env_kwargs`` given (Meta-World takes none), or an unknown task (the
            message lists close and all known tasks).
        SuiteUnavailableError: metaworld is missing, or does not work with the installed
            mujoco.
    """
    if options.env_kwargs:
        raise ValueError(f"Meta-World takes no extra keyword arguments, got {sorted(options.env_kwargs)}")
    try:
        import metaworld
    except ImportError as err:
        raise suite.unavailable("Meta-World needs metaworld, which cannot be imported") from err
    task = _metaworld_task(name)
    known = sorted(metaworld.ALL_V3_ENVIRONMENTS)
    if task not in known:
        close = difflib.get_close_matches(task, known, n=3)
        raise ValueError(
            f"unknown Meta-World task {name!r}"
            + (f"; did you mean {', '.join(name.split('/', 1)[0] + '/' + c[:-3] for c in close)}?" if close else "")
            + f" Known tasks: {', '.join(t[:-3] for t in known)}"
        )
    tseed = seed if options.task_seed is None else options.task_seed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Meta-World's spaces trip gymnasium's passive checker
        try:
            render: dict[str, Any] = {"render_mode": options.render_mode} if options.render_mode else {}
            env = gym.make("Meta-World/goal_observable", env_name=task, seed=tseed, disable_env_checker=True, **render)
        except ValueError as err:
            if "broadcast" in str(err):
                raise suite.unavailable(
                    "Meta-World fails to build: its mocap weld data has another size in mujoco 3.17 and later"
                ) from err
            raise
    if options.max_episode_steps is not None:
        env.unwrapped.max_path_length = int(options.max_episode_steps)  # type: ignore[attr-defined]
    if name.startswith(METAWORLD_VARIED_PREFIX):
        return _MetaWorldVariedGoals(env)
    return _MetaWorldFixedTask(env)


def ensure_registered(name: str) -> None:
    """Registers gymnasium-robotics' ids when ``name`` is not a registered gymnasium id yet.

    Raises:
        UnknownEnvironmentError: ``name`` is not registered, even after registering
            gymnasium-robotics' ids (the message suggests close registered ids).
        SuiteUnavailableError: ``name`` looks like a gymnasium-robotics id (``Adroit...``,
            ``Hand...``, ``Fetch...``) and gymnasium-robotics is not installed.
    """
    if name in gym.registry:
        return
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import gymnasium_robotics

            gym.register_envs(gymnasium_robotics)
    except ImportError as err:
        if name.startswith(_ROBOTICS_PREFIXES):
            raise SuiteUnavailableError(f"{_robotics_missing(name)}: {_ROBOTICS_FIX}") from err
    if name not in gym.registry:
        if ":" in name:  # gymnasium's "module:EnvId": an id never names a module to import
            module, _, env_id = name.partition(":")
            raise UnknownEnvironmentError(
                f"unknown environment {name!r}: environment ids are plain names and never name a module to import; "
                f"import the package that registers it explicitly (the agents' and the study's --gym-packages "
                f"{module} --env {env_id}, or `import {module}` before make_env)"
            )
        close = difflib.get_close_matches(name, list(gym.registry), n=3)
        raise UnknownEnvironmentError(
            f"unknown environment {name!r}: not a registered gymnasium id"
            + (f"; did you mean {', '.join(close)}?" if close else "")
            + "; an id of your own package needs the package imported first (the agents' and the study's "
            "--gym-packages <package>)"
        )


def build_gymnasium(suite: Suite, name: str, seed: int | None, options: BuildOptions) -> gym.Env:
    """Builds a registered gymnasium id with ``gym.make`` (``env_kwargs`` passed on); keeps
    the ``observation`` part of a goal-conditioned Dict observation (see the module notes).

    ``seed`` is not used here: :func:`~integrations.common.envs.make_env` seeds the first
    reset.

    Raises:
        UnknownEnvironmentError: ``name`` is not a registered id.
        SuiteUnavailableError: gymnasium-robotics is missing, or a Shadow Hand / Fetch task
            does not build with the installed mujoco.
    """
    try:
        ensure_registered(name)
    except SuiteUnavailableError as err:
        raise _robotics_unavailable(suite, _robotics_missing(name)) from err
    kwargs = dict(options.env_kwargs)
    if options.max_episode_steps is not None:
        kwargs["max_episode_steps"] = options.max_episode_steps
    if options.render_mode is not None:
        kwargs["render_mode"] = options.render_mode
    with warnings.catch_warnings():
        # gymnasium-robotics warns about Adroit's v1 reward history on every make.
        warnings.filterwarnings("ignore", message=".*reward functions were updated.*")
        try:
            env = gym.make(name, **kwargs)
        except AssertionError as err:
            if name.startswith(("Hand", "Fetch")):
                raise _robotics_unavailable(
                    suite,
                    f"{name} fails to build: gymnasium-robotics' joint-type check no longer matches "
                    "mujoco's enums from mujoco 3.12 on",
                ) from err
            raise
    if isinstance(env.observation_space, spaces.Dict) and "observation" in env.observation_space.spaces:
        env = DictObservationPart(env, include_goal=options.include_goal)
    return env
