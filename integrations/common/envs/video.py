"""Videos of evaluation episodes (the agents' ``--capture-video``), through gymnasium's
:class:`~gymnasium.wrappers.RecordVideo`.

* :func:`check_video` runs before training starts: moviepy importable (``pip install
  'ace-plug[video]'``), and the environment, built with ``render_mode="rgb_array"``, really
  renders a frame (a throw-away copy is reset and rendered once, so the environments the
  run uses are untouched). Whatever is missing is a :class:`VideoUnavailableError` at start,
  never a failure in the middle of training.
* :func:`configure_video_rendering`: MuJoCo renders off-screen through ``MUJOCO_GL``; when it
  is unset it is set (before any MuJoCo or dm_control renderer is made): ``egl`` where CUDA is
  available, else ``osmesa`` where libOSMesa is installed (Debian's ``libosmesa6``), else
  ``egl`` (Mesa's software EGL).
* :class:`EvaluationVideo`: a ``RecordVideo`` that records only the episodes it is told to
  (:meth:`EvaluationVideo.record_next_episode`, the loop's first episode of each evaluation)
  and writes each video when its episode ends. Rendering reads the simulator's state and
  changes none of it, so evaluation numbers are the same with and without videos.
"""

from __future__ import annotations

import ctypes.util
import importlib
import os
import warnings
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

__all__ = ["VIDEO_FOLDER", "EvaluationVideo", "VideoUnavailableError", "check_video", "configure_video_rendering",
           "video_name"]

#: The run directory's folder of the videos.
VIDEO_FOLDER = "videos"
#: How to install what videos need.
_INSTALL = "pip install 'ace-plug[video]' (moviepy)"
#: What MuJoCo needs to render on a machine without a display.
_MUJOCO_HINT = ("MuJoCo renders off-screen with MUJOCO_GL=egl (a GPU driver, or Mesa's libegl1) or MUJOCO_GL=osmesa "
                "(apt-get install libosmesa6)")


class VideoUnavailableError(RuntimeError):
    """``--capture-video`` cannot work here: moviepy is missing or the environment does not render."""


def video_name(step: int) -> str:
    """The file stem of the video of the evaluation at ``step``: ``eval-step00010000``.

    >>> video_name(10_000)
    'eval-step00010000'
    """
    return f"eval-step{int(step):08d}"


def configure_video_rendering() -> str | None:
    """Set ``MUJOCO_GL`` for off-screen rendering when it is unset (see the module notes);
    returns the backend it set, or None when ``MUJOCO_GL`` was set already."""
    if os.environ.get("MUJOCO_GL"):
        return None
    import torch

    if torch.cuda.is_available():
        backend = "egl"
    else:
        backend = "osmesa" if ctypes.util.find_library("OSMesa") else "egl"
    os.environ["MUJOCO_GL"] = backend
    return backend


def _require_moviepy() -> None:
    try:
        importlib.import_module("moviepy")
    except ImportError as err:
        raise VideoUnavailableError(f"--capture-video needs moviepy, which cannot be imported: {_INSTALL}") from err


def check_video(build: Any, name: str) -> tuple[int, int]:
    """Check before training that videos of ``name`` can be written: moviepy is importable and
    ``build()`` (a fresh copy of the environment, made with ``render_mode="rgb_array"``)
    renders an RGB frame after a reset. The copy is closed again. Returns the frame's
    ``(height, width)``.

    Raises:
        VideoUnavailableError: moviepy is missing, or the environment cannot be built for
            rendering or does not render (the message says what to do).
    """
    _require_moviepy()
    try:
        with warnings.catch_warnings():  # gymnasium warns of a render mode the env lacks: said below, as an error
            warnings.filterwarnings("ignore", message=".*not in the possible render_modes.*")
            env = build()
    except VideoUnavailableError:
        raise
    except Exception as err:  # any failure to build it for rendering is reported as such
        raise VideoUnavailableError(
            f"--capture-video: {name} cannot be built to render rgb_array frames ({type(err).__name__}: {err})"
        ) from err
    try:
        if env.render_mode != "rgb_array":
            raise VideoUnavailableError(
                f"--capture-video: {name} does not render rgb_array frames (its render_mode is {env.render_mode!r}; "
                f"render modes it declares: {env.metadata.get('render_modes', [])})"
            )
        declared = list(env.metadata.get("render_modes") or [])
        if "rgb_array" not in declared:
            raise VideoUnavailableError(
                f"--capture-video: {name} does not render rgb_array frames (render modes it declares: {declared})"
            )
        try:
            env.reset(seed=0)
            frame = env.render()
        except Exception as err:  # an OpenGL backend that does not load raises many kinds
            raise VideoUnavailableError(
                f"--capture-video: {name} fails to render ({type(err).__name__}: {err}). If it renders through "
                f"MuJoCo: {_MUJOCO_HINT}; MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r} here"
            ) from err
        shape = np.shape(frame) if isinstance(frame, np.ndarray) else None
        if shape is None or len(shape) != 3 or shape[2] != 3:
            raise VideoUnavailableError(
                f"--capture-video: {name}.render() returned {type(frame).__name__} "
                f"{'of shape ' + str(shape) if shape is not None else ''}, not an RGB frame (height, width, 3)"
            )
        return int(shape[0]), int(shape[1])
    finally:
        env.close()


class EvaluationVideo(gym.wrappers.RecordVideo):
    """A :class:`~gymnasium.wrappers.RecordVideo` that records the episodes the loop asks for.

    :meth:`record_next_episode` names the video of the next episode (the next ``reset``
    starts it); the video is written to ``<folder>/<name>.mp4`` as soon as that episode
    ends (terminated or truncated), or at ``close`` if it never ends. No other episode is
    rendered.
    """

    def __init__(self, env: gym.Env, folder: str | Path) -> None:
        _require_moviepy()
        with warnings.catch_warnings():  # a resumed run's folder exists: its videos of later steps are redone
            warnings.filterwarnings("ignore", message=".*Overwriting existing videos.*")
            super().__init__(env, str(folder), episode_trigger=self._due, name_prefix="eval", disable_logger=True)
        self._next: str | None = None

    def record_next_episode(self, name: str) -> None:
        """Record the episode that the next ``reset`` starts as ``<name>.mp4``."""
        self._next = name

    def _due(self, episode_id: int) -> bool:
        return getattr(self, "_next", None) is not None

    def start_recording(self, video_name: str) -> None:
        name, self._next = self._next or video_name, None
        super().start_recording(name)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        if self.recording and (terminated or truncated):
            self.stop_recording()  # type: ignore[no-untyped-call]  # written now, not at the next reset
        return obs, reward, terminated, truncated, info
