"""The gradient back-ends of an agent's update, chosen once when the agent is built.

An agent's update is a few losses written once with torch operations (SAC: the soft target,
the critics' MSE, the actor's ``alpha logp_w - Q``, the temperature's; BAC adds V's
expectile loss; TD3 has its own target and actor loss): ``loss.backward()`` on them is the
**autograd** back-end, and the definition of the update. The **closed forms** of
:mod:`integrations.common.analytic` are a second back-end that computes the same values and
gradients without an autograd graph (about a fifth of the operator calls), and
``--compile`` compiles them.

Which back-end runs each loss is decided once, at construction (:func:`choose_plan`), and
said: :class:`GradientPlan` is recorded in ``config.json`` (``"resolved"`` ->
``"gradients"``), printed as a note when a run starts and repeated at its end.

**How a loss earns the closed forms.** The agent lists its steps, each with the closed forms
that may compute it (``agent.gradient_probes(batch)``: loss -> (closed forms, the step), or
loss -> why it has none: a loss of its own, recorded as autograd).
Each step runs on a small probe batch twice from the same parameters, optimiser state and
random streams, once on autograd and once on a closed form, and the closed form is taken
only where the step asked for it (:meth:`~integrations.common.agent.DeclaredState.closed`)
and its outputs and every gradient it leaves equal autograd's (within :data:`TOLERANCE` of
the largest entry; ACE's causal weights set uneven for the probe, so the weighting is
checked too); everything is restored afterwards, so building an
agent consumes no random number. An agent that changes a loss (a policy value of its own, a
target of its own) therefore gets autograd for that loss, with the reason said, and keeps
the closed forms for the others; nothing inspects which class defines which method.

A network replaced later by one the closed forms cannot run (``agent.critic = ...`` with
another layer) is found at the next step (:meth:`integrations.common.agent.DeclaredState.closed`):
one warning, autograd for every loss from then on, the plan updated.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import torch

from integrations.common.analytic import GRADIENTS, Forms, decide_compile
from integrations.common.buffer import Batch

__all__ = ["LOSSES", "TOLERANCE", "GradientPlan", "Probes", "choose_plan", "probe_batch", "GRADIENTS"]

#: The losses an update may have, in the order they are reported.
LOSSES: tuple[str, ...] = ("act", "target", "critic", "actor", "temperature", "value")

#: A closed form equals a step when every output and gradient is within this fraction of
#: the largest absolute entry of autograd's (plus 1e-6). Float32 rounding is ~1e-6 of it for
#: most steps, but the authors' tanh correction ``log(scale (1 - tanh^2 u) + 1e-6)`` loses
#: digits where ``tanh`` saturates (1.3e-4 seen on one initialisation), while a wrong formula
#: is off by a percent or more (a target scaled by 0.9: 5e-3; another reduction: 3e-2).
TOLERANCE = 2e-3

#: What an agent's ``gradient_probes(batch)`` returns: loss -> (the closed forms that may
#: compute it, its step on the batch), or loss -> why it has no closed form.
Probes = dict[str, "tuple[tuple[str, ...], Callable[[], Any]] | str"]

#: Rows of the probe batch (:func:`probe_batch`).
PROBE_ROWS = 16


@dataclass(frozen=True)
class GradientPlan:
    """Which back-end runs each loss of an agent's update.

    ``closed``: loss -> the closed form that runs it; ``autograd``: loss -> why autograd;
    ``compiled``: whether the closed forms are compiled (``--compile``).

    Example:
        >>> plan = GradientPlan(closed={"critic": "ensemble MSE"}, autograd={"actor": "a policy value of its own"})
        >>> plan.uses("critic"), plan.uses("actor")
        (True, False)
        >>> plan.record()
        {'critic': 'closed form (ensemble MSE)', 'actor': 'autograd: a policy value of its own'}
        >>> plan.note()
        'gradients: critic in closed form; actor by autograd (a policy value of its own)'
    """

    closed: Mapping[str, str] = field(default_factory=dict)
    autograd: Mapping[str, str] = field(default_factory=dict)
    compiled: bool = False
    #: the closed forms' matrix products in this dtype (``"bf16"``: ``--precision bf16``), or None
    low: str | None = None

    def uses(self, loss: str) -> bool:
        """Whether ``loss`` runs on the closed forms."""
        return loss in self.closed

    def _order(self) -> list[str]:
        known = [loss for loss in LOSSES if loss in self.closed or loss in self.autograd]
        return known + sorted((set(self.closed) | set(self.autograd)) - set(known))

    def _kind(self, loss: str) -> str:
        """How the closed form of ``loss`` runs: acting is never compiled nor in bfloat16 (one
        row is overhead-bound: compiled, one action took longer; the casts would cost more)."""
        if loss == "act":
            return "closed form"
        return ("closed form, compiled" if self.compiled else "closed form") + (
            f", {self.low} matmuls" if self.low else "")

    def record(self) -> dict[str, str]:
        """Loss -> its back-end in words, as ``config.json`` records it."""
        return {loss: f"{self._kind(loss)} ({self.closed[loss]})" if loss in self.closed
                else f"autograd: {self.autograd[loss]}" for loss in self._order()}

    def note(self) -> str:
        """One line for the start and the end of a run."""
        closed = [loss for loss in self._order() if loss in self.closed]
        how = ", ".join(x for x in ("compiled" if self.compiled else "", f"{self.low} matmuls" if self.low else "") if x)
        if how and "act" in closed:
            how += "; acting eager, in the parameters' dtype"
        parts = [", ".join(closed) + " in closed form" + (f" ({how})" if how else "")] if closed else []
        by_reason: dict[str, list[str]] = {}
        for loss in self._order():
            if loss in self.autograd:
                by_reason.setdefault(self.autograd[loss], []).append(loss)
        parts += [f"{', '.join(losses)} by autograd ({why})" for why, losses in by_reason.items()]
        return "gradients: " + "; ".join(parts)

    def without_closed(self, why: str) -> GradientPlan:
        """This plan with every loss on autograd for ``why``."""
        return replace(self, closed={}, compiled=False, low=None,
                       autograd={**self.autograd, **dict.fromkeys(self.closed, why)})


def probe_batch(agent: Any, rows: int = PROBE_ROWS) -> Batch | None:
    """A small batch of made-up transitions for the agent's shapes (observations and
    rewards standard normal, actions uniform in the actor's box, some terminal), from a
    generator of its own: no random stream of the run is touched. None for an agent without
    flat observations (``obs_dim``) and an actor with a box (``action_scale``, ``action_bias``):
    its update has no closed forms."""
    if not isinstance(getattr(agent, "obs_dim", None), int) or not hasattr(getattr(agent, "actor", None), "action_scale"):
        return None
    gen = torch.Generator().manual_seed(20_240_521)
    dtype = torch.get_default_dtype()
    scale, bias = agent.actor.action_scale, agent.actor.action_bias
    action = (torch.rand(rows, scale.shape[-1], generator=gen, dtype=dtype) * 2.0 - 1.0)
    data = {
        "obs": torch.randn(rows, agent.obs_dim, generator=gen, dtype=dtype),
        "actions": action.to(scale.device) * scale + bias,
        "rewards": torch.randn(rows, generator=gen, dtype=dtype),
        "next_obs": torch.randn(rows, agent.obs_dim, generator=gen, dtype=dtype),
        "terminated": (torch.arange(rows) % 4 == 3).to(dtype),
        "truncated": torch.zeros(rows, dtype=dtype),
    }
    return Batch(**{k: v.to(agent.device) for k, v in data.items()})


# ----------------------------------------------------------------------------- verification


def _parameters(agent: Any) -> list[torch.Tensor]:
    params = [p for net in agent.NETWORKS for p in getattr(agent, net).parameters()]
    return params + [getattr(agent, name) for name in agent.SCALARS]


def _optimizers(agent: Any) -> list[torch.optim.Optimizer]:
    names = [opt for opt in (*agent.NETWORKS.values(), *agent.SCALARS.values()) if opt is not None]
    return [o for o in (getattr(agent, n, None) for n in names) if o is not None]


def _snapshot(agent: Any) -> dict[str, Any]:
    params = _parameters(agent)
    return {
        "params": [p.detach().clone() for p in params],
        "grads": [None if p.grad is None else p.grad.clone() for p in params],
        "optimizers": [_clone(o.state_dict()) for o in _optimizers(agent)],
        "rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state(agent.device) if torch.device(agent.device).type == "cuda" else None,
        "streams": {name: _stream_state(getattr(agent, name)) for name in agent.RNGS},
        "counters": {name: getattr(agent, name) for name in agent.COUNTERS},
    }


def _stream_state(stream: Any) -> Any:
    """A ``torch.Generator``'s or a ``numpy.random.Generator``'s state."""
    return stream.get_state() if isinstance(stream, torch.Generator) else copy.deepcopy(stream.bit_generator.state)


def _clone(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.clone()
    if isinstance(obj, dict):
        return {k: _clone(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clone(v) for v in obj]
    return obj


def _restore(agent: Any, saved: Mapping[str, Any]) -> None:
    with torch.no_grad():
        for p, value, grad in zip(_parameters(agent), saved["params"], saved["grads"], strict=True):
            p.copy_(value)
            p.grad = grad
    for opt, state in zip(_optimizers(agent), saved["optimizers"], strict=True):
        opt.load_state_dict(state)
    torch.set_rng_state(saved["rng"])
    if saved["cuda_rng"] is not None:  # the policy's noise on a GPU comes from its generator
        torch.cuda.set_rng_state(saved["cuda_rng"], agent.device)
    for name, state in saved["streams"].items():
        stream = getattr(agent, name)
        if isinstance(stream, torch.Generator):
            stream.set_state(state)
        else:
            stream.bit_generator.state = state
    for name, value in saved["counters"].items():
        setattr(agent, name, value)


def _tensors(out: Any) -> Iterator[tuple[str, torch.Tensor | None]]:
    """The tensors of a step's return value (nested tuples and dicts), with where they are."""
    if isinstance(out, Mapping):
        for k in sorted(out):
            for where, t in _tensors(out[k]):
                yield f"{k}{where}", t
    elif isinstance(out, (tuple, list)):
        for i, v in enumerate(out):
            for where, t in _tensors(v):
                yield f"[{i}]{where}", t
    elif isinstance(out, torch.Tensor):
        yield "", out.detach()
    elif isinstance(out, (int, float)):
        yield "", torch.tensor(float(out))


def _outcome(agent: Any, step: Callable[[], Any]) -> list[tuple[str, torch.Tensor | None]]:
    for p in _parameters(agent):
        p.grad = None
    out = list(_tensors(step()))
    return out + [(f"gradient {i}", None if p.grad is None else p.grad.detach().clone())
                  for i, p in enumerate(_parameters(agent))]


def _difference(ref: Sequence[tuple[str, torch.Tensor | None]], got: Sequence[tuple[str, torch.Tensor | None]]) -> str | None:
    """Where ``got`` differs from ``ref`` beyond :data:`TOLERANCE` (None: nowhere)."""
    if [w for w, _ in ref] != [w for w, _ in got]:
        return "other outputs"
    for (where, a), (_, b) in zip(ref, got, strict=True):
        if a is None or b is None:
            if (a is None) != (b is None):
                return f"{where or 'output'}: a gradient on one back-end only"
            continue
        if a.shape != b.shape:
            return f"{where or 'output'}: shape {tuple(b.shape)}, not {tuple(a.shape)}"
        err = float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
        scale = float(a.double().abs().max()) if a.numel() else 0.0
        if not math.isfinite(err) or err > TOLERANCE * scale + 1e-6:
            return f"{where or 'output'} off by {err:.2g} (largest entry {scale:.2g})"
    return None


def _verify(agent: Any, loss: str, forms: Sequence[str], step: Callable[[], Any]) -> tuple[str | None, str]:
    """The first of ``forms`` whose step equals autograd's on the probe, or (None, why not)."""
    saved = _snapshot(agent)
    kept = agent.plan
    why = f"no closed form covers {type(agent).__name__}'s {loss} step"
    ace = getattr(agent, "ace", None)
    weights = getattr(ace, "_weights", None)
    if ace is not None and isinstance(weights, torch.Tensor) and weights.numel() > 1:  # uneven, so the probe sees them
        ace._weights = torch.linspace(0.5, 1.5, weights.numel(), dtype=weights.dtype, device=weights.device)
    try:
        agent.plan = GradientPlan(autograd={loss: "probe"})
        ref = _outcome(agent, step)
        _restore(agent, saved)
        for form in forms:
            agent.plan = GradientPlan(closed={loss: form})
            asked: set[str] = set()
            agent.__dict__["_closed_asked"] = asked
            try:
                got = _outcome(agent, step)
            except (ValueError, RuntimeError) as exc:
                why = f"the closed form ({form}) fails: {exc}"
                continue
            finally:
                del agent.__dict__["_closed_asked"]
                _restore(agent, saved)
            if loss not in asked:  # the step never asked for it: its own computation, not SAC's
                why = f"{type(agent).__name__}'s {loss} step does not take the closed forms"
                break
            off = _difference(ref, got)
            if off is None:
                return form, ""
            if why.startswith("no closed form"):  # the first form's difference says most
                why = (f"{type(agent).__name__}'s {loss} step equals no closed form "
                       f"({', '.join(forms)}; {form}: {off})")
    finally:
        agent.plan = kept
        _restore(agent, saved)
        if ace is not None and isinstance(weights, torch.Tensor):
            ace._weights = weights
    return None, why


def _choose_one(agent: Any, cfg: Any, loss: str, probe: Any, why_not: str | None, closed: dict[str, str],
                autograd: dict[str, str], own: dict[str, str]) -> None:
    """:func:`choose_plan` for one loss of ``agent.gradient_probes``."""
    if isinstance(probe, str):  # a loss of the agent's own, with no closed form: why
        own[loss] = probe
        return
    forms, step = probe
    if cfg.gradients == "autograd":
        autograd[loss] = "--gradients autograd"
    elif why_not is not None:
        autograd[loss] = why_not
    else:
        form, why = _verify(agent, loss, forms, step)
        if form is None:
            autograd[loss] = why
        else:
            closed[loss] = form


@contextlib.contextmanager
def _full_precision(agent: Any) -> Iterator[None]:
    """``agent.cfg`` with ``--precision bf16`` read as fp32 meanwhile (no autocast, float32 stacks)."""
    cfg = agent.cfg
    if getattr(cfg, "precision", "fp32") != "bf16":
        yield
        return
    agent.cfg = replace(cfg, precision="fp32")
    try:
        yield
    finally:
        agent.cfg = cfg


def choose_plan(agent: Any, cfg: Any, structure: Callable[[Any], str | None]) -> tuple[GradientPlan, Forms]:
    """Settle ``--gradients`` and ``--compile`` for ``agent``: each loss of
    ``agent.gradient_probes`` on the closed forms where one equals it (see the module
    docstring), else on autograd with the reason; ``structure(agent)``: why no closed form can
    run at all (the networks, the precision), or None.

    ``--gradients analytic`` raises ``ValueError`` naming a probed loss that would take
    autograd (a loss the agent says has no closed form, a string in place of its probe, takes
    autograd under every choice); ``--gradients autograd`` runs everything on autograd. ``--compile``:
    :func:`~integrations.common.analytic.decide_compile` (a warning when it asked for
    compiling and nothing runs on the closed forms)."""
    import warnings

    batch = probe_batch(agent)
    probes = agent.gradient_probes(batch) if batch is not None else {}
    if not probes:  # an update without closed forms (and maybe without --gradients): nothing to choose
        return GradientPlan(), Forms(compiled=False)
    if cfg.gradients not in GRADIENTS:
        raise ValueError(f"--gradients must be one of {', '.join(GRADIENTS)}, got {cfg.gradients!r}")
    why_not = structure(agent) if probes and cfg.gradients != "autograd" else None
    closed: dict[str, str] = {}
    autograd: dict[str, str] = {}
    own: dict[str, str] = {}
    precision = getattr(cfg, "precision", "fp32")
    with _full_precision(agent):  # the probe compares formulas: bf16's rounding is not a difference of formula
        for loss, probe in probes.items():
            _choose_one(agent, cfg, loss, probe, why_not, closed, autograd, own)
    agent.__dict__.pop("_stacks", None)  # the probe's float32 stacks
    if cfg.gradients == "analytic" and autograd:
        loss, why = next(iter(autograd.items()))
        raise ValueError(f"--gradients analytic: the {loss} step has no closed form: {why}; "
                         "use --gradients auto or autograd")
    autograd |= own
    updates = int(getattr(cfg, "total_steps", 0)) * int(getattr(cfg, "updates_per_step", 1))
    reason = None if closed else (next(iter(autograd.values()), "no closed forms"))
    compiled, note = decide_compile(getattr(cfg, "compile", "off"), reason, updates)
    if note is not None:
        warnings.warn(f"{type(agent).__name__}: {note}", RuntimeWarning, stacklevel=3)
    low = "bf16" if precision == "bf16" and closed else None
    return GradientPlan(closed=closed, autograd=autograd, compiled=compiled, low=low), Forms(compiled=compiled)
