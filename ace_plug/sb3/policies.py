"""The actors and policies of the stable-baselines3 drop-in: a squashed-Gaussian SB3 actor
whose ``action_log_prob`` is the causality-weighted log-prob (Eq. 2), and the policies that
build it.

:class:`ACEActorMixin` turns SAC's, TQC's or CrossQ's ``Actor`` into its ACE twin
(:class:`ACEActor` for SAC's; :func:`ace_actor_class` for any other); :class:`ACEPolicyMixin`
makes a policy build the twin (:class:`ACEMlpPolicy`, :class:`ACECnnPolicy`,
:class:`ACEMultiInputPolicy` for SAC's three).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.sac.policies import Actor, CnnPolicy, MultiInputPolicy, SACPolicy

from ace_plug.entropy import causal_log_prob, squashed_gaussian_log_prob

__all__ = ["ACEActor", "ACEActorMixin", "ACECnnPolicy", "ACEMlpPolicy", "ACEMultiInputPolicy", "ACEPolicyMixin",
           "ace_actor_class"]

#: Where SB3's ``save`` finds the classes that :func:`ace_actor_class` and :func:`~ace_plug.sb3.ace`
#: make (cloudpickle stores a class by reference): the package's namespace.
PUBLIC_MODULE = "ace_plug.sb3"

# The mixins are typed as what they are mixed into (SAC's actor and policy, whose interface TQC's
# and CrossQ's share), so their super() calls are checked; at run time they are plain mixins.
if TYPE_CHECKING:
    _ActorBase = Actor
    _PolicyBase = SACPolicy
else:
    _ActorBase = _PolicyBase = object


class ACEActorMixin(_ActorBase):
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
        self.register_buffer(
            "causal_weights", th.ones(int(np.prod(self.action_space.shape)), dtype=th.float32))
        self._causal = not self.use_sde
        #: the tanh correction of the log-probs: ``"sb3"`` (SB3's ``log(1 - tanh(u)^2 + 1e-6)`` in
        #: its [-1, 1] action space), or ``"exact"`` / ``"authors"`` of
        #: :func:`ace_plug.squashed_gaussian_log_prob` with the env box's scale (set by the model's
        #: ``tanh_correction`` option, :class:`~ace_plug.sb3.SB3ACEOptions`)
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
        mean_actions, log_std, kwargs = self.get_action_dist_params(obs)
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
                return super().action_log_prob(obs)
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
        >>> from ace_plug.sb3 import ACESAC
        >>> model = ACESAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, seed=0)
        >>> model.actor.causal_weights
        tensor([1.])
        >>> action, logp = model.actor.action_log_prob(torch.zeros(5, 3))
        >>> action.shape, logp.shape
        (torch.Size([5, 1]), torch.Size([5]))
    """


class ACEPolicyMixin(_PolicyBase):
    """Makes a SAC/TQC/CrossQ policy class build its actor as ``ace_actor_class`` (mix in before it).

    ``ace_actor_class`` is :class:`ACEActor` (SAC's actor); :func:`ace` sets the ACE twin
    of TQC's and CrossQ's actors on their policies.
    """

    actor_kwargs: dict[str, Any]
    ace_actor_class: ClassVar[type[ACEActorMixin]] = ACEActor  # ace() sets TQC's and CrossQ's twins

    def make_actor(self, features_extractor: Any = None) -> ACEActorMixin:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return self.ace_actor_class(**actor_kwargs).to(self.device)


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


#: ``actor class -> its ACE twin``, filled by :func:`ace_actor_class`.
_ACE_ACTORS: dict[type, type] = {Actor: ACEActor}


def publish(cls: type) -> type:
    """Make a class that :func:`ace_actor_class` or :func:`~ace_plug.sb3.ace` made importable as
    ``ace_plug.sb3.<name>``: SB3's cloudpickle ``save`` then stores it by reference, and
    ``load`` finds it."""
    cls.__module__ = PUBLIC_MODULE
    cls.__qualname__ = cls.__name__
    setattr(sys.modules[PUBLIC_MODULE], cls.__name__, cls)
    return cls


def ace_actor_class(actor_class: type, name: str | None = None) -> type:
    """The ACE twin of a squashed-Gaussian SB3 actor class: ``(ACEActorMixin, actor_class)``.

    Args:
        actor_class: e.g. ``sb3_contrib.tqc.policies.Actor`` (cached: one twin per class).
        name: the twin's class name (default ``"ACE" + actor_class.__name__``).

    Raises:
        TypeError: ``actor_class`` has no ``get_action_dist_params`` (not a squashed-Gaussian actor).
    """
    if actor_class not in _ACE_ACTORS:
        if not hasattr(actor_class, "get_action_dist_params"):
            raise TypeError(f"{actor_class.__name__} has no get_action_dist_params: not a squashed-Gaussian actor")
        doc = (f"``{actor_class.__module__}.{actor_class.__name__}`` whose ``action_log_prob`` is the "
               "causality-weighted log-prob (Eq. 2); see :class:`ACEActorMixin`.")
        _ACE_ACTORS[actor_class] = publish(type(name or f"ACE{actor_class.__name__}",
                                               (ACEActorMixin, actor_class), {"__doc__": doc}))
    return _ACE_ACTORS[actor_class]
