"""ACE-DrM: ACE's causal noise scaling and gradient dormancy on DrM (ACE paper, Appendix
"ACE for visual RL"; DrM: Xu et al. 2023, "Mastering Visual Reinforcement Learning through
Dormant Ratio Minimization").

DrM is DrQ-v2 (a deterministic actor exploring with Gaussian noise, twin critics, n-step
returns, random-shift augmentation) plus three schedules driven by a dormancy ``beta``:
the awaken exploration std (:class:`ace_plug.noise.AwakenSchedule`), the exploitation
target that mixes an expectile value ``V(s')`` into the critic target by
``lambda(beta)`` (:func:`ace_plug.noise.exploitation_lambda`), and a periodic perturbation
of all networks by ``perturb_factor(beta)``. ``--algo`` picks the variant:

============  ====================================  ==============================
``--algo``    dormancy ``beta``                     exploration noise std
============  ====================================  ==============================
``drm``       DrM's activation dormant ratio        the same in every dimension
``ace-drm``   gradient dormancy degree (Def. 3.2)   ``causal_noise_std(std, w)``
============  ====================================  ==============================

What ACE adds is one :class:`ace_plug.ACE` object, ``agent.ace``; search for ``# ACE:`` to
find its call sites: ``ace.observe`` (actor-trunk features or the state, action, reward of
every step feed D_c; the causal weights ``w`` are refitted every ``causal_interval``
steps), ``ace.noise_std`` (per-dimension std, more noise where ``w`` is larger, same mean)
and ``ace.after_actor_backward`` (the actor's gradient dormancy, measured every update,
is ``beta``).

``--obs pixels`` (default) renders DeepMind Control off-screen (see
:mod:`integrations.common.pixels`); ``--obs state`` runs the same agent with an identity
encoder on state vectors. Run ``python integrations/drm_ace.py --help``.
"""

from __future__ import annotations

import contextlib
import copy
import sys
from collections.abc import Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug import soft_reset
from ace_plug.dormancy import activation_dormant_ratio
from ace_plug.noise import AwakenSchedule, exploitation_lambda, perturb_factor
from integrations.analysis.plots import plot_run
from integrations.common.agent import CausalFlags, DeclaredState, RefitFlags
from integrations.common.config import flag, parse_config
from integrations.common.envs import env_suite, make_env
from integrations.common.envs.video import VideoUnavailableError
from integrations.common.fast import adam_step, clear_grads
from integrations.common.loop import (
    OnlineConfig,
    prepare_envs,
    print_summary,
    record_evaluations,
    render_modes,
    resolve_device,
    run_off_policy,
    seed_everything,
)
from integrations.common.losses import expectile_loss
from integrations.common.networks import (
    EnsembleCritic,
    EnsembleLinear,
    adam,
    mlp,
    orthogonal_init_,
    soft_update,
)
from integrations.common.nstep import (
    FrameStackReplayBuffer,
    NStepBatch,
    NStepReplayBuffer,
)
from integrations.common.pixels import RandomShift, make_pixel_env
from integrations.common.precision import autocast_for, full_precision, run_precision

__all__ = [
    "DrMConfig", "DrMAgent", "Encoder", "activation_dormant_ratio", "clipped_noise_action", "train", "main", "ALGOS",
    "VARIANTS",
]  # activation_dormant_ratio lives in ace_plug.dormancy; re-exported here

#: The variants (the table in the module docstring): True where ACE drives the exploration
#: (causal noise std, beta = the actor's gradient dormancy), False for DrM's own (uniform
#: std, beta = the activation dormant ratio). ``--algo`` takes these names.
VARIANTS: dict[str, bool] = {"ace-drm": True, "drm": False}
ALGOS: tuple[str, ...] = tuple(VARIANTS)


@dataclass
class DrMConfig(CausalFlags, RefitFlags, OnlineConfig):
    """ACE-DrM / DrM settings. Defaults: DrM's (Xu et al. 2023) for DeepMind Control."""

    env: str = flag("dmc/cheetah-run", "environment: dmc/<domain>-<task> (pixels); any Box env with --obs state")
    algo: str = flag("ace-drm", f"variant: {', '.join(ALGOS)}", choices=ALGOS)
    obs: Literal["pixels", "state"] = flag("pixels", "observations: rendered pixels or the state vector")
    out: str = flag("runs/drm_ace", "run directory: logs, checkpoints, plots")
    learning_starts: int = flag(2_000, "random-action agent steps before learning (DrM: 4,000 frames)", low=0)
    eval_every: int = flag(5_000, "evaluate every this many agent steps (DrM: 10,000 frames)", low=1)
    image_size: int = flag(84, "rendered frame height and width (the 4-conv encoder needs >= 15)", low=15)
    frame_stack: int = flag(3, "frames per observation", low=1)
    action_repeat: int = flag(2, "control steps per agent step (DeepMind Control only; other envs: 1)", low=1)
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
    perturb_max: float = flag(0.9, "maximum perturbation factor alpha (DrM: 0.9 cheetah/walker, else 0.6)",
                              low=0.0, high=1.0)
    expectile: float = flag(0.9, "expectile of the exploitation value V", low=0.0, high=1.0, low_exclusive=True,
                            high_exclusive=True)
    target_lambda: float = flag(0.6, "maximum weight lambda of V in the critic target", low=0.0, high=1.0)
    lambda_temperature: float = flag(50.0, "temperature of lambda(beta)", low=0.0)
    noise_min_std: float = flag(0.0, "lower bound of each dimension's noise std (ace-drm)", low=0.0,
                                at_most="noise_max_std")
    noise_max_std: float = flag(1.0, "upper bound of each dimension's noise std (ace-drm)", low=0.0)


# ----------------------------------------------------------------------------- networks


def _drq_init(module: nn.Module) -> nn.Module:
    """DrQ-v2's init: orthogonal weights (gain 1; relu gain for conv), zero biases."""
    return orthogonal_init_(module, conv_gain=nn.init.calculate_gain("relu"))


def _perturb_init(m: nn.Module) -> None:
    """Fresh weights for DrM's perturbation (``phi.apply``): its Linear layers only (LayerNorm, conv kept)."""
    if isinstance(m, nn.Linear):
        _drq_init(m)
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
        _drq_init(self)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.convnet(obs.to(torch.get_default_dtype()) / 255.0 - 0.5)
        return full_precision(h.flatten(1))  # float32 out of a bf16 autocast (--precision bf16); a no-op otherwise


def _trunk(in_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


class Actor(nn.Module):
    """``mu(s) = tanh(MLP(trunk(h)))``, the deterministic policy of DrQ-v2."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.policy = mlp(feature_dim, action_dim, (hidden, hidden))
        _drq_init(self)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(full_precision(self.policy(self.trunk(h))))  # full_precision: see Encoder.forward


class Critic(nn.Module):
    """Twin Q-networks on a shared trunk: ``(2, B)``."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.q = EnsembleCritic(feature_dim, action_dim, 2, (hidden, hidden))
        _drq_init(self.trunk)

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q(self.trunk(h), action)


class ValueNet(nn.Module):
    """DrM's exploitation value ``V(s)``, fitted to an expectile of ``min_j Q_j(s, a)``."""

    def __init__(self, repr_dim: int, feature_dim: int, hidden: int) -> None:
        super().__init__()
        self.trunk = _trunk(repr_dim, feature_dim)
        self.v = mlp(feature_dim, 1, (hidden, hidden))
        _drq_init(self)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return full_precision(self.v(self.trunk(h)).squeeze(-1))  # full_precision: see Encoder.forward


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


# ----------------------------------------------------------------------------- agent


class DrMAgent(DeclaredState):
    """DrM with the ACE plug-ins switchable by ``cfg.algo`` (see the module docstring).

    The backbone is DrQ-v2's (Yarats et al. 2021): a 4-conv encoder (32 channels,
    ``obs / 255 - 0.5``) on stacked frames with random-shift augmentation, trained through
    the critic only; actor, twin critics and value each start with a
    ``Linear -> LayerNorm -> tanh`` trunk; the deterministic actor ``mu = tanh(MLP)``
    explores with Gaussian noise (clipped at ``std_clip`` in the targets, the sample
    clamped to [-1, 1] with a straight-through gradient); n-step returns. DrM adds the
    value ``V`` (expectile regression on ``min_j Q_j``), the exploitation target and the
    perturbation ``theta <- alpha theta + (1 - alpha) phi`` of actor, critic (+ target)
    and value every ``perturb_interval`` agent steps, ``alpha = perturb_factor(beta)``.

    Args:
        obs_shape: ``(stack * 3, H, W)`` for pixels, ``(obs_dim,)`` for states.
        action_space: a ``Box`` with bounds ``[-1, 1]`` (``make_env(normalize_actions=True)``).
        cfg: the run configuration.
        device: torch device of the networks.

    Attributes:
        ace: the :class:`ace_plug.ACE` object: causal weights and noise std (``ace-drm``),
            the actor's gradient dormancy measured every update (``ace-drm``); for ``drm``
            it holds uniform weights and measures nothing.
        beta: the dormancy that drives DrM's schedules (1.0 until first measured).
        schedule: DrM's awaken schedule of the exploration std.
    """

    def __init__(self, obs_shape: Sequence[int], action_space: gym.spaces.Box, cfg: DrMConfig,
                 device: torch.device) -> None:
        self.action_dim = self.check_arguments(action_space, cfg, device, ALGOS)
        if not (np.allclose(action_space.low, -1.0) and np.allclose(action_space.high, 1.0)):
            raise ValueError("DrM acts in [-1, 1]: build the env with make_env(..., normalize_actions=True)")
        self.cfg, self.device = cfg, device
        self.pixels = len(obs_shape) == 3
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

        self.use_causal_noise = VARIANTS[cfg.algo]
        # ACE: causal weights (all 1 until the first fit) and the actor's gradient dormancy every
        # update for ace-drm; DrM's perturbation is its own, so ACE's reset stays off.
        self.ace = cfg.ace_settings(measure_every=1 if self.use_causal_noise else None).build(
            self.action_dim, self.actor, self.actor_opt, causal=self.use_causal_noise, reset=False, device=device,
        )

    # -- exploration ----------------------------------------------------------------
    def noise_std(self) -> torch.Tensor:
        """Per-dimension exploration std at the current step and dormancy."""
        std = self.schedule.std(self.beta, self.steps)
        if self.use_causal_noise:
            # ACE: more noise on the action dimensions with larger causal weight, same mean.
            return self.ace.noise_std(std, min_std=self.cfg.noise_min_std, max_std=self.cfg.noise_max_std)
        return torch.full((self.action_dim,), std, device=self.device)

    def _features(self, obs: np.ndarray) -> torch.Tensor:
        o = torch.as_tensor(np.asarray(obs), device=self.device).unsqueeze(0)
        if not self.pixels:
            o = o.to(torch.get_default_dtype())
        return self.encoder(o)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        mu = self.actor(self._features(obs))
        action = mu if deterministic else clipped_noise_action(mu, self.noise_std())
        return action[0].cpu().numpy()

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None:
        self.steps += 1
        if self.ace.causal_tracker is None:
            return
        # the causal data of a step: the actor-trunk features of the current encoder (pixels;
        # recomputed here, one encoder forward of one frame stack) or the raw state
        if self.pixels:
            with torch.no_grad():
                x = self.actor.trunk(self._features(obs))[0].cpu().numpy()
        else:
            x = np.asarray(obs, dtype=np.float64).ravel()
        self.ace.observe(x, action, reward)  # ACE: feeds D_c; refits w every causal_interval steps

    # -- learning -------------------------------------------------------------------
    def amp(self) -> contextlib.AbstractContextManager[Any]:
        """The context of the update's forward passes (``--precision``): bfloat16 autocast for
        ``bf16``, nothing for ``fp32`` (:func:`integrations.common.precision.autocast_for`)."""
        return autocast_for(self.cfg.precision, self.device)

    def lambda_(self) -> float:
        """DrM's exploitation weight ``lambda(beta)``."""
        c = self.cfg
        return float(exploitation_lambda(self.beta, target_lambda=c.target_lambda, temperature=c.lambda_temperature,
                                         target=c.dormancy_target))

    @torch.no_grad()
    def critic_target_value(self, batch: NStepBatch, next_h: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        """``y = R_n + gamma^n (1 - d) [(1 - lambda) min_j Qbar_j(s', a') + lambda V(s')]``."""
        with self.amp():  # --precision bf16: the forward passes (their outputs are float32)
            next_action = clipped_noise_action(self.actor(next_h), std, self.cfg.std_clip)
            explore = self.critic_target(next_h, next_action).min(dim=0).values
            exploit = self.value(next_h)
        lam = self.lambda_()
        return batch.rewards + batch.discounts * (lam * exploit + (1.0 - lam) * explore)

    def perturb(self) -> float:
        """DrM's perturbation of actor, critic (+ target) and value by ``alpha(beta)``; returns eta."""
        c = self.cfg
        alpha = float(perturb_factor(self.beta, rate=c.perturb_rate, min_factor=c.perturb_min,
                                     max_factor=c.perturb_max))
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

    def update(self, buffer: NStepReplayBuffer) -> dict[str, Any]:
        """One DrM update every ``update_every`` calls: value, critic + encoder, actor, target.

        Returns:
            The update's metrics (0-dim tensors and floats, read at log time), or an empty
            dict on a call that did not update.
        """
        cfg = self.cfg
        if self.steps % cfg.update_every != 0:
            return {}
        metrics: dict[str, Any] = {}
        if self.steps - self.last_perturb >= cfg.perturb_interval:
            metrics["perturb_eta"] = self.perturb()
        batch = buffer.sample_nstep(cfg.batch_size, cfg.nstep, cfg.gamma, self.device)
        with self.amp():  # --precision bf16: the encoder's forward passes (h comes out float32)
            h = self._encode(batch.obs)
            with torch.no_grad():
                next_h = self._encode(batch.next_obs)
        if not self.use_causal_noise:  # DrM: activation dormant ratio of the actor on this batch
            self.beta = activation_dormant_ratio(self.actor, h.detach(), cfg.dormancy_tau)
            self.schedule.update(self.beta, self.steps)
        std = self.noise_std()

        # exploitation value: expectile regression of V(s) on min_j Q_j(s, a)
        with self.amp():  # --precision bf16 (the outputs are float32)
            with torch.no_grad():
                q_data = self.critic(h.detach(), batch.actions).min(dim=0).values
            v = self.value(h.detach())
        value_loss = expectile_loss(v, q_data, cfg.expectile)
        clear_grads(self.value_opt)
        value_loss.backward()
        adam_step(self.value_opt)

        # critic (and encoder, through it)
        target = self.critic_target_value(batch, next_h, std)
        with self.amp():  # --precision bf16: the forward pass; q comes out float32
            q = self.critic(h, batch.actions)  # (2, B)
        critic_loss = F.mse_loss(q[0], target) + F.mse_loss(q[1], target)
        if self.encoder_opt is not None:
            clear_grads(self.encoder_opt)
        clear_grads(self.critic_opt)
        critic_loss.backward()
        adam_step(self.critic_opt)
        if self.encoder_opt is not None:
            adam_step(self.encoder_opt)

        # actor on detached features
        hd = h.detach()
        with self.amp():  # --precision bf16: the forward passes (their outputs are float32)
            action = clipped_noise_action(self.actor(hd), std, cfg.std_clip)
            q_pi = self.critic(hd, action)
        actor_loss = -q_pi.min(dim=0).values.mean()
        clear_grads(self.actor_opt)
        actor_loss.backward()
        adam_step(self.actor_opt)
        event = self.ace.after_actor_backward()  # ACE: the actor's gradient dormancy (ace-drm: every update)
        if event is not None:  # ace-drm: beta is the gradient dormancy degree (Def. 3.2)
            self.beta = event.dormancy
            self.schedule.update(self.beta, self.steps)
        soft_update(self.critic_target, self.critic, cfg.polyak)
        self.updates += 1

        metrics.update({
            "critic_loss": critic_loss.detach(), "actor_loss": actor_loss.detach(), "value_loss": value_loss.detach(),
            "q_mean": q.detach().mean(), "target_mean": target.mean(), "dormancy": float(self.beta),
            "lambda": self.lambda_(), "noise_std": std.mean(),
        })
        return metrics

    # -- reporting and checkpoints --------------------------------------------------
    #: The checkpointed state (:class:`integrations.common.agent.DeclaredState`; no encoder
    #: optimiser on states).
    NETWORKS: ClassVar[dict[str, str | None]] = {
        "encoder": "encoder_opt", "actor": "actor_opt", "critic": "critic_opt", "critic_target": None,
        "value": "value_opt"}
    COUNTERS: ClassVar[tuple[str, ...]] = ("steps", "updates", "last_perturb", "perturbations")
    POPULATION_UNSUPPORTED: ClassVar[str | None] = (
        "its encoder, n-step buffer and perturbation schedule are not batched per member; run seeds as separate "
        "processes")

    def own_progress(self) -> dict[str, Any]:
        """``dormancy`` (beta: DrM's dormancy, the actor's gradient dormancy for ace-drm) and
        ``std`` (the mean noise std)."""
        return {"dormancy": float(self.beta), "std": float(self.noise_std().mean())}

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        return self.ace.fit_history()

    def extra_state(self) -> dict[str, Any]:
        return {"schedule": self.schedule.state_dict(), "beta": self.beta}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.schedule.load_state_dict(state["schedule"])
        self.beta = float(state["beta"])

    def close(self) -> None:
        self.ace.close()


# ----------------------------------------------------------------------------- running


def make_envs(cfg: DrMConfig, probe: bool = False) -> Any:
    """Training and evaluation envs for ``cfg.obs`` (evaluation seeded ``seed + 10,000``),
    the one the evaluations run on rendering with ``--capture-video`` (``--obs state``);
    ``probe``: only a throw-away evaluation env that renders (the check at start)."""
    limit = cfg.max_episode_steps or None
    if cfg.obs == "pixels":
        if cfg.capture_video:
            raise VideoUnavailableError("--capture-video records --obs state runs; with --obs pixels the frames are "
                                        "the observations (84x84) and the pixel env does not render videos")
        kw = dict(size=cfg.image_size, frame_stack=cfg.frame_stack, action_repeat=cfg.action_repeat,
                  max_episode_steps=limit)
        return make_pixel_env(cfg.env, cfg.seed, **kw), make_pixel_env(cfg.env, cfg.seed + 10_000, **kw)
    repeat = cfg.action_repeat if env_suite(cfg.env) == "dmc" else 1
    kw = dict(action_repeat=repeat, max_episode_steps=limit, normalize_actions=True)
    if probe:
        return make_env(cfg.env, cfg.seed + 10_000, task_seed=cfg.seed, render_mode="rgb_array", **kw)
    train_render, eval_render = render_modes(cfg)
    return (make_env(cfg.env, cfg.seed, render_mode=train_render, **kw),
            make_env(cfg.env, cfg.seed + 10_000, task_seed=cfg.seed, render_mode=eval_render, **kw))


def train(cfg: DrMConfig) -> dict[str, Any]:
    """Train one run; returns the loop's summary (last evaluation, run directory, plots, agent).

    Example (state-based, about a minute on a CPU)::

        from integrations.drm_ace import DrMConfig, train
        train(DrMConfig(env="dmc/cartpole-swingup", obs="state", total_steps=5_000, learning_starts=1_000,
                        hidden=256, causal_sample_size=2_000, causal_interval=2_000, out="runs/drm_demo"))
    """
    # --precision auto resolved once, before the agent is built (said on stderr); fp64: every tensor in float64.
    # The agent gets the concrete precision; the loop keeps cfg ("auto" in config.json, the choice in "resolved").
    with run_precision(cfg) as precision:
        prepare_envs(cfg, lambda: make_envs(cfg, probe=True))  # --gym-packages, --capture-video's check
        seed_everything(cfg.seed)
        device = resolve_device(cfg.device)
        env, eval_env = record_evaluations(cfg, *make_envs(cfg))
        obs_shape = tuple(env.observation_space.shape)
        agent = DrMAgent(obs_shape, env.action_space, precision.apply(cfg), device)
        if cfg.obs == "pixels":
            frame = (obs_shape[0] // cfg.frame_stack, *obs_shape[1:])
            buffer: NStepReplayBuffer = FrameStackReplayBuffer(frame, cfg.frame_stack, agent.action_dim, cfg.buffer_size,
                                                               seed=cfg.seed)
        else:
            buffer = NStepReplayBuffer(int(np.prod(obs_shape)), agent.action_dim, cfg.buffer_size, seed=cfg.seed)
        with closing(agent), closing(env), closing(eval_env):
            return run_off_policy(agent, env, eval_env, buffer, cfg, figures=plot_run) | {"agent": agent}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(DrMConfig, argv, description=__doc__.split("\n\n")[0])
    return print_summary(train(cfg), f"{cfg.algo} ({cfg.obs}) on {cfg.env}")


if __name__ == "__main__":
    main()
