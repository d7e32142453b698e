"""The gradient plan (integrations.common.backends): chosen once at construction, by probing
each step against autograd, without touching the run's random streams; bf16 closed forms."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common.backends import GradientPlan, probe_batch
from integrations.common.buffer import ReplayBuffer
from integrations.sac_ace import SACAgent, SACConfig

OBS, ACT = 5, 3
SPACE = gym.spaces.Box(-2.0, 2.0, (ACT,), np.float32)
KW = dict(hidden=32, batch_size=64, device="cpu", progress=False)


def _buffer() -> ReplayBuffer:
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(OBS, ACT, 1_000, seed=0)
    for _ in range(300):
        buf.add(rng.normal(size=OBS), rng.uniform(-2, 2, ACT), rng.normal(), rng.normal(size=OBS), False, False)
    return buf


def test_building_an_agent_consumes_no_random_number() -> None:
    """The probe runs every step twice and restores parameters, optimisers and generators:
    the global stream after construction is where an autograd-only construction leaves it,
    and the networks are the same."""
    states, nets = [], []
    for gradients in ("auto", "autograd"):
        torch.manual_seed(3)
        agent = SACAgent(OBS, SPACE, SACConfig(gradients=gradients, **KW), torch.device("cpu"))
        states.append(torch.get_rng_state())
        nets.append([p.detach().clone() for p in agent.actor.parameters()])
        assert all(p.grad is None for p in agent.actor.parameters())
        assert agent.actor_opt.state == {} and agent.updates == 0
    assert torch.equal(states[0], states[1])
    assert all(torch.equal(a, b) for a, b in zip(*nets, strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_the_plan_does_not_depend_on_the_initialisation(seed: int) -> None:
    """The authors' preset (3 x ELU/ReLU layers, separate heads, the tanh correction that loses
    digits where tanh saturates) on HalfCheetah's sizes: every step closed form for any seed."""
    torch.manual_seed(seed)
    cfg = SACConfig(preset="authors", env="HalfCheetah-v5", hidden=64, batch_size=16, device="cpu", progress=False)
    agent = SACAgent(17, gym.spaces.Box(-1.0, 1.0, (6,), np.float32), cfg, torch.device("cpu"))
    assert not agent.plan.autograd, agent.plan.autograd


def test_probe_batch_is_inside_the_box_and_fixed() -> None:
    agent = SACAgent(OBS, SPACE, SACConfig(**KW), torch.device("cpu"))
    a, b = probe_batch(agent), probe_batch(agent)
    assert a is not None and b is not None
    assert a.obs.shape == (16, OBS) and a.actions.shape == (16, ACT)
    assert float(a.actions.abs().max()) <= 2.0 and torch.equal(a.obs, b.obs)
    assert probe_batch(object()) is None  # no flat observations, no closed forms to probe


def test_a_step_that_never_asks_for_the_closed_form_is_recorded_as_autograd() -> None:
    """A subclass whose target is its own computation (no call of ``closed("target")``) is not
    credited with the closed form, even though both runs of the probe agree."""

    class OwnTarget(SACAgent):
        @torch.no_grad()
        def critic_target_value(self, batch):  # a plain TD target: no entropy term
            with self.amp():
                q = self.target_q(batch.next_obs, self.actor.sample(batch.next_obs).action)
            return batch.rewards + self.cfg.gamma * (1.0 - batch.terminated) * q

    agent = OwnTarget(OBS, SPACE, SACConfig(**KW), torch.device("cpu"))
    assert agent.plan.autograd == {"target": "OwnTarget's target step does not take the closed forms"}
    assert agent.plan.note() == ("gradients: act, critic, actor, temperature in closed form; "
                                 "target by autograd (OwnTarget's target step does not take the closed forms)")


def test_plan_record_and_fall_back() -> None:
    plan = GradientPlan(closed={"critic": "ensemble MSE"}, autograd={"actor": "own"}, compiled=True, low="bf16")
    assert plan.record() == {"critic": "closed form, compiled, bf16 matmuls (ensemble MSE)", "actor": "autograd: own"}
    assert plan.note() == "gradients: critic in closed form (compiled, bf16 matmuls); actor by autograd (own)"
    gone = plan.without_closed("a LayerNorm")
    assert gone.record() == {"critic": "autograd: a LayerNorm", "actor": "autograd: own"} and not gone.compiled
    acting = GradientPlan(closed={"act": "squashed Gaussian policy", "critic": "ensemble MSE"}, compiled=True, low="bf16")
    assert acting.record() == {"act": "closed form (squashed Gaussian policy)",  # acting: neither compiled nor bf16
                               "critic": "closed form, compiled, bf16 matmuls (ensemble MSE)"}
    assert acting.note() == ("gradients: act, critic in closed form (compiled, bf16 matmuls; acting eager, in the "
                             "parameters' dtype)")


def test_bf16_closed_forms_follow_autocast_autograd() -> None:
    """--precision bf16 on the closed forms (bfloat16 matmuls, float32 everything else) against
    the autograd path under bf16 autocast, on one batch: the critic's gradients within 2% of
    the largest entry, the actor's within 1%, and both far from float32's where bf16 rounds."""
    buf = _buffer()
    batch = buf.sample(64, torch.device("cpu"))
    grads = {}
    for name, gradients, precision in (("closed", "auto", "bf16"), ("autocast", "autograd", "bf16"),
                                       ("fp32", "auto", "fp32")):
        torch.manual_seed(0)
        agent = SACAgent(OBS, SPACE, SACConfig(gradients=gradients, precision=precision, **KW), torch.device("cpu"))
        agent.ace.set_weights(torch.tensor([1.7, 0.8, 0.5]))
        torch.manual_seed(1)
        agent.learn(batch)
        grads[name] = {net: [p.grad.clone() for p in getattr(agent, net).parameters()] for net in ("actor", "critic")}
        if name == "closed":
            assert agent.plan.low == "bf16" and len(agent.plan.closed) == 5
            assert agent.stack("critic").spec.low is torch.bfloat16 and agent.stack("actor", full=True).spec.low is None
            assert all(p.dtype == torch.float32 for p in agent.critic.parameters())  # float32 master weights
            assert all(s["exp_avg"].dtype == torch.float32 for s in agent.critic_opt.state.values())

    def worst(a: str, b: str, net: str) -> float:
        return max(float((x - y).abs().max() / y.abs().max()) for x, y in zip(grads[a][net], grads[b][net], strict=True))

    assert worst("closed", "autocast", "critic") < 2e-2 and worst("closed", "autocast", "actor") < 1e-2
    assert worst("closed", "fp32", "critic") > 1e-4  # the matmuls did run in bfloat16


def test_population_members_record_the_plan(tmp_path) -> None:
    """A population's members' config.json name each step's back-end too (the members are
    views; the plan is their agent's)."""
    from integrations.sac_ace import train

    cfg = SACConfig(env="Pendulum-v1", total_steps=60, learning_starts=30, eval_every=60, eval_episodes=1,
                    max_episode_steps=30, causal_sample_size=30, causal_interval=30, buffer_size=100, population=2,
                    out=str(tmp_path / "pop"), **(KW | {"hidden": 16, "batch_size": 16}))
    summary = train(cfg)
    assert len(summary["members"]) == 2
    for member in summary["members"]:
        record = json.loads((Path(member["out"]) / "config.json").read_text())
        assert set(record["resolved"]["gradients"]) == {"act", "target", "critic", "actor", "temperature"}
