"""ACE on SAC: the reference agent of the paper (Algorithm 1) and its ablations.

One file, one agent, CleanRL style. ``--algo`` picks the variant, all from the same code
so comparisons are fair:

=============  ========================  ==============================
``--algo``     causality-aware entropy   dormancy-guided soft reset
=============  ========================  ==============================
``ace``        yes                       yes
``causal-sac`` yes                       no
``sac-reset``  no                        yes
``sac``        no                        no
=============  ========================  ==============================

Where ACE plugs into SAC (search for "ACE:" below):

1. ``observe``: every transition feeds an :class:`ace_plug.CausalWeights` (D_c); every
   ``causal_interval`` steps it refits ``B_{a->r|s}`` and the weights ``w``.
2. ``update``: ``causal_log_prob(per_dim_log_prob, w)`` replaces ``log pi(a|s)`` in the
   critic's soft target (the operator T_c, Eq. 3), the actor loss and the temperature loss
   (the target entropy stays ``-dim A``).
3. ``update``: right after the actor's backward pass, :class:`ace_plug.DormancyGuidedReset`
   measures the policy's gradient dormancy and, every ``reset_interval`` updates, soft
   resets policy, critics and target critics by it (Eq. 4).

Run ``python integrations/sac_ace.py --help`` for every flag.
"""

from __future__ import annotations

import copy
import math
import sys
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Literal, Sequence

import gymnasium as gym
import numpy as np
import torch

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug import CausalWeights, DormancyGuidedReset, causal_log_prob, gradient_dormancy
from ace_plug.dormancy import ResetGroup
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.config import flag, parse_config
from integrations.common.envs import make_env
from integrations.common.loop import CommonConfig, print_summary, resolve_device, run_off_policy, seed_everything
from integrations.common.networks import EnsembleCritic, SquashedGaussianActor, adam, frozen, soft_update

__all__ = ["SACConfig", "SACAgent", "train", "train_agent", "report", "main", "ALGOS"]

ALGOS = ("ace", "causal-sac", "sac-reset", "sac")


@dataclass
class SACConfig(CommonConfig):
    """ACE / SAC settings. Defaults: the paper's hyperparameter table (Appendix D)."""

    algo: Literal["ace", "causal-sac", "sac-reset", "sac"] = flag("ace", "variant: ace, causal-sac, sac-reset, sac")
    out: str = flag("runs/sac_ace", "run directory: logs, checkpoints, plots")
    hidden: int = flag(512, "hidden units per layer (paper: 512; the authors' code: 1024)", low=1)
    layers: int = flag(2, "hidden layers of actor and critics (0: linear)", low=0)
    critic_activation: str = flag("relu", "critic activation(s), comma separated per layer, e.g. elu,relu")
    critics: int = flag(2, "Q-networks in the critic ensemble (SAC: 2, clipped double Q)", low=1)
    batch_size: int = flag(512, "minibatch size (sampled with replacement: may exceed the buffer's fill)", low=1)
    buffer_size: int = flag(1_000_000, "replay buffer capacity", low=1)
    gamma: float = flag(0.99, "discount factor", low=0.0, high=1.0)
    polyak: float = flag(0.005, "soft target update factor (1: hard copy)", low=0.0, high=1.0, low_exclusive=True)
    lr: float = flag(3e-4, "learning rate of actor, critics and temperature", low=0.0, low_exclusive=True)
    target_update_interval: int = flag(2, "updates between soft target updates", low=1)
    init_alpha: float = flag(1.0, "initial entropy temperature (learned as its log)", low=0.0, low_exclusive=True)
    autotune_alpha: bool = flag(True, "learn the temperature toward target entropy -dim A")
    causal_sample_size: int = flag(10_000, "N_c: transitions in the local buffer D_c (a fit needs max(10, 2 x variables))", low=10)
    causal_interval: int = flag(10_000, "I: environment steps between causal refits", low=1)
    causal_temperature: float = flag(1.0, "softmax temperature of the causal weights", low=0.0, low_exclusive=True)
    reset_interval: int = flag(200_000, "updates between soft resets (authors' code: 100,000)", low=1)
    reset_start: int = flag(5_000, "no reset before this many updates", low=0)
    dormancy_tau: float = flag(0.025, "gradient dormancy threshold tau (authors' code: 0.05)", low=0.0)
    eta_max: float = flag(0.8, "maximum reset factor", low=0.0, high=1.0)
    eta_min: float = flag(0.0, "minimum reset factor (authors' code: 0.1)", low=0.0, high=1.0, at_most="eta_max")


class SACAgent:
    """SAC with the two ACE plug-ins switchable (see the module docstring).

    Args:
        obs_dim: flat observation size.
        action_space: the environment's bounded ``Box`` action space.
        cfg: the run configuration.
        device: torch device of the networks.

    Backbones built on SAC (``redq_ace.py``, ``bac_ace.py``, ``cql_ace.py``) subclass it and
    override :attr:`VARIANTS`, :meth:`target_q`, :meth:`policy_q`, :meth:`critic_target_value`,
    :meth:`critic_loss`, :meth:`update_critic` or :meth:`update`, and the construction hooks
    :meth:`init_networks`, :meth:`learning_rates` and :meth:`make_causal_weights`; the ACE
    lines stay here, once.
    """

    #: ``--algo`` name -> (causality-aware entropy, dormancy-guided reset).
    VARIANTS: ClassVar[dict[str, tuple[bool, bool]]] = {
        "ace": (True, True), "causal-sac": (True, False), "sac-reset": (False, True), "sac": (False, False),
    }

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: SACConfig, device: torch.device) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"{type(self).__name__} needs a continuous Box action space, got {action_space}")
        if cfg.algo not in self.VARIANTS:
            raise ValueError(f"unknown algo {cfg.algo!r}; choose one of {tuple(self.VARIANTS)}")
        if cfg.critics < 1:
            raise ValueError(f"critics must be >= 1, got {cfg.critics}")
        self.cfg, self.device = cfg, device
        action_dim = int(np.prod(action_space.shape))
        self.action_dim = action_dim
        hidden = (cfg.hidden,) * cfg.layers
        acts = cfg.critic_activation.split(",")
        critic_act: str | Sequence[str] = acts[0] if len(acts) == 1 else acts
        self.actor = SquashedGaussianActor(obs_dim, action_dim, action_space.low, action_space.high, hidden).to(device)
        self.critic = EnsembleCritic(obs_dim, action_dim, cfg.critics, hidden, critic_act).to(device)
        self.init_networks()
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        actor_lr, critic_lr, alpha_lr = self.learning_rates()
        self.actor_opt = adam(self.actor.parameters(), actor_lr)
        self.critic_opt = adam(self.critic.parameters(), critic_lr)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), device=device, requires_grad=True)
        self.alpha_opt = adam([self.log_alpha], alpha_lr)
        self.target_entropy = -float(action_dim)
        self.updates = 0
        self.last_dormancy = math.nan

        self.use_causal, self.use_reset = self.VARIANTS[cfg.algo]
        # ACE (1): the causal weights of the action dimensions, all 1 until the first fit.
        self.causal: CausalWeights | None = self.make_causal_weights() if self.use_causal else None
        self.weights = torch.ones(action_dim, device=device)
        # ACE (3): soft reset of policy, critics and target critics guided by the policy's gradient dormancy.
        self.reset: DormancyGuidedReset | None = None
        if self.use_reset:
            self.reset = DormancyGuidedReset(
                self.actor, self.actor_opt, others=[ResetGroup(self.critic, self.critic_opt, [self.critic_target])],
                interval=cfg.reset_interval, start=cfg.reset_start, tau=cfg.dormancy_tau,
                eta_max=cfg.eta_max, eta_min=cfg.eta_min, generator=cfg.seed,
            )

    # -- construction hooks (defaults: SAC's) ---------------------------------------
    def init_networks(self) -> None:
        """Called on the new actor and critics, before the target copy; SAC keeps PyTorch's init."""

    def learning_rates(self) -> tuple[float, float, float]:
        """Adam learning rates of (actor, critics, temperature); SAC uses ``--lr`` for all three."""
        return self.cfg.lr, self.cfg.lr, self.cfg.lr

    def make_causal_weights(self) -> CausalWeights:
        """ACE (1): the estimator of ``w``, refit every ``causal_interval`` steps on the last ``N_c`` transitions."""
        cfg = self.cfg
        return CausalWeights(
            self.action_dim, sample_size=cfg.causal_sample_size, interval=cfg.causal_interval,
            method=cfg.causal_method, temperature=cfg.causal_temperature,
            background=False if cfg.causal_sync else None,  # --causal-sync: fit in the foreground
        )

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    # -- acting and observing -------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).unsqueeze(0)
        return self.actor.sample(o, deterministic=deterministic).action[0].cpu().numpy()

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None:
        if self.causal is None:
            return
        # ACE (1): feed D_c; refit every causal_interval steps (background for slow estimators).
        self.causal.add(obs, action, reward)
        if self.causal.maybe_refit():
            self.weights = torch.as_tensor(self.causal.weights, device=self.device)

    # -- learning -------------------------------------------------------------------
    def log_prob(self, per_dim_log_prob: torch.Tensor) -> torch.Tensor:
        """ACE (2): the causality-weighted log-prob (plain SAC: all weights are 1)."""
        return causal_log_prob(per_dim_log_prob, self.weights)

    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``min_j Qbar_j(s, a)`` over the target critics (clipped double Q), shape ``(B,)``."""
        return self.critic_target(obs, action).min(dim=0).values

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The value the policy maximises: ``min_j Q_j(s, a)`` over the online critics."""
        return self.critic(obs, action).min(dim=0).values

    @torch.no_grad()
    def critic_target_value(self, batch: Batch) -> torch.Tensor:
        """``y = r + gamma (1 - terminated) (min_j Qbar_j(s', a') - alpha * logp_w(a'|s'))``."""
        nxt = self.actor.sample(batch.next_obs)
        q_next = self.target_q(batch.next_obs, nxt.action)
        soft_value = q_next - self.alpha * self.log_prob(nxt.log_prob)
        return batch.rewards + self.cfg.gamma * (1.0 - batch.terminated) * soft_value

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One SAC update (critic, actor, temperature, target) with the ACE plug-ins."""
        batch = buffer.sample(self.cfg.batch_size, self.device)
        metrics = self.update_critic(batch)
        metrics.update(self.update_actor(batch))
        if self.updates % self.cfg.target_update_interval == 0:
            soft_update(self.critic_target, self.critic, self.cfg.polyak)
        return metrics

    def update_critic(self, batch: Batch) -> dict[str, Any]:
        """One gradient step of all critics on :meth:`critic_loss` toward :meth:`critic_target_value`."""
        target = self.critic_target_value(batch)
        q = self.critic(batch.obs, batch.actions)  # (critics, B)
        critic_loss, metrics = self.critic_loss(batch, q, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        return metrics

    def critic_loss(self, batch: Batch, q: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, Any]]:
        """``sum_j 0.5 * MSE(Q_j(s, a), y)`` for ``q = Q(s, a)`` ``(critics, B)`` and ``y``; and its metrics."""
        critic_loss = 0.5 * ((q - target.unsqueeze(0)) ** 2).mean(dim=1).sum()
        return critic_loss, {"critic_loss": critic_loss.detach(), "q_mean": q.detach().mean()}

    def update_actor(self, batch: Batch) -> dict[str, Any]:
        """One policy step (ACE reset check right after its backward), then the temperature."""
        cfg = self.cfg
        pi = self.actor.sample(batch.obs)
        log_prob = self.log_prob(pi.log_prob)
        with frozen(self.critic):  # gradients to the action only, not to the critic's weights
            q_pi = self.policy_q(batch.obs, pi.action)
        actor_loss = (self.alpha.detach() * log_prob - q_pi).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.updates += 1
        # metrics stay tensors: converting them here would force a device sync every update
        metrics: dict[str, Any] = {
            "actor_loss": actor_loss.detach(), "log_prob": log_prob.detach().mean(),
        }
        if self.updates % cfg.log_every == 0:
            self.last_dormancy = gradient_dormancy(self.actor, cfg.dormancy_tau)
        # ACE (3): reads the actor's fresh gradients; soft resets every reset_interval updates.
        if self.reset is not None:
            event = self.reset.step()
            if event is not None and event.reset:
                metrics["reset_eta"] = event.eta
                metrics["reset_dormancy"] = event.dormancy

        if cfg.autotune_alpha:
            alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
            metrics["alpha_loss"] = alpha_loss.detach()
        return metrics

    # -- reporting and checkpoints --------------------------------------------------
    def progress(self) -> dict[str, Any]:
        """Scalars for the progress bar and the training log (read only at log time)."""
        out: dict[str, Any] = {"alpha": float(self.alpha.item())}
        if self.use_causal:
            out["weights"] = self.weights.cpu().numpy()
        if math.isfinite(self.last_dormancy):
            out["dorm"] = self.last_dormancy
        return out

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        if self.causal is None:
            return [], []
        history = self.causal.history
        return [h.step for h in history], [np.asarray(h.weights).tolist() for h in history]

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(), "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(), "log_alpha": self.log_alpha.detach().clone(),
            "alpha_opt": self.alpha_opt.state_dict(), "updates": self.updates, "weights": self.weights.cpu(),
            "last_dormancy": self.last_dormancy,
            "causal": self.causal.state_dict() if self.causal is not None else None,
            "reset": self.reset.state_dict() if self.reset is not None else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.updates = int(state["updates"])
        self.weights = state["weights"].to(self.device)
        self.last_dormancy = float(state["last_dormancy"])
        if self.causal is not None and state["causal"] is not None:
            self.causal.load_state_dict(state["causal"])
        if self.reset is not None and state["reset"] is not None:
            self.reset.load_state_dict(state["reset"])

    def close(self) -> None:
        if self.causal is not None:
            self.causal.close()


def train(cfg: SACConfig) -> dict[str, Any]:
    """Train one run; returns the loop's summary (last evaluation, run directory, plots).

    Example (a few seconds)::

        from integrations.sac_ace import SACConfig, train
        train(SACConfig(env="Pendulum-v1", total_steps=2_000, learning_starts=500, hidden=64,
                        batch_size=64, causal_sample_size=500, causal_interval=500, out="runs/demo"))
    """
    return train_agent(SACAgent, cfg)


def train_agent(agent_cls: Callable[..., SACAgent], cfg: SACConfig) -> dict[str, Any]:
    """Build the envs, ``agent_cls(obs_dim, action_space, cfg, device)`` and the buffer, then
    run the common loop; shared by every SAC-based agent (SAC, REDQ, BAC)."""
    seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    env = make_env(cfg.env, cfg.seed, sparse=cfg.sparse)
    # the evaluation env has its own seed but the training env's task (Meta-World's fixed goal)
    eval_env = make_env(cfg.env, cfg.seed + 10_000, sparse=cfg.sparse, task_seed=cfg.seed)
    obs_dim = int(np.prod(env.observation_space.shape))
    agent = agent_cls(obs_dim, env.action_space, cfg, device)
    buffer = ReplayBuffer(obs_dim, agent.action_dim, cfg.buffer_size, seed=cfg.seed)
    with closing(agent), closing(env), closing(eval_env):
        return run_off_policy(agent, env, eval_env, buffer, cfg) | {"agent": agent}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(SACConfig, argv, description=__doc__.split("\n\n")[0])
    return report(cfg, train(cfg))


def report(cfg: SACConfig, summary: dict[str, Any]) -> dict[str, Any]:
    """Print the end-of-run lines of a script (last evaluation, where the files are)."""
    return print_summary(summary, f"{cfg.algo} on {cfg.env}")


if __name__ == "__main__":
    main()
