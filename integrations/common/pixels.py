"""Pixel observations of DeepMind Control tasks and DrQ's random-shift augmentation.

* :func:`make_pixel_env`: ``make_env("dmc/<domain>-<task>", ...)`` (state env, action
  repeat, seeding) rendered off-screen at ``size x size`` and frame-stacked with
  gymnasium's ``FrameStackObservation`` (padding with the reset frame, as DrQ-v2 does);
  observations are ``(stack * 3, size, size)`` uint8, oldest frame first.
* :class:`PixelObservation`: the rendering wrapper (``physics.render`` of dm_control).
* :class:`FlattenFrameStack`: ``(stack, C, H, W) -> (stack * C, H, W)``.
* :class:`RandomShift`: DrQ's augmentation (Kostrikov et al. 2020; Yarats et al. 2021):
  pad by ``pad`` pixels (replicating the border) and crop a random ``H x W`` window, i.e.
  shift each image by an integer in ``[-pad, pad]`` along each axis.

Rendering backend. MuJoCo picks its OpenGL backend once, from ``MUJOCO_GL``, when
dm_control's renderer is first imported. :func:`configure_rendering` (called by
:func:`make_pixel_env`) sets ``MUJOCO_GL`` only when it is unset: ``egl`` where CUDA is
available (GPU rendering), ``osmesa`` otherwise (CPU; needs Debian's ``libosmesa6``,
about 15-30 frames/s at 84x84). If dm_control's renderer was already imported with
another backend in this process (for instance by a state-only DMC env built first, which
leaves ``MUJOCO_GL`` unset and lets dm_control try GLFW), it raises with what to do: set
``MUJOCO_GL`` before starting Python, or build pixel envs in a fresh process (the tests do).
Importing this module changes nothing.
"""

from __future__ import annotations

import os
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from integrations.common.envs import DMC_PREFIX, make_env

__all__ = ["configure_rendering", "PixelObservation", "FlattenFrameStack", "make_pixel_env", "RandomShift"]

_BACKENDS = ("egl", "osmesa", "glfw")


def configure_rendering(backend: str | None = None) -> str:
    """Choose MuJoCo's off-screen OpenGL backend before dm_control renders (see module doc).

    Args:
        backend: ``"egl"``, ``"osmesa"`` or ``"glfw"``; None: keep ``MUJOCO_GL`` if set,
            else ``egl`` with CUDA, ``osmesa`` without.

    Returns:
        The backend in use.

    Raises:
        RuntimeError: dm_control's renderer is already loaded with a different backend.
        ValueError: an unknown backend name.
    """
    if backend is not None and backend not in _BACKENDS:
        raise ValueError(f"unknown rendering backend {backend!r}; choose one of {_BACKENDS}")
    wanted = backend or os.environ.get("MUJOCO_GL") or ("egl" if torch.cuda.is_available() else "osmesa")
    loaded = sys.modules.get("dm_control._render")
    if loaded is not None:
        active = getattr(loaded, "BACKEND", None)
        if active != wanted:
            raise RuntimeError(
                f"dm_control's renderer is already loaded in this process with backend {active!r}, not {wanted!r}. "
                f"Start Python with MUJOCO_GL={wanted} set (e.g. `MUJOCO_GL={wanted} python ...`), or build pixel "
                "environments in a fresh process before any state-based DMC env."
            )
        return wanted
    os.environ["MUJOCO_GL"] = wanted  # dm_control sets PYOPENGL_PLATFORM to match
    return wanted


class PixelObservation(gym.ObservationWrapper):
    """Replaces a DMC env's state observation by an RGB frame ``(3, height, width)`` uint8.

    Renders ``physics.render(height, width, camera_id)`` of the underlying
    :class:`~integrations.common.envs.DMCEnv` after every reset and step. The state is
    kept in ``info["state"]`` on steps.
    """

    def __init__(self, env: gym.Env, height: int = 84, width: int = 84, camera_id: int = 0) -> None:
        super().__init__(env)
        dm_env = getattr(env.unwrapped, "dm_env", None)
        if dm_env is None:
            raise TypeError(f"PixelObservation needs a DeepMind Control env (DMCEnv), got {env.unwrapped!r}")
        self._physics = dm_env.physics
        self.height, self.width, self.camera_id = int(height), int(width), int(camera_id)
        self.observation_space = spaces.Box(0, 255, (3, self.height, self.width), np.uint8)

    def observation(self, observation: Any) -> np.ndarray[Any, Any]:
        frame = self._physics.render(height=self.height, width=self.width, camera_id=self.camera_id)
        return np.ascontiguousarray(frame.transpose(2, 0, 1))

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        state, reward, terminated, truncated, info = self.env.step(action)
        return self.observation(state), reward, terminated, truncated, {**info, "state": state}

    def close(self) -> None:
        try:
            self._physics.free()  # frees the OpenGL context now, not at interpreter exit
        finally:
            super().close()


class FlattenFrameStack(gym.ObservationWrapper):
    """``(stack, C, H, W)`` frames (``FrameStackObservation``) -> ``(stack * C, H, W)``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        if not (isinstance(space, spaces.Box) and len(space.shape) == 4):
            raise TypeError(f"FlattenFrameStack needs stacked frames, a Box of shape (stack, C, H, W); got {space}")
        s, c, h, w = space.shape
        self.observation_space = spaces.Box(0, 255, (s * c, h, w), space.dtype)

    def observation(self, observation: Any) -> np.ndarray[Any, Any]:
        obs = np.asarray(observation)
        return obs.reshape(-1, *obs.shape[2:])


def make_pixel_env(
    name: str,
    seed: int | None = None,
    *,
    size: int = 84,
    frame_stack: int = 3,
    action_repeat: int = 2,
    camera_id: int | None = None,
    task_seed: int | None = None,
    max_episode_steps: int | None = None,
    backend: str | None = None,
) -> gym.Env:
    """A pixel-based DeepMind Control env with DrQ-v2's settings by default.

    Args:
        name: ``dmc/<domain>-<task>``.
        seed: as for :func:`~integrations.common.envs.make_env`.
        size: frame height and width (DrQ-v2 / DrM: 84).
        frame_stack: frames per observation (3).
        action_repeat: control steps per agent step (2).
        camera_id: default 2 for quadruped, else 0 (DrQ-v2's choice).
        task_seed: accepted for symmetry with ``make_env`` (DMC has no fixed task).
        max_episode_steps: optional earlier truncation, in agent steps.
        backend: rendering backend, see :func:`configure_rendering`.

    Returns:
        An env with ``(frame_stack * 3, size, size)`` uint8 observations and the task's
        actions rescaled to ``[-1, 1]``.
    """
    if not name.startswith(DMC_PREFIX):
        raise ValueError(f"pixel observations are implemented for DeepMind Control ('dmc/...'), got {name!r}")
    if frame_stack < 1 or size < 1:
        raise ValueError(f"need frame_stack >= 1 and size >= 1, got {frame_stack}, {size}")
    configure_rendering(backend)
    env = make_env(name, seed, action_repeat=action_repeat, max_episode_steps=max_episode_steps,
                   normalize_actions=True, task_seed=task_seed)
    if camera_id is None:
        camera_id = 2 if name[len(DMC_PREFIX):].startswith("quadruped") else 0
    env = PixelObservation(env, size, size, camera_id)
    env = gym.wrappers.FrameStackObservation(env, frame_stack)
    return FlattenFrameStack(env)


class RandomShift(nn.Module):
    """DrQ's random shift: replicate-pad by ``pad`` and crop back at a random offset.

    Every image of the batch gets its own integer shift ``(dy, dx)`` in ``[-pad, pad]^2``
    (DrQ-v2 does the same with ``grid_sample``; this indexes the padded image directly,
    so a shifted image is exactly a translated copy with replicated borders).

    Args:
        pad: maximum shift in pixels (DrQ-v2 / DrM: 4).

    Example:
        >>> x = torch.arange(16.0).reshape(1, 1, 4, 4)
        >>> aug = RandomShift(pad=1)
        >>> y, (dy, dx) = aug(x, return_shifts=True)
        >>> y.shape == x.shape, -1 <= int(dy[0]) <= 1
        (True, True)
    """

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        if pad < 0:
            raise ValueError(f"pad must be >= 0, got {pad}")
        self.pad = int(pad)

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None,
                return_shifts: bool = False) -> Any:
        if x.dim() != 4:
            raise ValueError(f"RandomShift takes (B, C, H, W) images, got shape {tuple(x.shape)}")
        x = x.float()
        b, c, h, w = x.shape
        p = self.pad
        padded = F.pad(x, (p, p, p, p), mode="replicate") if p else x
        off = torch.randint(0, 2 * p + 1, (2, b), generator=generator, device="cpu").to(x.device)
        rows = off[0, :, None] + torch.arange(h, device=x.device)  # (B, H)
        cols = off[1, :, None] + torch.arange(w, device=x.device)  # (B, W)
        batch = torch.arange(b, device=x.device)[:, None, None]
        out = padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]]  # (B, H, W, C)
        out = out.permute(0, 3, 1, 2).contiguous()
        return (out, (off[0] - p, off[1] - p)) if return_shifts else out
