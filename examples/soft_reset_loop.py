"""Gradient dormancy and soft reset in a plain PyTorch training loop (ACE, Section 3.3).

A ReLU network regresses a target that changes every phase (a non-stationary problem,
like a critic's moving Bellman target). Large learning rates and shifting targets kill
ReLUs; their gradients die (Definition 3.1). The last update of every phase ends with
``soft_reset(model, optim)``, called after ``loss.backward()`` and ``optim.step()`` and
before the next ``zero_grad()`` (it reads the gradients of that update, still in
``.grad``): the network is blended toward a fresh initialisation by its own dormancy
degree (Eq. 4) and the optimiser's moments are cleared.

Run:  python examples/soft_reset_loop.py   (about 10 seconds on a laptop CPU)
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from ace_plug import gradient_dormancy, soft_reset


def make_batch(phase: int, generator: torch.Generator, n: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs in [-2, 2]^8 and a phase-dependent nonlinear target."""
    x = torch.rand(n, 8, generator=generator) * 4 - 2
    w = torch.sin(torch.arange(8, dtype=torch.float32) * (phase + 1))
    y = torch.sin(x @ w).unsqueeze(1) * (1 + phase)
    return x, y


def dormancy_on_batch(model: nn.Module, x: torch.Tensor, y: torch.Tensor, tau: float) -> float:
    """Gradient dormancy of ``model`` on one batch (gradients are cleared afterwards)."""
    model.zero_grad()
    nn.functional.mse_loss(model(x), y).backward()
    alpha = gradient_dormancy(model, tau)
    model.zero_grad()
    return alpha


def main(phases: int = 4, steps_per_phase: int = 400, tau: float = 0.025, seed: int = 0) -> list[dict[str, float]]:
    """Train through ``phases`` target changes, soft resetting after each; returns the log."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = nn.Sequential(nn.Linear(8, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))
    optim = torch.optim.Adam(model.parameters(), lr=3e-3)
    log: list[dict[str, float]] = []
    for phase in range(phases):
        for _ in range(steps_per_phase):
            x, y = make_batch(phase, gen)
            optim.zero_grad()
            loss = nn.functional.mse_loss(model(x), y)
            loss.backward()
            optim.step()
        # the phase's last update: its gradients are still in .grad (step() leaves them)
        before = gradient_dormancy(model, tau)
        eta = soft_reset(model, optim, tau=tau)  # after backward() and step(), before zero_grad()
        after = dormancy_on_batch(model, x, y, tau)  # the reset network on the same batch
        log.append({"phase": phase, "loss": loss.item(), "dormancy_before": before, "eta": eta,
                    "dormancy_after": after})
        print(
            f"phase {phase}: loss {loss.item():8.4f} | dormancy before reset {before:6.1%} "
            f"-> eta {eta:.3f} -> dormancy after {after:6.1%}"
        )
    return log


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--phases", type=int, default=4)
    parser.add_argument("--steps-per-phase", type=int, default=400)
    parser.add_argument("--tau", type=float, default=0.025)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.phases, args.steps_per_phase, args.tau, args.seed)
