"""The "Adding an agent" page's example (``examples/custom_sac_variant.py``) and the contract it shows.

An agent written as ``docs/adding-an-agent.md`` says (a subclass of ``SACAgent`` changing a
hook, no closed-form or population code of its own) must get, as the page promises:

* from its own ``main([...])``, the path a user takes: a run with its logs, whose
  ``config.json`` records every probed step on the closed forms, the actor's as the mean form
  (and the closed forms equal autograd's over real updates, not just on the probe);
* ``--population P``: member k equals the ``P = 1`` run of seed ``seed + k`` (within
  ``tests/test_population.py``'s tolerance);
* a policy value no closed form has: autograd for the actor step alone, with a reason naming
  the class, recorded and said at the start of a run; ``--gradients analytic`` refused.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import ModuleType

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common.buffer import ReplayBuffer
from tests.test_examples import _load
from tests.test_population import TINY

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STEPS = ("act", "target", "critic", "actor", "temperature")
SPACE = gym.spaces.Box(np.array([-2.0, -1.0], np.float32), np.array([2.0, 0.5], np.float32))

pytestmark = pytest.mark.usefixtures("one_torch_thread")




@pytest.fixture(scope="module")
def example() -> ModuleType:
    return _load("custom_sac_variant")


def _pessimistic(example: ModuleType) -> type:
    """A subclass of the example whose policy value no closed form has: mean - 0.5 std."""

    class PessimisticQ(example.MeanQAgent):
        def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            q = self.critic(obs, action)
            return q.mean(dim=-2) - 0.5 * q.std(dim=-2)

    return PessimisticQ


def _agent(cls: type, example: ModuleType, **kw: object):  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    cfg = example.MeanQConfig(**({"hidden": 16, "batch_size": 8, "device": "cpu"} | kw))
    return cls(3, SPACE, cfg, torch.device("cpu"))


# ---------------------------------------------------------------------------- (a) the user's path


def test_main_trains_with_logs_and_every_step_in_closed_form(example: ModuleType, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    summary = example.main(["--env", "Pendulum-v1", "--total-steps", "300", "--learning-starts", "100",
                            "--hidden", "32", "--batch-size", "32", "--causal-sample-size", "100",
                            "--causal-interval", "100", "--reset-interval", "50", "--reset-start", "0",
                            "--eval-every", "300", "--eval-episodes", "1", "--log-every", "50",
                            "--threads", "1", "--actor-lr", "1e-4", "--out", str(out)])
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "ace-meanq" and config["actor_lr"] == 1e-4
    gradients = config["resolved"]["gradients"]
    assert list(gradients) == list(STEPS)
    assert all(gradients[s].startswith("closed form (") for s in STEPS), gradients
    assert gradients["actor"] == "closed form (mean over the critics)"
    assert gradients["target"] == "closed form (soft target)"  # the target keeps SAC's min
    agent = summary["agent"]
    assert agent.plan.closed["actor"] == "mean over the critics" and not agent.plan.autograd  # still, at the end
    assert agent.actor_opt.param_groups[0]["lr"] == 1e-4 and agent.critic_opt.param_groups[0]["lr"] == 3e-4
    # ACE ran: 200 policy updates, a soft reset every 50, and the logs have the update's rows
    assert agent.updates == 200 and [e.update for e in agent.ace.ace_reset.history] == [50, 100, 150, 200]
    rows = (out / "train.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert "actor_loss" in header and "reset/count" in header and len(rows) >= 5
    printed = capsys.readouterr()
    line = "gradients: act, target, critic, actor, temperature in closed form"
    assert printed.err.count(line) == 1 and printed.out.count(line) == 1  # at the start (stderr) and at the end
    assert "finished ace-meanq on Pendulum-v1 at step 300" in printed.out


def test_the_closed_forms_equal_autograd_over_updates(example: ModuleType) -> None:
    """Beyond the plan's probe: four updates on the mean form and four on autograd, same draws."""
    agents = [_agent(example.MeanQAgent, example, gradients=g) for g in ("auto", "autograd")]
    assert agents[0].plan.uses("actor") and not agents[1].analytic
    buffers = []
    for agent in agents:
        agent.ace.set_weights(torch.tensor([1.6, 0.4]))  # uneven causal weights
        buf = ReplayBuffer(3, 2, 64, seed=0)
        rng = np.random.default_rng(0)
        for _ in range(64):
            buf.add(rng.normal(size=3), rng.uniform(-1, 0.5, 2), rng.normal(), rng.normal(size=3), False, False)
        buffers.append(buf)
    for u in range(4):
        for agent, buf in zip(agents, buffers, strict=True):
            torch.manual_seed(100 + u)
            agent.update(buf)
    for net in ("actor", "critic", "critic_target"):
        for p, q in zip(getattr(agents[0], net).parameters(), getattr(agents[1], net).parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
    torch.testing.assert_close(agents[0].log_alpha, agents[1].log_alpha, rtol=0, atol=1e-6)


def test_compile_and_the_registry_read_the_example(example: ModuleType) -> None:
    from integrations.registry import Agent, algo_table

    compiled = _agent(example.MeanQAgent, example, compile="on")  # compiles at its first update, not here
    assert compiled.plan.compiled and compiled.plan.record()["actor"] == "closed form, compiled (mean over the critics)"
    # what a registry entry of the example would read: its own --algo names, none of another agent's
    entry = Agent("meanq", "examples.custom_sac_variant", "MeanQConfig", "MeanQAgent")
    assert entry.algos() == ("ace-meanq", "causal-meanq", "meanq") and entry.supports_population()
    assert not set(entry.algos()) & set(algo_table())


# ---------------------------------------------------------------------------- (b) populations


@pytest.fixture(scope="module")
def population_and_singles(example: ModuleType, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """ACE (a soft reset every 50 policy updates) on the example for 200 updates: a P = 3
    population of seeds 4, 5, 6 and the three P = 1 runs."""
    root = tmp_path_factory.mktemp("meanq_pop")
    cfg = example.MeanQConfig(**TINY, algo="ace-meanq", total_steps=300, seed=4, population=3, out=str(root / "p3"))
    pop = example.train(cfg)
    singles = [example.train(dataclasses.replace(cfg, population=1, seed=4 + k, out=str(root / f"s{k}")))
               for k in range(3)]
    return cfg, pop, singles


def test_population_member_k_is_the_single_run_of_seed_plus_k(population_and_singles) -> None:  # type: ignore[no-untyped-def]
    cfg, pop, singles = population_and_singles
    population = pop["population"]
    assert population.fused.plan.closed["actor"] == "mean over the critics"  # the fused agent ran the closed forms
    for k, single in enumerate(singles):
        a, m = single["agent"], population.members[k]
        assert m.ace.updates == a.ace.updates == 200
        for net in ("actor", "critic", "critic_target"):
            for p1, p2 in zip(getattr(a, net).parameters(), getattr(m, net).parameters(), strict=True):
                torch.testing.assert_close(p2.detach(), p1.detach(), rtol=0, atol=1e-5)
        assert float(m.log_alpha.detach()) == pytest.approx(float(a.log_alpha.detach()), abs=1e-6)
        resets = [e.update for e in a.ace.ace_reset.history]
        assert [e.update for e in m.ace.ace_reset.history] == resets == [50, 100, 150, 200]
        assert m.actor_opt.param_groups[0]["lr"] == a.actor_opt.param_groups[0]["lr"] == cfg.actor_lr


def test_population_members_record_the_gradient_plan(population_and_singles) -> None:  # type: ignore[no-untyped-def]
    cfg, pop, _ = population_and_singles
    for k in range(3):
        member = json.loads((Path(cfg.out) / f"seed_{cfg.seed + k}" / "config.json").read_text())
        assert member.get("resolved", {}).get("gradients", {}).get("actor") == "closed form (mean over the critics)"


# ---------------------------------------------------------------------------- (c), (d) a loss of its own


def test_a_policy_value_of_its_own_takes_autograd_for_the_actor_alone(example: ModuleType, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    own = _pessimistic(example)
    agent = _agent(own, example)
    why = agent.plan.autograd["actor"]
    assert why.startswith("PessimisticQ's actor step equals no closed form (min over the critics, "
                          "mean over the critics; "), why
    assert set(agent.plan.closed) == {"act", "target", "critic", "temperature"} and set(agent.plan.autograd) == {"actor"}
    # a run says so when it starts, and records it
    from integrations.sac_ace import train_agent

    cfg = example.MeanQConfig(**TINY, total_steps=150, out=str(tmp_path / "own"))
    train_agent(own, cfg)
    start = next(line for line in capsys.readouterr().err.splitlines() if line.startswith("gradients:"))
    assert start.startswith("gradients: act, target, critic, temperature in closed form; actor by autograd "
                            "(PessimisticQ's actor step equals no closed form"), start
    recorded = json.loads((tmp_path / "own" / "config.json").read_text())["resolved"]["gradients"]
    assert recorded["actor"].startswith("autograd: PessimisticQ's actor step")


def test_gradients_analytic_refuses_the_actor_step_of_its_own(example: ModuleType) -> None:
    with pytest.raises(ValueError, match=r"--gradients analytic: the actor step has no closed form: "
                                         r"PessimisticQ's actor step equals no closed form"):
        _agent(_pessimistic(example), example, gradients="analytic")
    assert _agent(example.MeanQAgent, example, gradients="analytic").plan.uses("actor")  # the example itself: fine
