"""Plumbing shared by every reference agent: one implementation of each piece.

* :mod:`~integrations.common.envs`: :func:`make_env` for the paper's suites.
* :mod:`~integrations.common.buffer`: :class:`ReplayBuffer`.
* :mod:`~integrations.common.networks`: actor, batched critic ensemble, Polyak update.
* :mod:`~integrations.common.loop`: the off-policy training loop (eval, logs, checkpoints,
  resume, plots) and the shared command-line flags (:class:`RunConfig` for every agent,
  :class:`OnlineConfig` for the online ones).
"""

from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.envs import list_suites, make_env, success_from_info
from integrations.common.loop import OnlineConfig, RunConfig, evaluate, run_off_policy
from integrations.common.networks import EnsembleCritic, EnsembleLinear, SquashedGaussianActor, soft_update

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
