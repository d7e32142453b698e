"""Gradient dormancy and the dormancy-guided soft reset (ACE paper, Section 3.3).

* **Definition 3.1 (gradient-dormant neuron).** For a layer ``l`` with ``N^l`` neurons,
  let ``n_i`` be the L2 norm of the gradient of neuron ``i``'s weights (row ``i`` of the
  weight gradient: an output unit of ``nn.Linear``, an output channel of ``nn.Conv*``).
  Neuron ``i`` is gradient-dormant when ``n_i / mean_k n_k <= tau``.
* **Definition 3.2 (tau-dormancy degree).** ``alpha_tau`` is the number of dormant neurons
  over all layers divided by the number of neurons over all layers.
* **Eq. 4 (soft reset).** ``theta <- (1 - eta) theta + eta phi``, ``phi`` a freshly
  initialised copy of the network, ``eta = clip(alpha_tau, 0, eta_max)``; the optimiser's
  state of the reset parameters is cleared (Algorithm 1, "Reset mechanism").

The functions work on any ``torch.nn.Module`` in the style of ``torch.nn.utils``.

**When to call them (one rule for all).** Dormancy is read from the gradients the
network holds in ``.grad``. Call :meth:`DormancyGuidedReset.step` (and
:func:`soft_reset` with ``eta=None``, :func:`gradient_dormancy`) once per update, after
the policy's ``loss.backward()`` and ``optimizer.step()``, before the next
``optimizer.zero_grad()``: ``optimizer.step()`` leaves ``.grad`` in place, so the
measured gradients are those of this update, and a reset then clears the optimiser state
that ``step()`` has just written. This is what the reference agents in ``integrations/`` do::

    actor_opt.zero_grad()
    actor_loss.backward()
    actor_opt.step()
    reset.step()            # reads the actor's .grad; soft resets when due (Eq. 4)

If no layer holds a gradient when the dormancy is needed (``.grad is None`` everywhere,
e.g. ``zero_grad()`` ran first), a ``RuntimeError`` says so; nothing is reset.
Gradients that are all exactly zero count every neuron dormant, as Definition 3.1 reads
them (:func:`gradient_dormancy` returns 1.0). A reset does not take such a reading on
trust: when *every* gradient of the network, biases included, is exactly zero, what
``zero_grad(set_to_none=False)`` leaves, :func:`soft_reset` with ``eta=None`` and
:meth:`DormancyGuidedReset.step` raise a ``RuntimeError`` instead of a maximal reset. A
network that is really dead still resets: its weight gradients are zero but the output
layer's bias gradient is not (or pass ``eta=`` explicitly).

Custom layers (for example a batched ensemble of linear layers) take part by defining
``neuron_grad_norms()``, returning the per-neuron gradient norms as a tensor of shape
``(groups, neurons)`` (each row is one layer of Definition 3.1, e.g. one ensemble member)
or None when there is no gradient, and ``num_neurons`` (an int).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import torch
from torch import nn

from ace_plug.presets import ACE_PRESETS  # the one table of the authors' values

__all__ = [
    "activation_dormant_ratio",
    "gradient_dormancy",
    "gradient_dormancy_by_layer",
    "dormant_neuron_counts",
    "fresh_init",
    "orthogonal_init",
    "TARGET_INITS",
    "soft_reset",
    "check_eta_range",
    "ResetGroup",
    "ResetEvent",
    "DormancyGuidedReset",
]

#: Layer types whose weight rows are neurons in Definition 3.1.
_CONV_TYPES = (nn.Conv1d, nn.Conv2d, nn.Conv3d)
_TRANSPOSED_CONV_TYPES = (nn.ConvTranspose1d, nn.ConvTranspose2d, nn.ConvTranspose3d)


def _neuron_layers(module: nn.Module) -> Iterator[tuple[str, nn.Module]]:
    """``(name, layer)`` for every ``Linear``/``Conv*`` layer with a trainable weight."""
    for name, layer in module.named_modules():
        if callable(getattr(layer, "neuron_grad_norms", None)):
            yield (name or type(layer).__name__), layer
        elif isinstance(layer, (nn.Linear, *_CONV_TYPES, *_TRANSPOSED_CONV_TYPES)):
            weight = getattr(layer, "weight", None)
            if isinstance(weight, torch.Tensor) and weight.requires_grad:
                yield (name or type(layer).__name__), layer


def _neuron_grad_norms(layer: nn.Module) -> torch.Tensor | None:
    """L2 norms of the neurons' weight gradients, shape ``(groups, neurons)``, or None."""
    custom = getattr(layer, "neuron_grad_norms", None)
    if callable(custom):
        norms = cast("torch.Tensor | None", custom())
        return None if norms is None else norms.float().reshape(-1, norms.shape[-1])
    grad = cast(torch.Tensor, layer.weight).grad
    if grad is None:
        return None
    if isinstance(layer, _TRANSPOSED_CONV_TYPES):
        # ConvTranspose weights are (in, out / groups, *kernel): neurons are output channels.
        groups = layer.groups
        g = grad.reshape(groups, grad.shape[0] // groups, grad.shape[1], -1)
        g = g.permute(0, 2, 1, 3).reshape(groups * grad.shape[1], -1)
    else:
        g = grad.reshape(grad.shape[0], -1)
    out: torch.Tensor = torch.linalg.vector_norm(g.float(), dim=1)  # torch.linalg is untyped
    return out.unsqueeze(0)


def dormant_neuron_counts(module: nn.Module, tau: float = 0.025, *, strict: bool = False) -> dict[str, tuple[int, int]]:
    """``{layer name: (dormant neurons, neurons)}`` under Definition 3.1.

    A neuron is dormant when its ratio ``||grad W_i|| / mean_k ||grad W_k||`` is ``<= tau``
    (Definition 3.1), or ``< tau`` with ``strict=True`` (the authors' released code,
    ``model/dormant_utils.py`` ``cal_dormant_grad``: ``grad_norm < avg_grad_norm * percentage``).
    The two differ only for a ratio exactly equal to ``tau`` (e.g. ``tau=0``: with
    ``strict`` no neuron is dormant, without it every neuron with a zero gradient is).

    A layer whose trainable weight has no gradient (``.grad is None``, e.g. it was not
    used in the forward pass) or whose gradients are all zero counts all its neurons
    dormant: its mean gradient norm is 0 and every ratio is taken as 0. Layers with a
    frozen weight (``requires_grad=False``) are left out.

    Raises:
        ValueError: if ``tau`` is negative or the module has no Linear/Conv layer.
        RuntimeError: if no layer has a gradient (call it after ``backward()``).
    """
    if not tau >= 0.0:
        raise ValueError(f"tau must be >= 0, got {tau}")
    counts: dict[str, tuple[int, int]] = {}
    measured: list[tuple[str, int, torch.Tensor]] = []  # (name, neurons, [dormant, non-finite]) per layer
    for name, layer in _neuron_layers(module):
        norms = _neuron_grad_norms(layer)
        n_neurons = _num_neurons(layer)
        counts[name] = (n_neurons, n_neurons)  # no gradient: all dormant; replaced below when measured
        if norms is None:
            continue
        mean = norms.mean(dim=1, keepdim=True)  # one mean per layer (per ensemble member)
        # a zero mean (all gradients zero) makes every neuron of that layer dormant
        ratio = torch.where(mean > 0, norms / mean.clamp_min(torch.finfo(norms.dtype).tiny), torch.zeros_like(norms))
        dormant = (ratio < tau) if strict else (ratio <= tau)
        stats = torch.stack([dormant.sum(), (~torch.isfinite(mean)).sum()])
        measured.append((name, n_neurons, stats))
    any_grad = bool(measured)
    if measured:  # one host sync for all layers
        device = measured[0][2].device
        values = torch.stack([stats.to(device) for _, _, stats in measured]).tolist()
        for (name, n_neurons, _), (dormant, non_finite) in zip(measured, values, strict=True):
            if non_finite:
                raise ValueError(f"layer {name!r} has non-finite gradients; dormancy is undefined")
            counts[name] = (int(dormant), n_neurons)
    if not counts:
        raise ValueError(
            f"{type(module).__name__} has no trainable nn.Linear or nn.Conv* layer to "
            "measure gradient dormancy on"
        )
    if not any_grad:
        raise RuntimeError(
            f"no layer of {type(module).__name__} has a gradient (every .grad is None): measure "
            "gradient dormancy after loss.backward() and optimizer.step(), before the next "
            "optimizer.zero_grad()"
        )
    return counts


def _cleared_gradients(module: nn.Module) -> bool:
    """Whether every gradient ``module`` holds is exactly zero (biases and all other
    parameters included): what ``optimizer.zero_grad(set_to_none=False)`` leaves, never what
    a backward pass through a network gives (a dead network's output bias still has a
    gradient)."""
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    return bool(grads) and not any(bool(g.any()) for g in grads)


def _refuse_cleared(module: nn.Module, where: str) -> None:
    """The error of a reset read from gradients that were zeroed (see the module docstring)."""
    if _cleared_gradients(module):
        raise RuntimeError(
            f"{where}: every gradient of {type(module).__name__} is exactly zero, as "
            "optimizer.zero_grad(set_to_none=False) leaves them, so every neuron would count as dormant "
            "and the reset would be maximal; read the dormancy after loss.backward() and optimizer.step(), "
            "before the next zero_grad() (or pass eta= to soft_reset explicitly); nothing was reset"
        )


def _num_neurons(layer: nn.Module) -> int:
    if callable(getattr(layer, "neuron_grad_norms", None)):
        return int(cast(Any, layer).num_neurons)
    weight = cast(torch.Tensor, layer.weight)
    if isinstance(layer, _TRANSPOSED_CONV_TYPES):
        return int(weight.shape[1] * layer.groups)
    return int(weight.shape[0])


def gradient_dormancy_by_layer(module: nn.Module, tau: float = 0.025, *, strict: bool = False) -> dict[str, float]:
    """Fraction of gradient-dormant neurons of each layer (Definition 3.1).

    Args:
        module: any module; every ``nn.Linear``/``nn.Conv*`` layer in it is measured.
        tau: dormancy threshold on ``||grad W_i|| / mean_k ||grad W_k||`` (paper: 0.025).
        strict: ``ratio < tau`` (the authors' code) instead of ``<= tau`` (Definition 3.1).

    Returns:
        ``{qualified layer name: fraction in [0, 1]}``.

    Example:
        >>> import torch
        >>> net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
        >>> net(torch.randn(8, 3)).sum().backward()
        >>> sorted(gradient_dormancy_by_layer(net))
        ['0', '2']
    """
    return {name: d / n for name, (d, n) in dormant_neuron_counts(module, tau, strict=strict).items()}


def gradient_dormancy(module: nn.Module, tau: float = 0.025, *, strict: bool = False) -> float:
    """The tau-dormancy degree ``alpha_tau`` of a network (Definition 3.2).

    Dormant neurons over all ``Linear``/``Conv*`` layers divided by all their neurons
    (a neuron-weighted average, not the mean of per-layer fractions). Call it after
    ``loss.backward()`` (and ``optimizer.step()``, which leaves ``.grad`` in place),
    before the next ``optimizer.zero_grad()``: see the module docstring.

    Args:
        module: the network whose current ``.grad`` are inspected.
        tau: dormancy threshold (paper Table: 0.025; the authors' code: 0.05).
        strict: ``ratio < tau`` (the authors' code) instead of ``<= tau`` (Definition 3.1).

    Returns:
        A float in ``[0, 1]``.

    Raises:
        RuntimeError: if the module holds no gradients (every ``.grad`` is None).

    Example:
        >>> import torch
        >>> layer = torch.nn.Linear(2, 4)
        >>> layer.weight.grad = torch.tensor([[1.0, 0], [1.0, 0], [1.0, 0], [0.0, 0]])
        >>> gradient_dormancy(layer)  # row 4 has norm 0 <= 0.025 * mean
        0.25
    """
    counts = dormant_neuron_counts(module, tau, strict=strict)
    dormant = sum(d for d, _ in counts.values())
    total = sum(n for _, n in counts.values())
    return dormant / total


def activation_dormant_ratio(
    module_or_activations: nn.Module | Sequence[torch.Tensor],
    inputs: torch.Tensor | None = None,
    tau: float = 0.025,
) -> float:
    """DrM's (activation) dormant ratio ``beta`` of a network on a batch.

    The definition DrM (Xu et al. 2023, Eq. 1; after Sokar et al. 2023, Definition 3.1)
    uses, as its released code computes it: for each layer ``l`` with outputs ``h^l``
    on a batch, neuron ``i`` scores ``s_i = mean_x |h_i^l(x)|``; it is dormant when
    ``s_i < tau * mean_k s_k`` (strictly below ``tau`` times the layer's mean score). The
    ratio is the number of dormant neurons over all layers divided by all their neurons.
    A layer whose outputs are all exactly zero (mean score 0) counts every neuron dormant.

    This is the measure DrM's own variant uses; ACE replaces it by the *gradient*
    dormancy degree (:func:`gradient_dormancy`, Definition 3.2), since activation
    dormancy stays near zero on state inputs (ACE paper, Figure 24).

    Args:
        module_or_activations: a module, whose ``nn.Linear`` layers' outputs are recorded
            (with forward hooks, under ``torch.no_grad``) on ``inputs`` - the layers DrM
            measures, their pre-activation outputs; or a sequence of activation tensors,
            one per layer, each ``(batch, ...)`` (dim 0 is the batch, every other element
            is a neuron), with ``inputs=None``.
        inputs: the batch fed to the module (only with a module).
        tau: the threshold (DrM: 0.025).

    Returns:
        A float in ``[0, 1]``.

    Raises:
        ValueError: ``tau`` negative or not finite; a module without ``nn.Linear`` layer
            or no activations; an activation without a batch dimension, with an empty
            batch or with non-finite values; ``inputs`` missing for a module or given
            with activations.
        TypeError: ``module_or_activations`` neither a module nor a sequence of tensors.

    Example:
        >>> import torch
        >>> h = torch.tensor([[1.0, 2.0, 0.0, 5.0], [3.0, 4.0, 0.04, 5.0]])  # scores 2, 3, 0.02, 5
        >>> activation_dormant_ratio([h])   # 0.02 < 0.025 * 2.505: one of 4 neurons
        0.25
    """
    if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau >= 0):
        raise ValueError(f"tau must be a finite number >= 0, got {tau!r}")
    if isinstance(module_or_activations, nn.Module):
        if inputs is None:
            raise ValueError("inputs is required with a module: the batch its layers' outputs are measured on")
        layers = [m for m in module_or_activations.modules() if isinstance(m, nn.Linear)]
        if not layers:
            raise ValueError(f"{type(module_or_activations).__name__} has no nn.Linear layer to measure")
        outputs: list[torch.Tensor] = []
        handles = [m.register_forward_hook(lambda _m, _i, out: outputs.append(out)) for m in layers]
        try:
            with torch.no_grad():
                module_or_activations(inputs)
        finally:
            for handle in handles:
                handle.remove()
    elif isinstance(module_or_activations, Sequence) and not isinstance(module_or_activations, (str, bytes)):
        if inputs is not None:
            raise ValueError("inputs is only used with a module; pass activations alone")
        outputs = list(module_or_activations)
        if not outputs or not all(isinstance(h, torch.Tensor) for h in outputs):
            raise (ValueError if not outputs else TypeError)(
                "module_or_activations must be a module or a non-empty sequence of activation tensors"
            )
    else:
        raise TypeError(
            f"module_or_activations must be an nn.Module or a sequence of tensors, got "
            f"{type(module_or_activations).__name__}"
        )
    counts: list[torch.Tensor] = []  # per layer: (dormant neurons, non-finite mean); one host sync at the end
    total = 0
    for i, out in enumerate(outputs):
        if out.dim() < 1 or out.shape[0] == 0:
            raise ValueError(f"activation {i} has shape {tuple(out.shape)}: it needs a non-empty batch dimension 0")
        score = out.detach().abs().mean(0).flatten()
        layer_mean = score.mean()
        # a dead layer (mean 0) has every neuron dormant; otherwise strictly below tau * mean
        is_dormant = torch.where(layer_mean > 0, score < tau * layer_mean, torch.ones_like(score, dtype=torch.bool))
        counts.append(torch.stack([is_dormant.sum(), (~torch.isfinite(layer_mean)).long()]))
        total += score.numel()
    if total == 0:
        raise ValueError("the activations have no neurons")
    per_layer = torch.stack([c.to(counts[0].device) for c in counts]).tolist()
    bad = [i for i, (_, non_finite) in enumerate(per_layer) if non_finite]
    if bad:
        raise ValueError(f"activation {bad[0]} has non-finite values; the dormant ratio is undefined")
    return float(sum(d for d, _ in per_layer) / total)


def _resolve_seed(generator: torch.Generator | int | None) -> int | None:
    if generator is None:
        return None
    if isinstance(generator, torch.Generator):
        return int(torch.randint(0, 2**62, (1,), generator=generator).item())
    if isinstance(generator, bool) or not isinstance(generator, int):
        raise TypeError(f"generator must be a torch.Generator, an int seed or None, got {generator!r}")
    return int(generator)


def _model_devices(model: nn.Module) -> list[torch.device]:
    return sorted({p.device for p in model.parameters() if p.device.type != "cpu"}, key=str)


def fresh_init(
    model: nn.Module,
    init_fn: Callable[[nn.Module], None] | None = None,
    generator: torch.Generator | int | None = None,
) -> nn.Module:
    """A freshly initialised copy ``phi`` of ``model`` (the initializer of Eq. 4).

    The copy is ``copy.deepcopy(model)`` re-initialised by each submodule's own
    ``reset_parameters()`` (visited in ``modules()`` order, the order a constructor
    initialises them) or, when given, by ``phi.apply(init_fn)``. Parameters that no
    initialiser touches keep the model's values.

    Args:
        model: the network to copy; it is not modified.
        init_fn: optional per-module initialiser, applied with ``nn.Module.apply``.
        generator: a ``torch.Generator`` (a seed is drawn from it) or an int seed: the
            initialisation then runs under that seed without touching the global RNG.
            ``None`` uses (and advances) the global RNG like a constructor does.

    Example:
        >>> import torch
        >>> torch.manual_seed(7); reference = torch.nn.Linear(3, 2)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> phi = fresh_init(torch.nn.Linear(3, 2), generator=7)
        >>> torch.equal(phi.weight, reference.weight)
        True
    """
    phi = copy.deepcopy(model)
    with torch.no_grad():  # a copy of a strided view (e.g. a population member's slice) keeps its strides:
        for p in phi.parameters():  # make it contiguous, so an initialiser draws in a constructor's order
            if not p.is_contiguous():
                p.data = p.data.contiguous()
    seed = _resolve_seed(generator)

    def _init() -> None:
        with torch.no_grad():
            if init_fn is not None:
                phi.apply(init_fn)
            else:
                for sub in phi.modules():
                    reset = getattr(sub, "reset_parameters", None)
                    if callable(reset):
                        reset()

    if seed is None:
        _init()
    else:
        devices = _model_devices(phi)
        with torch.random.fork_rng(devices=devices, device_type=devices[0].type if devices else "cuda"):
            torch.manual_seed(seed)
            _init()
    return phi


def orthogonal_init(module: nn.Module, gain: float = 1.0) -> None:
    """A per-module initialiser for :func:`fresh_init` / :func:`soft_reset` (``init_fn``):
    orthogonal weights with gain ``gain`` and zero biases, as the authors' released code
    draws the fresh network of its reset (``model/dormant_utils.py`` ``weight_init``,
    applied with ``net.apply``: ``nn.init.orthogonal_(m.weight)``, bias 0, on every
    ``nn.Linear``).

    ``nn.Linear`` and ``nn.Conv*`` layers are handled here; a custom layer takes part by
    defining ``orthogonal_init_(gain)`` (e.g. a batched ensemble of linear layers that
    draws each member as one ``nn.Linear``); any other module is left alone (its
    parameters are then not re-initialised, hence not blended, by a soft reset).

    Example:
        >>> layer = nn.Linear(3, 4)
        >>> orthogonal_init(layer)
        >>> w = layer.weight.detach()
        >>> torch.allclose(w.T @ w, torch.eye(3), atol=1e-5), float(layer.bias.detach().abs().sum())
        (True, 0.0)
    """
    if not (isinstance(gain, (int, float)) and math.isfinite(gain) and gain >= 0):
        raise ValueError(f"gain must be a finite number >= 0, got {gain!r}")
    custom = getattr(module, "orthogonal_init_", None)
    if callable(custom):
        custom(gain)
        return
    if isinstance(module, (nn.Linear, *_CONV_TYPES, *_TRANSPOSED_CONV_TYPES)):
        with torch.no_grad():
            nn.init.orthogonal_(module.weight, gain=gain)
            if module.bias is not None:
                module.bias.zero_()


#: How :func:`soft_reset` draws the fresh network a target is blended toward: ``"shared"``
#: the online model's ``phi`` (the paper's reading of Eq. 4), ``"own"`` a fresh init of the
#: target's own (the authors' released code perturbs the target critic with its own random
#: network: ``perturb(self.critic_target, ...)`` draws a new one).
TARGET_INITS: tuple[str, ...] = ("shared", "own")


def check_eta_range(eta_min: float, eta_max: float, where: str = "") -> None:
    """The one check of the clip of a reset's factor, ``0 <= eta_min <= eta_max <= 1``
    (Eq. 4: ``eta = clip(alpha_tau, eta_min, eta_max)``), for :func:`soft_reset`,
    :class:`DormancyGuidedReset` and :class:`~ace_plug.ACESettings`.

    Raises:
        ValueError: naming ``where`` and both values (NaN fails too).
    """
    if not 0.0 <= eta_min <= eta_max <= 1.0:
        raise ValueError(f"{where + ' ' if where else ''}needs 0 <= eta_min <= eta_max <= 1, "
                         f"got eta_min={eta_min}, eta_max={eta_max}")


def _check_eta(eta: float, name: str = "eta") -> float:
    eta = float(eta)
    if not (0.0 <= eta <= 1.0) or math.isnan(eta):
        raise ValueError(f"{name} must lie in [0, 1], got {eta}")
    return eta


def _reinitialised_names(model: nn.Module, phi: nn.Module) -> list[str]:
    """Names of the parameters that the initialiser changed: ``phi_p != theta_p`` (online model).

    Decided once, on the online model, so that the model and its targets blend exactly the
    same parameters: a free parameter that no initialiser touches has ``phi_p == theta_p``
    and is left alone everywhere, even in a target whose copy of it lags behind.
    """
    phi_params = dict(phi.named_parameters())
    return [name for name, p in model.named_parameters() if not torch.equal(phi_params[name].detach(), p.detach())]


def _check_like_model(dst: nn.Module, model: nn.Module, what: str) -> None:
    """A target must have the model's parameter names and shapes."""
    dst_params = dict(dst.named_parameters())
    model_params = dict(model.named_parameters())
    if dst_params.keys() != model_params.keys():
        raise ValueError(
            f"{what} does not have the model's parameters: "
            f"{sorted(set(dst_params) ^ set(model_params))[:5]} differ"
        )
    for name, p in dst_params.items():
        q = model_params[name]
        if p.shape != q.shape:
            raise ValueError(
                f"{what}: parameter {name!r} has shape {tuple(p.shape)}, model has {tuple(q.shape)}"
            )


def _blend_(dst: nn.Module, phi: nn.Module, eta: float, names: Sequence[str]) -> None:
    """In place ``p <- (1 - eta) p + eta phi_p`` for the parameters ``names`` (Eq. 4)."""
    dst_params = dict(dst.named_parameters())
    phi_params = dict(phi.named_parameters())
    with torch.no_grad():
        for name in names:
            p = dst_params[name]
            fresh = phi_params[name].detach().to(device=p.device, dtype=p.dtype)
            p.mul_(1.0 - eta).add_(fresh, alpha=eta)


TargetsLike = nn.Module | Sequence[nn.Module] | None


def _as_targets(targets: TargetsLike, where: str = "targets") -> list[nn.Module]:
    """``targets`` as a list: one ``nn.Module`` is one target network; None is no target.

    A module is always *one* target (also an ``nn.Sequential`` or ``nn.ModuleList``, which
    are iterable): pass a list or tuple for several.
    """
    if targets is None:
        return []
    if isinstance(targets, nn.Module):
        return [targets]
    if isinstance(targets, (str, bytes)) or not isinstance(targets, Iterable):
        raise TypeError(
            f"{where} must be an nn.Module or a list of nn.Module, got {type(targets).__name__}"
        )
    out = list(targets)
    for i, t in enumerate(out):
        if not isinstance(t, nn.Module):
            raise TypeError(f"{where}[{i}] must be an nn.Module, got {type(t).__name__}")
    return out


def _clear_optimizer_state(optim: torch.optim.Optimizer, params: Iterable[torch.Tensor]) -> int:
    cleared = 0
    for p in params:
        if p in optim.state:
            del optim.state[p]
            cleared += 1
    return cleared


def soft_reset(
    model: nn.Module,
    optim: torch.optim.Optimizer | None = None,
    eta: float | None = None,
    *,
    tau: float = 0.025,
    eta_max: float = 0.8,
    eta_min: float = 0.0,
    init_fn: Callable[[nn.Module], None] | None = None,
    generator: torch.Generator | int | None = None,
    targets: TargetsLike = (),
    target_init: str = "shared",
    strict: bool = False,
) -> float:
    """Soft reset ``theta <- (1 - eta) theta + eta phi`` (Eq. 4), in place.

    ``phi`` is a freshly initialised copy of ``model`` (:func:`fresh_init`). When ``eta``
    is None it is the gradient dormancy degree of the model's current gradients clipped to
    ``[eta_min, eta_max]`` (Section 3.3: ``eta = clip(alpha_tau, 0, eta_max)``; the
    authors' code floors it at 0.1): call it then after ``loss.backward()`` and
    ``optimizer.step()``, before the next ``optimizer.zero_grad()`` (a ``RuntimeError``
    if no gradient is held; see the module docstring).

    Which parameters are re-initialised is decided once, by comparing ``phi`` with the
    online ``model``; exactly those are blended, in the model and in every target.
    Parameters that the initialiser does not touch (for instance a free ``nn.Parameter``
    such as a learned ``log_std`` of a custom module without ``reset_parameters``) are
    left alone in the model *and* in the targets, whatever value the target holds;
    buffers (e.g. BatchNorm statistics) are never changed.

    Args:
        model: the network to perturb.
        optim: optimiser whose state (e.g. Adam moments) is cleared for the model's
            parameters only; other parameters in the same optimiser keep their state.
        eta: reset factor in ``[0, 1]``; None to compute it from the gradients.
        tau: dormancy threshold used when ``eta`` is None.
        eta_max: upper clip of the computed eta (paper: 0.8).
        eta_min: lower clip of the computed eta (authors' code: 0.1).
        init_fn: optional initialiser applied with ``phi.apply(init_fn)`` instead of each
            submodule's ``reset_parameters()``.
        generator: ``torch.Generator`` or int seed making ``phi`` reproducible.
        targets: a target network, or a list of them, with the model's parameter names
            and shapes, blended with the same eta toward ``phi`` or toward a fresh init of
            their own (``target_init``). One ``nn.Module`` is one target (also an
            ``nn.Sequential``); None or ``()``: none.
        target_init: ``"shared"`` (default, the paper's reading): the targets move toward
            the model's ``phi``; ``"own"`` (the authors' code): each target moves toward a
            fresh init of its own, ``fresh_init(target, init_fn)`` drawn after ``phi``
            (with a ``torch.Generator``, one seed drawn from it per network, in the order
            model, targets; with an int seed ``s``, ``phi`` under ``s`` as with
            ``"shared"`` and the targets' seeds drawn from ``torch.Generator().manual_seed(s)``;
            with None, the global RNG). The parameters blended are still those the
            initialiser changes on the online model.
        strict: with ``eta=None``, count a neuron dormant when its ratio is ``< tau``
            (the authors' code) instead of ``<= tau``.

    Returns:
        The eta used.

    Raises:
        ValueError: for an eta outside ``[0, 1]``, bad clip bounds, or a target whose
            parameters do not match the model's.
        TypeError: if ``targets`` is neither a module nor a list of modules.
        RuntimeError: ``eta=None`` and the model holds no gradient, or only gradients that
            are all exactly zero (``zero_grad(set_to_none=False)`` ran first: a reset from
            them would be maximal; see the module docstring).

    Example:
        >>> import torch
        >>> net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
        >>> opt = torch.optim.Adam(net.parameters())
        >>> net(torch.randn(16, 4)).pow(2).mean().backward(); opt.step()
        >>> eta = soft_reset(net, opt)          # eta from the current gradients
        >>> 0.0 <= eta <= 0.8 and len(opt.state) == 0
        True
        >>> soft_reset(net, opt, eta=0.5, generator=0)
        0.5
    """
    if eta is None:
        check_eta_range(eta_min, eta_max, "soft_reset")
        dormancy = gradient_dormancy(model, tau, strict=strict)
        if dormancy == 1.0:
            _refuse_cleared(model, "soft_reset(eta=None)")
        eta = min(max(dormancy, eta_min), eta_max)
    eta = _check_eta(eta)
    if target_init not in TARGET_INITS:
        raise ValueError(f"target_init must be one of {TARGET_INITS}, got {target_init!r}")
    target_list = _as_targets(targets)
    for i, target in enumerate(target_list):  # check all before changing any
        if target is model:
            raise ValueError("targets must not contain the model itself")
        _check_like_model(target, model, what=f"targets[{i}]")
    phi = fresh_init(model, init_fn=init_fn, generator=generator)
    names = _reinitialised_names(model, phi)  # decided on the online model, before it moves
    if target_init == "own" and target_list:
        # the targets' own seeds: the same generator advanced, or a generator of the int seed
        target_gen = torch.Generator().manual_seed(generator) if isinstance(generator, int) else generator
        for target in target_list:
            _blend_(target, fresh_init(target, init_fn=init_fn, generator=target_gen), eta, names)
    else:
        for target in target_list:
            _blend_(target, phi, eta, names)
    _blend_(model, phi, eta, names)
    if optim is not None:
        _clear_optimizer_state(optim, model.parameters())
    return eta


def first_due_update(interval: int, start: int, *, zero_based: bool = False) -> int:
    """The first update (1-based) at which a reset every ``interval`` updates, none before
    ``start``, is due (:meth:`DormancyGuidedReset.due`; ``zero_based``: the count from 0).

    Example:
        >>> first_due_update(40, 100), first_due_update(5, 1, zero_based=True)
        (120, 6)
    """
    first = -(-start // interval) * interval  # the first multiple of interval >= start
    return first + 1 if zero_based else max(interval, first)


@dataclass
class ResetGroup:
    """A network reset together with the policy: its optimiser and its target copies.

    ``targets`` is one target module or a list of them (stored as a list; None or ``()``
    for none), as in :func:`soft_reset`.
    """

    module: nn.Module
    optim: torch.optim.Optimizer | None = None
    targets: TargetsLike = ()

    def __post_init__(self) -> None:
        if not isinstance(self.module, nn.Module):
            raise TypeError(f"ResetGroup.module must be an nn.Module, got {type(self.module).__name__}")
        if self.optim is not None and not isinstance(self.optim, torch.optim.Optimizer):
            raise TypeError(
                f"ResetGroup.optim must be a torch.optim.Optimizer or None, got {type(self.optim).__name__}"
            )
        self.targets = _as_targets(self.targets, "ResetGroup.targets")


@dataclass
class ResetEvent:
    """What :class:`DormancyGuidedReset` did at one update."""

    update: int
    dormancy: float
    eta: float
    reset: bool
    dormancy_by_layer: dict[str, float] = field(default_factory=dict)


GroupLike = nn.Module | ResetGroup | tuple[Any, ...]


def _as_group(item: GroupLike) -> ResetGroup:
    if isinstance(item, ResetGroup):
        return item
    if isinstance(item, nn.Module):
        return ResetGroup(item)
    if isinstance(item, tuple) and 1 <= len(item) <= 3 and isinstance(item[0], nn.Module):
        return ResetGroup(*item)
    raise TypeError(
        "each entry of `others` must be an nn.Module, a ResetGroup or a tuple "
        f"(module, optim, targets) with targets a module or a list of modules, got {type(item).__name__}"
    )


class DormancyGuidedReset:
    """The reset schedule of ACE (Algorithm 1, "Reset mechanism"; Section 3.3).

    Call :meth:`step` once per policy update, after the policy's ``backward()`` and
    ``optimizer.step()``, before the next ``zero_grad()`` (it reads the gradients still in
    ``.grad``; see the module docstring). Every ``interval`` updates, once at least
    ``start`` updates were made, it measures the gradient dormancy degree of the policy
    (Definition 3.2), turns it into ``eta = clip(alpha_tau, eta_min, eta_max)`` and soft
    resets (Eq. 4) the policy and every group in ``others`` (critics with their optimiser
    and target networks) with that eta; optimiser states of the reset networks are
    cleared. At a due update without any policy gradient (every ``.grad`` None) it raises
    a ``RuntimeError`` and resets nothing; at other updates it only counts.

    **Choose ``interval`` and ``start`` for your run length.** Defaults follow the
    paper's Table (interval 200,000, tau 0.025, eta_max 0.8) and the authors' guard of no
    reset before 5,000 updates, so a run shorter than 200,000 updates never resets. A
    1M-step run resets 5 times; for a 100k-update run use e.g. ``interval=20_000,
    start=20_000``. With tau 0.025 and no floor (``eta_min=0``) the measured eta can be
    small: in a reported CleanRL-SAC run it came out around 0.03, a reset that changes
    almost nothing;
    :meth:`authors_defaults` (tau 0.05, eta floored at 0.1, interval 100,000) gives the
    released code's stronger resets.

    Args:
        policy: the network whose gradient dormancy drives the reset.
        policy_optim: the policy's optimiser (its state for the policy is cleared).
        others: networks reset with the same eta: modules, :class:`ResetGroup` or tuples
            ``(module, optim, targets)``; ``targets`` is one module or a list of modules.
        interval: updates between resets (paper: 200,000; scale it to your run).
        start: no reset before this many updates (authors' code: 5,000).
        tau: as in :func:`soft_reset`.
        eta_max: as in :func:`soft_reset`.
        eta_min: as in :func:`soft_reset`.
        measure_every: also measure (and record in :attr:`last`) the dormancy every this
            many updates for logging, without resetting; None measures only at resets.
        generator: ``torch.Generator`` or int seed for reproducible fresh initialisations.
        strict: a neuron is dormant when its ratio is ``< tau`` (the authors' code)
            instead of ``<= tau`` (Definition 3.1).
        init_fn: per-module initialiser of the fresh networks (``phi.apply(init_fn)``),
            e.g. :func:`orthogonal_init` (the authors' code); None: each layer's
            ``reset_parameters()`` (PyTorch's default init).
        target_init: ``"shared"`` or ``"own"``, see :func:`soft_reset`.
        policy_targets: target copies of the policy (TD3's and DDPG's actor target),
            blended with the policy's eta toward its fresh network (``"shared"``) or a
            fresh init of their own (``"own"``), like a group's targets.
        zero_based: number the updates from 0, as the authors' ``updates`` counter
            (``model/algorithm.py`` line 117: ``updates % reset_interval == 0 and updates >
            5000``): update ``n`` (0-based) is due when ``n % interval == 0`` and ``n >=
            start``, one update later than the default 1-based count (due at update ``u``
            when ``u % interval == 0`` and ``u >= start``). Their ``> 5000`` is ``start=5001``.

    Example:
        >>> import torch
        >>> actor, critic = torch.nn.Linear(3, 2), torch.nn.Linear(5, 1)
        >>> actor_opt = torch.optim.Adam(actor.parameters())
        >>> schedule = DormancyGuidedReset(actor, actor_opt, others=[critic], interval=2, start=0)
        >>> for _ in range(2):
        ...     actor_opt.zero_grad()
        ...     actor(torch.randn(4, 3)).sum().backward()
        ...     actor_opt.step()
        ...     event = schedule.step()  # after backward() and step(), before the next zero_grad()
        >>> event.update, event.reset
        (2, True)
    """

    def __init__(
        self,
        policy: nn.Module,
        policy_optim: torch.optim.Optimizer | None = None,
        *,
        others: Sequence[GroupLike] = (),
        interval: int = 200_000,
        start: int = 5_000,
        tau: float = 0.025,
        eta_max: float = 0.8,
        eta_min: float = 0.0,
        measure_every: int | None = None,
        generator: torch.Generator | int | None = None,
        strict: bool = False,
        init_fn: Callable[[nn.Module], None] | None = None,
        target_init: str = "shared",
        policy_targets: TargetsLike = (),
        zero_based: bool = False,
    ) -> None:
        if interval < 1:
            raise ValueError(f"interval must be >= 1, got {interval}")
        if start < 0:
            raise ValueError(f"start must be >= 0, got {start}")
        if measure_every is not None and measure_every < 1:
            raise ValueError(f"measure_every must be >= 1 or None, got {measure_every}")
        check_eta_range(eta_min, eta_max, "DormancyGuidedReset")
        if target_init not in TARGET_INITS:
            raise ValueError(f"target_init must be one of {TARGET_INITS}, got {target_init!r}")
        if init_fn is not None and not callable(init_fn):
            raise TypeError(f"init_fn must be callable or None, got {type(init_fn).__name__}")
        self.strict = bool(strict)
        self.zero_based = bool(zero_based)
        self.init_fn = init_fn
        self.target_init = target_init
        self.policy = policy
        self.policy_optim = policy_optim
        self.policy_targets = _as_targets(policy_targets, "policy_targets")
        self.others = [_as_group(o) for o in others]
        self.interval = int(interval)
        self.start = int(start)
        self.tau = float(tau)
        self.eta_max = float(eta_max)
        self.eta_min = float(eta_min)
        self.measure_every = measure_every
        if isinstance(generator, int) and not isinstance(generator, bool):
            generator = torch.Generator().manual_seed(generator)
        self.generator = generator
        self.updates = 0
        self.history: list[ResetEvent] = []
        self.last: ResetEvent | None = None

    @classmethod
    def authors_defaults(
        cls, policy: nn.Module, policy_optim: torch.optim.Optimizer | None = None, **kwargs: Any
    ) -> DormancyGuidedReset:
        """The released ACE code's schedule: every 100,000 updates counted from 0 after update
        5,000 (``zero_based=True, start=5_001``: their ``updates % 100000 == 0 and updates >
        5000``, ``model/algorithm.py`` line 117), tau 0.05 with a
        strict ``<``, eta in [0.1, 0.8], orthogonal fresh init (gain 1, zero bias:
        :func:`orthogonal_init`) and a fresh init of their own for the targets
        (``target_init="own"``); read from ``model/algorithm.py`` and
        ``model/dormant_utils.py`` of the release (its ``perturb_factor`` keeps
        ``clip(1 - ratio, 0.2, 0.9)`` of the old weights: ``eta = clip(ratio, 0.1, 0.8)``).

        Compared with the class defaults (the paper's Table: interval 200,000, tau 0.025,
        no floor on eta), a larger tau finds more dormant neurons and the floor makes every
        reset move the networks at least 10 % of the way to a fresh init: with tau 0.025 and
        no floor, eta came out around 0.03 in a reported CleanRL-SAC run, a reset that
        changes almost nothing. The interval still counts updates: scale ``interval`` and ``start`` to your
        run (``kwargs`` override any of these, e.g. ``interval=20_000``).
        """
        a = ACE_PRESETS["authors"]
        options: dict[str, Any] = dict(
            interval=a["reset_interval"], start=a["reset_start"], tau=a["dormancy_tau"], eta_min=a["eta_min"],
            eta_max=a["eta_max"], strict=a["dormancy_strict"],
            init_fn=orthogonal_init if a["reset_init"] == "orthogonal" else None, target_init=a["target_reset"],
            zero_based=a["reset_zero_based"])
        options.update(kwargs)
        return cls(policy, policy_optim, **options)

    def due(self, update: int | None = None) -> bool:
        """Whether a reset happens at ``update`` (1-based, as :attr:`updates` counts; default:
        the next call of :meth:`step`).

        Example:
            >>> policy = torch.nn.Linear(2, 2)
            >>> [u for u in range(1, 12) if DormancyGuidedReset(policy, interval=5, start=0).due(u)]
            [5, 10]
            >>> [u for u in range(1, 12) if DormancyGuidedReset(policy, interval=5, start=1, zero_based=True).due(u)]
            [6, 11]
        """
        u = self.updates + 1 if update is None else update
        n = u - 1 if self.zero_based else u
        return n >= self.start and n % self.interval == 0

    def measures(self, update: int | None = None) -> bool:
        """Whether :meth:`step` reads the policy's gradients at ``update`` (1-based; default:
        the next call): a reset is due there, or it is a ``measure_every``-th update. Code
        that keeps gradients somewhere else (a population's fused networks) needs to hand them
        to the policy only then.

        Example:
            >>> policy = torch.nn.Linear(2, 2)
            >>> reset = DormancyGuidedReset(policy, interval=5, start=0, measure_every=3)
            >>> [u for u in range(1, 11) if reset.measures(u)]
            [3, 5, 6, 9, 10]
        """
        u = self.updates + 1 if update is None else update
        return self.due(u) or (self.measure_every is not None and u % self.measure_every == 0)

    def first_due(self) -> int:
        """The first update (1-based, as :meth:`due` takes it) at which a reset is due.

        Example:
            >>> policy = torch.nn.Linear(2, 2)
            >>> DormancyGuidedReset(policy, interval=40, start=100).first_due()
            120
            >>> DormancyGuidedReset(policy, interval=5, start=1, zero_based=True).first_due()
            6
        """
        return first_due_update(self.interval, self.start, zero_based=self.zero_based)

    def step(self) -> ResetEvent | None:
        """Count one update; measure and reset when due. Returns the event, or None.

        Call it after the policy's ``backward()`` and ``optimizer.step()``, before the next
        ``zero_grad()``. Only due updates (and every ``measure_every``-th) read the
        gradients.

        Raises:
            RuntimeError: at an update that measures, if no layer of the policy holds a
                gradient (every ``.grad`` is None), or every gradient it holds is exactly
                zero (``zero_grad(set_to_none=False)`` ran first). Nothing is reset; the
                update is counted.
        """
        self.updates += 1
        reset = self.due(self.updates)
        if not self.measures(self.updates):
            return None
        try:
            counts = dormant_neuron_counts(self.policy, self.tau, strict=self.strict)
        except RuntimeError as err:
            what = "reset" if reset else "dormancy measurement"
            raise RuntimeError(
                f"DormancyGuidedReset.step() at update {self.updates} (a {what}) found no gradient on "
                f"the policy {type(self.policy).__name__}: call reset.step() once per update after the "
                "actor's loss.backward() and optimizer.step(), before the next zero_grad(); nothing was reset"
            ) from err
        by_layer = {name: d / n for name, (d, n) in counts.items()}
        dormancy = sum(d for d, _ in counts.values()) / sum(n for _, n in counts.values())
        if dormancy == 1.0:
            what = "reset" if reset else "dormancy measurement"
            _refuse_cleared(self.policy, f"DormancyGuidedReset.step() at update {self.updates} (a {what})")
        eta = min(max(dormancy, self.eta_min), self.eta_max)
        if reset:
            soft_reset(self.policy, self.policy_optim, eta, generator=self.generator, init_fn=self.init_fn,
                       targets=self.policy_targets, target_init=self.target_init)
            for group in self.others:
                soft_reset(group.module, group.optim, eta, generator=self.generator, targets=group.targets,
                           init_fn=self.init_fn, target_init=self.target_init)
        event = ResetEvent(self.updates, dormancy, eta if reset else 0.0, reset, by_layer)
        self.last = event
        if reset:
            self.history.append(event)
        return event

    def state_dict(self) -> dict[str, Any]:
        """Counter, history and generator state, for checkpoints."""
        state: dict[str, Any] = {
            "updates": self.updates,
            "history": [asdict(e) for e in self.history],
            "last": asdict(self.last) if self.last is not None else None,
        }
        if isinstance(self.generator, torch.Generator):
            state["generator"] = self.generator.get_state()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.updates = int(state["updates"])
        self.history = [ResetEvent(**e) for e in state["history"]]
        self.last = ResetEvent(**state["last"]) if state.get("last") else None
        if "generator" in state and isinstance(self.generator, torch.Generator):
            self.generator.set_state(state["generator"])
