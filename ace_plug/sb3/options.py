"""The ACE options of the stable-baselines3 drop-in (:class:`SB3ACEOptions`) and its presets."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from ace_plug.settings import ACESettings

__all__ = ["PAPER_KWARGS", "SB3_PRESETS", "SB3ACEOptions", "ace_settings"]

#: SB3 settings closer to the paper's hyperparameter table (Appendix D): hidden 512,
#: batch 512; 5,000 random steps is the ACE release's default config (its training script
#: overrides it to 10,000). ``ACESAC`` keeps SB3's defaults unless you pass these.
PAPER_KWARGS: dict[str, Any] = {
    "batch_size": 512,
    "learning_starts": 5_000,
    "policy_kwargs": {"net_arch": [512, 512]},
}


#: ``ACESAC(preset=...)``: the ACE options (``"ace"``) and SB3 keywords (``"sb3"``) of each
#: preset; an option or keyword given explicitly wins. ``"paper"`` is ACESAC's defaults (the
#: paper's table for ACE, SB3's own defaults otherwise). ``"authors"`` is the ACE release as
#: read (``docs/paper-vs-code.md``) where SB3 expresses it: 3 x 1024 networks, batch 512,
#: 10,000 random steps, the reset every 100,000 updates (SB3 updates the actor with every
#: gradient step, so updates are the authors' count, from 0 as theirs: ``reset_zero_based``)
#: after update 5,000 (their ``updates > 5000``: ``reset_start`` 5,001), tau 0.05 with a strict
#: ``<``, eta in [0.1, 0.8], orthogonal fresh init and the target's own; the estimator
#: ``authors-lingam`` once registered (else ``directlingam``). SB3's actor already has
#: separate mean and log-std heads and clamps the log-std to [-20, 2]. Not expressible in SB3,
#: so left as SB3 has them: ELU in the first layer (SB3 takes one ``activation_fn``), the
#: xavier init (SB3 keeps PyTorch's), the policy delay of 2 (SB3 updates the actor every
#: step; ``target_update_interval`` only spaces Polyak) and updates during the random steps
#: (SB3 trains only after ``learning_starts``). Also from the release: the tanh correction
#: ``log(scale (1 - tanh(u)^2) + 1e-6)`` (``tanh_correction="authors"``) and blocking causal
#: fits (``causal_sync=True``). The ACE values themselves come from :data:`ace_plug.ACE_PRESETS`
#: (the one table); ``"ace"`` here holds only what is SB3's own (the tanh correction).
SB3_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # "ace": what a preset sets over ace_plug.ACE_PRESETS[preset] (the one table of ACE's values)
    "paper": {"ace": {"tanh_correction": "sb3"}, "sb3": {}},
    "authors": {
        "ace": {"tanh_correction": "authors"},
        "sb3": {"learning_starts": 10_000, "batch_size": 512, "policy_kwargs": {"net_arch": [1024, 1024, 1024]}},
    },
}


@dataclass(frozen=True)
class SB3ACEOptions:
    """The ACE options of :class:`ACEOffPolicyMixin` (``ACESAC``, ``ACETD3``, ...) and of
    :class:`ACECallback`, in one place (names and defaults as in ``integrations/sac_ace.py``;
    the paper's table where it has one). Pass them as keywords to either class, or build one
    object and pass it as ``ace_options=`` to share it between a model and a callback.

    Every option that defaults to None takes the value of ``preset`` (:data:`ace_plug.ACE_PRESETS`,
    SB3's own in :data:`SB3_PRESETS`); an option given explicitly wins. The resolved values
    are the attributes; :func:`ace_settings` gives them as an :class:`ace_plug.ACESettings`.

    Args:
        causal: causality-aware entropy on (Eq. 2; TD3/DDPG: the causal exploration noise).
            Off: the actor's log-prob (noise) is SB3's.
        reset: dormancy-guided soft reset of actor, critic and their targets on (Eq. 4).
        preset: ``"paper"`` (default) or ``"authors"``: the values of :data:`SB3_PRESETS`.
        causal_method: estimator of ``B_{a->r|s}`` (``"reward-row"``, ``"directlingam"``,
            ``"dagma"``, ...; see :class:`ace_plug.CausalWeights`).
        causal_sample_size: N_c, transitions in D_c (paper: 10,000).
        causal_interval: I, collected transitions (all envs) between refits (paper: 10,000).
        causal_temperature: softmax temperature of the weights.
        causal_sync: fit in the foreground, blocking (preset ``authors``; it wins over a
            ``background`` in ``causal_options``).
        causal_options: further :class:`ace_plug.CausalWeights` keywords (``warmup``,
            ``magnitude``, ``standardize``, ``background``, ``method_options``, ...).
        reset_interval: gradient updates between soft resets (paper: 200,000; authors' code: 100,000).
        reset_start: no reset before this many updates (authors' code: 5,000).
        dormancy_tau: gradient dormancy threshold tau (paper: 0.025; authors' code: 0.05).
        dormancy_strict: dormant when the gradient ratio is ``< tau`` (authors' code) instead of ``<= tau``.
        reset_zero_based: count updates from 0 in the reset schedule, as the authors' code
            (:class:`ace_plug.DormancyGuidedReset` ``zero_based``): a reset at 0-based update
            ``reset_interval``, one update later than the count from 1.
        eta_max: upper clip of the reset factor eta (paper: 0.8).
        eta_min: lower clip of the reset factor eta (paper: 0; the authors' code floors it at 0.1).
        reset_init: fresh networks of a reset by PyTorch's init (``"default"``) or orthogonal
            (``"orthogonal"``, gain 1, zero biases: the authors' code).
        target_reset: the critic target moves toward the critic's fresh network (``"shared"``)
            or toward its own (``"own"``, the authors' code).
        tanh_correction: the tanh correction of the actor's log-probs (SAC, TQC, CrossQ):
            ``"sb3"`` (SB3's ``log(1 - tanh(u)^2 + 1e-6)``, preset ``paper``), ``"authors"``
            (``log(scale (1 - tanh(u)^2) + 1e-6)`` with the env box's scale, the authors'
            ``model/model.py`` line 117; preset ``authors``; SB3's own form when the box is
            ``[-1, 1]``) or ``"exact"`` (:func:`ace_plug.squashed_gaussian_log_prob`).
            Models only: :class:`ACECallback` leaves the algorithm's actor as it is.
        dormancy_log_every: measure and log the actor's gradient dormancy every this many
            updates (0: only at resets).

    Raises:
        ValueError: an unknown preset or ``reset_init`` / ``target_reset`` value, or a
            negative ``dormancy_log_every``.

    Example:
        >>> opts = SB3ACEOptions(preset="authors", reset_interval=50_000)
        >>> opts.reset_interval, opts.dormancy_tau, opts.eta_min  # given, then the preset's
        (50000, 0.05, 0.1)
        >>> SB3ACEOptions(reset_init="xavier")
        Traceback (most recent call last):
        ...
        ValueError: ACESettings.reset_init must be one of ('default', 'orthogonal') or a per-module initialiser, got 'xavier'
    """

    causal: bool = True
    reset: bool = True
    preset: str = "paper"
    causal_method: str | None = None
    causal_sample_size: int = 10_000
    causal_interval: int = 10_000
    causal_temperature: float = 1.0
    causal_sync: bool | None = None
    causal_options: Mapping[str, Any] | None = None
    reset_interval: int | None = None
    reset_start: int | None = None
    dormancy_tau: float | None = None
    dormancy_strict: bool | None = None
    reset_zero_based: bool | None = None
    eta_max: float | None = None
    eta_min: float | None = None
    reset_init: str | None = None
    target_reset: str | None = None
    dormancy_log_every: int = 1_000
    tanh_correction: str | None = None

    def __post_init__(self) -> None:
        if self.preset not in SB3_PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of {tuple(SB3_PRESETS)}")
        # ACE's values of the preset (ace_plug.ACE_PRESETS; SB3 updates the actor every gradient step,
        # so the authors' counts are SB3's updates), then the SB3-only options
        preset = dataclasses.asdict(ACESettings.preset(self.preset)) | SB3_PRESETS[self.preset]["ace"]
        for key, value in preset.items():
            if hasattr(self, key) and getattr(self, key) is None:
                object.__setattr__(self, key, value)
        if self.tanh_correction not in ("sb3", "exact", "authors"):
            raise ValueError(f"tanh_correction must be 'sb3', 'exact' or 'authors', got {self.tanh_correction!r}")
        if self.dormancy_log_every < 0:
            raise ValueError(f"dormancy_log_every must be >= 0, got {self.dormancy_log_every}")
        object.__setattr__(self, "causal_options", dict(self.causal_options or {}))
        ace_settings(self)  # ACESettings checks the ACE values (a ValueError naming the field)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Every option, as a keyword of this class, of the models and of the callback."""
        return tuple(f.name for f in fields(cls))

    def store(self, owner: Any) -> None:
        """Set the resolved options as plain attributes of ``owner`` (a model or callback):
        scalars SB3's ``save`` writes as JSON, read back by ``load``."""
        for f in fields(self):
            value = getattr(self, f.name)
            setattr(owner, f.name, dict(value) if isinstance(value, Mapping) else value)

    @classmethod
    def take(cls, options: SB3ACEOptions | None, kwargs: dict[str, Any], owner: str) -> SB3ACEOptions:
        """The options of ``owner``: ``options`` or the ACE keywords popped from ``kwargs``, not both."""
        given = {f.name: kwargs.pop(f.name) for f in fields(cls) if f.name in kwargs}
        if options is None:
            return cls(**given)
        if not isinstance(options, cls):
            raise TypeError(f"{owner}: ace_options must be an SB3ACEOptions, got {type(options).__name__}")
        if given:
            raise TypeError(f"{owner}: pass the ACE options either as ace_options= or as keywords, not both "
                            f"(got ace_options and {sorted(given)})")
        return options


def ace_settings(opts: Any) -> ACESettings:
    """The :class:`ace_plug.ACESettings` of the ACE options stored on ``opts`` (an
    :class:`SB3ACEOptions`, or a model / callback that stored them): the dormancy measured
    every ``dormancy_log_every`` updates (0: only at resets)."""
    return ACESettings.from_fields(opts, measure_every=opts.dormancy_log_every or None,
                                   causal_sync=bool(opts.causal_sync))

