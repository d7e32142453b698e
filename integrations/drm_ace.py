"""ACE on DrM: causal noise scaling and gradient-dormancy-driven exploration (ACE paper,
Appendix "ACE for visual RL"), on the DrM agent (Xu et al. 2023, "DrM: Mastering Visual
Reinforcement Learning through Dormant Ratio Minimization").

One file, one agent, CleanRL style. The backbone is DrM = DrQ-v2 (Yarats et al. 2021)
plus dormancy-guided perturbation, exploration and exploitation:

* DrQ-v2 encoder (4 conv layers, 32 channels, ``obs / 255 - 0.5``) on 84x84 frames,
  frame stack 3, action repeat 2, random-shift augmentation (pad 4), trained through the
  critic only; actor, critics and value each have a trunk ``Linear -> LayerNorm -> tanh``
  to 50 features; a deterministic actor ``mu = tanh(MLP)`` explores with Gaussian noise
  (clipped at 0.3 in the targets, the sample clamped to [-1, 1] with a straight-through
  gradient: DrQ-v2's truncated normal); n-step (3) returns; twin critics.
* every 100,000 agent steps, actor, critics, target critics and value network are
  perturbed ``theta <- alpha theta + (1 - alpha) phi`` with ``alpha = perturb_factor(beta)``;
* exploration std: DrM's awaken schedule of ``beta`` (:class:`ace_plug.noise.AwakenSchedule`);
* exploitation: the critic target mixes the 0.9-expectile value ``V(s')`` with
  ``min_j Qbar_j(s', a')`` by ``lambda(beta)`` (:func:`ace_plug.noise.exploitation_lambda`).

``--algo`` picks the variant:

============  ====================================  ==============================
``--algo``    dormancy ``beta``                     exploration noise std
============  ====================================  ==============================
``drm``       DrM's activation dormant ratio        the same in every dimension
``ace-drm``   gradient dormancy degree (Def. 3.2)   ``causal_noise_std(std, w)``
============  ====================================  ==============================

Where ACE plugs into DrM (search for "ACE:" below):

1. ``observe``: ``(encoder features, action, reward)`` of every step feed an
   :class:`ace_plug.CausalWeights` (the 50 actor-trunk features of the current encoder,
   detached; with ``--obs state`` the raw state). Every ``causal_interval`` steps it
   refits the causal weights ``w`` of the action dimensions on the reward.
2. ``noise_std``: the per-dimension std is :func:`ace_plug.causal_noise_std` of DrM's
   scheduled std and ``w`` (more noise on the actions that matter for the reward, same
   mean std), in acting, in the critic target and in the actor loss.
3. ``update``: ``beta`` is :func:`ace_plug.gradient_dormancy` of the actor's gradients
   (measured right after the actor's backward pass) instead of DrM's activation dormant
   ratio, which stays near zero on state inputs (paper Figure 24); it drives the awaken
   schedule, ``lambda(beta)`` and the perturbation factor.

``--obs pixels`` (default) renders DeepMind Control off-screen (EGL with CUDA, OSMesa on
a CPU: see :mod:`integrations.common.pixels`); ``--obs state`` runs the same agent, with
an identity encoder, on state vectors. Run ``python integrations/drm_ace.py --help``.

Known differences from DrM's released code: critics are one batched
:class:`~integrations.common.networks.EnsembleCritic` (default ``nn.Linear`` init instead
of orthogonal); the perturbation re-draws the target critics from the critic's fresh init
(:func:`ace_plug.soft_reset` ``targets``) instead of an own one; the awaken std's scale is
the paper's 1.0 (the code: 0.8, ``--awaken-scale``).
"""

from __future__ import annotations

import copy
import sys
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Sequence

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug import CausalWeights, gradient_dormancy, soft_reset
from ace_plug.noise import AwakenSchedule, causal_noise_std, exploitation_lambda, perturb_factor
from integrations.common.config import flag, parse_config
from integrations.common.envs import env_suite, make_env
from integrations.common.loop import CommonConfig, print_summary, resolve_device, run_off_policy, seed_everything
from integrations.common.networks import EnsembleCritic, EnsembleLinear, adam, mlp, soft_update
from integrations.common.nstep import FrameStackReplayBuffer, NStepBatch, NStepReplayBuffer
from integrations.common.pixels import RandomShift, make_pixel_env

__all__ = [
    "DrMConfig", "DrMAgent", "Encoder", "activation_dormant_ratio", "clipped_noise_action", "train", "main", "ALGOS",
]

ALGOS = ("ace-drm", "drm")


@dataclass
class DrMConfig(CommonConfig):
    """ACE-DrM / DrM settings. Defaults: DrM's (Xu et al. 2023) for DeepMind Control."""

    env: str = flag("dmc/cheetah-run", "environment: dmc/<domain>-<task> (pixels); any Box env with --obs state")
    algo: Literal["ace-drm", "drm"] = flag("ace-drm", "variant: ace-drm, drm")
    obs: Literal["pixels", "state"] = flag("pixels", "observations: rendered pixels or the state vector")
    out: str = flag("runs/drm_ace", "run directory: logs, checkpoints, plots")
    learning_starts: int = flag(2_000, "random-action agent steps before learning (DrM: 4,000 frames)", low=0)
    eval_every: int = flag(5_000, "evaluate every this many agent steps (DrM: 10,000 frames)", low=1)
    image_size: int = flag(84, "rendered frame height and width (the 4-conv encoder needs >= 15)", low=15)
    frame_stack: int = flag(3, "frames per observation", low=1)
    action_repeat: int = flag(2, "control steps per agent step (DeepMind Control only; other envs: 1)", low=1)
    max_episode_steps: int = flag(0, "truncate episodes after this many agent steps (0: the suite's limit)", low=0)
    aug_pad: int = flag(4, "random-shift augmentation: max shift in pixels", low=0)
    feature_dim: int = flag(50, "trunk features (LayerNorm + tanh)", low=1)
    hidden: int = flag(1024, "hidden units of actor, critic and value MLPs", low=1)
    batch_size: int = flag(256, "minibatch size", low=1)
    buffer_size: int = flag(1_000_000, "replay capacity in steps (pixels: ~21 KB/step at 84x84)", low=1)
    lr: float = flag(1e-4, "learning rate of all networks", low=0.0, low_exclusive=True)
    gamma: float = flag(0.99, "discount factor", low=0.0, high=1.0)
    nstep: int = flag(3, "n-step returns", low=1)
    polyak: float = flag(0.01, "soft target update factor", low=0.0, high=1.0, low_exclusive=True)
    update_every: int = flag(2, "agent steps per gradient update", low=1)
    std_clip: float = flag(0.3, "noise clip in the critic target and the actor loss", low=0.0)
    std_init: float = flag(1.0, "linear std decay after awakening: start", low=0.0)
    std_final: float = flag(0.1, "linear std decay after awakening: end", low=0.0)
    std_duration: int = flag(500_000, "linear std decay after awakening: agent steps", low=1)
    awaken_scale: float = flag(1.0, "std at full dormancy (DrM paper 1.0, its code 0.8)", low=0.0)
    dormancy_target: float = flag(0.2, "target dormancy beta_hat of the schedules", low=0.0, high=1.0)
    dormancy_temperature: float = flag(10.0, "temperature of the awaken std sigmoid", low=0.0)
    dormancy_tau: float = flag(0.025, "dormancy threshold tau (gradient or activation)", low=0.0)
    perturb_interval: int = flag(100_000, "agent steps between perturbations (DrM: 200,000 frames)", low=1)
    perturb_rate: float = flag(2.0, "perturbation factor alpha = clip(1 - rate * beta, min, max)", low=0.0)
    perturb_min: float = flag(0.2, "minimum perturbation factor alpha", low=0.0, high=1.0, at_most="perturb_max")
    perturb_max: float = flag(0.9, "maximum perturbation factor alpha (DrM: 0.9 cheetah/walker, else 0.6)", low=0.0, high=1.0)
    expectile: float = flag(0.9, "expectile of the exploitation value V", low=0.0, high=1.0, low_exclusive=True, high_exclusive=True)
    target_lambda: float = flag(0.6, "maximum weight lambda of V in the critic target", low=0.0, high=1.0)
    lambda_temperature: float = flag(50.0, "temperature of lambda(beta)", low=0.0)
    causal_sample_size: int = flag(10_000, "N_c: transitions in the local buffer D_c", low=10)
    causal_interval: int = flag(10_000, "I: agent steps between causal refits", low=1)
    causal_temperature: float = flag(1.0, "softmax temperature of the causal weights", low=0.0, low_exclusive=True)
    noise_min_std: float = flag(0.0, "lower bound of each dimension's noise std (ace-drm)", low=0.0, at_most="noise_max_std")
    noise_max_std: float = flag(1.0, "upper bound of each dimension's noise std (ace-drm)", low=0.0)


# ----------------------------------------------------------------------------- networks


def _orthogonal_init(m: nn.Module) -> None:
    """DrQ-v2's init: orthogonal weights (gain relu for conv), zero bias."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        nn.init.orthogonal_(m.weight, nn.init.calculate_gain("relu"))
        if m.bias is not None:
            nn.init.zeros_(m.bias)


def _perturb_init(m: nn.Module) -> None:
    """Fresh weights for DrM's perturbation: its Linear layers only (LayerNorm, conv kept)."""
    if isinstance(m, nn.Linear):
        _orthogonal_init(m)
    elif isinstance(m, EnsembleLinear):
        m.reset_parameters()


class Encoder(nn.Module):
    """DrQ-v2's encoder: 4 conv layers with 32 channels (strides 2, 1, 1, 1), flattened.

    Example:
        >>> Encoder((9, 84, 84)).repr_dim      # 32 x 35 x 35
        39200
    """

    def __init__(self, obs_shape: Sequence[int]) -> None:
        super().__init__()
        if len(obs_shape) != 3:
            raise ValueError(f"Encoder takes (C, H, W) observations, got {tuple(obs_shape)}")
        c = obs_shape[0]
        self.convnet = nn.Sequential(
            nn.Conv2d(c, 32, 3, stride=2), nn.ReLU(), nn.Conv2d(32, 32, 3, stride=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1), nn.ReLU(), nn.Conv2d(32, 32, 3, stride=1), nn.ReLU(),
        )
        with torch.no_grad():
            self.repr_dim = int(self.convnet(torch.zeros(1, *obs_shape)).numel())
        self.apply(_orthogonal_init)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.convnet(obs.float() / 255.0 - 0.5)
        return h.flatten(1)


def _trunk(in_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


class Actor(nn.Module):
    """``mu(s) = tanh(MLP(trunk(h)))``, the deterministic policy of DrQ-v2."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.policy = mlp(feature_dim, action_dim, (hidden, hidden))
        self.apply(_orthogonal_init)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.policy(self.trunk(h)))


class Critic(nn.Module):
    """Twin Q-networks on a shared trunk: ``(2, B)``."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.q = EnsembleCritic(feature_dim, action_dim, 2, (hidden, hidden))
        self.trunk.apply(_orthogonal_init)

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q(self.trunk(h), action)


class ValueNet(nn.Module):
    """DrM's exploitation value ``V(s)``, fitted to an expectile of ``min_j Q_j(s, a)``."""

    def __init__(self, repr_dim: int, feature_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.v = mlp(feature_dim, 1, (hidden, hidden))
        self.apply(_orthogonal_init)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.v(self.trunk(h)).squeeze(-1)


def clipped_noise_action(mu: torch.Tensor, std: torch.Tensor | float, clip: float | None = None,
                         eps: float = 1e-6) -> torch.Tensor:
    """DrQ-v2's truncated-normal sample: ``clamp(mu + clip(std * N(0, 1), -c, c), -1, 1)``.

    The clamp to ``[-1 + eps, 1 - eps]`` passes the gradient straight through to ``mu``.
    ``std`` may be a scalar or one std per action dimension.
    """
    noise = torch.randn_like(mu) * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    a = mu + noise
    return a - a.detach() + a.detach().clamp(-1.0 + eps, 1.0 - eps)


def activation_dormant_ratio(module: nn.Module, inputs: torch.Tensor, tau: float = 0.025) -> float:
    """DrM's (activation) dormant ratio: the share of ``nn.Linear`` output units whose mean
    ``|output|`` over the batch is below ``tau`` times their layer's average (Sokar et al.
    2023, Definition 3.1, as DrM computes it on the actor).

    Example:
        >>> torch.manual_seed(0); net = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> with torch.no_grad(): net[0].weight[:4] = 0; net[0].bias[:4] = 0   # 4 dead units
        >>> activation_dormant_ratio(net, torch.randn(64, 4))   # 4 of 10 units
        0.4
    """
    dormant, total = 0, 0
    outputs: list[torch.Tensor] = []
    handles = [m.register_forward_hook(lambda _m, _i, out: outputs.append(out)) for m in module.modules()
               if isinstance(m, nn.Linear)]
    try:
        with torch.no_grad():
            module(inputs)
    finally:
        for h in handles:
            h.remove()
    for out in outputs:
        score = out.abs().mean(0)
        dormant += int((score < tau * score.mean()).sum().item())
        total += score.numel()
    return dormant / total if total else 0.0


# ----------------------------------------------------------------------------- agent


class DrMAgent:
    """DrM with the ACE plug-ins switchable by ``cfg.algo`` (see the module docstring).

    Args:
        obs_shape: ``(stack * 3, H, W)`` for pixels, ``(obs_dim,)`` for states.
        action_space: a ``Box`` with bounds ``[-1, 1]`` (``make_env(normalize_actions=True)``).
        cfg: the run configuration.
        device: torch device of the networks.
    """

    def __init__(self, obs_shape: Sequence[int], action_space: gym.spaces.Box, cfg: DrMConfig,
                 device: torch.device) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise TypeError(f"DrM needs a continuous Box action space, got {action_space}")
        if not (np.allclose(action_space.low, -1.0) and np.allclose(action_space.high, 1.0)):
            raise ValueError("DrM acts in [-1, 1]: build the env with make_env(..., normalize_actions=True)")
        if cfg.algo not in ALGOS:
            raise ValueError(f"unknown algo {cfg.algo!r}; choose one of {ALGOS}")
        self.cfg, self.device = cfg, device
        self.pixels = len(obs_shape) == 3
        self.action_dim = int(np.prod(action_space.shape))
        self.encoder: nn.Module = Encoder(obs_shape).to(device) if self.pixels else nn.Identity()
        repr_dim = self.encoder.repr_dim if self.pixels else int(np.prod(obs_shape))
        self.actor = Actor(repr_dim, self.action_dim, cfg.feature_dim, cfg.hidden).to(device)
        self.critic = Critic(repr_dim, self.action_dim, cfg.feature_dim, cfg.hidden).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.value = ValueNet(repr_dim, cfg.feature_dim, cfg.hidden).to(device)
        self.encoder_opt = adam(self.encoder.parameters(), cfg.lr) if self.pixels else None
        self.actor_opt = adam(self.actor.parameters(), cfg.lr)
        self.critic_opt = adam(self.critic.parameters(), cfg.lr)
        self.value_opt = adam(self.value.parameters(), cfg.lr)
        self.aug = RandomShift(cfg.aug_pad) if self.pixels else None
        self.schedule = AwakenSchedule(
            target=cfg.dormancy_target, temperature=cfg.dormancy_temperature, scale=cfg.awaken_scale,
            init=cfg.std_init, final=cfg.std_final, duration=cfg.std_duration, start=cfg.learning_starts,
        )
        self.beta = 1.0  # DrM starts fully "dormant": maximal exploration until measured
        self.steps = 0  # agent steps observed
        self.updates = 0
        self.last_perturb = 0
        self.perturbations = 0
        self._metrics: dict[str, float] = {}
        self._cache: tuple[Any, torch.Tensor] | None = None  # (obs, features) of the last act()

        self.use_ace = cfg.algo == "ace-drm"
        # ACE (1): causal weights of the action dimensions, all 1 until the first fit.
        self.causal: CausalWeights | None = None
        if self.use_ace:
            self.causal = CausalWeights(
                self.action_dim, sample_size=cfg.causal_sample_size, interval=cfg.causal_interval,
                method=cfg.causal_method, temperature=cfg.causal_temperature,
                background=False if cfg.causal_sync else None,  # --causal-sync: fit in the foreground
            )
        self.weights = torch.ones(self.action_dim, device=device)

    # -- exploration ----------------------------------------------------------------
    def noise_std(self) -> torch.Tensor:
        """Per-dimension exploration std at the current step and dormancy."""
        std = self.schedule.std(self.beta, self.steps)
        if self.use_ace:
            # ACE (2): more noise on the action dimensions with larger causal weight, same mean.
            return causal_noise_std(std, self.weights, min_std=self.cfg.noise_min_std, max_std=self.cfg.noise_max_std)
        return torch.full((self.action_dim,), std, device=self.device)

    def _features(self, obs: np.ndarray) -> torch.Tensor:
        o = torch.as_tensor(np.asarray(obs), device=self.device).unsqueeze(0)
        if not self.pixels:
            o = o.float()
        return self.encoder(o)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        h = self._features(obs)
        mu = self.actor(h)
        if not deterministic:
            self._cache = (obs, h)
        action = mu if deterministic else clipped_noise_action(mu, self.noise_std())
        return action[0].cpu().numpy()

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None:
        self.steps += 1
        if self.causal is None:
            return
        # ACE (1): causal data: (actor-trunk features of the current encoder, detached; or
        # the raw state), action, reward. Refit every causal_interval steps.
        if self.pixels:
            with torch.no_grad():
                h = self._cache[1] if self._cache is not None and self._cache[0] is obs else self._features(obs)
                x = self.actor.trunk(h)[0].cpu().numpy()
        else:
            x = np.asarray(obs, dtype=np.float64).ravel()
        self._cache = None
        self.causal.add(x, action, reward)
        if self.causal.maybe_refit():
            self.weights = torch.as_tensor(self.causal.weights, device=self.device)

    # -- learning -------------------------------------------------------------------
    def lambda_(self) -> float:
        """DrM's exploitation weight ``lambda(beta)``."""
        c = self.cfg
        return float(exploitation_lambda(self.beta, target_lambda=c.target_lambda, temperature=c.lambda_temperature,
                                         target=c.dormancy_target))

    @torch.no_grad()
    def critic_target_value(self, batch: NStepBatch, next_h: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        """``y = R_n + gamma^n (1 - d) [(1 - lambda) min_j Qbar_j(s', a') + lambda V(s')]``."""
        next_action = clipped_noise_action(self.actor(next_h), std, self.cfg.std_clip)
        explore = self.critic_target(next_h, next_action).min(dim=0).values
        exploit = self.value(next_h)
        lam = self.lambda_()
        return batch.rewards + batch.discounts * (lam * exploit + (1.0 - lam) * explore)

    def perturb(self) -> float:
        """DrM's perturbation of actor, critic (+ target) and value by ``alpha(beta)``; returns eta."""
        c = self.cfg
        alpha = float(perturb_factor(self.beta, rate=c.perturb_rate, min_factor=c.perturb_min, max_factor=c.perturb_max))
        eta = 1.0 - alpha
        seed = c.seed * 1_000 + self.perturbations
        soft_reset(self.actor, self.actor_opt, eta, init_fn=_perturb_init, generator=seed)
        soft_reset(self.critic, self.critic_opt, eta, init_fn=_perturb_init, generator=seed + 1,
                   targets=[self.critic_target])
        soft_reset(self.value, self.value_opt, eta, init_fn=_perturb_init, generator=seed + 2)
        self.perturbations += 1
        self.last_perturb = self.steps
        return eta

    def _encode(self, obs: torch.Tensor) -> torch.Tensor:
        if self.aug is not None:
            obs = self.aug(obs)
        return self.encoder(obs)

    def update(self, buffer: NStepReplayBuffer) -> dict[str, float]:
        """One DrM update every ``update_every`` calls (value, critic + encoder, actor, target)."""
        cfg = self.cfg
        if self.steps % cfg.update_every != 0:
            return self._metrics
        metrics: dict[str, float] = {}
        if self.steps - self.last_perturb >= cfg.perturb_interval:
            metrics["perturb_eta"] = self.perturb()
        batch = buffer.sample_nstep(cfg.batch_size, cfg.nstep, cfg.gamma, self.device)
        h = self._encode(batch.obs)
        with torch.no_grad():
            next_h = self._encode(batch.next_obs)
        if not self.use_ace:
            self.beta = activation_dormant_ratio(self.actor, h.detach(), cfg.dormancy_tau)
            self.schedule.update(self.beta, self.steps)
        std = self.noise_std()

        # exploitation value: expectile regression of V(s) on min_j Q_j(s, a)
        with torch.no_grad():
            q_data = self.critic(h.detach(), batch.actions).min(dim=0).values
        err = self.value(h.detach()) - q_data
        weight = torch.where(err > 0, 1.0 - cfg.expectile, cfg.expectile)
        value_loss = (weight * err.pow(2)).mean()
        self.value_opt.zero_grad(set_to_none=True)
        value_loss.backward()
        self.value_opt.step()

        # critic (and encoder, through it)
        target = self.critic_target_value(batch, next_h, std)
        q = self.critic(h, batch.actions)  # (2, B)
        critic_loss = F.mse_loss(q[0], target) + F.mse_loss(q[1], target)
        if self.encoder_opt is not None:
            self.encoder_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        if self.encoder_opt is not None:
            self.encoder_opt.step()

        # actor on detached features
        hd = h.detach()
        action = clipped_noise_action(self.actor(hd), std, cfg.std_clip)
        actor_loss = -self.critic(hd, action).min(dim=0).values.mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        if self.use_ace:
            # ACE (3): beta = gradient dormancy degree of the actor's fresh gradients.
            self.beta = gradient_dormancy(self.actor, cfg.dormancy_tau)
            self.schedule.update(self.beta, self.steps)
        self.actor_opt.step()
        soft_update(self.critic_target, self.critic, cfg.polyak)
        self.updates += 1

        metrics.update({
            "critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(), "value_loss": value_loss.item(),
            "q_mean": q.mean().item(), "target_mean": target.mean().item(), "dormancy": float(self.beta),
            "lambda": self.lambda_(), "noise_std": float(std.mean().item()),
        })
        for i, w in enumerate(self.weights.tolist()):
            metrics[f"causal_weight_{i}"] = w
        self._metrics = metrics
        return metrics

    # -- reporting and checkpoints --------------------------------------------------
    def progress(self) -> dict[str, Any]:
        out: dict[str, Any] = {"dorm": float(self.beta), "std": float(self.noise_std().mean().item())}
        if self.use_ace:
            out["weights"] = self.weights.cpu().numpy()
        return out

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        if self.causal is None:
            return [], []
        return [h.step for h in self.causal.history], [np.asarray(h.weights).tolist() for h in self.causal.history]

    def state_dict(self) -> dict[str, Any]:
        nets = ("encoder", "actor", "critic", "critic_target", "value")
        opts = ("encoder_opt", "actor_opt", "critic_opt", "value_opt")
        state: dict[str, Any] = {n: getattr(self, n).state_dict() for n in nets}
        state.update({n: (getattr(self, n).state_dict() if getattr(self, n) is not None else None) for n in opts})
        state.update(
            schedule=self.schedule.state_dict(), beta=self.beta, steps=self.steps, updates=self.updates,
            last_perturb=self.last_perturb, perturbations=self.perturbations, weights=self.weights.cpu(),
            causal=self.causal.state_dict() if self.causal is not None else None,
        )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for n in ("encoder", "actor", "critic", "critic_target", "value"):
            getattr(self, n).load_state_dict(state[n])
        for n in ("encoder_opt", "actor_opt", "critic_opt", "value_opt"):
            if getattr(self, n) is not None:
                getattr(self, n).load_state_dict(state[n])
        self.schedule.load_state_dict(state["schedule"])
        self.beta, self.steps, self.updates = float(state["beta"]), int(state["steps"]), int(state["updates"])
        self.last_perturb, self.perturbations = int(state["last_perturb"]), int(state["perturbations"])
        self.weights = state["weights"].to(self.device)
        if self.causal is not None and state["causal"] is not None:
            self.causal.load_state_dict(state["causal"])

    def close(self) -> None:
        if self.causal is not None:
            self.causal.close()


# ----------------------------------------------------------------------------- running


def make_envs(cfg: DrMConfig) -> tuple[gym.Env, gym.Env]:
    """Training and evaluation envs for ``cfg.obs`` (evaluation seeded ``seed + 10,000``)."""
    limit = cfg.max_episode_steps or None
    if cfg.obs == "pixels":
        kw = dict(size=cfg.image_size, frame_stack=cfg.frame_stack, action_repeat=cfg.action_repeat,
                  max_episode_steps=limit)
        return make_pixel_env(cfg.env, cfg.seed, **kw), make_pixel_env(cfg.env, cfg.seed + 10_000, **kw)
    repeat = cfg.action_repeat if env_suite(cfg.env) == "dmc" else 1
    kw = dict(action_repeat=repeat, max_episode_steps=limit, normalize_actions=True)
    return make_env(cfg.env, cfg.seed, **kw), make_env(cfg.env, cfg.seed + 10_000, task_seed=cfg.seed, **kw)


def train(cfg: DrMConfig) -> dict[str, Any]:
    """Train one run; returns the loop's summary (last evaluation, run directory, plots, agent).

    Example (state-based, about a minute on a CPU)::

        from integrations.drm_ace import DrMConfig, train
        train(DrMConfig(env="dmc/cartpole-swingup", obs="state", total_steps=5_000, learning_starts=1_000,
                        hidden=256, causal_sample_size=2_000, causal_interval=2_000, out="runs/drm_demo"))
    """
    seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    env, eval_env = make_envs(cfg)
    obs_shape = tuple(env.observation_space.shape)
    agent = DrMAgent(obs_shape, env.action_space, cfg, device)
    if cfg.obs == "pixels":
        frame = (obs_shape[0] // cfg.frame_stack, *obs_shape[1:])
        buffer: NStepReplayBuffer = FrameStackReplayBuffer(frame, cfg.frame_stack, agent.action_dim, cfg.buffer_size,
                                                           seed=cfg.seed)
    else:
        buffer = NStepReplayBuffer(int(np.prod(obs_shape)), agent.action_dim, cfg.buffer_size, seed=cfg.seed)
    with closing(agent), closing(env), closing(eval_env):
        return run_off_policy(agent, env, eval_env, buffer, cfg) | {"agent": agent}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(DrMConfig, argv, description=__doc__.split("\n\n")[0])
    return print_summary(train(cfg), f"{cfg.algo} ({cfg.obs}) on {cfg.env}")


if __name__ == "__main__":
    main()
