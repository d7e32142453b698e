"""ACE on REDQ (integrations/redq_ace.py): the M-of-N target, the mean-of-N policy value,
G critic updates per policy update, target entropy, variants, resume."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations import redq_ace
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.checkpoint import load_checkpoint
from integrations.common.runlog import read_csv
from integrations.redq_ace import ALGOS, REDQAgent, REDQConfig, main, resolve_target_entropy, train

SPACE = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
CPU = torch.device("cpu")


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny networks (tests/conftest.py)


def tiny(tmp_path: Path, **kw) -> REDQConfig:
    base = REDQConfig(
        env="Pendulum-v1", total_steps=400, learning_starts=200, hidden=32, batch_size=32, buffer_size=10_000,
        utd_ratio=4, causal_sample_size=200, causal_interval=200, reset_interval=100, reset_start=50,
        eval_every=200, eval_episodes=1, checkpoint_every=200, log_every=100, out=str(tmp_path / "run"),
        progress=False, device="cpu",
    )
    return replace(base, **kw)


def _batch(n: int = 6, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, 3, generator=g), actions=torch.rand(n, 1, generator=g) * 4 - 2,
        rewards=torch.randn(n, generator=g), next_obs=torch.randn(n, 3, generator=g),
        terminated=torch.tensor([0.0, 1.0] * (n // 2)), truncated=torch.zeros(n),
    )


def _constant_members(critic: torch.nn.Module, values: torch.Tensor) -> None:
    """Make member j of an EnsembleCritic return ``values[j]`` for every input."""
    last = critic.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(values.view(-1, 1, 1))


def _buffer(n: int = 64, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(3, 1, 1000, seed=seed)
    for _ in range(n):
        buf.add(rng.normal(size=3), rng.uniform(-2, 2, 1), rng.normal(), rng.normal(size=3), False, False)
    return buf


@pytest.mark.parametrize("m", [1, 2, 3, 10])
def test_target_is_the_min_over_exactly_m_drawn_target_critics(tmp_path, m):
    cfg = tiny(tmp_path, algo="redq", critics=10, target_critics=m, init_alpha=1e-8, seed=7)
    agent = REDQAgent(3, SPACE, cfg, CPU)
    values = torch.tensor([5.0, -1.0, 3.0, 0.5, 9.0, -4.0, 2.0, 7.0, 1.5, -2.5])  # distinct, unordered
    _constant_members(agent.critic_target, values)
    batch = _batch()
    replica = torch.Generator().manual_seed(7)  # the agent's subset generator is seeded with cfg.seed
    subsets = set()
    for _ in range(40):
        expected_idx = torch.randperm(10, generator=replica)[:m]
        y = agent.critic_target_value(batch)
        assert sorted(agent.last_subset.tolist()) == sorted(expected_idx.tolist())
        assert len(set(agent.last_subset.tolist())) == m
        q_min = values[expected_idx].min()
        expected = batch.rewards + 0.99 * (1 - batch.terminated) * q_min  # alpha = 1e-8: entropy term < 1e-6
        torch.testing.assert_close(y, expected, rtol=0, atol=1e-5)
        subsets.add(tuple(sorted(expected_idx.tolist())))
    if m == 10:
        assert subsets == {tuple(range(10))}  # M = N: the min over all (MaxMin)
    else:
        assert len(subsets) > 5  # a fresh subset per minibatch
    # the largest value can never be the min of >= 2 distinct members
    if m >= 2:
        ys = {round(float(values[list(s)].min()), 3) for s in subsets}
        assert 9.0 not in ys


def test_ensemble_member_subset_equals_indexing_the_full_ensemble():
    from integrations.common.networks import EnsembleCritic

    critic = EnsembleCritic(3, 2, 10, (16, 16), ("elu", "relu"))
    obs, act = torch.randn(7, 3), torch.randn(7, 2)
    idx = torch.tensor([8, 2, 5])
    torch.testing.assert_close(critic(obs, act, members=idx), critic(obs, act)[idx], rtol=1e-6, atol=1e-6)
    critic(obs, act, members=idx).sum().backward()
    grads = critic.net[0].weight.grad.flatten(1).abs().sum(1)
    assert set(torch.nonzero(grads).flatten().tolist()) == {2, 5, 8}  # the others were not evaluated


def test_policy_maximises_the_mean_of_all_online_critics(tmp_path):
    agent = REDQAgent(3, SPACE, tiny(tmp_path, algo="redq", critics=10), CPU)
    values = torch.arange(10, dtype=torch.float32) * 1.5 - 3.0
    _constant_members(agent.critic, values)
    q = agent.policy_q(torch.randn(4, 3), torch.rand(4, 1))
    torch.testing.assert_close(q, torch.full((4,), values.mean().item()))
    assert not torch.allclose(q, torch.full((4,), values.min().item()))


def test_one_update_is_g_critic_steps_with_polyak_each_and_one_policy_step(tmp_path, monkeypatch):
    agent = REDQAgent(3, SPACE, tiny(tmp_path, utd_ratio=5, critics=4), CPU)
    polyak_calls = []
    real = redq_ace.soft_update
    monkeypatch.setattr(redq_ace, "soft_update", lambda t, s, tau: (polyak_calls.append(tau), real(t, s, tau)))
    buf = _buffer()
    before = [p.clone() for p in agent.critic_target.parameters()]
    metrics = agent.update(buf)
    assert agent.critic_updates == 5 and agent.updates == 1
    assert polyak_calls == [0.005] * 5
    critic_steps = {int(s["step"]) for s in agent.critic_opt.state.values()}
    actor_steps = {int(s["step"]) for s in agent.actor_opt.state.values()}
    alpha_steps = {int(s["step"]) for s in agent.alpha_opt.state.values()}
    assert critic_steps == {5} and actor_steps == {1} and alpha_steps == {1}
    assert all(not torch.equal(b, p) for b, p in zip(before, agent.critic_target.parameters(), strict=True))
    for key in ("critic_loss", "actor_loss", "q_mean", "alpha_loss"):
        assert math.isfinite(float(metrics[key])), key
    agent.update(buf)
    assert agent.critic_updates == 10 and agent.updates == 2


def test_ace_reset_follows_the_policy_step_after_all_critic_steps(tmp_path, monkeypatch):
    agent = REDQAgent(3, SPACE, tiny(tmp_path, algo="ace-redq", utd_ratio=3, critics=4, reset_interval=1,
                                     reset_start=0), CPU)
    order: list[str] = []
    import integrations.sac_ace as sac_ace

    labels = {id(agent.critic_opt): "critic", id(agent.actor_opt): "actor", id(agent.alpha_opt): "temperature"}
    from integrations.common import fast

    real_step = fast.adam_step
    step = lambda opt: (order.append(labels[id(opt)]), real_step(opt))[1]  # noqa: E731
    monkeypatch.setattr(sac_ace, "adam_step", step)  # the autograd steps and the temperature's
    monkeypatch.setattr(fast, "adam_step", step)  # the closed-form steps (analytic.apply_grads)
    for obj, name, label in ((agent.ace, "after_actor_backward", "reset"), (redq_ace, "soft_update", "polyak")):
        real = getattr(obj, name)
        monkeypatch.setattr(obj, name, lambda *a, _real=real, _label=label, **k: (order.append(_label), _real(*a, **k))[1])
    metrics = agent.update(_buffer())
    assert order == ["critic", "polyak"] * 3 + ["actor", "reset", "temperature"]
    (event,) = agent.ace.ace_reset.history
    assert metrics["reset/eta"] == event.eta and event.update == 1


def test_target_entropy_auto_mbpo_number_and_errors(tmp_path):
    assert resolve_target_entropy("auto", "Walker2d-v5", 6) == -6.0
    assert resolve_target_entropy("mbpo", "Hopper-v5", 3) == -1.0
    assert resolve_target_entropy("mbpo", "HalfCheetah-v4", 6) == -3.0
    assert resolve_target_entropy("-2.5", "dmc/cheetah-run", 6) == -2.5
    with pytest.raises(ValueError, match="no value for"):
        resolve_target_entropy("mbpo", "dmc/cheetah-run", 6)
    with pytest.raises(ValueError, match="auto"):
        resolve_target_entropy("high", "Hopper-v5", 3)
    agent = REDQAgent(3, SPACE, tiny(tmp_path, env="Ant-v5", target_entropy="mbpo"), CPU)
    assert agent.target_entropy == -4.0
    assert REDQAgent(3, SPACE, tiny(tmp_path), CPU).target_entropy == -1.0


def test_bad_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="target_critics"):
        REDQAgent(3, SPACE, tiny(tmp_path, critics=3, target_critics=4), CPU)
    with pytest.raises(ValueError, match="utd_ratio"):
        REDQAgent(3, SPACE, tiny(tmp_path, utd_ratio=0), CPU)
    with pytest.raises(ValueError, match="algo must be one of 'ace-redq', 'redq', got 'ace'"):
        REDQAgent(3, SPACE, tiny(tmp_path, algo="ace"), CPU)
    with pytest.raises(TypeError, match="Box"):
        REDQAgent(3, gym.spaces.Discrete(3), tiny(tmp_path), CPU)


def test_ace_redq_resets_policy_and_the_whole_ensemble(tmp_path):
    agent = REDQAgent(3, SPACE, tiny(tmp_path, algo="ace-redq", critics=10), CPU)
    (group,) = agent.ace.ace_reset.others
    assert group.module is agent.critic and list(group.targets) == [agent.critic_target]
    assert group.module.net[0].weight.shape[0] == 10  # all N members are in the reset module
    plain = REDQAgent(3, SPACE, tiny(tmp_path, algo="redq"), CPU)
    assert plain.ace.ace_reset is None and plain.ace.causal_tracker is None


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_every_variant_trains_with_finite_losses(tmp_path, algo):
    summary = train(tiny(tmp_path, algo=algo))
    agent: REDQAgent = summary["agent"]
    assert summary["step"] == 400
    assert agent.updates == 200 and agent.critic_updates == 4 * 200
    rows = read_csv(Path(summary["out"]) / "train.csv")
    assert [r["step"] for r in rows] == [300, 400]
    for key in ("critic_loss", "actor_loss", "alpha", "q_mean"):
        assert all(math.isfinite(r[key]) for r in rows), key
    if algo == "ace-redq":
        assert [h.step for h in agent.ace.causal_tracker.history] == [200, 400]
        np.testing.assert_array_equal(agent.ace.weights.numpy(), agent.ace.causal_tracker.weights)
        assert [e.update for e in agent.ace.ace_reset.history] == [100, 200]
    else:
        assert agent.ace.causal_tracker is None and agent.ace.ace_reset is None


@pytest.mark.slow
def test_resume_continues_counters_buffer_and_subset_generator(tmp_path):
    first = train(tiny(tmp_path, total_steps=300, checkpoint_every=300, eval_every=300))
    saved = load_checkpoint(Path(first["out"]) / "checkpoint.pt")
    assert saved["step"] == 300 and saved["buffer"]["size"] == 300
    assert saved["agent"]["updates"] == 100 and saved["agent"]["critic_updates"] == 400
    # the checkpoint restores the REDQ-specific state exactly
    fresh = REDQAgent(3, SPACE, tiny(tmp_path), CPU)
    fresh.load_state_dict(saved["agent"])
    assert fresh.critic_updates == 400
    assert torch.equal(fresh.subset_rng.get_state(), first["agent"].subset_rng.get_state())
    for p, q in zip(fresh.critic_target.parameters(), first["agent"].critic_target.parameters(), strict=True):
        assert torch.equal(p, q)
    summary = train(tiny(tmp_path, total_steps=400, resume=True, checkpoint_every=300, eval_every=300))
    agent = summary["agent"]
    assert summary["step"] == 400
    assert agent.updates == 200 and agent.critic_updates == 800
    assert load_checkpoint(Path(summary["out"]) / "checkpoint.pt")["buffer"]["size"] == 400
    assert [h.step for h in agent.ace.causal_tracker.history] == [200, 400]


def test_cli_help_lists_the_redq_flags(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for name in ("--critics", "--target-critics", "--utd-ratio", "--target-entropy", "--algo", "--resume"):
        assert name in text
    assert "ace-redq" in text
