"""Shared helpers of the stable-baselines3 tests (tests/test_sb3_ace.py, tests/test_sb3_family.py)."""

from __future__ import annotations

from typing import Any

import torch

from ace_plug.synthetic import SyntheticCausalEnv


def synthetic(episode_length: int = 30) -> SyntheticCausalEnv:
    """The small known-causal env of the SB3 tests: 4 state and 3 action dimensions."""
    return SyntheticCausalEnv(state_dim=4, action_dim=3, episode_length=episode_length)


def params(model: Any) -> list[torch.Tensor]:
    """Detached copies of every parameter of an SB3 model's policy, in order."""
    return [p.detach().clone() for p in model.policy.parameters()]
