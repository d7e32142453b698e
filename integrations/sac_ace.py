"""ACE on SAC: the reference agent of the paper (Algorithm 1) and its ablations.

One file, one agent, CleanRL style. ``--algo`` picks a row of :data:`VARIANTS` (ACE,
CausalSAC, SAC + reset, plain SAC, and SAC+RND / ACE+RND with the intrinsic reward of
random network distillation), all from the same code so comparisons are fair.

ACE is one :class:`ace_plug.ACE` object, ``agent.ace``; search for ``# ACE:`` to find its
call sites: ``observe`` feeds every transition to the causal weights (refitted every
``causal_interval`` steps, Eq. 1), ``ace.log_prob`` replaces ``log pi(a|s)`` in the soft
target, the actor loss and the temperature loss (Eq. 2-3), and ``ace.after_actor_backward``,
right after the actor's step, soft resets policy, critics and targets by the policy's
gradient dormancy every ``reset_interval`` policy updates (Eq. 4). :meth:`SACAgent.learn` is
SAC's update top to bottom.

RND (``sac-rnd``, the paper's exploration baseline, and ``ace-rnd``): ``agent.rnd``
(:class:`integrations.common.rnd.RND`) and, in :func:`train_agent`, the replay buffer
wrapped in :class:`~integrations.common.rnd.IntrinsicRewardBuffer`, so every sampled batch
has ``r + rnd_coef * r_int(s')`` and trains RND's predictor; the buffer stores the
environment's reward and ACE's causal model (fed in ``observe``) sees only that.

``--preset paper`` (the default) is the paper's hyperparameter table; ``--preset authors``
is the authors' released code (:data:`AUTHORS_PRESET`: 3 x 1024 networks with ELU, ReLU,
ReLU, separate mean and log-std heads, xavier init, log-std in [-20, 2], a policy delay of
2, 10,000 random steps with updates already running on them, the reset's strict threshold
0.05, eta in [0.1, 0.8], orthogonal fresh init and the target's own, 200-step Meta-World
episodes, the tanh correction ``log(scale (1 - tanh(u)^2) + 1e-6)``, blocking causal fits,
every gymnasium episode reset with the run's seed, and 10 evaluation episodes on the training
env after every 10 training episodes). Flags given explicitly win over either;
``config.json`` records what ran. ``docs/paper-vs-code.md`` lists each value with the
authors' file and line.

Run ``python integrations/sac_ace.py --help`` for every flag.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug.dormancy import GroupLike, ResetGroup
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
from integrations.common.config import Derived, explicit_fields, flag, parse_config
from integrations.common.envs import env_suite
from integrations.common.fast import adam_step, clear_grads
from integrations.common.loop import (
    OnlineConfig,
    RunConfig,
    print_summary,
    run_off_policy,
)
from integrations.common.networks import (
    INITS,
    EnsembleCritic,
    SquashedGaussianActor,
    adam,
    frozen,
    init_weights_,
    soft_update,
)
from integrations.common.precision import autocast_for, run_precision
from integrations.common.rnd import RND, IntrinsicRewardBuffer

__all__ = [
    "VARIANTS", "ALGOS", "SACBaseConfig", "SACConfig", "SACBase", "SACAgent",
    "train", "train_agent", "report", "main", "AUTHORS_PRESET", "ACTOR_HEADS", "build_run",
]

#: ``--actor-heads``: one output layer of 2 dim A (mean and log-std halves) or two of dim A.
ACTOR_HEADS: tuple[str, ...] = ("joint", "separate")


#: ``--algo`` -> the plug-ins it uses: the one list of SAC's variants (the CLI choices come from it).
VARIANTS: dict[str, Variant] = {
    "ace": Variant(causal_entropy=True, soft_reset=True),
    "causal-sac": Variant(causal_entropy=True, soft_reset=False),
    "sac-reset": Variant(causal_entropy=False, soft_reset=True),
    "sac": Variant(causal_entropy=False, soft_reset=False),
    "sac-rnd": Variant(causal_entropy=False, soft_reset=False, rnd=True),  # the paper's exploration baseline
    "ace-rnd": Variant(causal_entropy=True, soft_reset=True, rnd=True),  # both together (an ablation)
}
ALGOS: tuple[str, ...] = tuple(VARIANTS)


@dataclass
class SACBaseConfig(ResetFlags, GradientFlags, RunConfig):
    """SAC's networks, losses and ACE settings: what the online SAC agents (SAC, REDQ, BAC)
    and the offline CQL share. Defaults: the paper's hyperparameter table (Appendix D)."""

    hidden: int = flag(512, "hidden units per layer (paper: 512; the authors' code: 1024)", low=1)
    layers: int = flag(2, "hidden layers of actor and critics (0: linear)", low=0)
    critic_activation: str = flag("relu", "critic activation(s): one for all layers or one per layer, comma "
                                          "separated (the authors' code: elu,relu,relu)")
    actor_activation: str = flag("relu", "actor activation(s): one for all layers or one per layer, comma separated")
    actor_heads: str = flag("joint", "actor output: joint (one layer of 2 dim A: mean and log-std halves) or "
                                     "separate (a mean head and a log-std head, the authors' code)", choices=ACTOR_HEADS)
    init: str = flag("default", "weight init of actor and critics: default (PyTorch's), xavier (xavier-uniform, "
                                "zero biases: the authors' code) or orthogonal (gain 1, zero biases)", choices=INITS)
    log_std_min: float = flag(-5.0, "lower clamp of the actor's log-std (the authors' code: -20)", at_most="log_std_max")
    log_std_max: float = flag(2.0, "upper clamp of the actor's log-std", unbounded="a log-std bound is any real number")
    tanh_correction: str = flag("exact", "tanh correction of the policy's per-dimension log-probs: exact "
                                         "(2 (log 2 - u - softplus(-2u)), finite for any u) or authors "
                                         "(log(scale (1 - tanh(u)^2) + 1e-6), the authors' code: saturates at "
                                         "-13.8 nats)", choices=("exact", "authors"))
    critics: int = flag(2, "Q-networks in the critic ensemble (SAC: 2, clipped double Q)", low=1)
    batch_size: int = flag(512, "minibatch size (sampled with replacement: may exceed the buffer's fill)", low=1)
    gamma: float = flag(0.99, "discount factor", low=0.0, high=1.0)
    polyak: float = flag(0.005, "soft target update factor (1: hard copy)", low=0.0, high=1.0, low_exclusive=True)
    target_update_interval: int = flag(2, "policy updates between soft target updates (paper: 2; the authors' "
                                          "code: Polyak with every policy update, which come every 2nd update)", low=1)
    init_alpha: float = flag(1.0, "initial entropy temperature (learned as its log)", low=0.0, low_exclusive=True)
    autotune_alpha: bool = flag(True, "learn the temperature toward target entropy -dim A")


@dataclass
class SACConfig(SACBaseConfig, PopulationFlags, RefitFlags, OnlineConfig):
    """ACE / SAC settings. Defaults: the paper's hyperparameter table (Appendix D)."""

    algo: str = flag("ace", variants_help(VARIANTS), choices=ALGOS)
    out: str = flag("runs/sac_ace", "run directory: logs, checkpoints, plots")
    buffer_size: int = flag(1_000_000, "replay buffer capacity", low=1)
    lr: float = flag(3e-4, "learning rate of actor, critics and temperature", low=0.0, low_exclusive=True)
    policy_delay: int = flag(1, "updates per policy update: the critic steps every update; actor, temperature and "
                                "Polyak every policy_delay-th (the 1st, (1 + d)-th, ...; the authors' code: 2)", low=1)
    rnd_coef: float = flag(1.0, "sac-rnd / ace-rnd: weight of RND's normalised intrinsic reward in sampled batches "
                                "(the paper gives none for its SAC+RND)", low=0.0)
    rnd_hidden: int = flag(256, "sac-rnd / ace-rnd: hidden units of RND's target and predictor (2 layers)", low=1)
    rnd_features: int = flag(128, "sac-rnd / ace-rnd: output size of RND's target and predictor", low=1)
    rnd_lr: float = flag(1e-4, "sac-rnd / ace-rnd: Adam learning rate of RND's predictor (the RND paper's)", low=0.0,
                         low_exclusive=True)

    PRESETS: ClassVar[dict[str, dict[str, Any]]]  # set below the class: {"paper": {}, "authors": AUTHORS_PRESET}


def _authors_episode_limit(cfg: Any) -> int:
    """200 on Meta-World (the authors' ``max_path_length``), else the suite's own limit (0)."""
    return 200 if str(cfg.env).lower().startswith(("metaworld/", "metaworld-varied/")) else 0


#: Suites the authors' code builds without its gymnasium wrapper (``envs/make_env.py``):
#: their episodes reset unseeded, so each starts from a new draw.
_AUTHORS_UNSEEDED_SUITES: tuple[str, ...] = ("metaworld", "dmc", "panda")


def _authors_episode_seeding(cfg: Any) -> str:
    """``"fixed"`` for gymnasium ids (the authors' ``gymnasium2gymEnv`` resets every episode
    with the run's seed, ``envs/gymnasium_env.py`` lines 12-14), else ``"per-episode"``."""
    return "per-episode" if env_suite(str(cfg.env)) in _AUTHORS_UNSEEDED_SUITES else "fixed"


def _authors_eval_every_episodes(cfg: Any) -> int:
    """10 (the authors' ``eval_interval``, ``utilis/default_config.py`` line 14), or 0 when
    ``eval_every`` was given explicitly: a step cadence asked for (a study's ``--eval-every``,
    whose report lines the runs up by step) wins over the preset's episode cadence."""
    return 0 if "eval_every" in explicit_fields(cfg) else 10


#: ``--preset authors``: the authors' released code as read (``model/model.py``,
#: ``model/algorithm.py``, ``model/dormant_utils.py``, ``main_causal.py``; see
#: ``docs/paper-vs-code.md``). Every other field keeps the paper's value (batch 512, lr
#: 3e-4, gamma 0.99, Polyak 0.005, N_c = I = 10,000 agree). Reset counters count policy
#: updates here, the authors' count every update from 0 (``updates % 100000 == 0 and
#: updates > 5000``): at policy delay d their update n is policy update n / d (0-based), so
#: the preset counts policy updates from 0 too (``reset_zero_based``), every 100,000 / d of
#: them, from 5,000 / d + 1: the first reset lands on their update 100,000 (0-based), the
#: 50,001st policy update at d = 2.
AUTHORS_PRESET: dict[str, Any] = {
    "hidden": 1024,
    "layers": 3,
    "actor_activation": "elu,relu,relu",
    "critic_activation": "elu,relu,relu",
    "actor_heads": "separate",
    "init": "xavier",
    "log_std_min": -20.0,
    "log_std_max": 2.0,
    "policy_delay": 2,
    "target_update_interval": 1,
    "learning_starts": 10_000,
    "update_after": Derived(lambda c: c.batch_size, "--batch-size (updates once the buffer holds more than a batch)"),
    "max_episode_steps": Derived(_authors_episode_limit, "200 on metaworld/*, else 0 (the suite's limit)"),
    **ace_preset_fields("authors"),  # the reset and causal values: ace_plug.settings.ACE_PRESETS
    "tanh_correction": "authors",
    "episode_seeding": Derived(_authors_episode_seeding, "fixed on gymnasium ids, per-episode on metaworld/, "
                                                         "dmc/, panda/"),
    "eval_every_episodes": Derived(_authors_eval_every_episodes, "10, or 0 (by steps) when --eval-every is given"),
    "eval_on": Derived(lambda c: "train" if c.eval_every_episodes else "separate",
                       "train when evaluating by episodes, else separate"),
    "eval_episodes": 10,
}
SACConfig.PRESETS = {"paper": {}, "authors": AUTHORS_PRESET}


class SACBase(DeclaredState, abc.ABC):
    """SAC's networks, temperature and ACE object, with SAC's actor and temperature steps:
    what the online SAC agents (:class:`SACAgent`) and the offline CQL agent share.

    Args:
        obs_dim: flat observation size.
        action_space: the bounded ``Box`` action space.
        cfg: the run configuration.
        device: torch device of the networks.
        causal_sample_size: D_c's size ``N_c`` of the causal weights.
        causal_interval: transitions between refits (``I`` online).

    Subclasses choose :attr:`VARIANTS` and may override the construction hooks
    :meth:`init_networks`, :meth:`learning_rates`, :meth:`reset_groups` and the value hooks
    :meth:`target_q`, :meth:`policy_q`, :meth:`critic_target_value`.
    """

    #: ``--algo`` -> the ACE plug-ins it uses.
    VARIANTS: ClassVar[dict[str, Variant]] = VARIANTS

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: SACBaseConfig, device: torch.device, *,
                 causal_sample_size: int, causal_interval: int) -> None:
        action_dim = self.check_arguments(action_space, cfg, device, self.VARIANTS)
        self.cfg, self.device, self.obs_dim = cfg, device, obs_dim
        self.action_dim = action_dim
        hidden = (cfg.hidden,) * cfg.layers
        self.actor = SquashedGaussianActor(
            obs_dim, action_dim, action_space.low, action_space.high, hidden, cfg.actor_activation,
            log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max, separate_heads=cfg.actor_heads == "separate",
            tanh_correction=cfg.tanh_correction,
        ).to(device)
        self.critic = EnsembleCritic(obs_dim, action_dim, cfg.critics, hidden, cfg.critic_activation).to(device)
        init_weights_(self.actor, cfg.init)  # --init: PyTorch's (default), xavier (the authors') or orthogonal
        init_weights_(self.critic, cfg.init)
        self.init_networks()
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        actor_lr, critic_lr, alpha_lr = self.learning_rates()
        self.actor_opt = adam(self.actor.parameters(), actor_lr)
        self.critic_opt = adam(self.critic.parameters(), critic_lr)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), device=device, requires_grad=True)
        self.alpha_opt = adam([self.log_alpha], alpha_lr)
        self.target_entropy = -float(action_dim)

        variant = self.VARIANTS[cfg.algo]
        # ACE: the causal weights (all 1 until the first fit, or for good without the causal piece) and the
        # soft reset of the policy and reset_groups() by the policy's gradient dormancy every reset_interval
        # policy updates (Eq. 4), that dormancy measured every log_every updates for the logs.
        self.ace = cfg.ace_settings(causal_sample_size=causal_sample_size, causal_interval=causal_interval).build(
            action_dim, self.actor, self.actor_opt, causal=variant.causal_entropy, reset=variant.soft_reset,
            others=self.reset_groups(), generator=cfg.seed,
        )

        # --gradients / --compile: chosen once, when the constructor returns (DeclaredState.choose_gradients):
        # each step of gradient_probes on the closed forms where they equal it, else on autograd

    #: The closed forms of the actor step, by how the policy's value reduces the critics
    #: (:meth:`policy_q`: SAC's min, REDQ's mean); the plan takes the one that equals it.
    ACTOR_FORMS: ClassVar[dict[str, str]] = {"min over the critics": "min", "mean over the critics": "mean"}

    def gradient_probes(self, batch: Batch) -> Probes:
        """SAC's steps that may run on the closed forms (:mod:`integrations.common.backends`
        checks each on ``batch`` against autograd): acting, the soft target, the actor and
        the temperature."""
        log_prob = torch.full_like(batch.rewards, -0.5)
        return {
            "act": (("squashed Gaussian policy",), lambda: self.policy_action(batch.obs, False)),
            "target": (("soft target",), lambda: self.critic_target_value(batch)),
            "actor": (tuple(self.ACTOR_FORMS), lambda: self.actor_step(batch)),
            "temperature": (("log alpha",), lambda: self.temperature_step(log_prob)),
        }

    # -- construction hooks (defaults: SAC's) ---------------------------------------
    def init_networks(self) -> None:
        """Called on the new actor and critics, before the target copy and the optimisers:
        initialise them (SAC keeps PyTorch's init) and build a backbone's own networks."""
        return None

    @abc.abstractmethod
    def learning_rates(self) -> tuple[float, float, float]:
        """Adam learning rates of (actor, critics, temperature): each backbone says its own."""

    def reset_groups(self) -> list[GroupLike]:
        """What the dormancy-guided reset resets with the policy: the critics and their targets."""
        return [ResetGroup(self.critic, self.critic_opt, [self.critic_target])]

    @property
    def updates(self) -> int:
        """Policy updates so far: ACE's count (:attr:`ace_plug.ACE.updates`, advanced by
        ``after_actor_backward`` right after each actor step), the one count of them."""
        return int(self.ace.updates)

    @updates.setter
    def updates(self, value: int) -> None:
        self.ace.updates = int(value)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def amp(self) -> contextlib.AbstractContextManager[Any]:
        """The context of the update's forward passes (``--precision``): bfloat16 autocast for
        ``bf16``, nothing for ``fp32`` (:func:`integrations.common.precision.autocast_for`).
        The networks return float32, so what is computed from their outputs stays float32."""
        return autocast_for(self.cfg.precision, self.device)

    # -- acting -----------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).to(torch.get_default_dtype()).unsqueeze(0)
        return self.policy_action(o, deterministic)[0].cpu().numpy()

    @torch.no_grad()
    def act_members(self, obs: torch.Tensor, members: Sequence[Any], deterministic: bool = False) -> np.ndarray:
        """On a population's fused agent: every member's action for its observation (``obs``
        ``(P, obs_dim)``), one batched pass, member ``k``'s noise from its own generator
        (``tanh`` of the mean when ``deterministic``)."""
        out: np.ndarray = self.policy_action(obs.unsqueeze(1), deterministic)[:, 0].cpu().numpy()
        return out

    def policy_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """``a = scale tanh(mean + std eps) + bias`` (``tanh(mean)`` when ``deterministic``), the
        action of ``actor.sample``; with :attr:`analytic` without its log-probs and module calls
        (:func:`integrations.common.analytic.policy_action`: a third of the operator calls)."""
        actor = self.actor
        if not self.closed("act"):
            return actor.sample(obs, deterministic=deterministic).action
        noise = None if deterministic else actor.draw_noise((*obs.shape[:-1], self.action_dim), obs)
        stack = self.stack("actor", full=True)
        return analytic.policy_action(stack.spec, stack.params, self._actor_shape("min"), obs, noise)

    def _actor_shape(self, reduction: str) -> analytic.ActorShape:
        return analytic.ActorShape.of(self.actor, reduction)

    # -- value hooks -------------------------------------------------------------------
    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``min_j Qbar_j(s, a)`` over the target critics (clipped double Q), shape ``(B,)``
        (``(P, B)`` in a population, whose critics return ``(P, E, B)``)."""
        return self.critic_target(obs, action).min(dim=-2).values

    def target_members(self) -> torch.Tensor | None:
        """Which target critics :meth:`target_q` takes the min over, as the critic's
        ``members=`` (None: all of them). A subclass whose ``target_q`` takes a subset
        (REDQ) overrides both, and the closed-form target then takes the same subset."""
        return None

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The value the policy maximises: ``min_j Q_j(s, a)`` over the online critics."""
        return self.critic(obs, action).min(dim=-2).values

    @torch.no_grad()
    def critic_target_value(self, batch: Batch) -> torch.Tensor:
        """``y = r + gamma (1 - terminated) (min_j Qbar_j(s', a') - alpha * logp_w(a'|s'))``, ``a' ~ pi(s')``
        (from the networks' parameters with :attr:`analytic`: :func:`integrations.common.analytic.target_value`)."""
        if self.closed("target"):
            a_stack, t_stack = self.stack("actor"), self.stack("critic_target")
            noise = self.actor.draw_noise((*batch.next_obs.shape[:-1], self.action_dim), batch.next_obs)
            return self.forms.target_value(
                a_stack.spec, a_stack.params, self._actor_shape("min"), t_stack.spec, t_stack.params,
                analytic.CriticShape.of(self.critic_target), batch.next_obs, noise, self.ace.weights, self.alpha,
                batch.rewards, batch.terminated, self.cfg.gamma, members=self.target_members())
        with self.amp():  # --precision bf16: the forward passes; y itself is float32
            nxt = self.actor.sample(batch.next_obs)
            q_next = self.target_q(batch.next_obs, nxt.action)
        soft_value = q_next - self.alpha * self.ace.log_prob(nxt.log_prob)  # ACE: the causal weighted log-prob (Eq. 3)
        return batch.rewards + self.cfg.gamma * (1.0 - batch.terminated) * soft_value

    # -- SAC's steps --------------------------------------------------------------------
    def actor_step(self, batch: Batch) -> tuple[torch.Tensor, dict[str, Any]]:
        """One Adam step of the policy on ``alpha * logp_w(a|s) - policy_q(s, a)``, ``a ~ pi(s)``.

        Returns the (detached) weighted log-prob for the temperature step, and the metrics.
        The ACE reset reads the gradients this step leaves: call it next. With the
        hand-derived gradients (:attr:`analytic`) the same loss, its gradient in closed form
        (:func:`integrations.common.analytic.actor_grads`).
        """
        if self.closed("actor"):
            return self.analytic_actor_step(batch)
        with self.amp():  # --precision bf16: the forward passes (outputs, log-probs and q_pi are float32)
            pi = self.actor.sample(batch.obs)
            log_prob = self.ace.log_prob(pi.log_prob)  # ACE: causality-aware entropy in the actor loss (Eq. 2)
            with frozen(self.critic):  # gradients to the action only, not to the critic's weights
                q_pi = self.policy_q(batch.obs, pi.action)
        actor_loss = (self.alpha.detach() * log_prob - q_pi).mean(dim=-1)  # (P,) in a population
        clear_grads(self.actor_opt)
        total(actor_loss).backward()
        adam_step(self.actor_opt)
        # metrics stay tensors: converting them here would force a device sync every update
        return log_prob.detach(), {"actor_loss": actor_loss.detach(), "log_prob": log_prob.detach().mean(dim=-1)}

    @torch.no_grad()
    def analytic_actor_step(self, batch: Batch) -> tuple[torch.Tensor, dict[str, Any]]:
        """:meth:`actor_step` with the gradient in closed form (:func:`integrations.common.analytic.actor_grads`);
        the policy's noise drawn as ``actor.sample`` draws it."""
        a_stack, c_stack = self.stack("actor"), self.stack("critic")
        a_shape = self._actor_shape(self.ACTOR_FORMS[self.plan.closed["actor"]])
        noise = self.actor.draw_noise((*batch.obs.shape[:-1], self.action_dim), batch.obs)
        actor_loss, log_prob, grads = self.forms.actor_grads(
            a_stack.spec, a_stack.params, a_shape, c_stack.spec, c_stack.params, analytic.CriticShape.of(self.critic),
            batch.obs, noise, self.ace.weights, self.log_alpha.exp())
        analytic.apply_grads(a_stack.params, grads, self.actor_opt)
        return log_prob, {"actor_loss": actor_loss, "log_prob": log_prob.mean(dim=-1)}

    def temperature_step(self, log_prob: torch.Tensor) -> dict[str, Any]:
        """One Adam step of ``log alpha`` on ``-log alpha * (logp_w + target entropy)`` (with
        ``--autotune-alpha``); ``log_prob`` is the actor step's weighted log-prob."""
        if not self.cfg.autotune_alpha:
            return {}
        if self.closed("temperature"):  # d/dlog_alpha of its loss: -mean_b (logp_w + H)
            with torch.no_grad():
                grad = (log_prob + self.target_entropy).mean(dim=-1).neg_()  # (,) / (P,)
                alpha_loss = self.log_alpha.view(grad.shape) * grad
                self.log_alpha.grad = grad.view(self.log_alpha.shape)
        else:
            alpha_loss = -(self.log_alpha * (log_prob + self.target_entropy)).mean(dim=-1)
            clear_grads(self.alpha_opt)
            total(alpha_loss).backward()
        adam_step(self.alpha_opt)
        return {"alpha_loss": alpha_loss.detach()}

    # -- reporting and checkpoints --------------------------------------------------
    #: The checkpointed (and ``--population``-fused) state, see
    #: :class:`integrations.common.agent.DeclaredState`: network -> its optimiser (None: a
    #: target), learned scalars -> theirs, the update counters.
    NETWORKS: ClassVar[dict[str, str | None]] = {"actor": "actor_opt", "critic": "critic_opt", "critic_target": None}
    SCALARS: ClassVar[dict[str, str | None]] = {"log_alpha": "alpha_opt"}
    COUNTERS: ClassVar[tuple[str, ...]] = ("updates",)

    def own_progress(self) -> dict[str, Any]:
        """The temperature (read only at log time)."""
        return {"alpha": float(self.alpha.item())}

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        """Steps (transitions observed at each fit's data snapshot) and weights of the fits."""
        return self.ace.fit_history()

    def close(self) -> None:
        self.ace.close()


class SACAgent(SACBase):
    """SAC with the two ACE plug-ins switchable (see the module docstring).

    Args:
        obs_dim: flat observation size.
        action_space: the environment's bounded ``Box`` action space.
        cfg: the run configuration.
        device: torch device of the networks.

    Online backbones built on SAC (``redq_ace.py``, ``bac_ace.py``) subclass it and change
    :attr:`VARIANTS`, the value hooks (:meth:`target_q`, :meth:`policy_q`,
    :meth:`critic_target_value`, :meth:`critic_loss`), the construction hooks or, where
    their update has other steps, :meth:`update`.
    """

    COUNTERS: ClassVar[tuple[str, ...]] = ("updates", "critic_updates", "polyak_updates")
    #: ``--population`` batches SAC (a subclass whose update uses state the tables do not
    #: declare says why it cannot here).
    POPULATION_UNSUPPORTED: ClassVar[str | None] = None

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: SACConfig, device: torch.device) -> None:
        super().__init__(obs_dim, action_space, cfg, device,
                         causal_sample_size=cfg.causal_sample_size, causal_interval=cfg.causal_interval)
        self.cfg: SACConfig = cfg
        self.critic_updates = 0  # every update's critic step; self.updates counts the policy's
        self.polyak_updates = 0
        self._policy_metrics: dict[str, Any] = {}  # the last policy update's, logged with critic-only updates
        # RND (sac-rnd, ace-rnd): the intrinsic reward model; train_agent wraps the replay buffer with it
        # (IntrinsicRewardBuffer: the bonus enters sampled batches only), its state is checkpointed here.
        self.rnd: RND | None = None
        if self.VARIANTS[cfg.algo].rnd:
            self.rnd = RND(obs_dim, hidden=cfg.rnd_hidden, features=cfg.rnd_features, lr=cfg.rnd_lr, device=device,
                           seed=cfg.seed + 7_919)

    def learning_rates(self) -> tuple[float, float, float]:
        """SAC uses ``--lr`` for actor, critics and temperature."""
        return self.cfg.lr, self.cfg.lr, self.cfg.lr

    def gradient_probes(self, batch: Batch) -> Probes:
        """SAC's probed steps and the critics' (toward the batch's rewards as a target)."""
        return super().gradient_probes(batch) | {
            "critic": (("ensemble MSE",), lambda: self.critic_step(batch, batch.rewards))}

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None:
        # ACE: every transition feeds D_c; a refit every causal_interval steps (slow estimators in the background).
        self.ace.observe(obs, action, reward)

    # -- learning -------------------------------------------------------------------
    def critic_loss(self, batch: Batch, q: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, Any]]:
        """``sum_j 0.5 * MSE(Q_j(s, a), y)`` for ``q = Q(s, a)`` ``(critics, B)`` and ``y``; and its
        metrics. In a population ``q`` is ``(P, critics, B)``, ``y`` ``(P, B)`` and the loss ``(P,)``."""
        critic_loss = 0.5 * ((q - target.unsqueeze(-2)) ** 2).mean(dim=-1).sum(dim=-1)
        return critic_loss, {"critic_loss": critic_loss.detach(), "q_mean": q.detach().mean(dim=(-2, -1))}

    def critic_step(self, batch: Batch, target: torch.Tensor) -> dict[str, Any]:
        """One Adam step of all critics on :meth:`critic_loss` toward the target ``y``
        (its gradient in closed form with :attr:`analytic`:
        :func:`integrations.common.analytic.critic_grads`)."""
        if self.closed("critic"):
            stack = self.stack("critic")
            with torch.no_grad():
                q, grads = self.forms.critic_grads(stack.spec, stack.params, analytic.CriticShape.of(self.critic),
                                                 batch.obs, batch.actions, target)
                analytic.apply_grads(stack.params, grads, self.critic_opt)
                return self.critic_loss(batch, q, target)[1]
        with self.amp():  # --precision bf16: the forward pass; q comes out float32
            q = self.critic(batch.obs, batch.actions)  # (critics, B)
        critic_loss, metrics = self.critic_loss(batch, q, target)
        clear_grads(self.critic_opt)
        total(critic_loss).backward()
        adam_step(self.critic_opt)
        return metrics

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One SAC update on a fresh minibatch (:meth:`learn`)."""
        return self.learn(buffer.sample(self.cfg.batch_size, self.device))

    def learn(self, batch: Batch) -> dict[str, Any]:
        """SAC's update on ``batch``, as stable-baselines3's ``SAC.train()``: target, critic
        step, then (on every ``policy_delay``-th update, the first included, as the authors'
        ``updates % target_update_interval == 0`` with a 0-based count) actor step, ACE reset,
        temperature, and Polyak every ``target_update_interval`` policy updates."""
        cfg = self.cfg
        target = self.critic_target_value(batch)
        metrics = self.critic_step(batch, target)
        self.critic_updates += 1
        if (self.critic_updates - 1) % cfg.policy_delay != 0:  # a critic-only update (policy delay)
            return metrics | self._policy_metrics
        log_prob, actor_metrics = self.actor_step(batch)
        policy_metrics = actor_metrics
        # ACE: right after the actor's step: measure its gradient dormancy (when due) and soft reset (Eq. 4).
        policy_metrics |= reset_metrics(self.ace.after_actor_backward())
        policy_metrics |= self.temperature_step(log_prob)
        if self.updates % cfg.target_update_interval == 0:
            soft_update(self.critic_target, self.critic, cfg.polyak)
            self.polyak_updates += 1
        if cfg.policy_delay > 1:
            self._policy_metrics = {k: v for k, v in policy_metrics.items() if not k.startswith("reset/")}
        return metrics | policy_metrics

    def own_progress(self) -> dict[str, Any]:
        return super().own_progress() | (self.rnd.progress() if self.rnd is not None else {})

    def extra_state(self) -> dict[str, Any]:
        return {"rnd": self.rnd.state_dict()} if self.rnd is not None else {}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        if self.rnd is not None:
            self.rnd.load_state_dict(state["rnd"])


def train(cfg: SACConfig) -> dict[str, Any]:
    """Train one run; returns the loop's summary (last evaluation, run directory, plots).

    Example (a few seconds)::

        from integrations.sac_ace import SACConfig, train
        train(SACConfig(env="Pendulum-v1", total_steps=2_000, learning_starts=500, hidden=64,
                        batch_size=64, causal_sample_size=500, causal_interval=500, out="runs/demo"))

    The authors' settings with a small network: ``SACConfig(preset="authors", hidden=64, ...)``
    (keywords given win over the preset).
    """
    return train_agent(SACAgent, cfg)


def build_run(agent_cls: Callable[..., SACAgent], cfg: SACConfig) -> tuple[SACAgent, gym.Env, gym.Env, Any]:
    """The agent, training and evaluation envs and replay buffer of one run of seed
    ``cfg.seed`` (the global generators seeded with it first, as the networks' init draws
    from them)."""
    agent, env, eval_env, replay = build_online_run(agent_cls, cfg)
    buffer: ReplayBuffer | IntrinsicRewardBuffer = replay
    if getattr(agent, "rnd", None) is not None:
        # RND: sampled batches get r + rnd_coef * r_int(s'); the buffer keeps (and ACE's causal model, fed in
        # agent.observe, sees) the environment's reward only.
        buffer = IntrinsicRewardBuffer(buffer, agent.rnd, cfg.rnd_coef)
    return agent, env, eval_env, buffer


def train_agent(agent_cls: Callable[..., SACAgent], cfg: SACConfig) -> dict[str, Any]:
    """Build the envs, ``agent_cls(obs_dim, action_space, cfg, device)`` and the buffer, then
    run the common loop; shared by every online SAC-based agent (SAC, REDQ, BAC).

    With ``cfg.population = P > 1``: ``P`` such runs of seeds ``seed .. seed + P - 1`` in
    one process, their networks batched (:func:`integrations.common.population.train_population`);
    the summary is member 0's with ``members`` (every member's).
    """
    # --precision auto resolved once, before any agent is built (said on stderr); fp64: every tensor in float64.
    # The agents get the concrete precision; the loop keeps cfg ("auto" in config.json, the choice in "resolved").
    with run_precision(cfg) as precision:
        if cfg.population > 1:
            from integrations.common.population import train_population_of

            return train_population_of(agent_cls, cfg, lambda mc: build_run(agent_cls, precision.apply(mc)),
                                       figures=plot_run)
        agent, env, eval_env, buffer = build_run(agent_cls, precision.apply(cfg))
        with closing(agent), closing(env), closing(eval_env):
            return run_off_policy(agent, env, eval_env, buffer, cfg, figures=plot_run) | {"agent": agent, "buffer": buffer}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(SACConfig, argv, description=__doc__.split("\n\n")[0])
    return report(cfg, train(cfg))


def report(cfg: SACConfig, summary: dict[str, Any]) -> dict[str, Any]:
    """Print the end-of-run lines of a script (last evaluation, where the files are); one
    block per member of a population."""
    for k, member in enumerate(summary.get("members", [])[1:], 1):
        print_summary(member, f"{cfg.algo} on {cfg.env}, seed {cfg.seed + k}")
    return print_summary(summary, f"{cfg.algo} on {cfg.env}" + (f", seed {cfg.seed}" if "members" in summary else ""))


if __name__ == "__main__":
    main()
