"""The off-policy training loop every reference agent shares.

Random actions for the first ``learning_starts`` steps, then the agent's policy; one or
more updates per environment step once ``update_after`` steps are stored (by default when
the random steps end; the authors' code updates during them); evaluation every ``eval_every`` steps (mean return and
success rate); a live tqdm bar (steps, steps/s, last return, success, causal weights);
CSV + TensorBoard logs; atomic checkpoints every ``checkpoint_every`` steps and
``--resume`` (agent, optimisers, causal tracker, replay buffer, RNG states, counters); and
PNG plots at the end.

A resumed run restarts at the checkpoint's step with a fresh episode: the simulator's
internal state cannot be saved for every suite, so the episode running at the crash is
cut there (its transitions stay in the buffer, bootstrapped as a truncation).

Stopping a run (both loops). While a loop runs (in the main thread) SIGINT (Ctrl-C),
SIGTERM (what cluster schedulers send: Slurm, Kubernetes, ``kill``) and SIGHUP (the
terminal closed) only set a flag; the loop finishes the step under way (environment
step, updates, logs, an evaluation that is due), writes a checkpoint that holds exactly
the steps and updates applied, and stops: SIGINT raises ``KeyboardInterrupt`` (as
before), SIGTERM / SIGHUP end the process with status ``128 + signum`` (143 / 129, the
shell's convention for "killed by that signal") through ``SystemExit``, so ``finally``
blocks and context managers still close the environments and workers. A second Ctrl-C
before the checkpoint starts stops at once without one (the last periodic checkpoint
stays); signals arriving while the checkpoint is written wait for it (the write is
atomic anyway). Signals that were ignored when the loop started (``nohup`` ignores
SIGHUP) stay ignored, and the previous handlers come back when the loop ends.
SIGKILL cannot be caught: the run resumes from its last periodic checkpoint.

Before the environments are built, the packages of ``--gym-packages`` are imported (they
register the user's own gymnasium ids; a ``--resume`` must name the ones its run recorded:
:func:`check_resume_packages`), and with ``--capture-video`` a throw-away copy of the
evaluation environment renders one frame, so that a run that cannot record stops before it
starts (:func:`prepare_envs`). ``--threads auto`` (the default) picks the torch threads from
the networks' size (:func:`choose_threads`), says so and records it in ``config.json``.

Resuming checks the checkpoint against the run's configuration: a field that differs,
other than those in :data:`RESUME_MAY_DIFFER` (how long, where, how often to log,
evaluate and checkpoint, on which device and threads), is refused with an error naming
each field, unless the configuration's ``resume_override`` is true
(``--resume-override``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import signal
import sys
import threading
import time
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from integrations.analysis.plots import plot_causal_weights, plot_learning_curve
from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import CheckpointError, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from integrations.common.config import Presets, apply_preset, flag
from integrations.common.envs import check_package_names, import_gym_packages, make_env, success_from_info
from integrations.common.precision import PRECISIONS
from integrations.common.runlog import WANDB_MODES, RunLogger, wandb_options

__all__ = [
    "RunConfig", "OnlineConfig", "OffPolicyAgent", "evaluate", "evaluate_together", "run_off_policy", "seed_everything",
    "set_threads", "resolve_device", "prepare_envs", "check_resume_packages", "record_evaluations", "render_modes",
    "choose_threads", "threads_of", "ThreadChoice", "AUTO_THREADS_GEMM",
    "AUTO_THREADS_MAX", "cpu_cores",
    "progress_postfix", "advance_progress", "print_summary", "RESUME_MAY_DIFFER", "STOP_SIGNALS",
    "resume_config_differences", "check_resume_config", "interruptible", "progress_bar", "load_into",
    "PRESET_NAMES", "EPISODE_SEEDINGS", "EVAL_ENVS", "episode_seed", "update_start", "TrainingRun", "train_runs", "recover_checkpoints", "NEXT_CHECKPOINT",
]

#: Configuration fields that may differ between a checkpoint and the run resuming it:
#: they say how long to train, where to write, how often to log / evaluate / checkpoint
#: and on which device and threads, not what is trained. Any other difference is refused
#: on ``--resume`` unless ``resume_override`` is set.
RESUME_MAY_DIFFER: frozenset[str] = frozenset({
    "total_steps", "resume", "resume_override", "progress", "device", "threads", "eval_every", "checkpoint_every",
    "causal_sync",  # when background fits land, not what is fitted
    "gradients",  # how the gradients are computed (closed forms or autograd: the same up to rounding), not what
    "compile",  # whether the closed forms run compiled (the same up to rounding)
    "log_every", "out", "eval_episodes", "eval_every_episodes", "eval_on",
    "capture_video",  # videos of evaluations: the numbers are the same with and without
    "wandb", "wandb_project", "wandb_mode",  # an extra log sink (integrations.common.runlog.WandbSink)
})

#: ``--episode-seeding``: a new reset seed per episode (default) or ``--seed`` for every episode.
EPISODE_SEEDINGS: tuple[str, ...] = ("per-episode", "fixed")
#: ``--eval-on``: evaluate on a separate environment (default) or on the training one.
EVAL_ENVS: tuple[str, ...] = ("separate", "train")

#: The signals a running loop turns into "checkpoint at the end of this step, then stop".
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


#: Names of the presets (``--preset``): ``paper`` is every config's defaults (for the ACE
#: agents, the paper's hyperparameter table); a config class says in its ``PRESETS`` what
#: the others set (``integrations.sac_ace.AUTHORS_PRESET``: the authors' released code).
PRESET_NAMES: tuple[str, ...] = ("paper", "authors")


@dataclass
class RunConfig(Presets):
    """Flags shared, with these names, by every agent script, online or offline.

    Every numeric field declares the range it accepts (``flag(..., low=, high=)``, see
    :mod:`integrations.common.config`); ``__post_init__`` checks them, so a config built in
    Python (``SACConfig(batch_size=0)``, ``dataclasses.replace``) is refused with a
    ``ValueError`` naming the field, as the command line refuses ``--batch-size 0``. Agent
    configs inherit the check (they must not define a ``__post_init__`` that skips it).
    Online agents use :class:`OnlineConfig`, which adds the environment-step fields;
    offline ones (CQL) build on this class directly.

    ``preset`` names a set of values (the class's ``PRESETS``; see
    :mod:`integrations.common.config`): fields given explicitly win, the preset fills in the
    others, before the range checks.
    """

    env: str = flag("HalfCheetah-v5", "environment name (see integrations.common.make_env)")
    algo: str = flag("ace", "algorithm variant")
    preset: str = flag(
        "paper", "named defaults: paper (the paper's hyperparameter table) or authors (the authors' released "
                 "code, where the agent has one); flags given explicitly win", choices=PRESET_NAMES,
    )
    total_steps: int = flag(1_000_000, "environment steps to train for", low=1)
    seed: int = flag(0, "random seed (environment, networks, sampling)", low=0, high=2**31 - 1)
    device: str = flag("auto", "torch device: auto, cpu, cuda, cuda:1, mps")
    out: str = flag("runs/ace", "run directory: logs, checkpoints, plots")
    resume: bool = flag(False, "resume from <out>/checkpoint.pt if it exists")
    eval_every: int = flag(10_000, "evaluate every this many environment steps", low=1)
    eval_episodes: int = flag(10, "episodes per evaluation", low=1)
    checkpoint_every: int = flag(50_000, "save a checkpoint every this many environment steps", low=1)
    log_every: int = flag(1_000, "write training metrics every this many steps", low=1)
    progress: bool = flag(True, "show a live progress bar")
    threads: int | str = flag(
        "auto", "torch CPU threads: auto (1 for networks up to 256 wide with batches up to 256, and whenever the "
                "networks run on a GPU; more, up to 4 of the CPU's cores, for wider networks, larger batches or "
                "pixel encoders on a CPU: see integrations.common.loop.choose_threads; said at start, recorded in "
                "config.json), 0 (torch's default: every core) or a count. On a busy machine 1 is often fastest",
        low=0, words=("auto",),
    )
    precision: str = flag(
        "fp32", "update precision: fp32; bf16 (bfloat16 autocast in the update's forward passes; weights, Adam "
                "state, targets, losses, log-probs and temperature stay float32; fast with AMX CPUs and GPUs, slower "
                "on CPUs without AMX / AVX512-BF16); or fp64 (every network, optimiser state and loss in float64: "
                "numerical reference runs whose numbers hardly depend on the CPU's kernels; ~2x slower, not on MPS). "
                "See integrations.common.precision", choices=PRECISIONS,
    )
    resume_override: bool = flag(False, "with --resume: accept settings that differ from the checkpoint's (listed in a warning)")
    wandb: bool = flag(False, "also log the CSV's scalars to Weights & Biases (pip install 'ace-plug[wandb]'); "
                              "--resume continues the same W&B run")
    wandb_project: str = flag("", "W&B project (empty: a study's root folder name, else ace-plug)")
    wandb_mode: str = flag(
        "auto", "W&B mode: online, offline, disabled, or auto (WANDB_MODE if set, else online when an API key is "
                "configured, else offline: upload later with wandb sync)", choices=WANDB_MODES,
    )

    def __post_init__(self) -> None:
        """Fill in the preset's values (``config.apply_preset``), then range-check every
        field against its declared bounds (``config.validate``)."""
        from integrations.common.config import validate  # the module's imports belong to loop.py's other owner

        apply_preset(self)
        validate(self)
        self.check_together()

    def check_together(self) -> None:
        """Checks of fields against each other that a range cannot say (raise ``ValueError``);
        a config class adds its own here, not in a ``__post_init__`` of its own."""
        return None


@dataclass
class OnlineConfig(RunConfig):
    """:class:`RunConfig` plus what only an agent that steps an environment has:
    :func:`run_off_policy`'s random start, updates per step and the sparse-reward option."""

    sparse: bool = flag(False, "sparse reward: 1 on task success, else 0")
    learning_starts: int = flag(5_000, "random-action steps at the start (0: the policy acts from the first step)",
                                low=0)
    update_after: int = flag(
        -1, "updates start once this many environment steps are stored (-1: after the --learning-starts random "
            "steps; the authors' code: once the buffer holds more than a batch, during the random steps)", low=-1,
    )
    updates_per_step: int = flag(1, "gradient updates per environment step", low=1)
    max_episode_steps: int = flag(
        0, "truncate episodes after this many agent steps (0: the suite's own limit: MuJoCo 1,000, "
           "Meta-World 500 (the authors' code: 200), DMC 1,000 control steps, Adroit 200)", low=0,
    )
    episode_seeding: str = flag(
        "per-episode", "reset seeds of the episodes: per-episode (a new seed for every episode, drawn from --seed) "
                       "or fixed (every training and evaluation episode resets with --seed itself, so all start "
                       "from the same initial state: what the authors' code does for gymnasium ids, "
                       "envs/gymnasium_env.py; the paper does not describe it)", choices=EPISODE_SEEDINGS,
    )
    eval_every_episodes: int = flag(
        0, "evaluate after every this many training episodes instead of every --eval-every steps (0: by steps; "
           "the authors' code: 10, main_causal.py); a last evaluation at --total-steps either way", low=0,
    )
    eval_on: str = flag(
        "separate", "environment of the evaluations: separate (its own env, seed --seed + 10,000, the training "
                    "task) or train (the training env between its episodes: the authors' code)", choices=EVAL_ENVS,
    )
    gym_packages: tuple[str, ...] = flag(
        (), "import these packages before building the environments, so that the gymnasium ids they register "
            "(--env MyEnv-v0) can be trained on; recorded in config.json: --resume of such a run needs them "
            "given again (a file never names a module to import)",
    )
    capture_video: bool = flag(
        False, "record the first episode of every evaluation as <out>/videos/eval-step<step>.mp4 (gymnasium's "
               "RecordVideo; needs moviepy: pip install 'ace-plug[video]', and an environment that renders "
               "rgb_array frames: MuJoCo on a CPU with MUJOCO_GL=egl or osmesa); the evaluation numbers are the "
               "same with and without it",
    )

    def check_together(self) -> None:
        """An evaluation on the training env comes between its episodes: ``eval_on="train"``
        needs ``eval_every_episodes``; ``gym_packages`` are module names (a tuple)."""
        if self.eval_on == "train" and not self.eval_every_episodes:
            raise ValueError(
                f"{type(self).__name__}: eval_on='train' needs eval_every_episodes >= 1: an evaluation every "
                "--eval-every steps would reset the training env in the middle of an episode"
            )
        try:
            self.gym_packages = check_package_names(self.gym_packages)
        except (TypeError, ValueError) as err:
            raise type(err)(f"{type(self).__name__}: gym_packages: {err}") from None



class _Acts(Protocol):
    """What :func:`evaluate` needs from an agent (an :class:`OffPolicyAgent`, an offline agent)."""

    def act(self, obs: np.ndarray[Any, Any], deterministic: bool = False) -> np.ndarray[Any, Any]: ...


class OffPolicyAgent(Protocol):
    """What :func:`run_off_policy` needs from an agent."""

    def act(self, obs: np.ndarray[Any, Any], deterministic: bool = False) -> np.ndarray[Any, Any]: ...

    def observe(self, obs: np.ndarray[Any, Any], action: np.ndarray[Any, Any], reward: float, next_obs: np.ndarray[Any, Any],
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None: ...

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One (or more) gradient updates; metrics as floats or 0-dim tensors (read at log time)."""
        ...

    def progress(self) -> dict[str, Any]:
        """Scalars for the bar and the training log; ``"weights"``: the causal weights."""
        ...

    def causal_history(self) -> tuple[list[int], list[list[float]]]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def update_start(cfg: OnlineConfig) -> int:
    """The environment steps after which :func:`run_off_policy` updates: ``update_after``,
    or ``learning_starts`` when it is -1 (updates start when the random steps end).

    Example:
        >>> update_start(OnlineConfig(learning_starts=100)), update_start(OnlineConfig(learning_starts=100, update_after=32))
        (100, 32)
    """
    return cfg.learning_starts if cfg.update_after < 0 else cfg.update_after


def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> cuda if available, else cpu; otherwise ``torch.device(name)``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


#: ``--threads auto``: one thread while the largest matrix product of an update (batch x
#: width x width multiply-adds, times a population's size) is at most this. Measured on the
#: project's 2-core machine under load: one thread ran 64-256 wide networks several times
#: faster than torch's default (the README's main job, 128 wide, batch 128: 15.1 s for its
#: first 3,000 steps against 82.6 s).
AUTO_THREADS_GEMM: int = 256 * 256 * 256
#: ``--threads auto``: the most threads it takes for larger products (a cap so that one run
#: does not take every core of a shared machine; not measured beyond).
AUTO_THREADS_MAX: int = 4


@dataclass(frozen=True)
class ThreadChoice:
    """The torch CPU threads of a run (:func:`choose_threads`): ``threads`` (0: torch's
    default), why, and whether ``--threads auto`` chose them (then the run says so at start
    and records them in ``config.json``'s ``"resolved"``)."""

    threads: int
    why: str
    auto: bool

    def line(self) -> str:
        """The line a run prints at start: ``threads: 1 (auto: ...)``."""
        count = f"torch's default ({torch.get_num_threads()})" if self.threads == 0 else str(self.threads)
        return f"threads: {count} ({'auto: ' if self.auto else ''}{self.why})"


def cpu_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def choose_threads(threads: int | str | float, *, device: str | torch.device = "cpu", width: int | None = None,
                   batch: int | None = None, population: int = 1, pixels: bool = False,
                   cores: int | None = None) -> ThreadChoice:
    """The torch CPU threads of ``--threads threads`` for networks ``width`` wide trained on
    batches of ``batch`` (``population`` members batched together, a pixel encoder when
    ``pixels``) on ``device``.

    A count is taken as it is (0: torch's default). ``"auto"``:

    * 1 when the networks run on an accelerator (the CPU only steps environments);
    * 1 on a CPU while ``batch * width**2 * population <= AUTO_THREADS_GEMM`` (256 wide at
      batch 256): for products this small, threads cost more in synchronisation than they
      save, and on a busy machine each waits for a core (measured: several times slower);
    * else (wider networks, larger batches, a pixel encoder's convolutions) the CPU's cores,
      at most :data:`AUTO_THREADS_MAX`; 1 when the size is not known.

    The choice depends on the configuration and the number of cores only, never on the
    machine's load of the moment, so the same command on the same machine runs the same.

    Example:
        >>> choose_threads("auto", width=128, batch=128, cores=8)
        ThreadChoice(threads=1, why='networks 128 wide, batch 128 on cpu: one thread is fastest for networks this small', auto=True)
        >>> choose_threads("auto", width=512, batch=512, cores=8).threads, choose_threads("auto", width=512, batch=512, cores=2).threads
        (4, 2)
        >>> choose_threads("auto", device="cuda", width=1024, batch=1024).threads, choose_threads(0).threads
        (1, 0)
    """
    if isinstance(threads, str):
        if threads != "auto":
            raise ValueError(f"threads must be 'auto' or an integer >= 0, got {threads!r}")
    else:
        if isinstance(threads, bool) or not float(threads).is_integer() or threads < 0:
            raise ValueError(f"threads must be 'auto' or an integer >= 0, got {threads!r}")
        count = int(threads)
        return ThreadChoice(count, "torch's default (--threads 0)" if count == 0 else "--threads", auto=False)
    kind = torch.device(device).type
    if kind != "cpu":
        return ThreadChoice(1, f"the networks run on {kind}: the CPU only steps the environments", auto=True)
    if width is None or batch is None:
        return ThreadChoice(1, "the network size is not known here", auto=True)
    size = f"networks {width} wide, batch {batch}" + (f", population {population}" if population > 1 else "")
    size += " with a pixel encoder" if pixels else ""
    if not pixels and batch * width * width * max(1, population) <= AUTO_THREADS_GEMM:
        return ThreadChoice(1, f"{size} on cpu: one thread is fastest for networks this small", auto=True)
    have = cpu_cores() if cores is None else int(cores)
    n = max(1, min(have, AUTO_THREADS_MAX))
    return ThreadChoice(n, f"{size} on cpu: {n} of the {have} cores (at most {AUTO_THREADS_MAX}); --threads 1 "
                           "may be faster on a busy machine", auto=True)


def threads_of(cfg: Any, threads: int | str | None = None) -> ThreadChoice:
    """:func:`choose_threads` of a run configuration: its ``threads`` (or ``threads`` when
    given), ``device``, ``hidden`` (the networks' width), ``batch_size``, ``population`` and
    ``obs`` (``"pixels"``: DrM's encoder), each where the configuration has it."""
    return choose_threads(
        getattr(cfg, "threads", "auto") if threads is None else threads, device=resolve_device(str(getattr(cfg, "device", "cpu"))),
        width=getattr(cfg, "hidden", None), batch=getattr(cfg, "batch_size", None),
        population=int(getattr(cfg, "population", 1)), pixels=getattr(cfg, "obs", None) == "pixels",
    )


def set_threads(threads: int | str, cfg: Any = None) -> ThreadChoice:
    """Set torch's CPU threads for ``--threads threads`` (:func:`choose_threads`; the sizes
    from ``cfg`` when given: :func:`threads_of`): ``torch.set_num_threads`` unless the choice
    is torch's default (0). An ``"auto"`` choice is printed to stderr (:meth:`ThreadChoice.line`).
    Returns the choice."""
    choice = threads_of(cfg, threads) if cfg is not None else choose_threads(threads)
    if choice.threads:
        torch.set_num_threads(choice.threads)
    if choice.auto:
        print(choice.line(), file=sys.stderr)
    return choice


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


def check_resume_packages(cfg: Any) -> None:
    """Before ``--resume`` builds anything: refuse when the run's ``config.json`` records
    ``gym_packages`` that ``cfg`` does not import, naming them and the flag to pass.

    ``config.json`` is read as data only: a package it names is never imported from it (a
    file must not decide what code runs); the command line names the packages to import.
    A run without ``config.json`` is left to the checkpoint's own check of every setting
    (:func:`check_resume_config`).

    Raises:
        ValueError: the recorded packages are not all in ``cfg.gym_packages``.
    """
    out = Path(cfg.out)
    if not getattr(cfg, "resume", False) or not (out / "checkpoint.pt").is_file():
        return
    import json

    try:
        recorded = json.loads((out / "config.json").read_text()).get("gym_packages") or []
    except (OSError, ValueError, AttributeError):
        return
    if not isinstance(recorded, list) or not all(isinstance(p, str) for p in recorded):
        return
    given = tuple(getattr(cfg, "gym_packages", ()))
    missing = [p for p in recorded if p not in given]
    if missing:
        listed = " ".join(recorded)
        raise ValueError(
            f"refusing to resume {out}: it was trained with --gym-packages {listed} ({out / 'config.json'}), and this "
            f"command does not import {' '.join(missing)}. Pass --gym-packages {listed} to import them (a run's "
            "files never name code to import by themselves)"
        )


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


def _success(info: dict[str, Any]) -> bool | None:
    """The step's success flag, or None when the environment reports no success."""
    if "success" in info or "is_success" in info:
        return success_from_info(info)
    return None


def episode_seed(seed: int, episode: int, seeding: str = "per-episode") -> int:
    """The reset seed of episode ``episode`` (0-based) of a run of seed ``seed``: a new one per
    episode (``"per-episode"``), or ``seed`` itself for every episode (``"fixed"``, the
    authors' ``gymnasium2gymEnv.reset``: ``env.reset(seed=self.seed)``, ``envs/gymnasium_env.py``
    lines 12-14).

    Example:
        >>> episode_seed(3, 0) != episode_seed(3, 1), episode_seed(3, 0, "fixed"), episode_seed(3, 7, "fixed")
        (True, 3, 3)
    """
    if seeding == "fixed":
        return seed
    if seeding != "per-episode":
        raise ValueError(f"episode seeding must be one of {EPISODE_SEEDINGS}, got {seeding!r}")
    return (seed * 1_000_003 + episode) % 2**31


def evaluate(agent: _Acts, env: gym.Env, episodes: int, seed: int, seeding: str = "per-episode") -> dict[str, float]:
    """Deterministic-policy episodes: mean/std return, mean length, success rate (nan if
    the environment reports no success). Episode ``k`` resets with
    ``episode_seed(seed, k, seeding)``: ``seeding="fixed"`` starts every one from ``seed``.
    (:func:`evaluate_together` of one environment.)"""
    def act(observations: Sequence[np.ndarray[Any, Any]]) -> list[np.ndarray[Any, Any]]:
        return [agent.act(observations[0], deterministic=True)]

    return evaluate_together(act, [env], episodes, [seed], seeding)[0]


def evaluate_together(act: Callable[[Sequence[np.ndarray[Any, Any]]], Sequence[np.ndarray[Any, Any]]],
                      envs: Sequence[gym.Env], episodes: int, seeds: Sequence[int],
                      seeding: str = "per-episode") -> list[dict[str, float]]:
    """:func:`evaluate` of several policies at once, policy ``k`` on ``envs[k]`` with seed
    ``seeds[k]``: each step ``act`` gets every environment's current observation and returns
    one deterministic action per environment, so a population's policies act in one batched
    forward pass (:meth:`integrations.common.population.Population.act_deterministic`)
    instead of one call per member and step.

    Each environment runs its own ``episodes`` episodes one after the other, as
    :func:`evaluate` runs them; episodes may end at different steps in different
    environments. An environment whose episodes are all done keeps passing its last
    observation, and the action ``act`` returns for it is dropped (the policies are
    deterministic and independent, so this changes nothing in the others). Returns one
    :func:`evaluate` summary per environment.

    Example:
        >>> import gymnasium as gym
        >>> envs = [gym.make("Pendulum-v1", max_episode_steps=5) for _ in range(2)]
        >>> out = evaluate_together(lambda obs: [np.zeros(1, np.float32) for _ in obs], envs, 2, [0, 1])
        >>> [r["length_mean"] for r in out], out[0] == evaluate_together(
        ...     lambda obs: [np.zeros(1, np.float32)], envs[:1], 2, [0])[0]
        ([5.0, 5.0], True)
    """
    n = len(envs)
    if len(seeds) != n:
        raise ValueError(f"evaluate_together: {n} environments but {len(seeds)} seeds")
    returns: list[list[float]] = [[] for _ in range(n)]
    lengths: list[list[int]] = [[] for _ in range(n)]
    successes: list[list[bool | None]] = [[] for _ in range(n)]
    obs = [env.reset(seed=episode_seed(s, 0, seeding))[0] for env, s in zip(envs, seeds, strict=True)]
    ret: list[float] = [0.0] * n
    length: list[int] = [0] * n
    success: list[bool | None] = [None] * n
    live = [episodes > 0] * n
    while any(live):
        actions = act(obs)
        if len(actions) != n:
            raise ValueError(f"evaluate_together: act returned {len(actions)} actions for {n} environments")
        for k in range(n):
            if not live[k]:
                continue
            obs[k], reward, terminated, truncated, info = envs[k].step(actions[k])
            ret[k] += float(reward)
            length[k] += 1
            s = _success(info)
            if s is not None:
                success[k] = bool(success[k]) or s
            if terminated or truncated:
                returns[k].append(ret[k])
                lengths[k].append(length[k])
                successes[k].append(success[k])
                ret[k], length[k], success[k] = 0.0, 0, None
                if len(returns[k]) == episodes:
                    live[k] = False
                else:
                    obs[k] = envs[k].reset(seed=episode_seed(seeds[k], len(returns[k]), seeding))[0]
    return [_eval_summary(returns[k], lengths[k], successes[k]) for k in range(n)]


def _eval_summary(returns: Sequence[float], lengths: Sequence[int], successes: Sequence[bool | None]) -> dict[str, float]:
    known = [float(s) for s in successes if s is not None]
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "length_mean": float(np.mean(lengths)),
        "success_rate": float(np.mean(known)) if known else math.nan,
    }


def _scalars(progress: dict[str, Any]) -> dict[str, float]:
    """Flatten an agent's ``progress()`` for the log: ``weights`` -> ``causal_weight_<i>``."""
    out: dict[str, float] = {}
    for key, value in progress.items():
        if key == "weights":
            out.update({f"causal_weight_{i}": float(w) for i, w in enumerate(np.asarray(value).ravel())})
        elif isinstance(value, (int, float, np.floating, torch.Tensor)):
            out[key] = float(value)
    return out


def _format_weights(weights: Any) -> str:
    w = np.asarray(weights, dtype=float).ravel()
    shown = " ".join(f"{x:.2f}" for x in w[:8])
    return f"[{shown}{' …' if w.size > 8 else ''}]"


def _same(a: Any, b: Any) -> bool:
    """Config values equal, NaN equal to NaN, tuples equal to lists of the same items."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # values that do not compare (arrays): differ unless identical
        return a is b


def resume_config_differences(saved: dict[str, Any], cfg: Any) -> dict[str, tuple[Any, Any]]:
    """Fields of the dataclass ``cfg`` whose value differs from ``saved`` (a checkpoint's
    ``dataclasses.asdict`` of its run's configuration), as ``{field: (saved, now)}``.

    Fields in :data:`RESUME_MAY_DIFFER` are not compared. A field the checkpoint does not
    have (added to the configuration since) counts as its default value, so a new option
    left at its default does not block resuming; fields the checkpoint has and the
    configuration no longer has are ignored (they can have no effect).

    Example:
        >>> @dataclasses.dataclass
        ... class C:
        ...     algo: str = "ace"
        ...     total_steps: int = 10
        ...     new_option: float = 0.5
        >>> resume_config_differences({"algo": "ace", "total_steps": 5}, C(algo="sac", total_steps=99))
        {'algo': ('ace', 'sac')}
        >>> resume_config_differences({"algo": "ace"}, C(new_option=0.7))
        {'new_option': (0.5, 0.7)}
    """
    missing = object()
    diffs: dict[str, tuple[Any, Any]] = {}
    for f in dataclasses.fields(cfg):
        if f.name in RESUME_MAY_DIFFER:
            continue
        now = getattr(cfg, f.name)
        if f.name in saved:
            old = saved[f.name]
        elif f.default is not dataclasses.MISSING:
            old = f.default
        elif f.default_factory is not dataclasses.MISSING:
            old = f.default_factory()
        else:
            old = missing
        if old is missing or not _same(old, now):
            diffs[f.name] = ("<absent>" if old is missing else old, now)
    return diffs


def check_resume_config(state: dict[str, Any], cfg: Any, path: str | Path) -> None:
    """Refuse to resume from the checkpoint ``state`` (read from ``path``) with other settings.

    With ``cfg.resume_override`` true the differences are printed to stderr instead.

    Raises:
        ValueError: the checkpoint was written with settings that differ from ``cfg`` in a
            field outside :data:`RESUME_MAY_DIFFER` (each field is named with both values),
            unless ``cfg.resume_override`` is true; or it holds no configuration.
    """
    saved = state.get("config")
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {path} holds no run configuration: it was not written by this loop")
    diffs = resume_config_differences(saved, cfg)
    if not diffs:
        return
    listed = "; ".join(f"{k}: {old!r} in the checkpoint, {new!r} now" for k, (old, new) in diffs.items())
    if getattr(cfg, "resume_override", False):
        print(f"resuming {path} with other settings (--resume-override): {listed}", file=sys.stderr)
    else:
        raise ValueError(
            f"refusing to resume {path} with other settings ({listed}): the run would mix two configurations. "
            "Resume with the checkpoint's settings, start afresh in another --out, or pass --resume-override "
            f"to resume anyway (fields that may differ: {', '.join(sorted(RESUME_MAY_DIFFER))})"
        )


def load_into(what: str, load: Callable[[Any], None], value: Any, path: Path) -> None:
    """``load(value)``, with an error naming the checkpoint when it does not fit."""
    try:
        load(value)
    except (KeyError, RuntimeError, ValueError, TypeError, IndexError, AttributeError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(
            f"checkpoint {path}: its {what} does not fit this run ({type(exc).__name__}: {str(exc)[:500]})"
        ) from exc


class _StopSignals:
    """Turns :data:`STOP_SIGNALS` into a flag that the loop reads at each step boundary.

    See the module docstring for the behaviour. :meth:`install` does nothing outside the
    main thread (Python delivers signals there only) and leaves ignored signals ignored.
    """

    def __init__(self, checkpoint: Callable[[], None], path: Path | None = None, unit: str = "step") -> None:
        self.checkpoint, self.path, self.unit = checkpoint, path, unit
        self.signum: int | None = None
        self.writing = self.stopped = False
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in STOP_SIGNALS:
            try:
                if signal.getsignal(sig) == signal.SIG_IGN:
                    continue
                self._previous[sig] = signal.signal(sig, self._handle)
            except (ValueError, OSError):  # pragma: no cover - e.g. an embedded interpreter
                continue

    def restore(self) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
            os.write(2, (f"\n{signal.Signals(signum).name}: finishing this step, then a checkpoint and stop "
                         "(Ctrl-C again: stop at once, without a checkpoint)\n").encode())
        elif signum == signal.SIGINT and not self.writing:
            raise KeyboardInterrupt("second Ctrl-C: stopped without a checkpoint")

    def save(self) -> None:
        """Write the loop's checkpoint; stop signals arriving meanwhile only set the flag."""
        self.writing = True
        try:
            self.checkpoint()
        finally:
            self.writing = False

    def at_step_boundary(self, step: int) -> None:
        """When a stop signal came: checkpoint (signals wait meanwhile), then stop."""
        if self.signum is None:
            return
        self.save()
        self.writing = self.stopped = True  # the run is stopping: later signals change nothing
        name = signal.Signals(self.signum).name
        where = f" in {self.path}" if self.path is not None else ""
        os.write(2, f"{name}: stopped after a checkpoint at {self.unit} {step}{where}; continue with --resume\n".encode())
        if self.signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + self.signum)

    def redeliver(self) -> None:
        """A signal that came after the last step boundary: raise it again under the
        restored handlers (the run has finished and checkpointed)."""
        if self.signum is not None and not self.stopped:
            signal.raise_signal(self.signum)


def run_off_policy(
    agent: OffPolicyAgent,
    env: gym.Env,
    eval_env: gym.Env,
    buffer: ReplayBuffer,
    cfg: OnlineConfig,
    on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train ``agent`` on ``env`` for ``cfg.total_steps`` steps; returns a summary.

    The summary has the last evaluation, the step reached, the run directory and the
    paths of the plots.
    """
    run = TrainingRun(agent, env, eval_env, buffer, cfg)
    return train_runs([run], cfg, act=lambda obs: [agent.act(obs[0])], update=lambda: [agent.update(buffer)],
                      on_checkpoint=on_checkpoint)[0]


@dataclass
class TrainingRun:
    """One run's side of :func:`train_runs`: its agent (for acting bookkeeping, logs,
    evaluation and checkpoints), environments, replay buffer, configuration (seed, run
    directory), and how its random streams are seeded, saved and restored.

    The defaults are a ``P = 1`` run's: torch's, numpy's and Python's global generators
    (:func:`seed_everything`, :func:`~integrations.common.checkpoint.rng_state`). A member of
    a population (:mod:`integrations.common.population`) gives its own.
    """

    agent: Any
    env: gym.Env
    eval_env: gym.Env
    buffer: Any
    cfg: Any
    seed_streams: Callable[[int], None] = seed_everything
    rng_get: Callable[[], dict[str, Any]] = rng_state
    rng_set: Callable[[dict[str, Any]], None] = set_rng_state
    #: What the run chose for its user that the configuration's fields do not say (what
    #: ``--threads auto`` chose): ``config.json``'s ``"resolved"`` (absent when empty).
    resolved: dict[str, Any] = dataclasses.field(default_factory=dict)

    def open(self, on_checkpoint: Callable[[dict[str, Any]], None] | None) -> None:
        """Seed, resume from the run's checkpoint when asked, open the logs, first reset.

        Raises:
            ValueError: the training environment's action space is not a ``gymnasium.spaces.Box``.
        """
        if not isinstance(self.env.action_space, gym.spaces.Box):
            raise ValueError(f"the training environment has a non-Box action space {self.env.action_space}; "
                             "the loops act in continuous (Box) action spaces")
        cfg = self.cfg
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.ckpt_path = self.out / "checkpoint.pt"
        self.on_checkpoint = on_checkpoint
        self.seed_streams(cfg.seed)
        self.action_rng = np.random.default_rng(cfg.seed)
        self.step, self.episode, resumed, saved_log_every = 0, 0, False, cfg.log_every
        self.last_eval: dict[str, float] = {}
        if cfg.resume and self.ckpt_path.is_file():
            path = self.ckpt_path
            state = load_checkpoint(path, require=("agent", "buffer", "rng", "action_rng", "step", "episode", "config"))
            check_resume_config(state, cfg, path)
            load_into("agent state", self.agent.load_state_dict, state["agent"], path)
            load_into("replay buffer", self.buffer.load_state_dict, state["buffer"], path)
            load_into("RNG state", self.rng_set, state["rng"], path)
            load_into("action RNG state", lambda s: setattr(self.action_rng.bit_generator, "state", s),
                      state["action_rng"], path)
            self.step, self.episode = int(state["step"]), int(state["episode"])
            self.last_eval = dict(state.get("last_eval", {}))
            resumed = True
            # the interval of the run that wrote the checkpoint decides whether its last row was a
            # partial one (resuming may change --log-every)
            saved_log_every = int(state["config"].get("log_every", cfg.log_every) or cfg.log_every)
        self.logger = RunLogger(self.out, resume_step=self.step if resumed else None, wandb=wandb_options(cfg))
        if resumed:
            self.logger.drop_partial_row("train", self.step, saved_log_every)
        (self.out / "config.json").write_text(_to_json(cfg, self.resolved))
        self.saved_at = -1
        box = typing.cast(gym.spaces.Box, self.env.action_space)  # checked above
        self.low: np.ndarray[Any, Any]
        self.high: np.ndarray[Any, Any]
        self.low, self.high = box.low, box.high
        self.evaluated_at = -1
        self.obs, _ = self.env.reset(seed=episode_seed(cfg.seed, self.episode, cfg.episode_seeding))
        self.ep_success: bool | None
        self.ep_return, self.ep_len, self.ep_success = 0.0, 0, None
        self.last_return = math.nan
        self.metrics: Mapping[str, Any] = {}
        self.logged_events = _event_counts(self.agent)  # a resumed run's earlier events are logged already

    def checkpoint(self, step: int, path: Path | None = None) -> None:
        """Write the run's checkpoint at ``step`` (once per step) to its ``checkpoint.pt``,
        or to ``path`` (a population's first phase, see :func:`train_runs`)."""
        if self.saved_at == step:  # already written at this step (periodic, then a stop signal)
            return
        state = {
            "agent": self.agent.state_dict(), "buffer": self.buffer.state_dict(), "rng": self.rng_get(),
            "action_rng": self.action_rng.bit_generator.state, "step": step, "episode": self.episode,
            "last_eval": self.last_eval, "config": dataclasses.asdict(self.cfg),
        }
        save_checkpoint(self.ckpt_path if path is None else path, state)
        self.saved_at = step
        if self.on_checkpoint is not None:
            self.on_checkpoint(state)

    def random_action(self) -> np.ndarray[Any, Any]:
        action: np.ndarray[Any, Any] = self.action_rng.uniform(self.low, self.high).astype(np.float32)
        return action

    def env_step(self, action: np.ndarray[Any, Any], step: int) -> None:
        """Step the environment, store the transition, feed the agent's ``observe``."""
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        if not np.isfinite(typing.cast(float, reward)):  # gym's SupportsFloat: a Python or numpy number
            raise ValueError(
                f"{self.cfg.env} returned a non-finite reward {reward!r} at step {step}: refusing to "
                "store it (it would turn every value estimate into NaN)"
            )
        self.buffer.add(self.obs, action, reward, next_obs, terminated, truncated)
        self.agent.observe(self.obs, action, float(reward), next_obs, bool(terminated), bool(truncated), info)
        self.ep_return += float(reward)
        self.ep_len += 1
        s = _success(info)
        if s is not None:
            self.ep_success = bool(self.ep_success) or s
        self.obs = next_obs
        self.done = bool(terminated or truncated)

    def after_updates(self, step: int, sps: Callable[[], float]) -> None:
        """End of the step: episode bookkeeping, the training log, an evaluation when due."""
        cfg = self.cfg
        self.log_events(step)
        if self.done:
            self.last_return = self.ep_return
            ep_log = {"return": self.ep_return, "length": self.ep_len}
            if self.ep_success is not None:
                ep_log["success"] = float(self.ep_success)
            self.logger.log("episodes", step, ep_log)
            self.episode += 1
            if cfg.eval_every_episodes and self.episode % cfg.eval_every_episodes == 0:
                self.evaluate(step)  # between training episodes, as the authors' main_causal.py (lines 149-161)
            self.obs, _ = self.env.reset(seed=episode_seed(cfg.seed, self.episode, cfg.episode_seeding))
            self.ep_return, self.ep_len, self.ep_success = 0.0, 0, None
        if step % cfg.log_every == 0 or step == cfg.total_steps:  # the last partial interval too
            self.log_train(step, sps)

    def eval_due(self, step: int) -> bool:
        """Whether the evaluation every ``eval_every`` steps (or the last step's) is due and
        not yet done at ``step`` (:func:`train_runs` runs it after :meth:`after_updates`)."""
        cfg = self.cfg
        on_cadence = (not cfg.eval_every_episodes and step % cfg.eval_every == 0) or step == cfg.total_steps
        return on_cadence and self.evaluated_at != step

    def eval_setting(self) -> tuple[gym.Env, int]:
        """The environment and seed of an evaluation: the evaluation env or, with
        ``eval_on="train"``, the training env; seeds from ``seed + 10,000``, or ``seed``
        itself with fixed seeding."""
        cfg = self.cfg
        env = self.env if cfg.eval_on == "train" else self.eval_env
        return env, cfg.seed if cfg.episode_seeding == "fixed" else cfg.seed + 10_000

    def evaluate(self, step: int) -> None:
        """Evaluate the run's agent (once per step, :meth:`eval_setting`)."""
        if self.evaluated_at == step:
            return
        env, seed = self.eval_setting()
        self.arm_video(step)
        self.record_eval(step, evaluate(self.agent, env, self.cfg.eval_episodes, seed, self.cfg.episode_seeding))

    def arm_video(self, step: int) -> None:
        """With ``--capture-video``: the evaluation about to run at ``step`` records its first
        episode (``<out>/videos/eval-step<step>.mp4``); nothing otherwise."""
        env, _ = self.eval_setting()
        record = getattr(env, "record_next_episode", None)
        if record is not None:
            from integrations.common.envs.video import video_name

            record(video_name(step))

    def record_eval(self, step: int, result: dict[str, float]) -> None:
        """Keep and log the evaluation ``result`` made at ``step``."""
        self.last_eval = result
        self.logger.log("eval", step, result)
        self.evaluated_at = step

    def log_train(self, step: int, sps: Callable[[], float]) -> None:
        """One ``train.csv`` row at ``step``: the last update's metrics and the agent's
        progress (nothing before the first update); every ``log_every`` steps and at the
        last step (the partial interval, which a resumed, longer run drops again:
        :meth:`~integrations.common.runlog.RunLogger.drop_partial_row`)."""
        if self.metrics:
            self.logger.log("train", step, {**self.metrics, **_scalars(self.agent.progress()),
                                            "steps_per_second": sps()})

    def log_events(self, step: int) -> None:
        """Log each causal fit and soft reset at the step it landed: ``fits.csv`` (the fit's
        data step, whether its weights are uniform, the weights ``w_i``) and ``resets.csv``
        (the policy update, its eta and dormancy), so the plots mark every event at its
        true step, not only the ``train.csv`` row after it."""
        fits, resets = _event_counts(self.agent)
        if (fits, resets) == self.logged_events:
            return
        ace = self.agent.ace
        if ace.causal_tracker is not None:
            for rec in ace.causal_tracker.history[self.logged_events[0]:]:
                weights = {f"w_{i}": float(w) for i, w in enumerate(np.asarray(rec.weights).ravel())}
                self.logger.log("fits", step, {"data_step": rec.step, "uniform": float(rec.uniform), **weights})
        if ace.ace_reset is not None:
            for event in ace.ace_reset.history[self.logged_events[1]:]:
                self.logger.log("resets", step, {"update": event.update, "eta": event.eta, "dormancy": event.dormancy})
        self.logged_events = (fits, resets)

    def summary(self, step: int) -> dict[str, Any]:
        plots = _final_plots(self.agent, self.out, f"{self.cfg.algo} on {self.cfg.env}, seed {self.cfg.seed}")
        return {"step": step, "episodes": self.episode, "last_eval": self.last_eval, "out": str(self.out),
                "plots": plots, "causal_summary": causal_summary(self.agent),
                "notes": end_notes(self.agent, step, self.cfg)}


def _event_counts(agent: Any) -> tuple[int, int]:
    """``(fits, resets)`` an agent's ACE object has recorded so far; ``(0, 0)`` without one."""
    ace = getattr(agent, "ace", None)
    tracker, reset = getattr(ace, "causal_tracker", None), getattr(ace, "ace_reset", None)
    return (len(tracker.history) if tracker is not None else 0, len(reset.history) if reset is not None else 0)


#: A population member's checkpoint written but not yet committed (see :func:`train_runs`).
NEXT_CHECKPOINT = "checkpoint.next.pt"


def recover_checkpoints(paths: list[Path]) -> None:
    """Finish or undo a population's checkpoint commit that a kill interrupted.

    The members' new checkpoints are all written as ``checkpoint.next.pt`` before any is
    renamed over ``checkpoint.pt``. If every member has its newest state (a ``next`` file,
    or an already renamed ``checkpoint.pt``) at one step, the renames are finished;
    otherwise the writing did not finish and the ``next`` files are removed, which leaves
    the previous commit.
    """
    def step_of(path: Path) -> int | None:
        if not path.is_file():
            return None
        try:
            return int(load_checkpoint(path, require=("step",))["step"])
        except (CheckpointError, OSError, KeyError, ValueError):
            return None

    nexts = [p.with_name(NEXT_CHECKPOINT) for p in paths]
    if not any(n.exists() for n in nexts):
        return
    newest = [step_of(n) if n.exists() else step_of(p) for p, n in zip(paths, nexts, strict=True)]
    complete = None not in newest and len(set(newest)) == 1
    for p, n in zip(paths, nexts, strict=True):
        if n.exists():
            if complete:
                os.replace(n, p)
            else:
                n.unlink()
    print(("finished" if complete else "undid") + f" an interrupted checkpoint commit of {len(paths)} members",
          file=sys.stderr)


class _Closable(Protocol):
    """What :func:`interruptible` closes at the end: a :class:`RunLogger` or :class:`_Loggers`."""

    def close(self) -> None: ...


class _Loggers:
    """The runs' loggers closed together (what :func:`interruptible` closes)."""

    def __init__(self, runs: list[TrainingRun]) -> None:
        self.runs = runs

    def close(self) -> None:
        for run in self.runs:
            run.logger.close()


def train_runs(
    runs: list[TrainingRun],
    cfg: OnlineConfig,
    act: Callable[[list[np.ndarray[Any, Any]]], list[np.ndarray[Any, Any]]],
    update: Callable[[], Sequence[Mapping[str, Any]]],
    on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
    act_eval: Callable[[Sequence[np.ndarray[Any, Any]]], Sequence[np.ndarray[Any, Any]]] | None = None,
) -> list[dict[str, Any]]:
    """The off-policy loop over one run (:func:`run_off_policy`) or the members of a
    population in lockstep: each step, every run acts (random for the first
    ``learning_starts`` steps, else ``act`` of all their observations), steps its
    environment and stores the transition; then ``update()`` (once ``update_after`` steps
    are stored, ``updates_per_step`` times) returns each run's metrics; then each run does
    its episode bookkeeping and logs; then the evaluations that are due; checkpoints of
    every run when due. ``cfg`` gives the shared schedule (steps, cadences, threads, the
    bar's label). Returns each run's summary.

    ``act_eval``: every run's deterministic action for its observation, in one call. When
    given and every run's evaluation is due at once (the ``eval_every`` cadence of runs
    in lockstep), the runs are evaluated together (:func:`evaluate_together`: one call per
    evaluation step for all of them); otherwise each run by itself (:func:`evaluate`).
    """
    threads = set_threads(cfg.threads, cfg)
    for run in runs:
        if threads.auto:  # what --threads auto chose, in config.json beside the fields
            run.resolved.update(threads=threads.threads, threads_why=threads.why)
    if len(runs) > 1 and cfg.resume:
        recover_checkpoints([Path(run.cfg.out) / "checkpoint.pt" for run in runs])
    for run in runs:
        run.open(on_checkpoint)
    if len({run.step for run in runs}) > 1:
        raise CheckpointError("the members' checkpoints are at different steps: "
                              + ", ".join(f"{run.ckpt_path}: {run.step}" for run in runs))
    step = runs[0].step

    def checkpoint() -> None:
        if len(runs) == 1:
            runs[0].checkpoint(step)
            return
        # a population commits its members' checkpoints together: all are written next to
        # the old ones first, then renamed over them (recover_checkpoints finishes or undoes
        # a commit that a kill interrupted)
        pending = [run for run in runs if run.saved_at != step]
        for run in pending:
            run.checkpoint(step, path=run.ckpt_path.with_name(NEXT_CHECKPOINT))
        for run in pending:
            os.replace(run.ckpt_path.with_name(NEXT_CHECKPOINT), run.ckpt_path)

    update_after = update_start(cfg)
    for note in schedule_notes(runs[0].agent, runs[0].cfg):
        print(f"note: {note}", file=sys.stderr)
    bar = progress_bar(cfg, step)
    t0, steps_at_t0 = time.perf_counter(), step

    def sps() -> float:
        return (step - steps_at_t0) / max(time.perf_counter() - t0, 1e-9)

    lead = runs[0]
    with interruptible(checkpoint, bar, _Loggers(runs), lead.ckpt_path) as stop:
        while step < cfg.total_steps:
            if step < cfg.learning_starts:
                actions = [run.random_action() for run in runs]
            else:
                actions = act([run.obs for run in runs])
            for run, action in zip(runs, actions, strict=True):
                run.env_step(action, step)
            step += 1
            if step > update_after:
                for _ in range(cfg.updates_per_step):
                    # an agent that did not update on this call (DrM every update_every
                    # steps) returns {}: the last update's metrics stay the ones logged
                    for run, metrics in zip(runs, update(), strict=True):
                        run.metrics = metrics or run.metrics
            for run in runs:
                run.after_updates(step, sps)
            evaluate_due(runs, step, act_eval)
            if step % cfg.checkpoint_every == 0 or step == cfg.total_steps:
                stop.save()
            advance_progress(bar, step, cfg.total_steps, lead.agent, lead.last_eval, ret=lead.last_return)
            stop.at_step_boundary(step)
    return [run.summary(step) for run in runs]


def evaluate_due(runs: Sequence[TrainingRun], step: int,
                 act_eval: Callable[[Sequence[np.ndarray[Any, Any]]], Sequence[np.ndarray[Any, Any]]] | None) -> None:
    """Run the evaluations due at ``step`` (:meth:`TrainingRun.eval_due`): all runs
    together through ``act_eval`` when every one is due, else one by one."""
    due = [run for run in runs if run.eval_due(step)]
    if not due:
        return
    if act_eval is None or len(due) != len(runs):
        for run in due:
            run.evaluate(step)
        return
    settings = [run.eval_setting() for run in runs]
    for run in runs:
        run.arm_video(step)
    cfg = runs[0].cfg
    results = evaluate_together(act_eval, [env for env, _ in settings], cfg.eval_episodes,
                                [seed for _, seed in settings], cfg.episode_seeding)
    for run, result in zip(runs, results, strict=True):
        run.record_eval(step, result)


@contextmanager
def interruptible(checkpoint: Callable[[], None], bar: Any, logger: _Closable, path: Path | None = None,
                   unit: str = "step") -> Iterator[_StopSignals]:
    """The body of a training loop (shared by the online and offline loops): SIGINT,
    SIGTERM and SIGHUP handled as the module docstring says (the loop calls
    ``stop.at_step_boundary(...)`` at the end of each step), the previous handlers restored
    and the bar and the logger closed however it ends."""
    stop = _StopSignals(checkpoint, path, unit)
    stop.install()
    try:
        yield stop
    finally:
        stop.restore()
        if bar is not None:
            bar.close()
        logger.close()
    stop.redeliver()


def progress_bar(cfg: RunConfig, step: int, unit: str = "step", label: str | None = None) -> Any:
    """The live tqdm bar of a loop (None with ``--no-progress``), ``"<algo> <label or env>"``."""
    if not cfg.progress:
        return None
    from tqdm.auto import tqdm

    desc = f"{cfg.algo} {cfg.env if label is None else label}"
    return tqdm(total=cfg.total_steps, initial=step, desc=desc, unit=unit, dynamic_ncols=True, smoothing=0.05)


def progress_postfix(progress: dict[str, Any], last_eval: dict[str, float], **head: float) -> dict[str, str]:
    """The bar's postfix: the loop's own numbers ``head`` (one decimal), the last evaluation
    (normalised score where there is one, return, success rate where known), then the
    agent's ``progress()`` (causal weights as ``w=[...]``, floats to 3 significant digits).

    Example:
        >>> progress_postfix({"weights": [1.5, 0.5], "alpha": 0.25}, {"return_mean": -3.14, "success_rate": math.nan}, ret=2.0)
        {'ret': '2.0', 'eval': '-3.1', 'w': '[1.50 0.50]', 'alpha': '0.25'}
    """
    post = {k: f"{v:.1f}" for k, v in head.items()}
    if last_eval:
        if "normalized_score" in last_eval:
            post["score"] = f"{last_eval['normalized_score']:.1f}"
        post["eval"] = f"{last_eval['return_mean']:.1f}"
        if math.isfinite(last_eval.get("success_rate", math.nan)):
            post["succ"] = f"{last_eval['success_rate']:.2f}"
    extra = {k: v for k, v in progress.items() if not k.startswith("causal/")}  # the log's, not the bar's
    if "weights" in extra:
        post["w"] = _format_weights(extra.pop("weights"))
    post.update({k: (f"{v:.3g}" if isinstance(v, float) else str(v)) for k, v in extra.items()
                 if not (isinstance(v, float) and math.isnan(v))})  # e.g. reset/last_eta before a reset
    return post


def advance_progress(bar: Any, step: int, total: int, agent: Any, last_eval: dict[str, float], **head: float) -> None:
    """Advance ``bar`` (None: no bar) by one step; every 50 steps and at ``total``, refresh
    its :func:`progress_postfix` (``agent.progress()`` is read only then)."""
    if bar is None:
        return
    bar.update(1)
    if step % 50 == 0 or step == total:
        bar.set_postfix(progress_postfix(agent.progress(), last_eval, **head), refresh=False)


def first_reset_update(interval: int, start: int) -> int:
    """The first policy update at which a 1-based reset schedule of ``interval`` and ``start``
    is due: :meth:`ace_plug.DormancyGuidedReset.first_due` of such a schedule.

    Example:
        >>> first_reset_update(3_000, 3_000), first_reset_update(200_000, 5_000), first_reset_update(40, 100)
        (3000, 200000, 120)
    """
    from ace_plug.dormancy import first_due_update

    return first_due_update(interval, start)


def schedule_notes(agent: Any, cfg: Any) -> list[str]:
    """What a run cannot do within ``cfg.total_steps``, said before it starts: no update
    (learning starts at or after the last step), no causal fit (D_c cannot fill), no soft
    reset (the first is due after the run's last policy update). Empty when all can happen.

    Policy updates are counted as at most ``updates_per_step`` per step after the first
    update, divided by ``policy_delay`` where the agent has one, so a note is given only
    when even that upper bound falls short.
    """
    total, start = int(cfg.total_steps), update_start(cfg)
    notes: list[str] = []
    if start >= total:
        notes.append(f"no gradient update can happen: updates start after step {start} (--learning-starts / "
                     f"--update-after) and the run ends at step {total} (--total-steps)")
    ace = getattr(agent, "ace", None)
    tracker = getattr(ace, "causal_tracker", None)
    if tracker is not None and tracker.warmup > total:
        notes.append(f"no causal fit can happen: the first needs {tracker.warmup} transitions in D_c "
                     f"(--causal-sample-size) and the run makes {total}; the weights stay 1")
    reset = getattr(ace, "ace_reset", None)
    if reset is not None:
        updates = max(0, total - start) * int(getattr(cfg, "updates_per_step", 1)) // int(getattr(cfg, "policy_delay", 1))
        first = int(reset.first_due())  # the reset's own schedule (1- or 0-based count)
        if first > updates:
            notes.append(f"no soft reset can happen: the first is due at policy update {first} (--reset-interval "
                         f"{reset.interval}, --reset-start {reset.start}) and the run makes at most {updates}")
    return notes


def end_notes(agent: Any, step: int, cfg: Any) -> list[str]:
    """The end-of-run lines on what did not happen: no gradient update, no soft reset."""
    notes: list[str] = []
    if step <= update_start(cfg):
        notes.append(f"no gradient update was made: updates start after step {update_start(cfg)}, the run ended "
                     f"at step {step}; the policy is its initial one")
    ace = getattr(agent, "ace", None)
    reset = getattr(ace, "ace_reset", None)
    if reset is not None and ace is not None and not ace.history["resets"]:
        first = int(reset.first_due())  # the reset's own schedule (1- or 0-based count)
        notes.append(f"no soft reset happened: the first is due at policy update {first}, the run made {ace.updates}")
    return notes


def print_summary(summary: dict[str, Any], run: str, unit: str = "step") -> dict[str, Any]:
    """Print a script's end-of-run lines (last evaluation, where the files are); returns ``summary``.

    Shared by every agent's ``main`` and by both loops' summaries: the success rate is shown
    where the environment reports one, the normalised score where the run has one (offline).

    Example:
        >>> _ = print_summary({"step": 10, "last_eval": {"return_mean": -3.14, "success_rate": 0.5},
        ...                    "out": "runs/x", "plots": {"learning_curve": "runs/x/learning_curve.png"}}, "ace on Pendulum-v1")
        <BLANKLINE>
        finished ace on Pendulum-v1 at step 10: eval return -3.1, success 0.50
        logs, checkpoint and plots in runs/x/: learning_curve.png
    """
    ev = summary["last_eval"]
    line = f"\nfinished {run} at {unit} {summary['step']}: eval return {ev.get('return_mean', math.nan):.1f}"
    if math.isfinite(ev.get("success_rate", math.nan)):
        line += f", success {ev['success_rate']:.2f}"
    if "normalized_score" in ev:
        line += f", normalised score {ev['normalized_score']:.1f}"
    print(line)
    for note in summary.get("notes", []):
        print(note)
    if summary.get("causal_summary"):
        print(summary["causal_summary"])
    print(f"logs, checkpoint and plots in {summary['out']}/: " + ", ".join(Path(p).name for p in summary["plots"].values()))
    return summary


def causal_summary(agent: Any) -> str | None:
    """The end-of-run line of an agent's causal weights, "k of n fits gave uniform weights
    (s skipped)" (:meth:`ace_plug.ACE.causal_summary`); None for an agent without them."""
    ace = getattr(agent, "ace", None)
    return ace.causal_summary() if ace is not None else None


def _final_plots(agent: OffPolicyAgent, out: Path, title: str) -> dict[str, str]:
    from integrations.analysis.plots import plot_dormancy

    plots: dict[str, str] = {}
    try:
        # the learning curve with the training episodes and the resets at their steps; the
        # weights at each fit with the uniform / skipped fits marked; the dormancy
        # (see integrations.analysis.plots)
        curve = plot_learning_curve(out / "eval.csv", out / "learning_curve.png", title=title, ylabel="return",
                                    episodes_csv=out / "episodes.csv", train_csv=out / "train.csv",
                                    resets_csv=out / "resets.csv")
        if curve is not None:
            plots["learning_curve"] = str(curve)
        steps, weights = agent.causal_history()
        fig = plot_causal_weights(steps, weights, out / "causal_weights.png", title=f"causal weights, {title}",
                                  train_csv=out / "train.csv", fits_csv=out / "fits.csv")
        if fig is not None:
            plots["causal_weights"] = str(fig)
        dorm = plot_dormancy(out / "train.csv", out / "dormancy.png", title=f"gradient dormancy, {title}",
                             resets_csv=out / "resets.csv")
        if dorm is not None:
            plots["dormancy"] = str(dorm)
    except ImportError:  # matplotlib is the optional `plots` extra
        pass
    return plots


def _to_json(cfg: Any, resolved: Mapping[str, Any] | None = None) -> str:
    """``config.json``: every field of ``cfg``, and ``"resolved"``: what the run chose for
    its user (absent when nothing was)."""
    import json

    record = dataclasses.asdict(cfg)
    if resolved:
        record["resolved"] = dict(resolved)
    return json.dumps(record, indent=2, default=str)
