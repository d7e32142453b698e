"""Networks shared by the reference agents.

* :class:`SquashedGaussianActor`: an MLP producing a tanh-squashed Gaussian through
  :func:`ace_plug.squashed_gaussian`, so per-dimension log-probabilities are available for
  the causality-aware entropy (ACE Eq. 2).
* :class:`EnsembleCritic`: ``E`` Q-functions evaluated in one batched matmul per layer
  (:class:`EnsembleLinear`), not a Python loop over networks (E = 2 for SAC, 10 for REDQ).

Paper sizes by default (hidden 512, two hidden layers). The authors' released code
(``model/model.py`` as read, see ``docs/paper-vs-code.md``) differs in ways each class takes
as an option: activations per layer (``activation=("elu", "relu", "relu")``), separate mean
and log-std heads (``SquashedGaussianActor(separate_heads=True)``), log-std in ``[-20, 2]``
and xavier-uniform weights with zero biases (:func:`init_weights_` with ``"xavier"``).
"""

from __future__ import annotations

import contextlib
import inspect
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from ace_plug import SquashedGaussianSample, squashed_gaussian
from ace_plug.entropy import TANH_CORRECTIONS
from integrations.common.precision import full_precision

__all__ = [
    "mlp", "EnsembleLinear", "EnsembleCritic", "SquashedGaussianActor", "soft_update", "adam", "frozen",
    "orthogonal_init_", "ACTIVATIONS", "INITS", "init_weights_", "activations_for",
]

#: Weight initialisations of :func:`init_weights_` (``--init``).
INITS: tuple[str, ...] = ("default", "xavier", "orthogonal")

ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh, "silu": nn.SiLU}


def _activation(name: str) -> nn.Module:
    try:
        return ACTIVATIONS[name]()
    except KeyError:
        raise ValueError(f"unknown activation {name!r}; choose one of {sorted(ACTIVATIONS)}") from None


def activations_for(activation: str | Sequence[str], n_layers: int) -> list[str]:
    """One activation name per hidden layer: a single name (``"relu"``) is repeated, a
    comma-separated string (``"elu,relu,relu"``) or a sequence must have one per layer.

    Example:
        >>> activations_for("relu", 2), activations_for("elu,relu,relu", 3)
        (['relu', 'relu'], ['elu', 'relu', 'relu'])
    """
    if isinstance(activation, str):
        names = [a.strip() for a in activation.split(",")]
        acts = names * n_layers if len(names) == 1 else names
    else:
        acts = list(activation)
    if len(acts) != n_layers:
        raise ValueError(f"{len(acts)} activations ({','.join(acts)}) for {n_layers} hidden layers")
    for a in acts:
        if a not in ACTIVATIONS:
            raise ValueError(f"unknown activation {a!r}; choose one of {sorted(ACTIVATIONS)}")
    return acts


def mlp(in_dim: int, out_dim: int | None, hidden: Sequence[int] = (512, 512),
        activation: str | Sequence[str] = "relu") -> nn.Sequential:
    """``Linear -> act -> ... -> Linear`` with the given hidden sizes; ``activation`` one
    name for all hidden layers or one per layer (:func:`activations_for`). ``out_dim=None``
    leaves out the output layer (a trunk that ends with the last activation)."""
    layers: list[nn.Module] = []
    last = in_dim
    for h, act in zip(hidden, activations_for(activation, len(hidden)), strict=True):
        layers += [nn.Linear(last, h), _activation(act)]
        last = h
    if out_dim is not None:
        layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """``E`` independent linear layers applied at once: ``(E, B, in) -> (E, B, out)``.

    Each member is initialised exactly like ``nn.Linear(in, out)``
    (``reset_parameters``), so :func:`ace_plug.soft_reset` re-initialises it correctly.
    """

    def __init__(self, ensemble_size: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.ensemble_size, self.in_features, self.out_features = ensemble_size, in_features, out_features
        self.weight = nn.Parameter(torch.empty(ensemble_size, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(ensemble_size, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.in_features)  # nn.Linear's kaiming_uniform(a=sqrt(5)) bound
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def _init_members_(self, init: Callable[[torch.Tensor], object]) -> None:
        """Each member's ``(out, in)`` matrix drawn by ``init`` (as one ``nn.Linear``'s
        weight) and stored transposed; biases zero."""
        with torch.no_grad():
            for j in range(self.ensemble_size):
                w = torch.empty(self.out_features, self.in_features)
                init(w)
                self.weight[j].copy_(w.T)
            self.bias.zero_()

    def orthogonal_init_(self, gain: float = 1.0) -> None:
        """Orthogonal members (gain ``gain``), zero biases; used by
        :func:`ace_plug.dormancy.orthogonal_init` for the fresh networks of a reset."""
        self._init_members_(lambda w: nn.init.orthogonal_(w, gain=gain))

    def xavier_init_(self) -> None:
        """Xavier-uniform members (fan in ``in_features``, fan out ``out_features``), zero biases."""
        self._init_members_(nn.init.xavier_uniform_)

    @property
    def num_neurons(self) -> int:
        return self.ensemble_size * self.out_features

    def neuron_grad_norms(self) -> torch.Tensor | None:
        """Per-member, per-output-unit gradient norms ``(E, out)`` for
        :func:`ace_plug.gradient_dormancy` (each member is one layer of Definition 3.1)."""
        if self.weight.grad is None:
            return None
        norms: torch.Tensor = torch.linalg.vector_norm(self.weight.grad, dim=1)
        return norms

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, in)`` (shared input) or ``(E', B, in)`` -> ``(E', B, out)``; ``members``: indices
        of the members to evaluate (``E' = len(members)``), all ``E`` when None."""
        weight: torch.Tensor
        bias: torch.Tensor
        weight, bias = self.weight, self.bias
        if members is not None:
            weight, bias = weight.index_select(0, members), bias.index_select(0, members)
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(weight.shape[0], -1, -1)
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"ensemble_size={self.ensemble_size}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleCritic(nn.Module):
    """``E`` Q-networks ``Q_j(s, a)`` evaluated in one pass; returns shape ``(E, B)``, in
    float32 also under a bfloat16 autocast (``--precision bf16``, :mod:`integrations.common.precision`).

    Example:
        >>> critic = EnsembleCritic(obs_dim=3, action_dim=2, ensemble_size=4, hidden=(8, 8))
        >>> critic(torch.zeros(5, 3), torch.zeros(5, 2)).shape
        torch.Size([4, 5])
        >>> critic(torch.zeros(5, 3), torch.zeros(5, 2), members=torch.tensor([3, 0])).shape
        torch.Size([2, 5])
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        ensemble_size: int = 2,
        hidden: Sequence[int] = (512, 512),
        activation: str | Sequence[str] = "relu",
    ) -> None:
        super().__init__()
        acts = activations_for(activation, len(hidden))
        self.ensemble_size = ensemble_size
        layers: list[nn.Module] = []
        last = obs_dim + action_dim
        for h, act in zip(hidden, acts, strict=True):
            layers += [EnsembleLinear(ensemble_size, last, h), _activation(act)]
            last = h
        layers.append(EnsembleLinear(ensemble_size, last, 1))
        self.net = nn.Sequential(*layers)
        #: agents batched in a population (:mod:`integrations.common.population`): the
        #: layers then hold ``population * ensemble_size`` members, agent ``k`` owning
        #: members ``k E .. (k + 1) E - 1``, and inputs carry a leading population axis.
        self.population = 1

    def forward(self, obs: torch.Tensor, action: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """``Q_j(s, a)`` for every member, or only for ``members`` (index tensor), e.g. REDQ's
        random target subset: ``critic(s, a, members=idx)`` equals ``critic(s, a)[idx]``
        without computing the other members.

        In a population of ``P`` agents (:attr:`population` > 1) ``obs`` and ``action`` are
        ``(P, B, .)`` and the result ``(P, E, B)``: agent ``k``'s ``E`` critics see only agent
        ``k``'s batch. ``members`` is then ``(P, M)``, agent ``k``'s own indices in ``0 .. E - 1``
        (REDQ's subsets, each member drawing its own), and the result ``(P, M, B)``: only those
        ``P M`` critics are computed."""
        if self.population > 1:
            x = torch.cat([obs, action], dim=-1)  # (P, B, in)
            p, b = x.shape[0], x.shape[1]
            if p != self.population:
                raise ValueError(f"a population critic of {self.population} agents got inputs of {p}")
            if members is None:
                x = x.unsqueeze(1).expand(p, self.ensemble_size, b, x.shape[-1]).reshape(p * self.ensemble_size, b, -1)
                q: torch.Tensor = self.net(x)
                return full_precision(q.view(p, self.ensemble_size, b))
            if members.dim() != 2 or members.shape[0] != p:
                raise ValueError(f"members= of a population critic is (P, M) = ({p}, M), got {tuple(members.shape)}")
            m = members.shape[1]
            fused = (members + self.ensemble_size * torch.arange(p, device=members.device).unsqueeze(1)).reshape(-1)
            x = x.unsqueeze(1).expand(p, m, b, x.shape[-1]).reshape(p * m, b, -1)
            for layer in self.net:
                x = layer(x, fused) if isinstance(layer, EnsembleLinear) else layer(x)
            return full_precision(x.view(p, m, b))
        # full_precision: float32 out of a bf16 autocast region (--precision bf16); a no-op otherwise
        if members is None:
            q_all: torch.Tensor = self.net(torch.cat([obs, action], dim=-1))
            return full_precision(q_all.squeeze(-1))
        x = torch.cat([obs, action], dim=-1)
        for layer in self.net:
            x = layer(x, members) if isinstance(layer, EnsembleLinear) else layer(x)
        return full_precision(x.squeeze(-1))


class SquashedGaussianActor(nn.Module):
    """Gaussian MLP policy squashed by tanh into the action box ``[low, high]``.

    ``log_std`` is clamped to ``[log_std_min, log_std_max]`` (SAC practice; the authors'
    code: ``[-20, 2]``). Mean and log-std come out float32 also under a bfloat16 autocast
    (``--precision bf16``), so the sample and its log-probabilities are float32. :meth:`sample` returns :class:`ace_plug.SquashedGaussianSample`
    with per-dimension log-probabilities.

    Heads: by default one output layer of ``2 * dim A`` units whose halves are the mean and
    the log-std (``self.trunk`` is the whole MLP). With ``separate_heads=True`` (the
    authors' code) ``self.trunk`` ends at the last hidden activation and two layers
    ``mean_head`` and ``log_std_head`` of ``dim A`` units each follow. The two compute the
    same family of functions (stacking the two heads' rows gives the joint layer), but not
    the same initial network: the random draws come in another order, and a fan-out-aware
    init (xavier) sees a fan out of ``dim A`` per head instead of ``2 dim A``.

    Example:
        >>> actor = SquashedGaussianActor(3, 2, hidden=(8, 8, 8), activation="elu,relu,relu", separate_heads=True,
        ...                               log_std_min=-20.0)
        >>> [type(m).__name__ for m in actor.trunk], actor.mean_head.out_features
        (['Linear', 'ELU', 'Linear', 'ReLU', 'Linear', 'ReLU'], 2)
    """

    action_scale: torch.Tensor  # buffers (register_buffer in __init__)
    action_bias: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        action_low: np.ndarray[Any, Any] | float = -1.0,
        action_high: np.ndarray[Any, Any] | float = 1.0,
        hidden: Sequence[int] = (512, 512),
        activation: str | Sequence[str] = "relu",
        log_std_min: float = -5.0,
        log_std_max: float = 2.0,
        separate_heads: bool = False,
        tanh_correction: str = "exact",
    ) -> None:
        super().__init__()
        if tanh_correction not in TANH_CORRECTIONS:
            raise ValueError(f"tanh_correction must be one of {TANH_CORRECTIONS}, got {tanh_correction!r}")
        #: the tanh correction of the log-probs (:func:`ace_plug.squashed_gaussian_log_prob`):
        #: ``"exact"`` or ``"authors"`` (``log(scale (1 - tanh(u)^2) + 1e-6)``, the released ACE code's)
        self.tanh_correction = tanh_correction
        if not (math.isfinite(log_std_min) and math.isfinite(log_std_max) and log_std_min <= log_std_max):
            raise ValueError(f"need finite log_std_min <= log_std_max, got {log_std_min}, {log_std_max}")
        self.separate_heads = bool(separate_heads)
        if self.separate_heads:
            self.trunk = mlp(obs_dim, None, hidden, activation)
            last = hidden[-1] if len(hidden) else obs_dim
            self.mean_head = nn.Linear(last, action_dim)
            self.log_std_head = nn.Linear(last, action_dim)
        else:
            self.trunk = mlp(obs_dim, 2 * action_dim, hidden, activation)
        low = torch.tensor(np.broadcast_to(action_low, (action_dim,)), dtype=torch.get_default_dtype())
        high = torch.tensor(np.broadcast_to(action_high, (action_dim,)), dtype=torch.get_default_dtype())
        if not torch.isfinite(low).all() or not torch.isfinite(high).all():
            raise ValueError("the action space must be bounded for a tanh-squashed policy")
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.action_dim = action_dim
        #: one generator per agent of a population (:mod:`integrations.common.population`):
        #: agent ``k``'s noise comes from ``generators[k]``; None: torch's global generator.
        self.generators: list[torch.Generator] | None = None

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.separate_heads:
            h = self.trunk(obs)
            mean, log_std = self.mean_head(h), self.log_std_head(h)
        else:
            mean, log_std = self.trunk(obs).chunk(2, dim=-1)
        # full_precision: the Gaussian, its sample and log-probs in float32 under a bf16 autocast
        # (--precision bf16); a no-op otherwise
        return full_precision(mean), full_precision(log_std).clamp(self.log_std_min, self.log_std_max)

    def draw_noise(self, shape: Sequence[int], like: torch.Tensor) -> torch.Tensor:
        """The standard normal draw ``eps`` of a sample of ``shape`` (dtype and device of
        ``like``): from torch's global generator, or in a population (``(P, ..., A)``) agent
        ``k``'s slice from ``generators[k]``. :meth:`sample` draws through it, so code that
        samples by hand (:mod:`integrations.common.analytic`) consumes the streams identically."""
        if self.generators is None:
            return torch.randn(tuple(shape), dtype=like.dtype, device=like.device)
        return torch.stack([torch.randn(tuple(shape[1:]), dtype=like.dtype, device=like.device, generator=g)
                            for g in self.generators])

    def sample(self, obs: torch.Tensor, deterministic: bool = False) -> SquashedGaussianSample:
        mean, log_std = self(obs)
        noise = None if deterministic else self.draw_noise(mean.shape, mean)
        return squashed_gaussian(mean, log_std, self.action_scale, self.action_bias, deterministic=deterministic,
                                 noise=noise, tanh_correction=self.tanh_correction)


def orthogonal_init_(
    module: nn.Module,
    *,
    hidden_gain: float = 1.0,
    output_gain: float | None = None,
    conv_gain: float | None = None,
) -> nn.Module:
    """Orthogonal weights and zero biases for every layer of ``module`` (in place; returns it).

    The one orthogonal initialiser of the reference agents (Saxe et al. 2014, as used by
    CORL's CQL and DrQ-v2 / DrM):

    * ``nn.Linear`` and each member of :class:`EnsembleLinear` (its stored ``(in, out)``
      matrix is drawn as the ``(out, in)`` one and transposed): gain ``hidden_gain``, except
      the last of them in ``module.modules()`` order, which gets ``output_gain``
      (None: ``hidden_gain``);
    * ``nn.Conv2d``: gain ``conv_gain`` (None: ``hidden_gain``);
    * biases: zero.

    Layers are drawn in ``module.modules()`` order, so the random stream is consumed as
    by ``module.apply`` of a per-layer initialiser. CORL's CQL is
    ``orthogonal_init_(net, hidden_gain=math.sqrt(2), output_gain=0.01)``; DrQ-v2's is
    ``orthogonal_init_(net, conv_gain=nn.init.calculate_gain("relu"))`` (gain 1 elsewhere).

    Example:
        >>> net = orthogonal_init_(nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2)),
        ...                        hidden_gain=math.sqrt(2.0), output_gain=0.01)
        >>> w = net[0].weight.detach()
        >>> torch.allclose(w.T @ w, 2.0 * torch.eye(3), atol=1e-5), float(net[2].bias.detach().abs().sum())
        (True, 0.0)
    """
    gains = {"hidden_gain": hidden_gain, "output_gain": output_gain, "conv_gain": conv_gain}
    for name, gain in gains.items():
        if gain is not None and not (isinstance(gain, (int, float)) and math.isfinite(gain) and gain >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {gain!r}")
    out_gain = hidden_gain if output_gain is None else output_gain
    c_gain = hidden_gain if conv_gain is None else conv_gain
    layers = [m for m in module.modules() if isinstance(m, (nn.Linear, EnsembleLinear, nn.Conv2d))]
    dense = [m for m in layers if not isinstance(m, nn.Conv2d)]
    last = dense[-1] if dense else None
    with torch.no_grad():
        for layer in layers:
            if isinstance(layer, nn.Conv2d):
                nn.init.orthogonal_(layer.weight, gain=c_gain)
            elif isinstance(layer, EnsembleLinear):
                layer.orthogonal_init_(out_gain if layer is last else hidden_gain)
            else:
                nn.init.orthogonal_(layer.weight, gain=out_gain if layer is last else hidden_gain)
            if layer.bias is not None:
                layer.bias.zero_()
    return module


def init_weights_(module: nn.Module, scheme: str = "default") -> nn.Module:
    """Initialise every ``nn.Linear`` and :class:`EnsembleLinear` of ``module`` in place
    (in ``module.modules()`` order; returns it) by ``scheme``:

    * ``"default"``: nothing (PyTorch's ``nn.Linear`` init from the constructor stays);
    * ``"xavier"``: xavier-uniform weights, zero biases (the authors' released code,
      ``model/model.py`` ``weights_init_``: ``xavier_uniform_(gain=1)``, bias 0);
    * ``"orthogonal"``: orthogonal weights with gain 1, zero biases.

    An ensemble member is drawn as one ``nn.Linear(in, out)`` weight would be.

    Example:
        >>> net = init_weights_(nn.Sequential(nn.Linear(4, 6), nn.ReLU(), nn.Linear(6, 2)), "xavier")
        >>> bound = math.sqrt(6 / (4 + 6))
        >>> w, b = net[0].weight.detach(), net[0].bias.detach()
        >>> bool(w.abs().max() <= bound), float(b.abs().sum())
        (True, 0.0)
    """
    if scheme not in INITS:
        raise ValueError(f"unknown init {scheme!r}; choose one of {INITS}")
    if scheme == "default":
        return module
    with torch.no_grad():
        for layer in module.modules():
            if isinstance(layer, EnsembleLinear):
                if scheme == "xavier":
                    layer.xavier_init_()
                else:
                    layer.orthogonal_init_(1.0)
            elif isinstance(layer, nn.Linear):
                if scheme == "xavier":
                    nn.init.xavier_uniform_(layer.weight)
                else:
                    nn.init.orthogonal_(layer.weight, gain=1.0)
                if layer.bias is not None:
                    layer.bias.zero_()
    return module


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging ``target <- (1 - tau) target + tau source`` (in place)."""
    tgt: list[torch.Tensor] = list(target.parameters())
    src: list[torch.Tensor] = list(source.parameters())
    torch._foreach_lerp_(tgt, src, tau)


_ADAM_HAS_FUSED = "fused" in inspect.signature(torch.optim.Adam).parameters


def adam(params: Iterable[torch.Tensor], lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam`` with the fused kernel where torch has it for the parameters'
    device (CPU from torch 2.4, CUDA): one kernel per step instead of a Python loop over
    tensors, about 1.2-1.4x faster SAC updates on a CPU. Same update rule and state."""
    params = list(params)
    if _ADAM_HAS_FUSED and params and all(p.is_floating_point() for p in params):
        try:
            return torch.optim.Adam(params, lr=lr, fused=True)
        except (RuntimeError, ValueError):  # a torch without fused Adam for this device
            pass
    return torch.optim.Adam(params, lr=lr)


@contextlib.contextmanager
def frozen(module: nn.Module) -> Iterator[nn.Module]:
    """Build a graph through ``module`` without gradients for its parameters.

    The actor loss ``alpha * log pi - Q(s, pi(s))`` needs gradients through the critic to
    the action, not to the critic's weights; freezing them skips that work (about a tenth
    of a SAC update). Parameters frozen before are left frozen.
    """
    trainable = [p for p in module.parameters() if p.requires_grad]
    for p in trainable:
        p.requires_grad_(False)
    try:
        yield module
    finally:
        for p in trainable:
            p.requires_grad_(True)
