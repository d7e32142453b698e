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

One module per job: :mod:`integrations.common.population_fusion` fuses the networks and the
optimisers (:func:`stack_modules`, :func:`bind_members`, :class:`PopulationAdam`, ...),
:mod:`integrations.common.population_members` puts the members' ACE objects, buffers and
metrics behind one interface each (:class:`PopulationACE`, :class:`PopulationBuffer`,
:func:`split_metrics`), and this module builds the fused agent (:func:`fuse_agents`) and
trains the population (:class:`Population`, :func:`train_population`); it re-exports the
names of the other two.
"""

from __future__ import annotations

import copy
import dataclasses
import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from integrations.common.buffer import ReplayBuffer
from integrations.common.population_fusion import (
    FusedOptimizerState,
    MemberLink,
    PopulationAdam,
    attach_member_optimizer,
    bind_members,
    stack_modules,
)
from integrations.common.population_fusion import share_grads as share_grads
from integrations.common.population_members import MemberMetrics, PopulationACE, PopulationBuffer, split_metrics

if TYPE_CHECKING:
    from integrations.common.runtime.console import Figures

__all__ = [
    "stack_modules", "bind_members", "MemberLink", "PopulationAdam", "FusedOptimizerState", "PopulationACE",
    "PopulationBuffer", "MemberMetrics", "split_metrics", "fuse_agents", "Population", "MemberAgent", "train_population",
    "train_population_of",
    "member_configs",
]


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
