"""The suite registry: the one place that knows each suite of the paper's benchmarks.

Each :class:`~integrations.common.envs.spec.Suite` of :data:`SUITES` says how its names are
written and recognised (:func:`env_suite`), which of the paper's environments it has and
their shapes, whether it reports task success (what ``sparse=True`` accepts, see
:data:`SPARSE_UNSUPPORTED_SUITES`), the packages and versions it needs (quoted by the
error messages), and its builder. The README's table of suites is
:func:`suite_table_markdown` (a test holds them equal), and the versions here equal the
extras' pins in ``pyproject.toml`` (a test holds that too).

To add a suite: write its builder (``build(suite, name, seed, options) -> gym.Env``), add
an entry here, and paste the new :func:`suite_table_markdown` into the README.
"""

from __future__ import annotations

import gymnasium as gym

from integrations.common.envs.builders import (
    METAWORLD_MAX_STEPS,
    METAWORLD_PREFIX,
    METAWORLD_VARIED_PREFIX,
    build_gymnasium,
    build_metaworld,
)
from integrations.common.envs.dmc import DMC_PREFIX, build_dmc
from integrations.common.envs.panda import PANDA_PREFIX, PANDA_TASKS, build_panda
from integrations.common.envs.spec import Suite

__all__ = [
    "FALLBACK_SUITE",
    "SPARSE_UNSUPPORTED_SUITES",
    "SUITES",
    "SUPPORTED_PREFIXES",
    "env_suite",
    "list_suites",
    "suite_table_markdown",
    "supported_names",
]

#: The pin every MuJoCo-based extra shares: Meta-World 3.0 breaks from mujoco 3.17 and
#: gymnasium-robotics' Shadow Hand from 3.12; dm_control >= 1.0.45 needs mujoco 4.
MUJOCO_PIN = "mujoco>=3.3,<3.12"

#: The suites :func:`~integrations.common.envs.make_env` builds, by short name, in the
#: order of the README's table; the last one takes every name no other suite claims.
SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite(
            name="mujoco",
            title="MuJoCo",
            pattern="<Name>-v5",
            examples=("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5"),
            shapes=((17, 6), (11, 3), (17, 6), (105, 8), (348, 17)),
            has_success=False,
            extra="agents",
            requires=("gymnasium[mujoco]>=1.0", MUJOCO_PIN),
            build=build_gymnasium,
            entry_points=("gymnasium.envs.mujoco",),
        ),
        Suite(
            name="metaworld",
            title=f"Meta-World v3 (fixed goal, {METAWORLD_MAX_STEPS} steps)",
            pattern=f"{METAWORLD_PREFIX}<task>",
            examples=tuple(
                METAWORLD_PREFIX + task
                for task in (
                    "pick-place-wall", "assembly", "basketball", "hammer", "stick-pull",
                    "disassemble", "coffee-push", "hand-insert", "door-open", "reach",
                )
            ),
            shapes=((39, 4),) * 10,
            has_success=True,
            extra="metaworld",
            requires=("metaworld>=3.0,<3.1", MUJOCO_PIN),
            build=build_metaworld,
            prefixes=(METAWORLD_PREFIX,),
        ),
        Suite(
            name="metaworld_varied",
            title=f"Meta-World v3 (varied goals: a new one every episode, {METAWORLD_MAX_STEPS} steps)",
            pattern=f"{METAWORLD_VARIED_PREFIX}<task>",
            examples=tuple(METAWORLD_VARIED_PREFIX + task for task in ("reach", "push", "door-open", "hammer")),
            shapes=((39, 4),) * 4,
            has_success=True,
            extra="metaworld",
            requires=("metaworld>=3.0,<3.1", MUJOCO_PIN),
            build=build_metaworld,
            prefixes=(METAWORLD_VARIED_PREFIX,),
        ),
        Suite(
            name="dmc",
            title="DeepMind Control",
            pattern=f"{DMC_PREFIX}<domain>-<task>",
            examples=tuple(
                DMC_PREFIX + task
                for task in ("cheetah-run", "walker-run", "quadruped-walk", "humanoid-run", "finger-turn_hard")
            ),
            shapes=((17, 6), (24, 6), (78, 12), (67, 21), (12, 2)),
            has_success=False,
            extra="dmc",
            requires=("dm_control>=1.0.20,<1.0.45", MUJOCO_PIN),
            build=build_dmc,
            prefixes=(DMC_PREFIX,),
        ),
        Suite(
            name="adroit",
            title="Adroit",
            pattern="AdroitHand<Task>-v1",
            examples=("AdroitHandDoor-v1", "AdroitHandHammer-v1", "AdroitHandPen-v1", "AdroitHandRelocate-v1"),
            shapes=((39, 28), (46, 26), (45, 24), (39, 30)),
            has_success=True,
            extra="robotics",
            requires=("gymnasium-robotics>=1.3", MUJOCO_PIN),
            build=build_gymnasium,
            prefixes=("AdroitHand",),
        ),
        Suite(
            name="shadow_hand",
            title="Shadow Hand (goal-free, as in the paper)",
            pattern="HandManipulate<Object>-v1",
            examples=("HandManipulateBlock-v1", "HandManipulateEgg-v1", "HandManipulatePen-v1"),
            shapes=((61, 20),) * 3,
            has_success=True,
            extra="robotics",
            requires=("gymnasium-robotics>=1.3", MUJOCO_PIN),
            build=build_gymnasium,
            prefixes=("HandManipulate", "HandReach"),
        ),
        Suite(
            name="panda",
            title="panda-gym (pybullet, headless; goal in the observation)",
            pattern=f"{PANDA_PREFIX}Panda<Task>-v3",
            examples=tuple(f"{PANDA_PREFIX}Panda{task}-v3" for task in PANDA_TASKS),
            shapes=((12, 3), (24, 3), (24, 3), (25, 4), (43, 4)),
            has_success=True,
            extra="panda",
            requires=("panda-gym>=3.0.7,<3.1", "pybullet>=3.2.7"),
            build=build_panda,
            prefixes=(PANDA_PREFIX,),
            entry_points=("panda_gym.",),
        ),
        Suite(
            name="gymnasium",
            title="any other gymnasium id",
            pattern="<registered id>",
            examples=("Pendulum-v1",),
            shapes=((3, 1),),
            has_success=None,
            extra=None,
            requires=("gymnasium>=1.0",),
            build=build_gymnasium,
        ),
    )
}

#: The suite of every name that no other suite claims.
FALLBACK_SUITE = "gymnasium"

#: Name prefixes that :func:`~integrations.common.envs.make_env` resolves itself; any
#: other name must be a registered gymnasium id (gymnasium-robotics' ids are registered
#: on demand).
SUPPORTED_PREFIXES: tuple[str, ...] = (METAWORLD_PREFIX, DMC_PREFIX, PANDA_PREFIX)

#: Suites whose environments report no task success: ``sparse=True`` needs a
#: ``success_threshold`` there.
SPARSE_UNSUPPORTED_SUITES: frozenset[str] = frozenset(
    name for name, suite in SUITES.items() if suite.has_success is False
)


def list_suites() -> dict[str, Suite]:
    """The suites :func:`~integrations.common.envs.make_env` builds, by short name, with
    the paper's examples.

    >>> sorted(list_suites())
    ['adroit', 'dmc', 'gymnasium', 'metaworld', 'metaworld_varied', 'mujoco', 'panda', 'shadow_hand']
    >>> list_suites()["dmc"].examples[0]
    'dmc/cheetah-run'
    """
    return dict(SUITES)


def env_suite(name: str) -> str:
    """The short suite name of an environment name (a key of :func:`list_suites`).

    Classifies by the name alone (its prefix, or the entry point it is registered with),
    without building the environment.

    Raises:
        TypeError: ``name`` is not a string.

    >>> env_suite("dmc/cheetah-run"), env_suite("metaworld/reach"), env_suite("HalfCheetah-v5")
    ('dmc', 'metaworld', 'mujoco')
    >>> env_suite("AdroitHandDoor-v1"), env_suite("HandManipulateBlock-v1"), env_suite("Pendulum-v1")
    ('adroit', 'shadow_hand', 'gymnasium')
    >>> env_suite("panda/PandaPush-v3")
    'panda'
    """
    if not isinstance(name, str):
        raise TypeError(f"environment name must be a string, got {type(name).__name__} {name!r}")
    spec = gym.registry.get(name)
    entry_point = spec.entry_point if spec is not None and isinstance(spec.entry_point, str) else None
    for suite in SUITES.values():
        if suite.matches(name, entry_point):
            return suite.name
    return FALLBACK_SUITE


def supported_names() -> str:
    """One line naming each suite's pattern and first example, for error messages.

    >>> supported_names().split("; ")[1]
    "Meta-World v3 (fixed goal, 500 steps) 'metaworld/<task>' (e.g. 'metaworld/pick-place-wall')"
    """
    return "; ".join(f"{s.title} {s.pattern!r} (e.g. {s.examples[0]!r})" for s in SUITES.values())


def _cell_dims(shapes: tuple[tuple[int, int], ...]) -> str:
    dims = [f"{obs}/{act}" for obs, act in shapes]
    return dims[0] if len(set(dims)) == 1 else ", ".join(dims)


def suite_table_markdown(max_examples: int = 5) -> str:
    """The README's table of suites, generated from :data:`SUITES`.

    One row per suite: its title, its name pattern with up to ``max_examples`` of the
    paper's environments, their observation / action dims (one pair when all are equal),
    whether ``info["success"]`` is reported (which ``sparse=True`` needs), and the extra
    and pinned versions it needs.

    Raises:
        ValueError: ``max_examples`` < 1.

    >>> print(suite_table_markdown().splitlines()[5])
    | DeepMind Control | `dmc/<domain>-<task>`, e.g. `dmc/cheetah-run`, `dmc/walker-run`, `dmc/quadruped-walk`, `dmc/humanoid-run`, `dmc/finger-turn_hard` | 17/6, 24/6, 78/12, 67/21, 12/2 | no | `ace-plug[dmc]`: `dm_control>=1.0.20,<1.0.45`, `mujoco>=3.3,<3.12` |
    """
    if isinstance(max_examples, bool) or not isinstance(max_examples, int) or max_examples < 1:
        raise ValueError(f"max_examples must be an integer >= 1, got {max_examples!r}")
    success = {True: "yes", False: "no", None: "if the env reports it"}
    rows = ["| suite | names | obs / act | success | install (pins) |", "|---|---|---|---|---|"]
    for suite in SUITES.values():
        shown = suite.examples[:max_examples]
        names = f"`{suite.pattern}`, e.g. " + ", ".join(f"`{e}`" for e in shown)
        if len(suite.examples) > len(shown):
            names += ", ..."
        target = f"ace-plug[{suite.extra}]" if suite.extra else "ace-plug"
        install = f"`{target}`: " + ", ".join(f"`{r}`" for r in suite.requires)
        dims = _cell_dims(suite.shapes[: len(shown)])
        rows.append(f"| {suite.title} | {names} | {dims} | {success[suite.has_success]} | {install} |")
    return "\n".join(rows)
