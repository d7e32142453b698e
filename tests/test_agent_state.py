"""Each agent's checkpoint is its declared state (issue 31,
:class:`integrations.common.agent.DeclaredState`): the keys are the declared networks,
optimisers, scalars, counters and random streams plus ``ace`` (and what ``extra_state``
adds), and loading one agent's state into another of another seed makes them equal."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.bac_ace import BACAgent, BACConfig
from integrations.common.buffer import ReplayBuffer
from integrations.common.nstep import NStepReplayBuffer
from integrations.drm_ace import DrMAgent, DrMConfig
from integrations.redq_ace import REDQAgent, REDQConfig
from integrations.sac_ace import SACAgent, SACConfig
from integrations.td3_ace import TD3Agent, TD3Config

SPACE = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
SMALL = dict(hidden=8, layers=1, batch_size=8, causal_sample_size=20, causal_interval=20, reset_interval=3,
             reset_start=1)

AGENTS: dict[str, tuple[Any, Any, dict[str, Any]]] = {
    "ace": (SACAgent, SACConfig, dict(SMALL, algo="ace")),
    "ace-rnd": (SACAgent, SACConfig, dict(SMALL, algo="ace-rnd")),
    "ace-td3": (TD3Agent, TD3Config, dict(SMALL, algo="ace-td3")),
    "ace-redq": (REDQAgent, REDQConfig, dict(SMALL, algo="ace-redq", critics=3, target_critics=2, utd_ratio=2)),
    "ace-bac": (BACAgent, BACConfig, dict(SMALL, algo="ace-bac")),
    "ace-drm": (DrMAgent, DrMConfig, dict(hidden=8, feature_dim=4, batch_size=8, causal_sample_size=20,
                                          causal_interval=20, obs="state", algo="ace-drm")),
}


def _build(name: str, seed: int) -> Any:
    cls, cfg_cls, kw = AGENTS[name]
    torch.manual_seed(seed)
    cfg = cfg_cls(env="Pendulum-v1", seed=seed, **kw)
    if cls is DrMAgent:
        return cls((4,), SPACE, cfg, torch.device("cpu"))
    return cls(4, SPACE, cfg, torch.device("cpu"))


def _train_a_little(agent: Any) -> None:
    rng = np.random.default_rng(0)
    buffer: Any = NStepReplayBuffer(obs_dim=4, action_dim=2, capacity=200, seed=0) if isinstance(agent, DrMAgent) \
        else ReplayBuffer(4, 2, 200, seed=0)
    for _ in range(40):
        obs, act = rng.normal(size=4).astype(np.float32), rng.uniform(-1, 1, size=2).astype(np.float32)
        reward = float(2 * act[0] + obs[0])
        buffer.add(obs, act, reward, rng.normal(size=4).astype(np.float32), False, False)
        agent.observe(obs, act, reward, obs, False, False, {})
    for _ in range(6):
        agent.update(buffer)


def _tensors(state: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    if isinstance(state, torch.Tensor):
        out[prefix] = state
    elif isinstance(state, dict):
        for k, v in state.items():
            out |= _tensors(v, f"{prefix}.{k}")
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            out |= _tensors(v, f"{prefix}.{i}")
    return out


@pytest.mark.parametrize("name", list(AGENTS))
def test_the_checkpoint_is_the_declared_state(name: str) -> None:
    agent = _build(name, seed=0)
    _train_a_little(agent)
    state = agent.state_dict()
    declared = [*agent.NETWORKS, *(o for o in agent.NETWORKS.values() if o), *agent.SCALARS,
                *(o for o in agent.SCALARS.values() if o), *agent.COUNTERS, *agent.RNGS, "ace"]
    assert sorted(state) == sorted([*declared, *agent.extra_state()])
    assert agent.ace.updates > 0 and state["updates"] > 0

    other = _build(name, seed=1)
    assert any(not torch.equal(a, b) for a, b in zip(_tensors(agent.state_dict()).values(),
                                                      _tensors(other.state_dict()).values(), strict=False))
    other.load_state_dict(state)
    mine, theirs = _tensors(agent.state_dict()), _tensors(other.state_dict())
    assert mine.keys() == theirs.keys()
    for key in mine:
        assert torch.equal(mine[key], theirs[key]), key
    # every network the agent holds, declared or not, came back: an undeclared one would differ here
    modules = [k for k, v in vars(agent).items() if isinstance(v, torch.nn.Module)]
    assert set(agent.NETWORKS) <= set(modules)
    for attr in modules:
        for (k, a), (_, b) in zip(getattr(agent, attr).state_dict().items(), getattr(other, attr).state_dict().items(),
                                  strict=True):
            assert torch.equal(a, b), f"{attr}.{k}"
    assert [other.state_dict()[c] for c in agent.COUNTERS] == [state[c] for c in agent.COUNTERS]
    assert other.progress().keys() == agent.progress().keys()
    agent.close()
    other.close()


def test_a_missing_key_is_named() -> None:
    agent = _build("ace", seed=0)
    state = agent.state_dict()
    del state["critic_target"]
    with pytest.raises(KeyError, match="critic_target"):
        _build("ace", seed=1).load_state_dict(state)
