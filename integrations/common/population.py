"""Population training: ``P`` independent agents in one process, every network batched.

A study of ten seeds runs ten copies of small networks whose updates cost per-operation
overhead, not arithmetic. A population stacks the ``P`` agents' networks along a leading
axis, as :class:`~integrations.common.networks.EnsembleCritic` stacks critics, so one
kernel serves every agent (``--population P`` on ``sac_ace.py``, ``redq_ace.py``,
``bac_ace.py``, ``td3_ace.py``).

How it stays exact and uses the agents' own code:

1. **Members are ordinary agents.** Member ``k`` is the agent a ``P = 1`` run with seed
   ``seed + k`` builds (under that seed, so its initial networks are that run's), with its
   own environment, replay buffer, causal weights (its ``ACE`` object), temperature and
   reset schedule.
2. **Fused networks.** :func:`stack_modules` builds one network per role (actor, critics,
   targets) whose every ``nn.Linear`` is an ``EnsembleLinear`` of ``P`` members (an
   ``EnsembleLinear`` of ``E`` critics becomes one of ``P E``), initialised from the members'
   weights. :func:`bind_members` then makes each member's parameters *views* of its slice
   of the fused ones, so whatever touches a member (its soft reset, its evaluation, its
   ``state_dict``) reads and writes the fused storage.
3. **One update, the agent's own.** The fused agent is the agent class itself (same
   ``learn``, same losses) on fused networks and a stacked batch ``(P, B, .)``; its losses
   are per agent ``(P,)`` and their sum is differentiated, so each member's parameters get
   exactly its own loss's gradient. :class:`PopulationAdam` is Adam with a step count per
   member (a member's soft reset restarts its own bias correction only).
4. **Own random streams.** Minibatches come from each member's buffer (seeded ``seed + k``),
   policy noise from a generator per member (``torch.Generator`` seeded ``seed + k``,
   drawn in the order a ``P = 1`` run draws from torch's global generator), random actions
   and environments as in a ``P = 1`` run with that seed. Member ``k`` therefore follows the
   ``P = 1`` run of seed ``seed + k`` up to floating-point reassociation (batched kernels
   sum in another order); ``tests/test_population.py`` holds it to that.

Limits: the global numpy and Python generators are shared (no agent here draws from them
while training; an estimator that did would couple the members); a population runs its
members in lockstep, so they share ``total_steps`` and the update schedule.
"""

from __future__ import annotations

import copy
import dataclasses
import random
from collections.abc import Callable, Iterator, Mapping, MutableMapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from torch import nn

from integrations.common.buffer import BATCH_FIELDS, Batch, ReplayBuffer, as_batch_tensor
from integrations.common.fast import HAS_FUSED_ADAM, fused_adam_
from integrations.common.networks import EnsembleLinear

if TYPE_CHECKING:
    from integrations.common.runtime.console import Figures

__all__ = [
    "stack_modules", "bind_members", "MemberLink", "PopulationAdam", "FusedOptimizerState", "PopulationACE",
    "PopulationBuffer", "MemberMetrics", "split_metrics", "fuse_agents", "Population", "MemberAgent", "train_population",
    "train_population_of",
    "member_configs",
]


@dataclass
class MemberLink:
    """One member parameter and the slice of the fused parameter it is a view of."""

    member: torch.Tensor  #: the member's parameter (its ``.data`` is a view of ``fused``)
    fused: torch.Tensor  #: the fused parameter, leading axis ``P`` or ``P E``
    view: Callable[[torch.Tensor], torch.Tensor]  #: fused-shaped tensor -> the member's view of it
    index: int  #: the member


def _batched_layers(module: nn.Module) -> list[str]:
    return [name for name, m in module.named_modules() if isinstance(m, (nn.Linear, EnsembleLinear))]


def stack_modules(members: Sequence[nn.Module]) -> nn.Module:
    """One module computing all ``members`` at once, initialised from their weights.

    A deep copy of ``members[0]`` whose every ``nn.Linear(in, out)`` becomes an
    :class:`EnsembleLinear` of ``P = len(members)`` (member ``k``'s weight transposed, as
    ``EnsembleLinear`` stores ``(in, out)``), and every ``EnsembleLinear`` of ``E`` members
    one of ``P E`` (member ``k`` owning rows ``k E .. (k + 1) E - 1``). Inputs then carry a
    leading population axis ``(P, B, .)``. An :class:`~integrations.common.networks.EnsembleCritic`
    gets ``population = P``.

    Raises:
        ValueError: members of different structure or shapes, a parameter outside a linear
            layer (it could not be batched), a linear layer without bias, or buffers that
            differ between members (e.g. different action boxes).

    Example:
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> nets = [nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2)) for _ in range(5)]
        >>> fused = stack_modules(nets)
        >>> x = torch.randn(5, 7, 3)
        >>> torch.allclose(fused(x)[2], nets[2](x[2]), atol=1e-6)
        True
    """
    if len(members) < 1:
        raise ValueError("a population needs at least one member")
    first = members[0]
    names = _batched_layers(first)
    for k, m in enumerate(members[1:], 1):
        if _batched_layers(m) != names or [n for n, _ in m.named_parameters()] != [n for n, _ in first.named_parameters()]:
            raise ValueError(f"member {k} does not have member 0's structure")
    layer_params = {f"{n}.{p}" if n else p for n in names for p in ("weight", "bias")}
    loose = [n for n, _ in first.named_parameters() if n not in layer_params]
    if loose:
        raise ValueError(f"cannot batch parameters outside linear layers: {loose}")
    for name, buf in first.named_buffers():
        for k, m in enumerate(members[1:], 1):
            if not torch.equal(buf, m.get_buffer(name)):
                raise ValueError(f"buffer {name!r} differs between member 0 and member {k}")
    p = len(members)
    fused = copy.deepcopy(first)
    with torch.no_grad(), torch.random.fork_rng(devices=[]):  # building layers must not draw from the global RNG
        for name in names:
            # _batched_layers names the nn.Linear and EnsembleLinear layers
            layers = [cast("nn.Linear | EnsembleLinear", m.get_submodule(name)) for m in members]
            ref = layers[0]
            if getattr(ref, "bias", None) is None:
                raise ValueError(f"linear layer {name!r} has no bias: cannot batch it")
            if isinstance(ref, EnsembleLinear):
                new = EnsembleLinear(p * ref.ensemble_size, ref.in_features, ref.out_features)
                new.weight.copy_(torch.cat([lay.weight for lay in layers]))
                new.bias.copy_(torch.cat([lay.bias for lay in layers]))
            else:
                new = EnsembleLinear(p, ref.in_features, ref.out_features)
                new.weight.copy_(torch.stack([lay.weight.t() for lay in layers]))
                new.bias.copy_(torch.stack([lay.bias for lay in layers]).unsqueeze(1))
            new = new.to(device=ref.weight.device, dtype=ref.weight.dtype)
            for shape in {tuple(lay.weight.shape) for lay in layers}:
                if shape != tuple(ref.weight.shape):
                    raise ValueError(f"layer {name!r} has shapes that differ between members")
            new.requires_grad_(ref.weight.requires_grad)  # a target network stays frozen
            parent_name, _, child = name.rpartition(".")
            parent = fused.get_submodule(parent_name) if parent_name else fused
            if not child:  # the module itself is one linear layer
                fused = new
            else:
                setattr(parent, child, new)
    if hasattr(fused, "population"):
        cast(Any, fused).population = p  # an EnsembleCritic's int (Module.__setattr__ is typed for tensors, modules)
    return fused


def bind_members(fused: nn.Module, members: Sequence[nn.Module]) -> list[MemberLink]:
    """Make every member parameter a view of its slice of the fused module's (in place).

    After this, in-place changes through a member (a soft reset's blend, ``load_state_dict``)
    change the fused parameters and the other way round; the member modules stay usable on
    their own (``member(x)`` computes with the fused weights). Returns the links, used to
    hand the fused gradients to the members (:func:`share_grads`) and to view optimiser
    state (:class:`FusedOptimizerState`).
    """
    links: list[MemberLink] = []
    single = isinstance(fused, EnsembleLinear) and not isinstance(members[0], EnsembleLinear)
    for name in _batched_layers(members[0]):
        # stack_modules made every layer _batched_layers names an EnsembleLinear
        fused_layer = cast(EnsembleLinear, fused if single else fused.get_submodule(name))
        for k, m in enumerate(members):
            layer = cast("nn.Linear | EnsembleLinear", m.get_submodule(name))
            pairs: list[tuple[torch.Tensor, torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]]
            if isinstance(layer, EnsembleLinear):
                e = layer.ensemble_size

                def view(t: torch.Tensor, k: int = k, e: int = e) -> torch.Tensor:
                    return t[k * e:(k + 1) * e]

                pairs = [(layer.weight, fused_layer.weight, view), (layer.bias, fused_layer.bias, view)]
            else:

                def weight_view(t: torch.Tensor, k: int = k) -> torch.Tensor:
                    return t[k].t()

                def bias_view(t: torch.Tensor, k: int = k) -> torch.Tensor:
                    return t[k, 0]

                pairs = [(layer.weight, fused_layer.weight, weight_view), (layer.bias, fused_layer.bias, bias_view)]
            for member_p, fused_p, v in pairs:
                member_p.data = v(fused_p.data)
                links.append(MemberLink(member_p, fused_p, v, k))
    return links


def share_grads(links: Sequence[MemberLink]) -> None:
    """Give each member parameter its view of the fused gradient (None where it has none),
    so per-member gradient dormancy (Definition 3.1) reads the member's own gradients."""
    for link in links:
        g = link.fused.grad
        link.member.grad = None if g is None else link.view(g)


class PopulationAdam(torch.optim.Optimizer):
    """Adam (Kingma & Ba 2015; ``torch.optim.Adam``'s update without weight decay or
    amsgrad) on fused parameters of ``population`` members, with one step count per member.

    Adam is elementwise, so on a parameter whose leading axis holds the members (``P`` or
    ``P E`` rows) one Adam is ``P`` independent ones, except for the bias correction, which
    needs each member's own step count: after a member's optimiser state is cleared (its
    soft reset, :meth:`clear_member`) its moments restart at zero and its corrections at
    step 1, the others' are untouched. ``tests/test_population.py`` checks it against
    ``torch.optim.Adam`` per member.
    """

    def __init__(self, params: Any, population: int, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        if population < 1:
            raise ValueError(f"population must be >= 1, got {population}")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps))
        self.population = int(population)
        #: parameter-group steps taken by the fused kernel (:meth:`_fused_step`); the others
        #: took the per-member path
        self.fused_steps = 0
        for group in self.param_groups:
            for p in group["params"]:
                if p.dim() == 0 or p.shape[0] % self.population:
                    raise ValueError(f"a parameter of shape {tuple(p.shape)} has no leading axis of "
                                     f"{self.population} members")

    def _state(self, p: torch.Tensor) -> dict[str, Any]:
        state: dict[str, Any] = self.state[p]
        if not state:
            n = self.population
            state["step"] = np.zeros(n)  # one step count per member (float64, as torch's Python-side count)
            state["exp_avg"] = torch.zeros_like(p, memory_format=torch.contiguous_format)
            state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.contiguous_format)
            state["views"] = (state["exp_avg"].view(n, -1), state["exp_avg_sq"].view(n, -1))
        return state

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """One Adam step of every member (:meth:`direct_step`), after ``closure`` if given."""
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        self.direct_step()
        return loss

    @torch.no_grad()
    def direct_step(self) -> None:
        """One Adam step of every member, without ``Optimizer.step``'s wrapper (its hooks and
        profiler scope; :func:`integrations.common.fast.adam_step` calls this when no hook is
        registered): Adam's fused kernel where the members share their step counts
        (:meth:`_fused_step`), else the moments with ``torch._foreach`` ops over all
        parameters at once and the bias corrections per member (one ``(P, 1)`` factor per
        parameter, shared by the parameters whose members are at the same steps)."""
        n = self.population
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            lr, eps = group["lr"], group["eps"]
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            if self._fused_step(params, lr, beta1, beta2, eps):
                continue
            cache: dict[tuple[bytes, Any, Any], tuple[torch.Tensor, torch.Tensor]] = {}
            step_sizes, bc2_sqrts, flat, grads, avgs, avg_sqs = [], [], [], [], [], []
            for p in params:
                state = self._state(p)
                step = state["step"]
                step += 1.0
                key = (step.tobytes(), p.device, p.dtype)
                if key not in cache:  # per-member corrections, as torch's Adam computes them (float64)
                    bc1 = 1.0 - beta1 ** step
                    bc2 = 1.0 - beta2 ** step
                    cache[key] = (torch.from_numpy(lr / bc1).to(device=p.device, dtype=p.dtype).view(n, 1),
                                  torch.from_numpy(np.sqrt(bc2)).to(device=p.device, dtype=p.dtype).view(n, 1))
                step_size, bc2_sqrt = cache[key]
                step_sizes.append(step_size)
                bc2_sqrts.append(bc2_sqrt)
                flat.append(p.view(n, -1))
                grads.append(p.grad.reshape(n, -1))
                avgs.append(state["views"][0])
                avg_sqs.append(state["views"][1])
            torch._foreach_lerp_(avgs, grads, 1.0 - beta1)
            torch._foreach_mul_(avg_sqs, beta2)
            torch._foreach_addcmul_(avg_sqs, grads, grads, value=1.0 - beta2)
            denom = torch._foreach_sqrt(avg_sqs)
            torch._foreach_div_(denom, bc2_sqrts)
            torch._foreach_add_(denom, eps)
            update = torch._foreach_mul(avgs, step_sizes)
            torch._foreach_div_(update, denom)
            torch._foreach_sub_(flat, update)

    def _fused_step(self, params: list[torch.Tensor], lr: float, beta1: float, beta2: float, eps: float) -> bool:
        """The step of ``params`` as one call of Adam's fused kernel (``torch._fused_adam_``,
        the kernel a ``P = 1`` run's fused ``torch.optim.Adam`` uses), when it applies: every
        member of a parameter at the same step count (the members of a population reset
        together, so this is the rule; a parameter whose members' counts differ, after one
        member's state was cleared alone, takes the per-member path) and one device and
        dtype. Returns whether it stepped."""
        if not HAS_FUSED_ADAM or len({(p.device, p.dtype) for p in params}) != 1:
            return False
        states = [self._state(p) for p in params]
        counts = [s["step"] for s in states]
        if any(c.min() != c.max() for c in counts):
            return False
        tensors: dict[float, torch.Tensor] = {}  # one step tensor per distinct count
        steps = []
        for c in counts:
            c += 1.0
            value = float(c[0])
            if value not in tensors:
                tensors[value] = torch.tensor(value, dtype=torch.float32, device=params[0].device)
            steps.append(tensors[value])
        fused_adam_(params, [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states], steps,
                    lr=float(lr), betas=(beta1, beta2), eps=eps)
        self.fused_steps += 1
        return True

    def clear_member(self, p: torch.Tensor, member: int) -> None:
        """Forget member ``member``'s Adam state of the fused parameter ``p`` (moments and step)."""
        state = self.state.get(p)
        if not state:
            return
        n = self.population
        state["exp_avg"].view(n, -1)[member].zero_()
        state["exp_avg_sq"].view(n, -1)[member].zero_()
        state["step"][member] = 0.0


class FusedOptimizerState(MutableMapping[torch.Tensor, dict[str, torch.Tensor]]):
    """A member optimiser's ``state``, read from and written to a :class:`PopulationAdam`.

    Installed as ``member_optimizer.state`` (a ``torch.optim.Adam`` built by the member and
    never stepped), so that what the member does with its optimiser acts on its slice of the
    fused one: a soft reset clearing the policy's state (``del optim.state[p]``) clears that
    member's moments and step only, and ``member_optimizer.state_dict()`` is an ordinary
    ``torch.optim.Adam`` state dict of the member (a ``P = 1`` run can load it).
    """

    def __init__(self, fused: PopulationAdam, links: Sequence[MemberLink]) -> None:
        self.fused = fused
        self.links = {id(link.member): link for link in links}

    def _link(self, p: Any) -> MemberLink | None:
        return self.links.get(id(p)) if isinstance(p, torch.Tensor) else None

    def __contains__(self, p: object) -> bool:
        link = self._link(p)
        if link is None:
            return False
        state = self.fused.state.get(link.fused)
        return state is not None and bool(state) and float(state["step"][link.index]) > 0

    def __getitem__(self, p: Any) -> dict[str, torch.Tensor]:
        if p not in self:
            raise KeyError("no optimiser state for this parameter")
        link = self._link(p)
        assert link is not None
        state = self.fused.state[link.fused]  # its "views" entry is the fused optimiser's own
        return {"step": torch.tensor(float(state["step"][link.index]), dtype=torch.float32),
                "exp_avg": link.view(state["exp_avg"]), "exp_avg_sq": link.view(state["exp_avg_sq"])}

    def __setitem__(self, p: Any, value: dict[str, torch.Tensor]) -> None:
        link = self._link(p)
        if link is None:
            raise KeyError("not a parameter of this member")
        state = self.fused._state(link.fused)
        with torch.no_grad():
            link.view(state["exp_avg"]).copy_(value["exp_avg"])
            link.view(state["exp_avg_sq"]).copy_(value["exp_avg_sq"])
        state["step"][link.index] = float(value["step"])

    def __delitem__(self, p: Any) -> None:
        if p not in self:
            raise KeyError("no optimiser state for this parameter")
        link = self._link(p)
        assert link is not None
        self.fused.clear_member(link.fused, link.index)

    def __iter__(self) -> Iterator[torch.Tensor]:
        return iter([link.member for link in self.links.values() if link.member in self])

    def __len__(self) -> int:
        return sum(1 for _ in self)


def attach_member_optimizer(member_opt: torch.optim.Optimizer, fused: PopulationAdam,
                            links: Sequence[MemberLink]) -> None:
    """Point ``member_opt.state`` at the member's slice of ``fused`` (see
    :class:`FusedOptimizerState`); also after ``member_opt.load_state_dict``, which replaces
    ``state`` with a plain dict: what it loaded is written into the fused state first."""
    view = FusedOptimizerState(fused, links)
    loaded = member_opt.state
    if not isinstance(loaded, FusedOptimizerState):
        for p, value in list(loaded.items()):
            if value:
                view[p] = value
    member_opt.state = view  # type: ignore[assignment]


class PopulationACE:
    """The fused agent's ``ace``: the members' :class:`ace_plug.ACE` objects behind the
    calls an agent's update makes (``log_prob`` for SAC's family, ``noise_std`` for TD3's,
    ``after_actor_backward``), and nothing else (each member's own ACE answers for its
    weights, fits, dormancy and resets).

    ``log_prob`` weights member ``k``'s per-dimension log-probabilities by member ``k``'s
    causal weights (Eq. 2, each agent its own ``w``); ``after_actor_backward`` hands the
    fused policy gradients to the members and runs each member's dormancy measurement and
    soft reset (Eq. 4) on its own slice, returning one event (or None) per member (the
    gradients are handed over only at an update where some member measures:
    :meth:`ace_plug.ACE.measures_next`).
    """

    def __init__(self, members: Sequence[Any], actor_links: Sequence[MemberLink]) -> None:
        self.members = list(members)
        self.actor_links = list(actor_links)
        self._ids: list[int] = []
        self._stacked: torch.Tensor | None = None

    @property
    def weights(self) -> torch.Tensor:
        """``(P, dim A)``: each member's causal weights (restacked only after a member refits)."""
        current = [m.weights for m in self.members]
        ids = [id(w) for w in current]
        if ids != self._ids or self._stacked is None:
            self._stacked, self._ids = torch.stack(current), ids
        return self._stacked

    @property
    def updates(self) -> int:
        """Policy updates so far: the members' (in lockstep, so member 0's)."""
        return int(self.members[0].updates)

    @updates.setter
    def updates(self, value: int) -> None:
        for m in self.members:
            m.updates = int(value)

    def noise_std(self, base_std: float, **options: Any) -> torch.Tensor:
        """``(P, 1, dim A)``: each member's causally scaled noise std
        (:meth:`ace_plug.ACE.noise_std`), shaped to broadcast over a ``(P, B, dim A)`` batch."""
        return torch.stack([m.noise_std(base_std, **options) for m in self.members]).unsqueeze(1)

    def log_prob(self, per_dim_log_prob: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
        """``sum_i w_{k,i} log pi_k(a_i|s)`` for every member ``k``: ``(P, B, A)`` -> ``(P, B)``."""
        return (per_dim_log_prob * self.weights.unsqueeze(1)).sum(dim=-1, keepdim=keepdim)

    def after_actor_backward(self) -> list[Any]:
        if any(m.measures_next() for m in self.members):  # only then do the members read their gradients
            share_grads(self.actor_links)
        return [m.after_actor_backward() for m in self.members]

    def close(self) -> None:
        for m in self.members:
            m.close()


class PopulationBuffer:
    """The members' replay buffers sampled together: ``sample`` draws each member's minibatch
    indices from its own buffer's generator (as a ``P = 1`` run draws them) and returns the
    stacked batch ``(P, B, .)``.

    When the members' buffers are plain :class:`ReplayBuffer` s of one shape, their storage
    is moved into one ``(P, capacity, .)`` array per field, each member's buffer keeping a
    view of its row (so its ``add``, ``state_dict`` and ``load_state_dict`` work unchanged):
    a sample is then one gather per field for all members, not ``P`` gathers and a stack.
    Other buffers (RND's :class:`~integrations.common.rnd.IntrinsicRewardBuffer`) are
    sampled one by one and stacked.
    """

    def __init__(self, buffers: Sequence[ReplayBuffer]) -> None:
        self.buffers = list(buffers)
        self.stacked: dict[str, np.ndarray[Any, Any]] | None = None
        shapes = {(b.capacity, b.obs_dim, b.action_dim, b.obs_dtype) for b in self.buffers if type(b) is ReplayBuffer}
        if len(shapes) == 1 and all(type(b) is ReplayBuffer for b in self.buffers):
            self.stacked = {}
            for f in BATCH_FIELDS:
                first = getattr(self.buffers[0], f)
                stacked = np.zeros((len(self.buffers), *first.shape), dtype=first.dtype)
                for k, b in enumerate(self.buffers):  # one member's copy at a time: the peak is one buffer more
                    stacked[k] = getattr(b, f)
                    setattr(b, f, stacked[k])
                self.stacked[f] = stacked
            #: member k's row r is row k * capacity + r of each field's (P * capacity, .) view
            self._offsets = (np.arange(len(self.buffers)) * self.buffers[0].capacity)[:, None]
            self._flat = {f: a.reshape(-1, *a.shape[2:]) for f, a in self.stacked.items()}

    def __len__(self) -> int:
        return min(len(b) for b in self.buffers)

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        if self.stacked is None:
            batches = [b.sample(batch_size, device) for b in self.buffers]
            return Batch(*(torch.stack(parts) for parts in zip(*batches, strict=True)))
        if any(b.size == 0 for b in self.buffers):
            raise ValueError("cannot sample from an empty replay buffer")
        idx = np.stack([b.rng.integers(0, b.size, size=batch_size) for b in self.buffers])  # ReplayBuffer.sample's draw
        flat = (idx + self._offsets).ravel()
        p = len(self.buffers)
        return Batch(*(as_batch_tensor(self._flat[f].take(flat, axis=0).reshape(p, batch_size, *self._flat[f].shape[1:]),
                                       device) for f in BATCH_FIELDS))


class MemberMetrics(Mapping[str, Any]):
    """Member ``k``'s metrics of a fused update, split only when read: a ``(P,)`` tensor
    gives its ``k``-th entry, a list (per-member reset metrics) its ``k``-th item (None:
    the key is absent), anything else is shared. The loop keeps the last update's metrics
    and reads them at a logged row, so most updates' metrics are never split."""

    __slots__ = ("_metrics", "_k", "_p")

    def __init__(self, metrics: dict[str, Any], k: int, population: int) -> None:
        self._metrics, self._k, self._p = metrics, k, population

    def _per_member(self, value: Any) -> bool:
        if isinstance(value, torch.Tensor):
            return value.dim() == 1 and value.shape[0] == self._p
        return isinstance(value, list) and len(value) == self._p

    def __getitem__(self, key: str) -> Any:
        value = self._metrics[key]
        if not self._per_member(value):
            return value
        item = value[self._k]
        if item is None:
            raise KeyError(key)
        return item

    def __iter__(self) -> Iterator[str]:
        return (key for key, value in self._metrics.items()
                if not (isinstance(value, list) and self._per_member(value) and value[self._k] is None))

    def __len__(self) -> int:
        return sum(1 for _ in self)


def split_metrics(metrics: dict[str, Any], population: int) -> list[MemberMetrics]:
    """One metrics mapping per member from the fused update's (:class:`MemberMetrics`:
    split when read)."""
    return [MemberMetrics(metrics, k, population) for k in range(population)]


@dataclass
class FusedParts:
    """What :func:`fuse` built: the fused modules by attribute and their member links."""

    modules: dict[str, nn.Module] = field(default_factory=dict)
    links: dict[str, list[MemberLink]] = field(default_factory=dict)


def fuse_agents(members: Sequence[Any], networks: dict[str, str | None], scalars: dict[str, str | None]) -> Any:
    """The fused agent of ``members``: a shallow copy of ``members[0]`` whose networks
    (``networks``: attribute -> its optimiser's attribute, or None for a target network)
    and learned scalars (``scalars``: e.g. ``{"log_alpha": "alpha_opt"}``) are the fused
    ones, with a :class:`PopulationAdam` per optimiser and a :class:`PopulationACE`.

    Every member's networks, scalars and optimisers become views of their slices
    (:func:`bind_members`, :func:`attach_member_optimizer`), so the members stay the
    bookkeeping agents (evaluation, progress, ``state_dict``) and the fused agent runs the
    class's own update on all of them at once.
    """
    p = len(members)
    fused = copy.copy(members[0])
    parts = FusedParts()
    for attr, opt_attr in networks.items():
        mods = [getattr(m, attr) for m in members]
        fm = stack_modules(mods)
        links = bind_members(fm, mods)
        setattr(fused, attr, fm)
        parts.modules[attr], parts.links[attr] = fm, links
        if opt_attr is not None:
            _fuse_optimizer(fused, members, opt_attr, list(fm.parameters()), links, p)
    for attr, opt_attr in scalars.items():
        values = [getattr(m, attr) for m in members]
        if any(v.dim() != 0 for v in values):
            raise ValueError(f"{attr} must be a scalar tensor to be fused")
        stacked = torch.stack([v.detach() for v in values]).view(p, 1).clone().requires_grad_(values[0].requires_grad)
        links = []
        for k, v in enumerate(values):
            v.data = stacked.data[k, 0]

            def scalar_view(t: torch.Tensor, k: int = k) -> torch.Tensor:
                return t[k, 0]

            links.append(MemberLink(v, stacked, scalar_view, k))
        setattr(fused, attr, stacked)
        parts.links[attr] = links
        if opt_attr is not None:
            _fuse_optimizer(fused, members, opt_attr, [stacked], links, p)
    fused.population_parts = parts
    return fused


def _fuse_optimizer(fused: Any, members: Sequence[Any], opt_attr: str, params: list[torch.Tensor],
                    links: Sequence[MemberLink], p: int) -> None:
    ref = getattr(members[0], opt_attr)
    group = ref.param_groups[0]
    if group.get("weight_decay", 0) or group.get("amsgrad", False) or group.get("maximize", False):
        raise ValueError(f"{opt_attr}: a population supports plain Adam only")
    fopt = PopulationAdam(params, p, lr=group["lr"], betas=group["betas"], eps=group["eps"])
    setattr(fused, opt_attr, fopt)
    fused.population_optimizer_links = {**getattr(fused, "population_optimizer_links", {}), opt_attr: list(links)}
    for k, m in enumerate(members):
        attach_member_optimizer(getattr(m, opt_attr), fopt, [link for link in links if link.index == k])


def _cloned(state: Any) -> Any:
    """``state`` with every tensor copied: a member's tensors are views of the fused ones,
    and ``torch.save`` of a view writes the whole fused storage."""
    if isinstance(state, torch.Tensor):
        return state.detach().clone()
    if isinstance(state, dict):
        return type(state)((k, _cloned(v)) for k, v in state.items())
    if isinstance(state, list):
        return [_cloned(v) for v in state]
    if isinstance(state, tuple):
        return tuple(_cloned(v) for v in state)
    return state


class Population:
    """``P`` agents of one class trained together (see the module docstring).

    Args:
        members: the member agents, member ``k`` built as a ``P = 1`` run of seed
            ``seed + k`` builds it.
        buffers: their replay buffers.
        networks, scalars: what :func:`fuse_agents` fuses (the agent class's
            ``NETWORKS`` / ``SCALARS``).
        counters: the update counters the fused agent advances and each member's
            ``state_dict`` reports (``COUNTERS``).
        seeds: member ``k``'s seed: its policy-noise generator starts there.
    """

    def __init__(self, members: Sequence[Any], buffers: Sequence[ReplayBuffer], *, networks: dict[str, str | None],
                 scalars: dict[str, str | None], counters: Sequence[str], seeds: Sequence[int]) -> None:
        if len(members) < 2:
            raise ValueError("a population needs at least 2 members (P = 1 is the plain agent)")
        self.members = list(members)
        self.size = len(self.members)
        self.counters = tuple(counters)
        self.fused = fuse_agents(self.members, networks, scalars)
        device = next(self.fused.actor.parameters()).device
        self.device = device
        self.generators = [torch.Generator(device=device).manual_seed(int(s)) for s in seeds]
        self.fused.actor.generators = self.generators
        self.fused.ace = PopulationACE([m.ace for m in self.members], self.fused.population_parts.links["actor"])
        self.buffer = PopulationBuffer(buffers)
        self.fused.bind_population(self.members)  # what the class keeps per member besides networks
        #: optimiser attribute -> the fused PopulationAdam
        self.optimizers: dict[str, PopulationAdam] = {
            opt: getattr(self.fused, opt) for opt in {**networks, **scalars}.values() if opt is not None}

    @torch.no_grad()
    def act(self, observations: Sequence[np.ndarray[Any, Any]]) -> list[np.ndarray[Any, Any]]:
        """Every member's exploring action for its observation, one batched forward pass
        (the class's ``act_members``); member ``k``'s noise from its own generator, as a
        ``P = 1`` run's ``act`` draws it."""
        return list(self.fused.act_members(self._observations(observations), self.members))

    @torch.no_grad()
    def act_deterministic(self, observations: Sequence[np.ndarray[Any, Any]]) -> list[np.ndarray[Any, Any]]:
        """Every member's deterministic action (its evaluation policy), one batched forward
        pass: how :func:`~integrations.common.runtime.training.train_runs` evaluates the members together
        (:func:`~integrations.common.runtime.evaluation.evaluate_together`)."""
        return list(self.fused.act_members(self._observations(observations), self.members, deterministic=True))

    def _observations(self, observations: Sequence[np.ndarray[Any, Any]]) -> torch.Tensor:
        return torch.as_tensor(np.stack([np.asarray(o, dtype=np.float32) for o in observations]),
                               device=self.device).to(torch.get_default_dtype())

    def update(self) -> list[Mapping[str, Any]]:
        """One update of every member (the agent class's ``update`` on the fused agent);
        each member's metrics (split when read)."""
        metrics = self.fused.update(self.buffer)
        if not metrics:
            return [{} for _ in self.members]
        return list(split_metrics(metrics, self.size))

    def counter_values(self) -> dict[str, int]:
        """The update counters (``COUNTERS``): the fused agent advances them for every member."""
        return {c: int(getattr(self.fused, c)) for c in self.counters}

    def member_agent(self, k: int) -> MemberAgent:
        return MemberAgent(self, k)

    def close(self) -> None:
        for m in self.members:
            m.close()


class MemberAgent:
    """Member ``k`` as :func:`~integrations.common.runtime.training.train_runs` sees an agent: its own
    ``observe`` (its causal weights), evaluation, progress and checkpoints (an ordinary
    ``P = 1`` state dict, tensors copied out of the fused storage), the updates done by the
    population. The member agent itself is :attr:`agent` (no attribute forwarding: what the
    loop uses is spelled out here)."""

    def __init__(self, population: Population, k: int) -> None:
        self.population, self.k = population, k
        self.agent = population.members[k]

    @property
    def ace(self) -> Any:
        """The member's own :class:`ace_plug.ACE` (its causal weights, fits and resets)."""
        return self.agent.ace

    def act(self, obs: np.ndarray[Any, Any], deterministic: bool = False) -> np.ndarray[Any, Any]:
        action: np.ndarray[Any, Any] = self.agent.act(obs, deterministic=deterministic)
        return action

    def observe(self, *args: Any) -> None:
        self.agent.observe(*args)

    def progress(self) -> dict[str, Any]:
        progress: dict[str, Any] = self.agent.progress()
        return progress

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        history: tuple[list[int], list[list[float]]] = self.agent.causal_history()
        return history

    def state_dict(self) -> dict[str, Any]:
        # the member's own state, its counters the population's (the fused agent counts every update)
        state: dict[str, Any] = _cloned(self.agent.state_dict()) | self.population.counter_values()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pop = self.population
        self.agent.load_state_dict(state)  # writes through the views into the fused networks
        for opt_attr, fused_opt in pop.optimizers.items():  # load_state_dict replaced the member optimiser's state
            links = [lk for lk in pop.fused.population_optimizer_links[opt_attr] if lk.index == self.k]
            attach_member_optimizer(getattr(self.agent, opt_attr), fused_opt, links)
        for c in pop.counters:
            value = getattr(self.agent, c)
            if self.k == 0:
                setattr(pop.fused, c, value)
            elif getattr(pop.fused, c) != value:
                raise ValueError(f"member {self.k}'s checkpoint has {c} = {value}, member 0's {getattr(pop.fused, c)}")


def member_configs(cfg: Any) -> list[Any]:
    """The members' configurations: seed ``seed + k``, run directory ``<out>/seed_<seed + k>``."""
    out = Path(cfg.out)
    return [dataclasses.replace(cfg, seed=cfg.seed + k, out=str(out / f"seed_{cfg.seed + k}"))
            for k in range(cfg.population)]


def train_population_of(agent_cls: Any, cfg: Any, build: Callable[[Any], tuple[Any, Any, Any, ReplayBuffer]],
                        figures: Figures | None = None) -> dict[str, Any]:
    """:func:`train_population` of ``agent_cls`` with the networks, scalars and counters its
    class declares (:class:`integrations.common.agent.DeclaredState`); a ``ValueError``
    naming the reason when the class says it cannot be batched (``POPULATION_UNSUPPORTED``)."""
    reason = getattr(agent_cls, "POPULATION_UNSUPPORTED", None)
    if reason:
        raise ValueError(f"--population {cfg.population}: {agent_cls.__name__} cannot be batched: {reason}")
    return train_population(cfg, build, networks=agent_cls.NETWORKS, scalars=agent_cls.SCALARS,
                            counters=agent_cls.COUNTERS, figures=figures)


def train_population(cfg: Any, build: Callable[[Any], tuple[Any, Any, Any, ReplayBuffer]], *,
                     networks: dict[str, str | None], scalars: dict[str, str | None],
                     counters: Sequence[str], figures: Figures | None = None) -> dict[str, Any]:
    """Train ``cfg.population`` members of seeds ``cfg.seed, cfg.seed + 1, ...`` together.

    ``build(member_cfg)`` returns ``(agent, env, eval_env, buffer)`` of one member, built as
    a ``P = 1`` run builds them (it is called right after seeding the global generators
    with the member's seed). Each member writes a ``P = 1`` run's files to its directory
    (:func:`member_configs`); ``--resume`` resumes every member. ``figures`` draws each
    member's figures at the end (none without it). Returns member 0's summary with
    ``members``, every member's.
    """
    from integrations.common.runtime.run import TrainingRun
    from integrations.common.runtime.startup import seed_everything
    from integrations.common.runtime.training import train_runs

    cfgs = member_configs(cfg)
    built = []
    for mc in cfgs:
        seed_everything(mc.seed)
        built.append(build(mc))
    agents = [b[0] for b in built]
    pop = Population(agents, [b[3] for b in built], networks=networks, scalars=scalars, counters=counters,
                     seeds=[mc.seed for mc in cfgs])
    runs = []
    for k, (mc, (_, env, eval_env, buffer)) in enumerate(zip(cfgs, built, strict=True)):
        gen = pop.generators[k]

        def rng_get(gen: torch.Generator = gen) -> dict[str, Any]:
            return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": gen.get_state()}

        def rng_set(state: dict[str, Any], gen: torch.Generator = gen) -> None:
            gen.set_state(state["torch"])

        def seed_streams(s: int, gen: torch.Generator = gen) -> None:
            gen.manual_seed(s)

        runs.append(TrainingRun(pop.member_agent(k), env, eval_env, buffer, mc,
                                seed_streams=seed_streams, rng_get=rng_get, rng_set=rng_set, figures=figures))
    seed_everything(cfg.seed)
    try:
        summaries = train_runs(runs, cfg, act=pop.act, update=pop.update, act_eval=pop.act_deterministic)
    finally:
        pop.close()
        for _, env, eval_env, _ in built:
            env.close()
            eval_env.close()
    return summaries[0] | {"members": summaries, "population": pop}
