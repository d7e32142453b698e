"""A SAC variant of your own, with ACE, closed-form gradients and populations for free.

"Mean-Q SAC": the policy maximises the **mean** of the critics instead of SAC's min (the
critics' target keeps SAC's clipped double-Q min), and the actor has a learning rate of its
own (``--actor-lr``). Everything else is :class:`integrations.sac_ace.SACAgent`'s:

* what the agent declares: its ``--algo`` table (:data:`VARIANTS`), its config
  (:class:`MeanQConfig`, one new flag) and two hooks (:meth:`MeanQAgent.policy_q`,
  :meth:`MeanQAgent.learning_rates`);
* what it gets without a line of its own: ACE (``agent.ace``: the causal weights in every
  log-prob, the soft reset right after the actor's step), the closed-form gradients of every
  step (the plan finds that the new actor step equals the "mean over the critics" form; see
  ``config.json`` -> ``"resolved"`` -> ``"gradients"``), ``--compile``, ``--population P``,
  checkpoints, ``--resume``, logs and plots.

Run it from a checkout (a few seconds)::

    python examples/custom_sac_variant.py --env Pendulum-v1 --total-steps 2000 \\
        --learning-starts 500 --hidden 64 --batch-size 64 --out runs/meanq

Its page: ``docs/adding-an-agent.md``; its tests: ``tests/test_custom_agent.py``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

if __package__ in (None, ""):  # run as a script from a checkout: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch

from integrations.common.agent import Variant, variants_help
from integrations.common.config import flag, parse_config
from integrations.sac_ace import SACAgent, SACConfig, report, train_agent

#: ``--algo`` -> the ACE plug-ins it uses. Names of their own: the study finds an agent by
#: its algorithms, and two agents may not claim one name (``integrations.registry``).
VARIANTS: dict[str, Variant] = {
    "ace-meanq": Variant(causal_entropy=True, soft_reset=True),  # causal entropy + soft reset
    "causal-meanq": Variant(causal_entropy=True, soft_reset=False),  # causal entropy only
    "meanq": Variant(causal_entropy=False, soft_reset=False),  # neither: plain mean-Q SAC
}
ALGOS: tuple[str, ...] = tuple(VARIANTS)


@dataclass
class MeanQConfig(SACConfig):
    """Mean-Q SAC's settings: SAC's (the paper's table), its own ``--algo`` table and ``--actor-lr``."""

    algo: str = flag("ace-meanq", variants_help(VARIANTS), choices=ALGOS)
    out: str = flag("runs/meanq_sac", "run directory: logs, checkpoints, plots")
    actor_lr: float = flag(3e-4, "Adam learning rate of the actor (the critics and the temperature keep --lr)",
                           low=0.0, low_exclusive=True)


class MeanQAgent(SACAgent):
    """SAC whose policy maximises the mean of the critics; built like ``SACAgent(obs_dim, action_space, cfg, device)``.

    ``agent.plan.record()["actor"]`` is ``"closed form (mean over the critics)"``: the plan,
    chosen when the agent is built, found the closed form that equals :meth:`policy_q`."""

    VARIANTS: ClassVar[dict[str, Variant]] = VARIANTS

    def learning_rates(self) -> tuple[float, float, float]:
        """Adam's learning rates of (actor, critics, temperature)."""
        return self.cfg.actor_lr, self.cfg.lr, self.cfg.lr

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """What the policy maximises: ``(1/E) sum_j Q_j(s, a)``, the mean over the E critics.

        ``self.critic(obs, action)`` is ``(E, B)``, or ``(P, E, B)`` in a population, so
        the mean over dim -2 serves both: no population branch here."""
        return self.critic(obs, action).mean(dim=-2)


def train(cfg: MeanQConfig) -> dict[str, Any]:
    """Train one run (``cfg.population`` runs with ``--population``): SAC's loop on :class:`MeanQAgent`."""
    return train_agent(MeanQAgent, cfg)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The command line: every flag of ``integrations/sac_ace.py`` plus ``--actor-lr``."""
    cfg = parse_config(MeanQConfig, argv, description=__doc__.split("\n\n")[0])
    return report(cfg, train(cfg))


if __name__ == "__main__":
    main()
