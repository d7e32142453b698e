"""A population's fused networks and optimisers: the parameters of ``P`` members stacked
along a leading axis, each member's parameters views of its slice, and Adam per member.

* :func:`stack_modules` builds one network computing all members at once (every ``nn.Linear``
  an ``EnsembleLinear`` of ``P`` members), :func:`bind_members` makes each member's
  parameters views of its slice (:class:`MemberLink`), :func:`share_grads` hands the fused
  gradients to the members;
* :class:`PopulationAdam` is Adam with a step count per member; :class:`FusedOptimizerState`
  and :func:`attach_member_optimizer` make a member's own optimiser read and write its slice.

How a population uses them: :mod:`integrations.common.population` (its docstring, points 2
and 3); the names are re-exported there.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from integrations.common.fast import HAS_FUSED_ADAM, fused_adam_
from integrations.common.networks import EnsembleLinear

__all__ = [
    "MemberLink", "stack_modules", "bind_members", "share_grads", "PopulationAdam", "FusedOptimizerState",
    "attach_member_optimizer",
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
