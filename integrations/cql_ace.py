"""ACE on CQL: conservative Q-learning for offline continuous control, with ACE's plug-ins.

One file, one agent, CleanRL style. ``--algo`` picks the variant from the same code:

============  ===========================================================================
``--algo``    what it is
============  ===========================================================================
``cql``       CQL(H) on a SAC backbone (Kumar et al. 2020, "Conservative Q-Learning for
              Offline Reinforcement Learning", Eq. 4 with the importance-sampled
              log-sum-exp of their Appendix F; hyperparameters of CORL, Tarasov et al. 2022)
``cql-ace``   the same, plus causality-aware entropy and the dormancy-guided soft reset
============  ===========================================================================

The conservative penalty of each critic ``Q_j`` on a batch of dataset transitions
``(s, a, r, s')`` is (CQL(H), importance sampled, ``N = --cql-n-actions``)::

    gap_j = mean_b [ T log sum_{k=1..3N} exp(x_k / T)  -  Q_j(s, a) ]
    x     = { Q_j(s, u_k) - log U(u_k) }                 u_k ~ Uniform(action box)
          + { Q_j(s, a_k) - log pi(a_k|s) }              a_k ~ pi(.|s)
          + { Q_j(s, a'_k) - log pi(a'_k|s') }           a'_k ~ pi(.|s')

and the critic loss is ``sum_j [ MSE(Q_j(s, a), y) + cql_alpha * gap_j ]`` with the target
``y = r + gamma (1 - terminal) min_j Qbar_j(s', a')`` (no entropy term unless
``--backup-entropy``). With ``--cql-lagrange`` the weight is ``alpha' * cql_alpha`` and
``alpha'`` is learned to keep ``gap_j`` near ``--cql-target-action-gap`` (Kumar et al.,
Eq. 30). As in the authors' and CORL's code, the policy samples drawn at ``s'`` are
evaluated by ``Q_j(s, .)``.

:class:`CQLAgent` is :class:`integrations.sac_ace.SACAgent` with CQL's changes (like
``redq_ace.py`` and ``bac_ace.py``): separate learning rates, orthogonal initialisation,
state normalisation, the penalty in the critic loss, no entropy in the backup by default,
and causal weights fitted on the dataset. The actor, temperature, ACE reset and target
updates are SAC's, unchanged.

Where ACE plugs into CQL (search for "ACE:" below and in ``sac_ace.py``):

1. Causal weights ``w`` of the action dimensions on the reward are fitted on the
   dataset's ``(s, a, r)`` with :class:`ace_plug.CausalWeights`, on ``N_c =
   --causal-sample-size`` transitions drawn at random. **Choice:** by default they are
   fitted once, before the first gradient step: the dataset does not change, so a refit
   only redraws the subset (``--causal-refit-every K`` refreshes them on a new random
   subset every ``K`` gradient steps, in a background worker for the slow estimators).
   States are the normalised ones the networks see.
2. ``causal_log_prob(per_dim_log_prob, w)`` replaces ``log pi(a|s)`` in the actor loss,
   the temperature loss, the soft target (only with ``--backup-entropy``) and the
   importance-sampling corrections ``- log pi(a_k|s)`` of the policy samples in the
   penalty (``--no-causal-importance-sampling`` keeps the plain density there).
3. :class:`ace_plug.DormancyGuidedReset` soft resets policy, critics and target critics
   by the policy's gradient dormancy every ``--reset-interval`` gradient steps (SAC's
   actor update, inherited).

Run ``python integrations/cql_ace.py --help`` for every flag. Datasets: a Minari id or a
D4RL-format file (see :mod:`integrations.common.datasets`; make one with
``integrations/make_dataset.py``).
"""

from __future__ import annotations

import math
import sys
from contextlib import closing
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar, Literal, NamedTuple, Sequence

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug import CausalWeights
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.config import flag, parse_config
from integrations.common.datasets import OfflineDataset, load_dataset
from integrations.common.loop import print_summary, resolve_device, seed_everything
from integrations.common.networks import EnsembleLinear, adam
from integrations.common.offline_loop import run_offline
from integrations.sac_ace import SACAgent, SACConfig

__all__ = ["CQLConfig", "CQLAgent", "CQLPenalty", "orthogonal_init_", "dataset_buffer", "train", "main", "ALGOS"]

ALGOS = ("cql", "cql-ace")


@dataclass
class CQLConfig(SACConfig):
    """CQL / CQL+ACE settings. Defaults: CORL's CQL for D4RL MuJoCo (Tarasov et al. 2022).

    The SAC flags it inherits (``--gamma``, ``--polyak``, ``--init-alpha``, the reset and
    dormancy flags, ...) mean what they mean in ``sac_ace.py``; those with no meaning offline
    say so in ``--help``.
    """

    env: str = flag("ace/halfcheetah/medium-v0", "dataset: a Minari dataset id or a D4RL-format .hdf5/.npz file")
    algo: Literal["cql", "cql-ace"] = flag("cql-ace", "variant: cql or cql-ace")
    out: str = flag("runs/cql_ace", "run directory: logs, checkpoints, plots")
    total_steps: int = flag(1_000_000, "gradient steps to train for", low=1)
    eval_every: int = flag(5_000, "evaluate every this many gradient steps", low=1)
    checkpoint_every: int = flag(50_000, "save a checkpoint every this many gradient steps", low=1)
    log_every: int = flag(1_000, "write training metrics every this many gradient steps", low=1)
    learning_starts: int = flag(0, "unused offline (there are no environment steps)", low=0)
    updates_per_step: int = flag(1, "unused offline (must be 1)", low=1, high=1, reason="it has no meaning offline")
    sparse: bool = flag(False, "unused offline (the dataset's rewards are what they are)")
    buffer_size: int = flag(1_000_000, "unused offline (the buffer holds the whole dataset)", low=1)
    lr: float = flag(3e-4, "unused by CQL (see --policy-lr, --critic-lr, --alpha-lr)", low=0.0, low_exclusive=True)
    causal_interval: int = flag(10_000, "unused offline (see --causal-refit-every)", low=1)
    hidden: int = flag(256, "hidden units per layer", low=1)
    layers: int = flag(3, "hidden layers of actor and critics (0: linear)", low=0)
    batch_size: int = flag(256, "minibatch size", low=1)
    target_update_interval: int = flag(1, "gradient steps between soft target updates", low=1)
    causal_sample_size: int = flag(10_000, "N_c: random dataset transitions the causal weights are fitted on", low=10)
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


def orthogonal_init_(module: nn.Module, hidden_gain: float = math.sqrt(2.0), output_gain: float = 1e-2) -> nn.Module:
    """CORL's initialisation: orthogonal weights (gain ``sqrt 2`` on hidden layers, ``0.01``
    on the output layer) and zero biases, for ``nn.Linear`` and each member of
    :class:`EnsembleLinear` (in place; returns ``module``).

    Example:
        >>> net = orthogonal_init_(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2)))
        >>> w = net[0].weight.detach()
        >>> torch.allclose(w.T @ w, 2.0 * torch.eye(3), atol=1e-5), float(net[2].bias.detach().abs().sum())
        (True, 0.0)
    """
    layers = [m for m in module.modules() if isinstance(m, (nn.Linear, EnsembleLinear))]
    with torch.no_grad():
        for i, layer in enumerate(layers):
            gain = output_gain if i == len(layers) - 1 else hidden_gain
            if isinstance(layer, EnsembleLinear):
                for j in range(layer.ensemble_size):  # stored (in, out): init the (out, in) matrix
                    w = torch.empty(layer.out_features, layer.in_features)
                    nn.init.orthogonal_(w, gain=gain)
                    layer.weight[j].copy_(w.T)
            else:
                nn.init.orthogonal_(layer.weight, gain=gain)
            layer.bias.zero_()
    return module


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


class CQLAgent(SACAgent):
    """CQL on a SAC backbone, with the ACE plug-ins for ``algo="cql-ace"``.

    :class:`~integrations.sac_ace.SACAgent` with CQL's changes: separate learning rates,
    orthogonal initialisation, normalised states, the conservative penalty in the critic
    loss (:meth:`critic_loss`), no entropy in the backup unless ``--backup-entropy``, and
    causal weights fitted on the dataset (:meth:`update`). The actor, temperature, ACE reset
    and target updates are SAC's.

    Args:
        obs_dim: flat observation size.
        action_space: bounded ``Box`` action space.
        cfg: the run configuration.
        device: torch device.
        obs_mean, obs_std: observation normalisation (applied in :meth:`act`; the
            buffer holds normalised observations).
        dataset_size: transitions in the dataset (caps the causal subset size).
    """

    VARIANTS: ClassVar[dict[str, tuple[bool, bool]]] = {"cql": (False, False), "cql-ace": (True, True)}

    def __init__(
        self,
        obs_dim: int,
        action_space: gym.spaces.Box,
        cfg: CQLConfig,
        device: torch.device,
        obs_mean: np.ndarray | None = None,
        obs_std: np.ndarray | None = None,
        dataset_size: int | None = None,
    ) -> None:
        if cfg.cql_n_actions < 1:
            raise ValueError(f"cql_n_actions must be >= 1, got {cfg.cql_n_actions}")
        self.dataset_size = dataset_size  # read by make_causal_weights during SAC's construction
        super().__init__(obs_dim, action_space, cfg, device)
        self.cfg: CQLConfig = cfg
        self.use_ace = self.use_causal
        self.log_alpha_prime = torch.zeros((), device=device, requires_grad=True)  # Lagrange multiplier, starts at 1
        self.alpha_prime_opt = adam([self.log_alpha_prime], cfg.critic_lr)
        mean = np.zeros(obs_dim, np.float32) if obs_mean is None else np.asarray(obs_mean, np.float32)
        std = np.ones(obs_dim, np.float32) if obs_std is None else np.asarray(obs_std, np.float32)
        self.obs_mean = torch.as_tensor(mean, device=device)
        self.obs_std = torch.as_tensor(std, device=device)
        self.weight_history: list[tuple[int, list[float]]] = []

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

    def make_causal_weights(self) -> CausalWeights:
        """ACE (1): causal weights fitted on ``N_c`` dataset transitions (at most the dataset), all 1 until then."""
        cfg = self.cfg
        n = cfg.causal_sample_size if self.dataset_size is None else min(cfg.causal_sample_size, self.dataset_size)
        return CausalWeights(self.action_dim, sample_size=n, interval=n, method=cfg.causal_method,
                             temperature=cfg.causal_temperature,
                             background=False if cfg.causal_sync else None)  # --causal-sync: fit in the foreground

    @property
    def alpha_prime(self) -> torch.Tensor:
        return self.log_alpha_prime.exp().clamp(0.0, 1e6)

    # -- acting -------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Action for a raw environment observation (normalised here as in training)."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).reshape(1, -1)
        o = (o - self.obs_mean) / self.obs_std
        return self.actor.sample(o, deterministic=deterministic).action[0].cpu().numpy()

    # -- ACE: causal weights from the dataset -------------------------------------------
    def _refresh_causal(self, buffer: ReplayBuffer) -> None:
        """ACE (1): fit once before the first update, then (optionally) on a schedule."""
        assert self.causal is not None
        first = self.updates == 0 and not self.weight_history
        due = self.cfg.causal_refit_every > 0 and self.updates > 0 and self.updates % self.cfg.causal_refit_every == 0
        if first or due:
            idx = buffer.rng.choice(len(buffer), size=self.causal.sample_size, replace=False)
            self.causal.add(buffer.obs[idx], buffer.actions[idx], buffer.rewards[idx])
        changed = self.causal.refit() if first else self.causal.maybe_refit()
        if changed:
            self.weights = torch.as_tensor(self.causal.weights, device=self.device)
            self.weight_history.append((self.updates, self.causal.weights.tolist()))

    def is_log_prob(self, per_dim_log_prob: torch.Tensor) -> torch.Tensor:
        """Log-density of the importance-sampling correction: weighted for cql-ace
        (unless ``--no-causal-importance-sampling``), the plain density otherwise."""
        if self.use_ace and self.cfg.causal_importance_sampling:
            return self.log_prob(per_dim_log_prob)  # ACE (2)
        return per_dim_log_prob.sum(-1)

    # -- CQL ------------------------------------------------------------------------------
    def _policy_samples(self, obs: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        b = obs.shape[0]
        sample = self.actor.sample(obs.repeat_interleave(n, dim=0))
        return sample.action.view(b, n, -1), self.is_log_prob(sample.log_prob).view(b, n)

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
            log_uniform = -torch.log(2.0 * scale).sum()  # density of Uniform(box) is prod 1 / (high - low)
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
            return super().critic_target_value(batch)  # ACE (2): the causal weighted log-prob
        q_next = self.target_q(batch.next_obs, self.actor.sample(batch.next_obs).action)
        return batch.rewards + self.cfg.gamma * (1.0 - batch.terminated) * q_next

    def critic_loss(self, batch: Batch, q: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, Any]]:
        """CQL: ``sum_j [MSE(Q_j(s, a), y) + cql_alpha * gap_j]`` (with ``--cql-lagrange`` the
        weight is ``alpha' * cql_alpha`` on ``gap_j - target gap``, and ``alpha'`` takes its step here)."""
        cfg = self.cfg
        td_loss = F.mse_loss(q, target.unsqueeze(0).expand_as(q), reduction="none").mean(dim=1).sum()
        pen = self.cql_penalty(batch, q)
        metrics: dict[str, Any] = {}
        if cfg.cql_lagrange:
            alpha_prime = self.alpha_prime
            cql_loss = (alpha_prime.detach() * cfg.cql_alpha * (pen.gap - cfg.cql_target_action_gap)).sum()
            alpha_prime_loss = -0.5 * (alpha_prime * cfg.cql_alpha * (pen.gap.detach() - cfg.cql_target_action_gap)).sum()
            self.alpha_prime_opt.zero_grad(set_to_none=True)
            alpha_prime_loss.backward()
            self.alpha_prime_opt.step()
            metrics["alpha_prime"] = alpha_prime.detach()
            metrics["alpha_prime_loss"] = alpha_prime_loss.detach()
        else:
            cql_loss = cfg.cql_alpha * pen.gap.sum()
        critic_loss = td_loss + cql_loss
        metrics.update({
            "critic_loss": critic_loss.detach(), "td_loss": td_loss.detach(), "cql_loss": cql_loss.detach(),
            "cql_gap": pen.gap.detach().mean(), "q_data": q.detach().mean(), "q_target": target.mean(),
        })
        return critic_loss, metrics

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One CQL gradient step: SAC's update (critics on :meth:`critic_loss`, actor, ACE reset,
        temperature, targets), after ACE (1) has fitted the weights on the dataset."""
        if self.causal is not None:
            self._refresh_causal(buffer)
        metrics = super().update(buffer)
        metrics.update({"alpha": self.alpha.detach(), "dormancy": self.last_dormancy})
        metrics.update({f"causal_weight_{i}": w for i, w in enumerate(self.weights.tolist())})
        return metrics

    # -- reporting and checkpoints ------------------------------------------------------
    def progress(self) -> dict[str, Any]:
        out = super().progress()
        if self.cfg.cql_lagrange:
            out["alpha'"] = float(self.alpha_prime.item())
        return out

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        """The fits by gradient step (the dataset fit is at step 0)."""
        return [s for s, _ in self.weight_history], [w for _, w in self.weight_history]

    def state_dict(self) -> dict[str, Any]:
        return super().state_dict() | {
            "log_alpha_prime": self.log_alpha_prime.detach().clone(), "alpha_prime_opt": self.alpha_prime_opt.state_dict(),
            "obs_mean": self.obs_mean.cpu(), "obs_std": self.obs_std.cpu(), "weight_history": list(self.weight_history),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha_prime.copy_(state["log_alpha_prime"])
        self.alpha_prime_opt.load_state_dict(state["alpha_prime_opt"])
        self.obs_mean = state["obs_mean"].to(self.device)
        self.obs_std = state["obs_std"].to(self.device)
        self.weight_history = [(int(s), list(w)) for s, w in state["weight_history"]]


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


def train(cfg: CQLConfig, dataset: OfflineDataset | None = None) -> dict[str, Any]:
    """Train one offline run; returns the loop's summary (last evaluation with normalised
    score, run directory, plots) and the agent.

    Args:
        cfg: the configuration (``cfg.env`` names the dataset unless ``dataset`` is given).
        dataset: an already loaded dataset.

    Example (seconds, on a dataset made by ``integrations/make_dataset.py``)::

        from integrations.cql_ace import CQLConfig, train
        train(CQLConfig(env="datasets/pendulum-random.hdf5", algo="cql-ace", total_steps=500,
                        eval_every=250, hidden=64, batch_size=64, out="runs/cql_demo"))
    """
    if cfg.updates_per_step != 1 or cfg.sparse:
        raise ValueError("--updates-per-step and --sparse have no meaning offline; leave them at 1 / off")
    seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    if dataset is None:
        dataset = load_dataset(cfg.env)
    if cfg.eval_env:
        dataset = replace(dataset, env_id=cfg.eval_env)
    eval_env = dataset.make_env(cfg.seed + 10_000)
    if cfg.normalize_states:
        obs_mean, obs_std = dataset.state_stats()
    else:
        obs_mean, obs_std = np.zeros(dataset.obs_dim, np.float32), np.ones(dataset.obs_dim, np.float32)
    buffer = dataset_buffer(dataset, obs_mean, obs_std, cfg.seed)
    agent = CQLAgent(dataset.obs_dim, _action_space(dataset, eval_env), cfg, device, obs_mean, obs_std, len(dataset))
    fingerprint = f"{dataset.name}:{len(dataset)}:{float(dataset.rewards.sum(dtype=np.float64)):.6f}"
    with closing(agent), closing(eval_env):
        summary = run_offline(agent, buffer, eval_env, cfg, normalized_score=lambda r: float(dataset.normalized_score(r)),
                              dataset_fingerprint=fingerprint)
        return summary | {"agent": agent, "dataset": dataset}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(CQLConfig, argv, description=__doc__.split("\n\n")[0])
    return print_summary(train(cfg), f"{cfg.algo} on {cfg.env}", unit="gradient step")


if __name__ == "__main__":
    main()
