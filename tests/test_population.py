"""Population training (``--population P``, :mod:`integrations.common.population`).

``P = 1`` is the plain agent on the same code path: ``tests/test_numbers_unchanged.py``
holds every variant to fingerprints recorded before populations existed (exact on the
recording machine), so it is not repeated here. These tests hold a population to what a
``P = 1`` run of each member's seed does.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from integrations.analysis.logs import find_runs
from integrations.common.networks import EnsembleCritic, SquashedGaussianActor
from integrations.common.population import (
    PopulationAdam,
    attach_member_optimizer,
    bind_members,
    member_configs,
    split_metrics,
    stack_modules,
)
from integrations.sac_ace import SACConfig, train

TINY = dict(env="Pendulum-v1", hidden=32, batch_size=32, causal_sample_size=100, causal_interval=100,
            reset_interval=50, reset_start=0, eval_every=10_000, eval_episodes=1, progress=False, log_every=50,
            threads=1, checkpoint_every=100_000, learning_starts=100)


def _params(agent) -> list[torch.Tensor]:
    return [p.detach() for net in (agent.actor, agent.critic, agent.critic_target) for p in net.parameters()]


@pytest.fixture(scope="module")
def population_and_singles(tmp_path_factory):
    """ACE (causal weights refitted every 100 steps, a soft reset every 50 policy updates)
    for 200 updates: a P = 3 population of seeds 4, 5, 6 and the three P = 1 runs."""
    root = tmp_path_factory.mktemp("pop")
    cfg = SACConfig(**TINY, algo="ace", total_steps=300, seed=4, population=3, out=str(root / "p3"))
    pop = train(cfg)
    singles = [train(dataclasses.replace(cfg, population=1, seed=4 + k, out=str(root / f"s{k}"))) for k in range(3)]
    return cfg, pop, singles


def test_member_k_follows_the_single_run_of_seed_plus_k(population_and_singles) -> None:
    cfg, pop, singles = population_and_singles
    population = pop["population"]
    for k, single in enumerate(singles):
        a, m = single["agent"], population.members[k]
        saved = population.member_agent(k).state_dict()  # the member's counters: the population's
        assert saved["updates"] == a.updates == 200 and saved["critic_updates"] == a.critic_updates
        assert m.ace.updates == a.ace.updates == 200  # each member's ACE counts its own policy updates
        for p1, p2 in zip(_params(a), _params(m), strict=True):
            torch.testing.assert_close(p2, p1, rtol=0, atol=1e-5)
        assert float(m.log_alpha.detach()) == pytest.approx(float(a.log_alpha.detach()), abs=1e-6)
        # the same resets at the same updates, with the same dormancy (counted on the member's own gradients)
        hist_a, hist_m = a.ace.ace_reset.history, m.ace.ace_reset.history
        assert [e.update for e in hist_m] == [e.update for e in hist_a] == [50, 100, 150, 200]
        assert [e.eta for e in hist_m] == pytest.approx([e.eta for e in hist_a], abs=1e-9)
        # the same causal fits and weights
        np.testing.assert_allclose(m.ace.weights.numpy(), a.ace.weights.numpy(), atol=1e-5)
        # minibatch indices: the buffer generators made the same draws; the stored actions are the same:
        # the random ones exactly, the policy's (same noise, same weights) up to float reassociation
        pb, sb = population.buffer.buffers[k], single["buffer"]
        assert pb.size == sb.size == 300
        assert pb.rng.bit_generator.state == sb.rng.bit_generator.state
        np.testing.assert_array_equal(pb.actions[: cfg.learning_starts], sb.actions[: cfg.learning_starts])
        np.testing.assert_allclose(pb.actions[: pb.size], sb.actions[: sb.size], rtol=0, atol=1e-5)
        np.testing.assert_allclose(pb.obs[: pb.size], sb.obs[: sb.size], rtol=0, atol=1e-4)


def test_td3_member_k_follows_the_single_run_of_seed_plus_k(tmp_path) -> None:
    """ACE-TD3 (causal noise, a soft reset every 50 policy updates) for 200 updates: member k
    of a P = 3 population equals the P = 1 run of seed 4 + k (its exploration noise from its
    own numpy generator, its smoothing noise from its own torch generator)."""
    from integrations.td3_ace import TD3Config
    from integrations.td3_ace import train as train_td3

    cfg = TD3Config(**TINY, algo="ace-td3", total_steps=300, seed=4, population=3, out=str(tmp_path / "p3"))
    population = train_td3(cfg)["population"]
    for k in range(3):
        single = train_td3(dataclasses.replace(cfg, population=1, seed=4 + k, out=str(tmp_path / f"s{k}")))
        a, m = single["agent"], population.members[k]
        assert population.member_agent(k).state_dict()["critic_updates"] == a.critic_updates == 200
        assert m.ace.updates == a.ace.updates == 100  # policy delay 2
        for net in ("actor", "actor_target", "critic", "critic_target"):
            for p1, p2 in zip(getattr(a, net).parameters(), getattr(m, net).parameters(), strict=True):
                torch.testing.assert_close(p2, p1, rtol=0, atol=1e-5)
        assert [e.update for e in m.ace.ace_reset.history] == [e.update for e in a.ace.ace_reset.history] == [50, 100]
        assert m.noise_rng.bit_generator.state == a.noise_rng.bit_generator.state  # the same exploration draws
        assert torch.equal(m.smoothing_gen.get_state(), a.smoothing_gen.get_state())  # the same smoothing draws
        np.testing.assert_allclose(m.ace.weights.numpy(), a.ace.weights.numpy(), atol=1e-5)
        pb, sb = population.buffer.buffers[k], single["buffer"]
        np.testing.assert_array_equal(pb.actions[: cfg.learning_starts], sb.actions[: cfg.learning_starts])
        np.testing.assert_allclose(pb.actions[:300], sb.actions[:300], rtol=0, atol=1e-5)


def test_redq_member_k_follows_the_single_run_of_seed_plus_k(tmp_path) -> None:
    """ACE-REDQ (N = 4 critics, M = 2 drawn per target, G = 2 critic updates per step): member
    k of a P = 2 population equals the P = 1 run of seed 3 + k, its target subsets drawn from
    its own generator."""
    from integrations.redq_ace import REDQConfig
    from integrations.redq_ace import train as train_redq

    cfg = REDQConfig(**TINY, algo="ace-redq", total_steps=200, seed=3, population=2, critics=4, target_critics=2,
                     utd_ratio=2, out=str(tmp_path / "p2"))
    population = train_redq(cfg)["population"]
    for k in range(2):
        single = train_redq(dataclasses.replace(cfg, population=1, seed=3 + k, out=str(tmp_path / f"s{k}")))
        a, m = single["agent"], population.members[k]
        assert population.member_agent(k).state_dict()["critic_updates"] == a.critic_updates == 200
        assert torch.equal(m.subset_rng.get_state(), a.subset_rng.get_state())  # the same 200 subset draws
        assert torch.equal(m.last_subset, a.last_subset)
        for p1, p2 in zip(_params(a), _params(m), strict=True):
            torch.testing.assert_close(p2, p1, rtol=0, atol=1e-5)
        assert [e.update for e in m.ace.ace_reset.history] == [e.update for e in a.ace.ace_reset.history] == [50, 100]


def test_members_write_the_files_of_single_runs(population_and_singles) -> None:
    cfg, pop, singles = population_and_singles
    members = pop["members"]
    assert [m["out"] for m in members] == [c.out for c in member_configs(cfg)]
    assert [m["out"].rsplit("/", 1)[1] for m in members] == ["seed_4", "seed_5", "seed_6"]
    for k, m in enumerate(members):
        config = json.loads((_path(m["out"]) / "config.json").read_text())
        assert config["seed"] == 4 + k and config["population"] == 3
        single_files = {p.name for p in _path(singles[k]["out"]).iterdir()}
        assert {p.name for p in _path(m["out"]).iterdir()} == single_files
        train_csv = (_path(m["out"]) / "train.csv").read_text().splitlines()
        assert len(train_csv) == len((_path(singles[k]["out"]) / "train.csv").read_text().splitlines())
    runs = find_runs(_path(cfg.out))  # the study report reads them as three seeds of one cell
    assert sorted(r.seed for r in runs) == [4, 5, 6] and {r.algo for r in runs} == {"ace"}


def _path(p: str) -> Path:
    return Path(p)


def test_resumed_population_equals_resumed_single_runs(tmp_path) -> None:
    base = dict(TINY, algo="ace", checkpoint_every=150)
    first = SACConfig(**base, total_steps=150, seed=0, population=2, out=str(tmp_path / "p"))
    train(first)
    resumed = train(dataclasses.replace(first, total_steps=250, resume=True))
    population = resumed["population"]
    for k in range(2):
        single = SACConfig(**base, total_steps=150, seed=k, out=str(tmp_path / f"s{k}"))
        train(single)
        a = train(dataclasses.replace(single, total_steps=250, resume=True))["agent"]
        m = population.members[k]
        assert population.member_agent(k).state_dict()["updates"] == a.updates == 150
        assert m.ace.updates == a.ace.updates
        for p1, p2 in zip(_params(a), _params(m), strict=True):
            torch.testing.assert_close(p2, p1, rtol=0, atol=1e-5)
        for opt in ("actor_opt", "critic_opt"):
            sa, sm = getattr(a, opt).state_dict(), getattr(m, opt).state_dict()
            assert sa["state"].keys() == sm["state"].keys()
            for i in sa["state"]:
                assert float(sm["state"][i]["step"]) == float(sa["state"][i]["step"])
                torch.testing.assert_close(sm["state"][i]["exp_avg"], sa["state"][i]["exp_avg"], rtol=0, atol=1e-5)


def test_a_member_checkpoint_is_a_single_runs_checkpoint(tmp_path) -> None:
    """Member k's checkpoint.pt resumes as an ordinary P = 1 run of seed k."""
    base = dict(TINY, algo="sac", checkpoint_every=150)
    train(SACConfig(**base, total_steps=150, seed=0, population=2, out=str(tmp_path / "p")))
    member_out = tmp_path / "p" / "seed_1"
    size = member_out.joinpath("checkpoint.pt").stat().st_size
    # tensors are copied out of the fused storage: no member file holds the other members' weights
    single = SACConfig(**base, total_steps=150, seed=1, out=str(tmp_path / "s1"))
    train(single)
    assert size < 1.2 * (tmp_path / "s1" / "checkpoint.pt").stat().st_size
    single_resumed = SACConfig(**base, total_steps=200, seed=1, out=str(member_out), resume=True, resume_override=True)
    assert train(single_resumed)["step"] == 200


# ---------------------------------------------------------------------------- building blocks
def _members(n: int = 3) -> list[SquashedGaussianActor]:
    torch.manual_seed(0)
    return [SquashedGaussianActor(3, 2, hidden=(8, 8)) for _ in range(n)]


def test_stacked_modules_compute_each_member() -> None:
    actors = _members()
    fused = stack_modules(actors)
    x = torch.randn(3, 5, 3)
    mean, log_std = fused(x)
    for k, a in enumerate(actors):
        m, s = a(x[k])
        torch.testing.assert_close(mean[k], m)
        torch.testing.assert_close(log_std[k], s)
    critics = [EnsembleCritic(3, 2, 2, (8,)) for _ in range(3)]
    fc = stack_modules(critics)
    assert fc.population == 3
    q = fc(x, torch.randn(3, 5, 2).clamp(-1, 1))
    assert q.shape == (3, 2, 5)


def test_loss_on_member_0_gives_no_gradient_to_the_others() -> None:
    actors = _members()
    fused = stack_modules(actors)
    links = bind_members(fused, actors)
    mean, _ = fused(torch.randn(3, 5, 3))
    mean[0].pow(2).sum().backward()
    for p in fused.parameters():
        assert p.grad[1:].abs().sum() == 0 and p.grad[0].abs().sum() > 0
    # the members are views: a change through member 1 is the fused slice 1, and nothing else
    before = [p.detach().clone() for p in fused.parameters()]
    with torch.no_grad():
        for p in actors[1].parameters():
            p.mul_(0.5).add_(1.0)
    for b, p in zip(before, fused.parameters(), strict=True):
        assert torch.equal(p[0], b[0]) and torch.equal(p[2], b[2]) and not torch.equal(p[1], b[1])
    assert {link.index for link in links} == {0, 1, 2}


def test_population_adam_is_adam_per_member_and_clears_one() -> None:
    actors = _members()
    reference = [SquashedGaussianActor(3, 2, hidden=(8, 8)) for _ in range(3)]
    for r, a in zip(reference, actors, strict=True):
        r.load_state_dict(a.state_dict())
    fused = stack_modules(actors)
    links = bind_members(fused, actors)
    opt = PopulationAdam(fused.parameters(), 3, lr=1e-2)
    ref_opts = [torch.optim.Adam(r.parameters(), lr=1e-2) for r in reference]
    member_opts = [torch.optim.Adam(a.parameters(), lr=1e-2) for a in actors]
    for k, mo in enumerate(member_opts):
        attach_member_optimizer(mo, opt, [lk for lk in links if lk.index == k])
    torch.manual_seed(1)
    for step in range(6):
        x = torch.randn(3, 4, 3)
        opt.zero_grad()
        fused(x)[0].pow(2).sum().backward()
        opt.step()
        for k, (r, ro) in enumerate(zip(reference, ref_opts, strict=True)):
            ro.zero_grad()
            r(x[k])[0].pow(2).sum().backward()
            ro.step()
        if step == 2:  # member 1 is soft reset: its Adam state is cleared, through its own optimiser
            for p in actors[1].parameters():
                del member_opts[1].state[p]
            ref_opts[1].state.clear()
            assert len(member_opts[1].state) == 0 and len(member_opts[0].state) == len(list(actors[0].parameters()))
    for k in range(3):
        for p, q in zip(actors[k].parameters(), reference[k].parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=1e-6)
        sm, sr = member_opts[k].state_dict(), ref_opts[k].state_dict()
        for i in sr["state"]:
            assert float(sm["state"][i]["step"]) == float(sr["state"][i]["step"]) == (3.0 if k == 1 else 6.0)
            torch.testing.assert_close(sm["state"][i]["exp_avg_sq"], sr["state"][i]["exp_avg_sq"], rtol=0, atol=1e-7)


def test_population_adam_fused_kernel_equals_fused_adam_per_member() -> None:
    """While the members share their step counts, PopulationAdam is one call of Adam's fused
    kernel, equal to each member's own fused torch.optim.Adam (the P = 1 runs' optimiser)
    fed the same gradients (to the last bit or two: the kernel's vector lanes fall on other
    elements of the stacked tensor); after one member's state is cleared alone it takes the
    per-member path, and is back on the kernel once the counts agree again."""
    from integrations.common.fast import HAS_FUSED_ADAM

    if not HAS_FUSED_ADAM:
        pytest.skip("this torch has no fused Adam kernel")
    gen = torch.Generator().manual_seed(3)
    shapes = [(3, 4, 5), (3, 1, 5)]
    fused = [nn.Parameter(torch.randn(*s, generator=gen)) for s in shapes]
    members = [[nn.Parameter(f.detach()[k].clone()) for f in fused] for k in range(3)]
    opt = PopulationAdam(fused, 3, lr=1e-2)
    refs = [torch.optim.Adam(m, lr=1e-2, fused=True) for m in members]
    kernel_steps = []
    for step in range(8):
        grads = [torch.randn(*s, generator=gen) for s in shapes]
        for f, g in zip(fused, grads, strict=True):
            f.grad = g.clone()
        before = opt.fused_steps
        opt.step()
        kernel_steps.append(opt.fused_steps - before)
        for k, (m, ro) in enumerate(zip(members, refs, strict=True)):
            for q, g in zip(m, grads, strict=True):
                q.grad = g[k].clone()
            ro.step()
        if step == 2:  # member 1 alone forgets its moments: the counts differ
            for f in fused:
                opt.clear_member(f, 1)
            refs[1].state.clear()
        if step == 5:  # ... until all forget theirs (as a population's lockstep resets do)
            for f in fused:
                for k in range(3):
                    opt.clear_member(f, k)
            for ro in refs:
                ro.state.clear()
        for k, m in enumerate(members):
            for f, q in zip(fused, m, strict=True):
                torch.testing.assert_close(f.detach()[k], q.detach(), rtol=0, atol=1e-6)
    assert kernel_steps == [1, 1, 1, 0, 0, 0, 1, 1]


def test_split_metrics() -> None:
    out = split_metrics({"loss": torch.tensor([1.0, 2.0]), "reset/eta": [None, 0.3], "shared": 5.0}, 2)
    assert out == [{"loss": torch.tensor(1.0), "shared": 5.0}, {"loss": torch.tensor(2.0), "reset/eta": 0.3, "shared": 5.0}]


def test_refusals() -> None:
    from integrations.common.population import train_population_of

    class Unbatchable:
        POPULATION_UNSUPPORTED = "its encoder is convolutional"

    def never(_cfg):
        raise AssertionError("nothing is built for an agent that cannot be batched")

    with pytest.raises(ValueError, match="--population 2: Unbatchable cannot be batched: its encoder is convolutional"):
        train_population_of(Unbatchable, SACConfig(**TINY, population=2), never)
    with pytest.raises(ValueError, match="buffer 'action_scale' differs"):
        stack_modules([SquashedGaussianActor(3, 2, -1.0, 1.0, (4,)), SquashedGaussianActor(3, 2, -2.0, 2.0, (4,))])
    with pytest.raises(ValueError, match="outside linear layers"):
        stack_modules([nn.ParameterList([nn.Parameter(torch.zeros(2))]) for _ in range(2)])
    with pytest.raises(ValueError, match="no leading axis of 3"):
        PopulationAdam([nn.Parameter(torch.zeros(4, 2))], 3)


# ---------------------------------------------------------------------------- commits and studies
def _fake_checkpoint(path: Path, step: int) -> None:
    from integrations.common.checkpoint import save_checkpoint

    save_checkpoint(path, {"step": step})


def _steps(paths: list[Path]) -> list[int]:
    from integrations.common.checkpoint import load_checkpoint

    return [int(load_checkpoint(p)["step"]) for p in paths]


def test_an_interrupted_checkpoint_commit_is_finished_or_undone(tmp_path) -> None:
    from integrations.common.loop import NEXT_CHECKPOINT, recover_checkpoints

    paths = [tmp_path / f"seed_{k}" / "checkpoint.pt" for k in range(3)]
    for p in paths:
        _fake_checkpoint(p, 10)
    # killed while renaming: member 0 renamed, members 1 and 2 still "next" at step 20 -> finish
    _fake_checkpoint(paths[0], 20)
    for p in paths[1:]:
        _fake_checkpoint(p.with_name(NEXT_CHECKPOINT), 20)
    recover_checkpoints(paths)
    assert _steps(paths) == [20, 20, 20] and not any(p.with_name(NEXT_CHECKPOINT).exists() for p in paths)
    # killed while writing: only member 0's "next" at step 30 exists -> undo, the commit at 20 stays
    _fake_checkpoint(paths[0].with_name(NEXT_CHECKPOINT), 30)
    recover_checkpoints(paths)
    assert _steps(paths) == [20, 20, 20] and not paths[0].with_name(NEXT_CHECKPOINT).exists()


def test_the_study_packs_seeds_into_population_runs(tmp_path) -> None:
    from integrations.study import Study, plan_runs
    from integrations.study import main as study

    plan = plan_runs(Study(algos=["sac", "drm"], envs=["Pendulum-v1"], seeds=[0, 1, 2], total_steps=10, eval_every=10,
                           root=tmp_path / "plan", population=2))
    assert [(r.algo, r.seed, r.population) for r in plan] == [
        ("sac", 0, 2), ("drm", 0, 1), ("drm", 1, 1), ("sac", 2, 1), ("drm", 2, 1)]  # DrM has no --population
    assert plan[0].out == tmp_path / "plan" / "Pendulum-v1" / "sac" and "--population" in plan[0].argv
    assert plan[3].out.name == "seed_2" and "--population" not in plan[3].argv  # a group of one: an ordinary run
    argv = ["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "1", "--population", "2",
            "--total-steps", "150", "--eval-every", "150", "--out", str(tmp_path), "--learning-starts", "100",
            "--hidden", "16", "--batch-size", "16", "--eval-episodes", "1"]
    assert study(argv) == 0
    cell = tmp_path / "Pendulum-v1" / "sac"
    assert sorted(p.name for p in cell.glob("seed_*")) == ["seed_0", "seed_1"]
    assert sorted(p.name for p in cell.glob("study_done*")) == ["study_done_seeds_0-1.json"]
    assert json.loads((cell / "seed_1" / "config.json").read_text())["population"] == 2
    assert "sac" in (tmp_path / "study.csv").read_text()
    assert sorted(r.seed for r in find_runs(tmp_path)) == [0, 1]
    # a second call finds the population finished
    mtime = (cell / "seed_0" / "eval.csv").stat().st_mtime
    assert study(argv) == 0
    assert (cell / "seed_0" / "eval.csv").stat().st_mtime == mtime


def test_a_members_reset_touches_only_its_slice_and_its_adam_state() -> None:
    import gymnasium as gym

    from ace_plug.dormancy import soft_reset
    from integrations.common.buffer import ReplayBuffer
    from integrations.common.population import Population
    from integrations.sac_ace import SACAgent

    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    agents, buffers = [], []
    for k in range(3):
        torch.manual_seed(k)
        agents.append(SACAgent(3, space, SACConfig(algo="sac", hidden=8, batch_size=8, seed=k), torch.device("cpu")))
        buf = ReplayBuffer(3, 2, 100, seed=k)
        rng = np.random.default_rng(k)
        for _ in range(20):
            buf.add(rng.normal(size=3), rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=3), False, False)
        buffers.append(buf)
    pop = Population(agents, buffers, networks=SACAgent.NETWORKS, scalars=SACAgent.SCALARS,
                     counters=SACAgent.COUNTERS, seeds=[0, 1, 2])
    for _ in range(3):
        pop.update()
    fused_opt = pop.fused.actor_opt
    before = {id(p): (p.detach().clone(), fused_opt.state[p]["exp_avg"].clone(), fused_opt.state[p]["step"].copy())
              for p in pop.fused.actor.parameters()}
    soft_reset(agents[1].actor, agents[1].actor_opt, eta=0.5, generator=0)  # member 1's reset, through member 1
    for p in pop.fused.actor.parameters():
        old, avg, step = before[id(p)]
        state = fused_opt.state[p]
        for k in (0, 2):
            assert torch.equal(p[k], old[k]) and torch.equal(state["exp_avg"][k], avg[k]) and state["step"][k] == 3
        assert not torch.equal(p[1], old[1])
        assert state["exp_avg"][1].abs().sum() == 0 and state["step"][1] == 0
    assert len(agents[1].actor_opt.state) == 0 and len(agents[0].actor_opt.state) > 0
    pop.close()
