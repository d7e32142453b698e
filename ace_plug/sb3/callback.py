"""ACE for any stable-baselines3 off-policy algorithm, unchanged: :class:`ACECallback`."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback

from ace_plug.ace import ACE
from ace_plug.sb3.noise import CausalActionNoise, attach_noise
from ace_plug.sb3.options import SB3ACEOptions
from ace_plug.sb3.policies import ACEActorMixin
from ace_plug.sb3.wiring import build_ace, drop_sampled_tensors, flat_obs, record_event, record_progress

__all__ = ["ACECallback"]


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

    The ACE options are those of :class:`~ace_plug.sb3.ACEOffPolicyMixin`: the options of
    :class:`SB3ACEOptions`, as keywords or one ``ace_options`` object.

    Args:
        ace_options: the ACE options as one :class:`SB3ACEOptions` (or as keywords, not both).
        seed: seed of the fresh initialisations (default: the model's ``seed``).
        verbose: SB3's callback verbosity.
        **kwargs: the options of :class:`SB3ACEOptions` (``causal``, ``reset``, ``preset``,
            ``causal_interval``, ``reset_interval``, ...); any other keyword raises ``TypeError``.

    Attributes:
        ace: the :class:`ace_plug.ACE` object, built on the model's networks at the first
            ``learn`` (None before).
    """

    causal: bool  # one of the options SB3ACEOptions.store sets as plain attributes, read here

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
                            f"{list(SB3ACEOptions.names())}")
        opts.store(self)
        self.seed = seed
        self.ace: ACE | None = None
        self._ace_model: Any = None
        self._hook: Any = None
        self._pos = 0

    @property
    def ace_options(self) -> SB3ACEOptions:
        """The ACE options of the callback, as one :class:`SB3ACEOptions`."""
        return SB3ACEOptions.from_fields(self)

    # -- set-up -------------------------------------------------------------------------
    def _init_callback(self) -> None:
        if self.ace is not None and self._ace_model is self.model:
            return  # a later learn() of the same model: keep D_c and the schedule
        if self.ace is not None:
            self.ace.close()
        seed = self.seed if self.seed is not None else getattr(self.model, "seed", None)
        self.ace = build_ace(self, self.model, seed)
        self._ace_model = self.model
        self._pos = int(self.model.replay_buffer.pos)  # type: ignore[attr-defined]

    def _on_training_start(self) -> None:
        if self._hook is not None:
            self._hook.remove()
        self._hook = self.model.actor.optimizer.register_step_post_hook(self._after_actor_step)  # type: ignore[attr-defined]
        noise = getattr(self.model, "action_noise", None)
        attach_noise(noise, self.ace)
        if self.causal and noise is not None and not any(
                isinstance(n, CausalActionNoise) for n in getattr(noise, "noises", [noise])):
            warnings.warn(
                f"ACECallback: the model's action noise is a {type(noise).__name__}, which the causal weights do not "
                "reach; pass a CausalActionNoise (ace_plug.sb3) for ACE's exploration, or causal=False "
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
            record_progress(self.logger, self.ace)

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
            obs = flat_obs({k: v[idx] for k, v in buffer.observations.items()}, n)
        else:
            obs = flat_obs(buffer.observations[idx], n)
        actions = self.model.policy.unscale_action(buffer.actions[idx].reshape(n, -1))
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
            drop_sampled_tensors(self.model.actor)  # type: ignore[attr-defined]
        event = self.ace.after_actor_backward()  # ACE: gradient dormancy; a soft reset when due (Eq. 4)
        if event is not None:
            record_event(self.logger, event, self.ace, self.verbose)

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
