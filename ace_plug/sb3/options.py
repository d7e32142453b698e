"""The ACE options of the stable-baselines3 drop-in (:class:`SB3ACEOptions`) and its presets.

ACE's own values are :class:`ace_plug.ACESettings`' fields, spelled there once: an
:class:`SB3ACEOptions` holds one resolved ``ACESettings`` and adds only what is SB3's own
(the two switches, the preset's name, the actor's tanh correction and how often the
dormancy is logged).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ace_plug.settings import ACESettings

__all__ = ["ACE_FIELDS", "PAPER_KWARGS", "SB3_PRESETS", "SB3ACEOptions", "TANH_CORRECTIONS", "ace_settings"]

#: SB3 settings closer to the paper's hyperparameter table (Appendix D): hidden 512,
#: batch 512; 5,000 random steps is the ACE release's default config (its training script
#: overrides it to 10,000). ``ACESAC`` keeps SB3's defaults unless you pass these.
PAPER_KWARGS: dict[str, Any] = {
    "batch_size": 512,
    "learning_starts": 5_000,
    "policy_kwargs": {"net_arch": [512, 512]},
}

#: ``ACESAC(preset=...)``: the SB3-only ACE options (``"ace"``) and SB3 keywords (``"sb3"``) of
#: each preset, over ACE's values of the same name in :data:`ace_plug.ACE_PRESETS` (the one
#: table); an option or keyword given explicitly wins. ``"paper"`` is ACESAC's defaults (the
#: paper's table for ACE, SB3's own defaults otherwise). ``"authors"`` is the ACE release as
#: read (``docs/paper-vs-code.md``) where SB3 expresses it: 3 x 1024 networks, batch 512,
#: 10,000 random steps, the reset every 100,000 updates (SB3 updates the actor with every
#: gradient step, so updates are the authors' count, from 0 as theirs: ``reset_zero_based``)
#: after update 5,000 (their ``updates > 5000``: ``reset_start`` 5,001), tau 0.05 with a strict
#: ``<``, eta in [0.1, 0.8], orthogonal fresh init and the target's own; the estimator
#: ``authors-lingam``. SB3's actor already has separate mean and log-std heads and clamps the
#: log-std to [-20, 2]. Not expressible in SB3, so left as SB3 has them: ELU in the first layer
#: (SB3 takes one ``activation_fn``), the xavier init (SB3 keeps PyTorch's), the policy delay
#: of 2 (SB3 updates the actor every step; ``target_update_interval`` only spaces Polyak) and
#: updates during the random steps (SB3 trains only after ``learning_starts``). Also from the
#: release: the tanh correction ``log(scale (1 - tanh(u)^2) + 1e-6)``
#: (``tanh_correction="authors"``) and blocking causal fits (``causal_sync=True``).
SB3_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {"ace": {"tanh_correction": "sb3"}, "sb3": {}},
    "authors": {
        "ace": {"tanh_correction": "authors"},
        "sb3": {"learning_starts": 10_000, "batch_size": 512, "policy_kwargs": {"net_arch": [1024, 1024, 1024]}},
    },
}

#: ``tanh_correction``: SB3's own, the authors' or the exact form (:class:`SB3ACEOptions`).
TANH_CORRECTIONS: tuple[str, ...] = ("sb3", "exact", "authors")

#: The fields of :class:`ace_plug.ACESettings` that are ACE options here, under their own
#: names: all but ``measure_every``, which SB3's ``dormancy_log_every`` sets.
ACE_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ACESettings) if f.name != "measure_every")


@dataclass(frozen=True, init=False)
class SB3ACEOptions:
    """The ACE options of :class:`~ace_plug.sb3.ACEOffPolicyMixin` (``ACESAC``, ``ACETD3``, ...)
    and of :class:`~ace_plug.sb3.ACECallback`, in one place. Pass them as keywords to either
    class, or build one object and pass it as ``ace_options=`` to share it between a model and
    a callback.

    The options are SB3's five below plus every field of :class:`ace_plug.ACESettings` but
    ``measure_every`` (``causal_method``, ``causal_sample_size``, ``causal_interval``,
    ``reset_interval``, ``dormancy_tau``, ``eta_min``, ...: :data:`ACE_FIELDS`, documented
    there), as keywords. Every ACE field not given takes the value of ``preset``
    (:meth:`ace_plug.ACESettings.preset`: the paper's table or the authors' values), as does
    ``tanh_correction`` (:data:`SB3_PRESETS`); a value given explicitly wins. The resolved
    ACE values are :attr:`settings`, and each is also an attribute of the options
    (``opts.reset_interval``); :meth:`names` lists every option.

    Args:
        causal: causality-aware entropy on (Eq. 2; TD3/DDPG: the causal exploration noise).
            Off: the actor's log-prob (noise) is SB3's.
        reset: dormancy-guided soft reset of actor, critic and their targets on (Eq. 4).
        preset: ``"paper"`` (default) or ``"authors"``: what fills the options not given.
        tanh_correction: the tanh correction of the actor's log-probs (SAC, TQC, CrossQ):
            ``"sb3"`` (SB3's ``log(1 - tanh(u)^2 + 1e-6)``, preset ``paper``), ``"authors"``
            (``log(scale (1 - tanh(u)^2) + 1e-6)`` with the env box's scale, the authors'
            ``model/model.py`` line 117; preset ``authors``; SB3's own form when the box is
            ``[-1, 1]``) or ``"exact"`` (:func:`ace_plug.squashed_gaussian_log_prob`).
            Models only: :class:`~ace_plug.sb3.ACECallback` leaves the algorithm's actor as it is.
        dormancy_log_every: measure and log the actor's gradient dormancy every this many
            updates (0: only at resets); the settings' ``measure_every``.
        settings: the ACE values to start from instead of the preset's (an
            :class:`ace_plug.ACESettings`; its ``measure_every`` is replaced by
            ``dormancy_log_every``); the ACE keywords still win over it.
        **ace: the ACE fields (:data:`ACE_FIELDS`).

    Raises:
        TypeError: a keyword that is no option (the message lists them).
        ValueError: an unknown preset or ``tanh_correction``, a negative
            ``dormancy_log_every``, or an ACE value that :class:`ace_plug.ACESettings`
            refuses (the message names the field).

    Example:
        >>> opts = SB3ACEOptions(preset="authors", reset_interval=50_000)
        >>> opts.reset_interval, opts.dormancy_tau, opts.eta_min  # given, then the preset's
        (50000, 0.05, 0.1)
        >>> opts.settings == ACESettings.preset("authors", reset_interval=50_000, measure_every=1_000)
        True
        >>> SB3ACEOptions(reset_init="xavier")
        Traceback (most recent call last):
        ...
        ValueError: ACESettings.reset_init must be one of ('default', 'orthogonal') or a per-module initialiser, got 'xavier'
    """

    causal: bool = True
    reset: bool = True
    preset: str = "paper"
    tanh_correction: str = "sb3"
    dormancy_log_every: int = 1_000
    #: the resolved ACE values (what :meth:`ace_plug.ACESettings.build` makes the ACE object of)
    settings: ACESettings = dataclasses.field(default_factory=ACESettings)

    def __init__(
        self,
        causal: bool = True,
        reset: bool = True,
        preset: str = "paper",
        *,
        tanh_correction: str | None = None,
        dormancy_log_every: int = 1_000,
        settings: ACESettings | None = None,
        **ace: Any,
    ) -> None:
        if preset not in SB3_PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {tuple(SB3_PRESETS)}")
        unknown = sorted(set(ace) - set(ACE_FIELDS))
        if unknown:
            hint = " (SB3's name for it is dormancy_log_every, 0: only at resets)" if "measure_every" in unknown else ""
            raise TypeError(f"SB3ACEOptions got unknown option(s) {unknown}{hint}; the options are {list(self.names())}")
        if tanh_correction is None:
            tanh_correction = str(SB3_PRESETS[preset]["ace"]["tanh_correction"])
        if tanh_correction not in TANH_CORRECTIONS:
            raise ValueError(f"tanh_correction must be one of {TANH_CORRECTIONS}, got {tanh_correction!r}")
        if int(dormancy_log_every) < 0:
            raise ValueError(f"dormancy_log_every must be >= 0, got {dormancy_log_every}")
        if settings is not None and not isinstance(settings, ACESettings):
            raise TypeError(f"settings must be an ACESettings, got {type(settings).__name__}")
        ace["measure_every"] = int(dormancy_log_every) or None
        # ACE's values: the preset's (ace_plug.ACE_PRESETS; SB3 updates the actor every gradient step, so
        # the authors' counts are SB3's updates) or the given settings, with the given ones winning;
        # ACESettings checks them (a ValueError naming the field)
        resolved = ACESettings.preset(preset, **ace) if settings is None else settings.replace(**ace)
        for name, value in (("causal", bool(causal)), ("reset", bool(reset)), ("preset", preset),
                            ("tanh_correction", tanh_correction), ("dormancy_log_every", int(dormancy_log_every)),
                            ("settings", resolved)):
            object.__setattr__(self, name, value)

    def __getattr__(self, name: str) -> Any:
        """The ACE fields (:data:`ACE_FIELDS`) read from :attr:`settings`."""
        if name in ACE_FIELDS:
            return getattr(object.__getattribute__(self, "settings"), name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Every option, as a keyword of this class, of the models and of the callback: SB3's
        own (``causal``, ``reset``, ``preset``, ``tanh_correction``, ``dormancy_log_every``)
        then :data:`ACE_FIELDS`."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name != "settings") + ACE_FIELDS

    def values(self) -> dict[str, Any]:
        """``{option: resolved value}`` for every one of :meth:`names`."""
        return {name: getattr(self, name) for name in self.names()}

    @classmethod
    def from_fields(cls, source: Any) -> SB3ACEOptions:
        """The options stored as plain attributes of ``source`` (a model or callback, by
        :meth:`store`; SB3's ``load`` sets them back from the checkpoint), resolved already:
        the preset fills nothing in."""
        sb3 = {name: getattr(source, name) for name in ("causal", "reset", "preset", "tanh_correction",
                                                        "dormancy_log_every")}
        return cls(**sb3, settings=ACESettings.from_fields(source))

    def store(self, owner: Any) -> None:
        """Set every option on ``owner`` (a model or callback) as a plain attribute: values SB3's
        ``save`` writes (JSON where it can) and ``load`` sets back, a keyword given to ``load``
        winning (``ACESAC.load(path, causal_interval=500)``)."""
        for name, value in self.values().items():
            setattr(owner, name, dict(value) if isinstance(value, Mapping) else value)

    @classmethod
    def take(cls, options: SB3ACEOptions | None, kwargs: dict[str, Any], owner: str) -> SB3ACEOptions:
        """The options of ``owner``: ``options`` or the option keywords popped from ``kwargs``, not both."""
        given = {name: kwargs.pop(name) for name in cls.names() if name in kwargs}
        if options is None:
            return cls(**given)
        if not isinstance(options, cls):
            raise TypeError(f"{owner}: ace_options must be an SB3ACEOptions, got {type(options).__name__}")
        if given:
            raise TypeError(f"{owner}: pass the ACE options either as ace_options= or as keywords, not both "
                            f"(got ace_options and {sorted(given)})")
        return options


def ace_settings(opts: Any) -> ACESettings:
    """The :class:`ace_plug.ACESettings` of ``opts``: an :class:`SB3ACEOptions`' :attr:`~SB3ACEOptions.settings`,
    or those of the options a model or callback stored as attributes (:meth:`SB3ACEOptions.store`)."""
    return (opts if isinstance(opts, SB3ACEOptions) else SB3ACEOptions.from_fields(opts)).settings
