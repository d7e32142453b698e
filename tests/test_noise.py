"""ace_plug.noise: causal noise scaling and DrM's dormancy-driven schedules, numpy and torch."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import ace_plug
from ace_plug.noise import (
    AwakenSchedule,
    awaken_std,
    causal_noise_std,
    exploitation_lambda,
    linear_decay,
    perturb_factor,
)

BACKENDS = [np.asarray, lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)]


def _np(x):
    return x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def test_exported_from_package():
    assert ace_plug.causal_noise_std is causal_noise_std
    assert ace_plug.AwakenSchedule is AwakenSchedule
    assert {"causal_noise_std", "AwakenSchedule", "awaken_std", "exploitation_lambda", "perturb_factor"} <= set(
        ace_plug.__all__)


@pytest.mark.parametrize("kind", BACKENDS)
@pytest.mark.parametrize("dim", [1, 3, 21])
def test_unit_weights_give_base_std_everywhere(kind, dim):
    out = causal_noise_std(0.37, kind(np.ones(dim)))
    assert type(out) is type(kind(np.ones(1)))
    np.testing.assert_allclose(_np(out), np.full(dim, 0.37), rtol=1e-6)
    # any constant weight vector is "no preference" too
    np.testing.assert_allclose(_np(causal_noise_std(0.2, kind(np.full(dim, 5.0)))), 0.2, rtol=1e-6)


@pytest.mark.parametrize("kind", BACKENDS)
def test_ordering_and_preserved_mean(kind):
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.gamma(1.0, size=6) + 1e-3
        w = w / w.mean()  # ACE's weights: softmax * dim A, mean 1
        std = _np(causal_noise_std(0.5, kind(w)))
        assert std.mean() == pytest.approx(0.5, rel=1e-5)
        np.testing.assert_allclose(std, 0.5 * w, rtol=1e-5)  # exact rule without clipping
        order = np.argsort(w)
        assert np.all(np.diff(std[order]) >= -1e-7)  # larger weight -> no smaller std


@pytest.mark.parametrize("kind", BACKENDS)
def test_clipping_keeps_bounds_and_mean_by_redistribution(kind):
    w = np.array([4.0, 1.0, 0.5, 0.5])  # mean 1.5
    std = _np(causal_noise_std(0.3, kind(w), min_std=0.1, max_std=0.45))
    assert std.min() >= 0.1 - 1e-7 and std.max() <= 0.45 + 1e-7
    assert std.mean() == pytest.approx(0.3, abs=1e-6)
    # hand solution: dim 0 clipped at 0.45, the rest c * w with c * (1 + .5 + .5) = 1.2 - 0.45
    c = (4 * 0.3 - 0.45) / 2.0
    np.testing.assert_allclose(std, [0.45, c, 0.5 * c, 0.5 * c], atol=1e-6)
    # lower bound binding: tiny weights lifted to min_std, the others give up the excess
    std = _np(causal_noise_std(0.3, kind(np.array([10.0, 0.01, 0.01])), min_std=0.2))
    assert std[1] == pytest.approx(0.2) and std[2] == pytest.approx(0.2)
    assert std.mean() == pytest.approx(0.3, abs=1e-6)


def test_unreachable_mean_sits_at_the_bound_and_raw_rule():
    np.testing.assert_allclose(causal_noise_std(2.0, np.array([1.0, 3.0]), max_std=1.0), [1.0, 1.0])
    np.testing.assert_allclose(causal_noise_std(0.01, np.array([1.0, 3.0]), min_std=0.1), [0.1, 0.1])
    raw = causal_noise_std(0.3, np.array([1.0, 3.0]), preserve_mean=False)
    np.testing.assert_allclose(raw, [0.3, 0.9])


def test_batched_weights_and_per_row_base():
    w = torch.tensor([[1.0, 1.0], [3.0, 1.0]])
    out = causal_noise_std(torch.tensor([0.2, 0.4]), w)
    torch.testing.assert_close(out, torch.tensor([[0.2, 0.2], [0.6, 0.2]]))


def test_torch_keeps_device_dtype_and_no_grad_needed():
    w = torch.tensor([2.0, 1.0, 0.0], dtype=torch.float64, requires_grad=True)
    out = causal_noise_std(0.3, w)
    assert out.dtype == torch.float64 and out.device == w.device
    np.testing.assert_allclose(out.detach().numpy(), [0.6, 0.3, 0.0], atol=1e-12)


@pytest.mark.parametrize("bad", [np.array([1.0, -1.0]), np.array([np.nan, 1.0]), np.zeros(3), np.float64(1.0)])
def test_bad_weights_are_refused(bad):
    with pytest.raises(ValueError):
        causal_noise_std(0.3, bad)


def test_bad_bounds_and_std_refused():
    with pytest.raises(ValueError):
        causal_noise_std(0.3, np.ones(2), min_std=0.5, max_std=0.4)
    with pytest.raises(ValueError):
        causal_noise_std(-0.1, np.ones(2))


# ---------------------------------------------------------------- DrM's schedules


@pytest.mark.parametrize("kind", [float, np.asarray, torch.tensor])
def test_awaken_std_values_at_known_beta(kind):
    betas = [0.0, 0.1, 0.2, 0.5, 1.0]
    want = [1.0 / (1.0 + math.exp(-10.0 * (b - 0.2))) for b in betas]
    got = [float(awaken_std(kind(b))) for b in betas]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert float(awaken_std(kind(0.2))) == pytest.approx(0.5)
    assert float(awaken_std(kind(0.2), scale=0.8)) == pytest.approx(0.4)  # DrM's code


def test_schedule_functions_work_on_arrays_and_tensors():
    b = np.array([0.0, 0.2, 1.0])
    want = [0.6 / (1 + math.exp(-10)), 0.3, 0.6 / (1 + math.exp(40))]
    np.testing.assert_allclose(exploitation_lambda(b), want, atol=1e-12)
    torch.testing.assert_close(perturb_factor(torch.tensor([0.0, 0.2, 0.6])), torch.tensor([0.9, 0.6, 0.2]))
    np.testing.assert_allclose(linear_decay(np.array([0, 250, 500, 1000]), 1.0, 0.1, 500), [1.0, 0.55, 0.1, 0.1])
    with pytest.raises(ValueError):
        awaken_std(float("nan"))


def test_awaken_schedule_rule():
    s = AwakenSchedule(duration=1000, start=100)
    # before awakening: the sigmoid of beta only, even with low beta before `start`
    assert s.update(0.05, step=50) == pytest.approx(awaken_std(0.05))
    assert s.awaken_step is None
    assert s.update(0.5, step=200) == pytest.approx(awaken_std(0.5))
    assert s.awaken_step is None
    # first beta < 0.2 after start: awakens; std = max(sigmoid, linear decay from 1.0)
    assert s.update(0.1, step=300) == pytest.approx(1.0)
    assert s.awaken_step == 300
    assert s.std(0.1, step=800) == pytest.approx(max(awaken_std(0.1), 0.55))
    assert s.std(0.1, step=5000) == pytest.approx(max(awaken_std(0.1), 0.1))
    # a dormant network later: the sigmoid wins over the decayed schedule
    assert s.update(0.6, step=5000) == pytest.approx(awaken_std(0.6))
    assert s.awaken_step == 300  # awakening happens once
    t = AwakenSchedule(duration=1000, start=100)
    t.load_state_dict(s.state_dict())
    assert t.awaken_step == 300 and t.std(0.1, 800) == s.std(0.1, 800)
