"""ACE on TD3: ACE's causal exploration noise and dormancy-guided reset on a deterministic policy.

TD3 (Fujimoto, van Hoof and Meger 2018, "Addressing Function Approximation Error in
Actor-Critic Methods", Algorithm 1 and the authors' ``TD3.py`` / ``main.py``): a
deterministic actor ``mu(s)`` (tanh, scaled to the action box), clipped double Q
(``y = r + gamma min_j Qbar_j(s', a')``, two critics: one :class:`EnsembleCritic` of 2
members), target policy smoothing (``a' = clip(mubar(s') + clip(0.2 eps, -0.5, 0.5) h)``,
``eps ~ N(0, I)``, ``h`` the action half-range), a policy delay of 2 (actor and both Polyak
target updates, factor 0.005, on every 2nd critic update: the 2nd, 4th, ... as in
``TD3.py``'s ``total_it % policy_freq == 0``), the actor loss ``-Q_1(s, mu(s))``, Gaussian
exploration ``a = clip(mu(s) + N(0, (0.1 h)^2))``, 256 x 2 ReLU networks, Adam 3e-4, batch
256 and 25,000 uniform random steps before the policy acts (``start_timesteps``).

``--algo`` picks a row of :data:`VARIANTS`:

=============  ==========================================  ==========================
``--algo``     exploration noise std of dimension ``i``    dormancy-guided soft reset
=============  ==========================================  ==========================
``ace-td3``    ``causal_noise_std(0.1, w)_i * h_i``        actor, critics, both targets
``td3-reset``  ``0.1 * h_i``                               actor, critics, both targets
``td3``        ``0.1 * h_i``                               none
=============  ==========================================  ==========================

TD3 has no entropy term, so ACE's causality-aware entropy (Eq. 2) has nowhere to go; as for
DrM (the paper's Appendix "ACE for visual RL") the causal weights ``w`` scale the
exploration noise instead: ``std_i = c w_i`` with the mean over dimensions kept at the
base std (:func:`ace_plug.noise.causal_noise_std`; ACE's weights have mean 1, so
``std_i = 0.1 w_i``), the noise itself of mean zero. More noise goes where the action
matters more for the reward. ACE is one :class:`ace_plug.ACE` object, ``agent.ace``;
search for ``# ACE:`` to find its call sites: ``observe`` (every transition feeds D_c, a
refit every ``causal_interval`` steps, Eq. 1), ``ace.noise_std`` (the per-dimension std
above) and ``ace.after_actor_backward`` right after the actor's step (the actor's gradient
dormancy; every ``reset_interval`` policy updates a soft reset of actor, critics, critic
targets and actor target with ``eta = clip(dormancy, eta_min, eta_max)``, Eq. 4).

**The target smoothing noise stays isotropic** by default (``--causal-target-noise``
scales it by the causal weights too). It is not exploration: it regularises the critic's
target by averaging ``Qbar`` over a small neighbourhood of the target action, so that the
actor cannot exploit narrow, overestimated peaks of the critic (Fujimoto et al. 2018,
Section 5.3). The causal weights are largest on the dimensions along which the return
changes most; a wider smoothing there averages over a steeper slope (a larger bias of the
target), a narrower one on the other dimensions weakens the regulariser exactly where
spurious peaks are not corrected by the reward, and the target would change whenever the
weights are refitted. ACE's claim is about where to *explore*, which in TD3 is the
behaviour noise only.

The actor target is reset with the actor (``DormancyGuidedReset(policy_targets=...)``):
with the same eta, toward the actor's fresh network (``--target-reset shared``, as the
critic target moves toward the critic's) or toward a fresh initialisation of its own
(``--target-reset own``, as the authors' code treats its critic target).

Run ``python integrations/td3_ace.py --help`` for every flag.
"""

from __future__ import annotations

import contextlib
import copy
import sys
from collections.abc import Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from torch import nn

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug.dormancy import ResetGroup
from integrations.analysis.plots import plot_run
from integrations.common import analytic
from integrations.common.agent import (
    DeclaredState,
    GradientFlags,
    PopulationFlags,
    RefitFlags,
    ResetFlags,
    Variant,
    ace_preset_fields,
    build_online_run,
    reset_metrics,
    total,
    variants_help,
)
from integrations.common.backends import Probes
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.config import flag, parse_config
from integrations.common.fast import adam_step, clear_grads
from integrations.common.loop import OnlineConfig, print_summary, run_off_policy
from integrations.common.networks import INITS, EnsembleCritic, adam, frozen, init_weights_, mlp, soft_update
from integrations.common.precision import autocast_for, full_precision, run_precision
from integrations.sac_ace import AUTHORS_PRESET

__all__ = [
    "VARIANTS", "ALGOS", "TD3Config", "TD3Agent", "DeterministicActor", "TD3_AUTHORS_PRESET", "train", "main",
]

#: ``--algo`` -> the ACE plug-ins it uses. For TD3 ``causal_entropy`` means the causal
#: exploration noise (TD3 has no entropy term); ``soft_reset`` the dormancy-guided reset.
VARIANTS: dict[str, Variant] = {
    "ace-td3": Variant(causal_entropy=True, soft_reset=True),
    "td3-reset": Variant(causal_entropy=False, soft_reset=True),
    "td3": Variant(causal_entropy=False, soft_reset=False),
}
ALGOS: tuple[str, ...] = tuple(VARIANTS)

#: ``--preset authors``: the reset and causal settings, blocking fits, episode seeding and
#: evaluation protocol of the ACE authors' released code (their SAC; see
#: :data:`integrations.sac_ace.AUTHORS_PRESET`); TD3's own networks, schedule and random
#: steps stay TD3's (it has no log-probs: no tanh correction). ``reset_interval`` / ``reset_start`` are their
#: 100,000 / 5,000 updates in policy updates (``/ --policy-delay``).
TD3_AUTHORS_PRESET: dict[str, Any] = {
    **ace_preset_fields("authors"),
    **{k: AUTHORS_PRESET[k] for k in ("max_episode_steps", "episode_seeding", "eval_every_episodes", "eval_on",
                                       "eval_episodes")},
}


@dataclass
class TD3Config(ResetFlags, GradientFlags, PopulationFlags, RefitFlags, OnlineConfig):
    """TD3 / ACE-TD3 settings. Defaults: TD3's (Fujimoto et al. 2018 and its code), ACE's
    causal and reset settings as in the ACE paper's table."""

    algo: str = flag("ace-td3", variants_help(VARIANTS).replace("causal entropy", "causal noise"), choices=ALGOS)
    out: str = flag("runs/td3_ace", "run directory: logs, checkpoints, plots")
    learning_starts: int = flag(25_000, "uniform random-action steps at the start (TD3's start_timesteps)", low=0)
    hidden: int = flag(256, "hidden units per layer of actor and critics (TD3: 256)", low=1)
    layers: int = flag(2, "hidden layers of actor and critics (0: linear)", low=0)
    actor_activation: str = flag("relu", "actor activation(s): one for all layers or one per layer, comma separated")
    critic_activation: str = flag("relu", "critic activation(s): one for all layers or one per layer, comma separated")
    init: str = flag("default", "weight init of actor and critics: default (PyTorch's, TD3's), xavier or orthogonal",
                     choices=INITS)
    buffer_size: int = flag(1_000_000, "replay buffer capacity", low=1)
    batch_size: int = flag(256, "minibatch size", low=1)
    lr: float = flag(3e-4, "Adam learning rate of actor and critics", low=0.0, low_exclusive=True)
    gamma: float = flag(0.99, "discount factor", low=0.0, high=1.0)
    polyak: float = flag(0.005, "soft update factor of actor and critic targets", low=0.0, high=1.0,
                         low_exclusive=True)
    policy_delay: int = flag(2, "critic updates per actor (and target) update: the d-th, 2d-th, ...", low=1)
    exploration_noise: float = flag(0.1, "std of the Gaussian exploration noise, in action half-ranges (ace-td3: "
                                          "the mean std over dimensions)", low=0.0)
    target_noise: float = flag(0.2, "std of the target policy smoothing noise, in action half-ranges", low=0.0)
    target_noise_clip: float = flag(0.5, "clip of the target policy smoothing noise, in action half-ranges", low=0.0)
    causal_target_noise: bool = flag(False, "ace-td3: scale the smoothing noise's std by the causal weights too "
                                            "(default: isotropic, see the module docstring)")
    noise_min_std: float = flag(0.0, "ace-td3: lower bound of each dimension's noise std, in half-ranges", low=0.0,
                                at_most="noise_max_std")
    noise_max_std: float = flag(1.0, "ace-td3: upper bound of each dimension's noise std, in half-ranges", low=0.0)

    PRESETS: ClassVar[dict[str, dict[str, Any]]]  # set below the class


TD3Config.PRESETS = {"paper": {}, "authors": TD3_AUTHORS_PRESET}


class DeterministicActor(nn.Module):
    """``mu(s) = tanh(MLP(s)) * h + m``: a deterministic policy bounded to the action box
    ``[low, high]`` (``h = (high - low) / 2``, ``m = (high + low) / 2``), TD3's actor.

    Example:
        >>> actor = DeterministicActor(3, 2, np.array([-1.0, 0.0]), np.array([1.0, 4.0]), hidden=(8,))
        >>> a = actor(torch.randn(5, 3))
        >>> a.shape, bool((a[:, 0].abs() <= 1).all() and (a[:, 1] >= 0).all() and (a[:, 1] <= 4).all())
        (torch.Size([5, 2]), True)
    """

    def __init__(self, obs_dim: int, action_dim: int, action_low: np.ndarray | float = -1.0,
                 action_high: np.ndarray | float = 1.0, hidden: Sequence[int] = (256, 256),
                 activation: str | Sequence[str] = "relu") -> None:
        super().__init__()
        low = torch.tensor(np.broadcast_to(action_low, (action_dim,)), dtype=torch.get_default_dtype())
        high = torch.tensor(np.broadcast_to(action_high, (action_dim,)), dtype=torch.get_default_dtype())
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (low < high).all()):
            raise ValueError(f"a tanh-bounded actor needs a finite action box with low < high, got {low} .. {high}")
        self.trunk = mlp(obs_dim, action_dim, hidden, activation)
        self.register_buffer("action_scale", (high - low) / 2)
        self.register_buffer("action_bias", (high + low) / 2)
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        self.action_dim = action_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # .float(): float32 out of a bf16 autocast region (--precision bf16); a no-op on float32
        return torch.tanh(full_precision(self.trunk(obs))) * self.action_scale + self.action_bias


class TD3Agent(DeclaredState):
    """TD3 with ACE's causal noise and soft reset switchable (see the module docstring).

    Args:
        obs_dim: flat observation size.
        action_space: the environment's bounded ``Box`` action space.
        cfg: the run configuration.
        device: torch device of the networks.

    Randomness: the exploration noise comes from a numpy generator and the smoothing noise
    from a torch generator on ``device``, both seeded by ``cfg.seed`` and checkpointed.
    """

    VARIANTS: ClassVar[dict[str, Variant]] = VARIANTS
    #: The checkpointed state (:class:`integrations.common.agent.DeclaredState`).
    NETWORKS: ClassVar[dict[str, str | None]] = {
        "actor": "actor_opt", "actor_target": None, "critic": "critic_opt", "critic_target": None}
    COUNTERS: ClassVar[tuple[str, ...]] = ("updates", "critic_updates")
    RNGS: ClassVar[tuple[str, ...]] = ("noise_rng", "smoothing_gen")
    #: ``--population`` batches TD3: each member's exploration noise from its own numpy
    #: generator and its smoothing noise from its own torch generator (:meth:`bind_population`).
    POPULATION_UNSUPPORTED: ClassVar[str | None] = None

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: TD3Config, device: torch.device) -> None:
        action_dim = self.check_arguments(action_space, cfg, device, self.VARIANTS)
        self.cfg, self.device, self.obs_dim = cfg, device, obs_dim
        self.action_dim = action_dim
        hidden = (cfg.hidden,) * cfg.layers
        self.actor = DeterministicActor(obs_dim, action_dim, action_space.low, action_space.high, hidden,
                                        cfg.actor_activation).to(device)
        self.critic = EnsembleCritic(obs_dim, action_dim, 2, hidden, cfg.critic_activation).to(device)  # Q_1, Q_2
        init_weights_(self.actor, cfg.init)
        init_weights_(self.critic, cfg.init)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = adam(self.actor.parameters(), cfg.lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.lr)
        self.noise_rng = np.random.default_rng(cfg.seed)  # exploration noise
        self.smoothing_gen = torch.Generator(device=device).manual_seed(cfg.seed)  # target smoothing noise
        self._low, self._high = self.actor.action_low.cpu().numpy(), self.actor.action_high.cpu().numpy()
        self._scale = self.actor.action_scale.cpu().numpy()
        self.critic_updates = 0
        self._policy_metrics: dict[str, Any] = {}  # the last policy update's, logged with critic-only updates
        # noise_std per base std, for the causal weights it was computed from: they change only at a refit,
        # so the acting and update hot paths do not recompute it (nor sync the device) every step
        self._noise_cache: dict[float, tuple[torch.Tensor, np.ndarray]] = {}
        self._noise_weights: torch.Tensor | None = None
        self._isotropic_target_std = torch.full((action_dim,), cfg.target_noise, device=device)
        #: a population's fused agent: each member's smoothing generator (:meth:`bind_population`)
        self.smoothing_gens: list[torch.Generator] | None = None

        variant = self.VARIANTS[cfg.algo]
        # ACE: the causal weights (all 1 until the first fit, or for good without the causal piece) and the
        # soft reset of the actor, the critics with their targets and the actor target, by the actor's
        # gradient dormancy every reset_interval policy updates (Eq. 4).
        self.ace = cfg.ace_settings().build(
            action_dim, self.actor, self.actor_opt, causal=variant.causal_entropy, reset=variant.soft_reset,
            others=[ResetGroup(self.critic, self.critic_opt, [self.critic_target])],
            policy_targets=[self.actor_target], generator=cfg.seed,
        )
        # --gradients / --compile: chosen once, when the constructor returns (DeclaredState.choose_gradients)

    def gradient_probes(self, batch: Batch) -> Probes:
        """TD3's steps that may run on the closed forms (:mod:`integrations.common.backends`
        checks each on ``batch`` against autograd): the smoothed target, the critics' MSE
        (toward the batch's rewards as a target) and the actor's ``-Q_1``."""
        return {
            "target": (("smoothed TD3 target",), lambda: self.critic_target_value(batch)),
            "critic": (("TD3 critics' MSE",), lambda: self.critic_step(batch, batch.rewards)),
            "actor": (("-Q_1 through the deterministic actor",), lambda: self.actor_step(batch)),
        }

    @property
    def updates(self) -> int:
        """Actor (policy) updates so far: ACE's count (advanced by ``after_actor_backward``
        right after each actor step), the one count of them."""
        return int(self.ace.updates)

    @updates.setter
    def updates(self, value: int) -> None:
        self.ace.updates = int(value)

    def amp(self) -> contextlib.AbstractContextManager[Any]:
        """The update's forward passes under ``--precision`` (bf16 autocast, or nothing)."""
        return autocast_for(self.cfg.precision, self.device)

    # -- noise ------------------------------------------------------------------------
    def noise_std(self, base_std: float) -> torch.Tensor:
        """Per-dimension std ``(dim A,)`` in action half-ranges: ``base_std`` in every
        dimension, or with the causal piece ``causal_noise_std(base_std, w)`` (mean over
        dimensions ``base_std``, clipped to ``[noise_min_std, noise_max_std]``); computed
        once per base std and causal weights (they change only at a refit)."""
        return self._noise(base_std)[0]

    def _noise(self, base_std: float) -> tuple[torch.Tensor, np.ndarray]:
        if self.ace.weights is not self._noise_weights:  # new weights (a refit, a restore): recompute
            self._noise_cache.clear()
            self._noise_weights = self.ace.weights
        key = float(base_std)
        if key not in self._noise_cache:
            if self.ace.causal_tracker is None:
                std = torch.full((self.action_dim,), key, device=self.device)
            else:
                # ACE: more noise where the action's causal effect on the reward is larger, same mean std.
                std = self.ace.noise_std(key, min_std=self.cfg.noise_min_std, max_std=self.cfg.noise_max_std)
            self._noise_cache[key] = (std, std.cpu().numpy() * self._scale)
        return self._noise_cache[key]

    def exploration_std(self) -> np.ndarray:
        """The exploration noise std of each action dimension, in action units: ``noise_std(0.1) * h``."""
        return self._noise(self.cfg.exploration_noise)[1]

    def target_noise_std(self) -> torch.Tensor:
        """The target smoothing noise std in half-ranges: isotropic ``0.2``, or scaled by the
        causal weights with ``--causal-target-noise``."""
        if self.cfg.causal_target_noise:
            return self.noise_std(self.cfg.target_noise)
        return self._isotropic_target_std

    # -- acting -----------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """``mu(s)``, or ``clip(mu(s) + N(0, diag(exploration_std()^2)), low, high)`` when
        exploring; ``obs`` one observation or a batch ``(n, obs_dim)``."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).to(torch.get_default_dtype())
        single = o.dim() == 1
        action = self.actor(o.unsqueeze(0) if single else o).cpu().numpy()
        if not deterministic:
            noise = self.noise_rng.standard_normal(action.shape).astype(np.float32) * self.exploration_std()
            action = np.clip(action + noise, self._low, self._high).astype(np.float32)
        return action[0] if single else action

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None:
        # ACE: every transition feeds D_c; a refit every causal_interval steps (slow estimators in the background).
        self.ace.observe(obs, action, reward)

    # -- a population (--population P) ----------------------------------------------------
    def bind_population(self, members: Sequence[TD3Agent]) -> None:
        """On a population's fused agent (:class:`integrations.common.population.Population`):
        the smoothing noise from each member's own generator, and a noise-std cache of its
        own (the fused agent's stds are ``(P, 1, dim A)``, its members' ``(dim A,)``)."""
        self.smoothing_gens = [m.smoothing_gen for m in members]
        self._noise_cache, self._noise_weights = {}, None

    @torch.no_grad()
    def act_members(self, obs: torch.Tensor, members: Sequence[TD3Agent], deterministic: bool = False) -> np.ndarray:
        """On a population's fused agent: every member's exploring action for its observation
        (``obs`` ``(P, obs_dim)``), one batched forward pass; member ``k``'s noise from its own
        generator at its own std, drawn as a ``P = 1`` run's :meth:`act` draws it
        (``mu(s)`` when ``deterministic``)."""
        action = self.actor(obs.unsqueeze(1))[:, 0].cpu().numpy()  # (P, dim A)
        if deterministic:
            return action
        noise = np.stack([m.noise_rng.standard_normal((1, self.action_dim)).astype(np.float32)[0] * m.exploration_std()
                          for m in members])
        out: np.ndarray = np.clip(action + noise, self._low, self._high).astype(np.float32)
        return out

    def _smoothing_eps(self, shape: torch.Size) -> torch.Tensor:
        """``eps ~ N(0, I)`` of the target smoothing noise: from :attr:`smoothing_gen`, or in a
        population member ``k``'s slice ``(B, dim A)`` from member ``k``'s generator."""
        if self.smoothing_gens is None:
            return torch.randn(shape, generator=self.smoothing_gen, device=self.device)
        return torch.stack([torch.randn(shape[1:], generator=g, device=self.device) for g in self.smoothing_gens])

    # -- learning ---------------------------------------------------------------------
    @torch.no_grad()
    def critic_target_value(self, batch: Batch) -> torch.Tensor:
        """``y = r + gamma (1 - terminated) min_j Qbar_j(s', a')`` with the smoothed target action
        ``a' = clip(mubar(s') + clip(sigma * eps, -c, c) * h, low, high)``, ``eps ~ N(0, I)``
        drawn from :attr:`smoothing_gen` (Fujimoto et al. 2018, Section 5.3). In a population
        the batch is ``(P, B, .)`` and ``y`` ``(P, B)``."""
        eps = self._smoothing_eps(batch.actions.shape)
        clip = self.cfg.target_noise_clip
        noise = (eps * self.target_noise_std()).clamp(-clip, clip) * self.actor.action_scale
        if self.closed("target"):
            actor_t, critic_t = self.stack("actor_target"), self.stack("critic_target")
            a = self.actor
            return self.forms.td3_target_value(
                actor_t.spec, actor_t.params, critic_t.spec, critic_t.params, analytic.CriticShape.of(self.critic_target),
                batch.next_obs, noise, a.action_scale, a.action_bias, a.action_low, a.action_high, batch.rewards,
                batch.terminated, self.cfg.gamma)
        with self.amp():
            next_action = self.actor_target(batch.next_obs) + noise
            next_action = torch.max(torch.min(next_action, self.actor.action_high), self.actor.action_low)
            q_next = self.critic_target(batch.next_obs, next_action).min(dim=-2).values  # clipped double Q
        return batch.rewards + self.cfg.gamma * (1.0 - batch.terminated) * q_next

    def critic_step(self, batch: Batch, target: torch.Tensor) -> dict[str, Any]:
        """One Adam step of both critics on ``MSE(Q_1, y) + MSE(Q_2, y)`` (``TD3.py``); per
        member ``(P,)`` in a population, their sum differentiated."""
        analytic_path = self.closed("critic")
        if analytic_path:  # the loss's gradient in closed form (integrations.common.analytic.critic_grads)
            stack = self.stack("critic")
            with torch.no_grad():
                q, grads = self.forms.critic_grads(stack.spec, stack.params, analytic.CriticShape.of(self.critic),
                                                 batch.obs, batch.actions, target, coefficient=1.0)
            analytic.apply_grads(stack.params, grads, self.critic_opt)
        else:
            with self.amp():
                q = self.critic(batch.obs, batch.actions)  # (2, B); (P, 2, B) in a population
        with torch.set_grad_enabled(not analytic_path):
            critic_loss = ((q - target.unsqueeze(-2)) ** 2).mean(dim=-1).sum(dim=-1)
        if not analytic_path:
            clear_grads(self.critic_opt)
            total(critic_loss).backward()
            adam_step(self.critic_opt)
        return {"critic_loss": critic_loss.detach(), "q_mean": q.detach().mean(dim=(-2, -1))}

    def actor_step(self, batch: Batch) -> dict[str, Any]:
        """One Adam step of the actor on ``-Q_1(s, mu(s))`` (the first critic, as ``TD3.py``).
        A population's critic evaluates each member's first critic only (``members=`` of shape
        ``(P, 1)``). With
        :attr:`analytic`: :func:`integrations.common.analytic.td3_actor_grads`."""
        if self.closed("actor"):
            actor_s, critic_s = self.stack("actor"), self.stack("critic")
            with torch.no_grad():
                loss, grads = self.forms.td3_actor_grads(
                    actor_s.spec, actor_s.params, critic_s.spec, critic_s.params, analytic.CriticShape.of(self.critic),
                    batch.obs, self.actor.action_scale, self.actor.action_bias)
            analytic.apply_grads(actor_s.params, grads, self.actor_opt)
            return {"actor_loss": loss}
        with self.amp(), frozen(self.critic):  # gradients to the action only, not to the critic's weights
            action = self.actor(batch.obs)
            if self.critic.population > 1:  # each member's first critic only: (P, 1) indices
                first = torch.zeros(self.critic.population, 1, dtype=torch.long, device=self.device)
                q = self.critic(batch.obs, action, members=first)[:, 0]  # (P, B)
            else:
                q = self.critic(batch.obs, action, members=torch.zeros(1, dtype=torch.long, device=self.device))[0]
        actor_loss = -q.mean(dim=-1)
        clear_grads(self.actor_opt)
        total(actor_loss).backward()
        adam_step(self.actor_opt)
        return {"actor_loss": actor_loss.detach()}

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One TD3 update on a fresh minibatch (:meth:`learn`)."""
        return self.learn(buffer.sample(self.cfg.batch_size, self.device))

    def learn(self, batch: Batch) -> dict[str, Any]:
        """TD3's update on ``batch`` (``TD3.py``'s ``train``): target, critic step; on every
        ``policy_delay``-th critic update the actor step, the ACE reset and Polyak of both targets."""
        cfg = self.cfg
        metrics = self.critic_step(batch, self.critic_target_value(batch))
        self.critic_updates += 1
        if self.critic_updates % cfg.policy_delay != 0:  # a critic-only update (policy delay)
            return metrics | self._policy_metrics
        policy_metrics = self.actor_step(batch)
        # ACE: right after the actor's step: measure its gradient dormancy (when due) and soft reset (Eq. 4).
        policy_metrics |= reset_metrics(self.ace.after_actor_backward())
        soft_update(self.actor_target, self.actor, cfg.polyak)
        soft_update(self.critic_target, self.critic, cfg.polyak)
        self._policy_metrics = {k: v for k, v in policy_metrics.items() if not k.startswith("reset/")}
        return metrics | policy_metrics

    # -- reporting and checkpoints ----------------------------------------------------
    def own_progress(self) -> dict[str, Any]:
        """The noise std's range over the action dimensions with the causal piece."""
        if self.ace.causal_tracker is None:
            return {}
        std = self.noise_std(self.cfg.exploration_noise)
        return {"noise_std_max": float(std.max()), "noise_std_min": float(std.min())}

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        """Steps (transitions observed at each fit's data snapshot) and weights of the fits."""
        return self.ace.fit_history()

    def close(self) -> None:
        self.ace.close()


def train(cfg: TD3Config) -> dict[str, Any]:
    """Train one run with the common loop; returns its summary (last evaluation, run
    directory, plots), ``"agent"`` and ``"buffer"``; with ``cfg.population = P > 1`` the
    ``P`` runs of seeds ``seed .. seed + P - 1`` batched (member 0's summary with
    ``members`` and ``population``).

    Example (a few seconds)::

        from integrations.td3_ace import TD3Config, train
        train(TD3Config(env="Pendulum-v1", algo="ace-td3", total_steps=2_000, learning_starts=500, hidden=64,
                        batch_size=64, causal_sample_size=500, causal_interval=500, out="runs/demo"))
    """
    # --precision auto resolved once, before any agent is built (said on stderr); fp64: every tensor in float64.
    # The agents get the concrete precision; the loop keeps cfg ("auto" in config.json, the choice in "resolved").
    with run_precision(cfg) as precision:
        if cfg.population > 1:  # P runs of seeds seed .. seed + P - 1, networks batched; member 0's summary
            from integrations.common.population import train_population_of

            return train_population_of(TD3Agent, cfg, lambda mc: build_online_run(TD3Agent, precision.apply(mc)),
                                       figures=plot_run)
        agent, env, eval_env, buffer = build_online_run(TD3Agent, precision.apply(cfg))
        with closing(agent), closing(env), closing(eval_env):
            return run_off_policy(agent, env, eval_env, buffer, cfg, figures=plot_run) | {"agent": agent, "buffer": buffer}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(TD3Config, argv, description=__doc__.split("\n\n")[0])
    return print_summary(train(cfg), f"{cfg.algo} on {cfg.env}")


if __name__ == "__main__":
    main()
