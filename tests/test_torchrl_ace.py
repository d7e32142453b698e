"""ACE in TorchRL (integrations/torchrl_ace.py): the loss against TorchRL's SACLoss and hand
computations, D_c fed from collector TensorDicts, the soft reset of the loss's functional params."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import NormalParamExtractor, TensorDictModule  # noqa: E402
from torchrl.data import Bounded  # noqa: E402
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator  # noqa: E402
from torchrl.objectives import SACLoss  # noqa: E402

from ace_plug import ACE, CausalWeights, soft_reset  # noqa: E402
from ace_plug.dormancy import fresh_init  # noqa: E402
from integrations.torchrl_ace import (  # noqa: E402
    CausalSACLoss,
    CausalTanhNormal,
    make_ace,
    observe_tensordict,
    reset_groups,
    tensordict_transitions,
)

pytestmark = [
    pytest.mark.usefixtures("one_torch_thread"),
    pytest.mark.filterwarnings("ignore:No target network updater"),  # these losses are used without SoftUpdate
]

S, A, B = 5, 3, 8
SPEC = Bounded(-torch.ones(A), torch.ones(A), (A,))


def build(dist: type = TanhNormal, seed: int = 0) -> tuple[ProbabilisticActor, ValueOperator]:
    torch.manual_seed(seed)
    net = nn.Sequential(MLP(in_features=S, out_features=2 * A, num_cells=[16]), NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                               spec=SPEC, distribution_class=dist)
    qvalue = ValueOperator(MLP(in_features=S + A, out_features=1, num_cells=[16]), in_keys=["observation", "action"])
    return actor, qvalue


def batch(seed: int = 3) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    done = torch.zeros(B, 1, dtype=torch.bool)
    done[2] = True
    return TensorDict({
        "observation": torch.randn(B, S, generator=g), "action": torch.rand(B, A, generator=g) * 2 - 1,
        "next": {"observation": torch.randn(B, S, generator=g), "reward": torch.randn(B, 1, generator=g),
                 "done": done, "terminated": done.clone()},
    }, [B])


def losses(weights: object = None, alpha_init: float = 0.7) -> tuple[SACLoss, CausalSACLoss]:
    ref = SACLoss(*build(), action_spec=SPEC, alpha_init=alpha_init)
    ours = CausalSACLoss(*build(), action_spec=SPEC, alpha_init=alpha_init, causal_weights=weights)
    return ref, ours


# ---------------------------------------------------------------------- (1) the loss
@pytest.mark.parametrize("weights", [None, torch.ones(A)])
def test_unit_weights_give_sacloss_values_exactly(weights: object) -> None:
    ref, ours = losses(weights)
    td = batch()
    torch.manual_seed(11)
    expected = ref(td.clone())
    torch.manual_seed(11)
    got = ours(td.clone())
    assert set(got.keys()) == set(expected.keys()) == {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}
    for key in expected.keys():
        assert torch.equal(got[key], expected[key]), key
    assert float(expected["loss_alpha"].detach()) != 0.0  # log alpha != 0: the temperature term is compared too


def test_unit_weights_give_sacloss_v1_values_exactly_and_its_value_net_is_reset() -> None:
    def value_net() -> ValueOperator:
        torch.manual_seed(1)
        return ValueOperator(MLP(in_features=S, out_features=1, num_cells=[16]), in_keys=["observation"])

    ref = SACLoss(*build(), value_network=value_net(), action_spec=SPEC, alpha_init=0.7)
    ours = CausalSACLoss(*build(), value_network=value_net(), action_spec=SPEC, alpha_init=0.7,
                         causal_weights=torch.ones(A))
    td = batch()
    torch.manual_seed(2)
    expected = ref(td.clone())
    torch.manual_seed(2)
    got = ours(td.clone())
    assert "loss_value" in expected.keys()
    for key in expected.keys():
        assert torch.equal(got[key], expected[key]), key
    groups = reset_groups(ours)
    assert [len(g.targets) for g in groups] == [1, 1]  # critics and value net, each with its target
    before = ours.value_network_params.detach().clone()
    soft_reset(groups[1].module, eta=1.0, generator=4, targets=groups[1].targets)
    torch.manual_seed(4)
    phi = dict(fresh_init(ours.value_network).named_parameters())
    for key, now in ours.value_network_params.items(True, True):
        assert not torch.equal(now, before[key])
        torch.testing.assert_close(now.detach(), phi[".".join(key)].detach())
        torch.testing.assert_close(ours.target_value_network_params[key], phi[".".join(key)].detach())


@pytest.mark.parametrize("bounds", [{}, {"low": torch.tensor([-2.0, 0.0, -1.0]), "high": torch.tensor([3.0, 1.0, 5.0])}])
def test_causal_tanh_normal_is_tanh_normal_at_unit_weights_and_weights_each_dimension(bounds: dict) -> None:
    loc, scale = torch.randn(4, A), torch.rand(4, A) + 0.1
    torch.manual_seed(0)
    a_ref, lp_ref = TanhNormal(loc, scale, **bounds).rsample_and_log_prob()
    torch.manual_seed(0)
    a, lp = CausalTanhNormal(loc, scale, causal_weights=torch.ones(A), **bounds).rsample_and_log_prob()
    assert torch.equal(a, a_ref) and torch.equal(lp, lp_ref)
    w = torch.tensor([2.0, 0.5, 0.0])
    torch.manual_seed(0)
    _, per_dim = TanhNormal(loc, scale, event_dims=0, **bounds).rsample_and_log_prob()  # TorchRL's per-dim terms
    torch.manual_seed(0)
    _, lp_w = CausalTanhNormal(loc, scale, causal_weights=w, **bounds).rsample_and_log_prob()
    torch.testing.assert_close(lp_w, (per_dim * w).sum(-1))
    y = TanhNormal(loc, scale, **bounds).sample()
    torch.testing.assert_close(CausalTanhNormal(loc, scale, causal_weights=w, **bounds).log_prob(y),
                               (TanhNormal(loc, scale, event_dims=0, **bounds).log_prob(y) * w).sum(-1))
    with pytest.raises(ValueError, match=r"causal_weights of shape \(2,\)"):
        CausalTanhNormal(loc, scale, causal_weights=torch.ones(2))


def _hand_per_dim(loss: CausalSACLoss, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One draw of TanhNormal(event_dims=0) from the actor's loc/scale: action, per-dim log-probs."""
    td = loss.actor_network.get_dist_params(TensorDict({"observation": obs}, [obs.shape[0]]))
    return TanhNormal(td["loc"], td["scale"], event_dims=0).rsample_and_log_prob()


def _min_q(loss: SACLoss, params: TensorDict, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    qs = []
    for i in range(loss.num_qvalue_nets):
        with params[i].to_module(loss.qvalue_network):
            qs.append(loss.qvalue_network(TensorDict({"observation": obs, "action": action}, [obs.shape[0]]))
                      ["state_action_value"].squeeze(-1))
    return torch.stack(qs).min(0)[0]


def test_fixed_weights_actor_loss_target_and_alpha_loss_by_hand() -> None:
    w = torch.tensor([2.0, 0.5, 0.5])
    _, ours = losses(w, alpha_init=0.7)
    td = batch()
    alpha = 0.7
    with torch.no_grad():
        torch.manual_seed(5)
        loss_actor, meta = ours.actor_loss(td.clone())
        torch.manual_seed(5)
        a, per_dim = _hand_per_dim(ours, td["observation"])
        logp = (per_dim * w).sum(-1)
        hand_actor = (alpha * logp - _min_q(ours, ours.qvalue_network_params, td["observation"], a)).mean()
        torch.testing.assert_close(loss_actor, hand_actor)
        torch.testing.assert_close(meta["log_prob"], logp)
        # soft target of T_c (Eq. 3): r + gamma (1 - done) (min Q'(s', a') - alpha sum_i w_i log pi(a'_i|s'))
        torch.manual_seed(6)
        target = ours._compute_target_v2(td.clone())
        torch.manual_seed(6)
        a2, per_dim2 = _hand_per_dim(ours, td["next", "observation"])
        v_next = _min_q(ours, ours.target_qvalue_network_params, td["next", "observation"], a2) \
            - alpha * (per_dim2 * w).sum(-1)
        not_done = (~td["next", "done"]).float().squeeze(-1)
        hand_target = td["next", "reward"].squeeze(-1) + 0.99 * not_done * v_next
        torch.testing.assert_close(target, hand_target)
        plain = td["next", "reward"].squeeze(-1) + 0.99 * not_done * (
            _min_q(ours, ours.target_qvalue_network_params, td["next", "observation"], a2) - alpha * per_dim2.sum(-1))
        assert not torch.allclose(target, plain)  # the weights changed the target
        # the temperature loss takes the weighted log-prob of the actor's draw, target entropy -dim A
        out = ours(td.clone())
        torch.testing.assert_close(out["loss_alpha"],
                                   -torch.log(torch.tensor(alpha)) * (-out["entropy"] + torch.tensor(float(-A))))


def test_weights_are_read_from_ace_or_causal_weights_at_each_call() -> None:
    _, ours = losses()
    assert ours.weights is None  # no source: SACLoss's distribution, untouched
    cw = CausalWeights(A, sample_size=10, interval=10, method="reward-ols")
    ours.causal_weights = cw
    torch.testing.assert_close(ours.weights, torch.ones(A))
    ace = ACE(A, causal=True, reset=False, causal_method="reward-ols")
    ace.set_weights([0.5, 1.5, 1.0])
    ours.causal_weights = ace
    torch.testing.assert_close(ours.weights, torch.tensor([0.5, 1.5, 1.0]))
    ours.causal_weights = torch.ones(A + 1)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        ours(batch())
    assert ours._prob_module.distribution_class is TanhNormal  # restored after the failed call
    ace.close()


def test_non_tanh_normal_actor_is_refused() -> None:
    actor, qvalue = build(dist=IndependentNormal)
    with pytest.raises(TypeError, match="TanhNormal"):
        CausalSACLoss(actor, qvalue, action_spec=SPEC)


# ---------------------------------------------------------------------- (2) feeding D_c
def collector_like(shape: tuple[int, ...], seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(*shape, S, generator=g), "action": torch.randn(*shape, A, generator=g),
                       "next": {"reward": torch.randn(*shape, 1, generator=g)}}, list(shape))


def test_d_c_holds_the_rows_of_a_frames_batch_in_order() -> None:
    td = collector_like((12,))
    cw = CausalWeights(A, sample_size=100, interval=100)
    assert observe_tensordict(cw, td) is False
    obs, act, rew = cw.buffer()
    np.testing.assert_array_equal(obs, td["observation"].double().numpy())
    np.testing.assert_array_equal(act, td["action"].double().numpy())
    np.testing.assert_array_equal(rew, td["next", "reward"].double().numpy().ravel())


def test_envs_by_time_batch_is_fed_time_major_with_padding_masked() -> None:
    td = collector_like((2, 4))  # [envs, time]
    mask = torch.ones(2, 4, dtype=torch.bool)
    mask[1, 3] = False  # a padded step of a split trajectory
    td["collector", "mask"] = mask
    ace = ACE(A, causal_sample_size=100, causal_interval=100, reset=False)
    observe_tensordict(ace, td)
    obs, act, rew = ace.causal_tracker.buffer()
    order = [(e, t) for t in range(4) for e in range(2) if mask[e, t]]
    assert len(obs) == 7
    np.testing.assert_array_equal(obs, np.stack([td["observation"][e, t].double().numpy() for e, t in order]))
    np.testing.assert_array_equal(act, np.stack([td["action"][e, t].double().numpy() for e, t in order]))
    np.testing.assert_array_equal(rew, np.array([float(td["next", "reward"][e, t]) for e, t in order]))
    ace.close()


def test_the_dim_named_time_leads_the_rows() -> None:
    td = collector_like((3, 2))
    td.names = ["time", None]  # time first: rows stay in storage order
    obs, _, _ = tensordict_transitions(td)
    np.testing.assert_array_equal(obs, td["observation"].reshape(6, S).double().numpy())


def test_custom_keys_and_clear_errors() -> None:
    td = collector_like((6,))
    td["pixels_state"] = td["observation"] * 2
    obs, _, _ = tensordict_transitions(td, obs_key="pixels_state")
    np.testing.assert_array_equal(obs, (td["observation"] * 2).double().numpy())
    with pytest.raises(KeyError, match="reward_key=.*rew.* is not in the TensorDict"):
        tensordict_transitions(td, reward_key=("next", "rew"))
    td["next", "bad_reward"] = torch.randn(6, 2)
    with pytest.raises(ValueError, match="one reward per row"):
        tensordict_transitions(td, reward_key=("next", "bad_reward"))
    td["collector", "mask"] = torch.ones(6)
    with pytest.raises(ValueError, match="boolean"):
        tensordict_transitions(td)
    with pytest.raises(TypeError, match="ACE or an ace_plug.CausalWeights"):
        observe_tensordict(object(), td)  # type: ignore[arg-type]


def test_observe_refits_when_due() -> None:
    g = torch.Generator().manual_seed(1)
    obs, act = torch.randn(400, S, generator=g), torch.randn(400, A, generator=g)
    rew = 2.0 * act[:, :1] + 0.1 * torch.randn(400, 1, generator=g)  # only action 0 matters
    td = TensorDict({"observation": obs, "action": act, "next": {"reward": rew}}, [400])
    cw = CausalWeights(A, sample_size=400, interval=400, background=False)
    assert observe_tensordict(cw, td) is True
    assert int(np.argmax(cw.weights)) == 0 and cw.weights[0] > 1.5


# ---------------------------------------------------------------------- (3) the soft reset
def _train_step(loss: CausalSACLoss, actor_opt: torch.optim.Optimizer, critic_opt: torch.optim.Optimizer) -> None:
    out = loss(batch())
    actor_opt.zero_grad()
    critic_opt.zero_grad()
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    actor_opt.step()
    critic_opt.step()


def test_soft_reset_of_the_critics_blends_online_and_target_params_by_hand() -> None:
    _, loss = losses()
    actor_opt = torch.optim.Adam(loss.actor_network_params.values(True, True))
    critic_opt = torch.optim.Adam(loss.qvalue_network_params.values(True, True))
    _train_step(loss, actor_opt, critic_opt)
    assert len(critic_opt.state) == 4
    online_before = loss.qvalue_network_params.detach().clone()
    target_before = loss.target_qvalue_network_params.detach().clone()
    target_before.apply_(lambda t: t.add_(0.25))  # a target that lags the online critics
    loss.target_qvalue_network_params.update_(target_before)
    (group,) = reset_groups(loss, critic_opt)
    eta = soft_reset(group.module, group.optim, eta=0.3, generator=5, targets=group.targets)
    assert eta == 0.3
    torch.manual_seed(5)  # phi by hand: one default init of the critic per member, stacked
    fresh = [fresh_init(loss.qvalue_network) for _ in range(loss.num_qvalue_nets)]
    for key, now in loss.qvalue_network_params.items(True, True):
        phi = torch.stack([dict(f.named_parameters())[".".join(key)].detach() for f in fresh])
        torch.testing.assert_close(now.detach(), 0.7 * online_before[key] + 0.3 * phi)
        torch.testing.assert_close(loss.target_qvalue_network_params[key], 0.7 * target_before[key] + 0.3 * phi)
    assert len(critic_opt.state) == 0 and len(actor_opt.state) == 4  # only the reset params' Adam state cleared


def test_ace_reset_moves_actor_and_critics_of_the_loss_by_hand() -> None:
    _, loss = losses()
    actor_opt = torch.optim.Adam(loss.actor_network_params.values(True, True))
    critic_opt = torch.optim.Adam(loss.qvalue_network_params.values(True, True))
    ace = make_ace(loss, actor_opt, critic_opt, causal=False, reset_interval=1, reset_start=0,
                   eta_min=0.4, generator=9)
    _train_step(loss, actor_opt, critic_opt)
    actor_before = loss.actor_network_params.detach().clone()
    critic_before = loss.qvalue_network_params.detach().clone()
    event = ace.after_actor_backward()
    assert event is not None and event.reset and 0.4 <= event.eta <= 0.8
    eta = event.eta
    g = torch.Generator().manual_seed(9)  # DormancyGuidedReset draws one seed per network: policy, critics
    seeds = [int(torch.randint(0, 2**62, (1,), generator=g).item()) for _ in range(2)]
    phi_actor = fresh_init(loss.actor_network, generator=seeds[0])
    for key, now in loss.actor_network_params.items(True, True):
        torch.testing.assert_close(now.detach(), (1 - eta) * actor_before[key]
                                   + eta * dict(phi_actor.named_parameters())[".".join(key)].detach())
    torch.manual_seed(seeds[1])
    fresh = [fresh_init(loss.qvalue_network) for _ in range(loss.num_qvalue_nets)]
    for key, now in loss.qvalue_network_params.items(True, True):
        phi = torch.stack([dict(f.named_parameters())[".".join(key)].detach() for f in fresh])
        torch.testing.assert_close(now.detach(), (1 - eta) * critic_before[key] + eta * phi)
    assert len(actor_opt.state) == 0 and len(critic_opt.state) == 0
    assert ace.progress()["reset/count"] == 1


def test_authors_reset_draws_orthogonal_members_and_own_targets() -> None:
    from ace_plug import DormancyGuidedReset

    _, loss = losses()
    actor_opt = torch.optim.Adam(loss.actor_network_params.values(True, True))
    critic_opt = torch.optim.Adam(loss.qvalue_network_params.values(True, True))
    schedule = DormancyGuidedReset.authors_defaults(loss.actor_network, actor_opt, others=reset_groups(loss, critic_opt),
                                                    interval=1, start=0)
    ace = ACE(A, loss.actor_network, actor_opt, causal=False, reset=schedule)
    _train_step(loss, actor_opt, critic_opt)
    online, target = loss.qvalue_network_params.detach().clone(), loss.target_qvalue_network_params.detach().clone()
    event = ace.after_actor_backward()
    assert event is not None and event.reset and 0.1 <= event.eta <= 0.8
    eta = event.eta
    key = ("module", "0", "weight")  # (members, 16, S + A): rows orthonormal per member
    phi = (loss.qvalue_network_params[key].detach() - (1 - eta) * online[key]) / eta
    phi_target = (loss.target_qvalue_network_params[key] - (1 - eta) * target[key]) / eta
    for member in phi:
        torch.testing.assert_close(member.T @ member, torch.eye(S + A), atol=1e-4, rtol=0)
    assert not torch.allclose(phi, phi_target, atol=1e-3)  # the target's own fresh init (the authors' code)
    bias = ("module", "0", "bias")
    torch.testing.assert_close(loss.qvalue_network_params[bias].detach(), (1 - eta) * online[bias])  # zero-bias init


def test_make_ace_refuses_a_target_actor() -> None:
    loss = CausalSACLoss(*build(), action_spec=SPEC, delay_actor=True)
    with pytest.raises(ValueError, match="delay_actor"):
        make_ace(loss, None, None, causal=False)


# ---------------------------------------------------------------------- (4) the example loop
@pytest.mark.slow
def test_example_loop_fits_weights_resets_and_counts_frames() -> None:
    import importlib.util
    import math
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "torchrl_sac_ace.py"
    spec = importlib.util.spec_from_file_location("example_torchrl_sac_ace", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    args = module.Args(total_frames=300, frames_per_batch=50, init_random_frames=100, updates_per_batch=4,
                       batch_size=32, hidden=32, causal_sample_size=100, causal_interval=100,
                       causal_method="reward-ols", reset_interval=10, reset_start=10, log_every=0, seed=1)
    out = module.train(args)
    assert out["frames"] == 300 == out["observed"]  # every collected frame went to D_c
    assert out["updates"] == 5 * 4  # 4 updates after each of the batches at frames 100, 150, ..., 300
    assert [e.update for e in out["resets"]] == [10, 20]
    assert all(e.reset and e.eta == min(e.dormancy, 0.8) for e in out["resets"])
    w = out["weights"]
    assert out["fits"] == 3 and w.shape == (6,)  # refits at 100, 200, 300 frames on HalfCheetah's 6 actions
    assert not np.allclose(w, 1.0) and abs(float(w.sum()) - 6.0) < 1e-4
    assert all(len(v) == 20 and all(math.isfinite(x) for x in v) for v in out["losses"].values())


@pytest.mark.filterwarnings("ignore:split_trajs=True produces")  # TorchRL's advisory on the padded layout
def test_a_real_collector_batch_of_two_envs_split_into_trajectories() -> None:
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv, SerialEnv

    env = SerialEnv(2, lambda: GymEnv("Pendulum-v1", max_episode_steps=6))  # episodes end inside the batch
    env.set_seed(0)
    collector = Collector(env, None, frames_per_batch=20, total_frames=20, split_trajs=True)
    try:
        data = next(iter(collector))
    finally:
        collector.shutdown()
    mask = data["collector", "mask"]
    assert data.batch_dims == 2 and not bool(mask.all())  # padded trajectories
    cw = CausalWeights(1, sample_size=100, interval=100, method="reward-ols")
    observe_tensordict(cw, data)
    obs, act, rew = cw.buffer()
    assert len(cw) == int(mask.sum()) == 20
    step_major = data.transpose(0, 1)[data["collector", "mask"].transpose(0, 1)]  # the rows by hand, time-major
    np.testing.assert_array_equal(obs, step_major["observation"].double().numpy())
    np.testing.assert_array_equal(act, step_major["action"].double().numpy())
    np.testing.assert_array_equal(rew, step_major["next", "reward"].double().numpy().ravel())
