"""The panda-gym suite of ``make_env`` (``integrations/common/envs/panda.py``): shapes and the
flattening order of the goal-conditioned observation, success-only rewards checked against
panda-gym's own sparse and dense rewards, seeded and reproducible resets, headless pybullet,
clear errors, and a short ACE-SAC run on ``panda/PandaReach-v3 --sparse``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401 - registers panda-gym's own ids; no skip without it ([all] has [panda])
import pybullet
import pytest

from integrations.common.envs import PANDA_PREFIX, SUITES, env_suite, make_env
from integrations.common.envs.panda import PANDA_OBSERVATION_KEYS, panda_gym_id
from integrations.common.runlog import read_csv

# name, observation / achieved_goal / desired_goal dims, action dim (panda-gym 3.0.7)
PANDA_CASES = [
    ("PandaReach-v3", 6, 3, 3),  # end-effector position and velocity
    ("PandaPush-v3", 18, 3, 3),  # + object position, orientation, velocities
    ("PandaSlide-v3", 18, 3, 3),
    ("PandaPickAndPlace-v3", 19, 3, 4),  # + gripper width; gripper action
    ("PandaStack-v3", 31, 6, 4),  # two cubes: goals hold both positions
]


def _reach_action(obs: np.ndarray) -> np.ndarray:
    """Moves the end effector straight toward the goal: reads ``achieved_goal`` (the end
    effector's position) and ``desired_goal`` from the flat observation (6 robot numbers
    first), so it only reaches the goal if the parts are in the documented order."""
    achieved, desired = obs[6:9], obs[9:12]
    return np.clip(10.0 * (desired - achieved), -1.0, 1.0).astype(np.float32)


@pytest.mark.parametrize(("task", "n_obs", "n_goal", "n_act"), PANDA_CASES, ids=[c[0] for c in PANDA_CASES])
def test_observation_is_the_dict_flattened_in_order(task: str, n_obs: int, n_goal: int, n_act: int) -> None:
    env = make_env(PANDA_PREFIX + task, seed=0)
    assert env.observation_space.shape == (n_obs + 2 * n_goal,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (n_act,)
    obs, _ = env.reset()
    parts = env.unwrapped._get_obs()  # panda-gym's own Dict observation of the same state
    assert [parts[k].shape for k in PANDA_OBSERVATION_KEYS] == [(n_obs,), (n_goal,), (n_goal,)]
    np.testing.assert_array_equal(obs, np.concatenate([parts[k] for k in PANDA_OBSERVATION_KEYS]))
    assert obs.dtype == np.float32
    # the registry's shapes are the built ones
    suite = SUITES["panda"]
    assert suite.shapes[suite.examples.index(PANDA_PREFIX + task)] == (n_obs + 2 * n_goal, n_act)
    env.close()


def _rollout(env: gym.Env, steps: int, policy: Any, seed: int) -> list[tuple[np.ndarray, float, bool, bool, dict]]:
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def test_sparse_reward_is_success_and_panda_gyms_sparse_reward_plus_one() -> None:
    ours = make_env("panda/PandaReach-v3", seed=0, sparse=True)
    theirs = gym.make("PandaReach-v3")  # panda-gym's own sparse reward, -1 / 0
    dense = gym.make("PandaReachDense-v3")  # and its dense one
    steps = _rollout(ours, 50, _reach_action, seed=5)
    obs, _ = theirs.reset(seed=5)
    dense.reset(seed=5)
    rewards = []
    for flat, reward, terminated, _, info in steps:
        action = _reach_action(np.concatenate([obs[k] for k in PANDA_OBSERVATION_KEYS]))
        obs, their_reward, their_terminated, _, their_info = theirs.step(action)
        _, dense_reward, *_ = dense.step(action)
        np.testing.assert_array_equal(flat, np.concatenate([obs[k] for k in PANDA_OBSERVATION_KEYS]))
        assert reward in (0.0, 1.0) and reward == float(info["success"])
        assert info["success"] is bool(their_info["is_success"])
        assert reward == their_reward + 1.0  # the mapping the docs state
        assert info["dense_reward"] == pytest.approx(dense_reward)
        assert terminated == their_terminated == info["success"]  # panda-gym ends an episode on success
        rewards.append(reward)
    # the scripted policy reaches the goal: the reward is 0 until then and 1 on that step
    assert rewards[-1] == 1.0 and set(rewards[:-1]) == {0.0} and 2 <= len(rewards) < 50
    for env in (ours, theirs, dense):
        env.close()


@pytest.mark.parametrize("task", ["PandaReach-v3", "PandaPush-v3", "PandaStack-v3"])
def test_sparse_reward_equals_success_under_a_random_policy(task: str) -> None:
    env = make_env(PANDA_PREFIX + task, seed=1, sparse=True)
    rng = np.random.default_rng(0)
    env.reset()
    for _ in range(60):
        _, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        assert reward == float(info["success"]) and info["success"] is bool(info["is_success"])
        assert info["dense_reward"] < 0.0  # minus a distance
        if terminated or truncated:
            env.reset()
    env.close()


def test_dense_reward_is_panda_gyms_dense_reward() -> None:
    ours = make_env("panda/PandaPush-v3", seed=0)
    theirs = gym.make("PandaPushDense-v3")
    ours.reset(seed=2)
    theirs.reset(seed=2)
    rng = np.random.default_rng(1)
    for _ in range(20):
        action = rng.uniform(-1, 1, 3).astype(np.float32)
        _, reward, _, _, info = ours.step(action)
        obs, their_reward, *_ = theirs.step(action)
        assert reward == pytest.approx(their_reward) and reward < 0.0
        distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
        assert reward == pytest.approx(-distance, rel=1e-5)  # panda-gym's dense reward, by hand
        assert "dense_reward" not in info
    ours.close()
    theirs.close()


def test_seeding_first_reset_and_every_reset_after_it() -> None:
    def resets(seed: int, n: int = 3) -> np.ndarray:
        env = make_env("panda/PandaReach-v3", seed=seed)
        out = np.stack([env.reset()[0] for _ in range(n)])  # only the first reset gets the seed
        env.close()
        return out

    a, b, c = resets(3), resets(3), resets(4)
    np.testing.assert_array_equal(a, b)  # panda-gym alone redraws goals from OS entropy here
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[0], a[1])  # a new goal every episode
    # reset(seed=s) starts as a fresh environment of seed s
    env = make_env("panda/PandaReach-v3", seed=0)
    env.reset()
    env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.reset(seed=3)[0], a[0])
    env.close()
    # the action space is seeded too
    np.testing.assert_array_equal(
        make_env("panda/PandaPush-v3", seed=3).action_space.sample(),
        make_env("panda/PandaPush-v3", seed=3).action_space.sample(),
    )


def test_runs_headless_and_refuses_gui_options() -> None:
    env = make_env("panda/PandaReach-v3", seed=0)
    assert env.unwrapped.sim.connection_mode == pybullet.DIRECT
    env.close()
    with pytest.raises(ValueError, match="render_mode='human' would open a pybullet GUI window"):
        make_env("panda/PandaReach-v3", 0, render_mode="human")
    with pytest.raises(ValueError, match="renderer='OpenGL' would open a pybullet GUI window"):
        make_env("panda/PandaReach-v3", 0, renderer="OpenGL")
    with pytest.raises(ValueError, match="reward_type='sparse'.*sparse= flag"):
        make_env("panda/PandaReach-v3", 0, reward_type="sparse")


@pytest.mark.parametrize(
    ("name", "pattern"),
    [
        ("panda/PandaReachDense-v3", "use 'panda/PandaReach-v3' instead of panda-gym's Dense id"),
        ("panda/PandaFlip-v3", "left out: panda-gym 3.0.7 does not build it"),
        ("panda/PandaPsh-v3", "did you mean panda/PandaPush-v3"),
    ],
)
def test_names_outside_the_suite_are_clear_errors(name: str, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        make_env(name, 0)


def test_panda_gyms_own_ids_and_joint_control_build_the_same_suite() -> None:
    assert env_suite("panda/PandaPush-v3") == env_suite("PandaPush-v3") == "panda"
    assert panda_gym_id("PandaPush-v3") == panda_gym_id("panda/PandaPush-v3") == "PandaPush-v3"
    a = make_env("PandaReach-v3", seed=4).reset()[0]
    np.testing.assert_array_equal(a, make_env("panda/PandaReach-v3", seed=4).reset()[0])
    joints = make_env("panda/PandaReachJoints-v3", seed=0)
    assert joints.action_space.shape == (7,) and joints.observation_space.shape == (12,)
    joints.close()


def test_max_episode_steps_truncates() -> None:
    env = make_env("panda/PandaPush-v3", seed=0, max_episode_steps=7)
    env.reset()
    ends = [env.step(np.zeros(3, np.float32))[2:4] for _ in range(7)]
    assert ends == [(False, False)] * 6 + [(False, True)]
    env.close()


@pytest.mark.slow
@pytest.mark.usefixtures("one_torch_thread")
def test_ace_sac_trains_on_sparse_panda_reach(tmp_path: Path) -> None:
    from integrations.sac_ace import main

    out = tmp_path / "run"
    summary = main([
        "--env", "panda/PandaReach-v3", "--sparse", "--algo", "ace", "--total-steps", "300",
        "--learning-starts", "100", "--hidden", "32", "--batch-size", "32", "--buffer-size", "1000",
        "--causal-sample-size", "100", "--causal-interval", "100", "--reset-interval", "100",
        "--eval-every", "300", "--eval-episodes", "2", "--checkpoint-every", "300", "--log-every", "100",
        "--out", str(out), "--device", "cpu", "--no-progress", "--seed", "0",
    ])
    assert summary["step"] == 300
    assert 0.0 <= summary["last_eval"]["success_rate"] <= 1.0  # the loop sees panda-gym's success
    agent = summary["agent"]
    assert agent.ace.causal_tracker.weights.shape == (3,)
    assert all(math.isfinite(r["critic_loss"]) for r in read_csv(out / "train.csv"))
    episodes = read_csv(out / "episodes.csv")
    assert episodes
    for ep in episodes:  # sparse: one reward of 1 on the success step, which ends the episode
        assert ep["return"] == ep["success"]
        assert ep["success"] == 1.0 or ep["length"] == 50
