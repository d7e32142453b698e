"""ACE on REDQ: the causality-aware entropy and the dormancy-guided reset on a high
update-to-data backbone (ACE paper, Appendix "Generalizability of ACE", Figure 23).

REDQ (Chen et al., "Randomized Ensembled Double Q-Learning: Learning Fast Without a Model",
ICLR 2021, Algorithm 1) is SAC with three changes, and :class:`REDQAgent` is
:class:`integrations.sac_ace.SACAgent` with exactly those:

1. an ensemble of ``N = 10`` critics and ``N`` target critics (one batched
   :class:`~integrations.common.networks.EnsembleCritic`, ``--critics``);
2. the in-target minimisation runs over a random subset of ``M = 2`` target critics, drawn
   anew for every minibatch (:meth:`REDQAgent.target_q`, ``--target-critics``), while the
   policy maximises the **mean of all N** online critics (:meth:`REDQAgent.policy_q`);
3. an update-to-data ratio ``G = 20``: one :meth:`REDQAgent.update` (one environment step)
   makes ``G`` critic updates, each on a fresh minibatch and each followed by a Polyak update
   of all targets, then **one** policy and temperature update (``--utd-ratio``; the loop's
   ``--updates-per-step`` still multiplies the whole block).

``--preset authors`` takes from the ACE authors' code what ACE adds and how networks are
initialised (:data:`REDQ_AUTHORS_PRESET`: the reset's schedule, threshold, eta floor and
fresh inits, xavier init, separate actor heads, log-std in [-20, 2], 10,000 random steps
with updates during them, 200-step Meta-World episodes, the estimator) and keeps REDQ's own
backbone (N, M, G, 256 x 2 networks with ReLU, batch 256, Polyak every critic update);
``--policy-delay`` is 1 here: REDQ's ratio of critic to policy updates is ``--utd-ratio``.

``--algo`` picks a row of :data:`VARIANTS`. ACE plugs in as in SAC (search for ``# ACE:``
here and in ``sac_ace.py``); the soft reset covers the policy and **all N critics and N
targets**, and its interval counts policy updates, i.e. environment steps.

Example (a few seconds)::

    python integrations/redq_ace.py --env Pendulum-v1 --algo ace-redq --total-steps 2000 \\
        --learning-starts 500 --hidden 64 --batch-size 64 --utd-ratio 4 --out runs/redq_demo
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np  # noqa: F401 - the doctests use it
import torch

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations.common.agent import Variant, reset_metrics, variants_help
from integrations.common.buffer import ReplayBuffer
from integrations.common.config import flag, parse_config
from integrations.common.networks import soft_update
from integrations.sac_ace import AUTHORS_PRESET, SACAgent, SACConfig, report, train_agent

__all__ = [
    "REDQConfig", "REDQAgent", "MBPO_TARGET_ENTROPY", "resolve_target_entropy", "train", "main", "VARIANTS", "ALGOS",
    "REDQ_AUTHORS_PRESET",
]

#: ``--algo`` -> the ACE plug-ins it uses (the CLI choices come from it).
VARIANTS: dict[str, Variant] = {
    "ace-redq": Variant(causal_entropy=True, soft_reset=True),
    "redq": Variant(causal_entropy=False, soft_reset=False),
}
ALGOS: tuple[str, ...] = tuple(VARIANTS)

#: Target entropies of MBPO (Janner et al. 2019) that the REDQ release uses by default.
MBPO_TARGET_ENTROPY: dict[str, float] = {"Hopper": -1.0, "HalfCheetah": -3.0, "Walker2d": -3.0, "Ant": -4.0, "Humanoid": -2.0}


def resolve_target_entropy(spec: str, env_name: str, action_dim: int) -> float:
    """The temperature's target entropy from ``--target-entropy``.

    ``"auto"``: ``-dim A`` (SAC, Haarnoja et al. 2018b); ``"mbpo"``: REDQ's per-task value
    for the MuJoCo family of ``env_name`` (``Walker2d-v5`` -> -3); anything else: a number.

    Example:
        >>> resolve_target_entropy("auto", "Walker2d-v5", 6), resolve_target_entropy("mbpo", "Walker2d-v5", 6)
        (-6.0, -3.0)
    """
    if spec == "auto":
        return -float(action_dim)
    if spec == "mbpo":
        family = env_name.split("/")[-1].split("-v")[0]
        if family not in MBPO_TARGET_ENTROPY:
            raise ValueError(
                f"--target-entropy mbpo has no value for {env_name!r}; known: {sorted(MBPO_TARGET_ENTROPY)} "
                "(use 'auto' for -dim A or give a number)"
            )
        return MBPO_TARGET_ENTROPY[family]
    try:
        value = float(spec)
    except ValueError:
        raise ValueError(f"--target-entropy must be 'auto', 'mbpo' or a number, got {spec!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"--target-entropy must be finite, got {spec!r}")
    return value


@dataclass
class REDQConfig(SACConfig):
    """REDQ / ACE-REDQ settings. Defaults: REDQ's (Chen et al. 2021 and its released code)."""

    algo: str = flag("ace-redq", variants_help(VARIANTS), choices=ALGOS)
    out: str = flag("runs/redq_ace", "run directory: logs, checkpoints, plots")
    hidden: int = flag(256, "hidden units per layer (REDQ: 256)", low=1)
    batch_size: int = flag(256, "minibatch size (REDQ: 256)", low=1)
    learning_starts: int = flag(5_000, "random-action steps before learning starts (REDQ: 5,000)", low=0)
    critics: int = flag(10, "N: critics in the ensemble (REDQ: 10)", low=1)
    target_critics: int = flag(2, "M: target critics drawn per minibatch for the in-target min (REDQ: 2)", low=1,
                               at_most="critics")
    utd_ratio: int = flag(20, "G: critic updates per policy update, i.e. per environment step (REDQ: 20)", low=1)
    target_update_interval: int = flag(1, "critic updates between Polyak updates of all targets (REDQ: 1)", low=1)
    target_entropy: str = flag("auto", "temperature target: auto (-dim A), mbpo (REDQ's per-task values) or a number")
    policy_delay: int = flag(1, "must be 1: REDQ makes one policy update per --utd-ratio critic updates", low=1, high=1,
                             reason="REDQ's policy schedule is --utd-ratio")


#: ``--preset authors`` on REDQ: the ACE authors' values of :data:`~integrations.sac_ace.AUTHORS_PRESET`
#: except those of REDQ's own backbone (network size and activations, policy delay, Polyak schedule).
REDQ_AUTHORS_PRESET: dict[str, object] = {
    k: v for k, v in AUTHORS_PRESET.items()
    if k not in ("hidden", "layers", "actor_activation", "critic_activation", "policy_delay", "target_update_interval")
}
REDQConfig.PRESETS = {"paper": {}, "authors": REDQ_AUTHORS_PRESET}


class REDQAgent(SACAgent):
    """REDQ (Chen et al. 2021, Algorithm 1) with the ACE plug-ins (see the module docstring).

    Constructed like :class:`~integrations.sac_ace.SACAgent` ``(obs_dim, action_space, cfg, device)``.

    Example:
        >>> cfg = REDQConfig(hidden=16, batch_size=8, utd_ratio=3, critics=5, env="Pendulum-v1")
        >>> agent = REDQAgent(3, gym.spaces.Box(-2.0, 2.0, (1,), np.float32), cfg, torch.device("cpu"))
        >>> buffer = ReplayBuffer(3, 1, 100, seed=0)
        >>> for t in range(20):
        ...     buffer.add(np.zeros(3) + t, [0.5], 1.0, np.ones(3), False, False)
        >>> _ = agent.update(buffer)
        >>> agent.critic_updates, agent.updates, agent.critic(torch.zeros(4, 3), torch.zeros(4, 1)).shape
        (3, 1, torch.Size([5, 4]))
    """

    VARIANTS: ClassVar[dict[str, Variant]] = VARIANTS
    RNGS: ClassVar[tuple[str, ...]] = ("subset_rng",)

    #: ``--population`` batches REDQ: each member draws its target subsets from its own
    #: generator (:meth:`bind_population`, :meth:`target_q`).
    POPULATION_UNSUPPORTED: ClassVar[str | None] = None

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: REDQConfig, device: torch.device) -> None:
        if not 1 <= cfg.target_critics <= cfg.critics:
            raise ValueError(f"need 1 <= target_critics (M) <= critics (N), got M={cfg.target_critics}, N={cfg.critics}")
        if cfg.utd_ratio < 1:
            raise ValueError(f"utd_ratio (G) must be >= 1, got {cfg.utd_ratio}")
        super().__init__(obs_dim, action_space, cfg, device)
        self.cfg: REDQConfig = cfg
        self.target_entropy = resolve_target_entropy(cfg.target_entropy, cfg.env, self.action_dim)
        # REDQ (2): the generator of the target subsets (seeded, saved in checkpoints)
        self.subset_rng = torch.Generator().manual_seed(cfg.seed)
        self.last_subset = torch.arange(cfg.target_critics)
        self.critic_updates = 0
        #: a population's fused agent: its members (each draws its own subsets; :meth:`bind_population`)
        self.subset_members: list[REDQAgent] | None = None

    def bind_population(self, members: Sequence[REDQAgent]) -> None:
        """On a population's fused agent (:class:`integrations.common.population.Population`):
        each member's target subsets come from the member's own generator."""
        self.subset_members = list(members)

    # -- the two REDQ value estimates -------------------------------------------------
    def target_subset(self) -> torch.Tensor:
        """``M`` distinct members drawn uniformly from the ``N`` target critics."""
        self.last_subset = torch.randperm(self.cfg.critics, generator=self.subset_rng)[: self.cfg.target_critics]
        return self.last_subset

    def target_members(self) -> torch.Tensor:
        """A fresh random subset ``M`` of the target critics (:meth:`target_subset`), ``(M,)``;
        in a population each member's own from its own generator, as its ``P = 1`` run draws
        it: ``(P, M)``. The closed-form target (:func:`integrations.common.analytic.target_value`)
        and :meth:`target_q` both take it."""
        if self.subset_members is None:
            return self.target_subset().to(self.device)
        return torch.stack([m.target_subset() for m in self.subset_members]).to(self.device)

    def target_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """REDQ (2): ``min_{i in M} Qbar_i(s, a)``, ``M`` a fresh random subset of the targets
        (:meth:`target_members`); only the ``M`` drawn are evaluated. ``(B,)``, or ``(P, B)``
        for a population's ``(P, B, .)`` inputs."""
        return self.critic_target(obs, action, members=self.target_members()).min(dim=-2).values

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """REDQ (2): the policy maximises ``(1/N) sum_i Q_i(s, a)`` over all online critics
        (``(B,)``; ``(P, B)`` in a population)."""
        return self.critic(obs, action).mean(dim=-2)

    # -- learning -----------------------------------------------------------------------
    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """REDQ (3): ``G`` critic steps, each on a fresh minibatch and followed by Polyak on all
        targets; then SAC's actor step, ACE reset and temperature step on the last minibatch."""
        cfg = self.cfg
        metrics: dict[str, Any] = {}
        for _ in range(cfg.utd_ratio):
            batch = buffer.sample(cfg.batch_size, self.device)
            metrics = self.critic_step(batch, self.critic_target_value(batch))
            self.critic_updates += 1
            if self.critic_updates % cfg.target_update_interval == 0:
                soft_update(self.critic_target, self.critic, cfg.polyak)
        log_prob, actor_metrics = self.actor_step(batch)
        metrics |= actor_metrics
        # ACE: right after the actor's step: measure its gradient dormancy (when due) and soft reset (Eq. 4).
        metrics |= reset_metrics(self.ace.after_actor_backward())
        metrics |= self.temperature_step(log_prob)
        return metrics

    # -- checkpoints ------------------------------------------------------------------


def train(cfg: REDQConfig) -> dict[str, Any]:
    """Train one run; returns the loop's summary (last evaluation, run directory, plots, agent).

    Example (about a minute on 2 cores)::

        from integrations.redq_ace import REDQConfig, train
        train(REDQConfig(env="Pendulum-v1", total_steps=2_000, learning_starts=500, hidden=64,
                         batch_size=64, utd_ratio=4, causal_sample_size=500, causal_interval=500,
                         out="runs/redq_demo"))
    """
    return train_agent(REDQAgent, cfg)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(REDQConfig, argv, description=__doc__.split("\n\n")[0])
    return report(cfg, train(cfg))


if __name__ == "__main__":
    main()
