"""Random network distillation (RND, Burda et al. 2018), an intrinsic reward for any off-policy agent.

RND ("Exploration by Random Network Distillation", Burda, Edwards, Storkey and Klimov,
ICLR 2019, arXiv:1810.12894) rewards novel states by the error of a *predictor* network
``f_hat`` trained to imitate a fixed, randomly initialised *target* network ``f``:

    r_int(s') = mean_k (f_hat(x)_k - f(x)_k)^2,   x = clip((s' - mu) / sigma, -5, 5)

(the paper's Section 2.2; its code's ``tf.reduce_mean(tf.square(X_r - X_r_hat), -1)``).
States seen often are predicted well, so their bonus falls as the predictor trains;
novel states keep a high error. As in the paper (Section 2.4, "Reward and observation
normalization"), observations are whitened by running mean and variance and clipped to
[-5, 5], and the intrinsic reward is divided by a running standard deviation (the paper
divides by the std of the *discounted intrinsic return* of its on-policy rollouts; an
off-policy buffer has no rollouts in order, so here it is the std of the intrinsic
rewards themselves, not mean-subtracted, as the paper's code does for its reward).

What this module holds:

* :class:`RunningMeanStd`: running mean and variance by the parallel algorithm of Chan,
  Golub and LeVeque (1979), as the RND code's (and openai/baselines') ``RunningMeanStd``;
* :class:`RND`: target, predictor (Adam), observation and reward statistics, one
  ``state_dict`` for all of it;
* :class:`IntrinsicRewardBuffer`: a wrapper around an agent's replay buffer whose
  :meth:`~IntrinsicRewardBuffer.sample` returns the batch with
  ``rewards + coef * r_int(next_obs)`` and trains the predictor on that batch, while
  :meth:`~IntrinsicRewardBuffer.add` and the buffer's state go to the wrapped buffer.
  The **stored** reward stays the environment's; only the sampled batch, i.e. what the
  critic's Bellman target reads, carries the bonus. Anything fed from the environment's
  transitions directly (ACE's causal model, which ``agent.observe`` feeds) sees the
  environment's reward only.

Simplifications against the paper (an on-policy PPO agent on Atari): one critic learns the
sum of extrinsic and intrinsic rewards with the task's ``1 - terminated`` (the paper has
two value heads and treats the intrinsic stream as non-episodic); MLPs instead of CNNs;
the predictor is trained on every sampled batch (the paper trains on a random 25 % of
each rollout's samples to slow it with many parallel environments).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.networks import adam, mlp, orthogonal_init_

__all__ = ["RunningMeanStd", "RND", "IntrinsicRewardBuffer"]


def _stats_dtype(device: torch.device) -> torch.dtype:
    """float64 for the running statistics, except on MPS (which has no float64)."""
    return torch.float32 if device.type == "mps" else torch.float64


class RunningMeanStd:
    """Running mean and (population) variance of a stream of values of shape ``shape``.

    The parallel update of Chan, Golub and LeVeque (1979), as ``RunningMeanStd`` of the RND
    code (and openai/baselines): for a batch of ``n`` values with mean ``m_b`` and variance
    ``v_b``, ``delta = m_b - mean``, ``N = count + n``,
    ``mean += delta * n / N`` and ``var = (var * count + v_b * n + delta^2 * count * n / N) / N``.
    It starts at mean 0, variance 1 and a pseudo-count ``epsilon`` (1e-4, the RND code's), so
    the first batch sets the statistics almost alone and nothing is divided by zero.

    Kept as tensors (float64; float32 on MPS) on ``device`` so that updating from a batch
    on a GPU forces no device sync.

    Example:
        >>> rms = RunningMeanStd(shape=(2,), epsilon=0.0)
        >>> rms.update(torch.tensor([[1.0, 0.0], [3.0, 0.0]]))
        >>> rms.update(torch.tensor([[5.0, 6.0]]))
        >>> rms.mean.tolist(), rms.var.tolist(), rms.count
        ([3.0, 2.0], [2.6666666666666665, 8.0], 3.0)
    """

    def __init__(self, shape: Sequence[int] = (), epsilon: float = 1e-4, device: torch.device | str = "cpu") -> None:
        if not (epsilon >= 0.0 and math.isfinite(epsilon)):
            raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon}")
        self.shape = tuple(int(s) for s in shape)
        self.device = torch.device(device)
        self.dtype = _stats_dtype(self.device)
        self.mean = torch.zeros(self.shape, dtype=self.dtype, device=self.device)
        self.var = torch.ones(self.shape, dtype=self.dtype, device=self.device)
        self.count = float(epsilon)

    @property
    def std(self) -> torch.Tensor:
        """``sqrt(var)``."""
        return self.var.sqrt()

    def update(self, x: torch.Tensor | np.ndarray[Any, Any]) -> None:
        """Fold a batch ``x`` of shape ``(n, *shape)`` (or one value of shape ``shape``) in."""
        x = torch.as_tensor(x, device=self.device).to(self.dtype)
        if x.shape == self.shape:
            x = x.unsqueeze(0)
        if tuple(x.shape[1:]) != self.shape:
            raise ValueError(f"RunningMeanStd of shape {self.shape} got values of shape {tuple(x.shape)}")
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(dim=0)
        batch_var = x.var(dim=0, unbiased=False)
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * (n / total)
        self.var = (self.var * self.count + batch_var * n + delta.square() * (self.count * n / total)) / total
        self.count = total

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.detach().cpu().clone(), "var": self.var.detach().cpu().clone(), "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s values.

        Raises:
            ValueError: statistics of another shape (nothing is changed then).
        """
        mean, var = torch.as_tensor(state["mean"]), torch.as_tensor(state["var"])
        if tuple(mean.shape) != self.shape or tuple(var.shape) != self.shape:
            raise ValueError(f"running statistics of shape {tuple(mean.shape)} / {tuple(var.shape)} do not fit "
                             f"shape {self.shape}")
        self.mean = mean.to(self.device, self.dtype)
        self.var = var.to(self.device, self.dtype)
        self.count = float(state["count"])


class RND:
    """Random network distillation: a fixed random target ``f``, a trained predictor
    ``f_hat``, running observation and intrinsic-reward statistics (see the module docstring).

    Args:
        obs_dim: flat observation size.
        hidden: units per hidden layer of target and predictor.
        layers: hidden layers of target and predictor (ReLU).
        features: output size of both networks (the embedding the predictor imitates).
        lr: Adam learning rate of the predictor (the RND paper's: 1e-4).
        obs_clip: whitened observations are clipped to ``[-obs_clip, obs_clip]`` (paper: 5).
        device: torch device of the networks and statistics.
        seed: seed of both networks' initialisation (drawn in a forked RNG: building an RND
            leaves the global torch RNG as it was). Orthogonal weights with gain sqrt(2) and
            zero biases, as the RND code.

    Example:
        >>> rnd = RND(obs_dim=3, hidden=16, features=8, seed=0)
        >>> obs = torch.randn(32, 3)
        >>> rnd.observe(obs)
        >>> before = rnd.prediction_error(obs).mean()
        >>> for _ in range(50):
        ...     _ = rnd.train_step(obs)
        >>> bool(rnd.prediction_error(obs).mean() < before)
        True
    """

    def __init__(self, obs_dim: int, *, hidden: int = 256, layers: int = 2, features: int = 128, lr: float = 1e-4,
                 obs_clip: float = 5.0, device: torch.device | str = "cpu", seed: int = 0) -> None:
        for name, value in (("obs_dim", obs_dim), ("hidden", hidden), ("features", features)):
            if int(value) < 1:
                raise ValueError(f"RND {name} must be >= 1, got {value}")
        if int(layers) < 0:
            raise ValueError(f"RND layers must be >= 0, got {layers}")
        if not (lr > 0.0 and math.isfinite(lr)):
            raise ValueError(f"RND lr must be a finite number > 0, got {lr}")
        if not obs_clip > 0.0:
            raise ValueError(f"RND obs_clip must be > 0, got {obs_clip}")
        self.obs_dim, self.obs_clip, self.device = int(obs_dim), float(obs_clip), torch.device(device)
        sizes = (int(hidden),) * int(layers)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.target = orthogonal_init_(mlp(self.obs_dim, int(features), sizes), hidden_gain=math.sqrt(2.0))
            self.predictor = orthogonal_init_(mlp(self.obs_dim, int(features), sizes), hidden_gain=math.sqrt(2.0))
        self.target = self.target.to(self.device).requires_grad_(False)  # f: fixed for good
        self.predictor = self.predictor.to(self.device)
        self.opt = adam(self.predictor.parameters(), lr)
        self.obs_rms = RunningMeanStd((self.obs_dim,), device=self.device)
        self.reward_rms = RunningMeanStd((), device=self.device)
        self.train_steps = 0
        # the last batch's numbers, as tensors (read by progress() at log time only)
        self._last: dict[str, torch.Tensor] = {}

    # -- normalisation -----------------------------------------------------------------
    def observe(self, obs: torch.Tensor | np.ndarray[Any, Any]) -> None:
        """Fold observations (one ``(obs_dim,)`` or a batch ``(n, obs_dim)``) into the
        running observation statistics (the paper: every observation the agent sees)."""
        x = obs if isinstance(obs, torch.Tensor) else torch.as_tensor(np.asarray(obs, dtype=np.float32))
        self.obs_rms.update(x.reshape(-1, self.obs_dim))

    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """``clip((obs - mu) / sigma, -obs_clip, obs_clip)`` in float32 (sigma floored at 1e-8)."""
        obs = obs.to(self.device, self.obs_rms.dtype)
        x = (obs - self.obs_rms.mean) / self.obs_rms.std.clamp_min(1e-8)
        return x.clamp(-self.obs_clip, self.obs_clip).float()

    # -- the bonus ---------------------------------------------------------------------
    def _error(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.normalize_obs(obs)
        err: torch.Tensor = (self.predictor(x) - self.target(x)).square().mean(dim=-1)
        return err

    @torch.no_grad()
    def prediction_error(self, obs: torch.Tensor) -> torch.Tensor:
        """The raw bonus ``mean_k (f_hat(x)_k - f(x)_k)^2`` per row of ``obs``, shape ``(B,)``
        (statistics unchanged)."""
        return self._error(obs)

    @torch.no_grad()
    def intrinsic_reward(self, obs: torch.Tensor, update_stats: bool = True) -> torch.Tensor:
        """The normalised bonus ``prediction_error(obs) / sigma_int``, shape ``(B,)``, float32.

        With ``update_stats`` the batch's raw errors first enter the running reward
        statistics (the RND code updates them with a rollout's rewards, then divides that
        rollout's rewards), so ``sigma_int`` includes this batch.
        """
        err = self._error(obs)
        if update_stats:
            self.reward_rms.update(err)
        reward = (err.to(self.reward_rms.dtype) / self.reward_rms.std.clamp_min(1e-8)).float()
        self._last["intrinsic"], self._last["raw_error"] = reward.mean(), err.mean()
        return reward

    def train_step(self, obs: torch.Tensor) -> torch.Tensor:
        """One Adam step of the predictor on ``mean_B prediction_error(obs)``; returns the loss (detached)."""
        loss = self._error(obs).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]  # torch 2.13's Tensor.backward has no annotations
        self.opt.step()
        self.train_steps += 1
        self._last["loss"] = loss.detach()
        return self._last["loss"]

    # -- reporting and checkpoints --------------------------------------------------------
    def progress(self) -> dict[str, float]:
        """``rnd/intrinsic`` (the mean normalised bonus of the last batch) and ``rnd/error``
        (its mean raw prediction error, which is also the predictor's loss on that batch
        before its step), once a bonus was computed; read at log time only."""
        names = {"intrinsic": "rnd/intrinsic", "raw_error": "rnd/error"}
        return {names[k]: float(v) for k, v in self._last.items() if k in names}

    def state_dict(self) -> dict[str, Any]:
        """Target and predictor weights, the predictor's Adam state, both running statistics
        and the step count: everything a resumed run needs to continue exactly."""
        return {
            "target": self.target.state_dict(), "predictor": self.predictor.state_dict(),
            "opt": self.opt.state_dict(), "obs_rms": self.obs_rms.state_dict(),
            "reward_rms": self.reward_rms.state_dict(), "train_steps": self.train_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s values.

        Raises:
            ValueError: a state of another observation size.
            RuntimeError: networks of other sizes (torch's message).
        """
        saved_dim = tuple(torch.as_tensor(state["obs_rms"]["mean"]).shape)
        if saved_dim != (self.obs_dim,):
            raise ValueError(f"RND state for observations of shape {saved_dim} does not fit obs_dim {self.obs_dim}")
        self.target.load_state_dict(state["target"])
        self.predictor.load_state_dict(state["predictor"])
        self.opt.load_state_dict(state["opt"])
        self.obs_rms.load_state_dict(state["obs_rms"])
        self.reward_rms.load_state_dict(state["reward_rms"])
        self.train_steps = int(state["train_steps"])


class IntrinsicRewardBuffer:
    """A replay buffer whose sampled batches carry RND's bonus: ``r + coef * r_int(s')``.

    ``add`` folds ``next_obs`` into the RND's observation statistics and stores the
    transition, with the environment's reward, in the wrapped buffer. ``sample`` draws a
    batch from the wrapped buffer, computes the normalised bonus of its ``next_obs`` (before
    this batch's predictor step), trains the predictor one step on the same ``next_obs``
    (``train=True``) and returns the batch with ``rewards + coef * r_int``. So the stored
    reward stays the environment's: the causal model of ACE (fed in ``agent.observe`` by
    the loop, from the environment's transition) sees the environment's reward only, and
    only the Bellman targets computed from sampled batches see the bonus.

    ``state_dict`` / ``load_state_dict`` are the wrapped buffer's: the RND's own state is
    checkpointed by whoever owns it (``integrations.sac_ace.SACAgent`` puts it in the
    agent's ``state_dict``). Other attributes (``size``, ``rewards``, ``capacity``...) are the
    wrapped buffer's too.

    Args:
        buffer: the agent's replay buffer.
        rnd: the intrinsic-reward model.
        coef: weight of the bonus (0: the environment's reward, the predictor still trains).
        train: train the predictor on every sampled batch.

    Example:
        >>> buf = IntrinsicRewardBuffer(ReplayBuffer(2, 1, 8, seed=0), RND(2, hidden=8, features=4), coef=0.5)
        >>> buf.add([0.0, 1.0], [0.1], 1.0, [1.0, 2.0], False, False)
        >>> buf.rewards[:1].tolist(), bool(buf.sample(4).rewards.min() > 1.0)  # stored: 1.0; sampled: 1.0 + bonus
        ([1.0], True)
    """

    def __init__(self, buffer: ReplayBuffer, rnd: RND, coef: float = 1.0, train: bool = True) -> None:
        if not (coef >= 0.0 and math.isfinite(coef)):
            raise ValueError(f"intrinsic reward coef must be a finite number >= 0, got {coef}")
        if rnd.obs_dim != buffer.obs_dim:
            raise ValueError(f"RND of obs_dim {rnd.obs_dim} for a buffer of obs_dim {buffer.obs_dim}")
        self.buffer, self.rnd, self.coef, self.train = buffer, rnd, float(coef), bool(train)

    def __len__(self) -> int:
        return len(self.buffer)

    def __getattr__(self, name: str) -> Any:
        if name == "buffer":  # not set yet (copy / unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.buffer, name)

    def add(self, obs: Any, action: Any, reward: Any, next_obs: Any, terminated: Any, truncated: Any) -> None:
        """Update the RND's observation statistics with ``next_obs``, then store the
        transition (the environment's reward, unchanged) in the wrapped buffer."""
        self.rnd.observe(np.asarray(next_obs, dtype=np.float32))
        self.buffer.add(obs, action, reward, next_obs, terminated, truncated)

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        """The wrapped buffer's batch with ``rewards + coef * r_int(next_obs)``; then one
        predictor step on that batch (when ``train``)."""
        batch = self.buffer.sample(batch_size, device)
        bonus = self.rnd.intrinsic_reward(batch.next_obs).to(batch.rewards.device)
        if self.train:
            self.rnd.train_step(batch.next_obs)
        return batch._replace(rewards=batch.rewards + self.coef * bonus)

    def state_dict(self) -> dict[str, Any]:
        """The wrapped buffer's state (the RND's is its owner's to save)."""
        return self.buffer.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.buffer.load_state_dict(state)
