"""Causal noise scaling and dormancy-driven exploration schedules (ACE paper, Appendix
"ACE for visual RL", applied to DrM, Xu et al. 2023).

Agents that explore with additive action noise (DrQ-v2, DrM, TD3) have no entropy term,
so the causality-aware entropy of Eq. 2 cannot enter them. ACE reaches them in two ways:

* :func:`causal_noise_std`: the noise std of each action dimension is scaled by its causal
  weight ``w_i`` (more noise where the action matters more for the reward), keeping the
  mean std over dimensions equal to the backbone's scheduled std;
* the exploration schedule is driven by the *gradient* dormancy degree ``beta``
  (:func:`ace_plug.gradient_dormancy`, Definition 3.2) instead of DrM's activation-based
  dormant ratio, which stays near zero in state-based RL (paper Figure 24).

The schedules are DrM's (Xu et al. 2023, Section 4 and its released code), written as
functions of ``beta`` so that any dormancy measure can drive them:

* :func:`awaken_std`: ``std(beta) = scale / (1 + exp(-temperature (beta - target)))``;
* :class:`AwakenSchedule`: DrM's "awaken" rule: :func:`awaken_std` until ``beta`` first
  falls below ``target`` (the agent "awakens"), then the larger of it and a linear decay
  started at the awakening step;
* :func:`exploitation_lambda`: ``lambda(beta) = target_lambda / (1 + exp(temperature
  (beta - target)))``, the weight of the expectile value in DrM's critic target;
* :func:`perturb_factor`: ``alpha(beta) = clip(1 - rate * beta, min_factor, max_factor)``,
  the share of the old weights kept by DrM's periodic perturbation (the ``eta`` of
  :func:`ace_plug.soft_reset` is ``1 - alpha``).

Every function takes and returns a Python float, a numpy array or a torch tensor (same
kind out as in).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, TypeVar, cast

import numpy as np
import torch

__all__ = [
    "causal_noise_std",
    "awaken_std",
    "linear_decay",
    "AwakenSchedule",
    "exploitation_lambda",
    "perturb_factor",
]

ArrayLike = TypeVar("ArrayLike", float, "np.ndarray[Any, Any]", torch.Tensor)
Number = float | np.ndarray[Any, Any] | torch.Tensor


def _sigmoid(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        return torch.sigmoid(x)
    if isinstance(x, np.ndarray):
        return 0.5 * (1.0 + np.tanh(0.5 * x))  # overflow-free logistic
    return 0.5 * (1.0 + math.tanh(0.5 * float(x)))


def _mean(x: Any, is_torch: bool) -> Any:
    return x.mean(-1, keepdim=True) if is_torch else x.mean(-1, keepdims=True)


def _check_beta(beta: Any) -> None:
    finite = torch.isfinite(beta).all().item() if isinstance(beta, torch.Tensor) else np.all(np.isfinite(beta))
    if not finite:
        raise ValueError(f"dormancy beta must be finite, got {beta!r}")


def causal_noise_std(
    base_std: float | np.ndarray[Any, Any] | torch.Tensor,
    weights: ArrayLike,
    *,
    min_std: float = 0.0,
    max_std: float = math.inf,
    preserve_mean: bool = True,
) -> ArrayLike:
    """Per-dimension exploration std scaled by the causal weights (ACE, App. "ACE for visual RL").

    Rule: ``std_i = clip(c * w_i, min_std, max_std)`` with one scale ``c`` per weight
    vector. With ``preserve_mean=True`` (default) ``c`` is chosen so that
    ``mean_i std_i = base_std``: without clipping this is ``c = base_std / mean(w)``, and
    when a bound binds the other dimensions take up the difference (``c`` is found by
    bisection; the mean is kept whenever ``min_std <= base_std <= max_std``, otherwise
    every dimension sits at the violated bound). With ``preserve_mean=False``,
    ``c = base_std``: ``std_i = clip(base_std * w_i, ...)``, for weights already
    normalised as ACE's are (``w = softmax(B) * dim A`` has mean 1, so both rules agree
    before clipping).

    Properties: unit (or any constant) weights give ``base_std`` in every dimension; a
    larger weight never gets a smaller std; the result lies in ``[min_std, max_std]``.

    Args:
        base_std: the backbone's scheduled std (scalar, or shaped like ``weights`` without
            the last axis, e.g. one std per batch row).
        weights: non-negative causal weights, shape ``(..., dim A)``; float, numpy or torch.
        min_std: lower bound of each dimension's std.
        max_std: upper bound of each dimension's std.
        preserve_mean: keep the mean std over dimensions equal to ``base_std``.

    Returns:
        Stds shaped like ``weights``, of the same kind (numpy array or torch tensor on the
        weights' device and dtype).

    Raises:
        ValueError: negative, non-finite or all-zero weights, bad bounds or a negative std.

    Example:
        >>> import numpy as np, torch
        >>> causal_noise_std(0.3, np.ones(3)).tolist()
        [0.3, 0.3, 0.3]
        >>> std = causal_noise_std(0.3, np.array([2.0, 0.5, 0.5]))
        >>> np.round(std, 3).tolist(), round(float(std.mean()), 6)
        ([0.6, 0.15, 0.15], 0.3)
        >>> std = causal_noise_std(0.3, torch.tensor([2.0, 0.5, 0.5]), max_std=0.4)
        >>> [round(x, 3) for x in std.tolist()], round(std.mean().item(), 6)
        ([0.4, 0.25, 0.25], 0.3)
    """
    if not (0.0 <= min_std <= max_std) or math.isnan(max_std):
        raise ValueError(f"need 0 <= min_std <= max_std, got min_std={min_std}, max_std={max_std}")
    is_torch = isinstance(weights, torch.Tensor)
    w: Any  # float64 weights and base std, as a tensor or an array (lib)
    base: Any
    if isinstance(weights, torch.Tensor):
        w = weights.detach().to(torch.float64)
        base = torch.as_tensor(base_std, dtype=torch.float64, device=w.device)
        lib: Any = torch
    else:
        w = np.asarray(weights, dtype=np.float64)
        base = np.asarray(base_std.detach().cpu().numpy() if isinstance(base_std, torch.Tensor) else base_std,
                          dtype=np.float64)
        lib = np
    if w.ndim == 0:
        raise ValueError("weights must have at least one dimension (the action dimensions)")
    if not bool(lib.isfinite(w).all()) or bool((w < 0).any()):
        raise ValueError(f"causal weights must be finite and non-negative, got {weights!r}")
    if not bool(lib.isfinite(base).all()) or bool((base < 0).any()):
        raise ValueError(f"base_std must be finite and non-negative, got {base_std!r}")
    total = _mean(w, is_torch) * w.shape[-1]
    if bool((total <= 0).any()):
        raise ValueError("causal weights must not be all zero")
    base = base[..., None]  # broadcast over the action dimensions
    mean_w = total / w.shape[-1]
    lo, hi = float(min_std), float(max_std)

    def clip(x: Any) -> Any:
        return torch.clamp(x, lo, hi) if is_torch else np.clip(x, lo, hi)

    if not preserve_mean:
        out = clip(base * w)
    else:
        scale = base / mean_w
        out = clip(scale * w)
        target = clip(base)  # the mean that can be reached
        if bool((lib.abs(_mean(out, is_torch) - target) > 1e-12).any()):
            # A bound binds: mean(clip(c w)) is continuous and non-decreasing in c, so
            # bisect on c per row between 0 and a c that puts every dimension at max_std.
            lo_c = scale * 0.0
            hi_c = scale * 1.0
            if math.isfinite(hi):
                positive = w[w > 0]
                hi_c = hi_c + hi / float(positive.min())
            for _ in range(80):
                mid = 0.5 * (lo_c + hi_c)
                below = _mean(clip(mid * w), is_torch) < target
                lo_c = lib.where(below, mid, lo_c)
                hi_c = lib.where(below, hi_c, mid)
            out = clip(hi_c * w)
            # where base_std is outside the bounds no c reaches it: all dims at that bound
            out = lib.where(base < lo, lo + 0.0 * out, out)
            out = lib.where(base > hi, hi + 0.0 * out, out)
    if isinstance(weights, torch.Tensor):
        return cast(ArrayLike, out.to(dtype=weights.dtype if weights.is_floating_point() else torch.float32))
    if isinstance(weights, np.ndarray) and np.issubdtype(weights.dtype, np.floating):
        return cast(ArrayLike, out.astype(weights.dtype))
    return cast(ArrayLike, out)


def awaken_std(beta: ArrayLike, *, target: float = 0.2, temperature: float = 10.0, scale: float = 1.0) -> ArrayLike:
    """DrM's dormancy-driven std: ``scale / (1 + exp(-temperature (beta - target)))``.

    High dormancy -> much noise (explore to wake the network up); ``beta = target`` gives
    ``scale / 2``. DrM's paper: target 0.2, temperature 10, scale 1; its released code
    uses ``scale = 0.8``.

    Example:
        >>> round(awaken_std(0.2), 6), round(awaken_std(0.0), 4), round(awaken_std(1.0), 4)
        (0.5, 0.1192, 0.9997)
    """
    _check_beta(beta)
    return cast(ArrayLike, scale * _sigmoid(temperature * (beta - target)))


def linear_decay(step: ArrayLike, init: float = 1.0, final: float = 0.1, duration: float = 500_000) -> ArrayLike:
    """DrQ-v2's ``linear(init, final, duration)`` std schedule at ``step`` (clamped at ``final``).

    Example:
        >>> linear_decay(0), linear_decay(250_000), linear_decay(10**7)
        (1.0, 0.55, 0.1)
    """
    if duration <= 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    mix: Any  # the type of step
    if isinstance(step, torch.Tensor):
        mix = torch.clamp(step / duration, 0.0, 1.0)
    elif isinstance(step, np.ndarray):
        mix = np.clip(step / duration, 0.0, 1.0)
    else:
        mix = min(max(float(step) / duration, 0.0), 1.0)
    return cast(ArrayLike, (1.0 - mix) * init + mix * final)


def exploitation_lambda(beta: ArrayLike, *, target_lambda: float = 0.6, temperature: float = 50.0,
                        target: float = 0.2) -> ArrayLike:
    """DrM's exploitation weight ``lambda(beta) = target_lambda / (1 + exp(temperature (beta - target)))``.

    The critic target is ``(1 - lambda) min_j Qbar_j(s', a') + lambda V(s')`` with ``V`` the
    0.9-expectile of Q: low dormancy (an active network) -> more exploitation. DrM's
    paper: ``target_lambda`` 0.6, temperature 50, target 0.2.

    Example:
        >>> round(exploitation_lambda(0.2), 6), round(exploitation_lambda(0.0), 4), round(exploitation_lambda(1.0), 6)
        (0.3, 0.6, 0.0)
    """
    _check_beta(beta)
    return cast(ArrayLike, target_lambda * _sigmoid(-temperature * (beta - target)))


def perturb_factor(
    beta: ArrayLike, *, rate: float = 2.0, min_factor: float = 0.2, max_factor: float = 0.9
) -> ArrayLike:
    """DrM's perturbation factor ``alpha = clip(1 - rate * beta, min_factor, max_factor)``.

    DrM perturbs ``theta <- alpha theta + (1 - alpha) phi``; in :func:`ace_plug.soft_reset`
    terms ``eta = 1 - alpha``. DrM: rate 2, min 0.2, max 0.9 (cheetah, walker; 0.6 elsewhere).

    Example:
        >>> perturb_factor(0.0), round(perturb_factor(0.2), 6), perturb_factor(0.6)
        (0.9, 0.6, 0.2)
    """
    _check_beta(beta)
    if not 0.0 <= min_factor <= max_factor <= 1.0:
        raise ValueError(f"need 0 <= min_factor <= max_factor <= 1, got {min_factor}, {max_factor}")
    x = 1.0 - rate * beta
    out: Any  # one cast at the end: each branch's type is one of ArrayLike's constraints
    if isinstance(x, torch.Tensor):
        out = torch.clamp(x, min_factor, max_factor)
    elif isinstance(x, np.ndarray):
        out = np.clip(x, min_factor, max_factor)
    else:
        out = min(max(float(x), min_factor), max_factor)
    return cast(ArrayLike, out)


class AwakenSchedule:
    """DrM's "awaken" exploration schedule driven by a dormancy degree ``beta``.

    Until the agent awakens, ``std = awaken_std(beta)``. It awakens at the first
    :meth:`update` after ``start`` steps with ``beta < target``; from then on
    ``std = max(awaken_std(beta), linear_decay(step - awaken_step, init, final, duration))``.
    ACE + DrM feeds it the gradient dormancy degree of the actor
    (:func:`ace_plug.gradient_dormancy`); DrM feeds its activation dormant ratio.

    Args:
        target: dormancy threshold ``beta_hat`` (DrM: 0.2).
        temperature: sigmoid temperature (DrM: 10).
        scale: std at full dormancy (DrM's paper 1.0; its code 0.8).
        init: the std the linear decay after awakening starts from (DrQ-v2's
            ``linear(1.0, 0.1, 500000)`` for medium tasks: 1.0).
        final: the std it ends at (DrQ-v2: 0.1).
        duration: its length in agent steps (DrQ-v2: 500,000).
        start: no awakening before this step (DrM: the random-exploration steps).

    Example:
        >>> sched = AwakenSchedule(duration=1000, start=10)
        >>> round(sched.update(0.5, step=5), 4)       # dormant, before start: sigmoid only
        0.9526
        >>> round(sched.update(0.1, step=20), 4)      # awakens here: max(0.2689, 1.0)
        1.0
        >>> sched.awaken_step, round(sched.std(0.1, step=520), 4)
        (20, 0.55)
    """

    def __init__(self, *, target: float = 0.2, temperature: float = 10.0, scale: float = 1.0, init: float = 1.0,
                 final: float = 0.1, duration: float = 500_000, start: int = 0) -> None:
        if duration <= 0:
            raise ValueError(f"duration must be > 0, got {duration}")
        self.target, self.temperature, self.scale = float(target), float(temperature), float(scale)
        self.init, self.final, self.duration, self.start = float(init), float(final), float(duration), int(start)
        self.awaken_step: int | None = None

    def std(self, beta: float, step: int) -> float:
        """The std at ``step`` for dormancy ``beta`` (does not change the state)."""
        s = float(awaken_std(float(beta), target=self.target, temperature=self.temperature, scale=self.scale))
        if self.awaken_step is None:
            return s
        return max(s, float(linear_decay(step - self.awaken_step, self.init, self.final, self.duration)))

    def update(self, beta: float, step: int) -> float:
        """Record a dormancy measurement at ``step`` (it may awaken the agent); return the std."""
        _check_beta(beta)
        if self.awaken_step is None and step > self.start and beta < self.target:
            self.awaken_step = int(step)
        return self.std(beta, step)

    def state_dict(self) -> dict[str, Any]:
        return {"awaken_step": self.awaken_step}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        a = state["awaken_step"]
        self.awaken_step = None if a is None else int(a)
