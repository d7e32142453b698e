"""Tests of the environment factory ``integrations.common.envs`` (paper, Appendix
"Environment setup"): every suite resets, steps, has the known shapes, is seeded, reports
success where it should, and ``sparse=True`` really is success-only; the suite registry
agrees with the built environments and with ``pyproject.toml``'s pins, and its version
diagnostics name the installed versions and the fix."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from integrations.common.envs import (
    SPARSE_UNSUPPORTED_SUITES,
    SUITES,
    SUPPORTED_PREFIXES,
    DictObservationPart,
    DMCEnv,
    SparseReward,
    SuccessInfo,
    Suite,
    SuiteUnavailableError,
    UnknownEnvironmentError,
    env_suite,
    list_suites,
    make_env,
    success_from_info,
    suite_table_markdown,
)
from integrations.common.envs.builders import build_gymnasium


def _make(name: str, seed: int | None = 0, **kwargs: Any) -> gym.Env:
    """make_env; a suite broken by the installed versions fails the test with the reason
    (SuiteUnavailableError names the pin to install): the extras pin working versions, so
    a skip would only hide a broken install."""
    return make_env(name, seed, **kwargs)


# name, observation dim, action dim, reports info["success"]
SUITE_CASES = [
    ("HalfCheetah-v5", 17, 6, False),
    ("Hopper-v5", 11, 3, False),
    ("Walker2d-v5", 17, 6, False),
    ("Ant-v5", 105, 8, False),
    ("Humanoid-v5", 348, 17, False),
    ("Pendulum-v1", 3, 1, False),
    ("metaworld/pick-place-wall", 39, 4, True),
    ("metaworld/reach-v3", 39, 4, True),
    ("dmc/cheetah-run", 17, 6, False),
    ("dmc/walker-run", 24, 6, False),
    ("dmc/quadruped-walk", 78, 12, False),
    ("dmc/humanoid-run", 67, 21, False),
    ("dmc/finger-turn_hard", 12, 2, False),
    ("AdroitHandDoor-v1", 39, 28, True),
    ("AdroitHandHammer-v1", 46, 26, True),
    ("AdroitHandPen-v1", 45, 24, True),
    ("AdroitHandRelocate-v1", 39, 30, True),
    ("HandManipulateBlock-v1", 61, 20, True),
    ("HandManipulateEgg-v1", 61, 20, True),
    ("HandManipulatePen-v1", 61, 20, True),
    ("panda/PandaReach-v3", 12, 3, True),
    ("panda/PandaPush-v3", 24, 3, True),
    ("panda/PandaSlide-v3", 24, 3, True),
    ("panda/PandaPickAndPlace-v3", 25, 4, True),
    ("panda/PandaStack-v3", 43, 4, True),
]


@pytest.mark.parametrize(("name", "obs_dim", "act_dim", "has_success"), SUITE_CASES, ids=[c[0] for c in SUITE_CASES])
def test_env_resets_steps_and_has_known_shapes(name: str, obs_dim: int, act_dim: int, has_success: bool) -> None:
    env = _make(name, seed=0)
    assert isinstance(env, gym.Env)
    assert isinstance(env.observation_space, spaces.Box)
    assert env.observation_space.shape == (obs_dim,)
    assert env.observation_space.dtype == np.float32
    assert isinstance(env.action_space, spaces.Box)
    assert env.action_space.shape == (act_dim,)
    assert env.action_space.dtype == np.float32
    obs, info = env.reset()
    assert obs.shape == (obs_dim,) and obs.dtype == np.float32 and np.all(np.isfinite(obs))
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.shape == (obs_dim,) and obs.dtype == np.float32 and np.all(np.isfinite(obs))
        assert isinstance(reward, float) and np.isfinite(reward)
        assert isinstance(terminated, bool) and isinstance(truncated, bool)
        assert ("success" in info) == has_success
        if has_success:
            assert isinstance(info["success"], bool)
        if terminated or truncated:
            obs, info = env.reset()
    env.close()


# one environment per suite for the seeding checks
SEED_CASES = [
    "HalfCheetah-v5",
    "metaworld/pick-place-wall",
    "dmc/cheetah-run",
    "dmc/finger-turn_hard",
    "AdroitHandDoor-v1",
    "HandManipulateBlock-v1",
    "panda/PandaPush-v3",
]


@pytest.mark.parametrize("name", SEED_CASES)
def test_same_seed_same_first_observation_other_seed_differs(name: str) -> None:
    first = _make(name, seed=3).reset()[0]
    again = _make(name, seed=3).reset()[0]
    other = _make(name, seed=4).reset()[0]
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other), "all these suites randomise the initial state or task"
    # the action space is seeded too: reproducible random warm-up actions
    a1 = _make(name, seed=3).action_space.sample()
    a2 = _make(name, seed=3).action_space.sample()
    np.testing.assert_array_equal(a1, a2)


@pytest.mark.parametrize("name", ["HalfCheetah-v5", "dmc/cheetah-run", "AdroitHandDoor-v1"])
def test_reset_with_seed_matches_a_fresh_env_of_that_seed(name: str) -> None:
    fresh = _make(name, seed=7).reset()[0]
    env = _make(name, seed=0)
    env.reset()
    env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.reset(seed=7)[0], fresh)


def test_same_seed_gives_identical_trajectories() -> None:
    def rollout(seed: int) -> np.ndarray:
        env = _make("dmc/walker-run", seed=seed)
        obs = [env.reset()[0]]
        for _ in range(20):
            obs.append(env.step(env.action_space.sample())[0])
        return np.stack(obs)

    np.testing.assert_array_equal(rollout(11), rollout(11))


# --------------------------------------------------------------------------- Meta-World


def test_metaworld_task_is_fixed_and_seeded_by_task_seed() -> None:
    env = _make("metaworld/pick-place-wall", seed=0)
    first = env.reset()[0]
    for _ in range(3):
        env.step(env.action_space.sample())
    # fixed goal (the paper's setting): every reset starts the same task, even reset(seed=)
    np.testing.assert_array_equal(env.reset()[0], first)
    np.testing.assert_array_equal(env.reset(seed=123)[0], first)
    # the goal (last 3 numbers of the 39) is drawn from the seed
    other = _make("metaworld/pick-place-wall", seed=1).reset()[0]
    assert not np.allclose(first[36:], other[36:])
    # an evaluation env with its own seed but the training task
    eval_env = _make("metaworld/pick-place-wall", seed=1, task_seed=0)
    np.testing.assert_array_equal(eval_env.reset()[0], first)
    # the -v3 suffix is optional
    np.testing.assert_array_equal(_make("metaworld/pick-place-wall-v3", seed=0).reset()[0], first)


def test_metaworld_varied_draws_a_seeded_placement_every_reset() -> None:
    """metaworld-varied/<task>: a new goal (the last 3 of the 39 numbers) at every reset,
    the placement of s on reset(seed=s), so a seeded evaluation of N episodes scores a
    fraction of N placements, the same N at every evaluation."""
    env = _make("metaworld-varied/reach", seed=0)
    goals = [env.reset(seed=s)[0][36:].copy() for s in (1, 2, 3, 1)]
    np.testing.assert_array_equal(goals[0], goals[3])  # reset(seed=1) twice: one placement
    assert len({tuple(np.round(g, 6)) for g in goals[:3]}) == 3  # three seeds, three goals
    unseeded = [env.reset()[0][36:].copy() for _ in range(3)]  # training's resets: new draws
    assert len({tuple(np.round(g, 6)) for g in unseeded}) == 3
    # another env of the suite gives seed s the same placement (paired arms), and a fixed-goal
    # env keeps one goal whatever the seed
    np.testing.assert_array_equal(_make("metaworld-varied/reach", seed=5).reset(seed=2)[0][36:], goals[1])
    fixed = _make("metaworld/reach", seed=0)
    np.testing.assert_array_equal(fixed.reset(seed=1)[0][36:], fixed.reset(seed=2)[0][36:])
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (39,) and "success" in info and env_suite("metaworld-varied/reach") == "metaworld_varied"
    with pytest.raises(ValueError, match="did you mean metaworld-varied/reach"):
        _make("metaworld-varied/reech", seed=0)


def test_metaworld_truncates_at_500_steps() -> None:
    env = _make("metaworld/reach", seed=0)
    env.reset()
    ends = []
    for t in range(1, 501):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        if truncated:
            ends.append(t)
    assert ends == [500]


def test_metaworld_max_episode_steps_option() -> None:
    env = _make("metaworld/reach", seed=0, max_episode_steps=12)
    env.reset()
    truncs = [env.step(env.action_space.sample())[3] for _ in range(12)]
    assert truncs == [False] * 11 + [True]


def _metaworld_expert(task: str) -> Any:
    from metaworld import policies

    cls = "Sawyer" + "".join(p.capitalize() for p in task.split("-")) + "V3Policy"
    return getattr(policies, cls)()


@pytest.mark.filterwarnings("ignore:Constant.*may be too high")
def test_metaworld_sparse_reward_is_the_success_flag_and_reaches_one() -> None:
    env = _make("metaworld/reach", seed=0, sparse=True)
    policy = _metaworld_expert("reach")
    obs, _ = env.reset()
    rewards, dense = [], []
    for _ in range(80):
        obs, reward, _, _, info = env.step(policy.get_action(obs))
        rewards.append(reward)
        dense.append(info["dense_reward"])
        assert reward == float(info["success"])
    assert set(rewards) == {0.0, 1.0}, "the scripted expert reaches the goal within 80 steps"
    assert not set(dense) <= {0.0, 1.0}, "the dense reward is kept aside, not returned"
    assert rewards[0] == 0.0 and rewards[-1] == 1.0


# --------------------------------------------------------------------------- DeepMind Control


def test_dmc_truncates_at_time_limit_not_terminates() -> None:
    env = _make("dmc/cheetah-run", seed=0)
    env.reset()
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(1000)]
    assert all(not term for term, _ in flags)
    assert [t for t, (_, trunc) in enumerate(flags, 1) if trunc] == [1000]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


def test_dmc_action_repeat_sums_rewards_and_shortens_episodes() -> None:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(250, 6)).astype(np.float32)
    single = _make("dmc/cheetah-run", seed=5)
    repeated = _make("dmc/cheetah-run", seed=5, action_repeat=4)
    np.testing.assert_array_equal(single.reset()[0], repeated.reset()[0])
    for t, a in enumerate(actions, 1):
        total = 0.0
        for _ in range(4):
            obs1, r, _, trunc1, _ = single.step(a)
            total += r
        obs4, r4, term4, trunc4, _ = repeated.step(a)
        np.testing.assert_array_equal(obs1, obs4)
        assert r4 == pytest.approx(total, abs=1e-9)
        assert not term4 and trunc4 == (t == 250) == trunc1


def test_dmc_max_episode_steps_and_time_limit_options() -> None:
    env = _make("dmc/walker-run", seed=0, max_episode_steps=7)
    env.reset()
    assert [env.step(env.action_space.sample())[3] for _ in range(7)] == [False] * 6 + [True]
    # dm_control's own time limit (seconds) through env_kwargs: 1 s at 0.025 s per step
    env = _make("dmc/walker-run", seed=0, time_limit=1.0)
    env.reset()
    assert [env.step(env.action_space.sample())[3] for _ in range(40)] == [False] * 39 + [True]


def test_dmc_observation_is_the_flattened_dict_in_task_key_order() -> None:
    from dm_control import suite

    raw = suite.load("walker", "run", task_kwargs={"random": 9})
    expected = np.concatenate([np.asarray(v, np.float32).reshape(-1) for v in raw.reset().observation.values()])
    assert list(raw.observation_spec()) == ["orientations", "height", "velocity"]
    env = _make("dmc/walker-run", seed=9)
    np.testing.assert_array_equal(env.reset()[0], expected)
    spec = raw.action_spec()
    np.testing.assert_array_equal(env.action_space.low, spec.minimum.astype(np.float32))
    np.testing.assert_array_equal(env.action_space.high, spec.maximum.astype(np.float32))


def test_dmc_action_bounds_come_from_the_spec() -> None:
    env = _make("dmc/quadruped-walk", seed=0)
    assert isinstance(env.unwrapped, DMCEnv)
    spec = env.unwrapped.dm_env.action_spec()
    np.testing.assert_allclose(env.action_space.high, spec.maximum)
    assert env.action_space.high.max() > 1.0  # quadruped's bounds are not all [-1, 1]


# --------------------------------------------------------------------------- robotics


def test_shadow_hand_drops_goal_unless_asked() -> None:
    env = _make("HandManipulateBlock-v1", seed=0)
    raw = env.unwrapped
    obs = env.reset()[0]
    np.testing.assert_allclose(obs, raw._get_obs()["observation"].astype(np.float32))
    with_goal = _make("HandManipulateBlock-v1", seed=0, include_goal=True)
    assert with_goal.observation_space.shape == (61 + 7,)
    obs_goal = with_goal.reset()[0]
    np.testing.assert_array_equal(obs_goal[:61], obs)


@pytest.mark.parametrize("name", ["AdroitHandDoor-v1", "HandManipulateBlock-v1"])
def test_robotics_sparse_reward_equals_success_flag(name: str) -> None:
    env = _make(name, seed=0, sparse=True)
    env.reset()
    for _ in range(30):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert reward in (0.0, 1.0)
        assert reward == float(info["success"])
        if terminated or truncated:
            env.reset()


# --------------------------------------------------------------------------- sparse rewards on a scripted env


class _ScriptedSuccessEnv(gym.Env):
    """Tiny env whose success flag follows a script; the dense reward is 5 + step."""

    SCRIPT = (False, False, True, False, True, True, False)

    def __init__(self, key: str = "success") -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.key = key
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 2), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        info: dict[str, Any] = {}
        if self.key:
            info[self.key] = np.float32(self.SCRIPT[self.t]) if self.key == "is_success" else self.SCRIPT[self.t]
        reward = 5.0 + self.t
        self.t += 1
        return np.zeros(2), reward, False, self.t == len(self.SCRIPT), info


@pytest.fixture(scope="module")
def scripted_ids() -> dict[str, str]:
    ids = {}
    for key in ("success", "is_success", ""):
        env_id = f"AcePlugTest/Scripted{key.title().replace('_', '') or 'None'}-v0"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=_ScriptedSuccessEnv, kwargs={"key": key})
        ids[key] = env_id
    return ids


@pytest.mark.parametrize("key", ["success", "is_success"])
def test_sparse_reward_is_one_exactly_on_success_steps(scripted_ids: dict[str, str], key: str) -> None:
    env = make_env(scripted_ids[key], seed=0, sparse=True)
    env.reset()
    rewards, dense = [], []
    for _ in _ScriptedSuccessEnv.SCRIPT:
        obs, reward, _, _, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32
        rewards.append(reward)
        dense.append(info["dense_reward"])
        assert info["success"] is (reward == 1.0)
    assert rewards == [float(s) for s in _ScriptedSuccessEnv.SCRIPT]
    assert dense == [5.0 + t for t in range(len(_ScriptedSuccessEnv.SCRIPT))]


def test_dense_reward_is_untouched_without_sparse(scripted_ids: dict[str, str]) -> None:
    env = make_env(scripted_ids["success"], seed=0)
    env.reset()
    rewards = [env.step(env.action_space.sample())[1] for _ in _ScriptedSuccessEnv.SCRIPT]
    assert rewards == [5.0 + t for t in range(len(_ScriptedSuccessEnv.SCRIPT))]


def test_sparse_on_env_without_success_signal_raises(scripted_ids: dict[str, str]) -> None:
    env = make_env(scripted_ids[""], seed=0, sparse=True)
    env.reset()
    with pytest.raises(RuntimeError, match="success_threshold"):
        env.step(env.action_space.sample())
    with pytest.raises(RuntimeError, match="success"):
        SparseReward(_ScriptedSuccessEnv(key="")).step(np.zeros(1))


@pytest.mark.parametrize("name", ["HalfCheetah-v5", "Pendulum-v1", "dmc/cheetah-run"])
def test_sparse_without_success_suite_is_a_clear_error(name: str) -> None:
    with pytest.raises(ValueError, match="success_threshold"):
        make_env(name, 0, sparse=True)


def test_success_threshold_defines_success_for_locomotion() -> None:
    dense_env = make_env("HalfCheetah-v5", 0)
    sparse_env = make_env("HalfCheetah-v5", 0, sparse=True, success_threshold=0.0)
    dense_env.reset(), sparse_env.reset()
    seen = set()
    for _ in range(50):
        a = dense_env.action_space.sample()
        _, r_dense, _, _, _ = dense_env.step(a)
        _, r_sparse, _, _, info = sparse_env.step(a)
        assert info["dense_reward"] == r_dense
        assert r_sparse == float(r_dense >= 0.0) == float(info["success"])
        seen.add(r_sparse)
    assert seen == {0.0, 1.0}


def test_success_info_wrapper_normalises_key_and_type() -> None:
    env = SuccessInfo(_ScriptedSuccessEnv(key="is_success"))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(1))
    assert info["success"] is False and isinstance(reward, float)


# --------------------------------------------------------------------------- names and helpers


def test_success_from_info() -> None:
    assert success_from_info({"success": 1.0}) is True
    assert success_from_info({"success": np.False_}) is False
    assert success_from_info({"is_success": np.float32(1.0)}) is True
    assert success_from_info({"success": 0.0, "is_success": 1.0}) is False  # 'success' wins
    assert success_from_info({"x": 1}, default=False) is False
    with pytest.raises(KeyError, match="success"):
        success_from_info({"x": 1})


@pytest.mark.parametrize(
    ("name", "pattern"),
    [
        ("NoSuchEnv-v0", "metaworld/"),
        ("HalfCheetah-v9", "HalfCheetah"),
        ("metaworld/pick-place-wal", "pick-place-wall"),
        ("dmc/cheetah-walk", "dmc/cheetah-run"),
        ("dmc/cheetah", "dmc/<domain>-<task>"),
    ],
)
def test_unknown_names_are_clear_errors(name: str, pattern: str) -> None:
    try:
        make_env(name, 0)
    except ValueError as err:
        assert pattern in str(err)
        if name == "NoSuchEnv-v0":
            assert all(p in str(err) for p in SUPPORTED_PREFIXES)
    else:
        pytest.fail(f"{name!r} was accepted")


def test_options_for_the_wrong_suite_are_errors() -> None:
    with pytest.raises(ValueError, match="action_repeat"):
        make_env("HalfCheetah-v5", 0, action_repeat=2)
    # task_seed is harmless where there is no fixed task: the env's own seed still rules
    np.testing.assert_array_equal(
        make_env("dmc/cheetah-run", 2, task_seed=1).reset()[0], make_env("dmc/cheetah-run", 2).reset()[0]
    )
    with pytest.raises(ValueError, match="action_repeat"):
        DMCEnv("cheetah", "run", 0, action_repeat=0)


def test_action_space_as_is_by_default_or_normalised() -> None:
    env = make_env("Humanoid-v5", 0)
    np.testing.assert_allclose(env.action_space.high, 0.4)
    norm = make_env("Humanoid-v5", 0, normalize_actions=True)
    np.testing.assert_array_equal(norm.action_space.low, -1.0)
    np.testing.assert_array_equal(norm.action_space.high, 1.0)
    norm.reset()
    norm.step(norm.action_space.high)  # rescaled to 0.4 inside


def test_list_suites_examples_are_classified_consistently() -> None:
    suites = list_suites()
    assert set(suites) == {"mujoco", "metaworld", "metaworld_varied", "dmc", "adroit", "shadow_hand", "panda", "gymnasium"}
    for suite_name, info in suites.items():
        assert info.examples
        for example in info.examples:
            assert env_suite(example) == suite_name, example
    assert suites["metaworld"].has_success and not suites["mujoco"].has_success


def test_incompatible_mujoco_gives_an_actionable_error(monkeypatch: pytest.MonkeyPatch) -> None:
    real_make = gym.make

    def broken_make(env_id: str, **kwargs: Any) -> gym.Env:
        if env_id == "Meta-World/goal_observable":
            raise ValueError("could not broadcast input array from shape (11,) into shape (12,)")
        return real_make(env_id, **kwargs)

    monkeypatch.setattr(gym, "make", broken_make)
    with pytest.raises(SuiteUnavailableError, match="mujoco"):
        make_env("metaworld/reach", 0)


# --------------------------------------------------------------------------- the suite registry


def test_registry_shapes_agree_with_the_hand_list() -> None:
    known = {name: (obs, act) for name, obs, act, _ in SUITE_CASES}
    checked = 0
    for suite in SUITES.values():
        for example, shape in zip(suite.examples, suite.shapes, strict=True):
            if example in known:
                assert shape == known[example], example
                checked += 1
    assert checked == 24  # every hand-listed name but metaworld/reach-v3 (a spelling of metaworld/reach)


def test_registry_examples_outside_the_hand_list_build_with_their_shapes() -> None:
    known = {name for name, *_ in SUITE_CASES}
    rest = [(e, s) for suite in SUITES.values() for e, s in zip(suite.examples, suite.shapes, strict=True)
            if e not in known]
    assert len(rest) == 13  # the other Meta-World tasks of the paper, and the varied-goal suite's four
    for example, (obs_dim, act_dim) in rest:
        env = make_env(example, 0)
        assert env.observation_space.shape == (obs_dim,), example
        assert env.action_space.shape == (act_dim,), example
        env.close()


def test_sparse_check_follows_the_registry_success_flags() -> None:
    assert SPARSE_UNSUPPORTED_SUITES == {"mujoco", "dmc"}
    assert [n for n, s in SUITES.items() if s.has_success] == ["metaworld", "metaworld_varied", "adroit", "shadow_hand", "panda"]
    assert SUITES["gymnasium"].has_success is None  # decided per environment, see the scripted tests
    with pytest.raises(ValueError, match="'metaworld/<task>', 'metaworld-varied/<task>', 'AdroitHand<Task>-v1', 'HandManipulate<Object>-v1'"):
        make_env("dmc/cheetah-run", 0, sparse=True)


def test_registry_pins_equal_the_extras_of_pyproject() -> None:
    import tomllib
    from pathlib import Path

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    for suite in SUITES.values():
        pinned = extras[suite.extra] if suite.extra else project["dependencies"]
        missing = [r for r in suite.requires if r not in pinned]
        assert not missing, f"{suite.name}: {missing} not in pyproject's {suite.extra or 'dependencies'} {pinned}"
        assert suite.extra is None or suite.extra in extras["all"][0]


def test_suite_checks_its_own_fields() -> None:
    with pytest.raises(ValueError, match="2 examples but 1 shapes"):
        Suite("x", "X", "x/<t>", ("x/a", "x/b"), ((1, 1),), False, None, (), build_gymnasium)
    with pytest.raises(ValueError, match="at least one example"):
        Suite("x", "X", "x/<t>", (), (), False, None, (), build_gymnasium)
    assert list_suites() is not SUITES and list_suites() == SUITES


def test_suite_table_rows_come_from_the_registry() -> None:
    rows = suite_table_markdown().splitlines()
    assert rows[0] == "| suite | names | obs / act | success | install (pins) |"
    assert len(rows) == 2 + len(SUITES)
    assert rows[2] == (
        "| MuJoCo | `<Name>-v5`, e.g. `HalfCheetah-v5`, `Hopper-v5`, `Walker2d-v5`, `Ant-v5`, `Humanoid-v5` "
        "| 17/6, 11/3, 17/6, 105/8, 348/17 | no | `ace-plug[agents]`: `gymnasium[mujoco]>=1.0`, `mujoco>=3.3,<3.12` |"
    )
    assert rows[-1] == (
        "| any other gymnasium id | `<registered id>`, e.g. `Pendulum-v1` | 3/1 | if the env reports it "
        "| `ace-plug`: `gymnasium>=1.0` |"
    )
    # equal dims collapse to one pair; more examples than shown end in "..."
    assert "| `metaworld/<task>`, e.g. `metaworld/pick-place-wall`," in rows[3] and ", ... | 39/4 | yes |" in rows[3]
    assert "| `<Name>-v5`, e.g. `HalfCheetah-v5`, ... | 17/6 | no |" in suite_table_markdown(max_examples=1)
    with pytest.raises(ValueError, match="max_examples"):
        suite_table_markdown(0)


def test_unknown_name_lists_every_suite_of_the_registry() -> None:
    with pytest.raises(UnknownEnvironmentError) as info:
        make_env("NoSuchEnv-v0", 0)
    for suite in SUITES.values():
        assert repr(suite.pattern) in str(info.value) and repr(suite.examples[0]) in str(info.value)
    assert isinstance(info.value, ValueError)


# --------------------------------------------------------------------------- version diagnostics


def _mujoco_pin() -> str:
    return next(r for r in SUITES["metaworld"].requires if r.startswith("mujoco"))


def test_metaworld_mujoco_mismatch_names_versions_and_pins(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlib.metadata import version

    real_make = gym.make

    def broken_make(env_id: str, **kwargs: Any) -> gym.Env:
        if env_id == "Meta-World/goal_observable":
            raise ValueError("could not broadcast input array from shape (11,) into shape (12,)")
        return real_make(env_id, **kwargs)

    monkeypatch.setattr(gym, "make", broken_make)
    with pytest.raises(SuiteUnavailableError) as info:
        make_env("metaworld/reach", 0)
    message = str(info.value)
    assert f"mujoco {version('mujoco')}" in message and f"metaworld {version('metaworld')}" in message
    assert "pip install 'ace-plug[metaworld]'" in message and _mujoco_pin() in message
    assert "mujoco 3.17" in message  # the diagnosis, not only the fix


def test_shadow_hand_mujoco_mismatch_names_versions_and_pins(monkeypatch: pytest.MonkeyPatch) -> None:
    real_make = gym.make

    def broken_make(env_id: str, **kwargs: Any) -> gym.Env:
        if env_id.startswith(("HandManipulate", "FetchReach")):
            raise AssertionError  # what gymnasium-robotics' joint-type check raises with mujoco >= 3.12
        return real_make(env_id, **kwargs)

    monkeypatch.setattr(gym, "make", broken_make)
    with pytest.raises(SuiteUnavailableError, match=r"joint-type.*Installed: gymnasium-robotics .*ace-plug\[robotics\]"):
        make_env("HandManipulateBlock-v1", 0)
    # a gymnasium-robotics id outside the paper's suites gets the robotics fix, not the core one
    with pytest.raises(SuiteUnavailableError, match=r"ace-plug\[robotics\]"):
        make_env("FetchReach-v4", 0)


@pytest.mark.parametrize(
    ("module", "name", "extra"),
    [("metaworld", "metaworld/reach", "metaworld"), ("dm_control", "dmc/cheetah-run", "dmc"),
     ("gymnasium_robotics", "AdroitHandNoSuchTask-v1", "robotics"), ("panda_gym", "panda/PandaReach-v3", "panda")],
)
def test_missing_package_names_the_extra_and_pins(
    monkeypatch: pytest.MonkeyPatch, module: str, name: str, extra: str
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
    with pytest.raises(SuiteUnavailableError) as info:
        make_env(name, 0)
    suite = SUITES[env_suite(name)]
    assert f"pip install 'ace-plug[{extra}]'" in str(info.value)
    assert all(r in str(info.value) for r in suite.requires)
    assert "cannot be imported" in str(info.value)


# --------------------------------------------------------------------------- bad input


def test_dict_observation_part_refuses_other_spaces_with_a_type_error() -> None:
    with pytest.raises(TypeError, match="Dict observation space with an 'observation' entry"):
        DictObservationPart(gym.make("Pendulum-v1"))
    with pytest.raises(TypeError, match="'desired_goal' is not a Box"):
        DictObservationPart(_ObservationOnlyDictEnv(), include_goal=True)
    assert DictObservationPart(_ObservationOnlyDictEnv()).observation_space.shape == (2,)


class _ObservationOnlyDictEnv(gym.Env):
    observation_space = spaces.Dict({"observation": spaces.Box(-1.0, 1.0, (2,), np.float64)})
    action_space = spaces.Box(-1.0, 1.0, (1,))


@pytest.mark.parametrize(
    ("kwargs", "error", "pattern"),
    [
        ({"seed": "3"}, TypeError, "seed must be an integer"),
        ({"seed": 1.5}, TypeError, "seed must be an integer"),
        ({"task_seed": True}, TypeError, "task_seed must be an integer"),
        ({"max_episode_steps": 0}, ValueError, "max_episode_steps must be >= 1"),
        ({"max_episode_steps": 2.0}, TypeError, "max_episode_steps must be an integer"),
        ({"action_repeat": 0}, ValueError, "action_repeat must be >= 1"),
        ({"action_repeat": None}, TypeError, "action_repeat must be an integer"),
    ],
)
def test_bad_integer_options_are_clear_errors(kwargs: dict[str, Any], error: type, pattern: str) -> None:
    kwargs = {"seed": 0, **kwargs}
    with pytest.raises(error, match=pattern):
        make_env("dmc/cheetah-run", **kwargs)


def test_numpy_integer_seed_gives_the_same_numbers_as_int() -> None:
    a = make_env("HalfCheetah-v5", np.int64(5), max_episode_steps=np.int32(3))
    b = make_env("HalfCheetah-v5", 5, max_episode_steps=3)
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    np.testing.assert_array_equal(a.action_space.sample(), b.action_space.sample())


def test_env_suite_refuses_a_non_string() -> None:
    with pytest.raises(TypeError, match="environment name must be a string"):
        env_suite(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="non-empty string"):
        make_env("", 0)


def test_dmc_env_refuses_non_integer_repeat() -> None:
    with pytest.raises(ValueError, match="action_repeat must be an integer >= 1"):
        DMCEnv("cheetah", "run", 0, action_repeat=2.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_episode_steps must be an integer >= 1"):
        DMCEnv("cheetah", "run", 0, max_episode_steps=0)



_DMC_FRAME = """
import json, os
os.environ.setdefault("MUJOCO_GL", "egl")
from integrations.common.envs import make_env
try:
    env = make_env("dmc/cartpole-swingup", 0, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
except Exception as err:  # no off-screen OpenGL here
    print("UNAVAILABLE", type(err).__name__, err)
    raise SystemExit(0)
plain = make_env("dmc/cartpole-swingup", 0)
print(json.dumps({"shape": list(frame.shape), "dtype": str(frame.dtype), "max": int(frame.max()),
                  "plain": plain.render() is None, "fps": env.metadata["render_fps"]}))
"""


@pytest.mark.slow
def test_dmc_renders_rgb_array_frames_when_asked() -> None:
    """DMCEnv(render_mode="rgb_array"): camera 0 at 240 x 320 (MuJoCo's off-screen OpenGL, in a
    process of its own); without a render mode it renders nothing."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    pytest.importorskip("dm_control")
    proc = subprocess.run([sys.executable, "-c", _DMC_FRAME], capture_output=True, text=True, timeout=300,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr[-2000:]
    if proc.stdout.startswith("UNAVAILABLE"):
        pytest.skip(proc.stdout.strip()[:300])
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["shape"] == [240, 320, 3] and got["dtype"] == "uint8" and got["plain"] is True
    assert got["max"] > 0  # not a black frame
    assert got["fps"] == 100  # cartpole's 0.01 s control step
