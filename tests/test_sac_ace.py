"""ACE on SAC (integrations/sac_ace.py): targets, variants, causal weights, resume, seeding."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.analysis.plots import run_causal_weights
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.checkpoint import load_checkpoint
from integrations.common.runlog import read_csv
from integrations.sac_ace import ALGOS, VARIANTS, SACAgent, SACConfig, main, train

ROOT = Path(__file__).resolve().parent.parent


def tiny(tmp_path: Path, **kw) -> SACConfig:
    base = SACConfig(
        env="Pendulum-v1", total_steps=600, learning_starts=200, hidden=32, batch_size=32, buffer_size=10_000,
        causal_sample_size=200, causal_interval=200, reset_interval=150, reset_start=50, eval_every=300,
        eval_episodes=1, checkpoint_every=300, log_every=100, out=str(tmp_path / "run"), progress=False,
        device="cpu",
    )
    return replace(base, **kw)


def _batch(obs_dim: int = 3, action_dim: int = 1, n: int = 8, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, obs_dim, generator=g), actions=torch.rand(n, action_dim, generator=g) * 4 - 2,
        rewards=torch.randn(n, generator=g), next_obs=torch.randn(n, obs_dim, generator=g),
        terminated=torch.tensor([0.0, 1.0] * (n // 2)), truncated=torch.tensor([1.0, 0.0] * (n // 2)),
    )


def _hand_target(agent: SACAgent, batch: Batch, weights: torch.Tensor) -> torch.Tensor:
    """SAC's soft target written out from scratch (Haarnoja et al. 2018, Eq. 3 and App. C)."""
    with torch.no_grad():
        out = agent.actor.trunk(batch.next_obs)
        mean, log_std = out.chunk(2, dim=-1)
        log_std = log_std.clamp(-5, 2)
        eps = torch.randn(mean.shape)
        u = mean + log_std.exp() * eps
        scale, bias = agent.actor.action_scale, agent.actor.action_bias
        a = torch.tanh(u) * scale + bias
        normal = torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
        per_dim = normal - torch.log(scale * (1 - torch.tanh(u) ** 2))
        logp = (per_dim * weights).sum(-1)
        x = torch.cat([batch.next_obs, a], -1)
        qs = []
        for j in range(2):
            h = x
            layers = [m for m in agent.critic_target.net if hasattr(m, "ensemble_size")]
            for k, layer in enumerate(layers):
                h = h @ layer.weight[j] + layer.bias[j, 0]
                if k < len(layers) - 1:
                    h = torch.relu(h)
            qs.append(h.squeeze(-1))
        q = torch.minimum(qs[0], qs[1])
        alpha = agent.log_alpha.exp()
        return batch.rewards + 0.99 * (1 - batch.terminated) * (q - alpha * logp)


def _agent(algo: str, tmp_path: Path) -> SACAgent:
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    torch.manual_seed(0)
    agent = SACAgent(3, space, tiny(tmp_path, algo=algo, init_alpha=0.3), torch.device("cpu"))
    return agent


def test_agent_feeds_the_tracker_and_uses_its_weights(tmp_path):
    from ace_plug.synthetic import synthetic_transitions

    data = synthetic_transitions(400, state_dim=3, action_dim=4, seed=0)
    space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    agent = SACAgent(3, space, tiny(tmp_path, algo="ace", causal_sample_size=300, causal_interval=300), torch.device("cpu"))
    for t in range(400):
        agent.observe(data.states[t], data.actions[t], float(data.rewards[t]), data.states[t], False, False, {})
        if t == 298:
            assert torch.equal(agent.ace.weights, torch.ones(4))  # before the first fit
    assert [h.step for h in agent.ace.causal_tracker.history] == [300]
    np.testing.assert_array_equal(agent.ace.weights.numpy(), agent.ace.causal_tracker.weights)
    effective = np.flatnonzero(data.action_effects)
    ranked = np.argsort(-agent.ace.weights.numpy())
    assert set(ranked[: len(effective)]) == set(effective)
    assert agent.ace.weights.sum().item() == pytest.approx(4.0)
    plain = SACAgent(3, space, tiny(tmp_path, algo="sac"), torch.device("cpu"))
    plain.observe(data.states[0], data.actions[0], 1.0, data.states[0], False, False, {})
    assert plain.ace.causal_tracker is None and torch.equal(plain.ace.weights, torch.ones(4))


def test_sac_target_equals_hand_computation(tmp_path):
    agent = _agent("sac", tmp_path)
    batch = _batch()
    torch.manual_seed(42)
    y = agent.critic_target_value(batch)
    torch.manual_seed(42)
    expected = _hand_target(agent, batch, torch.ones(1))
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)
    # truncation bootstraps, termination does not
    assert torch.all((batch.truncated == 1) <= (y != batch.rewards))
    assert torch.equal(y[batch.terminated == 1], batch.rewards[batch.terminated == 1])


def test_causal_weights_enter_the_target(tmp_path):
    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    torch.manual_seed(0)
    agent = SACAgent(3, space, tiny(tmp_path, algo="causal-sac", init_alpha=0.3), torch.device("cpu"))
    agent.ace.set_weights([2.0, 0.5, 0.5])
    batch = _batch(action_dim=3)
    torch.manual_seed(1)
    y = agent.critic_target_value(batch)
    torch.manual_seed(1)
    expected = _hand_target(agent, batch, torch.tensor([2.0, 0.5, 0.5]))
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)
    torch.manual_seed(1)
    assert not torch.allclose(expected, _hand_target(agent, batch, torch.ones(3)))


@pytest.mark.slow
@pytest.mark.plots
@pytest.mark.parametrize("algo", [a for a in ALGOS if not VARIANTS[a].rnd])  # sac-rnd, ace-rnd: tests/test_rnd.py
def test_every_variant_trains_with_finite_losses(tmp_path, algo):
    summary = train(tiny(tmp_path, algo=algo))
    agent: SACAgent = summary["agent"]
    assert summary["step"] == 600
    rows = read_csv(Path(summary["out"]) / "train.csv")
    assert len(rows) == 4  # steps 300..600 every 100 (learning starts after 200)
    for key in ("critic_loss", "actor_loss", "alpha"):
        assert all(math.isfinite(r[key]) for r in rows), key
    ev = read_csv(Path(summary["out"]) / "eval.csv")
    assert [r["step"] for r in ev] == [300, 600]
    assert (Path(summary["out"]) / "learning_curve.png").is_file()
    # the logs hold the fits the end-of-run figure drew (python -m integrations.analysis.plot_run redraws it)
    assert run_causal_weights(Path(summary["out"]) / "fits.csv", Path(summary["out"]) / "train.csv") == agent.causal_history()
    assert agent.updates == 400
    if algo in ("ace", "causal-sac"):
        # the weights used in the loss are the tracker's, refitted every 200 steps
        assert [h.step for h in agent.ace.causal_tracker.history] == [200, 400, 600]
        np.testing.assert_array_equal(agent.ace.weights.numpy(), agent.ace.causal_tracker.weights)
        assert agent.ace.causal_tracker.weights.sum() == pytest.approx(1.0)  # softmax * dim A, dim A = 1
        assert (Path(summary["out"]) / "causal_weights.png").is_file()
    else:
        assert agent.ace.causal_tracker is None and torch.equal(agent.ace.weights, torch.ones(1))
    if algo in ("ace", "sac-reset"):
        assert [e.update for e in agent.ace.ace_reset.history] == [150, 300]
        assert all(0.0 <= e.eta <= 0.8 for e in agent.ace.ace_reset.history)
    else:
        assert agent.ace.ace_reset is None


@pytest.mark.slow
def test_seeding_makes_runs_identical(tmp_path):
    a = train(tiny(tmp_path / "a", total_steps=400, eval_every=400, checkpoint_every=400))
    b = train(tiny(tmp_path / "b", total_steps=400, eval_every=400, checkpoint_every=400))
    for p, q in zip(a["agent"].actor.parameters(), b["agent"].actor.parameters(), strict=True):
        assert torch.equal(p, q)
    assert a["last_eval"] == b["last_eval"]


@pytest.mark.slow
def test_resume_after_kill_continues_from_checkpoint(tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, str(ROOT / "integrations" / "sac_ace.py"), "--env", "Pendulum-v1", "--algo", "ace",
           "--total-steps", "20000", "--learning-starts", "200", "--hidden", "32", "--batch-size", "32",
           "--causal-sample-size", "200", "--causal-interval", "200", "--checkpoint-every", "300",
           "--eval-every", "100000", "--buffer-size", "10000", "--out", str(out), "--device", "cpu", "--no-progress", "--seed", "3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = out / "checkpoint.pt"
    deadline = time.time() + 450  # generous: a loaded machine can be very slow
    try:
        while time.time() < deadline:
            if ckpt.is_file():
                try:
                    if load_checkpoint(ckpt)["step"] >= 600:
                        break
                except Exception:  # a checkpoint being replaced right now
                    pass
            if proc.poll() is not None:
                pytest.fail(f"training exited early: {proc.stderr.read().decode()[-2000:]}")
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoint after 450 s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    saved = load_checkpoint(ckpt)
    step = saved["step"]
    assert step % 300 == 0 and step >= 600
    assert saved["buffer"]["size"] == step
    cfg = tiny(tmp_path, out=str(out), total_steps=step + 200, seed=3, resume=True, learning_starts=200,
               causal_sample_size=200, causal_interval=200, eval_every=100_000, checkpoint_every=300,
               reset_interval=200_000, reset_start=5_000, log_every=1000)
    summary = train(cfg)
    assert summary["step"] == step + 200
    agent = summary["agent"]
    assert agent.updates == saved["agent"]["updates"] + 200
    assert agent.ace.causal_tracker.steps == step + 200
    saved_fits = saved["agent"]["ace"]["causal"]["history"]
    assert [h.step for h in agent.ace.causal_tracker.history][: len(saved_fits)] == [
        h["step"] if isinstance(h, dict) else h.step for h in saved_fits
    ]
    final = load_checkpoint(ckpt)
    assert final["buffer"]["size"] == step + 200


def test_cli_help_documents_the_shared_flags(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for name in ("--env", "--algo", "--total-steps", "--seed", "--device", "--out", "--resume", "--eval-every",
                 "--checkpoint-every", "--causal-method"):
        assert name in text


def _filled_buffer(obs_dim: int = 3, action_dim: int = 1, n: int = 64) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(obs_dim, action_dim, 1000, seed=0)
    for _ in range(n):
        buf.add(rng.normal(size=obs_dim), rng.uniform(-2, 2, action_dim), rng.normal(), rng.normal(size=obs_dim),
                False, False)
    return buf


def test_dormancy_is_measured_once_per_update_and_logged_from_ace(tmp_path, monkeypatch):
    """An update that is both a reset and a log update reads the policy's gradients once
    (issue 11.1): the schedule's measurement is the logged one."""
    from ace_plug import dormancy

    calls = []
    real = dormancy.dormant_neuron_counts

    def counting(module, tau, **kw):
        calls.append(module)
        return real(module, tau, **kw)

    monkeypatch.setattr(dormancy, "dormant_neuron_counts", counting)
    agent = SACAgent(3, gym.spaces.Box(-2.0, 2.0, (1,), np.float32),
                     tiny(tmp_path, algo="ace", reset_interval=2, reset_start=0, log_every=2), torch.device("cpu"))
    buf = _filled_buffer()
    agent.update(buf)
    assert calls == []  # update 1: neither due
    metrics = agent.update(buf)
    assert calls == [agent.actor]  # update 2: reset and log measurement, one reading
    (event,) = agent.ace.ace_reset.history
    assert metrics["reset/dormancy"] == event.dormancy == agent.progress()["dormancy"] == agent.ace.dormancy
    assert not hasattr(agent, "weights") and "weights" not in agent.state_dict()  # the weights live in agent.ace


def test_learn_runs_sacs_steps_in_order(tmp_path, monkeypatch):
    """Target, critic step, actor step, ACE reset, temperature, Polyak (SB3's SAC.train order)."""
    from integrations import sac_ace

    agent = SACAgent(3, gym.spaces.Box(-2.0, 2.0, (1,), np.float32),
                     tiny(tmp_path, algo="ace", reset_interval=1, reset_start=0, target_update_interval=1),
                     torch.device("cpu"))
    order: list[str] = []

    def spy(obj, name, label):
        real = getattr(obj, name)

        def wrapped(*args, **kwargs):
            order.append(label)
            return real(*args, **kwargs)

        monkeypatch.setattr(obj, name, wrapped)

    spy(agent, "critic_target_value", "target")
    spy(agent.critic_opt, "step", "critic")
    spy(agent.actor_opt, "step", "actor")
    spy(agent.ace, "after_actor_backward", "reset")
    spy(agent.alpha_opt, "step", "temperature")
    spy(sac_ace, "soft_update", "polyak")
    agent.update(_filled_buffer())
    assert order == ["target", "critic", "actor", "reset", "temperature", "polyak"]


def test_algo_choices_come_from_the_variants_table(capsys):
    from integrations.common.config import build_parser
    assert ALGOS == tuple(VARIANTS) == ("ace", "causal-sac", "sac-reset", "sac", "sac-rnd", "ace-rnd")
    action = next(a for a in build_parser(SACConfig)._actions if a.dest == "algo")
    assert tuple(action.choices) == ALGOS
    with pytest.raises(ValueError, match="algo must be one of 'ace', 'causal-sac', 'sac-reset', 'sac', 'sac-rnd', 'ace-rnd', got 'td3'"):
        SACConfig(algo="td3")
    with pytest.raises(SystemExit):
        main(["--algo", "td3"])
    assert "invalid choice: 'td3'" in capsys.readouterr().err


def test_causal_sync_reaches_the_ace_tracker(tmp_path, monkeypatch):
    from ace_plug.causal import tracker

    monkeypatch.setattr(tracker, "preload_estimator", lambda method: None)  # a foreground import costs seconds
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    for sync, background in ((True, False), (False, True)):
        agent = SACAgent(3, space, tiny(tmp_path, algo="causal-sac", causal_method="dagma", causal_sync=sync),
                         torch.device("cpu"))
        assert agent.ace.causal_tracker.background is background
        agent.close()
