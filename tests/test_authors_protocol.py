"""The rest of ``--preset authors`` (issue 30): the authors' tanh correction in the agents,
blocking causal fits, the reset on the authors' update, fixed episode seeding and the
authors' evaluation protocol, each checked against a hand computation or an enumeration of
the released code's condition; and the defaults left as they were.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common.buffer import ReplayBuffer
from integrations.common.envs import make_env
from integrations.common.loop import episode_seed, evaluate, run_off_policy
from integrations.common.runlog import read_csv
from integrations.sac_ace import SACAgent, SACConfig
from tests.test_presets import BOX, TINY, _CountingAgent, _filled_buffer


# ---------------------------------------------------------------- the preset's values
def test_preset_sets_the_protocol_and_the_defaults_stay() -> None:
    paper = SACConfig()
    assert (paper.tanh_correction, paper.causal_sync, paper.episode_seeding) == ("exact", False, "per-episode")
    assert (paper.eval_every_episodes, paper.eval_on, paper.reset_zero_based) == (0, "separate", False)
    authors = SACConfig(preset="authors")
    assert (authors.tanh_correction, authors.causal_sync, authors.episode_seeding) == ("authors", True, "fixed")
    assert (authors.eval_every_episodes, authors.eval_on, authors.eval_episodes) == (10, "train", 10)
    # gymnasium ids reset with the seed every episode (envs/gymnasium_env.py); Meta-World and DMC do not
    for env, seeding in (("Pendulum-v1", "fixed"), ("AdroitHandDoor-v1", "fixed"), ("metaworld/reach", "per-episode"),
                         ("dmc/cheetah-run", "per-episode")):
        assert SACConfig(preset="authors", env=env).episode_seeding == seeding, env
    # a step cadence given explicitly (a study's --eval-every) wins over the episode cadence, on the separate env
    by_steps = SACConfig(preset="authors", eval_every=5_000)
    assert (by_steps.eval_every, by_steps.eval_every_episodes, by_steps.eval_on) == (5_000, 0, "separate")
    from integrations.common.config import parse_config

    cli = parse_config(SACConfig, ["--preset", "authors", "--eval-every", "5000"])
    assert (cli.eval_every_episodes, cli.eval_on) == (0, "separate")
    # explicit values win
    mine = SACConfig(preset="authors", tanh_correction="exact", causal_sync=False, eval_on="separate",
                     eval_every_episodes=0)
    assert (mine.tanh_correction, mine.causal_sync, mine.eval_on, mine.eval_every_episodes) == ("exact", False,
                                                                                              "separate", 0)


def test_other_agents_take_what_applies_to_them() -> None:
    from integrations.bac_ace import BACConfig
    from integrations.redq_ace import REDQConfig
    from integrations.td3_ace import TD3Config

    assert REDQConfig(preset="authors").tanh_correction == BACConfig(preset="authors").tanh_correction == "authors"
    td3 = TD3Config(preset="authors")
    assert (td3.causal_sync, td3.episode_seeding, td3.eval_every_episodes, td3.eval_on) == (True, "fixed", 10, "train")
    assert not hasattr(td3, "tanh_correction")  # a deterministic actor: no log-probs


def test_eval_on_the_training_env_needs_an_episode_cadence() -> None:
    with pytest.raises(ValueError, match="eval_on='train' needs eval_every_episodes"):
        SACConfig(eval_on="train")
    with pytest.raises(ValueError, match="episode_seeding must be one of"):
        SACConfig(episode_seeding="same")
    with pytest.raises(ValueError, match="tanh_correction must be one of"):
        SACConfig(tanh_correction="epsilon")


# ---------------------------------------------------------------- the tanh correction in the agent
def test_the_agents_log_probs_use_the_authors_correction_by_hand() -> None:
    """Their ``GaussianCausalPolicy.sample`` (model/model.py 108-126): Normal(mean, std).log_prob(u)
    - log(scale (1 - tanh(u)^2) + 1e-6), per dimension; saturated samples stop at log(1e-6)."""
    box = gym.spaces.Box(np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32))
    obs = torch.randn(64, 3, generator=torch.Generator().manual_seed(0))
    for preset, correction in (("authors", "authors"), ("paper", "exact")):
        agent = SACAgent(3, box, SACConfig(**TINY, preset=preset, algo="sac"), torch.device("cpu"))
        actor = agent.actor
        assert actor.tanh_correction == correction
        with torch.no_grad():  # mean 6 and std e^2: about half of the draws saturate tanh in float32
            head = actor.mean_head if actor.separate_heads else None
            if head is not None:
                head.bias.fill_(6.0)
                actor.log_std_head.bias.fill_(2.0)
            torch.manual_seed(1)
            sample = actor.sample(obs)
            mean, log_std = actor(obs)
            torch.manual_seed(1)
            u = mean + log_std.exp() * torch.randn(mean.shape)
        gauss = torch.distributions.Normal(mean.double(), log_std.double().exp()).log_prob(u.double())
        scale = torch.tensor([2.0, 1.0], dtype=torch.float64)
        if correction == "authors":
            hand = gauss - torch.log(scale * (1 - torch.tanh(u).double() ** 2) + 1e-6)
            saturated = torch.tanh(u).abs() == 1.0
            assert int(saturated.sum()) > 10
            torch.testing.assert_close(gauss[saturated] - sample.log_prob.double()[saturated],
                                       torch.log(scale * 0 + 1e-6).expand_as(saturated)[saturated], rtol=0, atol=1e-4)
        else:
            a = u.double().abs()
            hand = gauss - torch.log(scale) - 2 * (math.log(2) - a - torch.nn.functional.softplus(-2 * a))
        torch.testing.assert_close(sample.log_prob.double(), hand, rtol=0, atol=2e-4)
        agent.close()


# ---------------------------------------------------------------- blocking fits
def test_preset_fits_block_and_the_new_weights_are_used_at_once() -> None:
    """main_causal.py 91-92: the fit runs inside the step and the next update uses it."""
    cfg = SACConfig(**TINY, preset="authors", algo="causal-sac", causal_method="directlingam", causal_sample_size=40,
                    causal_interval=40)
    agent = SACAgent(3, BOX, cfg, torch.device("cpu"))
    tracker = agent.ace.causal_tracker
    assert tracker is not None and tracker.background is False
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, 2)
        s = rng.normal(size=3)
        assert torch.equal(agent.ace.weights, torch.ones(2))  # uniform until the fit at the 40th transition
        agent.observe(s, a, float(3.0 * a[0] + 0.1 * rng.laplace()), s, False, False, {})
    fit = tracker.history[-1]
    assert (fit.step, fit.applied_step, fit.background) == (40, 40, False)
    assert float(agent.ace.weights[0]) > 1.5 > float(agent.ace.weights[1])  # action 0 drives the reward
    agent.close()
    paper = SACAgent(3, BOX, SACConfig(**TINY, algo="causal-sac", causal_method="directlingam"), torch.device("cpu"))
    assert paper.ace.causal_tracker is not None and paper.ace.causal_tracker.background is True
    paper.close()


# ---------------------------------------------------------------- the reset's update
def _authors_reset_updates(n_updates: int, interval: int, after: int, delay: int) -> list[int]:
    """0-based updates at which the release resets (model/algorithm.py 87 and 117)."""
    return [n for n in range(n_updates) if n % delay == 0 and n % interval == 0 and n > after]


def test_reset_schedule_is_the_authors_condition_enumerated() -> None:
    agent = SACAgent(3, BOX, SACConfig(**TINY, preset="authors", algo="ace"), torch.device("cpu"))
    schedule = agent.ace.ace_reset
    # policy update k (1-based) is the authors' update 2 (k - 1) (0-based) at delay 2
    ours = [2 * (k - 1) for k in range(1, 150_001) if schedule.due(k)]
    assert ours == _authors_reset_updates(300_000, 100_000, 5_000, 2) == [100_000, 200_000]
    assert schedule.due(50_001) and not schedule.due(50_000)
    agent.close()
    for interval, after in ((6, 4), (6, 5), (8, 0)):  # small schedules, explicit: interval / 2, after // 2 + 1
        cfg = SACConfig(**TINY, preset="authors", algo="ace", reset_interval=interval // 2, reset_start=after // 2 + 1)
        s = SACAgent(3, BOX, cfg, torch.device("cpu"))
        assert [2 * (k - 1) for k in range(1, 40) if s.ace.ace_reset.due(k)] == _authors_reset_updates(78, interval,
                                                                                                     after, 2)
        s.close()


def test_the_reset_fires_on_the_stated_update_of_a_running_agent() -> None:
    cfg = SACConfig(**TINY, preset="authors", algo="ace", reset_interval=3, reset_start=3)
    agent = SACAgent(3, BOX, cfg, torch.device("cpu"))
    buffer = _filled_buffer()
    fired = [n for n in range(14) if "reset/eta" in agent.update(buffer)]  # n: the 0-based update
    assert fired == _authors_reset_updates(14, 6, 4, 2) == [6, 12]
    assert [e.update for e in agent.ace.ace_reset.history] == [4, 7]  # 1-based policy updates
    agent.close()


# ---------------------------------------------------------------- seeding and evaluation
class _SeedRecorder(gym.Wrapper):
    """Records the seed of every ``reset``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.seeds: list[int | None] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self.seeds.append(seed)
        return self.env.reset(seed=seed, options=options)


class _EvalCountingAgent(_CountingAgent):
    def __init__(self, buffer: ReplayBuffer) -> None:
        super().__init__(buffer)
        self.mean_actions = 0

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        self.mean_actions += deterministic
        return super().act(obs, deterministic)


def _run(tmp_path: Path, **kw: Any) -> tuple[_EvalCountingAgent, _SeedRecorder, _SeedRecorder, SACConfig]:
    cfg = SACConfig(env="Pendulum-v1", seed=7, total_steps=100, max_episode_steps=20, eval_episodes=2,
                    checkpoint_every=1_000, log_every=1_000, progress=False, out=str(tmp_path), **kw)
    env = _SeedRecorder(make_env("Pendulum-v1", 7, max_episode_steps=20))
    eval_env = _SeedRecorder(make_env("Pendulum-v1", 7 + 10_000, max_episode_steps=20))
    buffer = ReplayBuffer(3, 1, 200, seed=0)
    agent = _EvalCountingAgent(buffer)
    run_off_policy(agent, env, eval_env, buffer, cfg)
    return agent, env, eval_env, cfg


def test_authors_protocol_fixed_seeds_and_evaluation_every_k_episodes_on_the_training_env(tmp_path: Path) -> None:
    agent, env, eval_env, cfg = _run(tmp_path, preset="authors", eval_every_episodes=2)
    # 5 training episodes of 20 steps; evaluations after episodes 2 and 4 (steps 40, 80) and at the end
    assert [int(r["step"]) for r in read_csv(tmp_path / "eval.csv")] == [40, 80, 100]
    assert [int(r["length"]) for r in read_csv(tmp_path / "episodes.csv")] == [20] * 5  # evaluations cut none
    assert agent.mean_actions == 3 * 2 * 20  # every evaluation step takes the mean action
    # every reset of the training env (1 + 5 training, 3 x 2 evaluation) has the run's seed; the other env is unused
    assert env.seeds == [7] * 12 and eval_env.seeds == []
    recorded = json.loads((tmp_path / "config.json").read_text())
    assert {k: recorded[k] for k in ("episode_seeding", "eval_every_episodes", "eval_on", "tanh_correction",
                                     "causal_sync", "reset_zero_based")} == {
        "episode_seeding": "fixed", "eval_every_episodes": 2, "eval_on": "train", "tanh_correction": "authors",
        "causal_sync": True, "reset_zero_based": True}


def test_default_protocol_is_unchanged(tmp_path: Path) -> None:
    agent, env, eval_env, cfg = _run(tmp_path, eval_every=50)
    assert [int(r["step"]) for r in read_csv(tmp_path / "eval.csv")] == [50, 100]
    assert env.seeds == [episode_seed(7, k) for k in range(6)] and len(set(env.seeds)) == 6
    assert eval_env.seeds == [episode_seed(7 + 10_000, k) for k in range(2)] * 2
    assert agent.mean_actions == 2 * 2 * 20


def test_fixed_seeding_starts_every_episode_from_the_same_state() -> None:
    env = make_env("HalfCheetah-v5", 3)
    firsts = [env.reset(seed=episode_seed(3, k, "fixed"))[0] for k in range(3)]
    assert all(np.array_equal(firsts[0], f) for f in firsts)
    other = env.reset(seed=episode_seed(3, 1))[0]
    assert not np.array_equal(firsts[0], other)

    class Mean:
        def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
            return np.zeros(6, dtype=np.float32)

    short = make_env("HalfCheetah-v5", 3, max_episode_steps=5)
    ev = evaluate(Mean(), short, 3, 3, "fixed")
    assert ev["return_std"] < 1e-12 and ev["length_mean"] == 5.0  # the same episode three times
    assert evaluate(Mean(), short, 3, 3)["return_std"] > 1e-6  # per-episode seeds: three initial states
    with pytest.raises(ValueError, match="episode seeding"):
        episode_seed(3, 0, "same")


# ---------------------------------------------------------------- stable-baselines3
def test_acesac_tanh_correction_and_blocking_fits_of_the_authors_preset() -> None:
    pytest.importorskip("stable_baselines3")
    from ace_plug.sb3 import ACESAC

    assert [n - 1 for n in (100_001, 200_001)] == _authors_reset_updates(200_001, 100_000, 5_000, 1)

    env = gym.make("Pendulum-v1")  # action box [-2, 2]: scale 2
    obs = torch.randn(32, 3, generator=torch.Generator().manual_seed(0))
    for preset, correction in (("paper", "sb3"), ("authors", "authors")):
        model = ACESAC("MlpPolicy", env, preset=preset, policy_kwargs={"net_arch": [8]}, seed=0, learning_starts=10)
        actor = model.actor
        assert actor.tanh_correction == model.tanh_correction == correction
        assert model.causal_tracker.background is False or preset == "paper"
        # SB3 updates the actor every update: their 0-based update n is SB3's update n + 1
        due = [u for u in (100_000, 100_001, 200_000, 200_001) if model.ace_reset.due(u)]
        assert due == ([100_001, 200_001] if preset == "authors" else [200_000])  # paper: every 200,000 from 1
        torch.manual_seed(3)
        actions, logp = actor.action_log_prob(obs)
        torch.manual_seed(3)
        mean, log_std, _ = actor.get_action_dist_params(obs)
        u = mean + log_std.exp() * torch.randn(mean.shape)
        gauss = torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
        if correction == "authors":
            hand = gauss - torch.log(2.0 * (1 - torch.tanh(u) ** 2) + 1e-6)  # their formula, scale inside
        else:
            hand = gauss - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)  # SB3's own, in its [-1, 1] space
        torch.testing.assert_close(actions, torch.tanh(u), rtol=0, atol=1e-6)
        torch.testing.assert_close(logp, hand.sum(-1), rtol=1e-5, atol=1e-4)
        model.close()
    with pytest.raises(ValueError, match="tanh_correction must be"):
        ACESAC("MlpPolicy", env, tanh_correction="epsilon")


# ---------------------------------------------------------------- the one table of the authors' values
def test_the_docs_table_is_the_one_generated_from_the_preset() -> None:
    from integrations.authors_table import AUTHORS_SOURCES, TABLE_END, TABLE_START, authors_preset_table
    from integrations.sac_ace import AUTHORS_PRESET

    page = (Path(__file__).resolve().parents[1] / "docs" / "paper-vs-code.md").read_text()
    assert page.count(TABLE_START) == 1 and page.count(TABLE_END) == 1
    held = page.split(TABLE_START)[1].split(TABLE_END)[0].strip()
    assert held == authors_preset_table(), "regenerate the table: python -m integrations.authors_table"
    # one row per field of the preset, each with a file:line of the release
    fields = [f for row in AUTHORS_SOURCES for f in row.fields]
    assert sorted(fields) == sorted(AUTHORS_PRESET) and len(fields) == len(set(fields))
    assert all(":" in row.code and "`" in row.code for row in AUTHORS_SOURCES)
    # the authors' column shows the resolved values: e.g. the reset's 50,000 and 2,501 at delay 2
    row = next(line for line in held.splitlines() if line.startswith("| reset counting"))
    assert row.endswith("| off; 5,000 | on; 5,000 / --policy-delay + 1 (their updates > 5000): 2,501 |")


def test_the_table_refuses_a_preset_field_without_a_source(monkeypatch: pytest.MonkeyPatch) -> None:
    import integrations.authors_table as table

    monkeypatch.setitem(table.AUTHORS_PRESET, "gamma", 0.98)
    with pytest.raises(ValueError, match=r"missing \['gamma'\]"):
        table.authors_preset_table()


# ---------------------------------------------------------------- TorchRL
def test_torchrl_authors_correction_in_the_distribution_and_the_loss() -> None:
    pytest.importorskip("torchrl")
    from torchrl.modules import TanhNormal

    from integrations.torchrl_ace import CausalSACLoss, CausalTanhNormal
    from tests.test_torchrl_ace import SPEC, batch, build

    loc = torch.tensor([[0.0, 0.5, 6.0]])  # the third dimension saturates (std e^2 around 6)
    scale = torch.tensor([[1.0, 0.5, 7.4]])
    low, high = torch.tensor([-1.0, -2.0, 0.0]), torch.tensor([1.0, 2.0, 4.0])
    for weights in (None, torch.tensor([2.0, 1.0, 0.5])):
        torch.manual_seed(0)
        _, lp = CausalTanhNormal(loc, scale, low=low, high=high, causal_weights=weights,
                                 tanh_correction="authors").rsample_and_log_prob()
        torch.manual_seed(0)
        u = loc + scale * torch.randn(loc.shape)
        hand = torch.distributions.Normal(loc, scale).log_prob(u) \
            - torch.log((high - low) / 2 * (1 - torch.tanh(u) ** 2) + 1e-6)
        w = torch.ones(3) if weights is None else weights
        torch.testing.assert_close(lp, (hand * w).sum(-1), rtol=1e-5, atol=1e-4)
    # exact by default: TorchRL's own values
    torch.manual_seed(0)
    _, exact = CausalTanhNormal(loc, scale, low=low, high=high).rsample_and_log_prob()
    torch.manual_seed(0)
    _, ref = TanhNormal(loc, scale, low=low, high=high).rsample_and_log_prob()
    assert torch.equal(exact, ref)
    # the loss: every log-prob with the authors' correction, also without causal weights
    loss = CausalSACLoss(*build(), action_spec=SPEC, alpha_init=0.7, tanh_correction="authors")
    td = batch()
    with torch.no_grad():
        torch.manual_seed(5)
        _, meta = loss.actor_loss(td.clone())
        torch.manual_seed(5)
        params = loss.actor_network.get_dist_params(td.clone().select("observation"))
        u = params["loc"] + params["scale"] * torch.randn(params["loc"].shape)
        hand = (torch.distributions.Normal(params["loc"], params["scale"]).log_prob(u)
                - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)).sum(-1)  # SPEC's box is [-1, 1]: scale 1
    torch.testing.assert_close(meta["log_prob"], hand, rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="tanh_correction must be one of"):
        CausalSACLoss(*build(), action_spec=SPEC, tanh_correction="epsilon")
