"""The off-policy algorithm mixin of the stable-baselines3 drop-in: :class:`ACEOffPolicyMixin`,
what ``ace(Algo)`` puts before an SB3 algorithm. It feeds D_c from every collected
transition, hooks the dormancy-guided soft reset on the actor's optimiser, logs ``ace/*``
and carries the ACE state through SB3's ``save`` / ``load``; the algorithm's ``train()`` is
SB3's."""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from ace_plug.ace import ACE
from ace_plug.causal import CausalWeights
from ace_plug.dormancy import DormancyGuidedReset, ResetEvent
from ace_plug.sb3.noise import CausalActionNoise, as_causal_noise, attach_noise
from ace_plug.sb3.options import SB3_PRESETS, SB3ACEOptions
from ace_plug.sb3.policies import ACEActorMixin
from ace_plug.sb3.wiring import build_ace, drop_sampled_tensors, flat_obs, record_event, record_progress

__all__ = ["ACEOffPolicyMixin"]

SelfACE = TypeVar("SelfACE", bound="ACEOffPolicyMixin")

# Typed as what it is mixed into, so its super() calls are checked; at run time a plain mixin.
if TYPE_CHECKING:
    _AlgorithmBase = OffPolicyAlgorithm
else:
    _AlgorithmBase = object


class ACEOffPolicyMixin(_AlgorithmBase):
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

    Example: :class:`~ace_plug.sb3.ACESAC`'s (the mixin on SAC).
    """

    #: True: the actor is an :class:`ACEActorMixin` (Eq. 2); False: ACE reaches the actor
    #: through the exploration noise (:class:`CausalActionNoise`). Set by :func:`ace`.
    _ace_entropy: ClassVar[bool] = True
    #: SB3 policy class -> its ACE twin, for loading plain SB3 checkpoints. Set by :func:`ace`.
    _ace_policy_for: ClassVar[dict[type, type]] = {}
    actor: Any  # the algorithm's (SAC's Actor, TD3's deterministic one, ...)
    # two of the options SB3ACEOptions.store sets as plain attributes, read here
    causal: bool
    tanh_correction: str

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
        opts.store(self)  # plain attributes: SB3's save writes them, load sets them back
        self.ace: ACE | None = None  # built by _setup_model, on the policy's networks
        self._ace_hook: Any = None
        # SB3's load() builds the model with _init_setup_model=False, then _setup_model()
        self._ace_loading = not kwargs.get("_init_setup_model", True)
        super().__init__(policy, env, *args, **kwargs)

    # -- model construction -------------------------------------------------------
    def _setup_model(self) -> None:
        loading = bool(self.__dict__.pop("_ace_loading", False))
        saved = self.__dict__.pop("_ace_saved_state", None)  # set by load(): see save()
        plain = self._ace_policy_for.get(self.policy_class) if loading else None
        if plain is not None:  # a plain SB3 checkpoint: same networks, built as ACE's policy
            self.policy_class = plain
        if loading and not self._ace_entropy and isinstance(self.action_noise, CausalActionNoise):
            self.action_noise.source = None  # re-attached to the new ACE object below
        super()._setup_model()
        if not self._ace_entropy and self.causal:  # ACE: exploration noise scaled by the causal weights
            self.action_noise = as_causal_noise(self.action_noise, self.action_space)
        if self._ace_entropy:
            if not isinstance(self.actor, ACEActorMixin):
                raise TypeError(
                    f"{type(self.policy).__name__} builds a {type(self.actor).__name__}; {type(self).__name__} "
                    "needs an ACEActor: use 'MlpPolicy'/'CnnPolicy'/'MultiInputPolicy' or mix ACEPolicyMixin "
                    "into your policy class"
                )
            self.actor.causal = self.causal
            self.actor.tanh_correction = self.tanh_correction  # "sb3" unless asked (preset authors: theirs)
        self.ace = build_ace(self, self, self.seed)
        self._ace_hook = self.actor.optimizer.register_step_post_hook(self._after_actor_step)
        attach_noise(self.action_noise, self.ace)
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
    def ace_options(self) -> SB3ACEOptions:
        """The ACE options in force: the plain attributes (as SB3's ``load`` set them back), as
        one :class:`SB3ACEOptions` to give another model or an ``ACECallback`` (``ace_options=``)."""
        return SB3ACEOptions.from_fields(self)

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
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray[Any, Any],
        new_obs: np.ndarray[Any, Any] | dict[str, np.ndarray[Any, Any]],
        reward: np.ndarray[Any, Any],
        dones: np.ndarray[Any, Any],
        infos: list[dict[str, Any]],
    ) -> None:
        # (s_t, a_t, r_t) uses the observation before the step (SB3 has already put the
        # reset observation of finished episodes in new_obs); unnormalised under VecNormalize.
        if self.ace is not None and self.ace.causal_tracker is not None:
            if self._vec_normalize_env is not None:
                obs, reward_ = self._last_original_obs, self._vec_normalize_env.get_original_reward()
            else:
                obs, reward_ = self._last_obs, reward
            assert obs is not None  # collect_rollouts sets it before every step
            n = len(buffer_action)
            # the action the env received: SB3 stores it rescaled to [-1, 1]
            env_action = self.policy.unscale_action(np.asarray(buffer_action))
            # ACE: D_c gets every env's transition; a refit every causal_interval transitions
            if self.ace.observe(flat_obs(obs, n), env_action.reshape(n, -1), np.asarray(reward_).reshape(n)):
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
            drop_sampled_tensors(self.actor)
        event = self.ace.after_actor_backward()  # ACE: the actor's gradient dormancy; a soft reset when due (Eq. 4)
        if event is not None:
            self._record_dormancy(event)

    def _record_dormancy(self, event: ResetEvent) -> None:
        record_event(self.logger, event, self.ace, self.verbose)

    def dump_logs(self) -> None:
        """SB3's logs plus the ACE object's progress: causal weights, fit counts, dormancy, resets."""
        if self.ace is not None:
            record_progress(self.logger, self.ace)
        super().dump_logs()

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
        return super().learn(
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
