"""Causality-aware entropy (ACE paper, Section 3.2, Eq. 2).

The causality-aware entropy of a policy weights the entropy of each action dimension by
the causal effect of that dimension on the reward:

.. math::

    \\mathcal{H}_c(\\pi(\\cdot|s)) = -\\mathbb{E}_{a\\sim\\pi}\\Big[\\sum_{i=1}^{\\dim A}
        w_i \\log \\pi(a_i|s)\\Big].

In practice (and in the authors' released code) the per-dimension log-probabilities of the
sampled, tanh-squashed action are multiplied by the weights and summed. That weighted
log-probability replaces the usual summed log-probability everywhere a max-entropy
algorithm uses it: the actor loss, the critic's soft target and the temperature loss.

Functions here are backbone-independent: they take and return plain tensors.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch

__all__ = [
    "TANH_CORRECTIONS",
    "SquashedGaussianSample",
    "squashed_gaussian",
    "squashed_gaussian_log_prob",
    "causal_log_prob",
    "causal_entropy",
]

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


class SquashedGaussianSample(NamedTuple):
    """What :func:`squashed_gaussian` returns.

    Attributes:
        action: the sampled action ``action_scale * tanh(u) + action_bias``, shape ``(..., A)``.
        log_prob: per-dimension log-densities ``log pi(a_i|s)`` of that action, shape
            ``(..., A)``, with the tanh and scale change of variables applied per dimension.
        mean_action: the deterministic action ``action_scale * tanh(mean) + action_bias``.
    """

    action: torch.Tensor
    log_prob: torch.Tensor
    mean_action: torch.Tensor


def _tanh_log_det(u: torch.Tensor) -> torch.Tensor:
    """``log(1 - tanh(u)^2)`` computed stably as ``2 (log 2 - u - softplus(-2u))``."""
    return 2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u))


#: The forms of the tanh correction of :func:`squashed_gaussian_log_prob`: ``"exact"``
#: (the default), ``"epsilon"`` (``log(scale (1 - tanh(u)^2) + epsilon)``) and
#: ``"authors"``, the ``"epsilon"`` form with the released ACE code's ``epsilon = 1e-6``
#: (``model/model.py`` line 11, used at line 117).
TANH_CORRECTIONS: tuple[str, ...] = ("exact", "epsilon", "authors")

#: The released ACE code's constant of its tanh correction (``model/model.py`` line 11).
_AUTHORS_EPSILON = 1e-6


def _check_correction(tanh_correction: str, epsilon: float) -> None:
    if tanh_correction not in TANH_CORRECTIONS:
        raise ValueError(f"tanh_correction must be one of {TANH_CORRECTIONS}, got {tanh_correction!r}")
    if tanh_correction == "epsilon" and not (math.isfinite(epsilon) and epsilon > 0.0):
        raise ValueError(f"epsilon must be a finite number > 0 for tanh_correction='epsilon', got {epsilon!r}")
    if tanh_correction == "authors" and epsilon != _AUTHORS_EPSILON:
        raise ValueError(f"tanh_correction='authors' fixes epsilon at the authors' {_AUTHORS_EPSILON:g}, got "
                         f"{epsilon!r}: use tanh_correction='epsilon' for another constant")


def _as_scale(value: float | torch.Tensor | np.ndarray[Any, Any], like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(value, dtype=like.dtype, device=like.device)


def squashed_gaussian_log_prob(
    pre_tanh: torch.Tensor,
    mean: torch.Tensor,
    log_std: torch.Tensor,
    action_scale: float | torch.Tensor | np.ndarray[Any, Any] = 1.0,
    *,
    tanh_correction: str = "exact",
    epsilon: float = 1e-6,
) -> torch.Tensor:
    """Per-dimension log-density of ``a = scale * tanh(u) + bias`` with ``u ~ N(mean, std)``.

    ``log pi(a_i|s) = log N(u_i; mean_i, std_i) - log(scale_i (1 - tanh(u_i)^2))``
    (SAC, Haarnoja et al. 2018, Appendix C, Eq. 21, applied per dimension as in the ACE
    code, whose weighted sum is Eq. 2 of the ACE paper).

    Two forms of the tanh correction ``log(scale (1 - tanh(u)^2))``:

    * ``"exact"`` (default): ``log|scale| + 2 (log 2 - u - softplus(-2u))``, exact and
      finite for any ``u``;
    * ``"epsilon"``: ``log(|scale| (1 - tanh(u)^2) + epsilon)``, the form of CleanRL
      (``log(action_scale * (1 - y^2) + 1e-6)``) and, with ``action_scale=1``, of
      stable-baselines3 and most SAC code;
    * ``"authors"``: the ``"epsilon"`` form with ``epsilon = 1e-6``, the released ACE
      code's (``model/model.py`` lines 115-124: ``log(action_scale * (1 - y_t^2) + 1e-6)``
      per dimension, then weighted by the causal weights and summed).

    They agree where ``tanh`` is not saturated, but on saturated samples
    (``|u|`` beyond about 7) the epsilon form stops at ``log(epsilon)`` (-13.8 nats for
    1e-6) while the exact one keeps decreasing (about ``-2|u| + 1.4``): at ``|u| = 20``
    they differ by about 25 nats per dimension, and ``1 - tanh(u)^2`` rounds to 0 in
    float32. Swapping the exact form into a code base that used the epsilon form
    therefore changes its log-probs (and entropy terms) beyond what ACE changes; pick
    ``"epsilon"`` to keep its numbers.

    Args:
        pre_tanh: the Gaussian sample ``u``, shape ``(..., A)``.
        mean: Gaussian mean, broadcastable to ``pre_tanh``.
        log_std: Gaussian log standard deviation, broadcastable to ``pre_tanh``.
        action_scale: half the width of the action box per dimension.
        tanh_correction: ``"exact"``, ``"epsilon"`` or ``"authors"`` (see above).
        epsilon: the constant of the ``"epsilon"`` form (> 0; ignored by ``"exact"``;
            ``"authors"`` takes only its default 1e-6).

    Returns:
        Tensor of shape ``(..., A)``; summing over the last axis gives SAC's usual log-prob.

    Raises:
        ValueError: for an unknown ``tanh_correction``, a non-positive ``epsilon``, or
            ``tanh_correction="authors"`` with an ``epsilon`` other than 1e-6.

    Example:
        >>> u = torch.tensor([[0.0, 20.0]])  # tanh(20) is 1 in float32: saturated
        >>> zeros = torch.zeros(1, 2)
        >>> exact = squashed_gaussian_log_prob(u, zeros, zeros)
        >>> authors = squashed_gaussian_log_prob(u, zeros, zeros, tanh_correction="authors")
        >>> [round(float(x), 2) for x in (exact - authors)[0]]  # equal unsaturated; 38.6 - 13.8 nats apart at u = 20
        [0.0, 24.8]
    """
    _check_correction(tanh_correction, epsilon)
    std = log_std.exp()
    gaussian = -0.5 * ((pre_tanh - mean) / std) ** 2 - log_std - _LOG_SQRT_2PI
    scale = _as_scale(action_scale, pre_tanh)
    if tanh_correction in ("epsilon", "authors"):
        return gaussian - torch.log(scale.abs() * (1.0 - torch.tanh(pre_tanh) ** 2) + epsilon)
    return gaussian - _tanh_log_det(pre_tanh) - torch.log(scale.abs())


def squashed_gaussian(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    action_scale: float | torch.Tensor | np.ndarray[Any, Any] = 1.0,
    action_bias: float | torch.Tensor | np.ndarray[Any, Any] = 0.0,
    deterministic: bool = False,
    generator: torch.Generator | None = None,
    *,
    tanh_correction: str = "exact",
    epsilon: float = 1e-6,
    noise: torch.Tensor | None = None,
) -> SquashedGaussianSample:
    """Reparameterised sample of a tanh-squashed diagonal Gaussian policy.

    Draws ``u = mean + std * eps`` (``eps ~ N(0, I)``; ``u = mean`` when ``deterministic``),
    squashes it to ``a = action_scale * tanh(u) + action_bias`` and returns the
    **per-dimension** log-probabilities ``log pi(a_i|s)`` that the causality-aware entropy
    (Eq. 2) weights. Gradients flow to ``mean`` and ``log_std`` through the sample.

    Args:
        mean: Gaussian mean, shape ``(..., A)``.
        log_std: Gaussian log standard deviation, same shape (clamp it in your network).
        action_scale: ``(high - low) / 2`` of the action box, scalar or shape ``(A,)``.
        action_bias: ``(high + low) / 2`` of the action box, scalar or shape ``(A,)``.
        deterministic: return the mean action as ``action`` (log-probs are then those of
            the mean, useful only for diagnostics).
        generator: optional ``torch.Generator`` for reproducible noise.
        tanh_correction: ``"exact"`` (default, stable), ``"epsilon"``
            (``log(scale (1 - tanh(u)^2) + epsilon)``, CleanRL's and SB3's form) or
            ``"authors"`` (that form with 1e-6, the released ACE code's): see
            :func:`squashed_gaussian_log_prob`. On saturated samples they differ by up to
            tens of nats, so keep ``"epsilon"`` when dropping this into code that used it.
        epsilon: the constant of the ``"epsilon"`` form (CleanRL and SB3: 1e-6).
        noise: the standard normal draw ``eps`` itself, shape of ``mean`` (then
            ``generator`` is not used): e.g. one draw per member of a population, each from
            its own generator.

    Returns:
        :class:`SquashedGaussianSample` ``(action, log_prob, mean_action)``; ``log_prob``
        is per dimension, shape ``(..., A)`` (there is no summed log-prob: sum it, or weight
        it with :func:`causal_log_prob`, ``keepdim=True`` for ``(B, 1)``).

    Raises:
        ValueError: if ``mean`` and ``log_std`` shapes differ, or for a bad
            ``tanh_correction`` / ``epsilon``.

    Example:
        >>> import torch
        >>> from ace_plug import squashed_gaussian, causal_log_prob
        >>> mean, log_std = torch.zeros(4, 3), torch.zeros(4, 3)
        >>> action, log_prob, _ = squashed_gaussian(mean, log_std)
        >>> action.shape, log_prob.shape
        (torch.Size([4, 3]), torch.Size([4, 3]))
        >>> bool((action.abs() < 1).all())
        True
        >>> causal_log_prob(log_prob, [1.5, 1.0, 0.5]).shape
        torch.Size([4])
    """
    if mean.shape != log_std.shape:
        raise ValueError(
            f"mean and log_std must have the same shape, got {tuple(mean.shape)} and "
            f"{tuple(log_std.shape)}"
        )
    _check_correction(tanh_correction, epsilon)
    if deterministic:
        pre_tanh = mean
    else:
        if noise is None:
            noise = torch.randn(
                mean.shape, dtype=mean.dtype, device=mean.device, generator=generator
            )
        elif noise.shape != mean.shape:
            raise ValueError(f"noise has shape {tuple(noise.shape)}, mean {tuple(mean.shape)}")
        pre_tanh = mean + log_std.exp() * noise
    scale = _as_scale(action_scale, mean)
    bias = _as_scale(action_bias, mean)
    action = torch.tanh(pre_tanh) * scale + bias
    log_prob = squashed_gaussian_log_prob(
        pre_tanh, mean, log_std, scale, tanh_correction=tanh_correction, epsilon=epsilon
    )
    mean_action = torch.tanh(mean) * scale + bias
    return SquashedGaussianSample(action, log_prob, mean_action)


def _weights_like(
    weights: torch.Tensor | np.ndarray[Any, Any] | list[float] | tuple[float, ...],
    like: torch.Tensor,
) -> torch.Tensor:
    if isinstance(weights, torch.Tensor):
        w = weights.detach().to(dtype=like.dtype, device=like.device)
    else:
        w = torch.as_tensor(np.asarray(weights), dtype=like.dtype, device=like.device)
    return w


def causal_log_prob(
    per_dim_log_prob: torch.Tensor,
    weights: torch.Tensor | np.ndarray[Any, Any] | list[float] | tuple[float, ...],
    keepdim: bool = False,
) -> torch.Tensor:
    """Causality-weighted log-probability ``sum_i w_i log pi(a_i|s)`` (the inside of Eq. 2).

    Use it wherever a max-entropy algorithm uses ``log pi(a|s)``: the actor loss
    ``alpha * logp - Q``, the soft target ``Q' - alpha * logp'`` (the operator T_c of Eq. 3)
    and the temperature loss ``-alpha * (logp + target_entropy)``.

    Args:
        per_dim_log_prob: per-dimension log-probabilities, shape ``(..., A)`` (for instance
            the ``log_prob`` of :func:`squashed_gaussian`).
        weights: causal weights, shape ``(A,)``: numpy array, list or tensor. They are
            treated as constants (detached, no gradient), cast to the log-probabilities'
            dtype and moved to their device.
        keepdim: keep the summed action axis, as in ``torch.sum``: ``(B, A)`` gives
            ``(B, 1)`` instead of ``(B,)``.

    Returns:
        Tensor of shape ``(...)`` (``keepdim=False``, the default) or ``(..., 1)``
        (``keepdim=True``). With all weights equal to 1 it equals
        ``per_dim_log_prob.sum(-1, keepdim=keepdim)`` exactly.

    Shapes: CleanRL and stable-baselines3 keep log-probs and Q-values as ``(B, 1)``. Mixing
    the default ``(B,)`` result with a ``(B, 1)`` Q gives a broadcasting error in the
    critic target (``(B, 1) - (B,)`` against ``(B, 1)`` rewards) or, worse, a silent
    ``(B, B)`` actor loss ``alpha * logp - q``; use ``keepdim=True`` there.

    Raises:
        ValueError: if ``weights`` is not of shape ``(A,)`` with ``A`` the last dimension
            of ``per_dim_log_prob``.

    Example:
        >>> import torch
        >>> lp = torch.tensor([[-1.0, -2.0], [-0.5, -0.5]])
        >>> causal_log_prob(lp, [2.0, 0.0])
        tensor([-2., -1.])
        >>> causal_log_prob(lp, [2.0, 0.0], keepdim=True).shape
        torch.Size([2, 1])
    """
    if per_dim_log_prob.dim() == 0:
        raise ValueError("per_dim_log_prob must have at least one dimension (..., A)")
    w = _weights_like(weights, per_dim_log_prob)
    action_dim = per_dim_log_prob.shape[-1]
    if w.shape != (action_dim,):
        raise ValueError(
            f"weights of shape {tuple(w.shape)} do not match per_dim_log_prob of shape "
            f"{tuple(per_dim_log_prob.shape)}: expected weights of shape ({action_dim},)"
        )
    return (per_dim_log_prob * w).sum(dim=-1, keepdim=bool(keepdim))


def causal_entropy(
    per_dim_log_prob: torch.Tensor,
    weights: torch.Tensor | np.ndarray[Any, Any] | list[float] | tuple[float, ...],
    reduce: bool = True,
    keepdim: bool = False,
) -> torch.Tensor:
    """Single-sample estimate of the causality-aware entropy H_c (Eq. 2).

    ``H_c = -E_a[sum_i w_i log pi(a_i|s)]``, estimated from actions sampled by the policy.

    Args:
        per_dim_log_prob: per-dimension log-probabilities of sampled actions, ``(..., A)``.
        weights: causal weights of shape ``(A,)``.
        reduce: average over the batch (default); if False return ``-causal_log_prob``
            per sample.
        keepdim: with ``reduce=False``, keep the action axis: ``(..., 1)`` instead of
            ``(...)``, as :func:`causal_log_prob`. With ``reduce=True`` the result is a
            scalar and ``keepdim=True`` is refused.

    Returns:
        A scalar tensor (``reduce=True``), or a tensor of shape ``(...)``
        (``reduce=False``) or ``(..., 1)`` (``reduce=False, keepdim=True``).

    Raises:
        ValueError: for ``reduce=True`` together with ``keepdim=True``.

    Example:
        >>> import torch
        >>> float(causal_entropy(torch.tensor([[-1.0, -3.0]]), [1.0, 1.0]))
        4.0
    """
    if reduce and keepdim:
        raise ValueError("keepdim=True needs reduce=False: the batch mean (reduce=True) is a scalar")
    neg = -causal_log_prob(per_dim_log_prob, weights, keepdim=keepdim)
    return neg.mean() if reduce else neg
