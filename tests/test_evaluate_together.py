"""Evaluating several policies together (``loop.evaluate_together``) and a population's
members evaluated in one batched pass per step."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from integrations.common import population as popmod
from integrations.common.loop import episode_seed, evaluate, evaluate_together
from integrations.common.runlog import read_csv
from integrations.sac_ace import SACConfig, train
from integrations.td3_ace import TD3Config
from integrations.td3_ace import train as train_td3

TINY = dict(env="Pendulum-v1", hidden=32, batch_size=32, causal_sample_size=100, causal_interval=100,
            reset_interval=50, reset_start=0, eval_episodes=2, progress=False, log_every=50,
            threads=1, checkpoint_every=100_000, learning_starts=100)


class Countdown(gym.Env):
    """Episodes of 1-8 steps (drawn from the reset seed), reward ``action * t``, success at
    ``t = 3``: evaluations of different lengths that end at different steps."""

    observation_space = gym.spaces.Box(-1e9, 1e9, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.n, self.t = int(self.np_random.integers(1, 9)), 0
        return np.array([self.n], np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"success": self.t == 3}
        return np.array([self.t], np.float32), float(action[0]) * self.t, self.t >= self.n, False, info


def _policy(obs: np.ndarray) -> np.ndarray:
    return np.array([0.5 + 0.01 * float(obs[0])], np.float32)


def _by_hand(env: gym.Env, episodes: int, seed: int) -> dict[str, float]:
    """One environment's evaluation written out: episode k reset with episode_seed(seed, k)."""
    returns, lengths, successes = [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=episode_seed(seed, ep))
        ret, n, success, done = 0.0, 0, False, False
        while not done:
            obs, r, term, trunc, info = env.step(_policy(obs))
            ret, n, success, done = ret + r, n + 1, success or info["success"], term or trunc
        returns.append(ret)
        lengths.append(n)
        successes.append(float(success))
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "length_mean": float(np.mean(lengths)), "success_rate": float(np.mean(successes))}


def test_evaluate_together_equals_each_environment_evaluated_alone() -> None:
    seeds = [1, 2, 3, 4]
    calls: list[int] = []

    def act(observations):
        calls.append(len(observations))
        return [_policy(o) for o in observations]

    together = evaluate_together(act, [Countdown() for _ in seeds], 5, seeds)
    alone = [_by_hand(Countdown(), 5, s) for s in seeds]
    assert together == alone  # exactly: the same actions on the same episodes
    lengths = [5 * r["length_mean"] for r in alone]
    assert len(set(lengths)) > 1  # the environments did finish at different steps
    assert calls == [len(seeds)] * int(max(lengths))  # one call per step for all, until the longest is done

    class Agent:
        def act(self, obs, deterministic=False):
            assert deterministic
            return _policy(obs)

    assert evaluate(Agent(), Countdown(), 5, 3) == alone[2]


def test_evaluate_together_refuses_mismatched_lengths() -> None:
    with pytest.raises(ValueError, match="2 environments but 1 seeds"):
        evaluate_together(lambda o: o, [Countdown(), Countdown()], 1, [0])
    with pytest.raises(ValueError, match="act returned 1 actions for 2 environments"):
        evaluate_together(lambda o: [_policy(o[0])], [Countdown(), Countdown()], 1, [0, 1])


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_a_population_is_evaluated_in_one_batched_pass_per_step(tmp_path, monkeypatch, algo) -> None:
    """The members' evaluations (every 100 steps, 2 episodes of Pendulum's 200 steps) go
    through one ``act_deterministic`` call per step, and give each member the evaluation
    of the P = 1 run of its seed (its eval.csv), up to the batched kernels' rounding."""
    calls: list[int] = []
    inner = popmod.Population.act_deterministic

    def counted(self, observations):
        calls.append(len(observations))
        return inner(self, observations)

    monkeypatch.setattr(popmod.Population, "act_deterministic", counted)
    if algo == "sac":
        cfg, run = SACConfig(**TINY, algo="ace", total_steps=200, eval_every=100, seed=3, population=2,
                             out=str(tmp_path / "p")), train
    else:
        cfg, run = TD3Config(**TINY, algo="ace-td3", total_steps=200, eval_every=100, seed=3, population=2,
                             out=str(tmp_path / "p")), train_td3
    members = run(cfg)["members"]
    assert calls == [2] * (2 * 2 * 200)  # 2 evaluations x 2 episodes x 200 steps, both members at once
    for k in range(2):
        single = run(dataclasses.replace(cfg, population=1, seed=3 + k, out=str(tmp_path / f"s{k}")))
        rows_m = read_csv(Path(members[k]["out"]) / "eval.csv")
        rows_s = read_csv(Path(single["out"]) / "eval.csv")
        assert [r["step"] for r in rows_m] == [r["step"] for r in rows_s] == [100, 200]
        for rm, rs in zip(rows_m, rows_s, strict=True):
            assert rm["length_mean"] == rs["length_mean"] == 200
            assert rm["return_mean"] == pytest.approx(rs["return_mean"], rel=1e-3)
            assert rm["return_std"] == pytest.approx(rs["return_std"], rel=1e-2, abs=1e-2)
            assert math.isnan(rm["success_rate"])
        assert members[k]["last_eval"]["return_mean"] == rows_m[-1]["return_mean"]
