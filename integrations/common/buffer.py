"""Replay buffer shared by every off-policy agent.

Preallocated float32 numpy storage; O(1) add and uniform sampling. ``terminated`` and
``truncated`` are kept apart: a time-limit end is not a terminal state, so a Bellman
target bootstraps through it (multiply the next value by ``1 - terminated`` only).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import torch

__all__ = ["Batch", "ReplayBuffer", "BATCH_FIELDS", "as_batch_tensor"]


def as_batch_tensor(array: npt.ArrayLike, device: torch.device | str = "cpu") -> torch.Tensor:
    """A sampled field as a tensor on ``device``: floating data in torch's default dtype
    (float32, a no-op on the float32 storage; float64 under ``--precision fp64``), other data
    (uint8 pixels, integer counts) as stored.

    Example:
        >>> as_batch_tensor(np.ones(2, np.float32)).dtype, as_batch_tensor(np.ones(2, np.uint8)).dtype
        (torch.float32, torch.uint8)
    """
    t = torch.as_tensor(array, device=device)
    return t.to(torch.get_default_dtype()) if t.is_floating_point() else t


class Batch(NamedTuple):
    """A minibatch of transitions as tensors on one device (rewards etc. shaped ``(B,)``)."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor


#: The stored fields, in :class:`Batch`'s order.
BATCH_FIELDS: tuple[str, ...] = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")


class ReplayBuffer:
    """Ring buffer of ``(s, a, r, s', terminated, truncated)`` with float32 storage.

    Args:
        obs_dim: length of the flat observation vector.
        action_dim: length of the action vector.
        capacity: number of transitions kept; the oldest are overwritten.
        seed: seed of the sampling RNG (saved with :meth:`state_dict`).
        obs_dtype: storage dtype of ``obs`` and ``next_obs`` (default ``float32``; e.g.
            ``int64`` for a buffer that stores frame indices, see
            :class:`~integrations.common.nstep.FrameStackReplayBuffer`).

    Example:
        >>> buf = ReplayBuffer(obs_dim=3, action_dim=2, capacity=4, seed=0)
        >>> for t in range(6):
        ...     buf.add([t, t, t], [0.1, 0.2], float(t), [t + 1] * 3, False, t == 5)
        >>> len(buf), buf.rewards[:4].tolist()      # oldest two overwritten
        (4, [4.0, 5.0, 2.0, 3.0])
        >>> buf.sample(8).obs.shape
        torch.Size([8, 3])
    """

    def __init__(self, obs_dim: int, action_dim: int, capacity: int, seed: int | None = None,
                 obs_dtype: npt.DTypeLike = np.float32) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.obs_dim, self.action_dim, self.capacity = int(obs_dim), int(action_dim), int(capacity)
        self.obs_dtype = np.dtype(obs_dtype)
        self.obs = np.zeros((capacity, obs_dim), dtype=self.obs_dtype)
        self.actions = np.zeros((capacity, action_dim), dtype=np.float32)
        self.rewards = np.zeros((capacity,), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=self.obs_dtype)
        self.terminated = np.zeros((capacity,), dtype=np.float32)
        self.truncated = np.zeros((capacity,), dtype=np.float32)
        self.pos = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: Any,
        action: Any,
        reward: Any,
        next_obs: Any,
        terminated: Any,
        truncated: Any,
    ) -> None:
        """Add one transition, or a batch of them (leading dimension = batch)."""
        obs = np.asarray(obs, dtype=self.obs_dtype)
        if obs.shape == (self.obs_dim,):  # one transition (every step of a training loop): row writes only
            i = self.pos
            self.obs[i] = obs
            self.actions[i] = np.asarray(action, dtype=np.float32).reshape(self.action_dim)
            self.rewards[i] = np.asarray(reward, dtype=np.float32).reshape(())
            self.next_obs[i] = np.asarray(next_obs, dtype=self.obs_dtype).reshape(self.obs_dim)
            self.terminated[i] = np.asarray(terminated, dtype=np.float32).reshape(())
            self.truncated[i] = np.asarray(truncated, dtype=np.float32).reshape(())
            self.pos = (i + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)
            return
        batched = obs.ndim == 2
        obs = obs.reshape(-1, self.obs_dim)
        n = obs.shape[0]
        values = {
            "obs": obs,
            "actions": np.asarray(action, dtype=np.float32).reshape(n, self.action_dim),
            "rewards": np.asarray(reward, dtype=np.float32).reshape(n),
            "next_obs": np.asarray(next_obs, dtype=self.obs_dtype).reshape(n, self.obs_dim),
            "terminated": np.asarray(terminated, dtype=np.float32).reshape(n),
            "truncated": np.asarray(truncated, dtype=np.float32).reshape(n),
        }
        if not batched and n != 1:
            raise ValueError(f"observation of shape {obs.shape} does not match obs_dim={self.obs_dim}")
        idx = (self.pos + np.arange(n)) % self.capacity
        for name, value in values.items():
            getattr(self, name)[idx] = value
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        """Uniformly sample ``batch_size`` transitions (with replacement)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(*(as_batch_tensor(getattr(self, f)[idx], device) for f in BATCH_FIELDS))

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (filled part only), position and RNG state."""
        state: dict[str, Any] = {f: getattr(self, f)[: self.size].copy() for f in BATCH_FIELDS}
        state.update(pos=self.pos, size=self.size, capacity=self.capacity, rng=self.rng.bit_generator.state)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a buffer saved by :meth:`state_dict` (same capacity and dimensions).

        Raises:
            ValueError: another capacity, size/position out of range, or a field whose shape
                does not fit (checked before anything is written, so the buffer is unchanged).
        """
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"checkpoint buffer capacity {state['capacity']} != {self.capacity}")
        size, pos = int(state["size"]), int(state["pos"])
        if not (0 <= size <= self.capacity and 0 <= pos < self.capacity):
            raise ValueError(f"checkpoint buffer has size {size} and position {pos} for a capacity of {self.capacity}")
        for f in BATCH_FIELDS:
            value = np.asarray(state[f])
            want = (size, *getattr(self, f).shape[1:])
            if value.shape != want:
                raise ValueError(f"checkpoint buffer field {f!r} has shape {value.shape}, this buffer needs {want}")
        for f in BATCH_FIELDS:
            getattr(self, f)[:size] = state[f]
        self.pos, self.size = int(state["pos"]), size
        self.rng.bit_generator.state = state["rng"]
