"""ACE on BAC: the causality-aware entropy and the dormancy-guided reset on the BEE
operator (ACE paper, Appendix "Generalizability of ACE", Figure 22).

BAC (Ji et al., "Seizing Serendipity: Exploiting the Value of Past Success in Off-Policy
Actor-Critic", 2023) is SAC whose critic target is the Blended Exploitation and
Exploration (BEE) operator, and :class:`BACAgent` is :class:`integrations.sac_ace.SACAgent`
with exactly that change:

* a state-value network ``V(s)`` fitted by expectile regression (expectile ``tau = 0.7``,
  :func:`~integrations.common.losses.expectile_loss`) toward ``min_j Qbar_j(s, a_D)`` on
  **buffer** actions ``a_D``: an in-sample estimate of the best value the data has already
  reached (the exploitation value, as in IQL, Kostrikov et al. 2022); its step is the first
  step of :meth:`BACAgent.update`;
* the critic target blends it with SAC's soft target (:meth:`BACAgent.critic_target_value`)::

      y = lambda * (r + gamma * V(s'))
          + (1 - lambda) * (r + gamma * (min_j Qbar_j(s', a') - alpha * log pi(a'|s'))),  a' ~ pi(s')

  (``gamma`` times ``1 - terminated``); ``lambda = 0.5`` fixed (``--bee-lambda``).

``--preset authors`` is SAC's (:data:`~integrations.sac_ace.AUTHORS_PRESET`: the ACE
authors' code shares BAC's code base), policy delay 2 included; V is built like a critic.

``--algo`` picks a row of :data:`VARIANTS`. ACE plugs in as in SAC (search for ``# ACE:``
here and in ``sac_ace.py``): the causal weighted log-prob replaces ``log pi`` wherever it
appears (the exploration half of the BEE target, the actor loss, the temperature loss), and
the soft reset covers the policy, the critics, the target critics **and V**.

Example (a few seconds)::

    python integrations/bac_ace.py --env Pendulum-v1 --algo ace-bac --total-steps 2000 \\
        --learning-starts 500 --hidden 64 --batch-size 64 --out runs/bac_demo
"""

from __future__ import annotations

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

from ace_plug.dormancy import GroupLike, ResetGroup
from integrations.common import analytic
from integrations.common.agent import Variant, total, variants_help
from integrations.common.backends import Probes
from integrations.common.buffer import Batch, ReplayBuffer
from integrations.common.config import flag, parse_config
from integrations.common.fast import adam_step, clear_grads
from integrations.common.losses import expectile_loss
from integrations.common.networks import adam, init_weights_, mlp
from integrations.common.precision import full_precision
from integrations.sac_ace import SACAgent, SACConfig, report, train_agent

__all__ = ["BACConfig", "BACAgent", "expectile_loss", "train", "main", "VARIANTS", "ALGOS"]

#: ``--algo`` -> the ACE plug-ins it uses (the CLI choices come from it).
VARIANTS: dict[str, Variant] = {
    "ace-bac": Variant(causal_entropy=True, soft_reset=True),
    "bac": Variant(causal_entropy=False, soft_reset=False),
}
ALGOS: tuple[str, ...] = tuple(VARIANTS)


@dataclass
class BACConfig(SACConfig):
    """BAC / ACE-BAC settings. Defaults: the released BAC code's."""

    algo: str = flag("ace-bac", variants_help(VARIANTS), choices=ALGOS)
    out: str = flag("runs/bac_ace", "run directory: logs, checkpoints, plots")
    learning_starts: int = flag(10_000, "random-action steps before learning starts (BAC: 10,000)", low=0)
    bee_lambda: float = flag(0.5, "lambda of the BEE operator: weight of the exploitation target r + gamma V(s')",
                             low=0.0, high=1.0)
    expectile: float = flag(0.7, "expectile tau of V's regression toward min_j Qbar_j(s, a_D)", low=0.0, high=1.0,
                            low_exclusive=True, high_exclusive=True)


class BACAgent(SACAgent):
    """BAC (Ji et al. 2023) with the ACE plug-ins (see the module docstring).

    Constructed like :class:`~integrations.sac_ace.SACAgent` ``(obs_dim, action_space, cfg, device)``.

    Example:
        >>> cfg = BACConfig(hidden=16, batch_size=8, env="Pendulum-v1")
        >>> agent = BACAgent(3, gym.spaces.Box(-2.0, 2.0, (1,), np.float32), cfg, torch.device("cpu"))
        >>> agent.v(torch.zeros(5, 3)).shape
        torch.Size([5])
    """

    VARIANTS: ClassVar[dict[str, Variant]] = VARIANTS

    #: --population batches V and its optimiser with SAC's networks.
    NETWORKS: ClassVar[dict[str, str | None]] = {**SACAgent.NETWORKS, "value": "value_opt"}

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: BACConfig, device: torch.device) -> None:
        if not 0.0 <= cfg.bee_lambda <= 1.0:
            raise ValueError(f"bee_lambda must be in [0, 1], got {cfg.bee_lambda}")
        if not 0.0 < cfg.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {cfg.expectile}")
        super().__init__(obs_dim, action_space, cfg, device)
        self.cfg: BACConfig = cfg

    # -- construction: V next to SAC's networks, and in the reset --------------------------
    def init_networks(self) -> None:
        """BAC's state-value network ``V(s)`` and its optimiser, built after the actor and critics."""
        cfg = self.cfg
        # V is built like a critic: --critic-activation per layer, --init
        self.value = init_weights_(mlp(self.obs_dim, 1, (cfg.hidden,) * cfg.layers, cfg.critic_activation), cfg.init)
        self.value = self.value.to(self.device)
        self.value_opt = adam(self.value.parameters(), cfg.lr)

    def reset_groups(self) -> list[GroupLike]:
        # ACE: V is soft reset together with the policy, the critics and their targets.
        return [*super().reset_groups(), ResetGroup(self.value, self.value_opt)]

    def v(self, obs: torch.Tensor) -> torch.Tensor:
        """``V(s)``, shape ``(B,)``, float32 (also under ``--precision bf16``'s autocast)."""
        return full_precision(self.value(obs).squeeze(-1))

    def gradient_probes(self, batch: Batch) -> Probes:
        """SAC's probed steps (the target is BEE's) and V's expectile step."""
        return super().gradient_probes(batch) | {"value": (("expectile regression",), lambda: self.value_step(batch))}

    # -- the BEE operator -----------------------------------------------------------------
    @torch.no_grad()
    def critic_target_value(self, batch: Batch) -> torch.Tensor:
        """BEE: ``lambda (r + gamma V(s')) + (1 - lambda) (SAC's soft target with logp_w)``."""
        lam, not_done = self.cfg.bee_lambda, 1.0 - batch.terminated
        if self.closed("target"):  # V(s') from V's parameters (the target's closed form)
            stack = self.stack("value")
            v_next = analytic.value(stack.spec, stack.params, batch.next_obs)
        else:
            with self.amp():  # --precision bf16: V's forward pass (its output is float32)
                v_next = self.v(batch.next_obs)
        exploit = batch.rewards + self.cfg.gamma * not_done * v_next
        explore = super().critic_target_value(batch)  # ACE: SAC's soft target, with the causal weighted log-prob
        return lam * exploit + (1.0 - lam) * explore

    def value_step(self, batch: Batch) -> dict[str, Any]:
        """One Adam step of the expectile regression of ``V(s)`` toward ``min_j Qbar_j(s, a_D)``
        on buffer actions (with :attr:`analytic` its gradient in closed form:
        :func:`integrations.common.analytic.value_grads`)."""
        if self.closed("value"):
            with torch.no_grad():
                stack, t_stack = self.stack("value"), self.stack("critic_target")
                q_data = analytic.min_q(t_stack.spec, t_stack.params, analytic.CriticShape.of(self.critic_target),
                                        batch.obs, batch.actions, self.target_members())
                v, value_loss, grads = self.forms.value_grads(stack.spec, stack.params, batch.obs, q_data,
                                                              self.cfg.expectile)
                analytic.apply_grads(stack.params, grads, self.value_opt)
            return {"value_loss": value_loss, "q_minus_v": (q_data - v).mean(dim=-1)}
        with self.amp():  # --precision bf16: the forward passes (their outputs are float32)
            with torch.no_grad():
                q_data = self.target_q(batch.obs, batch.actions)
            v = self.v(batch.obs)
        value_loss = expectile_loss(v, q_data, self.cfg.expectile, dim=-1)  # (P,) in a population
        clear_grads(self.value_opt)
        total(value_loss).backward()
        adam_step(self.value_opt)
        return {"value_loss": value_loss.detach(), "q_minus_v": (q_data - v.detach()).mean(dim=-1)}

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One BAC update: V's step, then SAC's update (:meth:`~integrations.sac_ace.SACAgent.learn`)
        on the same minibatch toward the BEE target, which reads the new V."""
        batch = buffer.sample(self.cfg.batch_size, self.device)
        metrics = self.value_step(batch)
        return metrics | self.learn(batch)

    # -- checkpoints --------------------------------------------------------------------


def train(cfg: BACConfig) -> dict[str, Any]:
    """Train one run; returns the loop's summary (last evaluation, run directory, plots, agent).

    Example (a few seconds)::

        from integrations.bac_ace import BACConfig, train
        train(BACConfig(env="Pendulum-v1", total_steps=2_000, learning_starts=500, hidden=64,
                        batch_size=64, causal_sample_size=500, causal_interval=500, out="runs/bac_demo"))
    """
    return train_agent(BACAgent, cfg)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(BACConfig, argv, description=__doc__.split("\n\n")[0])
    return report(cfg, train(cfg))


if __name__ == "__main__":
    main()
