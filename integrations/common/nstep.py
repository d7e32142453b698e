"""n-step returns and frame-stacked pixel storage on top of :class:`ReplayBuffer`.

* :class:`NStepReplayBuffer`: the same ring buffer (transitions added in time order from
  one environment) plus :meth:`~NStepReplayBuffer.sample_nstep`, DrQ-v2's n-step target
  data: ``R = sum_{k<m} gamma^k r_{t+k}`` over the ``m <= n`` steps before the episode
  ends or the newest stored step, the observation ``s_{t+m}`` to bootstrap from and its
  discount ``gamma^m (1 - terminated)`` (a time-limit end bootstraps).
* :class:`FrameStackReplayBuffer`: the same for stacked pixel observations
  (``(stack * C, H, W)`` uint8, as :class:`~integrations.common.pixels.FlattenFrameStack`
  gives): each frame is stored once, ``obs``/``next_obs`` of the ring hold frame indices,
  and stacks are rebuilt when sampling. 84x84 RGB takes ~21 KB a step instead of ~127 KB
  for storing both stacks.

A checkpointed buffer reloaded for ``--resume`` marks its newest step as an episode end:
the loop starts a fresh episode after a resume, so n-step sums must not run across it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from integrations.common.buffer import ReplayBuffer, as_batch_tensor

__all__ = ["NStepBatch", "NStepReplayBuffer", "FrameStackReplayBuffer"]


class NStepBatch(NamedTuple):
    """n-step minibatch: ``target = rewards + discounts * V(next_obs)``."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor  # sum_{k<m} gamma^k r_{t+k}, shape (B,)
    next_obs: torch.Tensor  # s_{t+m}
    discounts: torch.Tensor  # gamma^m * (1 - terminated_{t+m-1}), shape (B,)
    steps: torch.Tensor  # m, shape (B,)


class NStepReplayBuffer(ReplayBuffer):
    """:class:`ReplayBuffer` with n-step sampling (DrQ-v2, Yarats et al. 2021, n = 3).

    Transitions must be added one at a time, in the order they happened, from a single
    environment (what :func:`~integrations.common.runtime.training.run_off_policy` does).

    Example:
        >>> buf = NStepReplayBuffer(obs_dim=1, action_dim=1, capacity=10, seed=0)
        >>> for t in range(4):   # one episode of 4 steps, rewards 1, 2, 3, 4
        ...     buf.add([t], [0.0], t + 1.0, [t + 1], t == 3, False)
        >>> b = buf.sample_nstep(64, n=3, gamma=0.5)
        >>> row = int((b.obs[:, 0] == 1).nonzero()[0])      # the step from s_1
        >>> b.rewards[row].item(), b.next_obs[row].tolist(), b.discounts[row].item()
        (4.5, [4.0], 0.0)
    """

    def add(self, obs: Any, action: Any, reward: Any, next_obs: Any, terminated: Any, truncated: Any) -> None:
        """Add one transition (the next one in time)."""
        if np.asarray(reward).size != 1:
            raise ValueError("NStepReplayBuffer takes one transition at a time, in time order")
        super().add(obs, action, reward, next_obs, terminated, truncated)

    def _sample_rows(self, batch_size: int) -> np.ndarray[Any, Any]:
        return self.rng.integers(0, self.size, size=batch_size)

    def _obs_tensor(self, rows: np.ndarray[Any, Any], field: str, device: torch.device | str) -> torch.Tensor:
        return as_batch_tensor(getattr(self, field)[rows], device)

    def sample_nstep(self, batch_size: int, n: int = 3, gamma: float = 0.99,
                     device: torch.device | str = "cpu") -> NStepBatch:
        """Sample ``batch_size`` start steps uniformly; return their n-step returns."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        start = self._sample_rows(batch_size)
        newest = (self.pos - 1) % self.capacity
        ahead = (newest - start) % self.capacity  # stored steps after the start step
        rewards = np.zeros(batch_size, dtype=np.float64)
        last = start.copy()
        steps = np.zeros(batch_size, dtype=np.int64)
        alive = np.ones(batch_size, dtype=bool)
        for k in range(n):
            row = (start + k) % self.capacity
            take = alive & (k <= ahead)
            rewards[take] += gamma**k * self.rewards[row[take]]
            last[take] = row[take]
            steps[take] += 1
            ended = (self.terminated[row] > 0) | (self.truncated[row] > 0)
            alive &= take & ~ended
        discounts = gamma**steps * (1.0 - self.terminated[last])
        return NStepBatch(
            obs=self._obs_tensor(start, "obs", device),
            actions=as_batch_tensor(self.actions[start], device),
            rewards=as_batch_tensor(rewards.astype(np.float32, copy=False), device),
            next_obs=self._obs_tensor(last, "next_obs", device),
            discounts=as_batch_tensor(np.asarray(discounts, dtype=np.float32), device),
            steps=torch.as_tensor(steps, device=device),
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a checkpoint; its newest step becomes an episode end (see the module doc)."""
        super().load_state_dict(state)
        if self.size:
            newest = (self.pos - 1) % self.capacity
            if not self.terminated[newest]:
                self.truncated[newest] = 1.0


class FrameStackReplayBuffer(NStepReplayBuffer):
    """n-step replay of frame-stacked pixel observations, each frame stored once.

    Observations are ``(stack * C, H, W)`` uint8 arrays whose channels are the ``stack``
    most recent frames, oldest first. The ring's ``obs``/``next_obs`` columns hold the
    indices of those frames (int64, ever-increasing) in a frame ring of
    ``frame_capacity`` slots (default ``capacity + capacity // 8 + 4 * stack``): one
    frame per step plus ``stack`` at every episode start. A step whose frames have been
    overwritten (only possible with episodes much shorter than ``8 * stack`` steps) is
    not sampled.

    Args:
        frame_shape: ``(C, H, W)`` of one frame.
        stack: frames per observation.
        action_dim, capacity, seed: as for :class:`ReplayBuffer`.
        frame_capacity: slots of the frame ring.

    Example:
        >>> buf = FrameStackReplayBuffer((1, 2, 2), stack=2, action_dim=1, capacity=8, seed=0)
        >>> frame = lambda v: np.full((1, 2, 2), v, np.uint8)
        >>> obs = np.concatenate([frame(0), frame(0)])          # reset: first frame repeated
        >>> for t in range(3):
        ...     nxt = np.concatenate([obs[1:], frame(t + 1)])
        ...     buf.add(obs, [0.0], 1.0, nxt, False, t == 2)
        ...     obs = nxt
        >>> b = buf.sample_nstep(16, n=1)
        >>> b.obs.shape, b.obs.dtype
        (torch.Size([16, 2, 2, 2]), torch.uint8)
        >>> sorted({tuple(o[:, 0, 0].tolist()) for o in b.obs})
        [(0, 0), (0, 1), (1, 2)]
        >>> len(buf), buf.frames_stored
        (3, 5)
    """

    def __init__(self, frame_shape: tuple[int, int, int], stack: int, action_dim: int, capacity: int,
                 seed: int | None = None, frame_capacity: int | None = None) -> None:
        if stack < 1 or len(frame_shape) != 3:
            raise ValueError(f"need stack >= 1 and frame_shape (C, H, W), got {stack}, {frame_shape}")
        super().__init__(obs_dim=stack, action_dim=action_dim, capacity=capacity, seed=seed, obs_dtype=np.int64)
        self.frame_shape, self.stack = tuple(int(x) for x in frame_shape), int(stack)
        self.frame_capacity = int(frame_capacity or capacity + capacity // 8 + 4 * stack)
        if self.frame_capacity < capacity + stack:
            raise ValueError(f"frame_capacity must be >= capacity + stack = {capacity + stack}")
        self.frames = np.zeros((self.frame_capacity, *self.frame_shape), dtype=np.uint8)
        self.frames_stored = 0  # frames ever written (the next frame's index)
        self._open: np.ndarray[Any, Any] | None = None  # frame indices of the current episode's last obs

    def _check(self, x: Any, what: str) -> np.ndarray[Any, Any]:
        x = np.asarray(x)
        c, h, w = self.frame_shape
        if x.shape != (self.stack * c, h, w):
            raise ValueError(f"{what} has shape {x.shape}, expected {(self.stack * c, h, w)} (stack x C, H, W)")
        frames: np.ndarray[Any, Any] = x.reshape(self.stack, c, h, w)
        return frames

    def _write(self, frame: np.ndarray[Any, Any]) -> int:
        idx = self.frames_stored
        self.frames[idx % self.frame_capacity] = frame
        self.frames_stored += 1
        return idx

    def add(self, obs: Any, action: Any, reward: Any, next_obs: Any, terminated: Any, truncated: Any) -> None:
        """Add one step; at an episode start the observation's frames are stored too."""
        o, nxt = self._check(obs, "obs"), self._check(next_obs, "next_obs")
        if self._open is None:
            obs_ids = np.array([self._write(f) for f in o], dtype=np.int64)
        else:
            obs_ids = self._open
        next_ids = np.concatenate([obs_ids[1:], [self._write(nxt[-1])]])
        super().add(obs_ids, action, reward, next_ids, terminated, truncated)
        self._open = None if (terminated or truncated) else next_ids

    def _sample_rows(self, batch_size: int) -> np.ndarray[Any, Any]:
        oldest_frame = self.frames_stored - self.frame_capacity
        rows = super()._sample_rows(batch_size)
        for _ in range(100):
            bad = self.obs[rows, 0] < oldest_frame
            if not bad.any():
                return rows
            rows[bad] = super()._sample_rows(int(bad.sum()))
        raise RuntimeError("frame ring too small for these episodes: raise frame_capacity")

    def _obs_tensor(self, rows: np.ndarray[Any, Any], field: str, device: torch.device | str) -> torch.Tensor:
        ids = getattr(self, field)[rows] % self.frame_capacity  # (B, stack)
        frames = self.frames[ids]  # (B, stack, C, H, W)
        b, _, c, h, w = frames.shape
        return torch.as_tensor(frames.reshape(b, self.stack * c, h, w), device=device)

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Any:
        """One-step transitions with pixel observations (``sample_nstep`` with ``n=1``)."""
        return self.sample_nstep(batch_size, n=1, gamma=1.0, device=device)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        live = min(self.frames_stored, self.frame_capacity)
        first = self.frames_stored - live
        slots = np.arange(first, self.frames_stored) % self.frame_capacity
        state.update(frames=self.frames[slots].copy(), frames_stored=self.frames_stored,
                     frame_capacity=self.frame_capacity, open=self._open)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["frame_capacity"]) != self.frame_capacity:
            raise ValueError(f"checkpoint frame_capacity {state['frame_capacity']} != {self.frame_capacity}")
        super().load_state_dict(state)
        self.frames_stored = int(state["frames_stored"])
        live = len(state["frames"])
        slots = np.arange(self.frames_stored - live, self.frames_stored) % self.frame_capacity
        self.frames[slots] = state["frames"]
        self._open = None  # the loop starts a fresh episode after a resume
