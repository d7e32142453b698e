"""The hand-derived gradients (``--gradients``, :mod:`integrations.common.analytic`) against autograd.

Each test runs the same agent twice from the same state and random stream, once with the
closed-form gradients and once with ``loss.backward()``, and compares what autograd is the
reference for: every parameter's gradient, the losses and targets, the parameters after a
few updates, the random streams consumed. The fp64 fingerprints of
``tests/test_numbers_unchanged.py`` (recorded with autograd) also run on this path: a 1%
error in one gradient term fails them (checked when this path was added).
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common import analytic
from integrations.common.buffer import ReplayBuffer
from integrations.sac_ace import SACAgent, SACConfig
from tests.test_population import TINY

OBS, ACT, N, BATCH = 5, 3, 96, 24
#: an asymmetric box: action scale and bias both matter
SPACE = gym.spaces.Box(np.array([-2.0, -1.0, 0.0], np.float32), np.array([2.0, 0.5, 3.0], np.float32))


def _data(seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(N, OBS)).astype(np.float32), rng.uniform(-1, 1, (N, ACT)).astype(np.float32),
            rng.normal(size=N).astype(np.float32), rng.normal(size=(N, OBS)).astype(np.float32),
            (rng.uniform(size=N) < 0.1).astype(np.float32), np.zeros(N, np.float32)]


def _pair(agent_cls, cfg_cls=SACConfig, **kw):
    """Two agents of the same seed: (hand-derived, autograd), with non-uniform causal weights."""
    out = []
    for grads in ("analytic", "autograd"):
        torch.manual_seed(5)
        cfg = cfg_cls(**({"hidden": 16, "layers": 2, "batch_size": BATCH, "device": "cpu", "progress": False} | kw),
                      gradients=grads)
        agent = agent_cls(OBS, SPACE, cfg, torch.device("cpu"))
        agent.ace.set_weights(torch.tensor([1.7, 0.8, 0.5]))
        buf = ReplayBuffer(OBS, ACT, N, seed=0)
        buf.add(*_data())
        out.append((agent, buf))
    assert out[0][0].analytic and not out[1][0].analytic
    return out


def _assert_same_update(pair, updates: int = 4, grad_tol: float = 2e-5, param_tol: float = 1e-5) -> None:
    (fast, buf_f), (ref, buf_r) = pair
    for u in range(updates):
        torch.manual_seed(100 + u)
        m_f = fast.update(buf_f)
        state_f = torch.get_rng_state()
        torch.manual_seed(100 + u)
        m_r = ref.update(buf_r)
        assert torch.equal(state_f, torch.get_rng_state())  # the same draws from torch's stream
        assert set(m_f) == set(m_r)
        for k in m_r:
            if isinstance(m_r[k], torch.Tensor):
                assert m_f[k].shape == m_r[k].shape, k
                torch.testing.assert_close(m_f[k], m_r[k], rtol=param_tol, atol=param_tol, msg=k)
        for net in ("actor", "critic", "value"):  # the gradients each step left (the critic's: its own step's)
            if not hasattr(ref, net):  # BAC's V
                continue
            for (name, p), q in zip(getattr(fast, net).named_parameters(), getattr(ref, net).parameters(), strict=True):
                if q.grad is None:  # TD3's actor before its first (d-th) update
                    assert p.grad is None, (net, name)
                    continue
                assert p.grad is not None, (net, name)
                scale = float(q.grad.abs().max()) + 1e-8
                torch.testing.assert_close(p.grad, q.grad, rtol=0, atol=grad_tol * scale, msg=f"{net}.{name}")
        if hasattr(ref, "log_alpha"):
            torch.testing.assert_close(fast.log_alpha.grad, ref.log_alpha.grad, rtol=param_tol, atol=param_tol)
        if hasattr(ref, "smoothing_gen"):  # TD3: the same smoothing draws
            assert torch.equal(fast.smoothing_gen.get_state(), ref.smoothing_gen.get_state())
    for net in ("actor", "critic", "critic_target", "actor_target", "value"):
        if not hasattr(ref, net):  # TD3's actor target, BAC's V
            continue
        for p, q in zip(getattr(fast, net).parameters(), getattr(ref, net).parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=param_tol)
    if hasattr(ref, "log_alpha"):
        torch.testing.assert_close(fast.log_alpha, ref.log_alpha, rtol=0, atol=param_tol)


CASES = {
    "default": {},
    "separate heads": {"actor_heads": "separate"},
    "authors' tanh correction": {"tanh_correction": "authors"},
    "elu, tanh, silu": {"critic_activation": "elu,relu", "actor_activation": "tanh,silu"},
    "log-std clamp active": {"log_std_min": -0.3, "log_std_max": 0.2},
    "policy delay 2, three critics": {"policy_delay": 2, "critics": 3},
    "the authors' preset": {"preset": "authors", "hidden": 16, "layers": 3},
    "a linear actor and critics": {"layers": 0},
}


@pytest.mark.parametrize("case", list(CASES))
def test_sac_update_equals_autograd(case: str) -> None:
    """In float64, where rounding cannot hide a wrong term: gradients within 1e-9 of the
    largest entry (a float32 constant in one term showed as 7e-8), parameters within 1e-9."""
    from integrations.common.precision import default_dtype

    kw = dict(CASES[case])
    kw.setdefault("algo", "ace")
    with default_dtype("fp64"):
        _assert_same_update(_pair(SACAgent, precision="fp64", **kw), grad_tol=1e-9, param_tol=1e-9)


@pytest.mark.parametrize("case", ["default", "separate heads", "elu, tanh, silu"])
def test_float32_update_equals_autograd(case: str) -> None:
    """In float32 (the default precision): the same within float32 rounding."""
    _assert_same_update(_pair(SACAgent, algo="ace", **CASES[case]))


def test_soft_target_equals_the_agents() -> None:
    """``analytic.target_value`` is ``SACBase.critic_target_value`` (same noise draw)."""
    (fast, buf), (ref, _) = _pair(SACAgent, algo="ace")
    batch = buf.sample(BATCH)
    torch.manual_seed(7)
    y_f = fast.critic_target_value(batch)
    torch.manual_seed(7)
    y_r = ref.critic_target_value(batch)
    torch.testing.assert_close(y_f, y_r, rtol=1e-6, atol=1e-6)
    assert y_f.shape == (BATCH,)


def test_redq_mean_policy_value_and_its_subset_target() -> None:
    """REDQ: the actor's gradient through the mean of all N critics; its target the min over
    a random subset of M target critics in closed form too (``target_members``), the same
    subsets drawn from the same generator as the module path draws them."""
    from integrations.common.precision import default_dtype
    from integrations.redq_ace import REDQAgent, REDQConfig

    with default_dtype("fp64"):
        pair = _pair(REDQAgent, REDQConfig, algo="ace-redq", critics=4, target_critics=2, utd_ratio=2, precision="fp64")
        assert pair[0][0].plan.uses("target") and pair[0][0].plan.closed["actor"] == "mean over the critics"
        _assert_same_update(pair, updates=3, grad_tol=1e-9, param_tol=1e-9)
        (fast, _), (ref, _) = pair
        assert torch.equal(fast.subset_rng.get_state(), ref.subset_rng.get_state())
        assert torch.equal(fast.last_subset, ref.last_subset)

        class SameTarget(REDQAgent):  # a target_q of its own that computes REDQ's: the closed form still
            def target_q(self, obs, action):
                return super().target_q(obs, action) * 1.0

        class OwnTarget(REDQAgent):  # a target_q that is not REDQ's: the target and V take autograd, nothing else
            def target_q(self, obs, action):
                return super().target_q(obs, action) * 0.5

        (same, _), _ = _pair(SameTarget, REDQConfig, algo="ace-redq", critics=4, target_critics=2, precision="fp64")
        assert same.plan.uses("target")
        own = OwnTarget(OBS, SPACE, REDQConfig(algo="ace-redq", critics=4, target_critics=2, precision="fp64", hidden=16,
                                               device="cpu", progress=False), torch.device("cpu"))
        assert not own.plan.uses("target") and own.plan.uses("critic") and own.plan.uses("actor")
        assert own.plan.autograd["target"].startswith("OwnTarget's target step equals no closed form (soft target")


#: the population tests' tiny ACE run (causal refits every 100 steps, a soft reset every 50 policy updates), P = 3
POPULATION = {**TINY, "total_steps": 200, "seed": 4, "population": 3}


def _assert_populations_agree(train, cfg, nets: tuple[str, ...], tmp_path) -> list:
    """``cfg``'s P = 3 population on the closed forms and on autograd: member by member the
    same networks within 1e-4 and the same reset updates; returns the pairs of members."""
    fast = train(dataclasses.replace(cfg, gradients="analytic", out=str(tmp_path / "a")))["population"]
    ref = train(dataclasses.replace(cfg, gradients="autograd", out=str(tmp_path / "b")))["population"]
    assert fast.fused.analytic and not ref.fused.analytic
    pairs = list(zip(fast.members, ref.members, strict=True))
    for m_f, m_r in pairs:
        for net in nets:
            for p, q in zip(getattr(m_f, net).parameters(), getattr(m_r, net).parameters(), strict=True):
                torch.testing.assert_close(p, q, rtol=0, atol=1e-4)
        assert [e.update for e in m_f.ace.ace_reset.history] == [e.update for e in m_r.ace.ace_reset.history]
    return pairs


def test_population_equals_autograd(tmp_path) -> None:
    """A P = 3 population (fused networks, per-member noise streams and causal weights) on
    the hand-derived gradients follows the autograd population: 100 updates of ACE with
    causal refits and soft resets."""
    from integrations.sac_ace import train

    pairs = _assert_populations_agree(train, SACConfig(algo="ace", **POPULATION), ("actor", "critic", "critic_target"),
                                      tmp_path)
    for m_f, m_r in pairs:
        assert [e.eta for e in m_f.ace.ace_reset.history] == pytest.approx(
            [e.eta for e in m_r.ace.ace_reset.history], abs=1e-4)


def test_redq_population_equals_autograd(tmp_path) -> None:
    """A P = 3 REDQ population (N = 4 critics, each member's random target subsets of M = 2
    from its own generator, G = 2) on the closed forms follows the autograd population, and
    the members drew the same subsets."""
    from integrations.redq_ace import REDQConfig
    from integrations.redq_ace import train as train_redq

    cfg = REDQConfig(algo="ace-redq", critics=4, target_critics=2, utd_ratio=2, **POPULATION)
    pairs = _assert_populations_agree(train_redq, cfg, ("actor", "critic", "critic_target"), tmp_path)
    for m_f, m_r in pairs:
        assert torch.equal(m_f.subset_rng.get_state(), m_r.subset_rng.get_state())


def test_bac_value_step_and_bee_target() -> None:
    """BAC: V's expectile step and the BEE target (V(s') and SAC's soft target) in closed
    form, against autograd in float64 (V's gradients and parameters too)."""
    from integrations.bac_ace import BACAgent, BACConfig
    from integrations.common.precision import default_dtype

    with default_dtype("fp64"):
        pair = _pair(BACAgent, BACConfig, algo="ace-bac", expectile=0.8, bee_lambda=0.4, precision="fp64")
        assert pair[0][0].plan.uses("value") and not pair[1][0].plan.uses("value")
        _assert_same_update(pair, updates=4, grad_tol=1e-9, param_tol=1e-9)


def test_bac_population_equals_autograd(tmp_path) -> None:
    """A P = 3 BAC population (fused V too) on the closed forms follows the autograd one."""
    from integrations.bac_ace import BACConfig
    from integrations.bac_ace import train as train_bac

    _assert_populations_agree(train_bac, BACConfig(algo="ace-bac", **POPULATION),
                              ("actor", "critic", "critic_target", "value"), tmp_path)


def test_cql_actor_temperature_and_soft_target() -> None:
    """CQL: the actor and temperature steps and (with --backup-entropy) SAC's soft target in
    closed form; its critic step (the CQL penalty) keeps autograd. Against autograd in float64."""
    from integrations.common.datasets import OfflineDataset
    from integrations.common.precision import default_dtype
    from integrations.cql_ace import CQLAgent, CQLConfig, dataset_buffer

    obs, actions, rewards, next_obs, terminated, _ = _data()
    data = OfflineDataset(obs, actions, rewards, next_obs, terminated, np.zeros(N), name="toy")
    with default_dtype("fp64"):
        for backup in (True, False):
            pair = []
            for grads in ("analytic", "autograd"):
                torch.manual_seed(5)
                cfg = CQLConfig(algo="cql-ace", hidden=16, batch_size=BATCH, device="cpu", progress=False,
                                causal_sample_size=N, backup_entropy=backup, precision="fp64", gradients=grads)
                agent = CQLAgent(data, SPACE, cfg, torch.device("cpu"))
                pair.append((agent, dataset_buffer(data, agent.obs_mean.numpy(), agent.obs_std.numpy(), seed=0)))
            assert pair[0][0].analytic and not pair[1][0].analytic
            # the soft target (--backup-entropy) is SAC's closed form; without the entropy term it is not
            assert pair[0][0].plan.uses("target") is backup and not pair[0][0].plan.uses("critic")
            _assert_same_update(tuple(pair), updates=3, grad_tol=1e-9, param_tol=1e-9)


def test_where_it_does_not_apply() -> None:
    """Separate actor heads without hidden layers: autograd for every step; an agent class
    whose policy value is neither the min nor the mean of the critics: autograd for its actor
    step only, and an error naming it under analytic; bf16: the closed forms, probed in float32,
    with bfloat16 matmuls."""
    kw = dict(hidden=8, layers=1, batch_size=4, device="cpu", progress=False)
    bf16 = SACAgent(OBS, SPACE, SACConfig(precision="bf16", **kw), torch.device("cpu"))
    assert set(bf16.plan.closed) == {"act", "target", "critic", "actor", "temperature"} and bf16.plan.low == "bf16"
    assert bf16.plan.record()["critic"] == "closed form, bf16 matmuls (ensemble MSE)"
    assert bf16.cfg.precision == "bf16" and "_stacks" not in vars(bf16)  # the probe's float32 state is gone

    class OwnQ(SACAgent):
        def policy_q(self, obs, action):
            return self.critic(obs, action).max(dim=-2).values

    linear = SACAgent(OBS, SPACE, SACConfig(**(kw | {"layers": 0}), actor_heads="separate"), torch.device("cpu"))
    assert set(linear.plan.autograd.values()) == {"separate actor heads without hidden layers"}
    assert SACAgent(OBS, SPACE, SACConfig(**(kw | {"layers": 0})), torch.device("cpu")).analytic  # one linear layer
    own = OwnQ(OBS, SPACE, SACConfig(**kw), torch.device("cpu"))
    assert own.plan.autograd["actor"].startswith("OwnQ's actor step equals no closed form (min over the critics, "
                                                 "mean over the critics; min over the critics: [1]actor_loss off by")
    assert set(own.plan.closed) == {"act", "target", "critic", "temperature"}  # the rest keeps the closed forms
    with pytest.raises(ValueError, match="--gradients analytic: the actor step has no closed form: OwnQ's"):
        OwnQ(OBS, SPACE, SACConfig(gradients="analytic", **kw), torch.device("cpu"))
    plain = SACAgent(OBS, SPACE, SACConfig(gradients="autograd", **kw), torch.device("cpu")).plan
    assert plain.record() == dict.fromkeys(("act", "target", "critic", "actor", "temperature"),
                                           "autograd: --gradients autograd")


def test_stack_refuses_what_it_cannot_differentiate() -> None:
    with pytest.raises(ValueError, match="cannot differentiate layer"):
        analytic.stack_of(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4)))
    with pytest.raises(ValueError, match="alpha 0.5"):
        analytic.stack_of(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ELU(alpha=0.5)))


def test_mlp_backward_equals_autograd_for_every_layer_kind() -> None:
    """``mlp_backward`` of a random output gradient: nn.Linear and EnsembleLinear stacks (a
    shared 2-D input, a per-member 3-D one, a width-1 head), input gradient included."""
    from integrations.common.networks import EnsembleLinear

    torch.manual_seed(0)
    for ensemble, x in ((False, torch.randn(7, 4)), (True, torch.randn(7, 4)), (True, torch.randn(3, 7, 4))):
        lin = (lambda i, o: EnsembleLinear(3, i, o)) if ensemble else torch.nn.Linear  # noqa: E731
        for act in (torch.nn.ReLU, torch.nn.ELU, torch.nn.Tanh, torch.nn.SiLU):
            for width in (1, 5):
                net = torch.nn.Sequential(lin(4, 6), act(), lin(6, width))
                s = analytic.stack_of(net)
                xr = x.clone().requires_grad_(True)
                out = net(xr)
                dy = torch.randn_like(out)
                auto = torch.autograd.grad(out, [*s.params, xr], dy)
                with torch.no_grad():
                    mine, tape = analytic.mlp_forward(s.spec, s.params, x)
                    torch.testing.assert_close(mine, out.detach(), rtol=1e-5, atol=1e-6)
                    grads, dx = analytic.mlp_backward(s.spec, s.params, tape, dy, weight_grads=True, input_grad=True)
                for g, a in zip([*grads, dx], auto, strict=True):
                    torch.testing.assert_close(g, a, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("correction", ["exact", "authors"])
def test_sampled_weighted_log_prob_equals_the_librarys(correction: str) -> None:
    """The analytic path's weighted log-prob (fewer operator calls, ``(u - mean) / std = eps``)
    is ``causal_log_prob(squashed_gaussian(...).log_prob, w)`` also on saturated samples
    (``|u|`` up to ~30), for one agent's ``(A,)`` and a population's ``(P, A)`` weights."""
    from ace_plug import causal_log_prob, squashed_gaussian
    from integrations.common.networks import SquashedGaussianActor

    torch.set_default_dtype(torch.float64)
    try:
        actor = SquashedGaussianActor(4, 3, SPACE.low, SPACE.high, hidden=(8,), tanh_correction=correction)
        shape = analytic.ActorShape.of(actor, "min")
        g = torch.Generator().manual_seed(0)
        mean = torch.randn(2, 50, 3, generator=g) * 10.0
        log_std = torch.rand(2, 50, 3, generator=g) * 3.0 - 1.0
        noise = torch.randn(2, 50, 3, generator=g)
        weights = torch.tensor([[1.7, 0.8, 0.5], [0.2, 2.0, 0.8]])
        ref = squashed_gaussian(mean, log_std, actor.action_scale, actor.action_bias, noise=noise,
                                tanh_correction=correction)
        _, _, action, lw = analytic._sample(shape, mean, log_std, noise, analytic._weights(weights, mean))
        torch.testing.assert_close(action, ref.action, rtol=0, atol=1e-12)
        expect = torch.stack([causal_log_prob(ref.log_prob[k], weights[k]) for k in range(2)])
        torch.testing.assert_close(lw, expect, rtol=1e-10, atol=1e-9)
        _, _, _, lw0 = analytic._sample(shape, mean[0], log_std[0], noise[0], analytic._weights(weights[0], mean))
        torch.testing.assert_close(lw0, expect[0], rtol=1e-10, atol=1e-9)
    finally:
        torch.set_default_dtype(torch.float32)


@pytest.mark.parametrize("kw", [{}, {"policy_delay": 1, "causal_target_noise": True},
                                {"critic_activation": "elu,tanh", "actor_activation": "silu"}],
                         ids=["default", "delay 1, causal smoothing", "elu, tanh, silu"])
def test_td3_update_equals_autograd(kw) -> None:
    """TD3 (ACE's causal noise): the critics' MSE and ``-Q_1(s, mu(s))`` through the
    tanh-bounded actor, in float64, to 1e-9; the smoothing generator makes the same draws."""
    from integrations.common.precision import default_dtype
    from integrations.td3_ace import TD3Agent, TD3Config

    with default_dtype("fp64"):
        pair = _pair(TD3Agent, TD3Config, algo="ace-td3", precision="fp64", **kw)
        _assert_same_update(pair, updates=4, grad_tol=1e-9, param_tol=1e-9)


def test_td3_population_equals_autograd(tmp_path) -> None:
    """A P = 3 TD3 population on the closed forms follows the autograd population."""
    from integrations.td3_ace import TD3Config
    from integrations.td3_ace import train as train_td3

    _assert_populations_agree(train_td3, TD3Config(algo="ace-td3", **POPULATION),
                              ("actor", "actor_target", "critic", "critic_target"), tmp_path)


def test_a_run_resumes_across_the_gradient_settings(tmp_path) -> None:
    """A checkpoint of an autograd run resumes on the closed forms (and is not refused as a
    changed setting): 200 more steps follow the autograd continuation within float rounding."""
    import shutil

    from integrations.sac_ace import train

    cfg = SACConfig(env="Pendulum-v1", algo="ace", total_steps=300, learning_starts=100, hidden=32, batch_size=32,
                    causal_sample_size=100, causal_interval=100, reset_interval=50, reset_start=0,
                    eval_every=10**6, eval_episodes=1, checkpoint_every=300, log_every=100, progress=False,
                    device="cpu", threads=1, out=str(tmp_path / "a"), gradients="autograd")
    train(cfg)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    ref = train(dataclasses.replace(cfg, total_steps=500, resume=True))
    fast = train(dataclasses.replace(cfg, total_steps=500, resume=True, gradients="analytic", out=str(tmp_path / "b")))
    a, b = ref["agent"], fast["agent"]
    assert b.analytic and not a.analytic and fast["step"] == ref["step"] == 500
    assert a.updates == b.updates == 400 and len(b.ace.ace_reset.history) == len(a.ace.ace_reset.history) == 8
    for net in ("actor", "critic", "critic_target"):
        for p, q in zip(getattr(b, net).parameters(), getattr(a, net).parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=1e-4)


def test_replaced_networks_are_checked_again() -> None:
    """A critic replaced mid-run by one with a layer the closed forms do not cover: one
    warning, autograd from then on (its gradients in every parameter), no crash."""
    import copy

    from integrations.common.networks import adam

    (agent, buf), _ = _pair(SACAgent, algo="sac")
    agent.update(buf)
    critic = copy.deepcopy(agent.critic)
    critic.net[1] = torch.nn.LeakyReLU()
    agent.critic, agent.critic_opt = critic, adam(critic.parameters(), 3e-4)
    with pytest.warns(RuntimeWarning, match="autograd from now on"):
        agent.update(buf)
    assert not agent.analytic and "cannot differentiate layer LeakyReLU" in agent.plan.autograd["critic"]
    assert all(p.grad is not None for p in critic.parameters())
    agent.update(buf)  # no second warning needed: it stays on autograd


def test_population_critic_evaluates_each_members_own_subset() -> None:
    """``EnsembleCritic(members=(P, M))`` on a population critic: agent k's critics idx[k]
    only, equal to the full evaluation gathered; a wrong shape is refused."""
    from integrations.common.networks import EnsembleCritic
    from integrations.common.population import stack_modules

    torch.manual_seed(0)
    critics = [EnsembleCritic(3, 2, ensemble_size=4, hidden=(8, 8)) for _ in range(3)]
    fused = stack_modules(critics)
    obs, act = torch.randn(3, 5, 3), torch.randn(3, 5, 2)
    idx = torch.tensor([[3, 0], [1, 1], [2, 3]])
    full = fused(obs, act)  # (3, 4, 5)
    sub = fused(obs, act, members=idx)
    assert sub.shape == (3, 2, 5)
    torch.testing.assert_close(sub, full.gather(1, idx.unsqueeze(-1).expand(-1, -1, 5)), rtol=1e-6, atol=1e-6)
    for k in range(3):  # and each agent's own critic, alone
        torch.testing.assert_close(sub[k], critics[k](obs[k], act[k], members=idx[k]), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match=r"\(P, M\)"):
        fused(obs, act, members=torch.tensor([0, 1]))
