"""``integrations.common.networks.orthogonal_init_``: the one orthogonal initialiser of CQL and DrM.

It must reproduce, bit for bit on seeded modules, the two initialisers it replaced:
CORL's CQL init (``cql_ace.orthogonal_init_`` before issue 11: gain sqrt 2 on hidden
layers, 0.01 on the output layer, ensemble members drawn as ``(out, in)`` and transposed)
and DrQ-v2's (``drm_ace._orthogonal_init`` applied with ``nn.Module.apply``: Linear gain 1,
conv gain relu, zero biases). Both are copied here verbatim as the references.
"""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from integrations.common.networks import (
    EnsembleCritic,
    EnsembleLinear,
    mlp,
    orthogonal_init_,
)


def _old_cql_init(module: nn.Module, hidden_gain: float = math.sqrt(2.0), output_gain: float = 1e-2) -> nn.Module:
    layers = [m for m in module.modules() if isinstance(m, (nn.Linear, EnsembleLinear))]
    with torch.no_grad():
        for i, layer in enumerate(layers):
            gain = output_gain if i == len(layers) - 1 else hidden_gain
            if isinstance(layer, EnsembleLinear):
                for j in range(layer.ensemble_size):
                    w = torch.empty(layer.out_features, layer.in_features)
                    nn.init.orthogonal_(w, gain=gain)
                    layer.weight[j].copy_(w.T)
            else:
                nn.init.orthogonal_(layer.weight, gain=gain)
            layer.bias.zero_()
    return module


def _old_drm_init(m: nn.Module) -> None:
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        nn.init.orthogonal_(m.weight, nn.init.calculate_gain("relu"))
        if m.bias is not None:
            nn.init.zeros_(m.bias)


def _drm_like() -> nn.Module:
    """Encoder convs, a Linear -> LayerNorm -> tanh trunk and an MLP head, as in DrM."""
    return nn.Sequential(
        nn.Sequential(nn.Conv2d(3, 8, 3, stride=2), nn.ReLU(), nn.Conv2d(8, 8, 3), nn.ReLU(), nn.Flatten()),
        nn.Sequential(nn.Linear(8 * 5 * 5, 6), nn.LayerNorm(6), nn.Tanh()),
        mlp(6, 2, (7, 7)),
        nn.Linear(2, 3, bias=False),
    )


def _assert_same(a: nn.Module, b: nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb)
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


def _twins(build, seed: int) -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(seed)
    a = build()
    torch.manual_seed(seed)
    b = build()
    _assert_same(a, b)
    return a, b


@pytest.mark.parametrize("build", [
    lambda: mlp(5, 3, (16, 16)),
    lambda: EnsembleCritic(4, 2, ensemble_size=3, hidden=(8, 8)),
    lambda: nn.ModuleDict({"actor": mlp(4, 4, (8,)), "critic": EnsembleCritic(4, 2, 2, (8, 8))}),
])
def test_equals_old_cql_init(build) -> None:
    a, b = _twins(build, 3)
    torch.manual_seed(11)
    _old_cql_init(a)
    torch.manual_seed(11)
    assert orthogonal_init_(b, hidden_gain=math.sqrt(2.0), output_gain=1e-2) is b
    _assert_same(a, b)
    # and it did something: the output layer got the small gain, biases are zero
    last = [m for m in b.modules() if isinstance(m, (nn.Linear, EnsembleLinear))][-1]
    assert float(last.bias.detach().abs().sum()) == 0.0
    w = last.weight.detach()
    w = w[0].T if isinstance(last, EnsembleLinear) else w  # (out, in)
    rows = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
    assert torch.allclose(rows, 1e-4 * torch.eye(rows.shape[0]), atol=1e-7)


@pytest.mark.parametrize("build", [_drm_like, lambda: mlp(5, 3, (16, 16))])
def test_equals_old_drm_init(build) -> None:
    a, b = _twins(build, 5)
    torch.manual_seed(13)
    a.apply(_old_drm_init)
    torch.manual_seed(13)
    orthogonal_init_(b, conv_gain=nn.init.calculate_gain("relu"))
    _assert_same(a, b)
    conv = [m for m in b.modules() if isinstance(m, nn.Conv2d)]
    for m in conv:  # rows of the flattened kernel are orthogonal with gain sqrt 2
        w = m.weight.detach().flatten(1)
        assert torch.allclose(w @ w.T, 2.0 * torch.eye(w.shape[0]), atol=1e-4)


def test_other_layers_untouched_and_bad_gains() -> None:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 4), nn.LayerNorm(4))
    ln = {k: v.clone() for k, v in net[1].state_dict().items()}
    orthogonal_init_(net)
    assert all(torch.equal(v, net[1].state_dict()[k]) for k, v in ln.items())
    for kw in ({"hidden_gain": -1.0}, {"output_gain": float("nan")}, {"conv_gain": "relu"}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            orthogonal_init_(net, **kw)
