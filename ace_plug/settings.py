"""ACE's settings in one object, with the paper's and the authors' values in one table.

:class:`ACESettings` holds what ACE adds to a backbone's hyperparameters: the causal
weights' estimator and schedule (Section 3.1, Eq. 1: ``N_c``, ``I``, the softmax
temperature) and the gradient-dormancy-guided reset's schedule and factor (Definitions
3.1-3.2, Eq. 4: the interval, tau, the clip of eta, the fresh initialisation). Its
defaults are the paper's hyperparameter table (Appendix D); :data:`ACE_PRESETS` holds the
named sets (``paper``, ``authors``: the released code as read, ``docs/paper-vs-code.md``);
:meth:`ACESettings.build` makes the :class:`~ace_plug.ACE` object of a given actor,
optimiser, reset groups and targets. Every reference agent, the stable-baselines3 drop-in
and its callback take their ACE values from here.

Example:
    >>> s = ACESettings.preset("authors", policy_delay=2)
    >>> s.reset_interval, s.reset_start, s.dormancy_tau, s.eta_min   # the authors' 100,000 updates at delay 2
    (50000, 2501, 0.05, 0.1)
    >>> import torch
    >>> actor = torch.nn.Linear(4, 6)
    >>> ace = ACESettings(reset_interval=10).build(3, actor, torch.optim.Adam(actor.parameters()))
    >>> ace.ace_reset.interval, ace.causal_tracker.interval
    (10, 10000)
    >>> ace.close()
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from ace_plug.ace import ACE
from ace_plug.causal.estimators import ESTIMATORS
from ace_plug.dormancy import TARGET_INITS, GroupLike, TargetsLike, orthogonal_init

__all__ = ["ACESettings", "ACE_PRESETS", "RESET_INITS", "AUTHORS_CAUSAL_METHOD", "preset_values"]

#: ``reset_init``: the fresh network of a soft reset drawn by each layer's
#: ``reset_parameters()`` (PyTorch's default) or orthogonally (gain 1, zero bias, the authors').
RESET_INITS: tuple[str, ...] = ("default", "orthogonal")

#: The estimator of the authors' preset: their unconstrained DirectLiNGAM with the
#: causal-learn adaptive lasso (``authors-lingam``) once registered (causal-learn
#: installed); until then ``directlingam``, the unconstrained DirectLiNGAM of lingam.
AUTHORS_CAUSAL_METHOD: str = "authors-lingam" if "authors-lingam" in ESTIMATORS else "directlingam"

#: The named sets of ACE values: what each sets over :class:`ACESettings`' defaults (the
#: paper's table). ``authors`` is the released code (``model/algorithm.py``,
#: ``model/dormant_utils.py``, ``main_causal.py``): the reset every 100,000 updates counted
#: from 0 after update 5,000 (``updates % 100000 == 0 and updates > 5000``), tau 0.05 with a
#: strict ``<``, eta in [0.1, 0.8], orthogonal fresh init and a fresh init of the target's
#: own, blocking causal fits with their estimator. The reset counts are in the authors'
#: updates; :func:`preset_values` converts them to policy updates for a policy delay.
ACE_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors": {
        "causal_method": AUTHORS_CAUSAL_METHOD,
        "causal_sync": True,
        "reset_interval": 100_000,
        "reset_start": 5_001,
        "reset_zero_based": True,
        "dormancy_tau": 0.05,
        "dormancy_strict": True,
        "eta_min": 0.1,
        "eta_max": 0.8,
        "reset_init": "orthogonal",
        "target_reset": "own",
    },
}


def preset_values(name: str, policy_delay: int = 1) -> dict[str, Any]:
    """The values preset ``name`` sets, its reset schedule in policy updates of a backbone
    that updates the policy every ``policy_delay``-th update.

    The authors count every update from 0 and reset at update 100,000 after update 5,000;
    with the policy updated every ``d``-th update, their update ``n`` is policy update
    ``n / d``: interval ``100,000 / d``, first due after policy update ``5,000 / d``.

    Example:
        >>> v = preset_values("authors", policy_delay=2)
        >>> v["reset_interval"], v["reset_start"], v["reset_zero_based"]
        (50000, 2501, True)
        >>> preset_values("paper")
        {}
    """
    if name not in ACE_PRESETS:
        raise ValueError(f"unknown ACE preset {name!r}; choose one of {tuple(ACE_PRESETS)}")
    if int(policy_delay) < 1:
        raise ValueError(f"policy_delay must be >= 1, got {policy_delay}")
    values = dict(ACE_PRESETS[name])
    d = int(policy_delay)
    if "reset_interval" in values:
        values["reset_interval"] = max(1, values["reset_interval"] // d)
    if "reset_start" in values:
        values["reset_start"] = (values["reset_start"] - 1) // d + 1
    return values


@dataclass(frozen=True)
class ACESettings:
    """What ACE adds to a backbone's hyperparameters. Defaults: the paper's table (Appendix D).

    Attributes:
        causal_method: estimator of ``B_{a->r|s}`` (Eq. 1), see
            :func:`~ace_plug.causal.estimate_action_effects` (``reward-row``,
            ``reward-ols``, ``directlingam``, ``authors-lingam``, ``dagma``).
        causal_sample_size: ``N_c``, transitions in the local buffer D_c (paper 10,000).
        causal_interval: ``I``, transitions between refits (paper 10,000).
        causal_temperature: softmax temperature of the weights (> 0).
        causal_sync: fit in the foreground (blocking; reproducible with slow estimators)
            instead of each estimator's default.
        causal_options: further keywords of :class:`~ace_plug.causal.CausalWeights`.
        reset_interval: policy updates between soft resets (paper 200,000).
        reset_start: no reset before this many policy updates.
        reset_zero_based: count policy updates from 0 in the schedule (the authors').
        dormancy_tau: threshold tau of Definition 3.1 (paper 0.025).
        dormancy_strict: dormant when the ratio is ``< tau`` (the authors' code), not ``<=``.
        eta_max: upper clip of the reset factor eta (Eq. 4; paper 0.8).
        eta_min: lower clip of eta (paper 0; the authors' 0.1).
        reset_init: the fresh network of a reset, ``"default"`` (each layer's
            ``reset_parameters()``) or ``"orthogonal"`` (gain 1, zero biases).
        target_reset: targets move toward the online network's fresh init (``"shared"``)
            or toward their own (``"own"``, the authors').
        measure_every: also measure the policy's gradient dormancy every this many policy
            updates, for the logs (None: only at resets).

    Raises:
        ValueError: a value out of range, naming the field.
    """

    causal_method: str = "reward-row"
    causal_sample_size: int = 10_000
    causal_interval: int = 10_000
    causal_temperature: float = 1.0
    causal_sync: bool = False
    causal_options: Mapping[str, Any] = field(default_factory=dict)
    reset_interval: int = 200_000
    reset_start: int = 5_000
    reset_zero_based: bool = False
    dormancy_tau: float = 0.025
    dormancy_strict: bool = False
    eta_max: float = 0.8
    eta_min: float = 0.0
    reset_init: str = "default"
    target_reset: str = "shared"
    measure_every: int | None = None

    def __post_init__(self) -> None:
        def bad(name: str, need: str) -> ValueError:
            return ValueError(f"ACESettings.{name} must be {need}, got {getattr(self, name)!r}")

        if int(self.causal_sample_size) < 10:
            raise bad("causal_sample_size", ">= 10 (a fit needs at least 10 transitions)")
        for name in ("causal_interval", "reset_interval"):
            if int(getattr(self, name)) < 1:
                raise bad(name, ">= 1")
        if int(self.reset_start) < 0:
            raise bad("reset_start", ">= 0")
        if not self.causal_temperature > 0:
            raise bad("causal_temperature", "> 0")
        if not self.dormancy_tau >= 0:
            raise bad("dormancy_tau", ">= 0")
        if not 0.0 <= self.eta_min <= self.eta_max <= 1.0:
            raise ValueError(f"ACESettings needs 0 <= eta_min <= eta_max <= 1, got {self.eta_min}, {self.eta_max}")
        if self.reset_init not in RESET_INITS:
            raise bad("reset_init", f"one of {RESET_INITS}")
        if self.target_reset not in TARGET_INITS:
            raise bad("target_reset", f"one of {TARGET_INITS}")
        if self.measure_every is not None and int(self.measure_every) < 1:
            raise bad("measure_every", ">= 1 or None")
        if not isinstance(self.causal_options, Mapping):
            raise bad("causal_options", "a mapping")
        object.__setattr__(self, "causal_options", dict(self.causal_options))

    @classmethod
    def preset(cls, name: str = "paper", *, policy_delay: int = 1, **overrides: Any) -> ACESettings:
        """The settings of preset ``name`` (:data:`ACE_PRESETS`, reset counts converted by
        :func:`preset_values` for ``policy_delay``), with ``overrides`` winning."""
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise TypeError(f"ACESettings has no field(s) {sorted(unknown)}")
        return cls(**(preset_values(name, policy_delay) | overrides))

    @classmethod
    def from_fields(cls, source: Any, **overrides: Any) -> ACESettings:
        """The settings read from the like-named attributes of ``source`` (an agent's run
        config, stable-baselines3 options); fields it lacks keep their defaults."""
        values = {f.name: getattr(source, f.name) for f in dataclasses.fields(cls) if hasattr(source, f.name)}
        return cls(**(values | overrides))

    def replace(self, **changes: Any) -> ACESettings:
        """A copy with ``changes`` (checked as the constructor checks)."""
        return dataclasses.replace(self, **changes)

    def build(
        self,
        action_dim: int,
        actor: nn.Module | None = None,
        actor_optimizer: torch.optim.Optimizer | None = None,
        *,
        causal: bool = True,
        reset: bool = True,
        others: Sequence[GroupLike] = (),
        policy_targets: TargetsLike = (),
        generator: torch.Generator | int | None = None,
        device: torch.device | str | None = None,
    ) -> ACE:
        """The :class:`~ace_plug.ACE` object of these settings for ``actor`` (Algorithm 1).

        Args:
            action_dim: ``dim A``.
            actor: the policy (its gradients drive the reset; None only without the reset
                and without ``measure_every``).
            actor_optimizer: the policy's optimiser (cleared at a reset).
            causal: the causality-aware entropy / noise on (False: ``w = 1``).
            reset: the dormancy-guided soft reset on.
            others: networks reset with the policy (``(critic, optimiser, targets)``
                tuples, modules or :class:`~ace_plug.dormancy.ResetGroup`).
            policy_targets: target copies of the policy (TD3's, DDPG's actor target).
            generator: ``torch.Generator`` or int seed of the fresh initialisations.
            device: where the weights live (default: the actor's device).
        """
        return ACE(
            action_dim, actor, actor_optimizer, others=others, policy_targets=policy_targets,
            causal=causal, reset=reset, causal_sample_size=self.causal_sample_size,
            causal_interval=self.causal_interval, causal_method=self.causal_method,
            causal_temperature=self.causal_temperature, causal_sync=self.causal_sync,
            causal_options=self.causal_options, reset_interval=self.reset_interval, reset_start=self.reset_start,
            reset_zero_based=self.reset_zero_based, tau=self.dormancy_tau, strict=self.dormancy_strict,
            eta_max=self.eta_max, eta_min=self.eta_min,
            reset_init=orthogonal_init if self.reset_init == "orthogonal" else None, target_reset=self.target_reset,
            measure_every=self.measure_every, generator=generator, device=device,
        )
