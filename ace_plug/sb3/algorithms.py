"""The ACE algorithms of the stable-baselines3 drop-in: :func:`ace` (``ace(TQC)`` is
:class:`ACETQC`), :class:`ACESAC` (written out), and ``ACETD3``, ``ACEDDPG``, ``ACETQC``,
``ACECrossQ`` made by it (the last two with sb3-contrib, the ``[contrib]`` extra)."""

from __future__ import annotations

import sys
from typing import Any, ClassVar

from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy

from ace_plug.sb3.mixin import ACEOffPolicyMixin
from ace_plug.sb3.policies import (
    _ACE_POLICY_FOR,
    ACEActor,
    ACECnnPolicy,
    ACEMlpPolicy,
    ACEMultiInputPolicy,
    ACEPolicyMixin,
    ace_actor_class,
    publish,
)

__all__ = ["ACEDDPG", "ACESAC", "ACETD3", "ace"]


class ACESAC(ACEOffPolicyMixin, SAC):
    """ACE (Ji et al., ICML 2024, Algorithm 1) on stable-baselines3's SAC: ``ace(SAC)``.

    Every :class:`stable_baselines3.SAC` argument and every ACE option of
    :class:`ACEOffPolicyMixin` (see there).

    Example (a second on 2 CPU cores):
        >>> from ace_plug.sb3 import ACESAC
        >>> model = ACESAC("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=16,
        ...                policy_kwargs={"net_arch": [16]}, causal_sample_size=64, causal_interval=64, seed=0)
        >>> model = model.learn(100)
        >>> model.ace.causal_tracker.steps, model.actor.causal_weights.tolist()  # 1 action dim: w = 1
        (100, [1.0])
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": ACEMlpPolicy,
        "CnnPolicy": ACECnnPolicy,
        "MultiInputPolicy": ACEMultiInputPolicy,
    }
    _ace_policy_for: ClassVar[dict[type, type]] = _ACE_POLICY_FOR
    actor: ACEActor


#: ``algorithm -> its ACE class``, filled by :func:`ace` (and ``ACESAC``, written out above).
_ACE_CLASSES: dict[type, type] = {SAC: ACESAC}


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
    files you trust). A class made for an algorithm outside this package must be made again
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
            policies[alias] = publish(type(f"{name}{alias}", (ACEPolicyMixin, policy), {
                "ace_actor_class": twin,
                "__doc__": f"``{policy.__name__}`` of {algorithm.__name__} with the actor :class:`{twin.__name__}`.",
            }))
        namespace["policy_aliases"] = policies
        namespace["_ace_policy_for"] = {aliases[a]: policies[a] for a in aliases}
    _ACE_CLASSES[algorithm] = publish(type(name, (ACEOffPolicyMixin, algorithm), namespace))
    return _ACE_CLASSES[algorithm]


ACETD3 = ace(TD3)
ACEDDPG = ace(DDPG)
try:  # sb3-contrib is optional (the `contrib` extra)
    from sb3_contrib import TQC, CrossQ

    ACETQC = ace(TQC)
    ACECrossQ = ace(CrossQ)
except ImportError:  # pragma: no cover
    pass
