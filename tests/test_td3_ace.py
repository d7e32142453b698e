"""TD3 and ACE-TD3 (integrations/td3_ace.py): target, policy delay, causal noise, reset, resume, study."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from ace_plug.dormancy import fresh_init
from integrations.common.buffer import Batch
from integrations.common.checkpoint import load_checkpoint
from integrations.common.runlog import read_csv
from integrations.td3_ace import ALGOS, DeterministicActor, TD3Agent, TD3Config, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LOW, HIGH = np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32)  # half-ranges 2 and 0.5


def tiny(tmp_path: Path, **kw) -> TD3Config:
    base = TD3Config(
        env="Pendulum-v1", total_steps=300, learning_starts=100, hidden=16, batch_size=16, buffer_size=2_000,
        causal_sample_size=100, causal_interval=100, reset_interval=50, reset_start=20, eval_every=10_000,
        eval_episodes=1, checkpoint_every=150, log_every=100, out=str(tmp_path / "run"), progress=False,
        device="cpu", causal_sync=True,
    )
    return replace(base, **kw)


def _agent(tmp_path: Path, space: gym.spaces.Box | None = None, obs_dim: int = 3, **kw) -> TD3Agent:
    torch.manual_seed(0)
    space = space or gym.spaces.Box(LOW, HIGH, dtype=np.float32)
    return TD3Agent(obs_dim, space, tiny(tmp_path, **kw), torch.device("cpu"))


def _batch(obs_dim: int = 3, action_dim: int = 2, n: int = 64, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, obs_dim, generator=g), actions=torch.rand(n, action_dim, generator=g),
        rewards=torch.randn(n, generator=g), next_obs=torch.randn(n, obs_dim, generator=g),
        terminated=torch.tensor([0.0, 1.0] * (n // 2)), truncated=torch.zeros(n),
    )


def _params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _perturb(module: torch.nn.Module, seed: int) -> None:
    """Move a network away from its copy (so a test sees which of online / target was used)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))


def _hand_q(critic: torch.nn.Module, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Both members of an EnsembleCritic written out: ``(2, B)``."""
    layers = [m for m in critic.net if hasattr(m, "ensemble_size")]
    out = []
    for j in range(2):
        h = torch.cat([obs, action], -1)
        for k, layer in enumerate(layers):
            h = h @ layer.weight[j] + layer.bias[j, 0]
            if k < len(layers) - 1:
                h = torch.relu(h)
        out.append(h.squeeze(-1))
    return torch.stack(out)


def _hand_target(agent: TD3Agent, batch: Batch, gen_state: torch.Tensor, sigma: torch.Tensor) -> tuple[torch.Tensor, int]:
    """TD3's target (Fujimoto et al. 2018, Section 5.3 and Algorithm 1) written out from scratch;
    also how many noise entries the 0.5 clip cut."""
    low, high = torch.as_tensor(LOW), torch.as_tensor(HIGH)
    half, mid = (high - low) / 2, (high + low) / 2
    with torch.no_grad():
        eps = torch.randn(batch.actions.shape, generator=torch.Generator().set_state(gen_state))
        raw = sigma * eps
        noise = raw.clamp(-0.5, 0.5) * half
        mu_bar = torch.tanh(agent.actor_target.trunk(batch.next_obs)) * half + mid
        a_next = torch.minimum(torch.maximum(mu_bar + noise, low), high)
        q = _hand_q(agent.critic_target, batch.next_obs, a_next).min(dim=0).values
        return batch.rewards + 0.99 * (1 - batch.terminated) * q, int((raw.abs() > 0.5).sum())


@pytest.mark.parametrize("target_noise", [0.2, 1.0])
def test_critic_target_equals_hand_computation(tmp_path, target_noise):
    agent = _agent(tmp_path, algo="td3", target_noise=target_noise)
    _perturb(agent.actor, 1)  # the target must use the target networks, not the online ones
    _perturb(agent.critic, 2)
    batch = _batch()
    state = agent.smoothing_gen.get_state()
    y = agent.critic_target_value(batch)
    expected, clipped = _hand_target(agent, batch, state, torch.full((2,), target_noise))
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)
    if target_noise == 1.0:
        assert clipped > 20  # the clip at 0.5 half-ranges is exercised
    assert torch.equal(y[batch.terminated == 1], batch.rewards[batch.terminated == 1])
    # the generator advanced: the next target draws fresh smoothing noise
    assert not torch.equal(agent.critic_target_value(batch), y)


def test_smoothing_noise_is_isotropic_unless_asked(tmp_path):
    w = torch.tensor([1.6, 0.4])
    iso = _agent(tmp_path, algo="ace-td3")
    iso.ace.set_weights(w)
    torch.testing.assert_close(iso.target_noise_std(), torch.full((2,), 0.2))
    causal = _agent(tmp_path, algo="ace-td3", causal_target_noise=True)
    causal.ace.set_weights(w)
    torch.testing.assert_close(causal.target_noise_std(), 0.2 * w)
    batch = _batch()
    state = causal.smoothing_gen.get_state()
    y = causal.critic_target_value(batch)
    torch.testing.assert_close(y, _hand_target(causal, batch, state, 0.2 * w)[0], rtol=1e-5, atol=1e-5)


def test_actor_and_targets_update_on_every_second_critic_update_only(tmp_path):
    agent = _agent(tmp_path, algo="td3")
    batch = _batch()
    changed = []
    for _ in range(4):
        before = {name: _params(getattr(agent, name)) for name in ("actor", "critic", "actor_target", "critic_target")}
        actor_before = before["actor"]
        agent.learn(batch)
        changed.append({name: any(not torch.equal(p, q) for p, q in zip(old, getattr(agent, name).parameters(), strict=True))
                        for name, old in before.items()})
        if len(changed) % 2 == 0:  # Polyak of both targets with the new online weights, factor 0.005
            for name, online in (("actor_target", agent.actor), ("critic_target", agent.critic)):
                for old, new, src in zip(before[name], getattr(agent, name).parameters(), online.parameters(),
                                         strict=True):
                    torch.testing.assert_close(new, 0.995 * old + 0.005 * src.detach())
            assert any(not torch.equal(p, q) for p, q in zip(actor_before, agent.actor.parameters(), strict=True))
    assert [c["critic"] for c in changed] == [True] * 4
    for name in ("actor", "actor_target", "critic_target"):
        assert [c[name] for c in changed] == [False, True, False, True], name
    assert (agent.critic_updates, agent.updates) == (4, 2)


def test_ace_td3_exploration_noise_is_causal_with_zero_mean(tmp_path):
    space = gym.spaces.Box(-3.0, 3.0, (3,), np.float32)
    agent = _agent(tmp_path, space, obs_dim=4, algo="ace-td3")
    w = np.array([1.8, 0.9, 0.3], np.float32)  # ACE's weights: softmax * dim A, mean 1
    agent.ace.set_weights(w)
    np.testing.assert_allclose(agent.exploration_std(), 0.1 * 3.0 * w, rtol=1e-6)
    with torch.no_grad():  # mu(s) = 0 (the box's centre): act - mu is the noise, far from the bounds
        agent.actor.trunk[-1].weight.zero_()
        agent.actor.trunk[-1].bias.zero_()
    n = 200_000
    noise = agent.act(np.zeros((n, 4), np.float32))
    assert noise.shape == (n, 3) and np.abs(noise).max() < 3.0  # nothing clipped
    std = 0.1 * 3.0 * w
    np.testing.assert_allclose(noise.std(axis=0), std, rtol=0.01)
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * std / np.sqrt(n))
    np.testing.assert_array_equal(agent.act(np.zeros(4, np.float32), deterministic=True), np.zeros(3))
    assert agent.act(np.zeros(4, np.float32)).shape == (3,)
    # plain TD3 ignores the weights: 0.1 half-ranges in every dimension
    plain = _agent(tmp_path, space, obs_dim=4, algo="td3")
    plain.ace.set_weights(w)
    np.testing.assert_allclose(plain.exploration_std(), np.full(3, 0.3), rtol=1e-6)


def test_reset_blends_actor_critics_and_targets_exactly(tmp_path):
    agent = _agent(tmp_path, algo="ace-td3", reset_interval=1, reset_start=0, eta_min=0.5, eta_max=0.5)
    _perturb(agent.actor_target, 3)  # targets unlike their online networks
    _perturb(agent.critic_target, 4)
    batch = _batch()
    agent.critic_step(batch, agent.critic_target_value(batch))
    agent.actor_step(batch)
    old = {name: copy.deepcopy(getattr(agent, name)) for name in ("actor", "critic", "actor_target", "critic_target")}
    gen = torch.Generator()
    gen.set_state(agent.ace.ace_reset.generator.get_state())
    # the fresh networks, one seed per network from the reset's generator: actor (shared by the
    # actor target), critic (shared by the critic target): --target-reset shared
    phi = {"actor": fresh_init(old["actor"], generator=gen), "critic": fresh_init(old["critic"], generator=gen)}
    phi["critic_target"] = phi["critic"]
    phi["actor_target"] = phi["actor"]
    assert len(agent.actor_opt.state) > 0 and len(agent.critic_opt.state) > 0
    event = agent.ace.after_actor_backward()
    assert event.reset and event.eta == 0.5
    for name in old:
        for p_old, p_fresh, p_new in zip(old[name].parameters(), phi[name].parameters(),
                                         getattr(agent, name).parameters(), strict=True):
            torch.testing.assert_close(p_new, 0.5 * p_old + 0.5 * p_fresh, rtol=0, atol=1e-6)
    assert len(agent.actor_opt.state) == 0 and len(agent.critic_opt.state) == 0  # Adam moments cleared


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_every_variant_trains_and_resumes(tmp_path, algo):
    summary = train(tiny(tmp_path, algo=algo))
    agent: TD3Agent = summary["agent"]
    assert summary["step"] == 300 and (agent.critic_updates, agent.updates) == (200, 100)
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert saved["step"] == 300 and saved["buffer"]["size"] == 300
    rows = read_csv(tmp_path / "run" / "train.csv")
    assert [r["step"] for r in rows] == [200, 300]
    for key in ("critic_loss", "actor_loss", "q_mean"):
        assert all(np.isfinite(r[key]) for r in rows), key
    if algo == "td3":
        assert agent.ace.ace_reset is None and agent.ace.causal_tracker is None
    else:  # resets at policy updates 50 and 100
        assert [e.update for e in agent.ace.ace_reset.history] == [50, 100]
    if algo == "ace-td3":
        assert [h.step for h in agent.ace.causal_tracker.history] == [100, 200, 300]
    # resume: the loaded agent is the saved one, then it goes on from there
    resumed = train(tiny(tmp_path, algo=algo, resume=True, total_steps=400))
    again: TD3Agent = resumed["agent"]
    assert resumed["step"] == 400 and (again.critic_updates, again.updates) == (300, 150)
    final = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert final["step"] == 400 and final["buffer"]["size"] == 400
    assert final["agent"]["noise_rng"] != saved["agent"]["noise_rng"]
    if algo == "ace-td3":
        assert again.ace.causal_tracker.steps == 400
        assert [h.step for h in again.ace.causal_tracker.history] == [100, 200, 300, 400]
    if algo != "td3":
        assert [e.update for e in again.ace.ace_reset.history] == [50, 100, 150]


def test_resume_restores_every_counter_and_generator(tmp_path):
    """A checkpoint loaded into a fresh agent gives the same state back, generators included."""
    agent = _agent(tmp_path, algo="ace-td3")
    batch = _batch()
    for _ in range(3):
        agent.learn(batch)
    agent.act(np.zeros(3, np.float32))
    state = agent.state_dict()
    other = _agent(tmp_path, algo="ace-td3")
    other.load_state_dict(copy.deepcopy(state))
    assert (other.critic_updates, other.updates) == (3, 1)
    np.testing.assert_array_equal(other.act(np.ones(3, np.float32)), agent.act(np.ones(3, np.float32)))
    torch.testing.assert_close(other.critic_target_value(batch), agent.critic_target_value(batch))


def test_bad_inputs_are_refused_with_the_value(tmp_path):
    with pytest.raises(ValueError, match="algo must be one of 'ace-td3', 'td3-reset', 'td3', got 'ace'"):
        TD3Config(algo="ace")
    with pytest.raises(TypeError, match="needs a continuous Box action space"):
        TD3Agent(3, gym.spaces.Discrete(2), tiny(tmp_path), torch.device("cpu"))
    with pytest.raises(ValueError, match="finite action box"):
        DeterministicActor(3, 1, -np.inf, np.inf)


def test_defaults_are_td3s():
    cfg = TD3Config()
    assert (cfg.hidden, cfg.layers, cfg.lr, cfg.batch_size, cfg.learning_starts, cfg.polyak, cfg.policy_delay) == (
        256, 2, 3e-4, 256, 25_000, 0.005, 2)
    assert (cfg.exploration_noise, cfg.target_noise, cfg.target_noise_clip, cfg.causal_target_noise) == (
        0.1, 0.2, 0.5, False)


def test_study_lists_td3_runs(tmp_path, capsys):
    from integrations import study as S

    assert {a: S.agent_of(a).module for a in ALGOS} == dict.fromkeys(ALGOS, "integrations.td3_ace")
    assert S.main(["--algos", "td3", "ace-td3", "ace", "--envs", "Pendulum-v1", "--seeds", "0", "1",
                   "--total-steps", "300", "--out", str(tmp_path), "--dry-run", "--hidden", "16",
                   "--causal-sync"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    td3 = [line for line in lines if "-m integrations.td3_ace" in line]
    assert len(lines) == 6 and len(td3) == 4
    assert any("--algo ace-td3 --seed 1" in line and f"{tmp_path}/Pendulum-v1/ace-td3/seed_1" in line for line in td3)
