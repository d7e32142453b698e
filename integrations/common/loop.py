"""The off-policy training loop every reference agent shares, under its old address.

The loop lives in :mod:`integrations.common.runtime`, one module per job; this module
re-exports the public names of all of them, so ``from integrations.common.loop import
RunConfig, run_off_policy`` keeps working:

* :mod:`~integrations.common.runtime.configs`: :class:`RunConfig`, :class:`OnlineConfig`,
  :data:`PRESET_NAMES`, :data:`EPISODE_SEEDINGS`, :data:`EVAL_ENVS`, :func:`update_start`;
* :mod:`~integrations.common.runtime.threads`: :func:`resolve_device`, :func:`choose_threads`,
  :func:`threads_of`, :func:`set_threads`, :class:`ThreadChoice`, :func:`cpu_cores`;
* :mod:`~integrations.common.runtime.startup`: :func:`seed_everything`, :func:`online_envs`,
  :func:`prepare_envs`, :func:`render_modes`, :func:`record_evaluations`;
* :mod:`~integrations.common.runtime.evaluation`: :func:`episode_seed`, :func:`evaluate`,
  :func:`evaluate_together`;
* :mod:`~integrations.common.runtime.resume`: :data:`RESUME_MAY_DIFFER`,
  :func:`check_resume_packages`, :func:`resume_config_differences`,
  :func:`check_resume_config`, :func:`load_into`, :func:`recover_checkpoints`;
* :mod:`~integrations.common.runtime.signals`: :data:`STOP_SIGNALS`, :func:`interruptible`;
* :mod:`~integrations.common.runtime.run`: :class:`TrainingRun`;
* :mod:`~integrations.common.runtime.training`: :func:`run_off_policy`, :func:`train_runs`,
  :func:`evaluate_due`, :class:`OffPolicyAgent`;
* :mod:`~integrations.common.runtime.console`: :func:`progress_bar`, :func:`progress_postfix`,
  :func:`advance_progress`, :func:`schedule_notes`, :func:`end_notes`, :func:`print_summary`,
  :func:`causal_summary`, :class:`Figures`, :func:`final_figures`.

The names here are the same objects, so a test or a benchmark that replaces one (monkeypatch)
must replace it in the module that reads it, not here: e.g. ``runtime.training.evaluate_due``
(read by :func:`train_runs`), ``runtime.run.final_figures`` (read by
:meth:`TrainingRun.summary`).
"""

from __future__ import annotations

from integrations.common.runtime.configs import (
    EPISODE_SEEDINGS,
    EVAL_ENVS,
    PRESET_NAMES,
    OnlineConfig,
    RunConfig,
    update_start,
)
from integrations.common.runtime.console import (
    Figures,
    advance_progress,
    causal_summary,
    end_notes,
    final_figures,
    first_reset_update,
    print_summary,
    progress_bar,
    progress_postfix,
    schedule_notes,
)
from integrations.common.runtime.evaluation import episode_seed, evaluate, evaluate_together
from integrations.common.runtime.resume import (
    NEXT_CHECKPOINT,
    RESUME_MAY_DIFFER,
    check_resume_config,
    check_resume_packages,
    load_into,
    recover_checkpoints,
    resume_config_differences,
)
from integrations.common.runtime.run import TrainingRun
from integrations.common.runtime.signals import STOP_SIGNALS, interruptible
from integrations.common.runtime.startup import (
    online_envs,
    prepare_envs,
    record_evaluations,
    render_modes,
    seed_everything,
)
from integrations.common.runtime.threads import (
    AUTO_THREADS_GEMM,
    AUTO_THREADS_MAX,
    ThreadChoice,
    choose_threads,
    cpu_cores,
    resolve_device,
    set_threads,
    threads_of,
)
from integrations.common.runtime.training import OffPolicyAgent, evaluate_due, run_off_policy, train_runs

__all__ = [
    "RunConfig", "OnlineConfig", "OffPolicyAgent", "evaluate", "evaluate_together", "run_off_policy", "seed_everything",
    "set_threads", "resolve_device", "prepare_envs", "check_resume_packages", "record_evaluations", "render_modes",
    "choose_threads", "threads_of", "ThreadChoice", "AUTO_THREADS_GEMM",
    "AUTO_THREADS_MAX", "cpu_cores",
    "progress_postfix", "advance_progress", "print_summary", "RESUME_MAY_DIFFER", "STOP_SIGNALS",
    "resume_config_differences", "check_resume_config", "interruptible", "progress_bar", "load_into",
    "PRESET_NAMES", "EPISODE_SEEDINGS", "EVAL_ENVS", "episode_seed", "update_start", "TrainingRun", "train_runs", "recover_checkpoints", "NEXT_CHECKPOINT",
    # public before, outside __all__
    "online_envs", "evaluate_due", "first_reset_update", "schedule_notes", "end_notes", "causal_summary",
    # the end-of-run figures hook
    "Figures", "final_figures",
]
