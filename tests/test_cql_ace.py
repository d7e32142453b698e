"""CQL and CQL+ACE (integrations/cql_ace.py): the conservative penalty against a hand
computation, the target, the Lagrange multiplier, training, the ACE plug-ins, resume."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from integrations.common.buffer import Batch
from integrations.common.checkpoint import load_checkpoint
from integrations.common.datasets import OfflineDataset
from integrations.common.networks import EnsembleLinear
from integrations.common.runlog import read_csv
from integrations.cql_ace import ALGOS, CQLAgent, CQLConfig, main, orthogonal_init_, train
from integrations.make_dataset import MakeDatasetConfig, make_dataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SPACE = gym.spaces.Box(np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32))


def tiny(tmp_path: Path, **kw) -> CQLConfig:
    base = CQLConfig(env=str(tmp_path / "data.npz"), total_steps=40, hidden=16, layers=2, batch_size=16,
                     eval_every=20, eval_episodes=1, checkpoint_every=20, log_every=10, out=str(tmp_path / "run"),
                     progress=False, device="cpu", causal_sample_size=300, reset_interval=15, reset_start=10)
    return replace(base, **kw)


def _toy_dataset(obs_dim: int = 3, action_dim: int = 2, n: int = 100, seed: int = 0) -> OfflineDataset:
    """Random transitions of the right shapes, for agents whose dataset is not trained on."""
    rng = np.random.default_rng(seed)
    return OfflineDataset(rng.normal(size=(n, obs_dim)), rng.uniform(-1, 1, (n, action_dim)), rng.normal(size=n),
                          rng.normal(size=(n, obs_dim)), np.zeros(n), np.zeros(n), name="toy")


TOY = _toy_dataset()


@pytest.fixture
def data_path(pendulum_dataset: Path) -> Path:
    """The shared small random Pendulum dataset (tests/conftest.py)."""
    return pendulum_dataset


class KnownCritic(nn.Module):
    """Two closed-form Q-functions, ``(2, B)``: Q_0 = s_0 a_0 - a_1^2, Q_1 = 0.5 s_1 + cos(a_0 + a_1)."""

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        q0 = obs[:, 0] * action[:, 0] - action[:, 1] ** 2
        q1 = 0.5 * obs[:, 1] + torch.cos(action[:, 0] + action[:, 1])
        return torch.stack([q0, q1])


def _known_q(j: int, s: np.ndarray, a: np.ndarray) -> float:
    return float(s[0] * a[0] - a[1] ** 2) if j == 0 else float(0.5 * s[1] + math.cos(a[0] + a[1]))


def _policy_log_density(agent: CQLAgent, obs: torch.Tensor, a: np.ndarray, weights: np.ndarray) -> float:
    """log pi(a|s) of the tanh-squashed Gaussian, per dimension by hand, weighted."""
    with torch.no_grad():
        mean, log_std = agent.actor(obs.unsqueeze(0))
    mean, std = mean[0].double().numpy(), log_std[0].double().exp().numpy()
    scale, bias = np.array([2.0, 1.0]), np.array([0.0, 0.0])
    y = (a - bias) / scale
    u = np.arctanh(np.clip(y, -1 + 1e-7, 1 - 1e-7))
    gauss = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi)
    per_dim = gauss - np.log(scale * (1 - y**2))
    return float(np.dot(weights, per_dim))


def _batch(n: int = 4, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=torch.randn(n, 3, generator=g), actions=torch.rand(n, 2, generator=g) * 2 - 1,
                 rewards=torch.randn(n, generator=g), next_obs=torch.randn(n, 3, generator=g),
                 terminated=torch.tensor([0.0, 1.0] * (n // 2)), truncated=torch.zeros(n))


@pytest.mark.parametrize("algo,weights", [("cql", [1.0, 1.0]), ("cql-ace", [1.6, 0.4])])
def test_cql_penalty_equals_hand_computation(tmp_path, algo, weights):
    torch.manual_seed(0)
    cfg = tiny(tmp_path, algo=algo, cql_n_actions=3, cql_temp=1.0)
    agent = CQLAgent(TOY, SPACE, cfg, torch.device("cpu"))
    agent.critic = KnownCritic()
    agent.ace.set_weights(weights)
    batch = _batch()
    q_data = agent.critic(batch.obs, batch.actions)
    pen = agent.cql_penalty(batch, q_data)
    w = np.array(weights)
    log_uniform = -math.log(4.0 * 2.0)  # box widths 4 and 2
    expected = np.zeros(2)
    for j in range(2):
        for b in range(4):
            s, s_next = batch.obs[b].numpy(), batch.next_obs[b]
            terms = []
            for k in range(3):
                u = pen.random_actions[b, k].numpy()
                assert -2 <= u[0] <= 2 and -1 <= u[1] <= 1
                terms.append(_known_q(j, s, u) - log_uniform)
                a_next = pen.next_actions[b, k].double().numpy()
                terms.append(_known_q(j, s, a_next) - _policy_log_density(agent, s_next, a_next, w))
                a_cur = pen.current_actions[b, k].double().numpy()
                terms.append(_known_q(j, s, a_cur) - _policy_log_density(agent, batch.obs[b], a_cur, w))
            lse = math.log(sum(math.exp(t) for t in terms))
            expected[j] += (lse - _known_q(j, s, batch.actions[b].numpy())) / 4
    np.testing.assert_allclose(pen.gap.numpy(), expected, rtol=1e-4, atol=1e-4)
    # without importance sampling: the plain log-sum-exp over the samples and the data action
    agent.cfg = replace(cfg, cql_importance_sample=False)
    plain = agent.cql_penalty(batch, q_data)
    j, b = 1, 2
    s = batch.obs[b].numpy()
    acts = [*plain.random_actions[b].numpy(), batch.actions[b].numpy(), *plain.next_actions[b].numpy(),
            *plain.current_actions[b].numpy()]
    lse = math.log(sum(math.exp(_known_q(j, s, a)) for a in acts))
    assert plain.logsumexp[j, b].item() == pytest.approx(lse, rel=1e-5)


def test_causal_weights_enter_only_the_policy_corrections(tmp_path):
    torch.manual_seed(0)
    agent = CQLAgent(TOY, SPACE, tiny(tmp_path, algo="cql-ace"), torch.device("cpu"))
    lp = torch.tensor([[-1.0, -3.0]])
    agent.ace.set_weights([1.5, 0.5])
    assert agent.ace.log_prob(lp).item() == pytest.approx(-3.0)
    assert agent.proposal_log_prob(lp).item() == pytest.approx(-3.0)
    agent.cfg = replace(agent.cfg, causal_importance_sampling=False)
    assert agent.proposal_log_prob(lp).item() == pytest.approx(-4.0)
    plain = CQLAgent(TOY, SPACE, tiny(tmp_path, algo="cql"), torch.device("cpu"))
    assert plain.ace.causal_tracker is None and plain.ace.ace_reset is None
    assert plain.ace.log_prob(lp).item() == pytest.approx(-4.0) == plain.proposal_log_prob(lp).item()


def test_critic_target_has_no_entropy_unless_asked(tmp_path):
    torch.manual_seed(0)
    agent = CQLAgent(TOY, SPACE, tiny(tmp_path, algo="cql", init_alpha=0.5), torch.device("cpu"))
    batch = _batch()
    torch.manual_seed(1)
    y = agent.critic_target_value(batch)
    torch.manual_seed(1)
    nxt = agent.actor.sample(batch.next_obs)
    q = agent.critic_target(batch.next_obs, nxt.action).min(dim=0).values
    torch.testing.assert_close(y, batch.rewards + 0.99 * (1 - batch.terminated) * q)
    agent.cfg = replace(agent.cfg, backup_entropy=True)
    torch.manual_seed(1)
    y_ent = agent.critic_target_value(batch)
    soft = q - 0.5 * nxt.log_prob.sum(-1)
    torch.testing.assert_close(y_ent, batch.rewards + 0.99 * (1 - batch.terminated) * soft, rtol=1e-5, atol=1e-5)


def test_dataset_buffer_and_act_use_the_state_normalisation(tmp_path, data_path):
    from integrations.common.datasets import load_d4rl
    from integrations.cql_ace import dataset_buffer

    ds = load_d4rl(data_path)
    mean, std = ds.state_stats()
    buf = dataset_buffer(ds, mean, std, seed=0)
    np.testing.assert_allclose(buf.obs, (ds.observations - mean) / std, rtol=1e-6)
    np.testing.assert_array_equal(buf.terminated, ds.terminals)
    np.testing.assert_array_equal(buf.truncated, ds.timeouts)
    torch.manual_seed(0)
    agent = CQLAgent(ds, gym.spaces.Box(-2.0, 2.0, (1,), np.float32), tiny(tmp_path, algo="cql"), torch.device("cpu"))
    np.testing.assert_array_equal(agent.obs_mean.numpy(), mean)  # the agent normalises by the dataset's statistics
    np.testing.assert_array_equal(agent.obs_std.numpy(), std)
    raw = ds.observations[7]
    expected = agent.actor.sample(torch.as_tensor((raw - mean) / std).unsqueeze(0), deterministic=True).action[0]
    np.testing.assert_allclose(agent.act(raw, deterministic=True), expected.detach().numpy(), rtol=1e-6)


def test_lagrange_multiplier_moves_toward_the_target_gap(tmp_path, data_path):
    from integrations.common.datasets import load_d4rl
    from integrations.cql_ace import dataset_buffer

    ds = load_d4rl(data_path)
    buf = dataset_buffer(ds, *ds.state_stats(), seed=0)
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    for target, direction in ((-1e3, 1), (1e3, -1)):
        torch.manual_seed(0)
        agent = CQLAgent(ds, space, tiny(tmp_path, algo="cql", cql_lagrange=True, cql_target_action_gap=target),
                         torch.device("cpu"))
        m = agent.update(buf)
        assert float(m["alpha_prime"]) == pytest.approx(1.0)
        assert direction * (agent.alpha_prime.item() - 1.0) > 0


def test_critic_loss_is_a_loss_and_the_lagrange_step_belongs_to_update(tmp_path):
    """Computing CQL's critic loss changes nothing; alpha' moves only in update's Lagrange step."""
    torch.manual_seed(0)
    agent = CQLAgent(TOY, SPACE, tiny(tmp_path, algo="cql", cql_lagrange=True, cql_target_action_gap=-1e3),
                     torch.device("cpu"))
    batch = _batch()
    q = agent.critic(batch.obs, batch.actions)
    penalty = agent.cql_penalty(batch, q)
    target = agent.critic_target_value(batch)
    loss, metrics = agent.critic_loss(q, target, penalty, agent.alpha_prime.detach())
    assert agent.log_alpha_prime.item() == 0.0 and len(agent.alpha_prime_opt.state) == 0
    expected_td = ((q - target.unsqueeze(0)) ** 2).mean(dim=1).sum()
    expected_cql = (1.0 * 10.0 * (penalty.gap - (-1e3))).sum()  # alpha' = 1 at the start, cql_alpha 10
    torch.testing.assert_close(loss, expected_td + expected_cql)
    assert "alpha_prime" not in metrics
    gap = penalty.gap.detach()
    step = agent.lagrange_step(agent.alpha_prime, gap)
    assert float(step["alpha_prime"]) == 1.0 and agent.log_alpha_prime.item() > 0.0  # gap above its target: grows
    assert float(step["alpha_prime_loss"]) == pytest.approx(-0.5 * 10.0 * float((gap + 1e3).sum()), rel=1e-6)


def test_cql_config_has_no_online_fields():
    fields = set(CQLConfig.__dataclass_fields__)
    for online in ("learning_starts", "updates_per_step", "sparse", "buffer_size", "causal_interval", "lr"):
        assert online not in fields, online
    with pytest.raises(TypeError, match="updates_per_step"):
        CQLConfig(updates_per_step=2)


def test_orthogonal_init_covers_ensemble_members():
    torch.manual_seed(0)
    net = orthogonal_init_(nn.Sequential(EnsembleLinear(2, 5, 8), nn.ReLU(), EnsembleLinear(2, 8, 1)))
    for j in range(2):
        w = net[0].weight[j]  # (in=5, out=8): columns... rows of the (out, in) matrix are orthogonal
        torch.testing.assert_close(w @ w.T, 2.0 * torch.eye(5), atol=1e-5, rtol=0)
    assert net[2].weight.norm(dim=1).max().item() == pytest.approx(1e-2, rel=1e-4)
    assert float(net[0].bias.detach().abs().sum()) == 0.0 and not torch.equal(net[0].weight[0], net[0].weight[1])


@pytest.mark.parametrize("algo", ALGOS)
def test_both_variants_train_with_finite_losses(tmp_path, data_path, algo):
    summary = train(tiny(tmp_path, env=str(data_path), algo=algo))
    agent: CQLAgent = summary["agent"]
    out = Path(summary["out"])
    assert summary["step"] == 40 and agent.updates == 40
    rows = read_csv(out / "train.csv")
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    for key in ("critic_loss", "td_loss", "cql_loss", "cql_gap", "actor_loss", "alpha", "q_data"):
        assert all(math.isfinite(r[key]) for r in rows), key
    ev = read_csv(out / "eval.csv")
    assert [r["step"] for r in ev] == [20, 40]
    for r in ev:  # the normalised score is the dataset's: 100 (R - min) / (max - min)
        assert r["normalized_score"] == pytest.approx(100 * (r["return_mean"] + 1500) / 1350)
    assert summary["last_eval"]["length_mean"] == 200
    assert (out / "learning_curve.png").is_file()
    if algo == "cql-ace":
        # fitted once on the dataset before the first update; weights sum to dim A
        assert agent.causal_history()[0] == [0]
        tracker = agent.ace.causal_tracker
        np.testing.assert_array_equal(agent.ace.weights.numpy(), tracker.weights)
        assert tracker.diagnostics["status"] == "fitted" and len(tracker) == 300
        assert [e.update for e in agent.ace.ace_reset.history] == [15, 30]
        assert (out / "causal_weights.png").is_file()
        assert rows[-1]["causal_weight_0"] == pytest.approx(float(tracker.weights[0]))
    else:
        assert torch.equal(agent.ace.weights, torch.ones(1)) and agent.ace.ace_reset is None


def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path, data_path):
    kw = dict(env=str(data_path), algo="cql-ace", causal_refit_every=15, cql_lagrange=True)
    full = train(tiny(tmp_path, out=str(tmp_path / "full"), **kw))
    first = train(tiny(tmp_path, out=str(tmp_path / "cut"), total_steps=20, **kw))
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["step"] == 20
    assert first["agent"].causal_history()[0] == [0, 15]
    resumed = train(tiny(tmp_path, out=str(tmp_path / "cut"), resume=True, **kw))
    a, b = full["agent"], resumed["agent"]
    assert b.updates == 40 and b.causal_history()[0] == [0, 15, 30]
    assert a.causal_history() == b.causal_history()
    for p, q in zip([*a.actor.parameters(), *a.critic.parameters(), *a.critic_target.parameters()],
                    [*b.actor.parameters(), *b.critic.parameters(), *b.critic_target.parameters()], strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    assert a.log_alpha_prime.item() == b.log_alpha_prime.item()
    np.testing.assert_equal(read_csv(tmp_path / "full" / "eval.csv"), read_csv(tmp_path / "cut" / "eval.csv"))
    assert [r["step"] for r in read_csv(tmp_path / "cut" / "train.csv")] == [10, 20, 30, 40]


def test_resume_refuses_another_dataset(tmp_path, data_path):
    other = tmp_path / "other.npz"
    make_dataset(MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=300, seed=9, minari_id="none",
                                   d4rl_path=str(other), progress=False))
    train(tiny(tmp_path, env=str(data_path), algo="cql", total_steps=2, eval_every=100, checkpoint_every=2))
    with pytest.raises(ValueError, match="refusing to resume on other data"):
        train(tiny(tmp_path, env=str(other), algo="cql", total_steps=4, eval_every=100, resume=True))


def test_bad_configs_fail_clearly(tmp_path, data_path):
    with pytest.raises(ValueError, match="algo must be one of 'cql', 'cql-ace', got 'sac'"):
        CQLAgent(TOY, SPACE, tiny(tmp_path, algo="sac"), torch.device("cpu"))
    with pytest.raises(TypeError, match="continuous Box"):
        CQLAgent(TOY, gym.spaces.Discrete(3), tiny(tmp_path), torch.device("cpu"))
    with pytest.raises(TypeError, match="needs an OfflineDataset"):
        CQLAgent(3, SPACE, tiny(tmp_path), torch.device("cpu"))
    with pytest.raises(ValueError, match="the dataset 2"):
        CQLAgent(TOY, gym.spaces.Box(-1.0, 1.0, (3,), np.float32), tiny(tmp_path), torch.device("cpu"))
    with pytest.raises(FileNotFoundError):
        train(tiny(tmp_path, env=str(tmp_path / "missing.hdf5")))


def test_cli_help_documents_the_shared_flags(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for name in ("--env", "--algo", "--total-steps", "--seed", "--device", "--out", "--resume", "--eval-every",
                 "--checkpoint-every", "--causal-method", "--cql-alpha", "--cql-lagrange", "--backup-entropy",
                 "--causal-refit-every", "--eval-env"):
        assert name in text
