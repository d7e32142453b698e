"""Plumbing shared by every reference agent: one implementation of each piece.

* :mod:`~integrations.common.envs`: :func:`make_env` for the paper's suites.
* :mod:`~integrations.common.buffer`: :class:`ReplayBuffer`.
* :mod:`~integrations.common.networks`: actor, batched critic ensemble, Polyak update.
* :mod:`~integrations.common.runtime`: the off-policy training loop (eval, logs, checkpoints,
  resume, signals, the figures hook) and the shared command-line flags (:class:`RunConfig` for
  every agent, :class:`OnlineConfig` for the online ones), one module per job;
  :mod:`~integrations.common.loop` re-exports them under their old address.
"""

from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.envs import list_suites, make_env, success_from_info
from integrations.common.networks import EnsembleCritic, EnsembleLinear, SquashedGaussianActor, soft_update
from integrations.common.runtime.configs import OnlineConfig, RunConfig
from integrations.common.runtime.evaluation import evaluate
from integrations.common.runtime.training import run_off_policy

__all__ = [
    "Batch",
    "ReplayBuffer",
    "list_suites",
    "make_env",
    "success_from_info",
    "OnlineConfig",
    "RunConfig",
    "evaluate",
    "run_off_policy",
    "EnsembleCritic",
    "EnsembleLinear",
    "SquashedGaussianActor",
    "soft_update",
]
