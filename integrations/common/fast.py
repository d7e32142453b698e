"""A faster update for the reference agents: measured pieces, the Adam step wired in.

An SAC update with small networks (64x2, batch 128) is overhead-bound: about a thousand
operator calls of a few microseconds each, against ~23 MFLOP of matmuls that one core does
in well under a millisecond. What helps, measured by ``benchmarks/bench_update.py``
(``benchmarks/results/update_speed.md``):

* :func:`adam_step` / :class:`FusedAdamStep` and :func:`clear_grads`: Adam's fused kernel
  called directly, without ``Optimizer.step``'s and ``zero_grad``'s Python (the same kernel
  and state, so the same numbers): every reference agent steps its optimisers this way.
* :func:`compile_or_eager`: ``torch.compile`` of the *pure loss computations* (target value,
  critic loss, actor + temperature loss), with ``backward()`` and the optimiser steps left
  outside; on any compile failure (no C++ compiler, an exception at the first call) the eager
  function, with one warning. Not wired into the agents: on a 2-core CPU it did not beat the
  eager path reliably (the benchmark's results).
* :func:`polyak_`: the target update as one ``torch._foreach_lerp_``.
* :func:`sac_target_value`, :func:`sac_critic_loss`, :func:`sac_actor_loss`: SAC's losses as
  functions of tensors only, the form that compiles without graph breaks: the policy's
  Gaussian noise and ACE's causal weights are *inputs* (drawn / read eagerly outside), so the
  compiled and eager paths consume torch's random stream identically and a refit of the
  weights does not recompile.
* :func:`matmul_rate` and :func:`update_flops`: the FLOP limit an update is compared with.
"""

from __future__ import annotations

import functools
import time
import warnings
import weakref
from collections.abc import Callable, Iterable, Sequence
from typing import Any, cast

import torch
from torch import nn
from torch.optim import optimizer as _optimizer

from ace_plug import squashed_gaussian
from ace_plug.entropy import causal_log_prob
from integrations.common.networks import SquashedGaussianActor

__all__ = [
    "FusedAdamStep", "fused_adam_", "HAS_FUSED_ADAM", "zero_grad_", "adam_step", "clear_grads", "compile_or_eager", "CompiledOrEager", "CompileGroup", "polyak_", "matmul_rate", "update_flops", "mlp_flops",
    "sac_target_value", "sac_critic_loss", "sac_actor_loss", "COMPILE_MODES",
]

#: ``torch.compile`` modes :func:`compile_or_eager` accepts (``None``: torch's default).
COMPILE_MODES: tuple[str | None, ...] = (None, "default", "reduce-overhead", "max-autotune",
                                         "max-autotune-no-cudagraphs")


#: torch's fused Adam kernel (``torch._fused_adam_``, CPU since torch 2.4): without it every
#: step goes through ``opt.step()`` (and a population's ``PopulationAdam`` through its own
#: ``torch._foreach`` steps).
HAS_FUSED_ADAM: bool = hasattr(torch, "_fused_adam_") and hasattr(torch, "_foreach_add_")


def fused_adam_(params: Sequence[torch.Tensor], exp_avgs: Sequence[torch.Tensor], exp_avg_sqs: Sequence[torch.Tensor],
                steps: Sequence[torch.Tensor], *, lr: float, betas: tuple[float, float], eps: float,
                weight_decay: float = 0.0, maximize: bool = False) -> None:
    """One Adam step (Kingma & Ba 2015, ``torch.optim.Adam``'s rule) of ``params`` with their
    ``.grad`` through torch's fused kernel, in place; ``steps`` hold each parameter's step
    count *after* this step (the kernel's bias corrections read them). Needs
    :data:`HAS_FUSED_ADAM`."""
    grads = [cast(torch.Tensor, p.grad) for p in params]
    torch._fused_adam_(list(params), grads, list(exp_avgs), list(exp_avg_sqs), [], list(steps),
                       lr=lr, beta1=betas[0], beta2=betas[1], weight_decay=weight_decay, eps=eps, amsgrad=False,
                       maximize=maximize)


def _step_hooks_registered(opt: torch.optim.Optimizer) -> bool:
    return bool(opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks
                or _optimizer._global_optimizer_pre_hooks or _optimizer._global_optimizer_post_hooks)


class FusedAdamStep:
    """``opt.step()`` of a fused ``torch.optim.Adam`` as two direct kernel calls
    (``torch._foreach_add_`` of the step counts, ``torch._fused_adam_``): the same kernel on
    the same state tensors, so the same numbers bit for bit, without ``Optimizer.step``'s
    Python (state grouping, hooks, profiler scopes): about 40 us instead of 300 us per step
    of a 64x2 critic on a loaded 2-core machine (``benchmarks/bench_update.py``).

    The optimiser stays the owner of its state (``state_dict`` / ``load_state_dict``, a soft
    reset's moment reset work as before: the state is read at every call). Anything this
    shortcut does not cover falls back to ``opt.step()``: a non-fused optimiser, AMSGrad,
    AdamW-style decay, a tensor learning rate, ``capturable`` / ``differentiable``, a grad
    scaler, registered step hooks, mixed devices / dtypes in a group, or a parameter that
    has no state yet (its first step initialises it). An optimiser with its own
    ``direct_step()`` (a population's :class:`~integrations.common.population.PopulationAdam`)
    is stepped through it, also without ``Optimizer.step``'s wrapper, unless hooks are
    registered.

    Example:
        >>> from integrations.common.networks import adam
        >>> w = nn.Parameter(torch.ones(3))
        >>> step = FusedAdamStep(adam([w], lr=0.1))
        >>> for _ in range(2):
        ...     w.grad = torch.ones(3)
        ...     step()
        >>> [round(float(x), 4) for x in w.detach()], step.direct_steps
        ([0.8, 0.8, 0.8], 1)
    """

    def __init__(self, opt: torch.optim.Optimizer) -> None:
        self.opt = opt
        #: steps taken by the direct kernel call (the others went through ``opt.step()``)
        self.direct_steps = 0
        # the last call's kernel arguments, reused while every parameter keeps its state dict and
        # its state tensors (load_state_dict, or a soft reset's deleted moments, replace them)
        self._plan: list[tuple[dict[str, Any], list[torch.Tensor], list[dict[str, Any]], list[torch.Tensor],
                               list[torch.Tensor], list[torch.Tensor]]] | None = None

    def _plan_holds(self) -> bool:
        plan, opt = self._plan, self.opt
        if plan is None or len(plan) != len(opt.param_groups):
            return False
        state = opt.state
        for (group, params, states, avgs, sqs, steps), current in zip(plan, opt.param_groups, strict=True):
            if group is not current or len(params) != len(group["params"]):
                return False
            for p, st, a, q, n in zip(params, states, avgs, sqs, steps, strict=True):
                if (p.grad is None or state.get(p) is not st or st.get("exp_avg") is not a
                        or st.get("exp_avg_sq") is not q or st.get("step") is not n):
                    return False
        return True

    def _direct_ok(self, group: dict[str, Any]) -> bool:
        return bool(group.get("fused") and not group.get("amsgrad") and not group.get("capturable")
                    and not group.get("differentiable") and not group.get("decoupled_weight_decay")
                    and not isinstance(group["lr"], torch.Tensor))

    def __call__(self) -> None:
        opt = self.opt
        if self._plan is not None and not _step_hooks_registered(opt) and self._plan_holds():
            for group, params, _, avgs, sqs, steps in self._plan:
                torch._foreach_add_(steps, 1)
                fused_adam_(params, avgs, sqs, steps, lr=float(group["lr"]), betas=group["betas"], eps=group["eps"],
                            weight_decay=group["weight_decay"], maximize=bool(group["maximize"]))
            self.direct_steps += 1
            return
        self._plan = None
        direct = getattr(opt, "direct_step", None)  # a population's PopulationAdam
        if direct is not None and not _step_hooks_registered(opt):
            direct()
            self.direct_steps += 1
            return
        if (not HAS_FUSED_ADAM or not isinstance(opt, torch.optim.Adam) or _step_hooks_registered(opt)
                or getattr(opt, "grad_scale", None) is not None or getattr(opt, "found_inf", None) is not None):
            opt.step()
            return
        plans = []
        for group in opt.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            if not self._direct_ok(group):
                opt.step()
                return
            states: list[dict[str, Any]] = [opt.state.get(p) or {} for p in params]
            if any(not s for s in states) or len({(p.device, p.dtype) for p in params}) != 1:
                opt.step()
                return
            plans.append((group, params, states))
        plan = []
        for group, params, states in plans:
            steps = [s["step"] for s in states]
            avgs, sqs = [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states]
            torch._foreach_add_(steps, 1)
            fused_adam_(params, avgs, sqs, steps, lr=float(group["lr"]), betas=group["betas"], eps=group["eps"],
                        weight_decay=group["weight_decay"], maximize=bool(group["maximize"]))
            plan.append((group, params, states, avgs, sqs, steps))
        if all(len(params) == len(group["params"]) for group, params, *_ in plan) and len(plan) == len(opt.param_groups):
            self._plan = plan  # every parameter had a gradient: the next call may reuse these arguments
        self.direct_steps += 1


def zero_grad_(params: Iterable[torch.Tensor]) -> None:
    """``p.grad = None`` for each tensor: ``optimizer.zero_grad(set_to_none=True)`` without its
    Python overhead (a profiler scope and a hook check per call).

    Example:
        >>> w = torch.ones(2, requires_grad=True); w.sum().backward(); zero_grad_([w]); w.grad is None
        True
    """
    for p in params:
        p.grad = None


_STEPPERS: weakref.WeakKeyDictionary[torch.optim.Optimizer, FusedAdamStep] = weakref.WeakKeyDictionary()


def adam_step(opt: torch.optim.Optimizer) -> None:
    """``opt.step()`` through :class:`FusedAdamStep` (the direct fused kernel where it
    applies, ``opt.step()`` otherwise): what the agents call after each backward. One
    stepper per optimiser, kept while the optimiser lives, so the kernel's argument lists
    are built once (and rebuilt when its state changes); an agent whose optimiser
    attribute is replaced (a ``--population``'s fused optimiser) steps the new one."""
    step = _STEPPERS.get(opt)
    if step is None:
        step = _STEPPERS[opt] = FusedAdamStep(opt)
    step()


def clear_grads(opt: torch.optim.Optimizer) -> None:
    """``opt.zero_grad(set_to_none=True)`` without its Python overhead (:func:`zero_grad_`
    of every parameter of ``opt``)."""
    for group in opt.param_groups:
        zero_grad_(group["params"])


class CompiledOrEager:
    """A callable that runs ``torch.compile(fn)`` and, if compiling or its first call fails,
    ``fn`` itself from then on (one ``RuntimeWarning`` naming ``name`` and the error).

    Attributes:
        fn: the eager function.
        name: what the warning calls it.
        compiled: the compiled callable (None when disabled or after a failure).
        failure: the exception that made it fall back (None otherwise).
        first_call_seconds: wall time of the first call (compilation included), None before it.
    """

    def __init__(self, fn: Callable[..., Any], *, enabled: bool = True, name: str | None = None,
                 mode: str | None = None, dynamic: bool | None = False, fullgraph: bool = True,
                 backend: str = "inductor", group: CompileGroup | None = None) -> None:
        if mode not in COMPILE_MODES:
            raise ValueError(f"unknown torch.compile mode {mode!r}; choose one of {COMPILE_MODES}")
        self.fn = fn
        self.name = name or getattr(fn, "__qualname__", repr(fn))
        self.group = group
        if group is not None:
            group.members.append(self)
        self.failure: BaseException | None = None
        self.first_call_seconds: float | None = None
        self._calls = 0
        self.compiled: Callable[..., Any] | None = None
        if enabled:
            try:
                self.compiled = torch.compile(fn, mode=mode, dynamic=dynamic, fullgraph=fullgraph, backend=backend)
            except Exception as exc:  # torch.compile itself raised (an unsupported Python / platform)
                self._fall_back(exc)
        functools.update_wrapper(self, fn)

    @property
    def is_compiled(self) -> bool:
        """Whether calls go to the compiled function."""
        return self.compiled is not None

    def _fall_back(self, exc: BaseException) -> None:
        self.failure, self.compiled = exc, None
        group = self.group
        if group is not None:  # one failure turns the whole group eager, with one warning
            if group.failure is not None:
                return
            group.failure = exc
            for member in group.members:
                member.compiled = None
        what = f"{group.name} ({self.name})" if group is not None else self.name
        warnings.warn(f"torch.compile of {what} failed ({type(exc).__name__}: {str(exc).strip()[:300]}); "
                      "running it eagerly (same numbers, slower)", RuntimeWarning, stacklevel=3)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.compiled is None:
            return self.fn(*args, **kwargs)
        if self._calls > 0:
            return self.compiled(*args, **kwargs)
        t0 = time.perf_counter()
        try:
            out = self.compiled(*args, **kwargs)
        except Exception as exc:  # the first call compiles: no C++ compiler, an inductor / dynamo error
            self._fall_back(exc)
            out = self.fn(*args, **kwargs)
        self.first_call_seconds = time.perf_counter() - t0
        self._calls += 1
        return out


class CompileGroup:
    """Functions compiled together (:class:`CompiledOrEager` ``group=``): the first failure
    of any of them sends all of them eager, with one warning naming the group (a run's
    update is then entirely eager, not part compiled)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.members: list[CompiledOrEager] = []
        self.failure: BaseException | None = None

    @property
    def is_compiled(self) -> bool:
        """Whether the group's calls go to compiled functions (none failed; at least one enabled)."""
        return self.failure is None and any(m.is_compiled for m in self.members)


def compile_or_eager(fn: Callable[..., Any], *, enabled: bool = True, name: str | None = None,
                     mode: str | None = None, dynamic: bool | None = False,
                     fullgraph: bool = True, backend: str = "inductor",
                     group: CompileGroup | None = None) -> CompiledOrEager:
    """``torch.compile(fn, mode=mode, dynamic=dynamic, fullgraph=fullgraph, backend=backend)`` that never crashes a
    run: if compiling or the first (compiling) call raises, it warns once and runs ``fn``
    eagerly from then on. ``enabled=False`` is the eager function behind the same interface.

    ``fullgraph=True`` (the default) makes a graph break an error, and so a fallback with its
    warning, rather than a silently slower split function. Only the first call is guarded:
    an exception of a later call (a shape error in the caller's data) propagates as eagerly.

    Example:
        >>> f = compile_or_eager(lambda x: x * 2 + 1, enabled=False, name="affine")
        >>> f(torch.ones(2)), f.is_compiled
        (tensor([3., 3.]), False)
    """
    return CompiledOrEager(fn, enabled=enabled, name=name, mode=mode, dynamic=dynamic, fullgraph=fullgraph,
                           backend=backend, group=group)


@torch.no_grad()
def polyak_(target: Iterable[torch.Tensor] | nn.Module, source: Iterable[torch.Tensor] | nn.Module,
            tau: float) -> None:
    """``target <- (1 - tau) target + tau source`` in place, as one ``torch._foreach_lerp_``.

    Example:
        >>> t, s = [torch.zeros(2)], [torch.ones(2)]
        >>> polyak_(t, s, 0.25); t
        [tensor([0.2500, 0.2500])]
    """
    tgt: list[torch.Tensor] = list(target.parameters()) if isinstance(target, nn.Module) else list(target)
    src: list[torch.Tensor] = list(source.parameters()) if isinstance(source, nn.Module) else list(source)
    if len(tgt) != len(src):
        raise ValueError(f"target has {len(tgt)} tensors, source {len(src)}")
    torch._foreach_lerp_(tgt, src, tau)


# ----------------------------------------------------------------------------- the FLOP limit


def mlp_flops(dims: Sequence[int], batch: int, *, weight_grad: bool, input_grad: bool | None,
              members: int = 1, backward: bool = True) -> int:
    """Matmul FLOPs (``2 m n k`` per product, biases and activations not counted) of one pass
    of ``members`` MLPs with layer sizes ``dims`` over ``batch`` rows.

    The backward (``backward=True``) adds a product per layer for the weights' gradient
    (``weight_grad``) and one for the input's, except into the first layer when
    ``input_grad`` is False (the data needs none); ``input_grad=None`` means False.

    Example:
        >>> mlp_flops([4, 8, 1], 2, weight_grad=True, input_grad=False, backward=False)
        160
        >>> mlp_flops([4, 8, 1], 2, weight_grad=True, input_grad=False)  # 160 fwd + 160 dW + 32 dX of layer 2
        352
    """
    if len(dims) < 2:
        raise ValueError(f"an MLP needs at least an input and an output size, got {list(dims)}")
    layer = [2 * batch * i * o for i, o in zip(dims[:-1], dims[1:], strict=False)]
    flops = sum(layer)
    if backward:
        if weight_grad:
            flops += sum(layer)
        flops += sum(layer[1:]) + (layer[0] if input_grad else 0)
    return members * flops


def update_flops(obs_dim: int, action_dim: int, hidden: int, layers: int, batch: int, critics: int = 2, *,
                 target_critics: int | None = None, policy_update: bool = True, actor_out: int | None = None) -> int:
    """Matmul FLOPs one SAC-style update executes (what it cannot do with fewer):

    * target: the actor on ``s'`` and ``target_critics`` (default ``critics``) target critics, forward only;
    * critic step: ``critics`` critics forward and backward (weights' gradients, no gradient into the data);
    * actor step (``policy_update``): the actor forward and backward (no gradient into ``s``), and the
      frozen critics forward and backward to the action (no weight gradients).

    ``actor_out`` is the actor's output width (default ``2 action_dim``: mean and log-std;
    TD3's deterministic actor: ``action_dim``). By this count a 64x2 / batch 128
    HalfCheetah update is 22.4 MFLOP (counting every backward as twice its forward, also
    where no gradient flows into the data, gives ~26).

    Example:
        >>> round(update_flops(17, 6, 64, 2, 128) / 1e6, 1)
        22.4
    """
    if target_critics is None:
        target_critics = critics
    actor_dims = [obs_dim] + [hidden] * layers + [actor_out if actor_out is not None else 2 * action_dim]
    critic_dims = [obs_dim + action_dim] + [hidden] * layers + [1]
    target = (mlp_flops(actor_dims, batch, weight_grad=False, input_grad=False, backward=False)
              + mlp_flops(critic_dims, batch, weight_grad=False, input_grad=False, members=target_critics,
                          backward=False))
    critic = mlp_flops(critic_dims, batch, weight_grad=True, input_grad=False, members=critics)
    actor = 0
    if policy_update:
        actor = (mlp_flops(actor_dims, batch, weight_grad=True, input_grad=False)
                 + mlp_flops(critic_dims, batch, weight_grad=False, input_grad=True, members=critics))
    return target + critic + actor


def matmul_rate(shapes: Sequence[tuple[int, int, int, int]], *, seconds: float = 0.3, repeats: int = 5,
                dtype: torch.dtype = torch.float32) -> float:
    """Measured matmul rate in GFLOP/s of the machine it runs on (at torch's current thread count) on
    ``shapes``: each ``(members, m, k, n)`` a ``baddbmm`` of ``members`` ``(m, k) @ (k, n)``
    products (``members = 1``: an ``addmm``), as the networks run them. The median of
    ``repeats`` timings of the whole set, each about ``seconds / repeats`` long.

    Example:
        >>> matmul_rate([(1, 64, 64, 64)], seconds=0.01, repeats=1) > 0
        True
    """
    if not shapes:
        raise ValueError("matmul_rate needs at least one shape")
    ops: list[Callable[[], torch.Tensor]] = []
    flops = 0
    for e, m, k, n in shapes:
        if e == 1:
            x, w, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype), torch.randn(n, dtype=dtype)
            ops.append(functools.partial(torch.addmm, b, x, w))
        else:
            x, w, b = (torch.randn(e, m, k, dtype=dtype), torch.randn(e, k, n, dtype=dtype),
                       torch.randn(e, 1, n, dtype=dtype))
            ops.append(functools.partial(torch.baddbmm, b, x, w))
        flops += 2 * e * m * k * n

    def once() -> None:
        for op in ops:
            op()

    once()
    t0 = time.perf_counter()
    once()
    per = max(time.perf_counter() - t0, 1e-7)
    reps = max(1, int(seconds / repeats / per))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(reps):
            once()
        rates.append(reps * flops / (time.perf_counter() - t0) / 1e9)
    rates.sort()
    return rates[len(rates) // 2]


# ----------------------------------------------------------------------------- SAC's losses as pure functions


def sac_target_value(actor: SquashedGaussianActor, critic_target: nn.Module, next_obs: torch.Tensor, rewards: torch.Tensor,
                     terminated: torch.Tensor, noise: torch.Tensor, weights: torch.Tensor, log_alpha: torch.Tensor,
                     gamma: float) -> torch.Tensor:
    """SAC's soft target ``r + gamma (1 - d) (min_j Qbar_j(s', a') - alpha logp_w(a'|s'))``,
    ``a' = tanh(mean + std * noise)`` (scaled to the box), computed without gradients;
    ``weights``: ACE's causal weights ``(A,)`` (ones: plain SAC). Equals
    ``SACBase.critic_target_value`` when ``noise`` is the ``torch.randn`` draw the actor's
    ``sample`` would make. ``actor``: a :class:`~integrations.common.networks.SquashedGaussianActor`."""
    with torch.no_grad():
        mean, log_std = actor(next_obs)
        nxt = squashed_gaussian(mean, log_std, actor.action_scale, actor.action_bias, noise=noise,
                                tanh_correction=actor.tanh_correction)
        q_next: torch.Tensor = critic_target(next_obs, nxt.action).min(dim=-2).values
        soft = q_next - log_alpha.exp() * causal_log_prob(nxt.log_prob, weights)
        y: torch.Tensor = rewards + gamma * (1.0 - terminated) * soft
        return y


def sac_critic_loss(critic: nn.Module, obs: torch.Tensor, actions: torch.Tensor,
                    target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``sum_j 0.5 MSE(Q_j(s, a), y)`` over the ensemble, and the mean Q (detached); as
    ``SACAgent.critic_loss``."""
    q: torch.Tensor = critic(obs, actions)
    loss = 0.5 * ((q - target.unsqueeze(-2)) ** 2).mean(dim=-1).sum(dim=-1)
    return loss, q.detach().mean()


def sac_actor_loss(actor: SquashedGaussianActor, critic: nn.Module, obs: torch.Tensor, noise: torch.Tensor,
                   weights: torch.Tensor, log_alpha: torch.Tensor,
                   target_entropy: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The actor loss ``alpha logp_w(a|s) - min_j Q_j(s, a)`` (``alpha`` detached) and the
    temperature loss ``-log alpha (logp_w + target entropy)`` (``logp_w`` detached) of one
    policy forward pass; returns ``(actor_loss, alpha_loss, logp_w)`` (the last detached).

    Their sum has, for each of the actor's parameters and ``log alpha``, exactly the gradient
    of its own loss (neither appears in the other's term), so ONE ``backward()`` of the sum
    replaces ``SACBase.actor_step``'s and ``temperature_step``'s two. Call it with the
    critic's parameters frozen (:func:`~integrations.common.networks.frozen`, outside the
    compiled function: the compiled graph then always sees them frozen)."""
    mean, log_std = actor(obs)
    pi = squashed_gaussian(mean, log_std, actor.action_scale, actor.action_bias, noise=noise,
                           tanh_correction=actor.tanh_correction)
    log_prob = causal_log_prob(pi.log_prob, weights)
    q_pi: torch.Tensor = critic(obs, pi.action).min(dim=-2).values
    actor_loss = (log_alpha.detach().exp() * log_prob - q_pi).mean()
    alpha_loss = -(log_alpha * (log_prob.detach() + target_entropy)).mean()
    return actor_loss, alpha_loss, log_prob.detach()
