"""ACE for stable-baselines3 and sb3-contrib: ``ACESAC``, ``ACETQC``, ``ACECrossQ``,
``ACETD3``, ``ACEDDPG`` (drop-in subclasses, one mechanism: :func:`ace`) and
:class:`ACECallback` (any SB3 off-policy algorithm, unchanged).

Change one import and keep SB3's vector envs, callbacks (``EvalCallback``, checkpoints),
loggers (stdout, CSV, TensorBoard) and ``save`` / ``load``::

    from integrations.sb3_ace import ACESAC          # instead of: from stable_baselines3 import SAC
    model = ACESAC("MlpPolicy", "HalfCheetah-v5", verbose=1)
    model.learn(1_000_000)

    from sb3_contrib import TQC
    from integrations.sb3_ace import ace
    model = ace(TQC)("MlpPolicy", "HalfCheetah-v5")  # ace(TQC) is ACETQC

What ACE adds is one :class:`ace_plug.ACE` object, ``model.ace``; the algorithms'
``train()`` is not copied or changed. Search for ``# ACE:`` to find the call sites:

1. ``_store_transition``: every collected transition ``(s_t, a_t, r_t)`` of every env
   feeds D_c (``ace.observe``); new causal weights are copied into the actor.
2. squashed-Gaussian actors (SAC, TQC, CrossQ): :class:`ACEActorMixin` (``ACEActor`` for
   SAC): ``action_log_prob`` returns ``sum_i w_i log pi(a_i|s)`` (Eq. 2); the algorithm's
   ``train()`` uses it in the actor loss, the soft target and the temperature loss.
   Deterministic actors (TD3, DDPG): :class:`CausalActionNoise`, the exploration std of
   each action dimension scaled by its weight (:func:`ace_plug.causal_noise_std`).
3. a step post-hook on the actor's optimiser, right after the actor's backward pass and
   step (every actor update, also with TD3's and CrossQ's policy delay):
   ``ace.after_actor_backward()`` measures the actor's gradient dormancy and soft resets
   actor (and TD3's actor target), critic and critic target (CrossQ has none) when due (Eq. 4).

``ACESAC(..., preset="authors")`` takes the ACE authors' settings where SB3 can express them
(:data:`SB3_PRESETS`); ACE options and SB3 keywords given explicitly win.

``causal`` and ``reset`` switch the two plug-ins (``ACESAC(causal=False, reset=False)`` is
SB3's SAC, parameter for parameter, also with ``use_sde=True``, which the plug-ins do not
support; likewise for TQC, CrossQ, TD3 and DDPG). Logs: ``ace/causal_weight_i``,
``ace/dormancy``, ``ace/reset/eta``, ``ace/causal/fits``, ... . ``load`` also takes a plain SB3 checkpoint of
the algorithm (the ACE state starts fresh, with a warning). Loading is SB3's cloudpickle
``load``, which can run code: load only checkpoints you trust.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import sys
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.buffers import ReplayBuffer as SB3ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs
from stable_baselines3.sac.policies import Actor, CnnPolicy, MultiInputPolicy, SACPolicy

if __package__ in (None, ""):  # run as a script: make `ace_plug` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug import (
    ACE,
    ACESettings,
    CausalWeights,
    DormancyGuidedReset,
    causal_log_prob,
    causal_noise_std,
    squashed_gaussian_log_prob,
)
from ace_plug.dormancy import ResetEvent, ResetGroup

__all__ = [
    "ACEActor",
    "ACEPolicyMixin",
    "ACEMlpPolicy",
    "ACECnnPolicy",
    "ACEMultiInputPolicy",
    "ACESAC",
    "ACETQC",
    "ACECrossQ",
    "ACETD3",
    "ACEDDPG",
    "ACEActorMixin",
    "ACEOffPolicyMixin",
    "CausalActionNoise",
    "ACECallback",
    "ace",
    "ace_actor_class",
    "PAPER_KWARGS",
    "SB3_PRESETS",
    "SB3ACEOptions",
]

SelfACE = TypeVar("SelfACE", bound="ACEOffPolicyMixin")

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


class ACEActorMixin:
    """Makes a squashed-Gaussian SB3 actor (SAC's, TQC's, CrossQ's ``Actor``) return the
    causality-weighted log-prob (Eq. 2) from ``action_log_prob``; mix in before the actor.

    It needs what those three actors share: ``get_action_dist_params``, ``action_dist`` (a
    ``SquashedDiagGaussianDistribution`` unless gSDE), ``use_sde`` and ``action_space``.
    CrossQ's batch renormalisation layers sit inside ``get_action_dist_params`` and are
    used as CrossQ's ``train()`` sets them (it toggles their mode around each call).
    """

    causal_weights: th.Tensor
    use_sde: bool
    action_space: Any
    action_dist: Any

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.register_buffer(  # type: ignore[attr-defined]
            "causal_weights", th.ones(int(np.prod(self.action_space.shape)), dtype=th.float32))
        self._causal = not self.use_sde
        #: the tanh correction of the log-probs: ``"sb3"`` (SB3's ``log(1 - tanh(u)^2 + 1e-6)`` in
        #: its [-1, 1] action space), or ``"exact"`` / ``"authors"`` of
        #: :func:`ace_plug.squashed_gaussian_log_prob` with the env box's scale (set by the model's
        #: ``tanh_correction`` option, :class:`SB3ACEOptions`)
        self.tanh_correction = "sb3"

    @property
    def causal(self) -> bool:
        """Whether ``action_log_prob`` returns the causality-weighted log-prob (Eq. 2)."""
        return self._causal

    @causal.setter
    def causal(self, value: bool) -> None:
        if value and self.use_sde:
            raise ValueError(
                "ACE's causal log-prob needs the per-dimension log-probabilities of the squashed diagonal "
                "Gaussian; gSDE (use_sde=True) has its own state-dependent distribution: use causal=False"
            )
        self._causal = bool(value)

    def per_dim_log_prob(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Sample actions (reparameterised) and their per-dimension log-probabilities.

        ``log pi(a_i|s) = log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2 + eps)``: the terms
        that SB3's ``SquashedDiagGaussianDistribution.log_prob`` sums (SAC, Haarnoja et al.
        2018, Appendix C), kept per dimension. Actions are in SB3's squashed ``[-1, 1]``
        space (``policy.unscale_action`` maps them to the env's box).

        Returns:
            ``(actions, per_dim_log_prob)``, both of shape ``(batch, dim A)``.

        Raises:
            ValueError: with gSDE (``use_sde=True``), which has no such terms.
        """
        if self.use_sde:
            raise ValueError("per_dim_log_prob needs the squashed diagonal Gaussian; gSDE (use_sde=True) has none")
        mean_actions, log_std, kwargs = self.get_action_dist_params(obs)  # type: ignore[attr-defined]
        dist = self.action_dist
        actions = dist.actions_from_params(mean_actions, log_std, **kwargs)  # sets dist.gaussian_actions
        if self.tanh_correction != "sb3":  # the authors' or the exact form, with the env box's scale
            scale = (self.action_space.high - self.action_space.low) / 2.0
            return actions, squashed_gaussian_log_prob(dist.gaussian_actions, mean_actions, log_std, scale,
                                                       tanh_correction=self.tanh_correction)
        gaussian = dist.distribution.log_prob(dist.gaussian_actions)
        squash = th.log(1 - actions**2 + dist.epsilon)
        return actions, gaussian - squash

    def action_log_prob(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """``(actions, sum_i w_i log pi(a_i|s))``; the actor's own sum when ``causal`` is off
        (with the ``"sb3"`` tanh correction: SB3's own method)."""
        if not self.causal:
            if self.tanh_correction == "sb3":
                return super().action_log_prob(obs)  # type: ignore[misc]
            actions, per_dim = self.per_dim_log_prob(obs)
            return actions, per_dim.sum(dim=-1)
        actions, per_dim = self.per_dim_log_prob(obs)
        return actions, causal_log_prob(per_dim, self.causal_weights)  # ACE: the causality-aware log-prob (Eq. 2)


class ACEActor(ACEActorMixin, Actor):
    """SB3's SAC actor whose ``action_log_prob`` is the causality-weighted log-prob (Eq. 2).

    Same layers, same initialisation order and same sampling as
    :class:`stable_baselines3.sac.policies.Actor`; it adds a float32 buffer
    ``causal_weights`` of shape ``(dim A,)`` (all ones at creation, saved with the
    policy) and a switch ``causal`` (False: SB3's summed log-prob, bit for bit). With gSDE
    (``use_sde=True``) ``causal`` is False and cannot be switched on: gSDE's
    state-dependent noise has no per-dimension squashed-Gaussian log-probs to weight.

    Example:
        >>> import torch, gymnasium as gym
        >>> from integrations.sb3_ace import ACESAC
        >>> model = ACESAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, seed=0)
        >>> model.actor.causal_weights
        tensor([1.])
        >>> action, logp = model.actor.action_log_prob(torch.zeros(5, 3))
        >>> action.shape, logp.shape
        (torch.Size([5, 1]), torch.Size([5]))
    """


class ACEPolicyMixin:
    """Makes a SAC/TQC/CrossQ policy class build its actor as ``ace_actor_class`` (mix in before it).

    ``ace_actor_class`` is :class:`ACEActor` (SAC's actor); :func:`ace` sets the ACE twin
    of TQC's and CrossQ's actors on their policies.
    """

    actor_kwargs: dict[str, Any]
    ace_actor_class: ClassVar[type] = None  # type: ignore[assignment]  # set below / by ace()

    def make_actor(self, features_extractor: Any = None) -> ACEActorMixin:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)  # type: ignore[attr-defined]
        return self.ace_actor_class(**actor_kwargs).to(self.device)  # type: ignore[attr-defined]


ACEPolicyMixin.ace_actor_class = ACEActor


class ACEMlpPolicy(ACEPolicyMixin, SACPolicy):
    """SB3's SAC ``MlpPolicy`` with an :class:`ACEActor`."""


class ACECnnPolicy(ACEPolicyMixin, CnnPolicy):
    """SB3's SAC ``CnnPolicy`` with an :class:`ACEActor`."""


class ACEMultiInputPolicy(ACEPolicyMixin, MultiInputPolicy):
    """SB3's SAC ``MultiInputPolicy`` (Dict observations) with an :class:`ACEActor`."""


#: The ACE policy that a plain SB3 SAC checkpoint's policy class is loaded as.
_ACE_POLICY_FOR: dict[type, type[SACPolicy]] = {
    SACPolicy: ACEMlpPolicy,
    CnnPolicy: ACECnnPolicy,
    MultiInputPolicy: ACEMultiInputPolicy,
}


def _flat_obs(obs: np.ndarray | Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """Observations of ``n`` envs as rows; Dict observations concatenated in key order."""
    if isinstance(obs, Mapping):
        return np.concatenate([np.asarray(obs[k], dtype=np.float64).reshape(n, -1) for k in sorted(obs)], axis=1)
    return np.asarray(obs, dtype=np.float64).reshape(n, -1)


class CausalActionNoise(NormalActionNoise):
    """Gaussian action noise whose per-dimension std follows the causal weights (ACE, Appendix
    "ACE for visual RL"; the TD3 / DDPG counterpart of the causality-aware entropy, Eq. 2).

    A draw is ``N(mean, std)`` with ``std = causal_noise_std(sigma, w)`` for a scalar
    ``sigma`` and ``std = sigma * causal_noise_std(1, w)`` for a per-dimension ``sigma``: the
    mean std is kept, dimensions with a larger causal weight explore more. With ``w = 1``
    (before the first fit) a draw is SB3's :class:`~stable_baselines3.common.noise.NormalActionNoise`,
    bit for bit (same ``np.random.normal`` call on the same arrays).

    Args:
        mean: the noise mean, shape ``(dim A,)`` (SB3's ``mean``).
        sigma: the base std: a float or an array of shape ``(dim A,)`` (SB3's ``sigma``).
        weights: where the weights come from: None (all 1), an array ``(dim A,)``, or any
            object with a ``.weights`` attribute read at every draw: a
            :class:`ace_plug.CausalWeights`, an :class:`ace_plug.ACE` (``ACETD3`` and
            :class:`ACECallback` attach their ``ace`` object).
        dtype: dtype of the draws.
        min_std: as in :func:`ace_plug.causal_noise_std` (for a per-dimension ``sigma``
            the bounds are in units of ``sigma``).
        max_std: as in :func:`ace_plug.causal_noise_std`, in the same units.
        preserve_mean: as in :func:`ace_plug.causal_noise_std`.

    Pickling (SB3's ``save``) and ``copy.deepcopy`` (SB3's ``VectorizedActionNoise``): a
    pickle keeps the last weights read and drops the source (the model re-attaches its
    ``ace`` on load); a deep copy shares the source.

    Example:
        >>> import numpy as np
        >>> noise = CausalActionNoise(np.zeros(3), 0.3, weights=np.array([2.0, 0.5, 0.5]))
        >>> np.round(noise.std(), 3).tolist()
        [0.6, 0.15, 0.15]
    """

    def __init__(
        self,
        mean: np.ndarray,
        sigma: float | np.ndarray,
        weights: Any = None,
        *,
        dtype: Any = np.float32,
        min_std: float = 0.0,
        max_std: float = math.inf,
        preserve_mean: bool = True,
    ) -> None:
        super().__init__(mean, sigma, dtype=dtype)  # type: ignore[arg-type]
        self.options = {"min_std": float(min_std), "max_std": float(max_std), "preserve_mean": bool(preserve_mean)}
        self.source: Any = weights if hasattr(weights, "weights") else None
        dim = int(np.size(mean))
        self._weights = (np.ones(dim, dtype=np.float64) if weights is None or self.source is not None
                         else np.asarray(weights, dtype=np.float64).reshape(-1))
        if self._weights.shape != (dim,):
            raise ValueError(f"weights must have shape ({dim},) like mean, got {self._weights.shape}")
        self._source_weights: Any = None  # the source's last weights object (ACE swaps it at a refit)
        self._std_for: np.ndarray | None = None
        self._std: np.ndarray | None = None

    def current_weights(self) -> np.ndarray:
        """The causal weights of the next draw (float64, ``(dim A,)``)."""
        if self.source is not None:
            w = self.source.weights
            if w is not self._source_weights:  # ACE.weights is one tensor until the next fit: convert once
                self._source_weights = w
                w = w.detach().cpu().numpy() if isinstance(w, th.Tensor) else np.asarray(w)
                self._weights = np.asarray(w, dtype=np.float64).reshape(-1)
        return self._weights

    def std(self) -> np.ndarray:
        """The per-dimension std of the next draw (recomputed only when the weights change)."""
        w = self.current_weights()
        if self._std is not None and w is self._std_for:
            return self._std
        if self._std is None or self._std_for is None or not np.array_equal(w, self._std_for):
            sigma = np.asarray(self._sigma, dtype=np.float64)
            if sigma.ndim == 0:
                self._std = causal_noise_std(float(sigma), w, **self.options)
            else:
                self._std = sigma * causal_noise_std(1.0, w, **self.options)
        self._std_for = w
        return self._std

    def __call__(self) -> np.ndarray:
        return np.random.normal(self._mu, self.std()).astype(self._dtype)

    def sample(self, n: int) -> np.ndarray:
        """``n`` draws at once, shape ``(n, dim A)``, from NumPy's global RNG like ``__call__``
        (the first row is what ``__call__`` would have drawn)."""
        return np.random.normal(self._mu, self.std(), size=(int(n), *np.shape(self._mu))).astype(self._dtype)

    def __repr__(self) -> str:
        return f"CausalActionNoise(mu={self._mu}, sigma={self._sigma}, weights={self.current_weights()})"

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        if state.get("source") is not None:
            state["_weights"] = self.current_weights().copy()
        state["source"] = state["_source_weights"] = None  # a tracker may own a worker; the model re-attaches
        return state

    def __deepcopy__(self, memo: dict[int, Any]) -> CausalActionNoise:
        new = object.__new__(type(self))
        new.__dict__.update({k: v if k == "source" else copy.deepcopy(v, memo) for k, v in self.__dict__.items()})
        return new


def _as_causal_noise(noise: Any, action_space: Any) -> CausalActionNoise:
    """The model's exploration noise as a :class:`CausalActionNoise` (TD3 / DDPG with ``causal=True``).

    None gets ``sigma = 0.1`` (the TD3 paper's exploration std, Fujimoto et al. 2018; SB3's
    TD3 has no noise by default); a ``NormalActionNoise`` keeps its mean and sigma.
    """
    if isinstance(noise, CausalActionNoise):
        return noise
    dim = int(np.prod(action_space.shape))
    if noise is None:
        return CausalActionNoise(np.zeros(dim), 0.1 * np.ones(dim))
    if isinstance(noise, NormalActionNoise):
        return CausalActionNoise(noise._mu, noise._sigma, dtype=noise._dtype)
    raise TypeError(
        f"causal=True scales the exploration noise by the causal weights: pass action_noise=None, a "
        f"NormalActionNoise or a CausalActionNoise, got {type(noise).__name__} (or use causal=False)"
    )


def _attach_noise(noise: Any, source: Any) -> None:
    """Make a :class:`CausalActionNoise` (or each of a ``VectorizedActionNoise``'s) read ``source.weights``."""
    for n in getattr(noise, "noises", [noise]):
        if isinstance(n, CausalActionNoise) and source is not None:
            n.source = source


def _drop_sampled_tensors(actor: Any) -> None:
    """Forget the tensors of the last sample that SB3's squashed Gaussian keeps
    (``distribution``, ``gaussian_actions``): after a log-prob with gradients (CrossQ's actor
    update comes last in its ``train()``) they are non-leaf, and the soft reset's fresh copy
    (``copy.deepcopy``) of the actor would refuse them. Every sample sets them again."""
    dist = getattr(actor, "action_dist", None)
    if dist is not None and hasattr(dist, "gaussian_actions"):
        dist.distribution = None
        dist.gaussian_actions = None


def _record_event(logger: Any, event: ResetEvent, ace_obj: ACE | None, verbose: int = 0) -> None:
    """``ace/dormancy`` of a measured update; ``ace/reset/eta``, ``ace/reset/dormancy`` and
    ``ace/reset/count`` of a reset, in SB3's logger (the agents' keys,
    :data:`integrations.common.agent.LOGGED_KEYS`, under SB3's ``ace/`` namespace)."""
    logger.record("ace/dormancy", event.dormancy)
    if event.reset:
        logger.record("ace/reset/eta", event.eta)
        logger.record("ace/reset/dormancy", event.dormancy)
        resets = ace_obj.ace_reset if ace_obj is not None else None
        logger.record("ace/reset/count", len(resets.history) if resets is not None else 0)
        if verbose >= 1:
            print(f"ACE: soft reset at update {event.update}, dormancy {event.dormancy:.3f}, eta {event.eta:.3f}")


def _record_progress(logger: Any, ace_obj: ACE) -> None:
    """:meth:`ace_plug.ACE.progress` under ``ace/*`` (``ace/causal_weight_<i>`` for the weights)."""
    for key, value in ace_obj.progress().items():
        if key == "weights":
            for i, wi in enumerate(np.asarray(value).ravel().tolist()):
                logger.record(f"ace/causal_weight_{i}", wi)
        elif math.isfinite(value):  # reset/last_eta is nan before the first reset
            logger.record(f"ace/{key}", value)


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
        ValueError: ACESettings.reset_init must be one of ('default', 'orthogonal'), got 'xavier'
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


def _store_ace_options(owner: Any, options: SB3ACEOptions) -> None:
    """Set the resolved ACE options as plain attributes of ``owner`` (a model or :class:`ACECallback`):
    scalars SB3's ``save`` writes as JSON, read back by ``load``."""
    for f in fields(options):
        value = getattr(options, f.name)
        setattr(owner, f.name, dict(value) if isinstance(value, Mapping) else value)


def _build_ace(opts: Any, model: Any, seed: int | None) -> ACE:
    """The :class:`ace_plug.ACE` object of ``model``'s networks with the options stored on ``opts``.

    The soft reset takes the actor (and ``actor_target``: TD3, DDPG), the critic and
    ``critic_target`` (none in CrossQ), guided by the actor's gradient dormancy (Eq. 4).
    """
    actor, critic = getattr(model, "actor", None), getattr(model, "critic", None)
    if not isinstance(actor, th.nn.Module) or not isinstance(critic, th.nn.Module):
        raise TypeError(f"ACE needs an actor-critic with .actor and .critic networks; {type(model).__name__} "
                        "has none (ACE is for continuous actions: SAC, TD3, DDPG, TQC, CrossQ)")
    action_dim = int(np.prod(model.action_space.shape))
    # ACE: D_c and the causal weights (all 1 until the first fit), and the soft reset of actor, critic
    # and their targets.
    return ace_settings(opts).build(
        action_dim, actor, actor.optimizer, causal=bool(opts.causal), reset=bool(opts.reset),
        others=[ResetGroup(critic, critic.optimizer, _targets(model, "critic_target"))],
        policy_targets=_targets(model, "actor_target"), generator=seed,
    )


def ace_settings(opts: Any) -> ACESettings:
    """The :class:`ace_plug.ACESettings` of the ACE options stored on ``opts`` (an
    :class:`SB3ACEOptions`, or a model / callback that stored them): the dormancy measured
    every ``dormancy_log_every`` updates (0: only at resets)."""
    return ACESettings.from_fields(opts, measure_every=opts.dormancy_log_every or None,
                                   causal_sync=bool(opts.causal_sync))


def _targets(model: Any, name: str) -> list[th.nn.Module]:
    """``[model.<name>]`` when the algorithm has that target network (CrossQ has no critic target)."""
    target = getattr(model, name, None)
    return [target] if isinstance(target, th.nn.Module) else []


class ACEOffPolicyMixin:
    """ACE (Ji et al., ICML 2024, Algorithm 1) on an SB3 off-policy algorithm: SAC, TQC,
    CrossQ (squashed Gaussian: the causal log-prob of Eq. 2) or TD3, DDPG (deterministic:
    :class:`CausalActionNoise`). Mix in before the algorithm, or use :func:`ace`.

    Takes every argument of the algorithm (e.g. :class:`stable_baselines3.SAC`) with SB3's
    defaults, plus the ACE options of :class:`SB3ACEOptions` as keywords (or one
    ``ace_options`` object). See the module docstring for where ACE plugs in.

    Args:
        policy: ``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"`` (mapped to the ACE
            policies) or a policy class that builds an :class:`ACEActor`.
        env: the environment (a Gymnasium id, env or SB3 ``VecEnv``) with a ``Box`` action space.
        *args: every other :class:`stable_baselines3.SAC` argument, in SB3's order.
        ace_options: the ACE options as one :class:`SB3ACEOptions` (or give them as keywords,
            not both). Its ``preset`` also sets every SB3 keyword of :data:`SB3_PRESETS` not given
            (with ``preset="authors"``, pass SB3's settings as keywords, not positionally).
        **kwargs: the ACE options of :class:`SB3ACEOptions` (``causal``, ``reset``, ``preset``,
            ``causal_interval``, ``reset_interval``, ...) and SB3's keyword arguments.
            ``use_sde=True`` needs ``causal=False, reset=False`` (gSDE has its own distribution,
            without per-dimension log-probs to weight, and an actor that the soft reset cannot
            copy); otherwise it raises ``ValueError``.
            ``ACESAC(..., causal=False, reset=False, use_sde=True)`` is SB3's SAC with gSDE,
            parameter for parameter.

    Loading: ``ACESAC.load`` takes ACESAC checkpoints and plain SB3 ``SAC`` ones (the ACE
    state then starts fresh, with a ``UserWarning``); see the module docstring, also on
    loading only trusted files.

    Attributes:
        ace: the :class:`ace_plug.ACE` object (causal weights, reset schedule, dormancy).
        causal_tracker: ``ace.causal_tracker``, the :class:`ace_plug.CausalWeights`
            (None when ``causal=False``).
        ace_reset: ``ace.ace_reset``, the :class:`ace_plug.DormancyGuidedReset` (None when
            ``reset=False``).
        last_dormancy: the last measured gradient dormancy degree of the actor (nan before).

    Example (a second on 2 CPU cores):
        >>> from integrations.sb3_ace import ACESAC
        >>> model = ACESAC("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=16,
        ...                policy_kwargs={"net_arch": [16]}, causal_sample_size=64, causal_interval=64, seed=0)
        >>> model = model.learn(100)
        >>> model.ace.causal_tracker.steps, model.actor.causal_weights.tolist()  # 1 action dim: w = 1
        (100, [1.0])
    """

    #: True: the actor is an :class:`ACEActorMixin` (Eq. 2); False: ACE reaches the actor
    #: through the exploration noise (:class:`CausalActionNoise`). Set by :func:`ace`.
    _ace_entropy: ClassVar[bool] = True
    #: SB3 policy class -> its ACE twin, for loading plain SB3 checkpoints. Set by :func:`ace`.
    _ace_policy_for: ClassVar[dict[type, type]] = {}
    actor: Any
    action_noise: Any
    policy: Any
    policy_class: Any
    action_space: Any
    seed: Any
    verbose: int
    num_timesteps: int
    _vec_normalize_env: Any
    _last_obs: Any
    _last_original_obs: Any
    logger: Any

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        *args: Any,
        ace_options: SB3ACEOptions | None = None,
        **kwargs: Any,
    ) -> None:
        opts = SB3ACEOptions.take(ace_options, kwargs, type(self).__name__)
        sb3_values = {k: v for k, v in SB3_PRESETS[opts.preset]["sb3"].items() if k not in kwargs}
        if sb3_values and args:
            raise ValueError(f"{type(self).__name__}(preset={opts.preset!r}) sets SB3's {sorted(sb3_values)}: pass SB3's "
                             "settings as keywords, not positionally")
        kwargs.update(copy.deepcopy(sb3_values))
        if kwargs.get("use_sde", False) and (opts.causal or opts.reset):
            raise ValueError(
                f"{type(self).__name__} supports use_sde=True only with causal=False, reset=False (got causal={opts.causal}, "
                f"reset={opts.reset}): ACE weights the per-dimension log-probabilities of the squashed diagonal "
                "Gaussian, which gSDE does not have, and the soft reset cannot copy gSDE's actor (it holds "
                "the sampled noise matrix, a non-leaf tensor)"
            )
        if kwargs.get("use_sde", False) and opts.tanh_correction != "sb3":
            raise ValueError(f"{type(self).__name__}: tanh_correction={opts.tanh_correction!r} needs the squashed "
                             "diagonal Gaussian; gSDE (use_sde=True) keeps SB3's: pass tanh_correction='sb3'")
        _store_ace_options(self, opts)
        self.ace: ACE | None = None  # built by _setup_model, on the policy's networks
        self._ace_hook: Any = None
        # SB3's load() builds the model with _init_setup_model=False, then _setup_model()
        self._ace_loading = not kwargs.get("_init_setup_model", True)
        super().__init__(policy, env, *args, **kwargs)  # type: ignore[call-arg]

    # -- model construction -------------------------------------------------------
    def _setup_model(self) -> None:
        loading = bool(self.__dict__.pop("_ace_loading", False))
        saved = self.__dict__.pop("_ace_saved_state", None)  # set by load(): see save()
        plain = self._ace_policy_for.get(self.policy_class) if loading else None  # type: ignore[call-overload]
        if plain is not None:  # a plain SB3 checkpoint: same networks, built as ACE's policy
            self.policy_class = plain
        if loading and not self._ace_entropy and isinstance(self.action_noise, CausalActionNoise):
            self.action_noise.source = None  # re-attached to the new ACE object below
        super()._setup_model()  # type: ignore[misc]
        if not self._ace_entropy and self.causal:  # ACE: exploration noise scaled by the causal weights
            self.action_noise = _as_causal_noise(self.action_noise, self.action_space)
        if self._ace_entropy:
            if not isinstance(self.actor, ACEActorMixin):
                raise TypeError(
                    f"{type(self.policy).__name__} builds a {type(self.actor).__name__}; {type(self).__name__} "
                    "needs an ACEActor: use 'MlpPolicy'/'CnnPolicy'/'MultiInputPolicy' or mix ACEPolicyMixin "
                    "into your policy class"
                )
            self.actor.causal = self.causal
            self.actor.tanh_correction = self.tanh_correction  # "sb3" unless asked (preset authors: theirs)
        self.ace = _build_ace(self, self, self.seed)
        self._ace_hook = self.actor.optimizer.register_step_post_hook(self._after_actor_step)
        _attach_noise(self.action_noise, self.ace)
        if saved is not None:
            self._load_ace_state(saved)
        elif loading:
            schedule = self.ace.ace_reset  # the one place the schedule's first reset is computed
            first = schedule.first_due() if schedule is not None else None
            warnings.warn(
                f"{type(self).__name__}.load: the checkpoint has no ACE state (a plain SB3 checkpoint?); its networks, "
                "optimisers and temperature are loaded and ACE starts fresh: causal weights all 1 with an "
                f"empty D_c, reset schedule at update 0 (first reset at update "
                f"{first if first is not None else 'never'})",
                UserWarning, stacklevel=3,
            )

    # -- the ACE object's pieces, under the names the other agents use ----------------
    @property
    def causal_tracker(self) -> CausalWeights | None:
        """``ace.causal_tracker``: D_c and the fits (None when ``causal=False``)."""
        return self.ace.causal_tracker if self.ace is not None else None

    @property
    def ace_reset(self) -> DormancyGuidedReset | None:
        """``ace.ace_reset``: the reset schedule (None when ``reset=False``)."""
        return self.ace.ace_reset if self.ace is not None else None

    @property
    def last_dormancy(self) -> float:
        """The actor's last measured gradient dormancy degree (nan before the first)."""
        return self.ace.dormancy if self.ace is not None else math.nan

    # -- every collected transition feeds D_c ---------------------------------------
    def _store_transition(
        self,
        replay_buffer: SB3ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # (s_t, a_t, r_t) uses the observation before the step (SB3 has already put the
        # reset observation of finished episodes in new_obs); unnormalised under VecNormalize.
        if self.ace is not None and self.ace.causal_tracker is not None:
            if self._vec_normalize_env is not None:
                obs, reward_ = self._last_original_obs, self._vec_normalize_env.get_original_reward()
            else:
                obs, reward_ = self._last_obs, reward
            n = len(buffer_action)
            # the action the env received: SB3 stores it rescaled to [-1, 1]
            env_action = self.policy.unscale_action(np.asarray(buffer_action))
            # ACE: D_c gets every env's transition; a refit every causal_interval transitions
            if self.ace.observe(_flat_obs(obs, n), env_action.reshape(n, -1), np.asarray(reward_).reshape(n)):
                self._apply_causal_weights()
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def _apply_causal_weights(self) -> None:
        """Copy the ACE object's causal weights into the actor's ``causal_weights`` and log them."""
        if self.ace is None:
            raise RuntimeError(f"{type(self).__name__} has no ACE object yet (the model is not set up)")
        if self._ace_entropy:
            self.actor.causal_weights.copy_(self.ace.weights)
        # (TD3/DDPG: the CausalActionNoise reads ace.weights at every draw)
        for i, wi in enumerate(self.ace.weights.tolist()):
            self.logger.record(f"ace/causal_weight_{i}", wi)
        if self.verbose >= 1:
            print(f"ACE: causal weights {np.round(self.ace.weights.cpu().numpy(), 3).tolist()} "
                  f"at {self.num_timesteps} steps")

    # -- right after the actor's backward pass and step -------------------------------
    def _after_actor_step(self, optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
        if self.ace is None:
            return
        if self.ace.ace_reset is not None:
            _drop_sampled_tensors(self.actor)
        event = self.ace.after_actor_backward()  # ACE: the actor's gradient dormancy; a soft reset when due (Eq. 4)
        if event is not None:
            self._record_dormancy(event)

    def _record_dormancy(self, event: ResetEvent) -> None:
        _record_event(self.logger, event, self.ace, self.verbose)

    def dump_logs(self) -> None:
        """SB3's logs plus the ACE object's progress: causal weights, fit counts, dormancy, resets."""
        if self.ace is not None:
            _record_progress(self.logger, self.ace)
        super().dump_logs()  # type: ignore[misc]

    def learn(
        self: SelfACE,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfACE:
        """The algorithm's ``learn`` (TensorBoard runs are named after the class, e.g. ``ACESAC_<n>``)."""
        tb_log_name = tb_log_name or type(self).__name__
        return super().learn(  # type: ignore[misc]
            total_timesteps=total_timesteps, callback=callback, log_interval=log_interval,
            tb_log_name=tb_log_name, reset_num_timesteps=reset_num_timesteps, progress_bar=progress_bar,
        )

    # -- save / load ----------------------------------------------------------------
    def _excluded_save_params(self) -> list[str]:
        # The tracker may own a worker process and the schedule holds the networks: their
        # state dicts travel instead (see save), the objects are rebuilt by _setup_model.
        return [*super()._excluded_save_params(), "ace", "_ace_hook", "_ace_loading"]

    def set_parameters(
        self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """SB3's ``set_parameters``; a plain SAC policy's state (no ``actor.causal_weights``) is accepted.

        The actor's ``causal_weights`` buffer is then kept as it is (all ones on a fresh
        model), so ``exact_match`` still checks every other parameter.
        """
        if isinstance(load_path_or_dict, dict):
            params = dict(load_path_or_dict)
        else:
            _, params, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
        policy_state = params.get("policy")
        key = "actor.causal_weights"
        if isinstance(policy_state, Mapping) and key not in policy_state and isinstance(self.actor, ACEActorMixin):
            policy_state = dict(policy_state)
            policy_state[key] = self.actor.causal_weights.detach().clone()
            params["policy"] = policy_state
        super().set_parameters(params, exact_match=exact_match, device=device)

    def _ace_state(self) -> dict[str, Any]:
        return {"ace": self.ace.state_dict() if self.ace is not None else None}

    def _load_ace_state(self, state: Mapping[str, Any]) -> None:
        if self.ace is None:
            return
        if state.get("ace") is not None:
            self.ace.load_state_dict(state["ace"])
        else:  # saved before the ACE object: the tracker's and schedule's states at the top
            if self.ace.causal_tracker is not None and state.get("causal") is not None:
                self.ace.causal_tracker.load_state_dict(state["causal"])
                self.ace.set_weights(self.ace.causal_tracker.weights)
            if self.ace.ace_reset is not None and state.get("reset") is not None:
                self.ace.ace_reset.load_state_dict(state["reset"])
            self.ace.updates = int(state.get("updates", 0))
            self.ace.dormancy = float(state.get("last_dormancy", math.nan))
        if self.ace.causal_tracker is not None and self._ace_entropy:
            self.actor.causal_weights.copy_(self.ace.weights)

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """SB3's ``save``, plus the causal tracker (D_c, weights, history) and reset schedule.

        Their state dicts are pickled with SB3's other data; the actor's ``causal_weights``
        are saved with the policy. ``ACESAC.load`` restores them.
        """
        self._ace_saved_state = self._ace_state()
        try:
            super().save(path, exclude=exclude, include=include)
        finally:
            del self._ace_saved_state

    def close(self) -> None:
        """Stop the causal tracker's background worker, if any (safe to call twice)."""
        if self.ace is not None:
            self.ace.close()


class ACESAC(ACEOffPolicyMixin, SAC):
    """ACE (Ji et al., ICML 2024, Algorithm 1) on stable-baselines3's SAC: ``ace(SAC)``.

    Every :class:`stable_baselines3.SAC` argument and every ACE option of
    :class:`ACEOffPolicyMixin` (see there).

    Example (a second on 2 CPU cores):
        >>> from integrations.sb3_ace import ACESAC
        >>> model = ACESAC("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=16,
        ...                policy_kwargs={"net_arch": [16]}, causal_sample_size=64, causal_interval=64, seed=0)
        >>> model = model.learn(100)
        >>> model.ace.causal_tracker.steps, model.actor.causal_weights.tolist()  # 1 action dim: w = 1
        (100, [1.0])
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {  # type: ignore[misc]
        "MlpPolicy": ACEMlpPolicy,
        "CnnPolicy": ACECnnPolicy,
        "MultiInputPolicy": ACEMultiInputPolicy,
    }
    _ace_policy_for: ClassVar[dict[type, type]] = _ACE_POLICY_FOR
    actor: ACEActor


#: ``algorithm -> its ACE class``, filled by :func:`ace` (and ``ACESAC``, written out above).
_ACE_CLASSES: dict[type, type] = {SAC: ACESAC}
#: ``actor class -> its ACE twin``, filled by :func:`ace_actor_class`.
_ACE_ACTORS: dict[type, type] = {Actor: ACEActor}


def _publish(cls: type) -> type:
    """Make a generated class importable as ``integrations.sb3_ace.<name>`` (SB3's cloudpickle
    ``save`` then stores it by reference, and ``load`` finds it)."""
    cls.__module__ = __name__
    cls.__qualname__ = cls.__name__
    globals()[cls.__name__] = cls
    return cls


def ace_actor_class(actor_class: type, name: str | None = None) -> type:
    """The ACE twin of a squashed-Gaussian SB3 actor class: ``(ACEActorMixin, actor_class)``.

    Args:
        actor_class: e.g. ``sb3_contrib.tqc.policies.Actor`` (cached: one twin per class).
        name: the twin's class name (default ``"ACE" + actor_class.__name__``).
    """
    if actor_class not in _ACE_ACTORS:
        if not hasattr(actor_class, "get_action_dist_params"):
            raise TypeError(f"{actor_class.__name__} has no get_action_dist_params: not a squashed-Gaussian actor")
        doc = (f"``{actor_class.__module__}.{actor_class.__name__}`` whose ``action_log_prob`` is the "
               "causality-weighted log-prob (Eq. 2); see :class:`ACEActorMixin`.")
        _ACE_ACTORS[actor_class] = _publish(type(name or f"ACE{actor_class.__name__}",
                                                (ACEActorMixin, actor_class), {"__doc__": doc}))
    return _ACE_ACTORS[actor_class]


def ace(algorithm: type[OffPolicyAlgorithm], actor_class: type | None = None) -> type:
    """The ACE class of an SB3 off-policy algorithm: ``ace(TQC)`` is :class:`ACETQC`.

    One mechanism for every algorithm: the class is ``(ACEOffPolicyMixin, algorithm)``; the
    algorithm's ``train()`` is SB3's, untouched. What ACE changes depends on the actor:

    * a squashed-Gaussian actor (one with ``action_log_prob``: SAC, TQC, CrossQ): its
      policies (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``) build the
      :func:`ace_actor_class` twin, whose ``action_log_prob`` is ``sum_i w_i log pi(a_i|s)``
      (Eq. 2); every place ``train()`` uses it (actor loss, soft target, temperature loss)
      gets the causal entropy;
    * a deterministic actor (TD3, DDPG): SB3's policies are kept and the exploration noise
      becomes a :class:`CausalActionNoise` (with ``causal=True``).

    Both get D_c fed from every collected transition, the dormancy-guided soft reset of
    actor (and ``actor_target``), critic and ``critic_target`` (those the algorithm has),
    ``ace/*`` logs and the ACE state in ``save`` / ``load`` (SB3's cloudpickle: load only
    files you trust). A class made for an algorithm outside this module must be made again
    (same call) before ``load`` in a new process.

    Args:
        algorithm: an :class:`~stable_baselines3.common.off_policy_algorithm.OffPolicyAlgorithm`
            subclass with a ``Box`` action space (cached: one ACE class per algorithm).
        actor_class: the actor class its policies build (default: the ``Actor`` of the
            module that defines its ``MlpPolicy``, as in SB3 and sb3-contrib).

    Example:
        >>> from sb3_contrib import TQC
        >>> ace(TQC) is ACETQC, ACETQC.policy_aliases["MlpPolicy"].__name__
        (True, 'ACETQCMlpPolicy')
    """
    if algorithm in _ACE_CLASSES:
        return _ACE_CLASSES[algorithm]
    if not (isinstance(algorithm, type) and issubclass(algorithm, OffPolicyAlgorithm)):
        raise TypeError(f"ace() takes an SB3 off-policy algorithm class, got {algorithm!r}")
    aliases = dict(getattr(algorithm, "policy_aliases", {}))
    if actor_class is None and "MlpPolicy" in aliases:
        actor_class = getattr(sys.modules[aliases["MlpPolicy"].__module__], "Actor", None)
    entropy = actor_class is not None and callable(getattr(actor_class, "action_log_prob", None))
    name = f"ACE{algorithm.__name__}"
    namespace: dict[str, Any] = {
        "_ace_entropy": entropy,
        "__doc__": f"ACE (Ji et al., ICML 2024) on ``{algorithm.__module__}.{algorithm.__name__}``, made by "
                   f":func:`ace`: its arguments plus the ACE options of :class:`ACEOffPolicyMixin`.",
    }
    if entropy:
        twin = ace_actor_class(actor_class, f"{name}Actor")  # type: ignore[arg-type]
        policies: dict[str, type] = {}
        for alias, policy in aliases.items():
            policies[alias] = _publish(type(f"{name}{alias}", (ACEPolicyMixin, policy), {
                "ace_actor_class": twin,
                "__doc__": f"``{policy.__name__}`` of {algorithm.__name__} with the actor :class:`{twin.__name__}`.",
            }))
        namespace["policy_aliases"] = policies
        namespace["_ace_policy_for"] = {aliases[a]: policies[a] for a in aliases}
    _ACE_CLASSES[algorithm] = _publish(type(name, (ACEOffPolicyMixin, algorithm), namespace))
    return _ACE_CLASSES[algorithm]


ACETD3 = ace(TD3)
ACEDDPG = ace(DDPG)
try:  # sb3-contrib is optional (the `contrib` extra)
    from sb3_contrib import TQC, CrossQ

    ACETQC = ace(TQC)
    ACECrossQ = ace(CrossQ)
except ImportError:  # pragma: no cover
    pass


class ACECallback(BaseCallback):
    """ACE's D_c, causal refits and dormancy-guided soft reset for ANY SB3 off-policy
    algorithm (SAC, TD3, DDPG, TQC, CrossQ, ...), without subclassing it::

        model = TD3("MlpPolicy", env, action_noise=CausalActionNoise(np.zeros(dim), 0.1))
        model.learn(100_000, callback=ACECallback(reset_interval=20_000, reset_start=20_000))

    What it does (``# ACE:`` marks each):

    * D_c: SB3's ``collect_rollouts`` calls ``callback.on_step()`` right after ``env.step``
      and before ``_store_transition``, and ``on_rollout_end()`` after the last one; both
      read the replay rows written since the previous call (``n_envs`` rows per buffer
      position, wrap-around of the ring buffer, ``optimize_memory_usage``: ``observations[p]``
      is still ``s_p``), so D_c holds exactly the replay buffer's ``(s_t, a_t, r_t)``, with
      actions mapped back to the env's box (``policy.unscale_action``) and, under
      ``VecNormalize``, the raw observations and rewards SB3 stores. Rows already in the
      buffer when the callback starts are not read.
    * refits every ``causal_interval`` transitions; the weights go to a
      :class:`CausalActionNoise` of the model (attached at training start) and to an
      :class:`ACEActorMixin` actor if the model has one; with ``causal=True`` and an
      action noise of another kind (SB3's ``NormalActionNoise``), a ``UserWarning`` says
      that the weights reach nothing.
    * a step post-hook on ``model.actor.optimizer`` (installed in ``_on_training_start``,
      removed at the end): the actor's gradient dormancy right after its backward and step,
      and the soft reset of actor (+ ``actor_target``), critic and ``critic_target`` when due.
    * ``ace/*`` logs in the model's logger (as :class:`ACEOffPolicyMixin`).

    What it cannot change: the algorithm's losses. The causality-aware entropy (Eq. 2) needs
    the actor's per-dimension log-prob inside ``train()``, so on a plain SB3 SAC/TQC/CrossQ
    the callback alone gives the weights, their logs and the resets, not the weighted
    entropy: use :func:`ace` (``ACESAC``, ``ACETQC``, ``ACECrossQ``) for that. On TD3/DDPG,
    the callback plus a :class:`CausalActionNoise` is the whole of ACE. Its state is not in
    the model's ``save``: keep :meth:`state_dict` yourself (``torch.save``), or use the
    :func:`ace` classes, whose ``save`` / ``load`` carry it.

    The ACE options are those of :class:`ACEOffPolicyMixin`: the fields of
    :class:`SB3ACEOptions`, as keywords or one ``ace_options`` object.

    Args:
        ace_options: the ACE options as one :class:`SB3ACEOptions` (or as keywords, not both).
        seed: seed of the fresh initialisations (default: the model's ``seed``).
        verbose: SB3's callback verbosity.
        **kwargs: the fields of :class:`SB3ACEOptions` (``causal``, ``reset``, ``preset``,
            ``causal_interval``, ``reset_interval``, ...); any other keyword raises ``TypeError``.

    Attributes:
        ace: the :class:`ace_plug.ACE` object, built on the model's networks at the first
            ``learn`` (None before).
    """

    def __init__(
        self,
        ace_options: SB3ACEOptions | None = None,
        *,
        seed: int | None = None,
        verbose: int = 0,
        **kwargs: Any,
    ) -> None:
        super().__init__(verbose)
        opts = SB3ACEOptions.take(ace_options, kwargs, type(self).__name__)
        if kwargs:
            raise TypeError(f"ACECallback got unknown keyword arguments {sorted(kwargs)}; the ACE options are "
                            f"{[f.name for f in fields(SB3ACEOptions)]}")
        _store_ace_options(self, opts)
        self.seed = seed
        self.ace: ACE | None = None
        self._ace_model: Any = None
        self._hook: Any = None
        self._pos = 0

    # -- set-up -------------------------------------------------------------------------
    def _init_callback(self) -> None:
        if self.ace is not None and self._ace_model is self.model:
            return  # a later learn() of the same model: keep D_c and the schedule
        if self.ace is not None:
            self.ace.close()
        seed = self.seed if self.seed is not None else getattr(self.model, "seed", None)
        self.ace = _build_ace(self, self.model, seed)
        self._ace_model = self.model
        self._pos = int(self.model.replay_buffer.pos)  # type: ignore[attr-defined]

    def _on_training_start(self) -> None:
        if self._hook is not None:
            self._hook.remove()
        self._hook = self.model.actor.optimizer.register_step_post_hook(self._after_actor_step)  # type: ignore[attr-defined]
        noise = getattr(self.model, "action_noise", None)
        _attach_noise(noise, self.ace)
        if self.causal and noise is not None and not any(
                isinstance(n, CausalActionNoise) for n in getattr(noise, "noises", [noise])):
            warnings.warn(
                f"ACECallback: the model's action noise is a {type(noise).__name__}, which the causal weights do not "
                "reach; pass a CausalActionNoise (integrations.sb3_ace) for ACE's exploration, or causal=False "
                "if you want only the soft reset",
                UserWarning, stacklevel=2,
            )
        self._pos = int(self.model.replay_buffer.pos)  # type: ignore[attr-defined]

    def _on_training_end(self) -> None:
        self._feed()
        if self._hook is not None:
            self._hook.remove()
            self._hook = None

    # -- D_c from the replay rows ---------------------------------------------------------
    def _on_step(self) -> bool:
        self._feed()
        return True

    def _on_rollout_end(self) -> None:
        self._feed()
        if self.ace is not None:
            _record_progress(self.logger, self.ace)

    def _feed(self) -> None:
        """Add the replay rows written since the last call to D_c; apply new weights."""
        if self.ace is None or self.ace.causal_tracker is None:
            return
        buffer = self.model.replay_buffer  # type: ignore[attr-defined]
        size, pos = int(buffer.buffer_size), int(buffer.pos)
        count = (pos - self._pos) % size  # one position per env.step between two calls, so < size
        if count == 0:
            return
        idx = (self._pos + np.arange(count)) % size
        self._pos = pos
        n = count * int(buffer.n_envs)
        if isinstance(buffer, DictReplayBuffer):
            obs = _flat_obs({k: v[idx] for k, v in buffer.observations.items()}, n)
        else:
            obs = _flat_obs(buffer.observations[idx], n)
        actions = self.model.policy.unscale_action(buffer.actions[idx].reshape(n, -1))  # type: ignore[attr-defined]
        # ACE: D_c gets the replay rows; a refit every causal_interval transitions
        if self.ace.observe(obs, np.asarray(actions, dtype=np.float64), buffer.rewards[idx].reshape(n)):
            actor = self.model.actor  # type: ignore[attr-defined]
            if isinstance(actor, ACEActorMixin):
                actor.causal_weights.copy_(self.ace.weights)
            for i, wi in enumerate(self.ace.weights.tolist()):
                self.logger.record(f"ace/causal_weight_{i}", wi)

    # -- right after the actor's backward and step --------------------------------------------
    def _after_actor_step(self, optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
        if self.ace is None:
            return
        if self.ace.ace_reset is not None:
            _drop_sampled_tensors(self.model.actor)  # type: ignore[attr-defined]
        event = self.ace.after_actor_backward()  # ACE: gradient dormancy; a soft reset when due (Eq. 4)
        if event is not None:
            _record_event(self.logger, event, self.ace, self.verbose)

    # -- state ------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The ACE object's state (D_c, weights, schedule); empty before the first ``learn``."""
        return self.ace.state_dict() if self.ace is not None else {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` (call after the first ``learn`` set the callback up)."""
        if self.ace is None:
            raise RuntimeError("ACECallback.load_state_dict: the ACE object is built at the first learn()")
        self.ace.load_state_dict(state)

    def close(self) -> None:
        """Stop the causal tracker's background worker, if any."""
        if self.ace is not None:
            self.ace.close()
