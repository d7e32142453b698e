"""What every reference agent shares: ACE's flags, the variant table's type, the logged
metrics of a reset, and a checkpoint built from a declared table of the agent's state.

* :class:`CausalFlags`, :class:`RefitFlags` (online agents) and :class:`ResetFlags`
  declare ACE's command-line flags once (the
  fields of :class:`ace_plug.ACESettings`, with its defaults: the paper's table); an agent's
  config inherits them and :meth:`ResetFlags.ace_settings` gives the settings object its
  :class:`ace_plug.ACE` is built from (:meth:`ace_plug.ACESettings.build`).
* :func:`ace_preset_fields` is the ACE part of an agent's ``--preset authors`` table, read
  from the one table :data:`ace_plug.settings.ACE_PRESETS`.
* :class:`Variant` / :func:`variants_help`: which plug-ins an ``--algo`` uses.
* :func:`reset_metrics`: a reset's update metrics (``reset/eta``, ``reset/dormancy``).
* :class:`DeclaredState`: ``state_dict`` / ``load_state_dict`` / ``progress`` from the
  agent's declared :attr:`~DeclaredState.NETWORKS`, :attr:`~DeclaredState.SCALARS` and
  :attr:`~DeclaredState.COUNTERS` (the same table ``--population`` fuses), so a network
  or counter added to an agent is checkpointed and batched by saying so once.

The logged keys of ACE, in every agent's training log (``train.csv``) and the reports
that read them: ``causal/fits``, ``causal/uniform_fits``, ``causal/skipped_fits``,
``causal/failures``, ``causal/weight_spread`` and ``weights`` (the causal weights),
``dormancy`` (the policy's last measured gradient dormancy degree), ``reset/count`` and
``reset/last_eta`` (every row), ``reset/eta`` and ``reset/dormancy`` (the update rows of a
reset). :data:`LOGGED_KEYS` lists them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch

from ace_plug import ACESettings
from ace_plug.dormancy import ResetEvent
from ace_plug.settings import RESET_INITS, preset_values
from integrations.common import analytic
from integrations.common.analytic import AUTO_COMPILE_UPDATES, COMPILE, GRADIENTS, Stack
from integrations.common.backends import GradientPlan, Probes, choose_plan
from integrations.common.buffer import ReplayBuffer
from integrations.common.config import Derived, flag

__all__ = [
    "CausalFlags", "RefitFlags", "ResetFlags", "Variant", "variants_help", "reset_metrics", "total", "ace_preset_fields",
    "DeclaredState", "LOGGED_KEYS", "RESET_INITS", "build_online_run", "GradientFlags", "PopulationFlags",
]

#: ACE's keys in the training logs (see the module docstring); the reports read these only.
LOGGED_KEYS: tuple[str, ...] = (
    "causal/fits", "causal/uniform_fits", "causal/skipped_fits", "causal/failures", "causal/weight_spread",
    "weights", "dormancy", "reset/count", "reset/last_eta", "reset/eta", "reset/dormancy",
)

_DEFAULTS = ACESettings()


@dataclass
class CausalFlags:
    """The causal weights' flags (Section 3.1, Eq. 1), defaults :class:`ace_plug.ACESettings`'."""

    causal_method: str = flag(
        _DEFAULTS.causal_method, "causal estimator: reward-row, reward-ols (no lasso pruning), directlingam, "
        "authors-lingam (the authors' code: unconstrained DirectLiNGAM, shrunk adaptive lasso on raw data) or dagma")
    causal_sample_size: int = flag(_DEFAULTS.causal_sample_size, "N_c: transitions in the local buffer D_c (a fit "
                                                                 "needs max(10, 2 x variables))", low=10)
    causal_temperature: float = flag(_DEFAULTS.causal_temperature, "softmax temperature of the causal weights",
                                     low=0.0, low_exclusive=True)
    causal_sync: bool = flag(
        _DEFAULTS.causal_sync, "fit the causal model in the foreground (blocks at every refit; reproducible with slow "
        "estimators such as directlingam, whose background fits land at machine-dependent steps)")

    def ace_settings(self, **overrides: Any) -> ACESettings:
        """The :class:`ace_plug.ACESettings` of this config's ACE flags (``measure_every``:
        the policy's dormancy measured every ``log_every`` updates for the logs)."""
        every = getattr(self, "log_every", None)
        measure = {} if every is None else {"measure_every": every}
        return ACESettings.from_fields(self, **(measure | overrides))


@dataclass
class RefitFlags:
    """The refit interval of an agent that steps an environment (an offline agent refits by
    its own schedule)."""

    causal_interval: int = flag(_DEFAULTS.causal_interval, "I: environment steps between causal refits", low=1)


@dataclass
class GradientFlags:
    """``--gradients``: the update's gradients in closed form or by autograd; ``--compile``:
    the closed forms compiled by ``torch.compile`` (:mod:`integrations.common.analytic`)."""

    gradients: str = flag(
        "auto", "gradients of the update's steps: auto (each step the closed forms equal on a probe batch in closed "
                "form, the others by autograd), analytic (every such step in closed form, or an error naming the one "
                "that cannot; an agent's own losses without one stay autograd) or autograd (loss.backward()); the "
                "same numbers up to float rounding; the plan is printed and in config.json (integrations.common.backends)",
        choices=GRADIENTS,
    )
    compile: str = flag(
        "off", "torch.compile the closed-form update (inductor, about 20 s once per process; the same "
               "numbers up to float rounding): off, on, or auto (on for runs of at least "
               f"{AUTO_COMPILE_UPDATES:,} updates); a failed compile warns once and runs eagerly; nothing is "
               "compiled when the update takes autograd",
        choices=COMPILE,
    )


@dataclass
class PopulationFlags:
    """``--population P``: ``P`` agents of seeds ``seed .. seed + P - 1`` trained in one
    process with batched networks (:mod:`integrations.common.population`)."""

    population: int = flag(1, "train this many agents of seeds seed, seed+1, ... in one process with batched "
                              "networks, each writing a run of its own to <out>/seed_<seed+k>/ "
                              "(integrations.common.population); 1: one agent", low=1)


@dataclass
class ResetFlags(CausalFlags):
    """The causal flags plus the dormancy-guided reset's (Definitions 3.1-3.2, Eq. 4)."""

    reset_interval: int = flag(_DEFAULTS.reset_interval, "policy updates between soft resets (the authors' code: "
                                                         "100,000 updates, i.e. 50,000 policy updates at its "
                                                         "policy delay 2)", low=1)
    reset_start: int = flag(_DEFAULTS.reset_start, "no reset before this many policy updates", low=0)
    reset_zero_based: bool = flag(_DEFAULTS.reset_zero_based, "count policy updates from 0 in the reset schedule "
                                  "(the authors' 0-based updates counter): a reset at 0-based policy update "
                                  "--reset-interval, one policy update later than the default count from 1")
    dormancy_tau: float = flag(_DEFAULTS.dormancy_tau, "gradient dormancy threshold tau (authors' code: 0.05)", low=0.0)
    dormancy_strict: bool = flag(_DEFAULTS.dormancy_strict, "a neuron is dormant when its gradient ratio is < tau "
                                 "(the authors' code) instead of <= tau (the paper's Definition 3.1)")
    eta_max: float = flag(_DEFAULTS.eta_max, "maximum reset factor", low=0.0, high=1.0)
    eta_min: float = flag(_DEFAULTS.eta_min, "minimum reset factor (authors' code: 0.1)", low=0.0, high=1.0,
                          at_most="eta_max")
    reset_init: str = flag(_DEFAULTS.reset_init, "fresh network of a soft reset: default (PyTorch's init) or "
                                                 "orthogonal (gain 1, zero biases: the authors' code)",
                           choices=RESET_INITS)
    target_reset: str = flag(_DEFAULTS.target_reset, "target networks move toward the online network's fresh init "
                                                     "(shared) or toward a fresh init of their own (own: the "
                                                     "authors' code)", choices=("shared", "own"))


def ace_preset_fields(name: str = "authors", *, reset: bool = True) -> dict[str, Any]:
    """The ACE part of an agent's ``PRESETS[name]`` table, from :data:`ace_plug.settings.ACE_PRESETS`:
    the reset's counts as :class:`~integrations.common.config.Derived` values of the
    config's ``--policy-delay`` (1 where it has none); ``reset=False`` (an agent without the
    reset's flags) leaves the reset's fields out.

    Example:
        >>> fields = ace_preset_fields("authors")
        >>> fields["dormancy_tau"], fields["reset_interval"](type("C", (), {"policy_delay": 2})())
        (0.05, 50000)
    """
    values = preset_values(name)
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key in ("reset_interval", "reset_start"):
            if not reset:
                continue

            def derived(cfg: Any, key: str = key) -> Any:
                return preset_values(name, int(getattr(cfg, "policy_delay", 1)))[key]

            text = "100,000 / --policy-delay" if key == "reset_interval" else \
                "5,000 / --policy-delay + 1 (their updates > 5000)"
            out[key] = Derived(derived, text)
        elif reset or not (key.startswith(("reset_", "dormancy_", "eta_")) or key == "target_reset"):
            out[key] = value
    return out


class Variant(NamedTuple):
    """Which ACE plug-ins an ``--algo`` variant uses."""

    causal_entropy: bool  #: the causality-aware entropy (or noise), with causal weights refitted on D_c (Eq. 1-3)
    soft_reset: bool  #: the gradient-dormancy-guided soft reset (Eq. 4)
    #: RND's intrinsic reward (Burda et al. 2018, :mod:`integrations.common.rnd`) added to sampled batches
    rnd: bool = False


def variants_help(variants: Mapping[str, Variant]) -> str:
    """The ``--algo`` help text of a table of variants.

    Example:
        >>> variants_help({"ace": Variant(True, True), "sac": Variant(False, False), "sac-rnd": Variant(False, False, rnd=True)})
        'variant: ace (causal entropy + reset), sac (neither), sac-rnd (RND)'
    """
    def what(v: Variant) -> str:
        plugs = (("causal entropy", v.causal_entropy), ("reset", v.soft_reset), ("RND", v.rnd))
        return " + ".join(name for name, on in plugs if on) or "neither"

    return "variant: " + ", ".join(f"{name} ({what(v)})" for name, v in variants.items())


def total(loss: torch.Tensor) -> torch.Tensor:
    """The loss to differentiate: ``loss`` itself (one agent, a 0-dim loss) or the sum of a
    population's per-agent losses ``(P,)``, which gives each agent the gradient of its own
    loss alone (its parameters appear in no other agent's term)."""
    return loss if loss.dim() == 0 else loss.sum()


def reset_metrics(event: ResetEvent | None | list[ResetEvent | None]) -> dict[str, Any]:
    """The update metrics of a soft reset (``reset/eta``, ``reset/dormancy``) from what
    :meth:`ace_plug.ACE.after_actor_backward` returned; empty unless it reset. For a
    population (a list, one event per member): lists with None for the members that did
    not reset (:func:`integrations.common.population.split_metrics` leaves those out).

    Example:
        >>> reset_metrics(ResetEvent(update=10, dormancy=0.25, eta=0.25, reset=True))
        {'reset/eta': 0.25, 'reset/dormancy': 0.25}
        >>> reset_metrics(None), reset_metrics([None, ResetEvent(10, 0.1, 0.1, True)])
        ({}, {'reset/eta': [None, 0.1], 'reset/dormancy': [None, 0.1]})
    """
    if isinstance(event, list):
        per_member = [reset_metrics(e) for e in event]
        if not any(per_member):
            return {}
        return {key: [m.get(key) for m in per_member] for key in ("reset/eta", "reset/dormancy")}
    if event is None or not event.reset:
        return {}
    return {"reset/eta": event.eta, "reset/dormancy": event.dormancy}


class DeclaredState:
    """An agent's checkpoint and progress row, from the state it declares.

    A subclass sets:

    * :attr:`NETWORKS`: ``module attribute -> its optimiser attribute`` (None: a target,
      or an optimiser the agent may leave None), in the order they are saved;
    * :attr:`SCALARS`: learned scalar tensors (``log_alpha``) -> their optimisers;
    * :attr:`COUNTERS`: integer attributes (update counts);
    * :attr:`RNGS`: ``torch.Generator`` / ``numpy.random.Generator`` attributes of its own
      random streams;
    * :attr:`POPULATION_UNSUPPORTED`: None when ``--population`` can batch it, else why not;

    and has an ``ace`` attribute (an :class:`ace_plug.ACE`). ``state_dict`` saves them under
    their attribute names with ``"ace"``; :meth:`extra_state` / :meth:`load_extra_state`
    add what a table cannot say (an RND model, normalisation statistics). ``--population``
    fuses :attr:`NETWORKS` and :attr:`SCALARS` (:mod:`integrations.common.population`).
    :meth:`progress` is :meth:`ace_plug.ACE.progress` plus :meth:`own_progress`.
    """

    NETWORKS: ClassVar[dict[str, str | None]] = {}
    SCALARS: ClassVar[dict[str, str | None]] = {}
    #: Why ``--population`` cannot batch this agent (None: it can; the registry and the
    #: study read it, :meth:`integrations.registry.Agent.population_unsupported`).
    POPULATION_UNSUPPORTED: ClassVar[str | None] = "its update is not written for batched populations yet"
    COUNTERS: ClassVar[tuple[str, ...]] = ()
    RNGS: ClassVar[tuple[str, ...]] = ()
    ace: Any
    #: Which back-end runs each loss of the update (:mod:`integrations.common.backends`);
    #: :meth:`choose_gradients` sets it, once, at construction.
    plan: GradientPlan = GradientPlan(autograd={"update": "its update has no closed-form gradients"})
    #: The closed forms the update calls (:class:`integrations.common.analytic.Forms`,
    #: compiled with ``--compile``); :meth:`choose_gradients` sets them.
    forms: analytic.Forms = analytic.Forms(compiled=False)

    @property
    def analytic(self) -> bool:
        """Whether any step of the update runs on the closed forms (:attr:`plan`)."""
        return bool(self.plan.closed)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Every agent class's constructor ends with :meth:`choose_gradients`, once, after the
        outermost ``__init__`` of the instance's class returned (a subclass's constructor
        runs its own lines after ``super().__init__``: the plan needs all of them)."""
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None:
            return

        @functools.wraps(init)
        def __init__(self: Any, *args: Any, **kw: Any) -> None:
            depth = self.__dict__.get("_init_depth", 0)
            self.__dict__["_init_depth"] = depth + 1
            try:
                init(self, *args, **kw)
            finally:
                self.__dict__["_init_depth"] = depth
            if depth == 0:
                del self.__dict__["_init_depth"]
                self.choose_gradients(self.cfg)

        cls.__init__ = __init__  # type: ignore[method-assign]

    def choose_gradients(self, cfg: Any) -> None:
        """Settle ``--gradients`` and ``--compile`` once, when the agent is built
        (:func:`integrations.common.backends.choose_plan`: each loss of :meth:`gradient_probes`
        on a closed form that equals it on a probe batch, else on autograd with the reason)."""
        self.plan, self.forms = choose_plan(self, cfg, analytic.structure_reason)

    def gradient_probes(self, batch: Any) -> Probes:
        """Loss -> (the closed forms that may compute it, its step on ``batch``), or -> why it
        has none: what :meth:`choose_gradients` checks on a probe batch and records. Empty by
        default (nothing to record: the update is autograd's)."""
        return {}

    def closed(self, loss: str) -> bool:
        """Whether this call of the step of ``loss`` runs on the closed forms: :attr:`plan` says
        so and the networks' stacks are current (:meth:`stack`; networks replaced since by ones
        the closed forms cannot run: one warning and autograd for every loss from then on)."""
        if not self.plan.uses(loss):
            return False
        asked = self.__dict__.get("_closed_asked")
        if asked is not None:  # choose_plan's probe: which closed forms the step really took
            asked.add(loss)
        low = torch.bfloat16 if getattr(getattr(self, "cfg", None), "precision", "fp32") == "bf16" else None
        key = (low, *(id(getattr(self, net)) for net in self.NETWORKS))
        cached = self.__dict__.get("_stacks")
        if cached is not None and cached[0] == key:
            return True
        try:
            full = {net: analytic.stack_of_network(getattr(self, net)) for net in self.NETWORKS}
            low_stacks = {net: Stack(dataclasses.replace(s.spec, low=low), s.params) for net, s in full.items()}
            self._stacks: tuple[tuple[Any, ...], dict[str, Stack], dict[str, Stack]] = (key, low_stacks, full)
            return True
        except ValueError as exc:
            warnings.warn(f"{type(self).__name__}: its networks changed to ones the closed-form gradients do not "
                          f"cover ({exc}); autograd from now on", RuntimeWarning, stacklevel=3)
            self.plan = self.plan.without_closed(str(exc))
            return False

    def stack(self, net: str, *, full: bool = False) -> Stack:
        """The closed forms' :class:`~integrations.common.analytic.Stack` of network ``net``, as
        of the last :meth:`closed`: its matrix products in bfloat16 under ``--precision bf16``
        (:attr:`~integrations.common.analytic.Spec.low`), in the parameters' dtype with ``full``
        (acting: one row is overhead-bound, the casts would cost more than they save)."""
        return (self._stacks[2] if full else self._stacks[1])[net]

    def state_dict(self) -> dict[str, Any]:
        """Every declared network, optimiser, scalar, counter and random stream, and ACE's state."""
        state: dict[str, Any] = {}
        for net, opt in self.NETWORKS.items():
            state[net] = getattr(self, net).state_dict()
            if opt is not None:
                optimizer = getattr(self, opt)
                state[opt] = optimizer.state_dict() if optimizer is not None else None
        for name, opt in self.SCALARS.items():
            state[name] = getattr(self, name).detach().clone()
            if opt is not None:
                state[opt] = getattr(self, opt).state_dict()
        for name in self.COUNTERS:
            state[name] = int(getattr(self, name))
        for name in self.RNGS:
            state[name] = _rng_state(getattr(self, name))
        state["ace"] = self.ace.state_dict()
        return state | self.extra_state()

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved (a missing key raises ``KeyError`` naming it)."""
        for net, opt in self.NETWORKS.items():
            getattr(self, net).load_state_dict(state[net])
            if opt is not None and getattr(self, opt) is not None:
                getattr(self, opt).load_state_dict(state[opt])
        for name, opt in self.SCALARS.items():
            with torch.no_grad():
                getattr(self, name).copy_(state[name])
            if opt is not None:
                getattr(self, opt).load_state_dict(state[opt])
        for name in self.COUNTERS:
            setattr(self, name, int(state[name]))
        for name in self.RNGS:
            _set_rng_state(getattr(self, name), state[name])
        self.ace.load_state_dict(state["ace"])
        self.load_extra_state(state)

    def check_arguments(self, action_space: Any, cfg: Any, device: torch.device, algos: Collection[str]) -> int:
        """The checks every agent's constructor makes, with errors naming the problem: a
        bounded ``Box`` action space, ``cfg.algo`` one of ``algos``, ``--precision`` usable
        on ``device`` (bf16 without AMX: a warning). Returns ``dim A``."""
        import gymnasium as gym

        from integrations.common.precision import check_precision

        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"{type(self).__name__} needs a continuous Box action space, got {action_space}")
        if cfg.algo not in algos:
            raise ValueError(f"unknown algo {cfg.algo!r}; choose one of {tuple(algos)}")
        check_precision(cfg.precision, device)  # --precision bf16 on a CPU without AMX: a warning (slower)
        return int(math.prod(action_space.shape))

    def bind_population(self, members: Sequence[Any]) -> None:
        """On a population's fused agent (:class:`integrations.common.population.Population`):
        take what the class keeps per member besides its declared networks and scalars (its
        own random streams: TD3's smoothing noise, REDQ's target subsets). Default nothing."""
        return None

    def act_members(self, obs: torch.Tensor, members: Sequence[Any],
                    deterministic: bool = False) -> np.ndarray[Any, Any]:
        """On a population's fused agent: every member's action for its observation (``obs``
        ``(P, obs_dim)``) in one batched pass, member ``k``'s exploration noise drawn as a
        ``P = 1`` run of member ``k`` draws it; the deterministic policy when ``deterministic``
        (evaluation). A class that can be batched (``POPULATION_UNSUPPORTED = None``)
        implements it."""
        raise NotImplementedError(f"{type(self).__name__} cannot act as a population's fused agent: "
                                  f"{self.POPULATION_UNSUPPORTED or 'it does not define act_members'}")

    def extra_state(self) -> dict[str, Any]:
        """State the tables cannot declare (default none)."""
        return {}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`extra_state` (default nothing)."""
        return None

    def progress(self) -> dict[str, Any]:
        """The progress row: ACE's keys (:data:`LOGGED_KEYS`) and :meth:`own_progress`
        (read only at log time: it may sync the device)."""
        row: dict[str, Any] = self.ace.progress()
        return row | self.own_progress()

    def own_progress(self) -> dict[str, Any]:
        """The agent's own numbers for the progress row (the temperature, the noise std)."""
        return {}


def build_online_run(agent_cls: Callable[..., Any], cfg: Any) -> tuple[Any, Any, Any, ReplayBuffer]:
    """The agent, training and evaluation envs and replay buffer of one online run of seed
    ``cfg.seed``: the envs and device of :func:`integrations.common.runtime.startup.online_envs` (the
    global generators seeded first: the networks' init draws from them), then
    ``agent_cls(obs_dim, action_space, cfg, device)`` and a :class:`ReplayBuffer` of
    ``cfg.buffer_size`` seeded with ``cfg.seed``."""
    from integrations.common.runtime.startup import online_envs

    device, env, eval_env, obs_dim = online_envs(cfg)
    agent = agent_cls(obs_dim, env.action_space, cfg, device)
    return agent, env, eval_env, ReplayBuffer(obs_dim, agent.action_dim, cfg.buffer_size, seed=cfg.seed)


def _rng_state(rng: Any) -> Any:
    return rng.get_state() if isinstance(rng, torch.Generator) else rng.bit_generator.state


def _set_rng_state(rng: Any, state: Any) -> None:
    if isinstance(rng, torch.Generator):
        rng.set_state(state)
    else:
        rng.bit_generator.state = state
