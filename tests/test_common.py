"""The plumbing in integrations/common: buffer, networks, config, logs, checkpoints."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pytest
import torch
from torch import nn

from ace_plug import soft_reset
from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from integrations.common.config import flag, parse_config
from integrations.common.networks import EnsembleCritic, EnsembleLinear, SquashedGaussianActor, soft_update
from integrations.common.runlog import RunLogger, read_csv


def test_buffer_keeps_terminated_and_truncated_apart_and_wraps():
    buf = ReplayBuffer(2, 1, capacity=5, seed=0)
    for t in range(7):
        buf.add([t, -t], [0.5 * t], t, [t + 1, -t - 1], terminated=(t == 3), truncated=(t == 6))
    assert len(buf) == 5 and buf.pos == 2
    # slots 0 and 1 hold steps 5 and 6; slots 2..4 hold steps 2..4
    assert buf.rewards.tolist() == [5, 6, 2, 3, 4]
    assert buf.terminated.tolist() == [0, 0, 0, 1, 0]
    assert buf.truncated.tolist() == [0, 1, 0, 0, 0]
    np.testing.assert_array_equal(buf.next_obs[3], [4, -4])
    assert buf.obs.dtype == np.float32


def test_buffer_batch_add_and_sampling_distribution():
    buf = ReplayBuffer(3, 2, capacity=100, seed=1)
    n = 40
    buf.add(np.ones((n, 3)), np.zeros((n, 2)), np.arange(n), np.ones((n, 3)), np.zeros(n), np.zeros(n))
    batch = buf.sample(4000)
    assert batch.obs.shape == (4000, 3) and batch.rewards.shape == (4000,)
    assert batch.rewards.dtype == torch.float32
    r = batch.rewards.numpy()
    assert r.min() == 0 and r.max() == n - 1  # only filled slots are sampled
    counts = np.bincount(r.astype(int), minlength=n)
    assert counts.min() > 50  # uniform: about 100 each
    with pytest.raises(ValueError):
        ReplayBuffer(3, 2, capacity=10).sample(1)


def test_buffer_state_round_trip_continues_identically():
    a = ReplayBuffer(2, 1, capacity=8, seed=3)
    for t in range(11):
        a.add([t, t], [t], t, [t, t], False, False)
    a.sample(5)
    b = ReplayBuffer(2, 1, capacity=8, seed=99)
    b.load_state_dict(a.state_dict())
    assert len(b) == 8 and b.pos == a.pos
    assert torch.equal(a.sample(16).rewards, b.sample(16).rewards)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(2, 1, capacity=4).load_state_dict(a.state_dict())


def test_ensemble_critic_equals_separate_networks():
    torch.manual_seed(0)
    critic = EnsembleCritic(obs_dim=3, action_dim=2, ensemble_size=3, hidden=(16, 8))
    obs, act = torch.randn(7, 3), torch.randn(7, 2)
    out = critic(obs, act)
    layers = [m for m in critic.net if isinstance(m, EnsembleLinear)]
    for j in range(3):
        ref = nn.Sequential(nn.Linear(5, 16), nn.ReLU(), nn.Linear(16, 8), nn.ReLU(), nn.Linear(8, 1))
        with torch.no_grad():
            for lin, ens in zip([ref[0], ref[2], ref[4]], layers, strict=True):
                lin.weight.copy_(ens.weight[j].T)
                lin.bias.copy_(ens.bias[j, 0])
        torch.testing.assert_close(out[j], ref(torch.cat([obs, act], -1)).squeeze(-1))


def test_ensemble_members_are_independent_and_resettable():
    torch.manual_seed(0)
    critic = EnsembleCritic(3, 2, ensemble_size=2, hidden=(8,))
    assert not torch.equal(critic.net[0].weight[0], critic.net[0].weight[1])
    bound = 1 / np.sqrt(5)
    assert critic.net[0].weight.abs().max() <= bound
    before = critic.net[0].weight.detach().clone()
    soft_reset(critic, eta=0.5, generator=1)
    assert not torch.equal(critic.net[0].weight, before)


def test_actor_respects_action_box():
    actor = SquashedGaussianActor(4, 2, action_low=np.array([-2.0, 0.0]), action_high=np.array([2.0, 1.0]), hidden=(8,))
    a = actor.sample(torch.randn(256, 4) * 10).action
    assert (a[:, 0].abs() <= 2).all() and (a[:, 1] >= 0).all() and (a[:, 1] <= 1).all()
    with pytest.raises(ValueError, match="bounded"):
        SquashedGaussianActor(4, 2, action_low=-np.inf, action_high=np.inf)


def test_soft_update_is_polyak_average():
    a, b = nn.Linear(2, 2), nn.Linear(2, 2)
    wa, wb = a.weight.detach().clone(), b.weight.detach().clone()
    soft_update(a, b, 0.1)
    torch.testing.assert_close(a.weight, 0.9 * wa + 0.1 * wb)


@dataclass
class _Cfg:
    env: str = flag("HalfCheetah-v5", "env")
    total_steps: int = flag(100, "steps")
    lr: float = flag(3e-4, "lr")
    resume: bool = flag(False, "resume")
    algo: Literal["ace", "sac"] = flag("ace", "variant")
    note: str | None = flag(None, "optional")


def test_config_cli_flags():
    cfg = parse_config(_Cfg, ["--env", "Hopper-v5", "--total-steps", "7", "--lr", "0.1", "--resume", "--algo", "sac"])
    assert cfg == _Cfg("Hopper-v5", 7, 0.1, True, "sac", None)
    assert parse_config(_Cfg, ["--no-resume", "--note", "x"]).note == "x"
    with pytest.raises(SystemExit):
        parse_config(_Cfg, ["--algo", "ppo"])


def test_run_logger_resume_drops_rows_after_checkpoint(tmp_path):
    log = RunLogger(tmp_path, tensorboard=False)
    for step in (10, 20, 30):
        log.log("eval", step, {"return_mean": step / 10})
    log.log("eval", 40, {"return_mean": 4.0, "success_rate": 1.0})  # a new column
    log.close()
    rows = read_csv(tmp_path / "eval.csv")
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    assert np.isnan(rows[0]["success_rate"]) and rows[3]["success_rate"] == 1.0
    log = RunLogger(tmp_path, resume_step=20, tensorboard=False)
    log.log("eval", 30, {"return_mean": 9.0, "success_rate": 0.0})
    log.close()
    rows = read_csv(tmp_path / "eval.csv")
    assert [(r["step"], r["return_mean"]) for r in rows] == [(10, 1.0), (20, 2.0), (30, 9.0)]


def test_checkpoint_round_trip_and_rng(tmp_path):
    state = rng_state()
    x = torch.rand(3)
    set_rng_state(state)
    assert torch.equal(torch.rand(3), x)
    path = save_checkpoint(tmp_path / "c" / "ckpt.pt", {"a": np.arange(3), "t": torch.ones(2)})
    assert not path.with_suffix(".pt.tmp").exists()
    loaded = load_checkpoint(path)
    assert loaded["a"].tolist() == [0, 1, 2] and torch.equal(loaded["t"], torch.ones(2))
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        load_checkpoint(tmp_path / "missing.pt")


def test_gradient_dormancy_counts_ensemble_members_as_layers():
    from ace_plug import gradient_dormancy, gradient_dormancy_by_layer

    layer = EnsembleLinear(2, 3, 4)
    grad = torch.ones(2, 3, 4)
    grad[0, :, 0] = 0.0  # member 0, output unit 0: no gradient
    grad[1] *= 100.0  # member 1's scale must not make member 0's units look dormant
    layer.weight.grad = grad
    assert gradient_dormancy(layer) == pytest.approx(1 / 8)
    critic = EnsembleCritic(3, 2, ensemble_size=2, hidden=(8,))
    critic(torch.randn(16, 3), torch.randn(16, 2)).sum().backward()
    by_layer = gradient_dormancy_by_layer(critic)
    assert set(by_layer) == {"net.0", "net.2"}


def test_frozen_critic_gives_action_gradients_only_and_restores():
    from integrations.common.networks import frozen

    critic = EnsembleCritic(3, 2, ensemble_size=2, hidden=(8,))
    critic.net[0].bias.requires_grad_(False)  # frozen before: stays frozen
    action = torch.randn(4, 2, requires_grad=True)
    with frozen(critic):
        q = critic(torch.randn(4, 3), action).sum()
    q.backward()
    assert action.grad is not None and action.grad.abs().sum() > 0
    assert all(p.grad is None for p in critic.parameters())
    assert critic.net[0].weight.requires_grad and not critic.net[0].bias.requires_grad


def test_adam_helper_matches_plain_adam():
    from integrations.common.networks import adam

    torch.manual_seed(0)
    a, b = nn.Linear(4, 3), nn.Linear(4, 3)
    b.load_state_dict(a.state_dict())
    opt_a, opt_b = adam(a.parameters(), 1e-2), torch.optim.Adam(b.parameters(), lr=1e-2)
    x = torch.randn(16, 4)
    for _ in range(5):
        for net, opt in ((a, opt_a), (b, opt_b)):
            opt.zero_grad()
            net(x).pow(2).mean().backward()
            opt.step()
    torch.testing.assert_close(a.weight, b.weight, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Guarantee: a checkpoint round-trips, bit for bit and type for type, everything the agents put
# in it (numpy arrays of every dtype they use, numpy scalars, python / numpy / torch RNG states,
# np.random.Generator states with PCG64's 128-bit ints, dataclass configs as dicts, module and
# optimiser state dicts), while being read back with torch.load(weights_only=True).
class TestCheckpointRoundTrip:
    """Arrays keep dtype, shape and bits; RNG states restore the same streams."""

    def test_arrays_scalars_and_containers_are_bit_exact(self, tmp_path):
        import collections
        import dataclasses as dc

        rng = np.random.default_rng(0)
        arrays = {
            "float32": rng.normal(size=(5, 3)).astype(np.float32),
            "float64": np.array([np.pi, -0.0, np.inf, -np.inf, np.nan, 5e-324]),
            "uint8": rng.integers(0, 256, (2, 3, 4, 4), dtype=np.uint8),
            "bool": np.array([[True, False], [False, True]]),
            "int64": np.array([-(2**62), 2**62, 0], dtype=np.int64),
            "uint32": np.random.get_state()[1],
            "empty": np.zeros((0, 7), np.float32),
            "fortran": np.asfortranarray(rng.normal(size=(3, 4))),
            "big_endian": np.arange(4, dtype=">f8"),
            "zero_dim": np.array(3.5, np.float32),
        }

        @dc.dataclass
        class Cfg:
            algo: str = "ace"
            hidden: tuple[int, int] = (32, 32)
            lr: float = 3e-4
            device: str | None = None

        net = nn.Linear(3, 2)
        opt = torch.optim.Adam(net.parameters())
        net(torch.randn(4, 3)).sum().backward()
        opt.step()
        state = {
            "arrays": arrays, "np_float32": np.float32(1.1), "np_int64": np.int64(-7), "np_bool": np.bool_(True),
            "generator": np.random.default_rng(123).bit_generator.state, "python_rng": random_state(),
            "config": dc.asdict(Cfg()), "net": net.state_dict(), "opt": opt.state_dict(),
            "nested": [(1, np.ones(2, np.float32)), {"k": [np.int64(3)]}], "__ace_plug__": "a user key",
            "ordered": collections.OrderedDict(b=np.zeros(1), a=1),
        }
        path = save_checkpoint(tmp_path / "ckpt.pt", state)
        loaded = load_checkpoint(path)
        for key, arr in arrays.items():
            out = loaded["arrays"][key]
            assert isinstance(out, np.ndarray) and out.dtype == arr.dtype and out.shape == arr.shape, key
            assert out.tobytes() == np.ascontiguousarray(arr).tobytes(), key  # the bits, NaN included
        for key in ("np_float32", "np_int64", "np_bool"):
            assert type(loaded[key]) is type(state[key]) and loaded[key] == state[key], key
        assert loaded["generator"] == state["generator"]
        assert loaded["python_rng"] == state["python_rng"]
        assert loaded["config"] == {"algo": "ace", "hidden": (32, 32), "lr": 3e-4, "device": None}
        assert loaded["__ace_plug__"] == "a user key"
        assert type(loaded["ordered"]) is collections.OrderedDict and list(loaded["ordered"]) == ["b", "a"]
        assert loaded["nested"][0][0] == 1 and loaded["nested"][0][1].dtype == np.float32
        assert type(loaded["nested"][1]["k"][0]) is np.int64
        other = nn.Linear(3, 2)
        other.load_state_dict(loaded["net"])  # _metadata and all
        assert all(torch.equal(p, q) for p, q in zip(net.parameters(), other.parameters(), strict=True))
        opt2 = torch.optim.Adam(other.parameters())
        opt2.load_state_dict(loaded["opt"])
        assert torch.equal(opt2.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])

    def test_rng_states_restore_the_same_streams(self, tmp_path):
        import random

        random.seed(1)
        np.random.seed(2)
        torch.manual_seed(3)
        gen = np.random.default_rng(4)
        gen.random(5)
        path = save_checkpoint(tmp_path / "ckpt.pt", {"rng": rng_state(), "gen": gen.bit_generator.state})
        expected = (random.random(), np.random.random(3).tolist(), np.random.normal(), torch.rand(3), gen.random(4))
        random.seed(99)
        np.random.seed(99)
        torch.manual_seed(99)
        loaded = load_checkpoint(path)
        set_rng_state(loaded["rng"])
        gen2 = np.random.default_rng()
        gen2.bit_generator.state = loaded["gen"]
        got = (random.random(), np.random.random(3).tolist(), np.random.normal(), torch.rand(3), gen2.random(4))
        assert got[:3] == expected[:3]
        assert torch.equal(got[3], expected[3]) and np.array_equal(got[4], expected[4])

    def test_checkpoint_of_a_real_agent_and_buffer_round_trips(self, tmp_path):
        buf = ReplayBuffer(3, 2, capacity=10, seed=0)
        buf.add(np.ones((4, 3)), np.zeros((4, 2)), np.arange(4), np.ones((4, 3)), [0, 0, 1, 0], [0, 1, 0, 0])
        buf.sample(2)
        path = save_checkpoint(tmp_path / "ckpt.pt", {"buffer": buf.state_dict()})
        other = ReplayBuffer(3, 2, capacity=10, seed=5)
        other.load_state_dict(load_checkpoint(path)["buffer"])
        for f in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(other, f), getattr(buf, f))
        assert torch.equal(other.sample(8).rewards, buf.sample(8).rewards)  # same sampling stream


def random_state():
    import random

    return random.getstate()


def test_buffer_refuses_a_checkpoint_that_does_not_fit():
    """A buffer state of other dimensions is refused before anything is written."""
    small = ReplayBuffer(2, 1, capacity=8, seed=0)
    small.add(np.ones((3, 2)), np.zeros((3, 1)), np.zeros(3), np.ones((3, 2)), np.zeros(3), np.zeros(3))
    wide = ReplayBuffer(3, 1, capacity=8, seed=0)
    with pytest.raises(ValueError, match="'obs' has shape \\(3, 2\\), this buffer needs \\(3, 3\\)"):
        wide.load_state_dict(small.state_dict())
    assert len(wide) == 0
    with pytest.raises(ValueError, match="size 9"):
        ReplayBuffer(2, 1, capacity=8).load_state_dict({**small.state_dict(), "size": 9})


def test_run_logger_resume_drops_a_torn_last_row(tmp_path):
    """A process killed while appending leaves a torn row ("35" of "350,..."); resuming drops it."""
    log = RunLogger(tmp_path, tensorboard=False)
    for step in (10, 20):
        log.log("train", step, {"loss": step / 10, "alpha": 0.5})
    log.close()
    with open(tmp_path / "train.csv", "a") as fh:
        fh.write("35")  # the start of the row of step 350, cut by SIGKILL
    RunLogger(tmp_path, resume_step=100, tensorboard=False).close()
    assert [r["step"] for r in read_csv(tmp_path / "train.csv")] == [10, 20]
    assert not list(tmp_path.glob("*.tmp"))


def test_the_loop_refuses_a_discrete_action_space_before_writing_anything(tmp_path):
    """An env that did not come through make_env (which refuses it too) gets a clear error
    from the loop, not an AttributeError on ``.low`` after the logs were opened."""
    from types import SimpleNamespace

    import gymnasium as gym

    from integrations.common.loop import TrainingRun

    run = TrainingRun(None, gym.make("CartPole-v1"), gym.make("CartPole-v1"), None,
                      SimpleNamespace(out=tmp_path / "run", seed=0))
    with pytest.raises(ValueError, match=r"non-Box action space Discrete\(2\)"):
        run.open(None)
    assert not (tmp_path / "run").exists()


def test_an_eval_env_without_an_observation_shape_is_a_dataset_error(monkeypatch):
    import gymnasium as gym

    from integrations.common.datasets import DatasetError, OfflineDataset

    n = 4
    data = OfflineDataset(observations=np.zeros((n, 3), np.float32), actions=np.zeros((n, 1), np.float32),
                          rewards=np.zeros(n, np.float32), next_observations=np.zeros((n, 3), np.float32),
                          terminals=np.zeros(n, bool), timeouts=np.zeros(n, bool), env_id="Pendulum-v1")
    env = gym.make("Pendulum-v1")
    env.observation_space = gym.spaces.Text(5)
    monkeypatch.setattr("integrations.common.envs.make_env", lambda env_id, seed: env)
    with pytest.raises(DatasetError, match="Text observation space without a shape"):
        data.make_env(0)
