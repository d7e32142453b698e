"""RND (integrations/common/rnd.py) and its SAC variants sac-rnd / ace-rnd (integrations/sac_ace.py)."""

from __future__ import annotations

import copy
import shlex
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import load_checkpoint, save_checkpoint
from integrations.common.rnd import RND, IntrinsicRewardBuffer, RunningMeanStd
from integrations.sac_ace import VARIANTS, SACConfig, train, variants_help

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny networks: one thread is much faster


def _rnd(obs_dim: int = 3, seed: int = 0, **kw) -> RND:
    return RND(obs_dim, hidden=32, features=16, lr=1e-3, seed=seed, **kw)


def _mlp_by_hand(net: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``Linear -> ReLU -> ... -> Linear`` from the layers' weights, not the modules' forward."""
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    for k, layer in enumerate(linears):
        x = x @ layer.weight.T + layer.bias
        if k < len(linears) - 1:
            x = torch.relu(x)
    return x


def test_running_mean_std_equals_the_moments_of_all_data_seen():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(3.0, 2.0, size=(n, 4)) for n in (1, 7, 30, 2)]
    rms = RunningMeanStd((4,))
    for c in chunks:
        rms.update(c)
    data, eps = np.concatenate(chunks), 1e-4
    # the pseudo-count eps at mean 0, variance 1 is one more (tiny) sample of the pooled moments
    n = len(data)
    mean = data.mean(0) * n / (n + eps)
    var = (eps * 1.0 + n * data.var(0) + eps * n / (n + eps) * data.mean(0) ** 2) / (n + eps)
    np.testing.assert_allclose(rms.mean.numpy(), mean, rtol=1e-12)
    np.testing.assert_allclose(rms.var.numpy(), var, rtol=1e-10)
    assert rms.count == pytest.approx(n + eps)
    with pytest.raises(ValueError, match=r"shape \(4,\) got values of shape \(2, 3\)"):
        rms.update(np.zeros((2, 3)))


def test_bonus_of_a_state_seen_over_and_over_falls_while_a_novel_states_stays_higher():
    torch.manual_seed(0)
    rnd = _rnd()
    visited = torch.randn(200, 3)
    rnd.observe(visited)  # the observation statistics of everything the agent saw
    seen = visited[:1].expand(64, 3)  # one state, in every batch
    novel = torch.randn(64, 3) + torch.tensor([0.0, 3.0, -3.0])  # never trained on
    first_seen = rnd.prediction_error(seen[:1]).item()
    first_novel = rnd.prediction_error(novel).mean().item()
    errors = []
    for _ in range(200):
        errors.append(rnd.intrinsic_reward(seen[:1], update_stats=False).item())
        rnd.train_step(seen)
    last_seen = rnd.prediction_error(seen[:1]).item()
    last_novel = rnd.prediction_error(novel).mean().item()
    assert last_seen < 0.01 * first_seen  # the repeated state's bonus has collapsed ...
    assert errors[-1] < errors[60] < errors[0]  # ... steadily
    assert last_novel > 0.2 * first_novel  # the novel states' stays of its order
    assert last_novel > 100 * last_seen
    assert rnd.train_steps == 200


def test_statistics_and_networks_resume_from_a_checkpoint(tmp_path):
    torch.manual_seed(1)
    rnd = _rnd(seed=1)
    for _ in range(5):
        obs = torch.randn(16, 3) * 2 + 1
        rnd.observe(obs)
        rnd.intrinsic_reward(obs)
        rnd.train_step(obs)
    save_checkpoint(tmp_path / "ckpt.pt", {"rnd": rnd.state_dict()})
    other = _rnd(seed=2)  # other networks, empty statistics
    assert not torch.equal(other.obs_rms.mean, rnd.obs_rms.mean)
    other.load_state_dict(load_checkpoint(tmp_path / "ckpt.pt")["rnd"])
    for a, b in ((rnd.obs_rms, other.obs_rms), (rnd.reward_rms, other.reward_rms)):
        assert torch.equal(a.mean, b.mean) and torch.equal(a.var, b.var) and a.count == b.count
    assert rnd.obs_rms.count == pytest.approx(80 + 1e-4) and rnd.reward_rms.count == pytest.approx(80 + 1e-4)
    assert other.train_steps == 5
    # and both continue identically (predictor, Adam state and statistics all came back)
    obs = torch.randn(16, 3)
    for r in (rnd, other):
        r.observe(obs)
    assert torch.equal(rnd.intrinsic_reward(obs), other.intrinsic_reward(obs))
    assert torch.equal(rnd.train_step(obs), other.train_step(obs))
    for p, q in zip(rnd.predictor.parameters(), other.predictor.parameters(), strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match=r"observations of shape \(3,\) does not fit obs_dim 4"):
        _rnd(obs_dim=4).load_state_dict(rnd.state_dict())


def test_buffer_stores_the_env_reward_and_samples_env_reward_plus_coef_times_the_bonus():
    coef, n = 0.5, 40
    buf = IntrinsicRewardBuffer(ReplayBuffer(3, 1, 64, seed=0), _rnd(), coef=coef)
    next_obs = np.stack([np.full(3, t + 1.0) for t in range(n)])
    next_obs[-1] = [1000.0, -1000.0, 0.5]  # far out: its whitened value is clipped to [-5, 5]
    rewards = np.arange(n) / 10.0
    for t in range(n):
        buf.add(np.full(3, float(t)), [0.1], rewards[t], next_obs[t], False, False)
    assert len(buf) == n and buf.size == n
    np.testing.assert_array_equal(buf.rewards[:n], rewards.astype(np.float32))  # stored: the environment's

    before = copy.deepcopy(buf.rnd)
    idx = np.random.default_rng(0).integers(0, n, size=64)  # the wrapped buffer's draw (same seed)
    batch = buf.sample(64)
    torch.testing.assert_close(batch.next_obs, torch.as_tensor(next_obs[idx], dtype=torch.float32))

    # by hand: the observation statistics of the 40 next_obs (with the pseudo-count 1e-4 at mean 0, var 1)
    eps, x = 1e-4, next_obs
    mean = x.mean(0) * n / (n + eps)
    var = (eps + n * x.var(0) + eps * n / (n + eps) * x.mean(0) ** 2) / (n + eps)
    z = torch.as_tensor(np.clip((x[idx] - mean) / np.sqrt(var), -5.0, 5.0), dtype=torch.float32)
    assert z.max() == 5.0 and z.min() == -5.0  # the clip is exercised (the far-out row, drawn)
    with torch.no_grad():
        err = (_mlp_by_hand(before.predictor, z) - _mlp_by_hand(before.target, z)).square().mean(-1).double()
    b = len(idx)
    r_var = (eps + b * err.var(unbiased=False) + eps * b / (b + eps) * err.mean() ** 2) / (b + eps)
    expected = torch.as_tensor(rewards[idx], dtype=torch.float32) + coef * (err / r_var.sqrt()).float()
    torch.testing.assert_close(batch.rewards, expected, rtol=1e-5, atol=1e-5)

    np.testing.assert_array_equal(buf.rewards[:n], rewards.astype(np.float32))  # still unchanged after sampling
    assert buf.rnd.train_steps == 1  # the predictor trained on the batch ...
    assert not torch.equal(buf.rnd.predictor[0].weight, before.predictor[0].weight)
    assert torch.equal(buf.rnd.target[0].weight, before.target[0].weight)  # ... the target is fixed
    assert buf.state_dict().keys() == buf.buffer.state_dict().keys()  # the state is the wrapped buffer's
    with pytest.raises(ValueError, match="coef must be a finite number >= 0, got -1"):
        IntrinsicRewardBuffer(ReplayBuffer(3, 1, 4), _rnd(), coef=-1)
    with pytest.raises(ValueError, match="RND of obs_dim 4 for a buffer of obs_dim 3"):
        IntrinsicRewardBuffer(ReplayBuffer(3, 1, 4), _rnd(obs_dim=4))


def test_rnd_variants_in_the_table_and_help():
    assert VARIANTS["sac-rnd"] == (False, False, True) and VARIANTS["ace-rnd"] == (True, True, True)
    assert not any(VARIANTS[a].rnd for a in ("ace", "causal-sac", "sac-reset", "sac"))
    assert "sac-rnd (RND), ace-rnd (causal entropy + reset + RND)" in variants_help(VARIANTS)
    with pytest.raises(ValueError, match="rnd_lr"):
        SACConfig(rnd_lr=0.0)


def _tiny(out: Path, algo: str, **kw) -> SACConfig:
    # Pendulum's episodes are 200 steps: a checkpoint at step 200 falls on an episode's end, so a run
    # resumed there continues exactly as the run that went on
    base = SACConfig(
        env="Pendulum-v1", algo=algo, total_steps=300, learning_starts=100, hidden=32, batch_size=32, buffer_size=1_000,
        causal_sample_size=100, causal_interval=100, causal_method="reward-ols", reset_interval=100, reset_start=50,
        eval_every=200, eval_episodes=1, checkpoint_every=200, log_every=100, out=str(out), progress=False,
        device="cpu", threads=1, rnd_hidden=32, rnd_features=16,
    )
    return replace(base, **kw)


def _flat(tree, prefix=""):
    if isinstance(tree, torch.Tensor):
        yield prefix, tree
    elif isinstance(tree, np.ndarray):
        yield prefix, torch.from_numpy(tree)
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            yield from _flat(tree[k], f"{prefix}.{k}")
    elif isinstance(tree, (list, tuple)):
        for i, v in enumerate(tree):
            yield from _flat(v, f"{prefix}.{i}")


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac-rnd", "ace-rnd"])
def test_rnd_variants_train_and_resume_exactly(tmp_path, algo):
    straight = train(_tiny(tmp_path / "straight", algo))
    train(_tiny(tmp_path / "split", algo, total_steps=200))
    resumed = train(_tiny(tmp_path / "split", algo, resume=True))
    assert resumed["step"] == 300
    agent = resumed["agent"]
    assert agent.rnd.train_steps == 200  # one predictor step per update (updates after step 100)
    assert agent.rnd.obs_rms.count == pytest.approx(300 + 1e-4)  # every next_obs, before and after the resume
    a = dict(_flat(load_checkpoint(tmp_path / "straight" / "checkpoint.pt")["agent"]))
    b = dict(_flat(load_checkpoint(tmp_path / "split" / "checkpoint.pt")["agent"]))
    assert any(k.startswith(".rnd.") for k in a) and a.keys() == b.keys()
    assert [k for k in a if not torch.equal(a[k], b[k])] == []  # networks, RND and its statistics all equal
    assert straight["last_eval"] == resumed["last_eval"]
    final = load_checkpoint(tmp_path / "split" / "checkpoint.pt")
    stored = final["buffer"]["rewards"]
    assert stored.shape == (300,) and (stored <= 0).all()  # Pendulum's own rewards, no bonus in them
    if algo == "ace-rnd":
        # ACE's causal model saw the environment's rewards: D_c (the last 100) equals what the buffer stores
        dc = final["agent"]["ace"]["causal"]["rewards"]
        np.testing.assert_array_equal(dc.astype(np.float32), stored[200:])


def test_study_dry_run_lists_the_rnd_variants(tmp_path, capsys):
    from integrations import study

    assert study.main(["--dry-run", "--algos", "sac-rnd", "ace-rnd", "--envs", "Pendulum-v1", "--seeds", "0",
                       "--total-steps", "300", "--out", str(tmp_path)]) == 0
    lines = [shlex.split(line) for line in capsys.readouterr().out.splitlines()]
    assert [(c[2], c[c.index("--algo") + 1]) for c in lines] == [("integrations.sac_ace", "sac-rnd"),
                                                                  ("integrations.sac_ace", "ace-rnd")]
