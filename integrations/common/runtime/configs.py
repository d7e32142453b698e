"""The run configurations every agent script shares: :class:`RunConfig` (online and offline
agents), :class:`OnlineConfig` (agents that step an environment), the preset names and the
choices of a few flags, and :func:`update_start` (when the updates of an online run start).

Every field is a command-line flag (:mod:`integrations.common.config`), with the same name
in every agent script.
"""

from __future__ import annotations

from dataclasses import dataclass

from integrations.common.config import Presets, apply_preset, flag, validate
from integrations.common.envs import check_package_names
from integrations.common.precision import PRECISION_CHOICES
from integrations.common.runlog import WANDB_MODES

__all__ = ["RunConfig", "OnlineConfig", "PRESET_NAMES", "EPISODE_SEEDINGS", "EVAL_ENVS", "update_start"]

#: ``--episode-seeding``: a new reset seed per episode (default) or ``--seed`` for every episode.
EPISODE_SEEDINGS: tuple[str, ...] = ("per-episode", "fixed")
#: ``--eval-on``: evaluate on a separate environment (default) or on the training one.
EVAL_ENVS: tuple[str, ...] = ("separate", "train")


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
        "fp32", "update precision: fp32; bf16 (bfloat16 matrix products in the update; weights, Adam state, targets, "
                "losses, log-probs and temperature stay float32; fast on CPUs with AVX512-BF16 or AMX and on GPUs, "
                "for wide networks or populations: 3.6-4.4x fp32 for 256-512 wide products on an AVX512-BF16 EPYC, "
                "0.71x for one 64-wide layer; slower on CPUs without AVX512-BF16 / AMX, with a warning); fp64 (every "
                "network, optimiser state and loss in float64: numerical reference runs whose numbers hardly depend "
                "on the CPU's kernels; ~2x slower, not on MPS); or auto (bf16 where the device has fast bfloat16 and "
                "batch x hidden^2 x population >= 2^23, else fp32: see choose_precision in integrations.common.precision; "
                "said at start, recorded in config.json)", choices=PRECISION_CHOICES,
    )
    gym_packages: tuple[str, ...] = flag(
        (), "import these packages before building the environments, so that the gymnasium ids they register "
            "(--env MyEnv-v0; offline: random:MyEnv-v0 or a dataset's --eval-env) can be used; recorded in "
            "config.json: --resume of such a run needs them given again (a file never names a module to import)",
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
        apply_preset(self)
        validate(self)
        self.check_together()

    def check_together(self) -> None:
        """Checks of fields against each other that a range cannot say (raise ``ValueError``);
        a config class adds its own here (calling this one), not in a ``__post_init__`` of its
        own. Here: ``gym_packages`` are module names (made a tuple)."""
        try:
            self.gym_packages = check_package_names(self.gym_packages)
        except (TypeError, ValueError) as err:
            raise type(err)(f"{type(self).__name__}: gym_packages: {err}") from None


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
    capture_video: bool = flag(
        False, "record the first episode of every evaluation as <out>/videos/eval-step<step>.mp4 (gymnasium's "
               "RecordVideo; needs moviepy: pip install 'ace-plug[video]', and an environment that renders "
               "rgb_array frames: MuJoCo on a CPU with MUJOCO_GL=egl or osmesa); the evaluation numbers are the "
               "same with and without it",
    )

    def check_together(self) -> None:
        """An evaluation on the training env comes between its episodes: ``eval_on="train"``
        needs ``eval_every_episodes``; and :class:`RunConfig`'s checks."""
        super().check_together()
        if self.eval_on == "train" and not self.eval_every_episodes:
            raise ValueError(
                f"{type(self).__name__}: eval_on='train' needs eval_every_episodes >= 1: an evaluation every "
                "--eval-every steps would reset the training env in the middle of an episode"
            )


def update_start(cfg: OnlineConfig) -> int:
    """The environment steps after which :func:`run_off_policy` updates: ``update_after``,
    or ``learning_starts`` when it is -1 (updates start when the random steps end).

    Example:
        >>> update_start(OnlineConfig(learning_starts=100)), update_start(OnlineConfig(learning_starts=100, update_after=32))
        (100, 32)
    """
    return cfg.learning_starts if cfg.update_after < 0 else cfg.update_after
