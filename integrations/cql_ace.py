"""ACE on CQL: conservative Q-learning for offline continuous control, with ACE's plug-ins.

CQL(H) (Kumar et al. 2020, "Conservative Q-Learning for Offline Reinforcement Learning",
Eq. 4 with the importance-sampled log-sum-exp of their Appendix F; hyperparameters of
CORL, Tarasov et al. 2022) on SAC's actor and temperature (:class:`~integrations.sac_ace.SACBase`).
``--algo`` picks a row of :data:`VARIANTS`: ``cql``, or ``cql-ace`` with the causality-aware
entropy and the dormancy-guided soft reset.

The conservative penalty of each critic ``Q_j`` on a batch of dataset transitions
``(s, a, r, s')`` is (``N = --cql-n-actions``)::

    gap_j = mean_b [ T log sum_{k=1..3N} exp(x_k / T)  -  Q_j(s, a) ]
    x     = { Q_j(s, u_k) - log U(u_k) }                 u_k ~ Uniform(action box)
          + { Q_j(s, a_k) - log pi(a_k|s) }              a_k ~ pi(.|s)
          + { Q_j(s, a'_k) - log pi(a'_k|s') }           a'_k ~ pi(.|s')

and the critic loss is ``sum_j [ MSE(Q_j(s, a), y) + cql_alpha * gap_j ]`` with the target
``y = r + gamma (1 - terminal) min_j Qbar_j(s', a')`` (no entropy term unless
``--backup-entropy``). With ``--cql-lagrange`` the weight is ``alpha' * cql_alpha`` and
``alpha'`` is learned to keep ``gap_j`` near ``--cql-target-action-gap`` (Kumar et al.,
Eq. 30). :meth:`CQLAgent.update` is the whole gradient step, top to bottom.

ACE is one :class:`ace_plug.ACE` object, ``agent.ace``; search for ``# ACE:`` to find its
call sites: the causal weights are fitted on ``--causal-sample-size`` random dataset
transitions (normalised states, as the networks see them) before the first gradient step (``--causal-refit-every K``: again on a fresh
subset every ``K`` steps), the weighted log-prob replaces ``log pi`` in the actor loss, the
temperature loss, the soft target (with ``--backup-entropy``) and the penalty's
importance-sampling densities (unless ``--no-causal-importance-sampling``), and the soft
reset follows the actor's step every ``--reset-interval`` gradient steps.

Run ``python integrations/cql_ace.py --help`` for every flag. Datasets (``--env``): a Minari
id, a D4RL-format file (see :mod:`integrations.common.datasets`; make one with
``integrations/make_dataset.py``), or ``random:<env>``, random-action data of ``<env>`` made
here on first use and cached (:func:`~integrations.common.datasets.random_dataset`).

With no ``--env`` (``python integrations/cql_ace.py`` and nothing else) the run is a quick
start that needs only the ``[agents]`` extra: CQL+ACE on :data:`DEFAULT_DATASET`
(``random:HalfCheetah-v5``: 20,000 random-action transitions, made in seconds on first use)
with the smaller settings of :data:`QUICKSTART` (2,000 gradient steps of 64x2 networks, two
soft resets; 1-2 minutes on a busy 2-core CPU) for every flag not given; the run says so
when it starts and records them in ``config.json`` (``"quickstart"``, beside the dataset's
provenance under ``"dataset"``). Any ``--env`` gets the defaults of :class:`CQLConfig` (CORL's:
1,000,000 gradient steps of 3x256 networks).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations.analysis.plots import plot_run
from integrations.common import networks
from integrations.common.agent import Variant, reset_metrics, variants_help
from integrations.common.backends import Probes
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.config import explicit_fields, flag, parse_config
from integrations.common.datasets import (
    DEFAULT_DATASET,
    RANDOM_DATASET_STEPS,
    DatasetError,
    OfflineDataset,
    load_dataset,
)
from integrations.common.fast import adam_step, clear_grads
from integrations.common.loop import prepare_envs, print_summary, resolve_device, seed_everything
from integrations.common.networks import adam, soft_update
from integrations.common.offline_loop import run_offline
from integrations.common.precision import run_precision
from integrations.sac_ace import SACBase, SACBaseConfig

__all__ = [
    "CQLConfig", "CQLAgent", "CQLPenalty", "orthogonal_init_", "state_normalization", "dataset_buffer", "train", "main",
    "VARIANTS", "ALGOS", "QUICKSTART", "DEFAULT_DATASET", "cli_config",
]

#: ``--algo`` -> the ACE plug-ins it uses (the CLI choices come from it).
VARIANTS: dict[str, Variant] = {
    "cql": Variant(causal_entropy=False, soft_reset=False),
    "cql-ace": Variant(causal_entropy=True, soft_reset=True),
}
ALGOS: tuple[str, ...] = tuple(VARIANTS)


@dataclass
class CQLConfig(SACBaseConfig):
    """CQL / CQL+ACE settings. Defaults: CORL's CQL for D4RL MuJoCo (Tarasov et al. 2022).

    An offline run has no environment steps: no random start, updates per step, sparse
    reward, replay capacity or causal refit interval; steps count gradient steps. The
    SAC flags it shares (``--gamma``, ``--polyak``, ``--init-alpha``, the reset and
    dormancy flags, ...) mean what they mean in ``sac_ace.py``.
    """

    env: str = flag(DEFAULT_DATASET, "dataset: a Minari dataset id, a D4RL-format .hdf5/.npz file, or random:<env> "
                                     f"({RANDOM_DATASET_STEPS} random-action transitions of <env>, made here on first use "
                                     "and cached). Not given on the command line: the quick start (QUICKSTART settings "
                                     "for every flag not given)")
    algo: str = flag("cql-ace", variants_help(VARIANTS), choices=ALGOS)
    out: str = flag("runs/cql_ace", "run directory: logs, checkpoints, plots")
    total_steps: int = flag(1_000_000, "gradient steps to train for", low=1)
    eval_every: int = flag(5_000, "evaluate every this many gradient steps", low=1)
    checkpoint_every: int = flag(50_000, "save a checkpoint every this many gradient steps", low=1)
    log_every: int = flag(1_000, "write training metrics every this many gradient steps", low=1)
    hidden: int = flag(256, "hidden units per layer", low=1)
    layers: int = flag(3, "hidden layers of actor and critics (0: linear)", low=0)
    batch_size: int = flag(256, "minibatch size", low=1)
    target_update_interval: int = flag(1, "gradient steps between soft target updates", low=1)
    causal_sample_size: int = flag(10_000, "N_c: random dataset transitions the causal weights are fitted on "
                                   "(at most the dataset)", low=10)
    reset_interval: int = flag(200_000, "gradient steps between soft resets (cql-ace)", low=1)
    eval_env: str | None = flag(None, "environment to evaluate in (default: the dataset's own)")
    policy_lr: float = flag(3e-5, "actor learning rate (CORL 3e-5; Kumar et al. 1e-4)", low=0.0, low_exclusive=True)
    critic_lr: float = flag(3e-4, "critic learning rate", low=0.0, low_exclusive=True)
    alpha_lr: float | None = flag(None, "temperature learning rate (default: the policy's)", low=0.0, low_exclusive=True)
    backup_entropy: bool = flag(False, "subtract alpha * log pi(a'|s') in the critic target")
    cql_alpha: float = flag(10.0, "weight of the conservative penalty (5-10 in the references)", low=0.0)
    cql_n_actions: int = flag(10, "actions sampled per source (uniform, pi(s), pi(s')) in the log-sum-exp", low=1)
    cql_temp: float = flag(1.0, "temperature of the log-sum-exp", low=0.0, low_exclusive=True)
    cql_importance_sample: bool = flag(True, "importance-sampled log-sum-exp (CQL(H) of Kumar et al. App. F)")
    cql_lagrange: bool = flag(False, "learn the penalty weight to hit --cql-target-action-gap")
    cql_target_action_gap: float = flag(5.0, "target of the penalty's gap (only with --cql-lagrange)",
                                        unbounded="the Lagrangian's target gap: any finite number")
    orthogonal_init: bool = flag(True, "orthogonal initialisation (hidden gain sqrt 2, output gain 0.01)")
    normalize_states: bool = flag(True, "normalise observations by the dataset's mean and std + 1e-3")
    causal_refit_every: int = flag(0, "refit the causal weights on a fresh random subset every this many gradient steps (0: once)",
                                   low=0)
    causal_importance_sampling: bool = flag(True, "cql-ace: causal weights in the importance-sampling log-densities too")


#: What ``python integrations/cql_ace.py`` without ``--env`` sets, for each flag not given:
#: the defaults of :class:`CQLConfig` (CORL's, for D4RL-sized data) at a scale that finishes
#: in 1-2 minutes on a busy 2-core CPU (1 min 44 s measured under load average 8: 17-49
#: gradient steps/s at 64x2, batch 128, against ~1.4 at CORL's 3x256 / 256), with evaluations along the way, a causal fit on
#: 5,000 of the dataset's transitions and soft resets at gradient steps 1,000 and 2,000.
QUICKSTART: dict[str, Any] = {
    "total_steps": 2_000, "hidden": 64, "layers": 2, "batch_size": 128, "eval_every": 500, "eval_episodes": 2,
    "log_every": 100, "checkpoint_every": 1_000, "causal_sample_size": 5_000, "reset_interval": 1_000,
    "reset_start": 1_000,
}


def cli_config(argv: Sequence[str] | None = None) -> tuple[CQLConfig, dict[str, Any]]:
    """The command line's config and the :data:`QUICKSTART` values it filled in: with no
    ``--env`` given, every :data:`QUICKSTART` field not given on the command line takes the
    quick-start value (``{}`` when ``--env`` is given: :class:`CQLConfig`'s defaults).

    Example:
        >>> cfg, filled = cli_config(["--total-steps", "300"])
        >>> cfg.env, cfg.total_steps, cfg.hidden, "total_steps" in filled
        ('random:HalfCheetah-v5', 300, 64, False)
        >>> cli_config(["--env", "data.npz"])[0].total_steps, cli_config(["--env", "data.npz"])[1]
        (1000000, {})
    """
    cfg = parse_config(CQLConfig, argv, description=__doc__.split("\n\n")[0])
    given = explicit_fields(cfg)
    if "env" in given:
        return cfg, {}
    filled = {k: v for k, v in QUICKSTART.items() if k not in given}
    return replace(cfg, **filled), filled


def orthogonal_init_(module: nn.Module, hidden_gain: float = math.sqrt(2.0), output_gain: float = 1e-2) -> nn.Module:
    """CORL's initialisation: :func:`integrations.common.networks.orthogonal_init_` with gain
    ``sqrt 2`` on hidden layers and ``0.01`` on the output layer, zero biases (in place;
    returns ``module``).

    Example:
        >>> net = orthogonal_init_(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2)))
        >>> w = net[0].weight.detach()
        >>> torch.allclose(w.T @ w, 2.0 * torch.eye(3), atol=1e-5), float(net[2].bias.detach().abs().sum())
        (True, 0.0)
    """
    return networks.orthogonal_init_(module, hidden_gain=hidden_gain, output_gain=output_gain)


def state_normalization(dataset: OfflineDataset, normalize: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """float32 ``(mean, std)`` the observations are normalised by: the dataset's ``(mean,
    std + 1e-3)`` (CORL), or ``(0, 1)`` with ``normalize=False``."""
    if normalize:
        mean, std = dataset.state_stats()
    else:
        mean, std = np.zeros(dataset.obs_dim), np.ones(dataset.obs_dim)
    return np.asarray(mean, np.float32), np.asarray(std, np.float32)


class CQLPenalty(NamedTuple):
    """The conservative penalty of both critics and what it was computed from.

    Attributes:
        gap: ``(2,)``, ``mean_b [logsumexp - Q_j(s, a)]`` per critic.
        logsumexp: ``(2, B)``, the soft maximum over the sampled actions.
        random_actions, current_actions, next_actions: ``(B, N, A)`` samples (detached).
        current_log_prob, next_log_prob: ``(B, N)`` log-densities used in the correction.
    """

    gap: torch.Tensor
    logsumexp: torch.Tensor
    random_actions: torch.Tensor
    current_actions: torch.Tensor
    next_actions: torch.Tensor
    current_log_prob: torch.Tensor
    next_log_prob: torch.Tensor


class CQLAgent(SACBase):
    """CQL on SAC's actor and temperature, with the ACE plug-ins for ``algo="cql-ace"``.

    From :class:`~integrations.sac_ace.SACBase` it keeps the networks, the actor and
    temperature steps and the ACE object; CQL adds separate learning rates, orthogonal
    initialisation, normalised states, the conservative penalty and its Lagrange multiplier,
    a backup without entropy unless ``--backup-entropy``, and causal weights fitted on the
    dataset (:meth:`fit_causal_weights`).

    Args:
        dataset: the offline dataset: its observation size, its state statistics (with
            ``--normalize-states``) and its size, which caps the causal subset.
        action_space: bounded ``Box`` action space.
        cfg: the run configuration.
        device: torch device.

    Attributes:
        obs_mean, obs_std: the observation normalisation (applied in :meth:`act`; the
            buffer of :func:`dataset_buffer` holds normalised observations).
    """

    VARIANTS: ClassVar[dict[str, Variant]] = VARIANTS

    def __init__(self, dataset: OfflineDataset, action_space: gym.spaces.Box, cfg: CQLConfig,
                 device: torch.device) -> None:
        if not isinstance(dataset, OfflineDataset):
            raise TypeError(f"CQLAgent needs an OfflineDataset, got {type(dataset).__name__}")
        if isinstance(action_space, gym.spaces.Box) and int(np.prod(action_space.shape)) != dataset.action_dim:
            raise ValueError(f"the action space has {action_space.shape} actions, the dataset {dataset.action_dim}")
        n = min(cfg.causal_sample_size, len(dataset))  # the causal fit's random subset of the dataset
        super().__init__(dataset.obs_dim, action_space, cfg, device, causal_sample_size=n, causal_interval=n)
        self.cfg: CQLConfig = cfg
        self.log_alpha_prime = torch.zeros((), device=device, requires_grad=True)  # Lagrange multiplier, starts at 1
        self.alpha_prime_opt = adam([self.log_alpha_prime], cfg.critic_lr)
        mean, std = state_normalization(dataset, cfg.normalize_states)
        self.obs_mean = torch.as_tensor(mean, device=device)
        self.obs_std = torch.as_tensor(std, device=device)

    # -- construction: CQL's settings in SAC's hooks --------------------------------------
    def init_networks(self) -> None:
        """CORL's orthogonal initialisation of actor and critics (``--orthogonal-init``)."""
        if self.cfg.orthogonal_init:
            orthogonal_init_(self.actor)
            orthogonal_init_(self.critic)

    def learning_rates(self) -> tuple[float, float, float]:
        """``--policy-lr``, ``--critic-lr`` and ``--alpha-lr`` (default: the policy's)."""
        cfg = self.cfg
        return cfg.policy_lr, cfg.critic_lr, cfg.alpha_lr or cfg.policy_lr

    def gradient_probes(self, batch: Batch) -> Probes:
        """SAC's actor and temperature steps (and its soft target with ``--backup-entropy``) may
        take the closed forms; CQL's critic step and acting do not."""
        probes = super().gradient_probes(batch)
        probes["act"] = "CQL acts through the actor module, on normalised observations"
        probes["critic"] = "CQL's conservative penalty has no closed form"
        if not self.cfg.backup_entropy:
            probes["target"] = "the target without the entropy term (no --backup-entropy) has no closed form"
        return probes

    @property
    def alpha_prime(self) -> torch.Tensor:
        return self.log_alpha_prime.exp().clamp(0.0, 1e6)

    # -- acting -------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Action for a raw environment observation (normalised here as in training)."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).to(torch.get_default_dtype()).reshape(1, -1)
        o = (o - self.obs_mean) / self.obs_std
        return self.actor.sample(o, deterministic=deterministic).action[0].cpu().numpy()

    # -- ACE: causal weights from the dataset -------------------------------------------
    def fit_causal_weights(self, buffer: ReplayBuffer) -> None:
        """Fit ``w`` on a random subset of the dataset before the first gradient step (in the
        foreground, whatever the estimator); with ``--causal-refit-every K`` again on a fresh
        subset every ``K`` steps; at other steps collect a background fit that finished."""
        tracker = self.ace.causal_tracker
        if tracker is None:
            return
        every = self.cfg.causal_refit_every
        if self.updates == 0 or (every > 0 and self.updates % every == 0):
            idx = buffer.rng.choice(len(buffer), size=tracker.sample_size, replace=False)
            subset = buffer.obs[idx], buffer.actions[idx], buffer.rewards[idx]
            if self.updates == 0:
                self.ace.fit_on(*subset)  # ACE: the first fit, ready before the first gradient step
            else:
                self.ace.observe(*subset)  # ACE: a refit on a fresh subset
        else:
            self.ace.maybe_refit()  # ACE: collect a background fit

    def proposal_log_prob(self, per_dim_log_prob: torch.Tensor) -> torch.Tensor:
        """``log pi(a_k|s)`` of the policy's samples in the importance-sampled log-sum-exp (the
        proposal density of the correction): causally weighted for cql-ace (unless
        ``--no-causal-importance-sampling``), the plain summed log-density otherwise."""
        if self.ace.causal_tracker is not None and self.cfg.causal_importance_sampling:
            return self.ace.log_prob(per_dim_log_prob)  # ACE: the weighted log-prob in the penalty's correction
        return per_dim_log_prob.sum(-1)

    # -- CQL ------------------------------------------------------------------------------
    def log_uniform_density(self) -> torch.Tensor:
        """``log prod_i 1 / (high_i - low_i)``: the log-density of a uniform action in the box
        (a constant of the action space, computed once)."""
        if getattr(self, "_log_uniform", None) is None:
            self._log_uniform = -torch.log(2.0 * self.actor.action_scale).sum()
        return self._log_uniform

    def _policy_samples(self, obs: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        b = obs.shape[0]
        sample = self.actor.sample(obs.repeat_interleave(n, dim=0))
        return sample.action.view(b, n, -1), self.proposal_log_prob(sample.log_prob).view(b, n)

    def _q_many(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``Q_j(s_b, a_bk)`` for actions ``(B, N, A)`` -> ``(critics, B, N)``."""
        b, n, a = actions.shape
        return self.critic(obs.repeat_interleave(n, dim=0), actions.reshape(b * n, a)).view(-1, b, n)

    def cql_penalty(self, batch: Batch, q_data: torch.Tensor) -> CQLPenalty:
        """The CQL(H) gap of every critic on ``batch`` (see the module docstring).

        Args:
            batch: normalised-observation transitions.
            q_data: ``(critics, B)`` critic values on the dataset actions (gradients flow).
        """
        cfg = self.cfg
        b, n = batch.obs.shape[0], cfg.cql_n_actions
        scale, bias = self.actor.action_scale, self.actor.action_bias
        random_actions = bias + scale * (2.0 * torch.rand(b, n, self.action_dim, device=self.device) - 1.0)
        with torch.no_grad():
            current_actions, current_lp = self._policy_samples(batch.obs, n)
            next_actions, next_lp = self._policy_samples(batch.next_obs, n)
        q_rand = self._q_many(batch.obs, random_actions)
        q_current = self._q_many(batch.obs, current_actions)
        q_next = self._q_many(batch.obs, next_actions)  # pi(.|s') samples scored at s, as in the references
        if cfg.cql_importance_sample:
            log_uniform = self.log_uniform_density()
            cat = torch.cat([q_rand - log_uniform, q_next - next_lp, q_current - current_lp], dim=2)
        else:
            cat = torch.cat([q_rand, q_data.unsqueeze(2), q_next, q_current], dim=2)
        lse = torch.logsumexp(cat / cfg.cql_temp, dim=2) * cfg.cql_temp
        gap = (lse - q_data).mean(dim=1)
        return CQLPenalty(gap, lse, random_actions, current_actions, next_actions, current_lp, next_lp)

    @torch.no_grad()
    def critic_target_value(self, batch: Batch) -> torch.Tensor:
        """``y = r + gamma (1 - terminal) min_j Qbar_j(s', a')``; SAC's soft target (``- alpha
        logp_w(a'|s')``) only with ``--backup-entropy``."""
        if self.cfg.backup_entropy:
            return super().critic_target_value(batch)  # ACE: SAC's soft target, with the causal weighted log-prob
        with self.amp():  # --precision bf16: the forward passes (their outputs are float32)
            q_next = self.target_q(batch.next_obs, self.actor.sample(batch.next_obs).action)
        return batch.rewards + self.cfg.gamma * (1.0 - batch.terminated) * q_next

    def critic_loss(self, q: torch.Tensor, target: torch.Tensor, penalty: CQLPenalty,
                    alpha_prime: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, Any]]:
        """``sum_j [MSE(Q_j(s, a), y) + cql_alpha * gap_j]`` for ``q = Q(s, a)`` ``(critics, B)``;
        with the multiplier ``alpha_prime`` (``--cql-lagrange``, detached) the penalty is
        ``alpha' * cql_alpha * (gap_j - target gap)``. Returns the loss and its metrics."""
        cfg = self.cfg
        td_loss = F.mse_loss(q, target.unsqueeze(0).expand_as(q), reduction="none").mean(dim=1).sum()
        if alpha_prime is None:
            cql_loss = cfg.cql_alpha * penalty.gap.sum()
        else:
            cql_loss = (alpha_prime * cfg.cql_alpha * (penalty.gap - cfg.cql_target_action_gap)).sum()
        critic_loss = td_loss + cql_loss
        return critic_loss, {
            "critic_loss": critic_loss.detach(), "td_loss": td_loss.detach(), "cql_loss": cql_loss.detach(),
            "cql_gap": penalty.gap.detach().mean(), "q_data": q.detach().mean(), "q_target": target.mean(),
        }

    def lagrange_step(self, alpha_prime: torch.Tensor, gap: torch.Tensor) -> dict[str, Any]:
        """One Adam step of ``log alpha'`` on ``-0.5 * sum_j alpha' * cql_alpha * (gap_j - target gap)``
        (Kumar et al. 2020, Eq. 30): ``alpha'`` grows while the gap exceeds its target.

        Args:
            alpha_prime: :attr:`alpha_prime` as the critic loss used it (with its graph).
            gap: the penalty's ``(critics,)`` gaps, detached.
        """
        cfg = self.cfg
        alpha_prime_loss = -0.5 * (alpha_prime * cfg.cql_alpha * (gap - cfg.cql_target_action_gap)).sum()
        clear_grads(self.alpha_prime_opt)
        alpha_prime_loss.backward()
        adam_step(self.alpha_prime_opt)
        return {"alpha_prime": alpha_prime.detach(), "alpha_prime_loss": alpha_prime_loss.detach()}

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One CQL gradient step: ACE's fit on the dataset (when due), target, critic loss with the
        conservative penalty, Lagrange multiplier, critic step, actor step, ACE reset,
        temperature, Polyak."""
        cfg = self.cfg
        self.fit_causal_weights(buffer)
        batch = buffer.sample(cfg.batch_size, self.device)
        target = self.critic_target_value(batch)
        with self.amp():  # --precision bf16: the forward passes; q and the penalty come out float32
            q = self.critic(batch.obs, batch.actions)  # (critics, B)
            penalty = self.cql_penalty(batch, q)
        alpha_prime = self.alpha_prime if cfg.cql_lagrange else None
        critic_loss, metrics = self.critic_loss(q, target, penalty, None if alpha_prime is None else alpha_prime.detach())
        if alpha_prime is not None:
            metrics |= self.lagrange_step(alpha_prime, penalty.gap.detach())
        clear_grads(self.critic_opt)
        critic_loss.backward()
        adam_step(self.critic_opt)
        log_prob, actor_metrics = self.actor_step(batch)
        metrics |= actor_metrics
        # ACE: right after the actor's step: measure its gradient dormancy (when due) and soft reset (Eq. 4).
        metrics |= reset_metrics(self.ace.after_actor_backward())
        metrics |= self.temperature_step(log_prob)
        if self.updates % cfg.target_update_interval == 0:
            soft_update(self.critic_target, self.critic, cfg.polyak)
        # the offline loop logs these metrics only (no progress()): alpha, dormancy and weights go with them
        metrics |= {"alpha": self.alpha.detach(), "dormancy": self.ace.dormancy}
        metrics |= {f"causal_weight_{i}": w for i, w in enumerate(self.ace.weights)}
        return metrics

    # -- reporting and checkpoints ------------------------------------------------------
    def own_progress(self) -> dict[str, Any]:
        out = super().own_progress()
        if self.cfg.cql_lagrange:
            out["alpha'"] = float(self.alpha_prime.item())
        return out

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        """The fits by the gradient step of their data (the first fit is at step 0)."""
        tracker = self.ace.causal_tracker
        if tracker is None:
            return [], []
        fits = self.ace.history["fits"]
        # fit k (k = 1, 2, ...) was on the k-th subset: drawn at step 0, then every causal_refit_every steps
        steps = [(h.step // tracker.sample_size - 1) * self.cfg.causal_refit_every for h in fits]
        return steps, [np.asarray(h.weights).tolist() for h in fits]

    SCALARS: ClassVar[dict[str, str | None]] = {**SACBase.SCALARS, "log_alpha_prime": "alpha_prime_opt"}
    POPULATION_UNSUPPORTED: ClassVar[str | None] = "an offline agent: its runs are separate processes"

    def extra_state(self) -> dict[str, Any]:
        return {"obs_mean": self.obs_mean.cpu(), "obs_std": self.obs_std.cpu()}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.obs_mean = state["obs_mean"].to(self.device)
        self.obs_std = state["obs_std"].to(self.device)


def dataset_buffer(dataset: OfflineDataset, obs_mean: np.ndarray, obs_std: np.ndarray, seed: int) -> ReplayBuffer:
    """The dataset in a :class:`ReplayBuffer` (normalised observations, terminals as
    ``terminated``, timeouts as ``truncated``)."""
    buffer = ReplayBuffer(dataset.obs_dim, dataset.action_dim, len(dataset), seed=seed)
    buffer.add(
        (dataset.observations - obs_mean) / obs_std, dataset.actions, dataset.rewards,
        (dataset.next_observations - obs_mean) / obs_std, dataset.terminals, dataset.timeouts,
    )
    return buffer


def _action_space(dataset: OfflineDataset, env: gym.Env | None) -> gym.spaces.Box:
    if env is not None:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError(f"CQL needs a continuous Box action space, got {env.action_space}")
        if int(np.prod(env.action_space.shape)) != dataset.action_dim:
            raise ValueError(f"the environment has {env.action_space.shape} actions, the dataset {dataset.action_dim}")
        return env.action_space
    low = dataset.action_low if dataset.action_low is not None else -np.ones(dataset.action_dim, np.float32)
    high = dataset.action_high if dataset.action_high is not None else np.ones(dataset.action_dim, np.float32)
    return gym.spaces.Box(low, high, dtype=np.float32)


def _say(line: str) -> None:
    print(line, file=sys.stderr)


def train(cfg: CQLConfig, dataset: OfflineDataset | None = None, quickstart: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Train one offline run; returns the loop's summary (last evaluation with normalised
    score, run directory, plots, end-of-run notes) and the agent.

    The run's ``config.json`` holds the config's fields, the dataset's
    :meth:`~integrations.common.datasets.OfflineDataset.record` (name, size, environment,
    provenance: for ``random:<env>`` its recipe, cache file and whether it was made now) under
    ``"dataset"``, and ``quickstart`` under ``"quickstart"`` when given.

    Args:
        cfg: the configuration (``cfg.env`` names the dataset unless ``dataset`` is given).
        dataset: an already loaded dataset.
        quickstart: the :data:`QUICKSTART` values :func:`cli_config` filled in (recorded).

    Example (seconds, on a dataset made by ``integrations/make_dataset.py``)::

        from integrations.cql_ace import CQLConfig, train
        train(CQLConfig(env="datasets/pendulum-random.hdf5", algo="cql-ace", total_steps=500,
                        eval_every=250, hidden=64, batch_size=64, out="runs/cql_demo"))
    """
    # --precision auto resolved once, before the agent is built (said on stderr); fp64: every tensor in float64.
    # The agent gets the concrete precision; the loop keeps cfg ("auto" in config.json, the choice in "resolved").
    with run_precision(cfg) as precision:
        prepare_envs(cfg)  # --gym-packages imported (checked against config.json on --resume)
        seed_everything(cfg.seed)
        device = resolve_device(cfg.device)
        if dataset is None:
            dataset = load_dataset(cfg.env, say=_say)
        if cfg.eval_env:
            dataset = replace(dataset, env_id=cfg.eval_env)
        record = dataset.record()
        _say(f"dataset {dataset.name}: {record['transitions']} transitions, {record['episodes']} episodes (mean return "
             f"{record['mean_return']:.1f}), evaluated in {record['env']}")
        eval_env = dataset.make_env(cfg.seed + 10_000)
        agent = CQLAgent(dataset, _action_space(dataset, eval_env), precision.apply(cfg), device)
        buffer = dataset_buffer(dataset, agent.obs_mean.cpu().numpy(), agent.obs_std.cpu().numpy(), cfg.seed)
        fingerprint = f"{dataset.name}:{len(dataset)}:{float(dataset.rewards.sum(dtype=np.float64)):.6f}"
        with closing(agent), closing(eval_env):
            extra = {"dataset": record | {"fingerprint": fingerprint}}
            if quickstart:
                extra["quickstart"] = dict(quickstart)
            summary = run_offline(agent, buffer, eval_env, cfg, normalized_score=lambda r: float(dataset.normalized_score(r)),
                                  dataset_fingerprint=fingerprint, record=extra, figures=plot_run)
            return summary | {"agent": agent, "dataset": dataset}


def _quickstart_line(cfg: CQLConfig, filled: Mapping[str, Any]) -> str:
    flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in filled.items())
    return (f"no --env given: the quick start, {cfg.algo} on {cfg.env} (random-action data made here on first use, "
            f"then cached), with {flags} (1-2 minutes on a busy 2-core CPU; flags you give win). Any --env gets "
            f"CQLConfig's defaults instead (CORL's: 1,000,000 gradient steps of 3x256 networks, batch 256)")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The command line (:func:`cli_config`, then :func:`train`). A dataset that cannot be
    loaded (no such file or Minari id, a missing ``[offline]`` extra, bad data) ends the
    command with one line saying why and what to do (exit status 1)."""
    cfg, filled = cli_config(argv)
    if filled:
        _say(_quickstart_line(cfg, filled))
    prepare_envs(cfg)  # --gym-packages before the dataset's env is made (train() repeats it idempotently)
    try:
        dataset = load_dataset(cfg.env, say=_say)
    except (ImportError, FileNotFoundError, DatasetError) as exc:
        sys.exit(f"cql_ace.py: error: {exc}")
    return print_summary(train(cfg, dataset, quickstart=filled), f"{cfg.algo} on {cfg.env}", unit="gradient step")


if __name__ == "__main__":
    main()
