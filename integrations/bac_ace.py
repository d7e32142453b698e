"""ACE on BAC: the causality-aware entropy and the dormancy-guided reset on the BEE
operator (ACE paper, Appendix "Generalizability of ACE", Figure 22).

BAC (Ji et al., "Seizing Serendipity: Exploiting the Value of Past Success in Off-Policy
Actor-Critic", 2023) is SAC whose critic target is the Blended Exploitation and
Exploration (BEE) operator, and this file is :class:`integrations.sac_ace.SACAgent` with
exactly that change:

* a state-value network ``V(s)`` fitted by expectile regression (expectile ``tau = 0.7``,
  :func:`expectile_loss`) toward ``min_j Qbar_j(s, a_D)`` on **buffer** actions ``a_D``:
  an in-sample estimate of the best value the data has already reached (the exploitation
  value, as in IQL, Kostrikov et al. 2022);
* the critic target blends it with SAC's soft target (:meth:`BACAgent.critic_target_value`)::

      y = lambda * (r + gamma * V(s'))
          + (1 - lambda) * (r + gamma * (min_j Qbar_j(s', a') - alpha * log pi(a'|s'))),  a' ~ pi(s')

  (``gamma`` times ``1 - terminated``); ``lambda = 0.5`` fixed (``--bee-lambda``).

The policy and temperature updates are SAC's. ``--algo`` picks the variant:

==============  ========================  ==============================
``--algo``      causality-aware entropy   dormancy-guided soft reset
==============  ========================  ==============================
``ace-bac``     yes                       yes
``bac``         no                        no
==============  ========================  ==============================

ACE plugs in where it does in SAC (search "ACE:" here and in ``sac_ace.py``): the causal
weighted log-prob replaces ``log pi`` wherever it appears (the exploration half of the BEE
target, the actor loss, the temperature loss), and the dormancy-guided soft reset resets
the policy, the critics, the target critics **and V**.

Defaults follow the released BAC code (hidden 512, batch 512, 10,000 random start steps,
target update every 2 updates) and SAC's (gamma 0.99, Polyak 0.005, lr 3e-4, automatic
temperature toward ``-dim A``).

Paper vs the released code, and what we follow:

* ``lambda``: the paper uses a fixed ``lambda`` in its main experiments and discusses
  automatic adaptation as an extension; the released agent takes a ``lambda`` method
  option. We implement the fixed ``lambda`` (``--bee-lambda``, default 0.5).
* V's regression target: the paper writes the expectile regression on ``Q``; we regress V
  toward the *target* critics' minimum ``min_j Qbar_j(s, a_D)`` (as IQL regresses toward
  its target critic), which keeps V behind the same slowly moving networks as the soft
  target. V has no target network: ``V(s')`` in the BEE target is the online V.
* Update order per step: V, then the critics (whose target reads the new V), then the
  policy and temperature, then (every 2 updates) Polyak on the target critics.
* The ACE release (same authors, a code base shared with BAC) updates the policy only on
  the target-update steps; like our SAC agent, we update it every step.

The stored copy of the BAC release we read holds the agent's construction (Q ensemble, V
network, ``quantile`` and ``lambda`` options) but not its update function, so the update
above follows the paper and the settings listed here.

Example (a few seconds)::

    python integrations/bac_ace.py --env Pendulum-v1 --algo ace-bac --total-steps 2000 \\
        --learning-starts 500 --hidden 64 --batch-size 64 --out runs/bac_demo
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal, Sequence

import gymnasium as gym
import numpy as np
import torch

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ace_plug.dormancy import ResetGroup
from integrations.common.buffer import Batch
from integrations.common.config import flag, parse_config
from integrations.common.losses import expectile_loss
from integrations.common.networks import adam, mlp
from integrations.sac_ace import SACAgent, SACConfig, report, train_agent

__all__ = ["BACConfig", "BACAgent", "expectile_loss", "train", "main", "ALGOS"]

ALGOS = ("ace-bac", "bac")


@dataclass
class BACConfig(SACConfig):
    """BAC / ACE-BAC settings. Defaults: the released BAC code's."""

    algo: Literal["ace-bac", "bac"] = flag("ace-bac", "variant: ace-bac or bac")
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

    VARIANTS: ClassVar[dict[str, tuple[bool, bool]]] = {"ace-bac": (True, True), "bac": (False, False)}

    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, cfg: BACConfig, device: torch.device) -> None:
        if not 0.0 <= cfg.bee_lambda <= 1.0:
            raise ValueError(f"bee_lambda must be in [0, 1], got {cfg.bee_lambda}")
        if not 0.0 < cfg.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {cfg.expectile}")
        super().__init__(obs_dim, action_space, cfg, device)
        self.cfg: BACConfig = cfg
        self.value = mlp(obs_dim, 1, (cfg.hidden,) * cfg.layers).to(device)
        self.value_opt = adam(self.value.parameters(), cfg.lr)
        if self.reset is not None:
            # ACE (3): V is soft reset together with the policy, the critics and their targets.
            self.reset.others.append(ResetGroup(self.value, self.value_opt))

    def v(self, obs: torch.Tensor) -> torch.Tensor:
        """``V(s)``, shape ``(B,)``."""
        return self.value(obs).squeeze(-1)

    # -- the BEE operator -----------------------------------------------------------------
    @torch.no_grad()
    def critic_target_value(self, batch: Batch) -> torch.Tensor:
        """BEE: ``lambda (r + gamma V(s')) + (1 - lambda) (SAC's soft target with logp_w)``."""
        lam, not_done = self.cfg.bee_lambda, 1.0 - batch.terminated
        exploit = batch.rewards + self.cfg.gamma * not_done * self.v(batch.next_obs)
        explore = super().critic_target_value(batch)  # ACE (2): uses the causal weighted log-prob
        return lam * exploit + (1.0 - lam) * explore

    def update_value(self, batch: Batch) -> dict[str, Any]:
        """Expectile regression of ``V(s)`` toward ``min_j Qbar_j(s, a_D)`` on buffer actions."""
        with torch.no_grad():
            q_data = self.target_q(batch.obs, batch.actions)
        v = self.v(batch.obs)
        value_loss = expectile_loss(v, q_data, self.cfg.expectile)
        self.value_opt.zero_grad(set_to_none=True)
        value_loss.backward()
        self.value_opt.step()
        return {"value_loss": value_loss.detach(), "q_minus_v": (q_data - v.detach()).mean()}

    def update_critic(self, batch: Batch) -> dict[str, Any]:
        """V first, then SAC's critic step toward the BEE target (which reads the new V)."""
        return self.update_value(batch) | super().update_critic(batch)

    # -- checkpoints --------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return super().state_dict() | {"value": self.value.state_dict(), "value_opt": self.value_opt.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.value.load_state_dict(state["value"])
        self.value_opt.load_state_dict(state["value_opt"])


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
