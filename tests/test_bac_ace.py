"""ACE on BAC (integrations/bac_ace.py): the expectile loss, the BEE target by hand for
lambda = 0, 0.5, 1, V's regression target, V in the ACE reset, variants, resume."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.bac_ace import ALGOS, BACAgent, BACConfig, expectile_loss, main, train
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.checkpoint import load_checkpoint
from integrations.common.runlog import read_csv

CPU = torch.device("cpu")


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny networks (tests/conftest.py)


def tiny(tmp_path: Path, **kw) -> BACConfig:
    base = BACConfig(
        env="Pendulum-v1", total_steps=500, learning_starts=200, hidden=32, batch_size=32, buffer_size=10_000,
        causal_sample_size=200, causal_interval=200, reset_interval=150, reset_start=50, eval_every=250,
        eval_episodes=1, checkpoint_every=250, log_every=100, out=str(tmp_path / "run"), progress=False, device="cpu",
    )
    return replace(base, **kw)


def _batch(action_dim: int, n: int = 8, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, 3, generator=g), actions=torch.rand(n, action_dim, generator=g) * 2 - 1,
        rewards=torch.randn(n, generator=g), next_obs=torch.randn(n, 3, generator=g),
        terminated=torch.tensor([0.0, 1.0] * (n // 2)), truncated=torch.zeros(n),
    )


# ----------------------------------------------------------------------------- by hand


def _linear_stack(x: torch.Tensor, weights: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """``relu(x W1 + b1) ... W_L + b_L`` written out."""
    for k, (w, b) in enumerate(weights):
        x = x @ w + b
        if k < len(weights) - 1:
            x = torch.relu(x)
    return x


def _hand_v(agent: BACAgent, obs: torch.Tensor) -> torch.Tensor:
    layers = [m for m in agent.value if isinstance(m, torch.nn.Linear)]
    return _linear_stack(obs, [(m.weight.T, m.bias) for m in layers]).squeeze(-1)


def _hand_min_q(agent: BACAgent, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    layers = [m for m in agent.critic_target.net if hasattr(m, "ensemble_size")]
    x = torch.cat([obs, action], -1)
    qs = [_linear_stack(x, [(m.weight[j], m.bias[j, 0]) for m in layers]).squeeze(-1) for j in range(2)]
    return torch.minimum(qs[0], qs[1])


def _hand_bee_target(agent: BACAgent, batch: Batch, lam: float, weights: torch.Tensor) -> torch.Tensor:
    """Ji et al. 2023, BEE operator: lambda * exploitation + (1 - lambda) * exploration."""
    with torch.no_grad():
        mean, log_std = agent.actor.trunk(batch.next_obs).chunk(2, dim=-1)
        log_std = log_std.clamp(-5, 2)
        u = mean + log_std.exp() * torch.randn(mean.shape)
        scale, bias = agent.actor.action_scale, agent.actor.action_bias
        a_next = torch.tanh(u) * scale + bias
        per_dim = torch.distributions.Normal(mean, log_std.exp()).log_prob(u) - torch.log(scale * (1 - torch.tanh(u) ** 2))
        logp = (per_dim * weights).sum(-1)
        not_done = 1 - batch.terminated
        exploit = batch.rewards + 0.99 * not_done * _hand_v(agent, batch.next_obs)
        soft_q = _hand_min_q(agent, batch.next_obs, a_next) - agent.log_alpha.exp() * logp
        explore = batch.rewards + 0.99 * not_done * soft_q
        return lam * exploit + (1 - lam) * explore


# ----------------------------------------------------------------------------- tests


def test_expectile_loss_weighs_tau_above_and_one_minus_tau_below():
    pred = torch.zeros(4, requires_grad=True)
    target = torch.tensor([2.0, -1.0, 0.5, -3.0])
    loss = expectile_loss(pred, target, 0.7)
    expected = (0.7 * 4.0 + 0.3 * 1.0 + 0.7 * 0.25 + 0.3 * 9.0) / 4
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    # d/dpred of w * (t - p)^2 / n = -2 w (t - p) / n
    torch.testing.assert_close(pred.grad, torch.tensor([-2 * 0.7 * 2.0, 2 * 0.3 * 1.0, -2 * 0.7 * 0.5, 2 * 0.3 * 3.0]) / 4)
    # tau = 0.5 is half the mean squared error; the flipped expectile mirrors the weights
    assert expectile_loss(torch.zeros(4), target, 0.5).item() == pytest.approx(0.5 * (target**2).mean().item())
    assert expectile_loss(torch.zeros(4), -target, 0.3).item() == pytest.approx(expected)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="expectile"):
            expectile_loss(pred, target, bad)


def test_expectile_loss_minimiser_is_the_sample_expectile():
    samples = torch.tensor([0.0, 1.0, 2.0, 10.0])
    v = torch.zeros((), requires_grad=True)
    opt = torch.optim.SGD([v], lr=0.5)
    for _ in range(500):
        opt.zero_grad()
        expectile_loss(v.expand(4), samples, 0.7).backward()
        opt.step()
    # the 0.7-expectile e solves 0.7 * sum_{x > e} (x - e) = 0.3 * sum_{x < e} (e - x): here e in (2, 10)
    e = (0.7 * 10 + 0.3 * 3.0) / (0.7 + 0.3 * 3)
    assert v.item() == pytest.approx(e, abs=1e-4)
    assert v.item() > samples.mean().item()  # an upper expectile: above the mean for tau > 0.5


@pytest.mark.parametrize("lam", [0.0, 0.5, 1.0])
def test_bee_target_equals_hand_computation(tmp_path, lam):
    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    torch.manual_seed(0)
    agent = BACAgent(3, space, tiny(tmp_path, algo="ace-bac", bee_lambda=lam, init_alpha=0.3), CPU)
    agent.ace.set_weights([2.0, 0.5, 0.5])  # ACE: the causal weights enter the exploration half
    batch = _batch(3)
    torch.manual_seed(11)
    y = agent.critic_target_value(batch)
    torch.manual_seed(11)
    expected = _hand_bee_target(agent, batch, lam, agent.ace.weights)
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)
    terminal = batch.terminated == 1
    assert torch.equal(y[terminal], batch.rewards[terminal])  # no bootstrap through a termination
    torch.manual_seed(11)
    other = _hand_bee_target(agent, batch, 1.0 - lam, agent.ace.weights)
    if lam != 0.5:
        assert not torch.allclose(expected, other)  # lambda really selects between the two halves


def test_value_regresses_toward_min_target_q_on_buffer_actions(tmp_path):
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    agent = BACAgent(3, space, tiny(tmp_path, algo="bac", expectile=0.7, lr=3e-3), CPU)
    last = agent.critic_target.net[-1]
    with torch.no_grad():  # target member j returns c_j at every (s, a): min_j = -0.5
        last.weight.zero_()
        last.bias.copy_(torch.tensor([1.0, -0.5]).view(2, 1, 1))
    batch = _batch(2)
    q_data = agent.target_q(batch.obs, batch.actions)
    torch.testing.assert_close(q_data, torch.full((8,), -0.5))
    with torch.no_grad():
        v_before = agent.v(batch.obs)
    metrics = agent.value_step(batch)
    assert float(metrics["value_loss"]) == pytest.approx(expectile_loss(v_before, q_data, 0.7).item(), rel=1e-6)
    assert float(metrics["q_minus_v"]) == pytest.approx((q_data - v_before).mean().item(), rel=1e-5, abs=1e-6)
    for _ in range(300):
        agent.value_step(batch)
    torch.testing.assert_close(agent.v(batch.obs).detach(), q_data, atol=2e-2, rtol=0)


def test_ace_bac_resets_v_with_policy_critics_and_targets(tmp_path):
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    agent = BACAgent(3, space, tiny(tmp_path, algo="ace-bac", reset_interval=1, reset_start=0), CPU)
    modules = [g.module for g in agent.ace.ace_reset.others]
    assert modules == [agent.critic, agent.value]
    assert list(agent.ace.ace_reset.others[0].targets) == [agent.critic_target]
    buf = ReplayBuffer(3, 1, 100, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        buf.add(rng.normal(size=3), rng.uniform(-2, 2, 1), rng.normal(), rng.normal(size=3), False, False)
    v_after_step = {}
    real_step = agent.value_opt.step

    def record_step(*args, **kwargs):
        out = real_step(*args, **kwargs)
        v_after_step.update({id(p): p.detach().clone() for p in agent.value.parameters()})
        return out

    agent.value_opt.step = record_step
    agent.update(buf)
    (event,) = agent.ace.ace_reset.history
    assert event.reset and 0.0 <= event.eta <= 0.8
    # the reset came after V's step: it cleared V's Adam state and moved V by eta toward a fresh init
    assert len(agent.value_opt.state) == 0
    if event.eta > 0:
        assert any(not torch.equal(v_after_step[id(p)], p) for p in agent.value.parameters())
    plain = BACAgent(3, space, tiny(tmp_path, algo="bac"), CPU)
    plain.update(buf)
    assert plain.ace.ace_reset is None and len(plain.value_opt.state) > 0


def test_update_is_v_step_then_sacs_update_on_the_same_minibatch(tmp_path, monkeypatch):
    """V's step comes first (the BEE target reads the new V), then SAC's steps, on one minibatch."""
    from integrations import sac_ace

    agent = BACAgent(3, gym.spaces.Box(-2.0, 2.0, (1,), np.float32),
                     tiny(tmp_path, algo="ace-bac", reset_interval=1, reset_start=0, target_update_interval=1), CPU)
    order: list[str] = []
    batches: list[Batch] = []
    for obj, name, label in ((agent.value_opt, "step", "value"), (agent.critic_opt, "step", "critic"),
                             (agent.actor_opt, "step", "actor"), (agent.ace, "after_actor_backward", "reset"),
                             (agent.alpha_opt, "step", "temperature"), (sac_ace, "soft_update", "polyak")):
        real = getattr(obj, name)
        monkeypatch.setattr(obj, name, lambda *a, _real=real, _label=label, **k: (order.append(_label), _real(*a, **k))[1])
    for name in ("value_step", "critic_target_value", "actor_step"):
        real = getattr(agent, name)
        monkeypatch.setattr(agent, name, lambda batch, *a, _real=real: (batches.append(batch), _real(batch, *a))[1])
    buf = ReplayBuffer(3, 1, 100, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        buf.add(rng.normal(size=3), rng.uniform(-2, 2, 1), rng.normal(), rng.normal(size=3), False, False)
    metrics = agent.update(buf)
    assert order == ["value", "critic", "actor", "reset", "temperature", "polyak"]
    assert len(batches) == 3 and all(b is batches[0] for b in batches)
    assert {"value_loss", "q_minus_v", "critic_loss", "actor_loss", "reset/eta", "alpha_loss"} <= set(metrics)


def test_bad_settings_are_refused(tmp_path):
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    with pytest.raises(ValueError, match="bee_lambda"):
        BACAgent(3, space, tiny(tmp_path, bee_lambda=1.5), CPU)
    with pytest.raises(ValueError, match="expectile"):
        BACAgent(3, space, tiny(tmp_path, expectile=1.0), CPU)
    with pytest.raises(ValueError, match="algo must be one of 'ace-bac', 'bac', got 'redq'"):
        BACAgent(3, space, tiny(tmp_path, algo="redq"), CPU)
    with pytest.raises(TypeError, match="Box"):
        BACAgent(3, gym.spaces.Discrete(2), tiny(tmp_path), CPU)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_every_variant_trains_with_finite_losses(tmp_path, algo):
    summary = train(tiny(tmp_path, algo=algo))
    agent: BACAgent = summary["agent"]
    assert summary["step"] == 500 and agent.updates == 300
    rows = read_csv(Path(summary["out"]) / "train.csv")
    assert [r["step"] for r in rows] == [300, 400, 500]
    for key in ("critic_loss", "actor_loss", "value_loss", "q_minus_v", "alpha"):
        assert all(math.isfinite(r[key]) for r in rows), key
    if algo == "ace-bac":
        assert [h.step for h in agent.ace.causal_tracker.history] == [200, 400]
        assert [e.update for e in agent.ace.ace_reset.history] == [150, 300]
    else:
        assert agent.ace.causal_tracker is None and agent.ace.ace_reset is None


@pytest.mark.slow
def test_resume_restores_v_counters_and_buffer(tmp_path):
    first = train(tiny(tmp_path, total_steps=300, checkpoint_every=300, eval_every=300))
    saved = load_checkpoint(Path(first["out"]) / "checkpoint.pt")
    assert saved["step"] == 300 and saved["buffer"]["size"] == 300 and saved["agent"]["updates"] == 100
    fresh = BACAgent(3, gym.spaces.Box(-2.0, 2.0, (1,), np.float32), tiny(tmp_path), CPU)
    fresh.load_state_dict(saved["agent"])
    for p, q in zip(fresh.value.parameters(), first["agent"].value.parameters(), strict=True):
        assert torch.equal(p, q)
    assert fresh.value_opt.state_dict()["state"].keys() == first["agent"].value_opt.state_dict()["state"].keys()
    summary = train(tiny(tmp_path, total_steps=400, resume=True, checkpoint_every=300, eval_every=300))
    assert summary["step"] == 400 and summary["agent"].updates == 200
    assert load_checkpoint(Path(summary["out"]) / "checkpoint.pt")["buffer"]["size"] == 400


def test_cli_help_lists_the_bac_flags(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for name in ("--bee-lambda", "--expectile", "--algo", "--resume", "--checkpoint-every"):
        assert name in text
    assert "ace-bac" in text
