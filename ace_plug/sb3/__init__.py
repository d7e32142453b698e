"""ACE for stable-baselines3 and sb3-contrib: ``ACESAC``, ``ACETQC``, ``ACECrossQ``,
``ACETD3``, ``ACEDDPG`` (drop-in subclasses, one mechanism: :func:`ace`) and
:class:`ACECallback` (any SB3 off-policy algorithm, unchanged).

An optional part of the package: it needs stable-baselines3 (``pip install 'ace-plug[sb3]'``;
TQC and CrossQ also sb3-contrib, ``[contrib]``), and ``import ace_plug`` never imports it.
Change one import and keep SB3's vector envs, callbacks (``EvalCallback``, checkpoints),
loggers (stdout, CSV, TensorBoard) and ``save`` / ``load``::

    from ace_plug.sb3 import ACESAC          # instead of: from stable_baselines3 import SAC
    model = ACESAC("MlpPolicy", "HalfCheetah-v5", verbose=1)
    model.learn(1_000_000)

    from sb3_contrib import TQC
    from ace_plug.sb3 import ace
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
(:data:`SB3_PRESETS`); ACE options and SB3 keywords given explicitly win. The options are
:class:`SB3ACEOptions`: the fields of :class:`ace_plug.ACESettings` plus SB3's own.

``causal`` and ``reset`` switch the two plug-ins (``ACESAC(causal=False, reset=False)`` is
SB3's SAC, parameter for parameter, also with ``use_sde=True``, which the plug-ins do not
support; likewise for TQC, CrossQ, TD3 and DDPG). Logs: ``ace/causal_weight_i``,
``ace/dormancy``, ``ace/reset/eta``, ``ace/causal/fits``, ... . ``load`` also takes a plain SB3 checkpoint of
the algorithm (the ACE state starts fresh, with a warning). Loading is SB3's cloudpickle
``load``, which can run code: load only checkpoints you trust.

The modules, one job each: :mod:`~ace_plug.sb3.options` (the options and presets),
:mod:`~ace_plug.sb3.policies` (the ACE actors and policies), :mod:`~ace_plug.sb3.noise`
(the causal action noise), :mod:`~ace_plug.sb3.wiring` (the ACE object on a model's
networks, its D_c rows and logs), :mod:`~ace_plug.sb3.mixin` (the algorithm mixin, with
``save`` / ``load``), :mod:`~ace_plug.sb3.algorithms` (:func:`ace` and the classes it makes),
:mod:`~ace_plug.sb3.callback` (:class:`ACECallback`). Import from here. SB3's checkpoints name
the policy and noise classes by module (cloudpickle stores classes by reference): the classes
written out are named by their module (``ace_plug.sb3.policies.ACEMlpPolicy``), those that
:func:`ace` makes as ``ace_plug.sb3.<name>`` (``ace_plug.sb3.ACETQCMlpPolicy``).
"""

from __future__ import annotations

try:
    import stable_baselines3  # noqa: F401
except ImportError as exc:  # the [sb3] extra
    raise ImportError(
        "ace_plug.sb3 needs stable-baselines3, which is not installed: pip install 'ace-plug[sb3]' "
        "(and 'ace-plug[contrib]' for TQC and CrossQ)"
    ) from exc

from ace_plug.sb3.algorithms import ACEDDPG, ACESAC, ACETD3, ace
from ace_plug.sb3.callback import ACECallback
from ace_plug.sb3.mixin import ACEOffPolicyMixin
from ace_plug.sb3.noise import CausalActionNoise
from ace_plug.sb3.options import ACE_FIELDS, PAPER_KWARGS, SB3_PRESETS, SB3ACEOptions, ace_settings
from ace_plug.sb3.policies import (
    ACEActor,
    ACEActorMixin,
    ACECnnPolicy,
    ACEMlpPolicy,
    ACEMultiInputPolicy,
    ACEPolicyMixin,
    ace_actor_class,
)

__all__ = [
    "ACEActor",
    "ACEPolicyMixin",
    "ACEMlpPolicy",
    "ACECnnPolicy",
    "ACEMultiInputPolicy",
    "ACESAC",
    "ACETD3",
    "ACEDDPG",
    "ACEActorMixin",
    "ACEOffPolicyMixin",
    "CausalActionNoise",
    "ACECallback",
    "ace",
    "ace_actor_class",
    "ace_settings",
    "ACE_FIELDS",
    "PAPER_KWARGS",
    "SB3_PRESETS",
    "SB3ACEOptions",
]

try:  # sb3-contrib is optional (the [contrib] extra)
    from ace_plug.sb3.algorithms import ACETQC, ACECrossQ
except ImportError:  # pragma: no cover
    pass
else:
    __all__ += ["ACETQC", "ACECrossQ"]
