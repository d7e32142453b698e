"""The panda-gym suite (pybullet): ``panda/Panda<Task>-v3`` and its builder.

panda-gym (Gallouédec et al. 2021, "panda-gym: Open-source goal-conditioned environments
for robotic learning") is one of the paper's sources of sparse-reward tasks. Here:

* **names**: ``panda/PandaReach-v3``, ``panda/PandaPush-v3``, ``panda/PandaSlide-v3``,
  ``panda/PandaPickAndPlace-v3``, ``panda/PandaStack-v3`` (end-effector control, the
  paper's setting), and the same tasks with joint control (``panda/PandaReachJoints-v3``,
  ...). panda-gym's own ids (``PandaReach-v3``, once ``panda_gym`` is imported) build the
  same environment. panda-gym's ``...Dense-v3`` ids are refused: the reward is chosen by
  ``sparse=`` instead. ``PandaFlip-v3`` is left out: panda-gym 3.0.7 does not build it
  (pybullet cannot load its texture).
* **observation**: panda-gym's goal-conditioned Dict observation flattened, in the order
  ``observation``, ``achieved_goal``, ``desired_goal`` (:data:`PANDA_OBSERVATION_KEYS`):
  the goal is drawn anew every episode, so unlike the Shadow Hand tasks it is always part
  of the observation (``include_goal`` is ignored).
* **reward**: always built with panda-gym's ``reward_type="dense"`` (minus the distance
  of the achieved to the desired goal); ``make_env(..., sparse=True)`` replaces it by
  ``1.0`` when panda-gym's ``is_success`` holds on the step and ``0.0`` otherwise
  (:class:`~integrations.common.envs.wrappers.SparseReward`). panda-gym's *own* sparse
  reward is ``-1`` / ``0`` (``-(distance > threshold)``): ours is that reward plus one,
  so that the success-only reward of every suite here reads the same.
* **success**: ``info["success"]`` is panda-gym's ``info["is_success"]``, which is
  ``task.is_success(achieved_goal, desired_goal)``: the distance of the two below the
  task's threshold (5 cm; 10 cm for Stack, whose goal holds both cubes' positions). panda-gym ends an episode with ``terminated=True``
  on the first success step; episodes are otherwise truncated at 50 steps (100 for
  Stack), or at ``max_episode_steps``.
* **seeding**: panda-gym's ``reset(seed=None)`` draws the next goal from a *fresh,
  unseeded* generator (``seeding.np_random(None)``). :class:`_ChainedResetSeeds` gives
  every unseeded reset a seed drawn from a generator that the last seeded reset seeded,
  so the whole sequence of episodes after ``make_env(name, seed)`` is reproducible.
* **headless**: pybullet runs in ``DIRECT`` mode (panda-gym's ``render_mode="rgb_array"``
  with the ``"Tiny"`` renderer); ``render_mode="human"`` and ``renderer="OpenGL"``, which
  open a GUI window, are refused.
"""

from __future__ import annotations

import difflib
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from integrations.common.envs.spec import BuildOptions
from integrations.common.envs.wrappers import DictObservationPart

if TYPE_CHECKING:
    from integrations.common.envs.spec import Suite

__all__ = [
    "PANDA_OBSERVATION_KEYS",
    "PANDA_PREFIX",
    "PANDA_TASKS",
    "build_panda",
    "panda_gym_id",
]

#: Name prefix of the panda-gym suite.
PANDA_PREFIX = "panda/"
#: The panda-gym tasks of the paper, in the README's order.
PANDA_TASKS: tuple[str, ...] = ("Reach", "Push", "Slide", "PickAndPlace", "Stack")
#: The parts of panda-gym's Dict observation, in the order they are flattened.
PANDA_OBSERVATION_KEYS: tuple[str, ...] = ("observation", "achieved_goal", "desired_goal")
#: panda-gym's ids this suite builds (end-effector and joint control; dense reward).
_KNOWN_IDS: tuple[str, ...] = tuple(
    f"Panda{task}{control}-v3" for task in PANDA_TASKS for control in ("", "Joints")
)
#: ``env_kwargs`` that would change what this suite promises (the reward, headless mode).
_GUI_OPTIONS = {"render_mode": "rgb_array", "renderer": "Tiny"}


def panda_gym_id(name: str) -> str:
    """panda-gym's id of ``name`` (``panda/PandaPush-v3`` or ``PandaPush-v3``).

    Raises:
        ValueError: not one of the suite's tasks (the message says why for panda-gym's
            ``Dense`` ids and for Flip, and lists close and all known names).

    >>> panda_gym_id("panda/PandaPush-v3"), panda_gym_id("PandaReachJoints-v3")
    ('PandaPush-v3', 'PandaReachJoints-v3')
    """
    task = name[len(PANDA_PREFIX):] if name.startswith(PANDA_PREFIX) else name
    if task in _KNOWN_IDS:
        return task
    if task.replace("Dense-v3", "-v3") in _KNOWN_IDS:
        raise ValueError(
            f"{name!r}: the reward is chosen by make_env's sparse= flag (dense by default), so use "
            f"{PANDA_PREFIX + task.replace('Dense-v3', '-v3')!r} instead of panda-gym's Dense id"
        )
    if task.startswith("PandaFlip"):
        raise ValueError(f"{name!r} is left out: panda-gym 3.0.7 does not build it (pybullet cannot load its texture)")
    close = difflib.get_close_matches(task, _KNOWN_IDS, n=3)
    raise ValueError(
        f"unknown panda-gym task {name!r}"
        + (f"; did you mean {', '.join(PANDA_PREFIX + c for c in close)}?" if close else "")
        + f" Known tasks: {', '.join(PANDA_PREFIX + t for t in _KNOWN_IDS)}"
    )


class _ChainedResetSeeds(gym.Wrapper):
    """Gives each unseeded ``reset()`` a seed drawn from the last seeded reset's generator.

    panda-gym seeds its task's goal generator at every ``reset`` with the seed it is
    given, and with fresh OS entropy when given none; this makes ``reset()`` after
    ``reset(seed=s)`` reproducible, as gymnasium's contract expects.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._seeds: np.random.Generator | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
        elif self._seeds is not None:
            seed = int(self._seeds.integers(2**31 - 1))
        return self.env.reset(seed=seed, options=options)


def build_panda(suite: Suite, name: str, seed: int | None, options: BuildOptions) -> gym.Env:
    """Builds ``panda/Panda<Task>-v3``: panda-gym's dense-reward task in pybullet's
    headless ``DIRECT`` mode, its Dict observation flattened as ``observation``,
    ``achieved_goal``, ``desired_goal`` (see the module notes).

    ``seed`` is not used here: :func:`~integrations.common.envs.make_env` seeds the first
    reset, and every reset after it draws its seed from that one.

    Args:
        suite: the registry's panda-gym entry (its pins go into the errors).
        name: ``panda/Panda<Task>-v3`` or panda-gym's own id.
        seed: unused (see above).
        options: ``max_episode_steps`` (default panda-gym's 50, 100 for Stack) and
            ``env_kwargs`` for panda-gym's constructor (e.g. ``render_width``).

    Raises:
        ValueError: an unknown task, a ``Dense`` id, Flip, ``reward_type`` in
            ``env_kwargs`` (use ``sparse=``), or ``render_mode`` / ``renderer`` asking for a
            GUI window.
        SuiteUnavailableError: panda-gym (or pybullet) cannot be imported.
    """
    env_id = panda_gym_id(name)
    kwargs = dict(options.env_kwargs)
    if "reward_type" in kwargs:
        raise ValueError(
            f"reward_type={kwargs['reward_type']!r}: panda-gym's reward type is chosen by make_env's sparse= flag "
            "(sparse=True: 1 on success, else 0; default: panda-gym's dense reward)"
        )
    for key, headless in _GUI_OPTIONS.items():
        if kwargs.setdefault(key, headless) != headless:
            raise ValueError(
                f"{key}={kwargs[key]!r} would open a pybullet GUI window; the panda suite runs headless "
                f"({key}={headless!r}, pybullet DIRECT mode)"
            )
    kwargs["reward_type"] = "dense"
    if options.max_episode_steps is not None:
        kwargs["max_episode_steps"] = options.max_episode_steps
    try:
        import panda_gym  # noqa: F401 - registers the Panda*-v3 ids
    except ImportError as err:
        raise suite.unavailable(f"{name} needs panda-gym (and pybullet), which cannot be imported") from err
    env = gym.make(env_id, **kwargs)
    return _ChainedResetSeeds(DictObservationPart(env, keys=PANDA_OBSERVATION_KEYS))
