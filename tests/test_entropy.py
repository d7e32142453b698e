"""Causality-aware entropy (Eq. 2) and the squashed Gaussian it weights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.distributions import AffineTransform, Normal, TanhTransform, TransformedDistribution

from ace_plug import causal_entropy, causal_log_prob, squashed_gaussian, squashed_gaussian_log_prob


def _reference_per_dim(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, scale, bias):
    dist = TransformedDistribution(
        Normal(mean, log_std.exp()),
        [TanhTransform(), AffineTransform(torch.as_tensor(bias), torch.as_tensor(scale))],
    )
    action = torch.tanh(u) * torch.as_tensor(scale) + torch.as_tensor(bias)
    return dist.log_prob(action)


def test_per_dim_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    mean = torch.randn(64, 3, dtype=torch.float64)
    log_std = torch.randn(64, 3, dtype=torch.float64) * 0.3 - 0.5
    scale = torch.tensor([2.0, 0.5, 1.0], dtype=torch.float64)
    bias = torch.tensor([1.0, -0.25, 0.0], dtype=torch.float64)
    gen = torch.Generator().manual_seed(3)
    sample = squashed_gaussian(mean, log_std, scale, bias, generator=gen)
    # recover the Gaussian sample from the action to compare with torch's own density
    u = torch.atanh((sample.action - bias) / scale)
    expected = _reference_per_dim(u, mean, log_std, scale, bias)
    assert sample.log_prob.shape == (64, 3)
    torch.testing.assert_close(sample.log_prob, expected, rtol=1e-6, atol=1e-6)


def test_summed_log_prob_equals_hand_computed_sac_formula():
    mean = torch.tensor([[0.3, -1.2]])
    log_std = torch.tensor([[-0.5, 0.1]])
    u = torch.tensor([[0.7, -0.4]])
    per_dim = squashed_gaussian_log_prob(u, mean, log_std, action_scale=1.0)
    std = log_std.exp()
    hand = [
        -0.5 * ((u[0, i] - mean[0, i]) / std[0, i]) ** 2
        - log_std[0, i]
        - 0.5 * math.log(2 * math.pi)
        - math.log(1 - math.tanh(float(u[0, i])) ** 2)
        for i in range(2)
    ]
    torch.testing.assert_close(per_dim[0], torch.tensor(hand, dtype=torch.float32))


def test_action_bounds_and_deterministic_action():
    mean = torch.tensor([[5.0, -5.0, 0.0]])
    log_std = torch.full((1, 3), -20.0)
    scale, bias = np.array([2.0, 1.0, 0.5]), np.array([1.0, 0.0, 0.5])
    det = squashed_gaussian(mean, log_std, scale, bias, deterministic=True)
    torch.testing.assert_close(det.action, det.mean_action)
    torch.testing.assert_close(
        det.mean_action, torch.tanh(mean) * torch.tensor(scale, dtype=torch.float32) + torch.tensor(bias, dtype=torch.float32)
    )
    sample = squashed_gaussian(torch.randn(1000, 3) * 3, torch.zeros(1000, 3), scale, bias)
    low, high = bias - scale, bias + scale
    assert np.all(sample.action.numpy() >= low) and np.all(sample.action.numpy() <= high)


def test_log_prob_is_finite_at_saturated_actions():
    u = torch.tensor([[30.0, -30.0]])
    lp = squashed_gaussian_log_prob(u, torch.zeros(1, 2), torch.zeros(1, 2))
    assert torch.isfinite(lp).all()


def test_generator_makes_samples_reproducible():
    mean, log_std = torch.zeros(5, 2), torch.zeros(5, 2)
    a = squashed_gaussian(mean, log_std, generator=torch.Generator().manual_seed(1)).action
    b = squashed_gaussian(mean, log_std, generator=torch.Generator().manual_seed(1)).action
    assert torch.equal(a, b)


def test_shape_mismatch_in_squashed_gaussian():
    with pytest.raises(ValueError, match=r"\(2, 3\).*\(2, 4\)"):
        squashed_gaussian(torch.zeros(2, 3), torch.zeros(2, 4))


def test_causal_log_prob_hand_computation():
    lp = torch.tensor([[-1.0, -2.0, -3.0], [0.5, -0.5, 1.0]])
    w = np.array([0.5, 2.0, 0.5])
    out = causal_log_prob(lp, w)
    expected = torch.tensor([0.5 * -1 + 2 * -2 + 0.5 * -3, 0.5 * 0.5 + 2 * -0.5 + 0.5 * 1.0])
    torch.testing.assert_close(out, expected)
    assert out.shape == (2,)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_unit_weights_equal_plain_sum_exactly(dtype):
    torch.manual_seed(0)
    lp = torch.randn(128, 6, dtype=dtype)
    for w in (np.ones(6), torch.ones(6), [1.0] * 6, np.ones(6, dtype=np.float32)):
        out = causal_log_prob(lp, w)
        assert out.dtype == dtype
        assert torch.equal(out, lp.sum(-1))


def test_causal_log_prob_keeps_leading_dims():
    lp = torch.randn(2, 7, 3)
    assert causal_log_prob(lp, [1.0, 2.0, 3.0]).shape == (2, 7)


def test_gradients_reach_policy_but_not_weights():
    torch.manual_seed(0)
    policy = torch.nn.Linear(4, 6)  # outputs mean and log_std of a 3-dim action
    weights = torch.tensor([0.3, 1.2, 1.5], requires_grad=True)
    out = policy(torch.randn(32, 4))
    mean, log_std = out[:, :3], out[:, 3:].clamp(-5, 2)
    _, lp, _ = squashed_gaussian(mean, log_std)
    loss = causal_log_prob(lp, weights).mean()
    loss.backward()
    assert policy.weight.grad is not None and policy.weight.grad.abs().sum() > 0
    assert weights.grad is None


def test_weights_change_the_gradient():
    """Zero weight on a dimension removes that dimension's entropy gradient."""
    mean = torch.zeros(1, 2, requires_grad=True)
    log_std = torch.zeros(1, 2, requires_grad=True)
    u = torch.tensor([[0.5, 0.5]])
    lp = squashed_gaussian_log_prob(u, mean, log_std)
    causal_log_prob(lp, [1.0, 0.0]).sum().backward()
    assert log_std.grad[0, 1] == 0 and log_std.grad[0, 0] != 0


def test_wrong_weight_shape_names_both_shapes():
    lp = torch.zeros(8, 3)
    with pytest.raises(ValueError) as err:
        causal_log_prob(lp, np.ones(4))
    assert "(4,)" in str(err.value) and "(8, 3)" in str(err.value)
    with pytest.raises(ValueError):
        causal_log_prob(lp, np.ones((1, 3)))


def test_causal_entropy_is_negated_mean():
    lp = torch.tensor([[-1.0, -2.0], [-3.0, 0.0]])
    w = [2.0, 1.0]
    assert float(causal_entropy(lp, w)) == pytest.approx(-((-4.0) + (-6.0)) / 2)
    torch.testing.assert_close(causal_entropy(lp, w, reduce=False), torch.tensor([4.0, 6.0]))


def test_weights_follow_device_and_dtype_of_log_probs():
    lp = torch.zeros(2, 2, dtype=torch.float64)
    out = causal_log_prob(lp, torch.ones(2, dtype=torch.float16))
    assert out.dtype == torch.float64 and out.device == lp.device


# -- issue 20: (B, 1) log-probs and the epsilon form of the tanh correction ----------------
def test_keepdim_gives_b_by_1_like_torch_sum():
    lp = torch.tensor([[-1.0, -2.0], [-0.5, -0.5], [0.0, -3.0]])
    w = [2.0, 0.5]
    kept = causal_log_prob(lp, w, keepdim=True)
    assert kept.shape == (3, 1)
    assert torch.equal(kept, causal_log_prob(lp, w).unsqueeze(1))
    assert torch.equal(kept, torch.tensor([[-3.0], [-1.25], [-1.5]]))
    assert torch.equal(causal_log_prob(lp, [1.0, 1.0], keepdim=True), lp.sum(-1, keepdim=True))
    # with a (B, 1) Q the kept form gives a (B, 1) actor loss term, the default a (B, B) one
    q = torch.zeros(3, 1)
    assert (0.2 * kept - q).shape == (3, 1)
    assert (0.2 * causal_log_prob(lp, w) - q).shape == (3, 3)
    assert causal_entropy(lp, w, reduce=False, keepdim=True).shape == (3, 1)
    torch.testing.assert_close(causal_entropy(lp, w, reduce=False, keepdim=True), -kept)
    assert causal_entropy(lp, w).shape == ()
    with pytest.raises(ValueError, match="reduce=False"):
        causal_entropy(lp, w, keepdim=True)


def _cleanrl_log_prob(mean, log_std, scale, bias, eps):
    """CleanRL's sac_continuous_action get_action, written out by hand (per dimension)."""
    normal = torch.distributions.Normal(mean, log_std.exp())
    x_t = mean + log_std.exp() * eps  # normal.rsample() with the same noise
    y_t = torch.tanh(x_t)
    action = y_t * scale + bias
    log_prob = normal.log_prob(x_t) - torch.log(scale * (1 - y_t.pow(2)) + 1e-6)
    return action, log_prob


def test_epsilon_form_equals_cleanrl_and_differs_from_exact_when_saturated():
    torch.manual_seed(0)
    # rows 0-1 ordinary, row 2 saturated: u = 12 +- 0.05 * eps, tanh(u) == 1.0 in float32
    mean = torch.tensor([[0.3, -0.8], [1.0, 0.2], [12.0, -12.0]])
    log_std = torch.tensor([[-0.5, 0.1], [-1.0, -0.2], [-3.0, -3.0]])
    scale, bias = torch.tensor([2.0, 0.5]), torch.tensor([1.0, 0.0])
    eps = torch.randn(mean.shape, generator=torch.Generator().manual_seed(1))
    sample = squashed_gaussian(mean, log_std, scale, bias, generator=torch.Generator().manual_seed(1),
                               tanh_correction="epsilon")
    exact = squashed_gaussian(mean, log_std, scale, bias, generator=torch.Generator().manual_seed(1))
    action, hand = _cleanrl_log_prob(mean, log_std, scale, bias, eps)
    torch.testing.assert_close(sample.action, action, rtol=0, atol=0)
    torch.testing.assert_close(sample.log_prob, hand, rtol=1e-6, atol=1e-5)
    # unsaturated rows: the two forms agree to the epsilon's size
    torch.testing.assert_close(exact.log_prob[:2], sample.log_prob[:2], rtol=0, atol=1e-4)
    # saturated row: epsilon form is gaussian - log(1e-6); exact is gaussian - log(scale) - 2(log 2 - |u| - softplus(-2|u|))
    u = mean + log_std.exp() * eps
    gauss = torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
    a = u[2].abs().double()
    exact_hand = gauss[2].double() - torch.log(scale.double()) - 2 * (math.log(2) - a - torch.nn.functional.softplus(-2 * a))
    torch.testing.assert_close(exact.log_prob[2].double(), exact_hand, rtol=0, atol=1e-4)
    torch.testing.assert_close(sample.log_prob[2], gauss[2] - math.log(1e-6), rtol=0, atol=1e-4)
    gap = (exact.log_prob[2] - sample.log_prob[2]).abs()
    assert bool((gap > 7.0).all())  # about 2 * 12 - 1.4 - 13.8 - log(scale) per dimension
    # squashed_gaussian_log_prob takes the same option; epsilon is a parameter
    lp = squashed_gaussian_log_prob(u, mean, log_std, scale, tanh_correction="epsilon", epsilon=1e-3)
    torch.testing.assert_close(lp, gauss - torch.log(scale * (1 - torch.tanh(u) ** 2) + 1e-3), rtol=1e-6, atol=1e-5)


def test_default_tanh_correction_is_unchanged_bit_for_bit():
    u, mean, log_std = torch.randn(5, 3), torch.randn(5, 3), torch.randn(5, 3) * 0.2
    std = log_std.exp()
    gaussian = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2.0 * math.pi)
    old = gaussian - 2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u)) - torch.log(torch.tensor(2.0))
    assert torch.equal(squashed_gaussian_log_prob(u, mean, log_std, 2.0), old)
    assert torch.equal(squashed_gaussian_log_prob(u, mean, log_std, 2.0, tanh_correction="exact"), old)


@pytest.mark.parametrize("kw", [{"tanh_correction": "cleanrl"}, {"tanh_correction": "epsilon", "epsilon": 0.0},
                                {"tanh_correction": "epsilon", "epsilon": float("nan")}])
def test_bad_tanh_correction_is_refused(kw):
    with pytest.raises(ValueError, match="tanh_correction|epsilon"):
        squashed_gaussian(torch.zeros(2, 2), torch.zeros(2, 2), **kw)
    with pytest.raises(ValueError, match="tanh_correction|epsilon"):
        squashed_gaussian_log_prob(torch.zeros(2, 2), torch.zeros(2, 2), torch.zeros(2, 2), **kw)


# ---------------------------------------------------------------- the authors' tanh correction (issue 30)
def test_authors_correction_is_their_formula_on_saturated_and_unsaturated_samples():
    """``model/model.py`` lines 115-124 of the release: ``log N(u) - log(scale (1 - tanh(u)^2) + 1e-6)``."""
    u = torch.tensor([[0.0, 0.5, -1.5], [12.0, -20.0, 30.0]])  # row 1: tanh(u) == +-1.0 in float32 (saturated)
    mean, log_std = torch.tensor([[0.1, 0.4, -1.0], [0.0, 0.0, 0.0]]), torch.full((2, 3), 2.0)
    scale = torch.tensor([1.0, 2.0, 0.5])
    got = squashed_gaussian_log_prob(u, mean, log_std, scale, tanh_correction="authors")
    # by hand, in float64: the Gaussian log-density minus log(scale (1 - tanh(u)^2) + 1e-6)
    u64, m64, s64 = u.double(), mean.double(), log_std.double().exp()
    gauss = -0.5 * ((u64 - m64) / s64) ** 2 - torch.log(s64) - 0.5 * math.log(2 * math.pi)
    squash = 1.0 - torch.tanh(u).double() ** 2  # float32's tanh, as their code has it: exactly 0 once saturated
    hand = gauss - torch.log(scale.double() * squash + 1e-6)
    torch.testing.assert_close(got.double(), hand, rtol=0, atol=1e-5)
    # saturated: the correction is log(1e-6) = -13.8 nats exactly, whatever u and scale
    assert bool((squash[1] == 0).all())
    torch.testing.assert_close((gauss[1] - got[1].double()), torch.full((3,), math.log(1e-6), dtype=torch.float64),
                               rtol=0, atol=1e-5)
    # and flat: no gradient through the correction (only the Gaussian's term moves with u)
    v = u[1:].clone().requires_grad_(True)
    squashed_gaussian_log_prob(v, mean[1:], log_std[1:], scale, tanh_correction="authors").sum().backward()
    torch.testing.assert_close(v.grad, -(v.detach() - mean[1:]) / log_std[1:].exp() ** 2, rtol=1e-5, atol=1e-6)
    # the exact form keeps growing ~2|u| there: 2 |u| - 2 log 2 - log(scale) - 13.8 nats apart
    exact = squashed_gaussian_log_prob(u, mean, log_std, scale)
    gap = (exact - got)[1].double()
    want = 2 * u[1].abs().double() - 2 * math.log(2) - torch.log(scale.double()) + math.log(1e-6)
    torch.testing.assert_close(gap, want, rtol=0, atol=1e-3)


def test_authors_correction_is_the_epsilon_form_at_1e6_and_keeps_epsilon_fixed():
    u, mean, log_std = torch.randn(6, 2) * 4, torch.randn(6, 2), torch.randn(6, 2)
    a = squashed_gaussian_log_prob(u, mean, log_std, 2.0, tanh_correction="authors")
    b = squashed_gaussian_log_prob(u, mean, log_std, 2.0, tanh_correction="epsilon", epsilon=1e-6)
    assert torch.equal(a, b)
    s1 = squashed_gaussian(mean, log_std, 2.0, 0.5, generator=torch.Generator().manual_seed(3), tanh_correction="authors")
    s2 = squashed_gaussian(mean, log_std, 2.0, 0.5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(s1.action, s2.action) and not torch.equal(s1.log_prob, s2.log_prob)
    with pytest.raises(ValueError, match="fixes epsilon"):
        squashed_gaussian_log_prob(u, mean, log_std, tanh_correction="authors", epsilon=1e-3)


def test_authors_correction_at_log_std_2_differs_by_about_2_4_nats_per_dimension():
    """The issue's figure: mean 0, log-std 2 (std e^2): the two forms differ on average by ~2.4 nats."""
    g = torch.Generator().manual_seed(0)
    mean, log_std = torch.zeros(200_000, 1), torch.full((200_000, 1), 2.0)
    u = mean + log_std.exp() * torch.randn(mean.shape, generator=g)
    gap = squashed_gaussian_log_prob(u, mean, log_std) - squashed_gaussian_log_prob(u, mean, log_std,
                                                                                    tanh_correction="authors")
    # E|u| = e^2 sqrt(2/pi) = 5.90; saturated draws (|u| > ~9) give 2|u| - 1.39 - 13.8, others about 0
    assert 2.2 < float(gap.mean()) < 2.6
