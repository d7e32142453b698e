"""The SAC family's and TD3's update steps with hand-derived gradients: no autograd graph on the hot path.

A SAC update with small networks (64x2, batch 128) is bound by operator overhead, not
arithmetic: autograd records ~1,000 operator calls per update (views, copies, the
backward of every elementwise op) against ~22 MFLOP of matmuls. The gradients of SAC's
losses through an MLP are short closed forms, so this module computes them directly,
writes them into each parameter's ``.grad`` and leaves the optimiser step to the agent, as
``loss.backward()`` would: about a fifth of the operator calls, the same numbers up to
floating-point rounding (``tests/test_analytic.py`` holds gradients, losses and parameters to
autograd's within 1e-9 of the largest entry in float64, and populations and resumed runs to
the autograd ones).

What is differentiated (the losses of :class:`integrations.sac_ace.SACAgent`):

* **critic step**: ``sum_j 0.5 mean_b (Q_j(s, a) - y)^2`` (SAC, Haarnoja et al. 2018, Eq. 5,
  one term per critic of the ensemble): ``dL/dQ_j = (Q_j - y) / B``, back through each
  critic's layers into its weights;
* **actor step**: ``mean_b (alpha logp_w(a|s) - Q_pi(s, a))``, ``a = scale tanh(u) + bias``,
  ``u = mean + exp(log_std) eps`` (Eq. 7 and 11 with ACE's causality-aware log-prob, Eq. 2:
  ``logp_w = sum_i w_i log pi(a_i|s)``), ``Q_pi`` the min over the critics (SAC, TD3's clipped
  double Q) or their mean (REDQ, Eq. 2 of Chen et al. 2021). With ``d = dL/du``:
  ``d = dL/da * scale (1 - tanh^2 u) + alpha w / B * dlogp/du`` and the Gaussian's own
  density contributes ``-1`` per dimension to ``dlog_std`` only (``(u - mean) / std = eps``
  does not depend on the parameters), so ``dmean = d``, ``dlog_std = d * std * eps -
  alpha w / B``, zero where the log-std clamp is active; the critic's weights get no
  gradient (frozen, as :func:`~integrations.common.networks.frozen`);
* **temperature**: ``-mean_b log_alpha (logp_w + H)``: ``dL/dlog_alpha = -mean_b (logp_w + H)``;
* **BAC's V step**: ``mean_b w (y - V(s))^2``, ``w = tau`` where ``y > V`` else ``1 - tau``
  (:func:`value_grads`): ``dL/dV = -2 w (y - V) / B``;
* **the targets**: SAC's soft target (:func:`target_value`; REDQ's over a subset of the
  target critics, ``members=``), TD3's smoothed one, ``min_j Qbar_j`` and ``V(s')`` (:func:`min_q`,
  :func:`value`), from the parameters without module calls.

The tanh correction of the log-prob (:func:`ace_plug.squashed_gaussian_log_prob`) gives
``dlogp/du = 2 tanh u`` for ``"exact"`` and ``2 tanh u |s| (1 - tanh^2 u) / (|s| (1 - tanh^2 u)
+ eps)`` for ``"epsilon"`` / ``"authors"``. Forward values (actions, targets, losses, metrics)
are the autograd path's up to rounding, not bit for bit: the log-prob is computed from
``eps`` directly (:func:`_sample`, tested against :func:`ace_plug.squashed_gaussian_log_prob`)
and width-1 Q heads as multiply-and-sum (a ``bmm`` with one output column is 4-10x slower).
The random streams are consumed exactly as the autograd path consumes them.

Where it applies: updates without autocast (``--precision fp32`` or ``fp64``), critics that
are an :class:`~integrations.common.networks.EnsembleCritic`, a
:class:`~integrations.common.networks.SquashedGaussianActor`, hidden activations among
:data:`ACTIVATIONS` (:func:`structure_reason` says why not), and each step only where it
equals the agent's own loss on a probe batch (:mod:`integrations.common.backends` decides,
loss by loss, once, and records it). TD3 (:func:`td3_actor_grads`, :func:`td3_target_value`:
``-Q_1(s, mu(s))`` through the tanh-bounded deterministic actor; its critics' MSE) the same
way. Populations (``--population``) are covered: the layers then carry a leading member axis.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from integrations.common import fast
from integrations.common.networks import EnsembleCritic, EnsembleLinear, SquashedGaussianActor

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

__all__ = [
    "ACTIVATIONS", "GRADIENTS", "Spec", "Stack", "stack_of", "mlp_forward", "mlp_backward", "critic_grads",
    "actor_grads", "target_value", "policy_action", "deterministic_action", "td3_target_value",
    "td3_actor_grads", "set_grads", "apply_grads", "actor_stack", "CriticShape", "ActorShape", "structure_reason",
    "stack_of_network",
    "COMPILE", "AUTO_COMPILE_UPDATES", "COMPILED_FORMS", "Forms", "decide_compile", "min_q", "value", "value_grads",
]

#: ``--gradients``: ``auto`` (hand-derived for each step they equal, autograd for the others:
#: :func:`integrations.common.backends.choose_plan`), ``analytic`` (hand-derived or a ``ValueError`` saying why not),
#: ``autograd`` (``loss.backward()`` always).
GRADIENTS: tuple[str, ...] = ("auto", "analytic", "autograd")

#: Activation modules the hand-derived gradients know, by the name :class:`Spec` uses.
ACTIVATIONS: dict[type[nn.Module], str] = {nn.ReLU: "relu", nn.ELU: "elu", nn.Tanh: "tanh", nn.SiLU: "silu"}


def _activate(name: str, z: torch.Tensor) -> torch.Tensor:
    if name == "relu":
        return torch.relu(z)
    if name == "elu":
        return F.elu(z)
    if name == "tanh":
        return torch.tanh(z)
    return F.silu(z)


def _activation_grad(name: str, dh: torch.Tensor, z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """``dL/dz`` from ``dL/dh`` for ``h = act(z)``."""
    if name == "relu":
        out: torch.Tensor = torch.ops.aten.threshold_backward(dh, h, 0.0)  # ReLU's own backward kernel
        return out
    if name == "elu":  # d elu(z) / dz = exp(z) = elu(z) + 1 for z <= 0 (alpha 1)
        return torch.where(z > 0, dh, dh * (h + 1.0))
    if name == "tanh":
        return dh * (1.0 - h * h)
    s = torch.sigmoid(z)  # silu
    return dh * (s * (1.0 + z * (1.0 - s)))


@dataclass(frozen=True)
class Spec:
    """The structure of an MLP (what a compiled step specialises on): per linear layer,
    whether it is an :class:`~integrations.common.networks.EnsembleLinear` (weights
    ``(M, in, out)``) or an ``nn.Linear`` (``(out, in)``), and the activation after it
    (None: none, the output layer); ``low``: the dtype its matrix products run in
    (``torch.bfloat16`` for ``--precision bf16``: weights and activations cast to it per call,
    the layers' outputs and tape in it, the output, ``dL/dx`` and the weight gradients handed
    back in the parameters' dtype, so float32 master weights, Adam and everything outside the
    MLPs stay float32, as under autocast), or None: the parameters' own."""

    ensemble: tuple[bool, ...]
    acts: tuple[str | None, ...]
    low: torch.dtype | None = None


@dataclass
class Stack:
    """An MLP as :func:`mlp_forward` / :func:`mlp_backward` run it: its :class:`Spec` and
    its parameters ``[w_0, b_0, w_1, b_1, ...]`` (the modules' own ``Parameter`` objects)."""

    spec: Spec
    params: list[torch.Tensor] = field(default_factory=list)


def stack_of(seq: nn.Sequential | Sequence[nn.Module]) -> Stack:
    """The :class:`Stack` of ``Linear -> act -> ... [-> Linear]``; ``ValueError`` naming a
    layer this module cannot differentiate.

    Example:
        >>> s = stack_of(nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 1)))
        >>> s.spec, [tuple(p.shape) for p in s.params]
        (Spec(ensemble=(False, False), acts=('relu', None), low=None), [(4, 3), (4,), (1, 4), (1,)])
    """
    ensemble: list[bool] = []
    acts: list[str | None] = []
    params: list[torch.Tensor] = []
    for m in seq:
        if isinstance(m, (nn.Linear, EnsembleLinear)):
            if m.bias is None:
                raise ValueError(f"cannot differentiate {m!r} by hand: a linear layer without a bias")
            ensemble.append(isinstance(m, EnsembleLinear))
            acts.append(None)
            params += [m.weight, m.bias]
        elif type(m) in ACTIVATIONS and acts and acts[-1] is None:
            if isinstance(m, nn.ELU) and m.alpha != 1.0:
                raise ValueError(f"ELU with alpha {m.alpha}: the hand-derived gradient assumes alpha 1")
            acts[-1] = ACTIVATIONS[type(m)]
        else:
            raise ValueError(f"cannot differentiate layer {m!r} by hand (supported: Linear, EnsembleLinear, "
                             f"{', '.join(t.__name__ for t in ACTIVATIONS)} after a linear layer)")
    return Stack(Spec(tuple(ensemble), tuple(acts)), params)


def _affine(ensemble: bool, w: torch.Tensor, b: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    if ensemble:
        if w.shape[-1] == 1:  # a Q head: a batched matrix-vector product is 4-10x faster as multiply-and-sum
            return (x * w.transpose(1, 2)).sum(dim=-1, keepdim=True) + b  # (a 2-D x broadcasts over the members)
        if x.dim() == 2:  # an input shared by the members
            x = x.unsqueeze(0).expand(w.shape[0], -1, -1)
        return torch.baddbmm(b, x, w)
    return F.linear(x, w, b)


#: Per layer: its input, pre-activation, output and the weight its product used (the
#: parameter itself, or its bfloat16 copy under :attr:`Spec.low`, cast once per forward pass).
Tape = list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]


def mlp_forward(spec: Spec, params: Sequence[torch.Tensor], x: torch.Tensor) -> tuple[torch.Tensor, Tape]:
    """The MLP's output and its tape (each layer's input, pre-activation, output), no autograd.

    A 2-D input of an ensemble layer is shared by all its members (as
    :meth:`EnsembleLinear.forward`)."""
    tape: Tape = []
    low, full = spec.low, x.dtype
    if low is not None:
        x = x.to(low)
    for i, (ens, act) in enumerate(zip(spec.ensemble, spec.acts, strict=True)):
        w, b = params[2 * i], params[2 * i + 1]
        if low is not None:
            w, b = w.to(low), b.to(low)
        z = _affine(ens, w, b, x)
        h = z if act is None else _activate(act, z)
        tape.append((x, z, h, w))
        x = h
    return (x if low is None else x.to(full)), tape


def mlp_backward(spec: Spec, params: Sequence[torch.Tensor], tape: Tape, dy: torch.Tensor, *,
                 weight_grads: bool, input_grad: bool, input_from: int = 0) -> tuple[list[torch.Tensor],
                                                                                    torch.Tensor | None]:
    """Back-propagate ``dy = dL/d(output)`` through the MLP of ``tape``: the gradients of
    ``params`` (in their order; empty without ``weight_grads``) and ``dL/dx`` when
    ``input_grad`` (summed over an ensemble's members for a shared 2-D input), else None;
    ``input_from``: only the input's columns from there on (a critic's action part)."""
    n = len(spec.ensemble)
    grads: list[torch.Tensor] = [dy] * (2 * n) if weight_grads else []
    dx: torch.Tensor | None = None
    low, full = spec.low, dy.dtype
    if low is not None:
        dy = dy.to(low)
    for i in range(n - 1, -1, -1):
        ens, act = spec.ensemble[i], spec.acts[i]
        x, z, h, w = tape[i]
        if act is not None:
            dy = _activation_grad(act, dy, z, h)
        vector = ens and w.shape[-1] == 1  # a Q head (width 1): products as multiply-and-sum, as _affine
        if weight_grads:
            if vector:
                grads[2 * i], grads[2 * i + 1] = (x * dy).sum(dim=1).unsqueeze(-1), dy.sum(dim=1, keepdim=True)
            elif ens:
                xe = x if x.dim() == 3 else x.unsqueeze(0).expand(w.shape[0], -1, -1)
                grads[2 * i], grads[2 * i + 1] = torch.bmm(xe.transpose(1, 2), dy), dy.sum(dim=1, keepdim=True)
            elif dy.dim() == 2:
                grads[2 * i], grads[2 * i + 1] = torch.mm(dy.t(), x), dy.sum(dim=0)
            else:
                rows = dy.reshape(-1, dy.shape[-1])
                grads[2 * i], grads[2 * i + 1] = rows.t().mm(x.reshape(-1, x.shape[-1])), rows.sum(dim=0)
        if i == 0 and not input_grad:
            break
        if i == 0 and input_from:
            w = w[:, input_from:]  # the input's rows of (M, in, out), columns of (out, in)
        if ens:
            dx = dy * w.transpose(1, 2) if vector else torch.bmm(dy, w.transpose(1, 2))
            if i == 0 and x.dim() == 2:
                dx = dx.sum(dim=0)
        else:
            dx = dy.matmul(w)
        dy = dx
    if low is not None:
        grads = [g.to(p.dtype) for g, p in zip(grads, params, strict=False)]
        dx = None if dx is None else dx.to(full)
    return grads, dx


@dataclass(frozen=True)
class CriticShape:
    """What an :class:`~integrations.common.networks.EnsembleCritic`'s layout needs:
    ``E`` critics per agent, ``P`` agents (a population; 1 otherwise)."""

    ensemble_size: int
    population: int

    @classmethod
    def of(cls, critic: EnsembleCritic) -> CriticShape:
        return cls(critic.ensemble_size, critic.population)

    def input(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The net's input (``EnsembleCritic.forward``'s): ``(B, in)``, or ``(P E, B, in)``
        in a population (agent ``k``'s ``E`` critics see agent ``k``'s batch)."""
        x = torch.cat([obs, action], dim=-1)
        if self.population > 1:
            p, b = x.shape[0], x.shape[1]
            x = x.unsqueeze(1).expand(p, self.ensemble_size, b, x.shape[-1]).reshape(p * self.ensemble_size, b, -1)
        return x

    def q(self, out: torch.Tensor) -> torch.Tensor:
        """The net's ``(members, B, 1)`` output as the critic returns it: ``(E, B)`` or ``(P, E, B)``."""
        if self.population > 1:
            return out.view(self.population, self.ensemble_size, out.shape[1])
        return out.squeeze(-1)

    def input_grad(self, dx: torch.Tensor, batch: int) -> torch.Tensor:
        """``dL/d(input)`` of the agents' ``(B, in)`` / ``(P, B, in)`` inputs from the members'."""
        if self.population > 1:
            return dx.view(self.population, self.ensemble_size, batch, -1).sum(dim=1)
        return dx


def critic_grads(spec: Spec, params: Sequence[torch.Tensor], shape: CriticShape, obs: torch.Tensor,
                 actions: torch.Tensor, target: torch.Tensor,
                 coefficient: float = 0.5) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``Q(s, a)`` (``(E, B)``, ``(P, E, B)`` in a population) and the gradients of ``params``
    of ``sum_j c mean_b (Q_j - y)^2``, ``c = coefficient`` (SAC's 0.5; TD3's MSE: 1), summed
    over a population's agents (each gets its own loss's gradient). A pure function of tensors.

    Example:
        >>> critic = EnsembleCritic(3, 2, ensemble_size=2, hidden=(8,))
        >>> s = stack_of(critic.net)
        >>> obs, act, y = torch.randn(5, 3), torch.randn(5, 2), torch.randn(5)
        >>> q, grads = critic_grads(s.spec, s.params, CriticShape.of(critic), obs, act, y)
        >>> loss = 0.5 * ((critic(obs, act) - y) ** 2).mean(dim=-1).sum()
        >>> auto = torch.autograd.grad(loss, s.params)
        >>> all(torch.allclose(g, a, atol=1e-6) for g, a in zip(grads, auto))
        True
    """
    out, tape = mlp_forward(spec, params, shape.input(obs, actions))
    q = shape.q(out)
    dq = (q - target.unsqueeze(-2)) * (2.0 * coefficient / q.shape[-1])
    grads, _ = mlp_backward(spec, params, tape, dq.reshape(out.shape), weight_grads=True, input_grad=False)
    return q, grads


@dataclass(frozen=True)
class ActorShape:
    """What a :class:`~integrations.common.networks.SquashedGaussianActor` adds to its
    trunk's :class:`Spec`: separate heads (their parameters follow the trunk's), the
    log-std clamp, the tanh correction, the action box; and how ``policy_q`` reduces the
    critics. Built once per actor (:meth:`of`): the box's constants are tensors."""

    separate_heads: bool
    log_std_min: float
    log_std_max: float
    tanh_correction: str
    reduction: str  #: "min" (SAC, TD3's clipped double Q) or "mean" (REDQ)
    action_scale: torch.Tensor  #: ``(high - low) / 2`` per dimension
    action_bias: torch.Tensor  #: ``(high + low) / 2``
    scale_abs: torch.Tensor  #: ``|scale|``
    #: the per-dimension constant of the log-density: ``-(log sqrt(2 pi) + log|scale| + 2 log 2)``
    #: for the exact correction, ``-log sqrt(2 pi)`` for the epsilon one
    log_prob_offset: torch.Tensor

    @classmethod
    def of(cls, actor: SquashedGaussianActor, reduction: str) -> ActorShape:
        if reduction not in ("min", "mean"):
            raise ValueError(f"unknown policy_q reduction {reduction!r}: min or mean")
        scale, bias = actor.action_scale, actor.action_bias
        with torch.no_grad():
            scale_abs = scale.abs()
            if actor.tanh_correction == "exact":
                offset = -(scale_abs.log() + (_LOG_SQRT_2PI + 2.0 * math.log(2.0)))
            else:
                offset = torch.full_like(scale, -_LOG_SQRT_2PI)
        return cls(actor.separate_heads, float(actor.log_std_min), float(actor.log_std_max), actor.tanh_correction,
                   reduction, scale, bias, scale_abs, offset)


def _policy_head(spec: Spec, params: Sequence[torch.Tensor], shape: ActorShape, obs: torch.Tensor,
                 contiguous: bool = True) -> tuple[torch.Tensor, Tape, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The trunk's output and tape, the mean, the raw (unclamped) and the clamped log-std
    (``SquashedGaussianActor.forward``'s), the two halves contiguous unless told not to
    (elementwise kernels on a strided half of the joint head run 2-3x slower on a batch)."""
    n = len(spec.ensemble)
    h, tape = mlp_forward(spec, params[: 2 * n], obs)
    if shape.separate_heads:
        ens = spec.ensemble[-1]
        mean = _affine(ens, params[2 * n], params[2 * n + 1], h)
        raw = _affine(ens, params[2 * n + 2], params[2 * n + 3], h)
    else:
        half = h.shape[-1] // 2
        mean, raw = h[..., :half], h[..., half:]
        if contiguous:
            mean, raw = mean.contiguous(), raw.contiguous()
    return h, tape, mean, raw, raw.clamp(shape.log_std_min, shape.log_std_max)


def _wsum(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``sum_i w_i x_i`` over the last axis: ``w`` ``(A,)`` (one matrix-vector product) or
    ``(P, 1, A)`` against ``x`` ``(P, B, A)``."""
    if w.dim() == 1:
        return x.matmul(w)
    return (x * w).sum(dim=-1)


def _sample(shape: ActorShape, mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor,
            w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(std * eps, tanh(u), action, logp_w)`` of the squashed sample ``u = mean + std * eps``:
    the action of :func:`ace_plug.squashed_gaussian` and ACE's weighted log-prob
    ``sum_i w_i log pi(a_i|s)`` (Eq. 2) of its per-dimension log-densities
    (:func:`ace_plug.squashed_gaussian_log_prob`) in fewer operator calls, using
    ``(u - mean) / std = eps``: ``log pi_i = -eps_i^2 / 2 - log_std_i - log sqrt(2 pi) -
    c(u_i)``, ``c`` the tanh correction (exact: ``log|s| + 2 (log 2 - u - softplus(-2u))``;
    epsilon: ``log(|s| (1 - tanh^2 u) + 1e-6)``). Equal to the library's up to rounding
    (``tests/test_analytic.py``)."""
    std_noise = log_std.exp() * noise
    u = mean + std_noise
    t = torch.tanh(u)
    action = t * shape.action_scale + shape.action_bias
    half_sq = torch.addcmul(log_std, noise, noise, value=0.5)  # eps^2 / 2 + log_std
    if shape.tanh_correction == "exact":
        per_dim = torch.add(shape.log_prob_offset, torch.sub(u + F.softplus(u * -2.0), half_sq, alpha=0.5), alpha=2.0)
    else:
        inner = torch.addcmul(shape.scale_abs + 1e-6, t * shape.scale_abs, t, value=-1.0)  # |s| (1 - t^2) + 1e-6
        per_dim = shape.log_prob_offset - (half_sq + inner.log())
    return std_noise, t, action, _wsum(per_dim, w)


def policy_action(spec: Spec, params: Sequence[torch.Tensor], shape: ActorShape, obs: torch.Tensor,
                  noise: torch.Tensor | None) -> torch.Tensor:
    """The policy's action ``scale tanh(mean + std eps) + bias`` for ``noise = eps`` (None: the
    deterministic ``scale tanh(mean) + bias``), as :func:`ace_plug.squashed_gaussian` computes it,
    without the log-probs acting does not need."""
    _, _, mean, _, log_std = _policy_head(spec, params, shape, obs, contiguous=False)
    u = mean if noise is None else mean + log_std.exp() * noise
    return torch.tanh(u) * shape.action_scale + shape.action_bias


def _weights(weights: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """ACE's causal weights ``(A,)`` (``(P, 1, A)`` for a population's ``(P, A)``) in ``like``'s dtype."""
    return (weights.unsqueeze(1) if weights.dim() == 2 else weights).to(like.dtype)


def target_value(spec: Spec, params: Sequence[torch.Tensor], shape: ActorShape, critic_spec: Spec,
                 target_params: Sequence[torch.Tensor], critic_shape: CriticShape, next_obs: torch.Tensor,
                 noise: torch.Tensor, weights: torch.Tensor, alpha: torch.Tensor, rewards: torch.Tensor,
                 terminated: torch.Tensor, gamma: float, members: torch.Tensor | None = None) -> torch.Tensor:
    """SAC's soft target ``y = r + gamma (1 - d) (min_j Qbar_j(s', a') - alpha logp_w(a'|s'))``,
    ``a' ~ pi(s')`` (SAC Eq. 3 with ACE's weighted log-prob, Eq. 3 of the ACE paper), as
    ``SACBase.critic_target_value`` computes it, from the networks' parameters (the target
    critics' in ``target_params``); ``noise`` the policy's draw for ``s'``.

    ``members``: the min over only these target critics, as ``EnsembleCritic``'s
    ``members=`` takes them (``(M,)``, a population's ``(P, M)`` of each agent's own indices):
    REDQ's random subset (Chen et al. 2021, Eq. 2), only those critics evaluated."""
    _, _, mean, _, log_std = _policy_head(spec, params, shape, next_obs)
    _, _, action, log_prob = _sample(shape, mean, log_std, noise, _weights(weights, mean))
    q_next = min_q(critic_spec, target_params, critic_shape, next_obs, action, members)
    return torch.addcmul(rewards, 1.0 - terminated, q_next - alpha * log_prob, value=gamma)


def min_q(critic_spec: Spec, params: Sequence[torch.Tensor], critic_shape: CriticShape, obs: torch.Tensor,
          action: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
    """``min_j Q_j(s, a)`` over the critics of ``params`` (clipped double Q), ``(B,)`` or a
    population's ``(P, B)``; with ``members`` (``EnsembleCritic``'s ``members=``: ``(M,)``, a
    population's ``(P, M)``) over only those, only they evaluated."""
    if members is not None:
        p, e = critic_shape.population, critic_shape.ensemble_size
        flat = members if p == 1 else (members + e * torch.arange(p, device=members.device).unsqueeze(1)).reshape(-1)
        params = [t.index_select(0, flat) for t in params]
        critic_shape = CriticShape(members.shape[-1], p)
    out, _ = mlp_forward(critic_spec, params, critic_shape.input(obs, action))
    return critic_shape.q(out).min(dim=-2).values


def value(spec: Spec, params: Sequence[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
    """A state-value MLP's ``V(s)`` (one output unit): ``(B,)``, or a population's ``(P, B)``."""
    return mlp_forward(spec, params, obs)[0].squeeze(-1)


def value_grads(spec: Spec, params: Sequence[torch.Tensor], obs: torch.Tensor, target: torch.Tensor,
                expectile: float) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    """``V(s)``, the expectile loss ``mean_b |tau - 1(u < 0)| u^2``, ``u = target - V(s)``
    (:func:`integrations.common.losses.expectile_loss`; IQL's ``L_2^tau``, Kostrikov et al.
    2022, Eq. 5: BAC's V step), per agent ``(P,)`` in a population, and the gradients of
    ``params``: ``dL/dV = -2 w u / B``, back through the MLP. A pure function of tensors."""
    out, tape = mlp_forward(spec, params, obs)
    v = out.squeeze(-1)
    u = target - v
    weight = torch.where(u > 0, expectile, 1.0 - expectile)
    wu = weight * u
    loss = (wu * u).mean(dim=-1)
    grads, _ = mlp_backward(spec, params, tape, wu.mul(-2.0 / u.shape[-1]).unsqueeze(-1), weight_grads=True,
                            input_grad=False)
    return v, loss, grads


def actor_grads(spec: Spec, params: Sequence[torch.Tensor], shape: ActorShape, critic_spec: Spec,
                critic_params: Sequence[torch.Tensor], critic_shape: CriticShape, obs: torch.Tensor,
                noise: torch.Tensor, weights: torch.Tensor,
                alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    """The actor loss ``mean_b (alpha logp_w(a|s) - Q_pi(s, a))`` (``()`` / ``(P,)``), the
    weighted log-prob ``logp_w`` (``(B,)`` / ``(P, B)``, for the temperature step) and the
    gradients of the actor's ``params`` (trunk, then the heads' when separate), in the
    closed form of the module docstring; the critics' weights get none.

    ``noise``: the standard normal draw ``eps`` of the policy's sample (drawn by the caller,
    ``SquashedGaussianActor.draw_noise``, so the random streams are autograd's); ``weights``:
    ACE's causal weights ``(A,)`` (``(P, A)`` in a population); ``alpha``: the temperature
    (0-dim, ``(P, 1)`` in a population), not differentiated. A pure function of tensors."""
    n = len(spec.ensemble)
    trunk = params[: 2 * n]
    h, tape, mean, raw, log_std = _policy_head(spec, params, shape, obs)
    pop = weights.dim() == 2
    w = _weights(weights, mean)  # (P, 1, A) or (A,); float64 runs: float64
    std_noise, t, action, log_prob = _sample(shape, mean, log_std, noise, w)  # ACE: logp_w (Eq. 2)
    out, ctape = mlp_forward(critic_spec, critic_params, critic_shape.input(obs, action))
    q = critic_shape.q(out)  # (E, B) / (P, E, B)
    batch = q.shape[-1]
    if shape.reduction == "min":
        q_pi, idx = q.min(dim=-2)
        dq = torch.zeros_like(q).scatter_(-2, idx.unsqueeze(-2), -1.0 / batch)
    else:
        q_pi = q.mean(dim=-2)
        dq = torch.full_like(q, -1.0 / (batch * q.shape[-2]))
    actor_loss = (alpha * log_prob - q_pi).mean(dim=-1)
    _, dx = mlp_backward(critic_spec, critic_params, ctape, dq.reshape(out.shape), weight_grads=False, input_grad=True,
                         input_from=obs.shape[-1])
    assert dx is not None
    da = critic_shape.input_grad(dx, batch)  # dL/da: the action columns of the critics' input
    one_minus = 1.0 - t * t
    g_logp = (alpha.unsqueeze(-1) if pop else alpha) * w * (1.0 / batch)  # dL/dlogp_i = alpha w_i / B
    if shape.tanh_correction == "exact":
        dlogp_du = 2.0 * t
    else:  # "epsilon" / "authors": log(|s| (1 - t^2) + 1e-6)
        s_abs = shape.scale_abs
        dlogp_du = 2.0 * t * s_abs * one_minus / (s_abs * one_minus + 1e-6)
    du = torch.addcmul(g_logp * dlogp_du, da * shape.action_scale, one_minus)
    dlog_std = (du * std_noise - g_logp) * (log_std == raw)  # no gradient where the clamp holds the log-std
    if shape.separate_heads:
        head_spec = Spec((spec.ensemble[-1],), (None,))
        gm, dhm = mlp_backward(head_spec, params[2 * n: 2 * n + 2], [(h, mean, mean, params[2 * n])], du,
                               weight_grads=True, input_grad=True)
        gs, dhs = mlp_backward(head_spec, params[2 * n + 2: 2 * n + 4], [(h, raw, raw, params[2 * n + 2])], dlog_std,
                               weight_grads=True, input_grad=True)
        assert dhm is not None and dhs is not None
        grads, _ = mlp_backward(spec, trunk, tape, dhm + dhs, weight_grads=True, input_grad=False)
        grads += gm + gs
    else:
        grads, _ = mlp_backward(spec, trunk, tape, torch.cat([du, dlog_std], dim=-1), weight_grads=True,
                                input_grad=False)
    return actor_loss, log_prob, grads


def actor_stack(actor: SquashedGaussianActor) -> Stack:
    """The actor's trunk :class:`Stack` with the separate heads' parameters appended (mean's, then log-std's)."""
    s = stack_of(actor.trunk)
    if actor.separate_heads:
        s.params += [actor.mean_head.weight, actor.mean_head.bias, actor.log_std_head.weight, actor.log_std_head.bias]
    return s


def stack_of_network(net: nn.Module) -> Stack:
    """The :class:`Stack` the closed forms run a network of an agent on: a
    :class:`~integrations.common.networks.SquashedGaussianActor`'s (:func:`actor_stack`), an
    :class:`~integrations.common.networks.EnsembleCritic`'s layers, a deterministic actor's
    trunk, an ``nn.Sequential``; ``ValueError`` naming what they cannot run."""
    if isinstance(net, SquashedGaussianActor):
        if net.separate_heads and not any(isinstance(m, (nn.Linear, EnsembleLinear)) for m in net.trunk):
            raise ValueError("separate actor heads without hidden layers")
        return actor_stack(net)
    if isinstance(net, EnsembleCritic):
        return stack_of(net.net)
    trunk = getattr(net, "trunk", None)
    if isinstance(trunk, nn.Sequential) and hasattr(net, "action_scale"):
        return stack_of(trunk)
    if isinstance(net, nn.Sequential):
        return stack_of(net)
    raise ValueError(f"cannot run a {type(net).__name__} in closed form")


def structure_reason(agent: Any) -> str | None:
    """Why no step of ``agent``'s update can run on the closed forms (None: each may, if
    :func:`integrations.common.backends.choose_plan` finds it equal to autograd's): a
    precision other than fp32, fp64 and bf16, networks they cannot run, parameters not all
    float32 or all float64."""
    precision = getattr(agent.cfg, "precision", "fp32")
    if precision not in ("fp32", "fp64", "bf16"):
        return f"--precision {precision} (the hand-derived gradients run fp32, fp64 and bf16 matmuls only)"
    try:
        for net in agent.NETWORKS:
            stack_of_network(getattr(agent, net))
    except ValueError as exc:
        return str(exc)
    dtypes = {p.dtype for net in agent.NETWORKS for p in getattr(agent, net).parameters()}
    if len(dtypes) != 1 or not dtypes <= {torch.float32, torch.float64}:
        return f"the networks' parameters are {sorted(map(str, dtypes))}, not all float32 or all float64"
    return None


def set_grads(params: Sequence[torch.Tensor], grads: Sequence[torch.Tensor]) -> None:
    """``p.grad = g`` for each pair: what ``zero_grad(set_to_none=True)`` and one ``backward()`` leave."""
    for p, g in zip(params, grads, strict=True):
        p.grad = g


def apply_grads(params: Sequence[torch.Tensor], grads: Sequence[torch.Tensor], optimizer: torch.optim.Optimizer) -> None:
    """:func:`set_grads`, then one step of ``optimizer`` (:func:`integrations.common.fast.adam_step`):
    what ``clear_grads``, ``loss.backward()`` and the step do on the autograd path."""
    set_grads(params, grads)
    fast.adam_step(optimizer)


# ----------------------------------------------------------------------------- TD3 (Fujimoto et al. 2018)


def deterministic_action(spec: Spec, params: Sequence[torch.Tensor], obs: torch.Tensor, action_scale: torch.Tensor,
                         action_bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Tape]:
    """TD3's ``mu(s) = tanh(MLP(s)) scale + bias`` (``DeterministicActor.forward``), its ``tanh`` and the MLP's tape."""
    z, tape = mlp_forward(spec, params, obs)
    t = torch.tanh(z)
    return t * action_scale + action_bias, t, tape


def td3_target_value(spec: Spec, target_actor: Sequence[torch.Tensor], critic_spec: Spec,
                     target_critic: Sequence[torch.Tensor], critic_shape: CriticShape, next_obs: torch.Tensor,
                     smoothing: torch.Tensor, action_scale: torch.Tensor, action_bias: torch.Tensor,
                     action_low: torch.Tensor, action_high: torch.Tensor, rewards: torch.Tensor,
                     terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """TD3's target ``y = r + gamma (1 - d) min_j Qbar_j(s', clip(mubar(s') + smoothing, low, high))``
    (Fujimoto et al. 2018, Eq. 15 with target policy smoothing), from the target networks'
    parameters; ``smoothing`` the clipped, scaled noise as ``TD3Agent.critic_target_value`` draws it."""
    mu, _, _ = deterministic_action(spec, target_actor, next_obs, action_scale, action_bias)
    action = torch.max(torch.min(mu + smoothing, action_high), action_low)
    q_next = min_q(critic_spec, target_critic, critic_shape, next_obs, action)
    return torch.addcmul(rewards, 1.0 - terminated, q_next, value=gamma)


def td3_actor_grads(spec: Spec, params: Sequence[torch.Tensor], critic_spec: Spec,
                    critic_params: Sequence[torch.Tensor], critic_shape: CriticShape, obs: torch.Tensor,
                    action_scale: torch.Tensor, action_bias: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """TD3's actor loss ``-mean_b Q_1(s, mu(s))`` (the first critic, ``TD3.py``) and the
    gradients of the actor's ``params``: ``dL/da`` through the critic's layers (its weights
    get none), then ``dL/dz = dL/da scale (1 - tanh^2 z)`` into the MLP."""
    action, t, tape = deterministic_action(spec, params, obs, action_scale, action_bias)
    out, ctape = mlp_forward(critic_spec, critic_params, critic_shape.input(obs, action))
    q = critic_shape.q(out)  # (2, B) / (P, 2, B)
    batch = q.shape[-1]
    q1 = q.select(-2, 0)
    dq = torch.zeros_like(q)
    dq.select(-2, 0).fill_(-1.0 / batch)
    _, dx = mlp_backward(critic_spec, critic_params, ctape, dq.reshape(out.shape), weight_grads=False, input_grad=True,
                         input_from=obs.shape[-1])
    assert dx is not None
    dz = critic_shape.input_grad(dx, batch) * (action_scale * (1.0 - t * t))
    grads, _ = mlp_backward(spec, params, tape, dz, weight_grads=True, input_grad=False)
    return -q1.mean(dim=-1), grads


# ----------------------------------------------------------------------------- --compile

#: ``--compile``: ``off`` (the closed forms run eagerly), ``on`` (``torch.compile`` them;
#: one warning and eager on any failure), ``auto`` (on for runs of at least
#: :data:`AUTO_COMPILE_UPDATES` updates, where the compile time is paid back).
COMPILE: tuple[str, ...] = ("off", "on", "auto")

#: ``--compile auto`` compiles runs of at least this many updates: compiling takes ~20 s
#: once per process and saved ~0.5-1 ms per 64x2 update where it helped
#: (``benchmarks/results/update_speed.md``), so it pays back after ~20,000-40,000 updates.
AUTO_COMPILE_UPDATES = 100_000

#: The closed forms of an update that ``--compile`` compiles: pure functions of tensors
#: (parameters, the batch, the policy noise drawn outside, ACE's weights) without in-place
#: writes, so inductor takes each as one graph (``fullgraph=True``) and the random
#: streams are consumed as the eager path consumes them. ``set_grads`` and Adam's fused
#: step stay outside. Acting (:func:`policy_action`) stays eager: compiled, one action took
#: 200 us against 125 us eagerly (the compiled call's own overhead).
COMPILED_FORMS: tuple[str, ...] = ("target_value", "critic_grads", "actor_grads", "td3_target_value",
                                   "td3_actor_grads", "value_grads")


class Forms:
    """The closed forms an agent calls (``agent.forms.critic_grads(...)``): this module's
    functions themselves, or with ``compiled=True`` each behind
    :func:`integrations.common.fast.compile_or_eager` (static shapes, ``fullgraph``), all in
    one :class:`~integrations.common.fast.CompileGroup`: the first failure (no C++
    compiler, an inductor error) sends every one of them eager with one warning.

    Example:
        >>> forms = Forms(compiled=False)
        >>> forms.critic_grads is critic_grads, forms.compiled
        (True, False)
    """

    target_value: Callable[..., Any]
    critic_grads: Callable[..., Any]
    actor_grads: Callable[..., Any]
    value_grads: Callable[..., Any]
    td3_target_value: Callable[..., Any]
    td3_actor_grads: Callable[..., Any]

    def __init__(self, compiled: bool, *, backend: str = "inductor", mode: str | None = None) -> None:
        self.group = fast.CompileGroup("the closed-form update (--compile)") if compiled else None
        for name in COMPILED_FORMS:
            fn = globals()[name]
            setattr(self, name, fast.compile_or_eager(fn, name=name, backend=backend, mode=mode, group=self.group)
                    if compiled else fn)

    @property
    def compiled(self) -> bool:
        """Whether the calls go to compiled functions (asked for, and nothing failed)."""
        return self.group is not None and self.group.is_compiled


def decide_compile(choice: str, reason: str | None, updates: int) -> tuple[bool, str | None]:
    """Whether ``--compile choice`` compiles an agent's closed forms, and a note when it
    asked for compiling and gets none (the update takes autograd: nothing of it is
    compiled). ``updates``: the run's planned updates (``auto`` compiles from
    :data:`AUTO_COMPILE_UPDATES`).

    Example:
        >>> decide_compile("on", None, 10), decide_compile("auto", None, 10), decide_compile("auto", None, 10**6)
        ((True, None), (False, None), (True, None))
        >>> decide_compile("on", "--precision bf16", 10)[1]
        '--compile on: nothing compiled, the update takes autograd (--precision bf16)'
    """
    if choice not in COMPILE:
        raise ValueError(f"--compile must be one of {', '.join(COMPILE)}, got {choice!r}")
    if choice == "off" or (choice == "auto" and updates < AUTO_COMPILE_UPDATES):
        return False, None
    if reason is not None:
        note = f"--compile {choice}: nothing compiled, the update takes autograd ({reason})"
        return False, note if choice == "on" else None
    return True, None
