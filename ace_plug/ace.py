"""The three ACE plug-ins composed into one object for any training loop.

:class:`ACE` owns what ACE adds to an off-policy actor-critic (paper Algorithm 1):

* the causal weights ``w`` of the action dimensions on the reward, refitted on the
  local buffer D_c (Section 3.1, Eq. 1; a :class:`~ace_plug.causal.CausalWeights`),
* the causality-aware log-probability ``sum_i w_i log pi(a_i|s)`` that replaces
  ``log pi(a|s)`` in every max-entropy term (Eq. 2-3), or, for agents that explore by
  action noise, the per-dimension noise std scaled by ``w`` (Appendix "ACE for visual RL"),
* the gradient-dormancy-guided soft reset of the policy, the critics and their targets
  (Definitions 3.1-3.2, Eq. 4; a :class:`~ace_plug.dormancy.DormancyGuidedReset`).

Each piece can be switched off (``causal=False``, ``reset=False``), so one object also
serves the ablations (CausalSAC, SAC + reset) and plain SAC, where it measures the
policy's gradient dormancy for the logs only. The bare functions (:func:`causal_log_prob`,
:func:`soft_reset`, ...) stay available for loops that want one piece alone.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn

from ace_plug.causal import CausalWeights, FitRecord, weight_spread
from ace_plug.dormancy import (
    TARGET_INITS,
    DormancyGuidedReset,
    GroupLike,
    ResetEvent,
    TargetsLike,
    check_eta_range,
    gradient_dormancy,
    orthogonal_init,
)
from ace_plug.entropy import causal_log_prob
from ace_plug.noise import causal_noise_std
from ace_plug.presets import RESET_INITS, preset_values

__all__ = ["ACE", "ACESettings"]

_log = logging.getLogger("ace_plug.causal")


def _device_of(module: nn.Module | None) -> torch.device:
    if module is not None:
        for p in module.parameters():
            return p.device
    return torch.device("cpu")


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
            ``reset_parameters()``), ``"orthogonal"`` (gain 1, zero biases; the authors')
            or a per-module initialiser ``fn(module)`` applied to the fresh copy.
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
    reset_init: str | Callable[[nn.Module], None] = "default"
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
        check_eta_range(self.eta_min, self.eta_max, "ACESettings")
        if not (callable(self.reset_init) or self.reset_init in RESET_INITS):
            raise bad("reset_init", f"one of {RESET_INITS} or a per-module initialiser")
        if self.target_reset not in TARGET_INITS:
            raise bad("target_reset", f"one of {TARGET_INITS}")
        if self.measure_every is not None and int(self.measure_every) < 1:
            raise bad("measure_every", ">= 1 or None")
        if self.causal_options is None:  # as ACE's keyword took it: no further options
            object.__setattr__(self, "causal_options", {})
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

    @classmethod
    def of(cls, settings: ACESettings | None = None, **fields: Any) -> ACESettings:
        """``settings`` (default: the paper's) with ``fields`` changed: what :class:`ACE`
        and :meth:`build` take. :data:`ACE.KEYWORD_ALIASES` names are accepted too.

        Raises:
            TypeError: a keyword that is no field (the message lists the fields), or a field
                given under both its name and its alias.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        for alias, name in ACE.KEYWORD_ALIASES.items():
            if alias in fields:
                if name in fields:
                    raise TypeError(f"give {name}= or its older name {alias}=, not both")
                fields[name] = fields.pop(alias)
        unknown = sorted(set(fields) - names)
        if unknown:
            raise TypeError(f"unknown ACE setting(s) {unknown}; the settings are the fields of ACESettings: "
                            f"{sorted(names)}")
        base = settings if settings is not None else cls()
        if not isinstance(base, cls):
            raise TypeError(f"settings must be an ACESettings, got {type(base).__name__}")
        return base.replace(**fields) if fields else base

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
        return ACE(action_dim, actor, actor_optimizer, settings=self, causal=causal, reset=reset, others=others,
                   policy_targets=policy_targets, generator=generator, device=device)

    @property
    def init_fn(self) -> Callable[[nn.Module], None] | None:
        """The per-module initialiser of a reset's fresh networks (None: PyTorch's default)."""
        if callable(self.reset_init):
            return self.reset_init
        return orthogonal_init if self.reset_init == "orthogonal" else None


class ACE:
    """ACE's causal weights, causality-aware log-prob and dormancy-guided reset, together.

    Call sites in a loop (the reference agents mark each with ``# ACE:``):

    1. every environment step: ``ace.observe(obs, action, reward)`` feeds D_c and refits
       the weights every ``causal_interval`` steps (True when new weights arrived);
    2. in the losses: ``ace.log_prob(per_dim_log_prob)`` instead of the summed log-prob,
       in the critic's soft target, the actor loss and the temperature loss (Eq. 2-3);
       agents that explore by noise use ``ace.noise_std(base_std)``;
    3. once per policy update, after the actor's ``loss.backward()`` and
       ``optimizer.step()`` and before the next ``zero_grad()``:
       ``ace.after_actor_backward()`` reads the policy's gradients, measures their
       dormancy when a reset is due (or every ``measure_every`` updates, for the logs) and
       soft resets policy, critics and targets when due (Eq. 4).

    Args:
        action_dim: ``dim A``.
        actor: the policy; its gradients drive the reset, its device holds :attr:`weights`.
            May be None when ``reset=False`` and nothing is measured (noise-only agents
            that measure nothing, offline fits).
        actor_optimizer: the policy's optimiser (its state is cleared at a reset).
        others: networks reset with the policy: ``(critic, critic_optimizer, targets)``
            tuples (``targets`` one module or a list), modules, or
            :class:`~ace_plug.dormancy.ResetGroup`.
        settings: ACE's values, an :class:`ACESettings` (default: the paper's table; for
            the authors' values ``ACESettings.preset("authors")``).
        **fields: any field of :class:`ACESettings` as a keyword, over ``settings``:
            ``causal_sample_size`` (N_c), ``causal_interval`` (I), ``causal_method``,
            ``reset_interval``, ``reset_start``, ``eta_max``, ``measure_every``, ...
            (``tau`` and ``strict`` are accepted for ``dormancy_tau`` and
            ``dormancy_strict``: :data:`KEYWORD_ALIASES`). Checked once, by ACESettings.
        causal: True to build a :class:`~ace_plug.causal.CausalWeights` from the
            ``causal_*`` settings, an existing one to use it, or False for ``w = 1``
            (plain SAC's entropy).
        reset: True to build a :class:`~ace_plug.dormancy.DormancyGuidedReset` from the
            ``reset_*`` settings, an existing one, or False for no reset.
        policy_targets: target copies of the policy (TD3's, DDPG's actor target), reset
            with the policy.
        generator: ``torch.Generator`` or int seed of the fresh initialisations.
        device: where :attr:`weights` live (default: the actor's device).

    Example:
        >>> import torch
        >>> from ace_plug.synthetic import synthetic_transitions
        >>> actor, critic = torch.nn.Linear(4, 6), torch.nn.Linear(7, 1)
        >>> actor_opt = torch.optim.Adam(actor.parameters())
        >>> critic_opt = torch.optim.Adam(critic.parameters())
        >>> ace = ACE(3, actor, actor_opt, others=[(critic, critic_opt, [])],
        ...           causal_sample_size=500, causal_interval=500, reset_interval=2, reset_start=0)
        >>> s, a, r, true = synthetic_transitions(500, state_dim=4, action_dim=3)
        >>> ace.observe(s, a, r)                      # D_c full: the first fit
        True
        >>> torch.argsort(ace.weights, descending=True).tolist()
        [0, 1, 2]
        >>> ace.log_prob(torch.zeros(8, 3)).shape     # weighted per-dimension sum (Eq. 2)
        torch.Size([8])
        >>> for _ in range(2):                        # two policy updates
        ...     actor_opt.zero_grad(); actor(torch.randn(16, 4)).pow(2).mean().backward(); actor_opt.step()
        ...     event = ace.after_actor_backward()
        >>> event.reset, 0.0 <= event.eta <= 0.8
        (True, True)
        >>> sorted(ace.progress())
        ['causal/failures', 'causal/fits', 'causal/skipped_fits', 'causal/uniform_fits', 'causal/weight_spread', 'dormancy', 'reset/count', 'reset/last_eta', 'weights']
        >>> ace.causal_summary()
        '0 of 1 fits gave uniform weights (0 skipped)'
        >>> ace.close()
    """

    #: ACE's older keyword names of two :class:`ACESettings` fields, still accepted.
    KEYWORD_ALIASES: Mapping[str, str] = {"tau": "dormancy_tau", "strict": "dormancy_strict"}

    def __init__(
        self,
        action_dim: int,
        actor: nn.Module | None = None,
        actor_optimizer: torch.optim.Optimizer | None = None,
        *,
        settings: ACESettings | None = None,
        others: Sequence[GroupLike] = (),
        policy_targets: TargetsLike = (),
        causal: bool | CausalWeights = True,
        reset: bool | DormancyGuidedReset = True,
        generator: torch.Generator | int | None = None,
        device: torch.device | str | None = None,
        **fields: Any,
    ) -> None:
        if int(action_dim) < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        s = ACESettings.of(settings, **fields)
        #: ACE's values (the paper's table unless given), checked once by :class:`ACESettings`.
        self.settings = s
        self.action_dim = int(action_dim)
        self.actor = actor
        self.tau = float(s.dormancy_tau)
        self.strict = bool(s.dormancy_strict)
        self.measure_every = None if s.measure_every is None else int(s.measure_every)
        self.device = torch.device(device) if device is not None else _device_of(actor)

        self.causal_tracker: CausalWeights | None
        if isinstance(causal, CausalWeights):
            if causal.action_dim != self.action_dim:
                raise ValueError(f"causal has action_dim {causal.action_dim}, ACE {self.action_dim}")
            self.causal_tracker = causal
        elif causal is True:
            options = dict(s.causal_options)
            if s.causal_sync:
                options["background"] = False
            self.causal_tracker = CausalWeights(
                self.action_dim, sample_size=s.causal_sample_size, interval=s.causal_interval,
                method=s.causal_method, temperature=s.causal_temperature, **options,
            )
        elif causal is False or causal is None:
            self.causal_tracker = None
        else:
            raise TypeError(f"causal must be a bool or a CausalWeights, got {type(causal).__name__}")

        self.ace_reset: DormancyGuidedReset | None
        if isinstance(reset, DormancyGuidedReset):
            self.ace_reset = reset
        elif reset is True:
            if actor is None:
                raise ValueError("reset=True needs the actor (its gradient dormancy drives the reset)")
            self.ace_reset = DormancyGuidedReset(
                actor, actor_optimizer, others=others, interval=s.reset_interval, start=s.reset_start,
                tau=s.dormancy_tau, eta_max=s.eta_max, eta_min=s.eta_min, measure_every=s.measure_every,
                generator=generator, strict=s.dormancy_strict, init_fn=s.init_fn, target_init=s.target_reset,
                policy_targets=policy_targets, zero_based=s.reset_zero_based,
            )
        elif reset is False or reset is None:
            self.ace_reset = None
        else:
            raise TypeError(f"reset must be a bool or a DormancyGuidedReset, got {type(reset).__name__}")
        if self.measure_every is not None and self.ace_reset is None and actor is None:
            raise ValueError("measure_every needs the actor (its gradients are measured)")

        self._weights = torch.ones(self.action_dim, device=self.device)
        self._updates = 0  # policy updates, counted here only without the reset (which counts them)
        self._closed = False  # close() reports a run without a causal fit once
        self._dropped_fit: int | None = None  # data step of a first fit that close() dropped
        self.dormancy = float("nan")  # the policy's last measured gradient dormancy degree

    @property
    def updates(self) -> int:
        """Policy updates so far (:meth:`after_actor_backward` calls): the reset's count
        when there is one, so the schedule and this number cannot drift apart."""
        return self.ace_reset.updates if self.ace_reset is not None else self._updates

    @updates.setter
    def updates(self, value: int) -> None:
        if self.ace_reset is not None:
            self.ace_reset.updates = int(value)
        else:
            self._updates = int(value)

    # ------------------------------------------------------------------ (1) causal weights
    @property
    def weights(self) -> torch.Tensor:
        """The causal weights ``w`` (float32, ``(dim A,)``, on :attr:`device`); ones before a fit."""
        return self._weights

    def observe(self, obs: ArrayLike, action: ArrayLike, reward: ArrayLike) -> bool:
        """Add one transition (``action`` ``(A,)``) or a batch (``(n, A)``) to D_c; refit when due.

        Returns:
            True when new weights arrived during this call (a fit finished).
        """
        if self.causal_tracker is None:
            return False
        self.causal_tracker.add(obs, action, reward)
        return self.maybe_refit()

    def maybe_refit(self) -> bool:
        """Collect a finished background fit and start one that is due, adding no data
        (:meth:`observe` adds, then calls this; a loop that adds data only now and then,
        such as an offline agent, calls it once per update to collect background fits).

        Returns:
            True when new weights arrived during this call.
        """
        if self.causal_tracker is None or not self.causal_tracker.maybe_refit():
            return False
        self._weights = torch.as_tensor(self.causal_tracker.weights, device=self.device)
        return True

    def fit_on(self, obs: ArrayLike, action: ArrayLike, reward: ArrayLike) -> bool:
        """Add a batch of transitions to D_c and fit now, in the foreground, whatever the
        estimator (a pending background fit is dropped): e.g. an offline agent's first fit
        on a random subset of its dataset, which must be ready before the first update.

        Returns:
            True when new weights arrived (False without the causal piece, or when the
            fit was skipped, e.g. constant rewards; see ``causal_tracker.diagnostics``).
        """
        if self.causal_tracker is None:
            return False
        self.causal_tracker.add(obs, action, reward)
        if not self.causal_tracker.refit():
            return False
        self._weights = torch.as_tensor(self.causal_tracker.weights, device=self.device)
        return True

    def wait(self, timeout: float | None = None) -> bool:
        """Block until a pending background fit lands (at most ``timeout`` seconds), and use it.

        Waiting on ``causal_tracker.wait()`` directly would collect the fit there and leave
        :attr:`weights` at the previous fit's values; this updates them.

        Returns:
            True when new weights arrived (False without the causal piece or a pending fit).
        """
        if self.causal_tracker is None or not self.causal_tracker.wait(timeout):
            return False
        self._weights = torch.as_tensor(self.causal_tracker.weights, device=self.device)
        return True

    def set_weights(self, weights: ArrayLike | torch.Tensor) -> None:
        """Use these weights (e.g. restored, or fitted elsewhere); shape ``(dim A,)``, finite."""
        w = torch.as_tensor(np.asarray(weights, dtype=np.float32) if not isinstance(weights, torch.Tensor)
                            else weights.detach().float(), device=self.device)
        if w.shape != (self.action_dim,) or not bool(torch.isfinite(w).all()):
            raise ValueError(f"weights must be finite with shape ({self.action_dim},), got {tuple(w.shape)}")
        self._weights = w

    # ------------------------------------------------------------------ (2) entropy / noise
    def log_prob(self, per_dim_log_prob: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
        """``sum_i w_i log pi(a_i|s)`` (Eq. 2): shape ``(B,)``, or ``(B, 1)`` with ``keepdim``."""
        return causal_log_prob(per_dim_log_prob, self._weights, keepdim=keepdim)

    def noise_std(self, base_std: float | torch.Tensor, **options: Any) -> torch.Tensor:
        """Per-dimension exploration std scaled by ``w`` (mean kept); see :func:`causal_noise_std`."""
        return causal_noise_std(base_std, self._weights, **options)

    # ------------------------------------------------------------------ (3) dormancy / reset
    def measures_next(self) -> bool:
        """Whether the next :meth:`after_actor_backward` reads the actor's gradients (a reset
        is due, or a ``measure_every``-th update). Most updates do not: code that keeps the
        gradients elsewhere (a population's fused networks) hands them over only when this
        is True.

        Example:
            >>> actor = torch.nn.Linear(3, 2)
            >>> ace = ACE(2, actor=actor, causal=False, reset=False, measure_every=2)
            >>> [ace.measures_next(), ace.after_actor_backward(), ace.measures_next()]
            [False, None, True]
        """
        if self.ace_reset is not None:
            return self.ace_reset.measures()
        return self.measure_every is not None and self.actor is not None and (self._updates + 1) % self.measure_every == 0

    def after_actor_backward(self) -> ResetEvent | None:
        """Count one policy update; measure dormancy and soft reset when due (Eq. 4).

        Call it after the actor's ``loss.backward()`` and ``optimizer.step()``, before the
        next ``zero_grad()`` (the gradients it reads are still in ``.grad``).

        Returns:
            The :class:`~ace_plug.dormancy.ResetEvent` of an update that measured
            (``event.reset`` tells whether it also reset), else None.
        """
        event: ResetEvent | None = None
        if self.ace_reset is not None:
            event = self.ace_reset.step()
        else:
            self._updates += 1
            if self.measure_every is not None and self._updates % self.measure_every == 0 and self.actor is not None:
                event = ResetEvent(self._updates, gradient_dormancy(self.actor, self.tau, strict=self.strict), 0.0, False)
        if event is not None:
            self.dormancy = float(event.dormancy)
        return event

    # ------------------------------------------------------------------ reporting
    @property
    def history(self) -> dict[str, list[Any]]:
        """``{"fits": [FitRecord, ...], "resets": [ResetEvent, ...]}`` so far."""
        fits: list[FitRecord] = list(self.causal_tracker.history) if self.causal_tracker is not None else []
        resets: list[ResetEvent] = list(self.ace_reset.history) if self.ace_reset is not None else []
        return {"fits": fits, "resets": resets}

    def progress(self) -> dict[str, Any]:
        """Numbers for logs and progress bars, under the keys every agent logs.

        With the causal piece: ``weights`` (numpy), ``causal/fits`` (fits that produced
        weights), ``causal/uniform_fits`` (those whose weights came out all 1: every effect
        pruned), ``causal/skipped_fits`` (fits the data refused, e.g. a constant reward
        before a sparse task's first success), ``causal/failures`` (fits that raised) and
        ``causal/weight_spread`` (``max(w) / min(w)`` of the current :attr:`weights`, 1.0
        when uniform): while the weights are uniform, ACE's entropy is plain SAC's. They
        are always there (0 / 1.0 before a fit), so a CSV gets its columns from the first
        row. Then ``dormancy`` (the last measured gradient dormancy degree, once measured),
        and with the reset piece ``reset/count`` (resets so far) and ``reset/last_eta``
        (the last reset's eta, nan before one): a plot finds the resets where the count rises.
        """
        out: dict[str, Any] = {}
        if self.causal_tracker is not None:
            out["weights"] = self._weights.cpu().numpy()
            diag = self.causal_tracker.diagnostics
            out["causal/fits"] = int(diag["fits"])
            out["causal/uniform_fits"] = int(diag["uniform_fits"])
            out["causal/skipped_fits"] = int(diag["skips"])
            out["causal/failures"] = int(diag["failures"])
            out["causal/weight_spread"] = weight_spread(out["weights"])
        if self.dormancy == self.dormancy:  # not nan
            out["dormancy"] = self.dormancy
        if self.ace_reset is not None:
            events = self.ace_reset.history
            out["reset/count"] = len(events)
            out["reset/last_eta"] = float(events[-1].eta) if events else float("nan")
        return out

    def fit_history(self) -> tuple[list[int], list[list[float]]]:
        """``(steps, weights)`` of the causal fits: the transitions observed at each fit's
        data snapshot and the weights it gave (for a plot of the weights over training)."""
        fits = self.history["fits"]
        return [h.step for h in fits], [np.asarray(h.weights).tolist() for h in fits]

    def causal_summary(self) -> str | None:
        """The end-of-run line on the causal weights, e.g. "3 of 5 fits gave uniform weights
        (1 skipped)" (:meth:`CausalWeights.summary_line
        <ace_plug.causal.CausalWeights.summary_line>`); None without the causal piece.

        When no causal fit ran (D_c never held the transitions a fit needs), the line says
        so and what to change, in the words :meth:`close` logs:

        Example:
            >>> ace = ACE(2, causal_sample_size=1000, reset=False)
            >>> _ = ace.observe(np.zeros((300, 3)), np.zeros((300, 2)), np.zeros(300))
            >>> print(ace.causal_summary())
            0 of 0 fits gave uniform weights (0 skipped): no causal fit ran (D_c held 300 of the 1000 transitions a fit needs), so the weights stayed 1 and ACE's entropy was plain SAC's throughout; a smaller causal_sample_size (N_c) or a longer run gives one
        """
        if self.causal_tracker is None:
            return None
        line = self.causal_tracker.summary_line()
        if self._no_fit_ran():
            line += f"; {self._no_fit_hint()}"
        return line

    def _no_fit_attempted(self) -> bool:
        assert self.causal_tracker is not None
        diag = self.causal_tracker.diagnostics
        return int(diag["fits"]) + int(diag["skips"]) + int(diag["failures"]) == 0

    def _no_fit_ran(self) -> bool:
        """Whether the causal piece is on and no fit ran (none finished, skipped, failed or pending)."""
        tracker = self.causal_tracker
        return tracker is not None and not tracker.pending and self._no_fit_attempted()

    def _no_fit_hint(self) -> str:
        tracker = self.causal_tracker
        assert tracker is not None
        if tracker.steps == 0:
            return "observe() was never called: call ace.observe(obs, action, reward) at every environment step"
        if self._dropped_fit is not None:
            return (f"the first fit, on the data at step {self._dropped_fit}, was still running in the background "
                    "when close() dropped it (ace.wait() before close() keeps it)")
        return "a smaller causal_sample_size (N_c) or a longer run gives one"

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """D_c, weights, schedule and counters (plain types, tensors and arrays)."""
        return {
            "weights": self._weights.cpu(),
            "updates": self.updates,
            "dormancy": self.dormancy,
            "causal": self.causal_tracker.state_dict() if self.causal_tracker is not None else None,
            "reset": self.ace_reset.state_dict() if self.ace_reset is not None else None,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved (a piece switched off here is ignored)."""
        self.set_weights(state["weights"])
        self.updates = int(state["updates"])
        self.dormancy = float(state["dormancy"])
        if self.causal_tracker is not None and state.get("causal") is not None:
            self.causal_tracker.load_state_dict(state["causal"])
        if self.ace_reset is not None and state.get("reset") is not None:
            self.ace_reset.load_state_dict(state["reset"])

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop the causal fit's background worker, if any (safe to call twice).

        A run in which no causal fit ran (D_c never held the ``causal_sample_size``
        transitions the first fit needs, :meth:`observe` was never called, or the first
        background fit was still running) trained with weights all 1, i.e. with plain SAC's
        entropy: the first ``close()`` says so with one WARNING on the ``"ace_plug.causal"``
        logger, where the causal fits report (shown on stderr when logging is not
        configured), in the words of :meth:`causal_summary`.

        Example:
            >>> import logging, sys
            >>> shown = logging.StreamHandler(sys.stdout)
            >>> logging.getLogger("ace_plug.causal").addHandler(shown)
            >>> ace = ACE(2, causal_sample_size=1000, reset=False)
            >>> _ = ace.observe(np.zeros((300, 3)), np.zeros((300, 2)), np.zeros(300))
            >>> ace.close()  # doctest: +ELLIPSIS
            ACE.close(): 0 of 0 fits gave uniform weights (0 skipped): no causal fit ran (D_c held 300 of the 1000 transitions ...
            >>> ace.close()  # said once
            >>> logging.getLogger("ace_plug.causal").removeHandler(shown)
        """
        tracker = self.causal_tracker
        if tracker is not None:
            first_pending = tracker.pending and self._no_fit_attempted()
            if first_pending:
                self._dropped_fit = tracker.diagnostics["attempt_step"]
            tracker.close()
            if not self._closed and self._no_fit_ran():
                _log.warning("ACE.close(): %s", self.causal_summary())
        self._closed = True

    def __enter__(self) -> ACE:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        parts = [f"action_dim={self.action_dim}"]
        if self.causal_tracker is not None:
            parts.append(f"causal={self.causal_tracker.method_name!r}")
        if self.ace_reset is not None:
            parts.append(f"reset_interval={self.ace_reset.interval}")
        return f"ACE({', '.join(parts)})"
