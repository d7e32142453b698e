"""Gradient dormancy (Definitions 3.1-3.2) and the soft reset (Eq. 4)."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from ace_plug import DormancyGuidedReset, gradient_dormancy, gradient_dormancy_by_layer, soft_reset
from ace_plug.dormancy import ResetGroup, dormant_neuron_counts, fresh_init


def _mlp() -> nn.Sequential:
    return nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2))


def _set_grads(net: nn.Sequential, g0: torch.Tensor, g2: torch.Tensor) -> None:
    net[0].weight.grad = g0
    net[2].weight.grad = g2


def test_dormancy_equals_hand_count():
    net = _mlp()
    # layer 0: row norms 1, 1, 1, 0.01 -> mean 0.7525; 0.01 / 0.7525 = 0.0133 <= 0.025
    g0 = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.01, 0, 0]])
    # layer 2: row norms 2 and 0.04 -> mean 1.02; 0.04 / 1.02 = 0.039 > 0.025 (not dormant)
    g2 = torch.tensor([[2.0, 0, 0, 0], [0.0, 0.04, 0, 0]])
    _set_grads(net, g0, g2)
    assert gradient_dormancy_by_layer(net) == {"0": 0.25, "2": 0.0}
    assert gradient_dormancy(net) == pytest.approx(1 / 6)  # neuron-weighted: 1 of 4 + 2
    # a larger tau makes the second layer's small row dormant too
    assert gradient_dormancy_by_layer(net, tau=0.05) == {"0": 0.25, "2": 0.5}
    assert gradient_dormancy(net, tau=0.05) == pytest.approx(2 / 6)
    assert dormant_neuron_counts(net, tau=0.05) == {"0": (1, 4), "2": (1, 2)}


def test_bias_gradient_is_not_part_of_the_neuron_norm():
    layer = nn.Linear(2, 2)
    layer.weight.grad = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    layer.bias.grad = torch.tensor([0.0, 100.0])
    assert gradient_dormancy(layer) == 0.5


def test_all_zero_and_missing_gradients_count_all_neurons_dormant():
    net = _mlp()
    _set_grads(net, torch.zeros(4, 3), torch.ones(2, 4))
    assert gradient_dormancy_by_layer(net) == {"0": 1.0, "2": 0.0}
    net[0].weight.grad = None  # layer unused in the forward pass
    assert gradient_dormancy_by_layer(net)["0"] == 1.0


def test_frozen_layers_are_left_out():
    net = _mlp()
    net[0].weight.requires_grad_(False)
    net[2].weight.grad = torch.tensor([[1.0, 0, 0, 0], [0.0, 0, 0, 0]])
    assert gradient_dormancy_by_layer(net) == {"2": 0.5}


def test_errors_without_gradients_or_layers():
    with pytest.raises(RuntimeError, match="backward"):
        gradient_dormancy(_mlp())
    with pytest.raises(ValueError, match="no trainable"):
        gradient_dormancy(nn.LayerNorm(3))
    layer = nn.Linear(2, 2)
    layer.weight.grad = torch.tensor([[float("nan"), 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="non-finite"):
        gradient_dormancy(layer)


def test_conv_neurons_are_output_channels():
    conv = nn.Conv2d(2, 3, kernel_size=3)
    grad = torch.ones(3, 2, 3, 3)
    grad[1] = 0.0  # output channel 1 gets no gradient
    conv.weight.grad = grad
    assert gradient_dormancy(conv) == pytest.approx(1 / 3)
    deconv = nn.ConvTranspose2d(2, 5, kernel_size=2)  # weight (in=2, out=5, 2, 2)
    grad = torch.ones(2, 5, 2, 2)
    grad[:, 4] = 0.0
    deconv.weight.grad = grad
    assert gradient_dormancy_by_layer(deconv) == {"ConvTranspose2d": pytest.approx(1 / 5)}


def test_dormancy_after_a_real_backward_pass_with_dead_relus():
    torch.manual_seed(0)
    net = _mlp()
    with torch.no_grad():
        net[0].bias[:2] = -1e3  # two hidden ReLUs never fire: their rows get zero gradient
    net(torch.randn(64, 3)).pow(2).sum().backward()
    assert gradient_dormancy_by_layer(net)["0"] == 0.5


def test_fresh_init_matches_a_newly_constructed_model():
    model = _mlp()
    torch.manual_seed(11)
    reference = _mlp()
    phi = fresh_init(model, generator=11)
    for p, q in zip(phi.parameters(), reference.parameters(), strict=True):
        assert torch.equal(p, q)
    # the model itself is untouched and the global RNG is not consumed
    state = torch.random.get_rng_state()
    fresh_init(model, generator=3)
    assert torch.equal(state, torch.random.get_rng_state())


def test_soft_reset_is_the_convex_blend_with_seeded_phi():
    torch.manual_seed(0)
    model = _mlp()
    theta = copy.deepcopy(model)
    phi = fresh_init(model, generator=5)
    eta = soft_reset(model, eta=0.3, generator=5)
    assert eta == 0.3
    for p, t, f in zip(model.parameters(), theta.parameters(), phi.parameters(), strict=True):
        torch.testing.assert_close(p, 0.7 * t + 0.3 * f, rtol=0, atol=1e-7)
        assert not torch.equal(p, t)


def test_eta_is_the_clipped_dormancy_of_current_gradients():
    def model() -> nn.Linear:
        layer = nn.Linear(2, 4)
        layer.weight.grad = torch.tensor([[1.0, 0], [1.0, 0], [1.0, 0], [0.0, 0]])  # dormancy 0.25
        return layer

    assert soft_reset(model()) == 0.25
    assert soft_reset(model(), eta_max=0.2) == 0.2
    assert soft_reset(model(), eta_min=0.3) == 0.3
    with pytest.raises(ValueError):
        soft_reset(model(), eta=1.5)
    with pytest.raises(ValueError):
        soft_reset(model(), eta_min=0.9, eta_max=0.5)


class _PolicyWithFreeParam(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Linear(3, 2)
        self.log_std = nn.Parameter(torch.full((2,), -0.7))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.log_std


def test_parameters_without_initialiser_are_left_alone():
    model = _PolicyWithFreeParam()
    before = model.body.weight.detach().clone()
    soft_reset(model, eta=0.5, generator=0)
    assert torch.equal(model.log_std, torch.full((2,), -0.7))
    assert not torch.equal(model.body.weight, before)


def test_init_fn_replaces_reset_parameters():
    model = _mlp()
    old = copy.deepcopy(model)

    def zero_linear(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.zeros_(m.weight)

    soft_reset(model, eta=0.25, init_fn=zero_linear)
    torch.testing.assert_close(model[0].weight, 0.75 * old[0].weight)
    assert torch.equal(model[0].bias, old[0].bias)  # zero_linear left biases alone


def test_only_the_models_optimizer_state_is_cleared():
    torch.manual_seed(0)
    model, other = _mlp(), nn.Linear(2, 2)
    opt = torch.optim.Adam(list(model.parameters()) + list(other.parameters()), lr=1e-3)
    (model(torch.randn(8, 3)).sum() + other(torch.randn(8, 2)).sum()).backward()
    opt.step()
    other_state = {k: v.clone() for k, v in opt.state[other.weight].items()}
    assert len(opt.state) == 6
    soft_reset(model, opt, eta=0.5)
    assert all(p not in opt.state for p in model.parameters())
    assert set(opt.state) == {other.weight, other.bias}
    for k, v in other_state.items():
        assert torch.equal(opt.state[other.weight][k], v)


class _ConvNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)
        self.norm = nn.LayerNorm(4 * 6 * 6)
        self.head = nn.Linear(4 * 6 * 6, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.norm(torch.relu(self.conv(x)).flatten(1)))


def test_conv_and_layernorm_models_reset_and_keep_training():
    torch.manual_seed(0)
    net = _ConvNet()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x, y = torch.randn(16, 3, 8, 8), torch.randn(16, 2)
    with torch.no_grad():
        net.norm.weight.fill_(3.0)
        net.norm.bias.fill_(1.0)
    nn.functional.mse_loss(net(x), y).backward()
    opt.step()
    norm_w, norm_b = net.norm.weight.detach().clone(), net.norm.bias.detach().clone()
    eta = soft_reset(net, opt, eta=0.5, generator=1)
    # LayerNorm's fresh init is weight 1, bias 0: the blend moves exactly half-way there
    torch.testing.assert_close(net.norm.weight, 0.5 * norm_w + 0.5)
    torch.testing.assert_close(net.norm.bias, 0.5 * norm_b)
    assert eta == 0.5 and len(opt.state) == 0
    losses = []
    for _ in range(30):
        opt.zero_grad()
        loss = nn.functional.mse_loss(net(x), y)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(torch.isfinite(torch.tensor(losses)))
    assert losses[-1] < 0.5 * losses[0]
    assert int(opt.state[net.head.weight]["step"]) == 30  # Adam restarted from a clean state


def test_targets_move_toward_the_same_phi():
    torch.manual_seed(0)
    model = _mlp()
    target = copy.deepcopy(model)
    with torch.no_grad():
        for p in target.parameters():
            p.add_(0.1)
    theta, theta_target = copy.deepcopy(model), copy.deepcopy(target)
    phi = fresh_init(model, generator=9)
    soft_reset(model, eta=0.4, generator=9, targets=[target])
    for p, t, f in zip(target.parameters(), theta_target.parameters(), phi.parameters(), strict=True):
        torch.testing.assert_close(p, 0.6 * t + 0.4 * f, rtol=0, atol=1e-7)
    for p, t, f in zip(model.parameters(), theta.parameters(), phi.parameters(), strict=True):
        torch.testing.assert_close(p, 0.6 * t + 0.4 * f, rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match="targets"):
        soft_reset(model, eta=0.1, targets=[nn.Linear(3, 4)])


def _backward(net: nn.Module, dead_rows: int) -> None:
    net.zero_grad()
    net.weight.grad = torch.ones_like(net.weight)
    net.weight.grad[:dead_rows] = 0.0


def test_schedule_resets_at_interval_after_start_with_policy_dormancy():
    torch.manual_seed(0)
    policy, critic = nn.Linear(3, 4), nn.Linear(5, 1)
    critic_opt = torch.optim.Adam(critic.parameters())
    critic(torch.randn(2, 5)).sum().backward()
    critic_opt.step()
    critic_target = copy.deepcopy(critic)
    schedule = DormancyGuidedReset(
        policy, others=[ResetGroup(critic, critic_opt, [critic_target])], interval=3, start=5
    )
    events = []
    for _ in range(10):
        _backward(policy, dead_rows=1)  # dormancy 1/4
        critic_before = critic.weight.detach().clone()
        event = schedule.step()
        if event is not None:
            events.append(event)
            assert not torch.equal(critic.weight, critic_before)
    assert [e.update for e in events] == [6, 9]
    assert all(e.reset and e.eta == 0.25 and e.dormancy == 0.25 for e in events)
    assert events[0].dormancy_by_layer == {"Linear": 0.25}
    assert len(critic_opt.state) == 0
    assert schedule.history == events
    # critic and its target moved toward the same fresh network: they stay equal
    for p, q in zip(critic.parameters(), critic_target.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_schedule_clips_eta_and_measures_for_logging():
    policy = nn.Linear(3, 10)
    schedule = DormancyGuidedReset(policy, interval=4, start=0, eta_max=0.5, eta_min=0.1, measure_every=2)
    out = []
    for _ in range(4):
        _backward(policy, dead_rows=9)
        out.append(schedule.step())
    assert out[0] is None and out[2] is None
    assert out[1].reset is False and out[1].dormancy == pytest.approx(0.9)
    assert out[3].reset is True and out[3].eta == 0.5
    assert schedule.last is out[3]


def test_schedule_state_dict_round_trip_and_authors_defaults():
    policy = nn.Linear(3, 4)
    a = DormancyGuidedReset(policy, interval=2, start=0, generator=0)
    for _ in range(4):
        _backward(policy, dead_rows=2)
        a.step()
    b = DormancyGuidedReset(nn.Linear(3, 4), interval=2, start=0, generator=123)
    b.load_state_dict(a.state_dict())
    assert b.updates == 4 and b.history == a.history and b.last == a.last
    assert torch.equal(a.generator.get_state(), b.generator.get_state())
    c = DormancyGuidedReset.authors_defaults(policy)
    assert (c.interval, c.start, c.tau, c.eta_min, c.eta_max, c.zero_based) == (100_000, 5_001, 0.05, 0.1, 0.8, True)
    # their `updates % 100000 == 0 and updates > 5000` on the 0-based count: update n is our n + 1
    assert [u - 1 for u in range(1, 300_002) if c.due(u)] == [100_000, 200_000, 300_000]
    with pytest.raises(ValueError):
        DormancyGuidedReset(policy, interval=0)
    with pytest.raises(TypeError):
        DormancyGuidedReset(policy, others=["critic"])


# -- issue 20: free parameters in targets, module-or-list targets, the call rule ----------
class _ScaledMLP(nn.Module):
    """An MLP with a learned free ``log_scale`` that no initialiser touches."""

    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Linear(3, 2)
        self.log_scale = nn.Parameter(torch.ones(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) * self.log_scale.exp()


def _online_and_lagging_target() -> tuple[_ScaledMLP, _ScaledMLP]:
    torch.manual_seed(0)
    model = _ScaledMLP()
    target = copy.deepcopy(model)
    with torch.no_grad():
        target.log_scale.fill_(0.5)  # the target lags behind the online 1.0
        target.body.weight.add_(0.1)
    return model, target


def test_free_parameter_of_a_target_is_left_alone():
    model, target = _online_and_lagging_target()
    theta_t = copy.deepcopy(target)
    phi = fresh_init(model, generator=4)
    soft_reset(model, eta=0.5, generator=4, targets=[target])
    # before the fix the target's log_scale came back as 0.5 * 0.5 + 0.5 * 1.0 = 0.75
    assert torch.equal(target.log_scale, torch.full((2,), 0.5))
    assert torch.equal(model.log_scale, torch.ones(2))
    # the re-initialised weights of the target do move half-way to the same phi
    torch.testing.assert_close(target.body.weight, 0.5 * theta_t.body.weight + 0.5 * phi.body.weight, rtol=0, atol=1e-7)
    torch.testing.assert_close(target.body.bias, 0.5 * theta_t.body.bias + 0.5 * phi.body.bias, rtol=0, atol=1e-7)


def test_schedule_leaves_the_free_parameter_of_a_target_alone():
    policy = nn.Linear(3, 4)
    critic, critic_target = _online_and_lagging_target()
    schedule = DormancyGuidedReset(policy, others=[(critic, None, critic_target)], interval=1, start=0)
    _backward(policy, dead_rows=2)
    before = critic_target.body.weight.detach().clone()
    event = schedule.step()
    assert event is not None and event.reset and event.eta == 0.5
    assert torch.equal(critic_target.log_scale, torch.full((2,), 0.5))
    assert not torch.equal(critic_target.body.weight, before)


def test_targets_may_be_one_module_or_a_list():
    torch.manual_seed(0)
    model = _mlp()
    t_list, t_mod = copy.deepcopy(model), copy.deepcopy(model)
    m_list, m_mod = copy.deepcopy(model), copy.deepcopy(model)
    soft_reset(m_list, eta=0.3, generator=2, targets=[t_list])
    soft_reset(m_mod, eta=0.3, generator=2, targets=t_mod)  # a bare nn.Sequential is one target
    soft_reset(copy.deepcopy(model), eta=0.3, generator=2, targets=None)
    for a, b in zip(t_list.parameters(), t_mod.parameters(), strict=True):
        assert torch.equal(a, b)
    assert not torch.equal(t_mod[0].weight, model[0].weight)
    # a tuple (critic, optim, target) with a bare Linear target: was "'Linear' object is not iterable"
    policy, critic = nn.Linear(3, 4), nn.Linear(5, 1)
    critic_target = copy.deepcopy(critic)
    opt = torch.optim.Adam(critic.parameters())
    schedule = DormancyGuidedReset(policy, others=[(critic, opt, critic_target)], interval=1, start=0)
    assert schedule.others[0].targets == [critic_target]
    assert ResetGroup(critic, opt, critic_target).targets == [critic_target]
    _backward(policy, dead_rows=1)
    critic_before = critic.weight.detach().clone()
    assert schedule.step().eta == 0.25
    assert not torch.equal(critic.weight, critic_before)
    for p, q in zip(critic.parameters(), critic_target.parameters(), strict=True):
        torch.testing.assert_close(p, q)  # both moved toward the same phi from the same start


def test_bad_targets_are_refused_before_anything_changes():
    model = _mlp()
    good = copy.deepcopy(model)
    before = [p.detach().clone() for p in (*model.parameters(), *good.parameters())]
    with pytest.raises(TypeError, match="targets"):
        soft_reset(model, eta=0.5, targets="critic_target")
    with pytest.raises(TypeError, match=r"targets\[1\]"):
        soft_reset(model, eta=0.5, targets=[good, 3])
    with pytest.raises(ValueError, match=r"targets\[1\]"):
        soft_reset(model, eta=0.5, targets=[good, nn.Linear(3, 4)])
    with pytest.raises(ValueError, match="model itself"):
        soft_reset(model, eta=0.5, targets=model)
    after = [p.detach() for p in (*model.parameters(), *good.parameters())]
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))
    with pytest.raises(TypeError, match="ResetGroup.targets"):
        ResetGroup(model, None, "target")
    with pytest.raises(TypeError, match="optim"):
        ResetGroup(model, model)


def test_step_without_gradients_at_a_due_update_raises_and_resets_nothing():
    policy, critic = nn.Linear(3, 4), nn.Linear(5, 1)
    opt = torch.optim.Adam(policy.parameters())
    schedule = DormancyGuidedReset(policy, opt, others=[critic], interval=2, start=0)
    policy(torch.randn(4, 3)).sum().backward()
    opt.step()
    assert schedule.step() is None  # not due: only counts, gradients are not read
    opt.zero_grad()  # set_to_none=True: the gradients are gone before the due update
    before = [p.detach().clone() for p in (*policy.parameters(), *critic.parameters())]
    rule = r"update 2 \(a reset\).*after the actor's loss.backward\(\) and optimizer.step\(\)"
    with pytest.raises(RuntimeError, match=rule):
        schedule.step()
    assert schedule.updates == 2 and schedule.history == [] and len(opt.state) == 2
    after = [p.detach() for p in (*policy.parameters(), *critic.parameters())]
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))
    # the same for a measurement-only update
    logger_only = DormancyGuidedReset(nn.Linear(3, 4), interval=100, start=0, measure_every=1)
    with pytest.raises(RuntimeError, match="dormancy measurement"):
        logger_only.step()


def test_step_after_optimizer_step_reads_this_updates_gradients():
    """The rule: backward(), optimizer.step(), reset.step() sees the same .grad as before step()."""
    torch.manual_seed(0)
    policy = _mlp()
    with torch.no_grad():
        policy[0].bias[:2] = -1e3  # two dead ReLUs: dormancy (2 + 0) / 6 of the neurons
    opt = torch.optim.SGD(policy.parameters(), lr=0.1)
    schedule = DormancyGuidedReset(policy, opt, interval=1, start=0)
    opt.zero_grad()
    policy(torch.randn(32, 3)).pow(2).sum().backward()
    expected = gradient_dormancy(policy)
    opt.step()
    event = schedule.step()
    assert event.dormancy == pytest.approx(expected) == pytest.approx(2 / 6)


def _zeroed_after_step(set_to_none: bool) -> tuple[nn.Module, torch.optim.Optimizer]:
    torch.manual_seed(0)
    net = _mlp()
    opt = torch.optim.Adam(net.parameters())
    net(torch.randn(16, 3)).pow(2).mean().backward()
    opt.step()
    opt.zero_grad(set_to_none=set_to_none)
    return net, opt


@pytest.mark.parametrize("set_to_none", [True, False])
def test_soft_reset_after_zero_grad_raises_and_resets_nothing(set_to_none):
    """zero_grad(set_to_none=False) leaves all-zero gradients: a clear error, never the
    maximal reset (eta = eta_max) that "every neuron dormant" would give."""
    net, opt = _zeroed_after_step(set_to_none)
    before = [p.detach().clone() for p in net.parameters()]
    rule = "has a gradient" if set_to_none else "exactly zero.*set_to_none=False.*nothing was reset"
    with pytest.raises(RuntimeError, match=rule):
        soft_reset(net, opt)
    assert all(torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))
    assert len(opt.state) == 4  # the Adam moments are kept
    if not set_to_none:
        assert gradient_dormancy(net) == 1.0  # the measure itself reads Definition 3.1
    assert soft_reset(net, opt, eta=0.3, generator=0) == 0.3  # an explicit eta needs no gradient


def test_schedule_after_zero_grad_false_raises_at_reset_and_measurement():
    net, opt = _zeroed_after_step(False)
    schedule = DormancyGuidedReset(net, opt, interval=1, start=0, eta_max=0.8)
    before = [p.detach().clone() for p in net.parameters()]
    with pytest.raises(RuntimeError, match=r"update 1 \(a reset\).*exactly zero"):
        schedule.step()
    assert schedule.history == [] and all(torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))
    logger_only = DormancyGuidedReset(net, interval=100, start=0, measure_every=1)
    with pytest.raises(RuntimeError, match="dormancy measurement.*exactly zero"):
        logger_only.step()


def test_a_dead_network_still_resets_maximally():
    """Every weight gradient zero but the output bias's (a network whose ReLUs never fire):
    Definition 3.1 counts every neuron dormant, and the reset is the maximal one."""
    torch.manual_seed(0)
    net = _mlp()
    with torch.no_grad():
        net[0].bias.fill_(-1e3)  # no hidden unit fires
    net(torch.randn(16, 3)).pow(2).mean().backward()
    assert all(not p.grad.any() for p in (net[0].weight, net[0].bias, net[2].weight))
    assert net[2].bias.grad.any()
    schedule = DormancyGuidedReset(net, interval=1, start=0, eta_max=0.8)
    event = schedule.step()
    assert event.dormancy == 1.0 and event.eta == 0.8 and event.reset


def test_authors_defaults_accept_overrides_for_short_runs():
    policy = nn.Linear(3, 4)
    s = DormancyGuidedReset.authors_defaults(policy, interval=20, start=20)
    assert (s.interval, s.start, s.tau, s.eta_min, s.eta_max) == (20, 20, 0.05, 0.1, 0.8)
    assert [u for u in range(1, 61) if s.due(u)] == [21, 41]  # 0-based updates 20 and 40, as the authors count
    paper = DormancyGuidedReset(policy)
    assert not any(paper.due(u) for u in range(1, 199_999))  # the default never resets a short run


# ------------------------------------------------------------- DrM's activation dormant ratio


def test_activation_dormant_ratio_equals_drm_definition_by_hand():
    from ace_plug.dormancy import activation_dormant_ratio

    # DrM (Xu et al. 2023, Eq. 1): s_i = mean_x |h_i(x)|, dormant when s_i < tau * mean_k s_k (tau 0.025)
    h1 = torch.tensor([[1.0, -2.0, 0.0, 5.0, 0.01], [-3.0, 4.0, 0.02, -5.0, -0.03]])
    # |h1| means: 2, 3, 0.01, 5, 0.02 -> layer mean 2.006, threshold 0.05015: neurons 2 and 4 dormant
    h2 = torch.tensor([[[0.5, 0.0]], [[-0.5, 0.0]], [[0.5, 0.001]]])  # (batch 3, 1, 2): 2 neurons
    # scores 0.5 and 0.000333 -> mean 0.25017, threshold 0.006254: neuron 1 dormant
    assert activation_dormant_ratio([h1, h2]) == pytest.approx(3 / 7)  # neuron-weighted: 3 of 7
    assert activation_dormant_ratio([h1], tau=0.0) == 0.0  # strictly below 0: none
    # strictly below: a score equal to tau * mean is not dormant (scores 0.5, 3.5; 0.25 * 2 = 0.5)
    assert activation_dormant_ratio([torch.tensor([[0.5, 3.5]])], tau=0.25) == 0.0
    assert activation_dormant_ratio([torch.tensor([[0.5, 3.5]])], tau=0.2501) == 0.5
    # a dead layer (all outputs exactly 0) counts every neuron dormant
    assert activation_dormant_ratio([torch.zeros(4, 3), torch.ones(4, 1)]) == 0.75


def test_activation_dormant_ratio_of_a_module_hooks_its_linear_outputs():
    from ace_plug.dormancy import activation_dormant_ratio

    net = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 1))
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [1.0, 1.0]]))
        net[0].bias.zero_()
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    # Linear 0 outputs (pre-activation): unit means 2, 3, 0, 5 -> unit 2 dormant; Linear 2: one unit, not dormant
    assert activation_dormant_ratio(net, x) == 1 / 5
    with torch.no_grad():
        want = activation_dormant_ratio([net[0](x), net[2](net[1](net[0](x)))])
    assert want == 1 / 5
    assert not any(m._forward_hooks for m in net.modules())  # hooks removed


@pytest.mark.parametrize(("args", "kwargs", "error", "match"), [
    ((nn.Sequential(nn.Linear(2, 2)),), {}, ValueError, "inputs"),
    ((nn.ReLU(), torch.zeros(2, 2)), {}, ValueError, "nn.Linear"),
    (([torch.zeros(2, 2)], torch.zeros(2, 2)), {}, ValueError, "inputs"),
    (([],), {}, ValueError, "non-empty"),
    (([torch.zeros(0, 3)],), {}, ValueError, "batch"),
    (([torch.tensor([[1.0, float("nan")]])],), {}, ValueError, "non-finite"),
    (([torch.ones(2, 2)],), {"tau": -0.1}, ValueError, "tau"),
    (([torch.ones(2, 2)],), {"tau": float("inf")}, ValueError, "tau"),
    ((3.0,), {}, TypeError, "module_or_activations"),
    (([3.0],), {}, TypeError, "module_or_activations"),
])
def test_activation_dormant_ratio_refuses_bad_input(args, kwargs, error, match):
    from ace_plug.dormancy import activation_dormant_ratio

    with pytest.raises(error, match=match):
        activation_dormant_ratio(*args, **kwargs)


def test_gradient_dormancy_reads_the_device_once(monkeypatch):
    """One host sync per measurement, whatever the number of layers (DrM measures every update)."""
    net = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 8), nn.ReLU(), nn.Linear(8, 8), nn.ReLU(),
                        nn.Linear(8, 2))
    net(torch.randn(16, 3)).square().sum().backward()
    want = gradient_dormancy(net, 0.3)
    syncs = []
    for name in ("item", "tolist", "__bool__", "__int__", "__float__"):
        original = getattr(torch.Tensor, name)
        monkeypatch.setattr(torch.Tensor, name,
                            lambda t, *a, _o=original, _n=name: syncs.append(_n) or _o(t, *a))
    got = gradient_dormancy(net, 0.3)
    monkeypatch.undo()
    assert got == want and syncs == ["tolist"]
    counts = dormant_neuron_counts(net, 0.3)
    assert list(counts) == ["0", "2", "4", "6"] and sum(d for d, _ in counts.values()) / 26 == want
