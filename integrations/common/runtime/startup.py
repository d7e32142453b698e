"""What a run does before its first step: the global generators seeded
(:func:`seed_everything`) and, for an online run, its environments (:func:`online_envs`).

Before the environments are built, the packages of ``--gym-packages`` are imported (they
register the user's own gymnasium ids; a ``--resume`` must name the ones its run recorded:
:func:`~integrations.common.runtime.resume.check_resume_packages`), and with
``--capture-video`` a throw-away copy of the evaluation environment renders one frame, so
that a run that cannot record stops before it starts (:func:`prepare_envs`); the
environment the evaluations run on then records (:func:`record_evaluations`).
"""

from __future__ import annotations

import random
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from integrations.common.envs import import_gym_packages, make_env
from integrations.common.runtime.configs import OnlineConfig
from integrations.common.runtime.resume import check_resume_packages
from integrations.common.runtime.threads import resolve_device

__all__ = ["seed_everything", "online_envs", "prepare_envs", "render_modes", "record_evaluations"]

def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def online_envs(cfg: OnlineConfig) -> tuple[torch.device, gym.Env, gym.Env, int]:
    """The start of every online run of seed ``cfg.seed``: :func:`prepare_envs` (the
    ``--gym-packages`` imported, ``--capture-video`` checked), the global generators seeded
    (the networks' init draws from them), the torch device, the training env and the
    evaluation env (its own seed ``seed + 10,000`` but the training env's task, e.g.
    Meta-World's fixed goal; the one the evaluations run on recorded with
    ``--capture-video``: :func:`record_evaluations`), and the flat observation size."""
    kw: dict[str, Any] = dict(sparse=cfg.sparse, max_episode_steps=cfg.max_episode_steps or None)
    train_render, eval_render = render_modes(cfg)
    prepare_envs(cfg, lambda: make_env(cfg.env, cfg.seed + 10_000, task_seed=cfg.seed, render_mode="rgb_array", **kw))
    seed_everything(cfg.seed)
    device = resolve_device(cfg.device)
    env = make_env(cfg.env, cfg.seed, render_mode=train_render, **kw)
    eval_env = make_env(cfg.env, cfg.seed + 10_000, task_seed=cfg.seed, render_mode=eval_render, **kw)
    env, eval_env = record_evaluations(cfg, env, eval_env)
    shape = env.observation_space.shape
    return device, env, eval_env, int(np.prod(shape if shape is not None else ()))


def prepare_envs(cfg: Any, probe: Callable[[], gym.Env] | None = None) -> None:
    """What an online run does before it builds its environments: the ``--gym-packages``
    imported (after :func:`check_resume_packages`), each newly imported one said with the ids
    it registered; and with ``capture_video``, ``MUJOCO_GL`` set where unset
    (:func:`~integrations.common.envs.video.configure_video_rendering`) and ``probe()`` (a
    throw-away environment built with ``render_mode="rgb_array"``) rendered once
    (:func:`~integrations.common.envs.video.check_video`), so that an environment that cannot
    render stops the run here, not at its first evaluation. Call it before the global
    generators are seeded: the probe then cannot change the run's numbers.

    Raises:
        ValueError: ``--resume`` without the packages the run was trained with.
        GymPackageError: a package cannot be imported.
        VideoUnavailableError: videos cannot be written (moviepy missing, no rendering).
    """
    check_resume_packages(cfg)
    for package, ids in import_gym_packages(getattr(cfg, "gym_packages", ())).items():
        print(f"gym packages: imported {package}" + (f" (registered {', '.join(ids)})" if ids else
                                                      " (it registered no new gymnasium id)"), file=sys.stderr)
    if not getattr(cfg, "capture_video", False):
        return
    from integrations.common.envs.video import VIDEO_FOLDER, check_video, configure_video_rendering

    backend = configure_video_rendering()
    if probe is None:
        raise ValueError(f"--capture-video: {type(cfg).__name__} runs have no environment to record")
    height, width = check_video(probe, cfg.env)
    which = "the training env between its episodes" if getattr(cfg, "eval_on", "separate") == "train" else "its env"
    print(f"video: the first episode of every evaluation ({which}), {width}x{height}, to {Path(cfg.out) / VIDEO_FOLDER}/"
          + (f" (MUJOCO_GL={backend}: it was unset)" if backend else ""), file=sys.stderr)


def render_modes(cfg: Any) -> tuple[str | None, str | None]:
    """``render_mode`` of the training and the evaluation environment: ``"rgb_array"`` for
    the one the evaluations run on when ``capture_video`` is set, else None."""
    if not getattr(cfg, "capture_video", False):
        return None, None
    return ("rgb_array", None) if getattr(cfg, "eval_on", "separate") == "train" else (None, "rgb_array")


def record_evaluations(cfg: Any, env: gym.Env, eval_env: gym.Env) -> tuple[gym.Env, gym.Env]:
    """With ``capture_video``: the environment the evaluations run on (``eval_on``) wrapped in
    :class:`~integrations.common.envs.video.EvaluationVideo` writing to ``<out>/videos``;
    :meth:`TrainingRun.arm_video` names each evaluation's first episode. Else unchanged."""
    if not getattr(cfg, "capture_video", False):
        return env, eval_env
    from integrations.common.envs.video import VIDEO_FOLDER, EvaluationVideo

    folder = Path(cfg.out) / VIDEO_FOLDER
    if getattr(cfg, "eval_on", "separate") == "train":
        return EvaluationVideo(env, folder), eval_env
    return env, EvaluationVideo(eval_env, folder)
