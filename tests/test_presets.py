"""``--preset paper|authors`` and the flags the authors' preset needs (issue 13).

Each test checks numbers against a hand computation or a seeded reference: preset
resolution (explicit values win, ``config.json`` complete), the policy delay's step counts,
the authors' network (shape, activations, xavier init, log-std clamp), the strict dormancy
threshold and the eta floor, the orthogonal fresh init of a reset and the target's own,
200-step Meta-World episodes and when updates start.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from ace_plug.dormancy import DormancyGuidedReset, ResetGroup, dormant_neuron_counts, gradient_dormancy, orthogonal_init
from integrations.common.buffer import ReplayBuffer
from integrations.common.config import explicit_fields, parse_config
from integrations.common.envs import make_env
from integrations.common.loop import run_off_policy
from integrations.common.networks import EnsembleCritic, EnsembleLinear, init_weights_
from integrations.sac_ace import AUTHORS_PRESET, SACAgent, SACConfig

BOX = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
TINY = dict(hidden=16, batch_size=8, env="Pendulum-v1", device="cpu", progress=False)


def _filled_buffer(obs_dim: int = 3, action_dim: int = 2, n: int = 64) -> ReplayBuffer:
    buffer = ReplayBuffer(obs_dim, action_dim, 1_000, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(n):
        buffer.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, action_dim), float(rng.normal()),
                   rng.normal(size=obs_dim), False, False)
    return buffer


# ---------------------------------------------------------------- resolution
def test_paper_preset_is_the_defaults() -> None:
    cfg = SACConfig()
    defaults = {f.name: f.default for f in dataclasses.fields(SACConfig)}
    assert dataclasses.asdict(cfg) == defaults
    assert cfg.preset == "paper" and cfg.policy_delay == 1 and cfg.update_after == -1


def test_authors_preset_values() -> None:
    cfg = SACConfig(preset="authors")
    assert (cfg.hidden, cfg.layers, cfg.actor_activation, cfg.critic_activation) == (1024, 3, "elu,relu,relu",
                                                                                     "elu,relu,relu")
    assert (cfg.actor_heads, cfg.init, cfg.log_std_min, cfg.log_std_max) == ("separate", "xavier", -20.0, 2.0)
    assert (cfg.policy_delay, cfg.target_update_interval, cfg.learning_starts) == (2, 1, 10_000)
    assert cfg.update_after == cfg.batch_size == 512  # updates once the buffer holds more than a batch
    # the authors' 0-based `updates % 100000 == 0 and updates > 5000` = 0-based policy updates
    # every 50,000 from 2,501 at delay 2 (issue 30: their first reset is their update 100,000)
    assert (cfg.reset_interval, cfg.reset_start, cfg.reset_zero_based) == (50_000, 2_501, True)
    assert (cfg.dormancy_tau, cfg.dormancy_strict, cfg.eta_min, cfg.eta_max) == (0.05, True, 0.1, 0.8)
    assert (cfg.reset_init, cfg.target_reset, cfg.max_episode_steps) == ("orthogonal", "own", 0)
    assert set(AUTHORS_PRESET) <= {f.name for f in dataclasses.fields(SACConfig)}


def test_explicit_values_win_over_the_preset_in_python_and_on_the_command_line() -> None:
    py = SACConfig(preset="authors", hidden=64, layers=2, actor_activation="relu", critic_activation="relu",
                   batch_size=32, policy_delay=1)
    cli = parse_config(SACConfig, ["--preset", "authors", "--hidden", "64", "--layers", "2", "--actor-activation",
                                   "relu", "--critic-activation", "relu", "--batch-size", "32", "--policy-delay", "1"])
    assert py == cli
    # layers 2 is the paper's default: given explicitly it still wins over the preset's 3
    assert (py.hidden, py.layers, py.batch_size) == (64, 2, 32)
    assert py.update_after == 32 and py.reset_interval == 100_000 and py.reset_start == 5_001  # derived from them
    assert py.init == "xavier" and py.learning_starts == 10_000  # the rest is the preset's
    assert {"hidden", "layers", "batch_size", "preset"} <= explicit_fields(py)
    assert parse_config(SACConfig, ["--preset", "authors"]) == SACConfig(preset="authors")
    # replace keeps every value (all are passed)
    assert dataclasses.replace(py, seed=3).hidden == 64


def test_a_preset_that_contradicts_an_explicit_flag_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_config(SACConfig, ["--preset", "authors", "--eta-max", "0.05"])  # the preset's eta_min is 0.1
    assert exc.value.code == 2 and "eta_min" in capsys.readouterr().err
    with pytest.raises(ValueError, match="eta_min"):
        SACConfig(preset="authors", eta_max=0.05)


def test_agents_without_an_authors_preset_refuse_it() -> None:
    from integrations.cql_ace import CQLConfig

    with pytest.raises(ValueError, match="CQLConfig has no preset 'authors'; presets: paper"):
        CQLConfig(preset="authors")


def test_redq_keeps_its_backbone_and_bac_takes_the_whole_preset() -> None:
    from integrations.bac_ace import BACAgent, BACConfig
    from integrations.redq_ace import REDQConfig

    redq = REDQConfig(preset="authors")
    assert (redq.hidden, redq.layers, redq.critics, redq.utd_ratio, redq.policy_delay) == (256, 2, 10, 20, 1)
    assert (redq.reset_interval, redq.init, redq.target_reset, redq.learning_starts) == (100_000, "xavier", "own",
                                                                                          10_000)
    with pytest.raises(ValueError, match="policy_delay must be 1"):
        REDQConfig(policy_delay=2)
    bac = BACConfig(preset="authors", hidden=16)
    assert (bac.policy_delay, bac.layers, bac.critic_activation) == (2, 3, "elu,relu,relu")
    agent = BACAgent(3, BOX, bac, torch.device("cpu"))
    assert [type(m).__name__ for m in agent.value] == ["Linear", "ELU", "Linear", "ReLU", "Linear", "ReLU", "Linear"]
    assert all(float(m.bias.detach().abs().sum()) == 0.0 for m in agent.value if isinstance(m, nn.Linear))
    agent.close()


def test_config_json_records_every_resolved_value_and_the_preset(tmp_path) -> None:
    from integrations.sac_ace import train

    cfg = SACConfig(preset="authors", env="Pendulum-v1", hidden=16, batch_size=16, total_steps=60, eval_every=60,
                    eval_episodes=1, checkpoint_every=60, log_every=20, threads=1, device="cpu", progress=False,
                    buffer_size=1_000, algo="sac", out=str(tmp_path / "run"))
    summary = train(cfg)
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())
    resolved = recorded.pop("resolved")  # what the run chose: the authors' networks all in closed form
    assert resolved == {"gradients": summary["agent"].plan.record()} and len(resolved["gradients"]) == 5
    assert all(v.startswith("closed form") for v in resolved["gradients"].values())
    assert recorded == json.loads(json.dumps(dataclasses.asdict(cfg)))
    assert sorted(recorded) == sorted(f.name for f in dataclasses.fields(SACConfig))
    assert recorded["preset"] == "authors" and recorded["layers"] == 3 and recorded["update_after"] == 16
    agent = summary["agent"]
    # 60 random steps (the preset's 10,000 random steps outlast the run), updates after step 16: 44
    assert agent.critic_updates == 44 and agent.updates == 22


# ---------------------------------------------------------------- policy delay
def test_policy_delay_halves_actor_temperature_and_polyak_steps() -> None:
    cfg = SACConfig(**TINY, policy_delay=2, target_update_interval=1, algo="sac")
    agent = SACAgent(3, BOX, cfg, torch.device("cpu"))
    buffer = _filled_buffer()
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    target_before = [p.detach().clone() for p in agent.critic_target.parameters()]
    agent.update(buffer)  # the 1st update is a policy update (the authors' 0-based updates % 2 == 0)
    assert agent.updates == 1 and agent.polyak_updates == 1
    assert not all(torch.equal(a, p) for a, p in zip(actor_before, agent.actor.parameters(), strict=True))
    actor_after_1 = [p.detach().clone() for p in agent.actor.parameters()]
    target_after_1 = [p.detach().clone() for p in agent.critic_target.parameters()]
    assert not all(torch.equal(a, p) for a, p in zip(target_before, target_after_1, strict=True))
    metrics = agent.update(buffer)  # the 2nd: critic only; the last policy metrics are carried for the logs
    assert all(torch.equal(a, p) for a, p in zip(actor_after_1, agent.actor.parameters(), strict=True))
    assert all(torch.equal(a, p) for a, p in zip(target_after_1, agent.critic_target.parameters(), strict=True))
    assert "actor_loss" in metrics and "critic_loss" in metrics
    for _ in range(8):
        agent.update(buffer)
    assert (agent.critic_updates, agent.updates, agent.polyak_updates, agent.ace.updates) == (10, 5, 5, 5)
    adam_steps = {name: int(next(iter(opt.state.values()))["step"])
                  for name, opt in (("critic", agent.critic_opt), ("actor", agent.actor_opt), ("alpha", agent.alpha_opt))}
    assert adam_steps == {"critic": 10, "actor": 5, "alpha": 5}
    state = agent.state_dict()
    fresh = SACAgent(3, BOX, cfg, torch.device("cpu"))
    fresh.load_state_dict(state)
    assert (fresh.critic_updates, fresh.updates, fresh.polyak_updates) == (10, 5, 5)
    agent.close()
    fresh.close()


def test_policy_delay_one_is_every_update_with_polyak_every_second() -> None:
    agent = SACAgent(3, BOX, SACConfig(**TINY, algo="sac"), torch.device("cpu"))  # the paper: tiu 2
    buffer = _filled_buffer()
    for _ in range(6):
        agent.update(buffer)
    assert (agent.critic_updates, agent.updates, agent.polyak_updates) == (6, 6, 3)
    agent.close()


# ---------------------------------------------------------------- networks
def test_authors_network_shape_activations_init_and_log_std_clamp() -> None:
    cfg = SACConfig(**{**TINY, "hidden": 16}, preset="authors", algo="sac")
    torch.manual_seed(0)
    agent = SACAgent(3, BOX, cfg, torch.device("cpu"))
    actor = agent.actor
    assert [type(m).__name__ for m in actor.trunk] == ["Linear", "ELU", "Linear", "ReLU", "Linear", "ReLU"]
    assert [m.out_features for m in actor.trunk if isinstance(m, nn.Linear)] == [16, 16, 16]
    assert (actor.mean_head.in_features, actor.mean_head.out_features) == (16, 2)
    assert (actor.log_std_head.in_features, actor.log_std_head.out_features) == (16, 2)
    critic_layers = [type(m).__name__ for m in agent.critic.net]
    assert critic_layers == ["EnsembleLinear", "ELU", "EnsembleLinear", "ReLU", "EnsembleLinear", "ReLU",
                             "EnsembleLinear"]
    linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
    linears += [m for m in agent.critic.modules() if isinstance(m, EnsembleLinear)]
    for m in linears:
        assert float(m.bias.detach().abs().sum()) == 0.0
        fan_in = m.in_features
        fan_out = m.out_features
        assert float(m.weight.detach().abs().max()) <= math.sqrt(6.0 / (fan_in + fan_out)) + 1e-7
    # the log-std clamp [-20, 2]
    with torch.no_grad():
        actor.log_std_head.bias.fill_(-100.0)
        assert float(actor(torch.zeros(1, 3))[1].max()) == -20.0
        actor.log_std_head.bias.fill_(100.0)
        assert float(actor(torch.zeros(1, 3))[1].min()) == 2.0
    agent.close()


def test_xavier_init_equals_torch_xavier_under_the_same_seed() -> None:
    torch.manual_seed(5)
    layer = nn.Linear(7, 3)
    torch.manual_seed(11)
    init_weights_(layer, "xavier")
    torch.manual_seed(11)
    reference = nn.init.xavier_uniform_(torch.empty(3, 7))
    assert torch.equal(layer.weight.detach(), reference) and float(layer.bias.detach().abs().sum()) == 0.0
    ens = EnsembleLinear(2, 7, 3)
    torch.manual_seed(12)
    init_weights_(ens, "xavier")
    torch.manual_seed(12)
    members = [nn.init.xavier_uniform_(torch.empty(3, 7)).T for _ in range(2)]
    assert torch.equal(ens.weight.detach(), torch.stack(members))


def test_separate_heads_are_the_joint_layer_split() -> None:
    """Same functions: a joint actor whose last layer stacks the two heads computes the same."""
    from integrations.common.networks import SquashedGaussianActor

    sep = SquashedGaussianActor(3, 2, hidden=(8,), separate_heads=True)
    joint = SquashedGaussianActor(3, 2, hidden=(8,))
    with torch.no_grad():
        joint.trunk[0].load_state_dict(sep.trunk[0].state_dict())
        joint.trunk[2].weight.copy_(torch.cat([sep.mean_head.weight, sep.log_std_head.weight]))
        joint.trunk[2].bias.copy_(torch.cat([sep.mean_head.bias, sep.log_std_head.bias]))
    x = torch.randn(5, 3)
    for a, b in zip(sep(x), joint(x), strict=True):
        assert torch.allclose(a, b)


# ---------------------------------------------------------------- dormancy threshold, eta floor
def _layer_with_row_norms(norms: list[float]) -> nn.Linear:
    layer = nn.Linear(1, len(norms))
    layer.weight.grad = torch.tensor(norms).unsqueeze(1)
    return layer


def test_strict_threshold_differs_exactly_at_the_threshold() -> None:
    layer = _layer_with_row_norms([0.5, 3.5, 3.5, 0.5])  # mean 2: ratios 0.25, 1.75, 1.75, 0.25
    assert dormant_neuron_counts(layer, tau=0.25)["Linear"] == (2, 4)  # <= 0.25 (Definition 3.1)
    assert dormant_neuron_counts(layer, tau=0.25, strict=True)["Linear"] == (0, 4)  # < 0.25 (the authors')
    assert gradient_dormancy(layer, tau=0.26, strict=True) == 0.5
    dead = _layer_with_row_norms([0.0, 0.0])
    assert gradient_dormancy(dead, tau=0.0) == 1.0 and gradient_dormancy(dead, tau=0.0, strict=True) == 0.0


def test_eta_floor_and_the_agents_reset_settings() -> None:
    layer = _layer_with_row_norms([1.0, 1.0, 1.0, 1.0])  # nothing dormant: alpha_tau = 0
    schedule = DormancyGuidedReset(layer, interval=1, start=0, tau=0.05, strict=True, eta_min=0.1, eta_max=0.8,
                                   generator=0)
    event = schedule.step()
    assert event.reset and event.dormancy == 0.0 and event.eta == 0.1
    agent = SACAgent(3, BOX, SACConfig(**TINY, preset="authors", algo="ace"), torch.device("cpu"))
    r = agent.ace.ace_reset
    assert (r.interval, r.start, r.tau, r.strict, r.eta_min, r.eta_max) == (50_000, 2_501, 0.05, True, 0.1, 0.8)
    assert r.init_fn is orthogonal_init and r.target_init == "own" and r.zero_based
    agent.close()
    paper = SACAgent(3, BOX, SACConfig(**TINY, algo="ace"), torch.device("cpu")).ace.ace_reset
    assert (paper.interval, paper.tau, paper.strict, paper.eta_min, paper.init_fn, paper.target_init) == (
        200_000, 0.025, False, 0.0, None, "shared")


# ---------------------------------------------------------------- fresh inits of a reset
def _seeds(seed: int, n: int) -> list[int]:
    g = torch.Generator().manual_seed(seed)
    return [int(torch.randint(0, 2**62, (1,), generator=g).item()) for _ in range(n)]


def _orthogonal_fresh(net: nn.Module, seed: int) -> nn.Module:
    fresh = copy.deepcopy(net)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        fresh.apply(orthogonal_init)
    return fresh


@pytest.mark.parametrize("target_init", ["own", "shared"])
def test_orthogonal_reset_and_the_targets_own_init_equal_a_seeded_reference(target_init: str) -> None:
    torch.manual_seed(0)
    policy = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2))
    critic = EnsembleCritic(3, 2, 2, (8,))
    target = copy.deepcopy(critic)
    with torch.no_grad():  # the target lags behind the critic
        for p in target.parameters():
            p.add_(0.1)
    critic_opt = torch.optim.Adam(critic.parameters())
    before = {name: copy.deepcopy(m) for name, m in (("policy", policy), ("critic", critic), ("target", target))}
    policy(torch.randn(4, 3)).sum().backward()
    schedule = DormancyGuidedReset(policy, others=[ResetGroup(critic, critic_opt, [target])], interval=1, start=0,
                                   eta_min=0.3, eta_max=0.3, generator=123, init_fn=orthogonal_init,
                                   target_init=target_init)
    assert schedule.step().eta == pytest.approx(0.3)
    s_policy, s_critic, s_target = _seeds(123, 3)
    phi = {"policy": _orthogonal_fresh(before["policy"], s_policy), "critic": _orthogonal_fresh(before["critic"], s_critic)}
    phi["target"] = _orthogonal_fresh(before["target"], s_target) if target_init == "own" else phi["critic"]
    for name, net in (("policy", policy), ("critic", critic), ("target", target)):
        for (pname, p), old, fresh in zip(net.named_parameters(), before[name].parameters(),
                                          phi[name].parameters(), strict=True):
            assert torch.allclose(p, 0.7 * old + 0.3 * fresh, atol=1e-6), (name, pname)
    w = phi["policy"][0].weight.detach()  # orthogonal with gain 1 (8 x 3: orthonormal columns), zero bias
    assert torch.allclose(w.T @ w, torch.eye(3), atol=1e-5) and float(phi["policy"][0].bias.detach().abs().sum()) == 0.0
    m = phi["critic"].net[0].weight.detach()[0]  # a member, stored (in, out) = (5, 8): orthonormal rows
    assert torch.allclose(m @ m.T, torch.eye(5), atol=1e-5)
    own_differs = not torch.allclose(phi["target"].net[0].weight, phi["critic"].net[0].weight)
    assert own_differs == (target_init == "own")


# ---------------------------------------------------------------- episodes, update start
def test_authors_preset_runs_200_step_metaworld_episodes(tmp_path) -> None:
    pytest.importorskip("metaworld")
    from integrations.common.runlog import read_csv
    from integrations.sac_ace import train

    assert SACConfig(preset="authors", env="HalfCheetah-v5").max_episode_steps == 0
    assert SACConfig(preset="authors", env="metaworld/reach", max_episode_steps=50).max_episode_steps == 50
    cfg = SACConfig(preset="authors", env="metaworld/reach", hidden=8, batch_size=8, total_steps=201, eval_every=10_000,
                    eval_episodes=1, checkpoint_every=10_000, log_every=100, algo="sac", threads=1, device="cpu",
                    progress=False, buffer_size=1_000, out=str(tmp_path / "run"))
    assert cfg.max_episode_steps == 200
    train(cfg)
    episodes = read_csv(tmp_path / "run" / "episodes.csv")
    assert [int(row["length"]) for row in episodes] == [200]
    evals = read_csv(tmp_path / "run" / "eval.csv")
    assert float(evals[-1]["length_mean"]) == 200.0


class _CountingAgent:
    """Records the environment step of every update and whether it chose an action."""

    def __init__(self, buffer: ReplayBuffer) -> None:
        self.buffer, self.update_steps, self.acted = buffer, [], 0

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        self.acted += not deterministic
        return np.zeros(1, dtype=np.float32)

    def observe(self, *args: object) -> None:
        return None

    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        self.update_steps.append(len(buffer))
        return {"loss": 0.0}

    def progress(self) -> dict[str, float]:
        return {}

    def causal_history(self) -> tuple[list[int], list[list[float]]]:
        return [], []

    def state_dict(self) -> dict[str, object]:
        return {}

    def load_state_dict(self, state: dict[str, object]) -> None:
        return None


@pytest.mark.parametrize(("update_after", "first"), [(-1, 31), (10, 11), (0, 1)])
def test_update_after_starts_updates_independently_of_the_random_steps(tmp_path, update_after: int, first: int) -> None:
    cfg = SACConfig(env="Pendulum-v1", total_steps=50, learning_starts=30, update_after=update_after, eval_every=1_000,
                    eval_episodes=1, checkpoint_every=1_000, log_every=1_000, progress=False, out=str(tmp_path))
    env, eval_env = make_env("Pendulum-v1", 0), make_env("Pendulum-v1", 1)
    buffer = ReplayBuffer(3, 1, 100, seed=0)
    agent = _CountingAgent(buffer)
    run_off_policy(agent, env, eval_env, buffer, cfg)
    assert agent.update_steps == list(range(first, 51))  # one update per step once `update_after` are stored
    assert agent.acted == 20  # the policy acts after the 30 random steps, whenever updates began


# ---------------------------------------------------------------- stable-baselines3
def test_acesac_presets_and_explicit_keywords() -> None:
    pytest.importorskip("stable_baselines3")
    from ace_plug.sb3 import ACESAC

    paper = ACESAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, seed=0)
    r = paper.ace_reset
    assert (paper.learning_starts, paper.batch_size, r.interval, r.tau, r.strict, r.eta_min) == (100, 256, 200_000,
                                                                                                 0.025, False, 0.0)
    assert (r.init_fn, r.target_init, paper.causal_method) == (None, "shared", "reward-row")
    authors = ACESAC("MlpPolicy", "Pendulum-v1", preset="authors", policy_kwargs={"net_arch": [8]}, reset_start=7,
                     seed=0)
    r = authors.ace_reset
    assert (authors.learning_starts, authors.batch_size) == (10_000, 512)
    assert [m.out_features for m in authors.actor.latent_pi if isinstance(m, nn.Linear)] == [8]  # explicit wins
    assert (r.interval, r.start, r.tau, r.strict, r.eta_min, r.eta_max) == (100_000, 7, 0.05, True, 0.1, 0.8)
    assert r.init_fn is orthogonal_init and r.target_init == "own"
    big = ACESAC("MlpPolicy", "Pendulum-v1", preset="authors", seed=0)
    assert [m.out_features for m in big.actor.latent_pi if isinstance(m, nn.Linear)] == [1024, 1024, 1024]
    with pytest.raises(ValueError, match="as keywords"):
        ACESAC("MlpPolicy", "Pendulum-v1", 3e-4, preset="authors")
    with pytest.raises(ValueError, match="unknown preset"):
        ACESAC("MlpPolicy", "Pendulum-v1", preset="nature")
    for model in (paper, authors, big):
        model.close()


def test_authors_estimator_is_authors_lingam_once_registered() -> None:
    from ace_plug.causal.estimators import ESTIMATORS

    want = "authors-lingam" if "authors-lingam" in ESTIMATORS else "directlingam"  # TODO(issue 13): helper C's
    assert SACConfig(preset="authors").causal_method == want
    assert SACConfig(preset="authors", causal_method="reward-row").causal_method == "reward-row"


def test_ace_without_the_reset_measures_dormancy_with_the_same_threshold() -> None:
    """``ACE(strict=...)`` reaches the dormancy logged when the reset is off (causal-sac)."""
    from ace_plug import ACE

    layer = _layer_with_row_norms([0.5, 3.5, 3.5, 0.5])  # ratios 0.25, 1.75, 1.75, 0.25
    for strict, want in ((False, 0.5), (True, 0.0)):
        ace = ACE(1, layer, None, causal=False, reset=False, tau=0.25, strict=strict, measure_every=1)
        event = ace.after_actor_backward()
        assert event is not None and ace.dormancy == want == event.dormancy
