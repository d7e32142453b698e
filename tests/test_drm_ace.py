"""ACE on DrM (integrations/drm_ace.py) and its pieces in integrations/common (n-step and
frame-stack replay, pixel envs, random-shift augmentation)."""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from ace_plug import causal_noise_std, gradient_dormancy
from ace_plug.dormancy import activation_dormant_ratio
from ace_plug.noise import awaken_std, exploitation_lambda, perturb_factor
from integrations.common.checkpoint import load_checkpoint
from integrations.common.nstep import FrameStackReplayBuffer, NStepReplayBuffer
from integrations.common.pixels import RandomShift
from integrations.common.runlog import read_csv
from integrations.drm_ace import ALGOS, DrMAgent, DrMConfig, clipped_noise_action, main, train

ROOT = Path(__file__).resolve().parent.parent


def tiny(tmp_path: Path, **kw) -> DrMConfig:
    base = DrMConfig(
        env="dmc/walker-walk", obs="state", total_steps=64, learning_starts=24, hidden=32, feature_dim=8,
        batch_size=16, buffer_size=1_000, causal_sample_size=64, causal_interval=64, eval_every=1_000,
        eval_episodes=1, checkpoint_every=32, log_every=16, max_episode_steps=20, perturb_interval=40,
        std_duration=100, out=str(tmp_path / "run"), progress=False, device="cpu",
    )
    return replace(base, **kw)


# ---------------------------------------------------------------- augmentation


def test_random_shift_equals_hand_shifted_image():
    g = torch.Generator().manual_seed(0)
    x = torch.randint(0, 256, (32, 3, 12, 12), generator=g, dtype=torch.uint8)
    aug = RandomShift(pad=4)
    y, (dy, dx) = aug(x, generator=torch.Generator().manual_seed(1), return_shifts=True)
    assert y.shape == x.shape and y.dtype == torch.float32
    assert int(dy.abs().max()) <= 4 and int(dx.abs().max()) <= 4
    assert len({(int(a), int(b)) for a, b in zip(dy, dx, strict=True)}) > 5  # shifts differ across the batch
    for i in range(x.shape[0]):
        # hand shift: replicate-pad by 4, crop the window starting at (4 + dy, 4 + dx)
        padded = np.pad(x[i].numpy(), ((0, 0), (4, 4), (4, 4)), mode="edge")
        r, c = 4 + int(dy[i]), 4 + int(dx[i])
        np.testing.assert_array_equal(y[i].numpy(), padded[:, r:r + 12, c:c + 12].astype(np.float32))
    assert torch.equal(RandomShift(0)(x), x.float())
    with pytest.raises(ValueError):
        aug(x[0])


# ---------------------------------------------------------------- replay


def test_nstep_returns_equal_hand_computation():
    buf = NStepReplayBuffer(obs_dim=1, action_dim=1, capacity=100, seed=0)
    rewards = np.arange(1.0, 11.0)
    for t in range(10):  # episode 1: t = 0..5 ends by time limit; episode 2: t = 6..9 terminates
        buf.add([t], [t / 10], rewards[t], [t + 1], terminated=(t == 9), truncated=(t == 5))
    b = buf.sample_nstep(512, n=3, gamma=0.9)
    seen = set()
    for o, r, nxt, d, k in zip(b.obs[:, 0].tolist(), b.rewards.tolist(), b.next_obs[:, 0].tolist(),
                               b.discounts.tolist(), b.steps.tolist(), strict=True):
        t = int(o)
        end = 5 if t <= 5 else 9
        m = min(3, end - t + 1)
        assert k == m and nxt == t + m
        assert r == pytest.approx(sum(0.9**j * rewards[t + j] for j in range(m)), rel=1e-6)
        assert d == pytest.approx(0.0 if t + m - 1 == 9 else 0.9**m, rel=1e-6)
        seen.add(t)
    assert seen == set(range(10))


def test_nstep_stops_at_newest_step_and_resume_ends_the_episode():
    buf = NStepReplayBuffer(obs_dim=1, action_dim=1, capacity=5, seed=0)
    for t in range(7):  # ring of 5: steps 2..6 kept, newest 6, episode still running
        buf.add([t], [0.0], 1.0, [t + 1], False, False)
    b = buf.sample_nstep(256, n=3, gamma=1.0)
    for o, k in zip(b.obs[:, 0].tolist(), b.steps.tolist(), strict=True):
        assert k == min(3, 6 - int(o) + 1)  # never runs past the newest step into old data
    fresh = NStepReplayBuffer(obs_dim=1, action_dim=1, capacity=5, seed=0)
    fresh.load_state_dict(buf.state_dict())
    assert fresh.truncated[(fresh.pos - 1) % 5] == 1.0  # the loop starts a new episode after resume
    assert buf.truncated[(buf.pos - 1) % 5] == 0.0


def _frame(v: int, shape=(3, 4, 4)) -> np.ndarray:
    return np.full(shape, v, np.uint8)


def _episode_stacks(first: int, length: int, stack: int = 3):
    obs = np.concatenate([_frame(first)] * stack)
    out = []
    for t in range(length):
        nxt = np.concatenate([obs[3:], _frame(first + t + 1)])
        out.append((obs, nxt))
        obs = nxt
    return out


def test_frame_stack_buffer_rebuilds_the_stacks_it_was_given(tmp_path):
    buf = FrameStackReplayBuffer((3, 4, 4), stack=3, action_dim=2, capacity=64, seed=0)
    given = {}
    for first, length in ((0, 5), (100, 4)):
        for t, (o, n) in enumerate(_episode_stacks(first, length)):
            buf.add(o, [0.1, 0.2], float(first + t), n, False, t == length - 1)
            given[float(first + t)] = (o, n)
    assert len(buf) == 9 and buf.frames_stored == 9 + 2 * 3  # one frame a step + 3 per reset
    b = buf.sample_nstep(64, n=1, gamma=0.99)
    assert b.obs.shape == (64, 9, 4, 4) and b.obs.dtype == torch.uint8
    for o, r, n in zip(b.obs, b.rewards.tolist(), b.next_obs, strict=True):
        np.testing.assert_array_equal(o.numpy(), given[r][0])
        np.testing.assert_array_equal(n.numpy(), given[r][1])
    # checkpoint round trip (what --resume does)
    other = FrameStackReplayBuffer((3, 4, 4), stack=3, action_dim=2, capacity=64, seed=0)
    other.load_state_dict(buf.state_dict())
    torch.testing.assert_close(other.sample_nstep(8, 3).obs, buf.sample_nstep(8, 3).obs)
    with pytest.raises(ValueError):
        buf.add(np.zeros((3, 4, 4), np.uint8), [0, 0], 0.0, np.zeros((3, 4, 4), np.uint8), False, False)


def test_frame_stack_buffer_never_samples_overwritten_frames():
    buf = FrameStackReplayBuffer((3, 4, 4), stack=3, action_dim=1, capacity=8, seed=0, frame_capacity=12)
    for ep in range(6):  # 2-step episodes: 5 frames per 2 steps overflow a 12-slot frame ring
        for t, (o, n) in enumerate(_episode_stacks(10 * ep, 2)):
            buf.add(o, [0.0], float(10 * ep + t), n, False, t == 1)
    b = buf.sample_nstep(64, n=1)
    for o, r in zip(b.obs, b.rewards.tolist(), strict=True):
        ep, t = divmod(int(r), 10)
        np.testing.assert_array_equal(o.numpy(), _episode_stacks(10 * ep, 2)[t][0])


# ---------------------------------------------------------------- agent pieces


def test_clipped_noise_action_clips_noise_and_action():
    torch.manual_seed(0)
    mu = torch.zeros(4096, 2, requires_grad=True)
    a = clipped_noise_action(mu, torch.tensor([0.1, 5.0]), clip=0.3)
    assert a[:, 0].abs().max() <= 0.3 + 1e-6 and a[:, 1].abs().max() <= 0.3 + 1e-6
    assert a[:, 0].std().item() == pytest.approx(0.1, rel=0.1)
    a = clipped_noise_action(mu + 0.9, torch.tensor([5.0, 5.0]))
    assert a.abs().max() < 1.0
    a.sum().backward()  # straight-through clamp: d a / d mu = 1 everywhere
    assert torch.equal(mu.grad, torch.ones_like(mu))


def _agent(tmp_path: Path, algo: str, obs_dim: int = 5, action_dim: int = 3) -> DrMAgent:
    torch.manual_seed(0)
    space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
    return DrMAgent((obs_dim,), space, tiny(tmp_path, algo=algo), torch.device("cpu"))


def test_noise_std_ace_is_causal_drm_is_uniform(tmp_path):
    ace_drm, drm = _agent(tmp_path, "ace-drm"), _agent(tmp_path, "drm")
    for a in (ace_drm, drm):
        a.beta, a.steps = 0.3, 100
    base = awaken_std(0.3)
    torch.testing.assert_close(drm.noise_std(), torch.full((3,), base))
    torch.testing.assert_close(ace_drm.noise_std(), torch.full((3,), base))  # weights 1 before the first fit
    ace_drm.ace.set_weights(torch.tensor([2.0, 0.5, 0.5]))
    torch.testing.assert_close(ace_drm.noise_std(), causal_noise_std(base, torch.tensor([2.0, 0.5, 0.5]), max_std=1.0))
    assert ace_drm.noise_std()[0] > ace_drm.noise_std()[1]
    assert ace_drm.noise_std().mean().item() == pytest.approx(base, rel=1e-5)
    assert drm.ace.causal_tracker is None and ace_drm.ace.causal_tracker is not None
    assert ALGOS == ("ace-drm", "drm")


def test_critic_target_equals_hand_computation(tmp_path):
    agent = _agent(tmp_path, "ace-drm")
    agent.beta = 0.15
    buf = NStepReplayBuffer(5, 3, 100, seed=0)
    rng = np.random.default_rng(0)
    for t in range(30):
        buf.add(rng.normal(size=5), rng.uniform(-1, 1, 3), rng.normal(), rng.normal(size=5), t == 29, t == 14)
    batch = buf.sample_nstep(16, 3, 0.99)
    std = torch.tensor([0.2, 0.3, 0.4])
    torch.manual_seed(5)
    got = agent.critic_target_value(batch, batch.next_obs, std)
    torch.manual_seed(5)
    with torch.no_grad():
        mu = agent.actor(batch.next_obs)
        a = (mu + (torch.randn_like(mu) * std).clamp(-0.3, 0.3)).clamp(-1 + 1e-6, 1 - 1e-6)
        q = agent.critic_target(batch.next_obs, a)
        lam = 0.6 / (1 + math.exp(50 * (0.15 - 0.2)))
        v = agent.value(batch.next_obs)
        want = batch.rewards + batch.discounts * (lam * v + (1 - lam) * torch.minimum(q[0], q[1]))
    torch.testing.assert_close(got, want)
    assert agent.lambda_() == pytest.approx(lam) == pytest.approx(exploitation_lambda(0.15))


def test_beta_is_gradient_dormancy_for_ace_and_activation_ratio_for_drm(tmp_path):
    buf = NStepReplayBuffer(5, 3, 100, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        buf.add(rng.normal(size=5), rng.uniform(-1, 1, 3), rng.normal(), rng.normal(size=5), False, False)
    for algo in ("ace-drm", "drm"):
        agent = _agent(tmp_path, algo)
        agent.steps = 30
        actor_before = copy.deepcopy(agent.actor)
        rng_state = buf.rng.bit_generator.state
        agent.update(buf)
        if algo == "ace-drm":  # the actor's gradients are still there after update
            assert agent.beta == pytest.approx(gradient_dormancy(agent.actor, 0.025))
        else:  # DrM: activation dormant ratio of the actor on the batch, before its update
            buf.rng.bit_generator.state = rng_state
            obs = buf.sample_nstep(16).obs
            assert agent.beta == activation_dormant_ratio(actor_before, obs, 0.025)
        # the measurement drives the awaken schedule: beta < 0.2 after the random steps awakens it
        assert agent.schedule.awaken_step == (30 if agent.beta < 0.2 else None)


def test_update_metrics_are_tensors_and_a_call_without_update_returns_none(tmp_path):
    buf = NStepReplayBuffer(5, 3, 100, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        buf.add(rng.normal(size=5), rng.uniform(-1, 1, 3), rng.normal(), rng.normal(size=5), False, False)
    agent = _agent(tmp_path, "ace-drm")
    agent.steps = 30
    metrics = agent.update(buf)  # update_every = 2: steps 30 updates
    for key in ("critic_loss", "actor_loss", "value_loss", "q_mean", "target_mean", "noise_std"):
        assert isinstance(metrics[key], torch.Tensor) and metrics[key].dim() == 0, key  # no host sync per update
        assert not metrics[key].requires_grad, key
    assert metrics["dormancy"] == agent.beta == agent.ace.dormancy
    assert agent.updates == 1 and agent.ace.updates == 1
    agent.steps = 31
    assert agent.update(buf) == {}  # no update, no metrics (not the previous update's again)
    assert agent.updates == 1
    agent.close()


def test_pixel_observe_feeds_the_trunk_features_of_the_observed_frame(tmp_path):
    torch.manual_seed(0)
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    agent = DrMAgent((9, 16, 16), space, tiny(tmp_path, algo="ace-drm"), torch.device("cpu"))
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (9, 16, 16), dtype=np.uint8) for _ in range(3)]
    agent.act(frames[0])  # acting on one frame stack, observing another: the features are the observed one's
    agent.observe(frames[1], np.array([0.5, -0.5]), 1.0, frames[2], False, False, {})
    agent.observe(frames[2], np.array([0.1, 0.2]), 0.0, frames[0], False, False, {})  # random steps: no act()
    obs, actions, rewards = agent.ace.causal_tracker.buffer()
    with torch.no_grad():
        for row, frame in zip(obs, frames[1:], strict=True):
            want = agent.actor.trunk(agent.encoder(torch.as_tensor(frame).unsqueeze(0)))[0].numpy()
            np.testing.assert_allclose(row, want, rtol=1e-6)
    assert obs.shape == (2, 8) and rewards.tolist() == [1.0, 0.0] and actions[0].tolist() == [0.5, -0.5]
    agent.close()


def test_perturbation_uses_beta_and_blends_linear_layers_only(tmp_path):
    agent = _agent(tmp_path, "ace-drm")
    agent.beta = 0.1
    before = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    eta = agent.perturb()
    assert eta == pytest.approx(1 - perturb_factor(0.1))  # alpha = clip(1 - 2 * 0.1, 0.2, 0.9) = 0.8
    after = agent.actor.state_dict()
    assert not torch.equal(after["trunk.0.weight"], before["trunk.0.weight"])
    assert torch.equal(after["trunk.1.weight"], before["trunk.1.weight"])  # LayerNorm kept, as in DrM
    assert agent.perturbations == 1 and agent.last_perturb == agent.steps


def test_bad_input_is_refused(tmp_path):
    with pytest.raises(ValueError, match="normalize_actions"):
        DrMAgent((5,), gym.spaces.Box(-2.0, 2.0, (3,), np.float32), tiny(tmp_path), torch.device("cpu"))
    with pytest.raises(TypeError):
        DrMAgent((5,), gym.spaces.Discrete(3), tiny(tmp_path), torch.device("cpu"))
    with pytest.raises(SystemExit):
        main(["--algo", "sac"])


# ---------------------------------------------------------------- runs


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ace-drm", "drm"])
def test_state_run_has_finite_losses_and_causal_weights(tmp_path, algo):
    summary = train(tiny(tmp_path, algo=algo))
    agent = summary["agent"]
    rows = read_csv(Path(summary["out"]) / "train.csv")
    assert len(rows) >= 2
    for key in ("critic_loss", "actor_loss", "value_loss", "dormancy", "lambda", "noise_std"):
        assert all(math.isfinite(float(r[key])) for r in rows), key
    assert agent.updates == (64 - 24) // 2  # one update every 2 agent steps after the random steps
    assert agent.perturbations == 1  # at 40 agent steps
    if algo == "ace-drm":
        assert [h.step for h in agent.ace.causal_tracker.history] == [64]  # walker: 6 actions on the 24-dim state
        assert not torch.allclose(agent.ace.weights, torch.ones(6))
        assert agent.ace.weights.sum().item() == pytest.approx(6.0, rel=1e-5)
    else:
        assert agent.ace.causal_tracker is None and torch.equal(agent.ace.weights, torch.ones(6))


@pytest.mark.slow
def test_resume_from_checkpoint_continues(tmp_path):
    # stopped at an episode boundary (20-step episodes): the resumed run can then equal an unstopped one
    first = train(tiny(tmp_path, total_steps=60, checkpoint_every=30))
    saved = load_checkpoint(Path(first["out"]) / "checkpoint.pt")
    assert saved["step"] == 60 and saved["buffer"]["size"] == 60
    # the awaken schedule woke up after the random steps (beta < 0.2): the comparisons below are not trivial
    assert saved["agent"]["schedule"] == {"awaken_step": 26}
    restored = DrMAgent((24,), gym.spaces.Box(-1.0, 1.0, (6,), np.float32), tiny(tmp_path), torch.device("cpu"))
    restored.load_state_dict(saved["agent"])
    assert restored.schedule.state_dict() == saved["agent"]["schedule"] and restored.beta == saved["agent"]["beta"]
    assert restored.ace.state_dict()["updates"] == saved["agent"]["ace"]["updates"] == 18
    restored.close()

    resumed = train(tiny(tmp_path, total_steps=96, resume=True, checkpoint_every=30))
    agent = resumed["agent"]
    assert resumed["step"] == 96
    assert agent.steps == 96 and agent.updates == saved["agent"]["updates"] + 18
    assert agent.ace.causal_tracker.steps == 96
    # the whole schedule state (and beta, the networks) equal those of a run that was never stopped
    straight = train(tiny(tmp_path / "straight", total_steps=96, checkpoint_every=30))["agent"]
    assert agent.schedule.state_dict() == straight.schedule.state_dict() == {"awaken_step": 26}
    assert agent.beta == straight.beta and agent.ace.updates == straight.ace.updates == 36
    for a, b in zip(agent.actor.parameters(), straight.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(agent.ace.weights, straight.ace.weights)
    final = load_checkpoint(Path(resumed["out"]) / "checkpoint.pt")
    assert final["buffer"]["size"] == 96 and final["agent"]["perturbations"] == 2  # at 40 and 80


_PIXEL_RUN = """
import json, math, sys
from integrations.drm_ace import DrMConfig, train
from integrations.common.runlog import read_csv
out = {}
for algo in ("ace-drm", "drm"):
    cfg = DrMConfig(env="dmc/walker-walk", obs="pixels", algo=algo, total_steps=40, learning_starts=24, hidden=32,
                    feature_dim=8, batch_size=8, image_size=32, buffer_size=500, causal_sample_size=40,
                    causal_interval=40, eval_every=1000, eval_episodes=1, checkpoint_every=48, log_every=8,
                    max_episode_steps=8, out=sys.argv[1] + "/" + algo, progress=False, device="cpu")
    s = train(cfg)
    rows = read_csv(s["out"] + "/train.csv")
    a = s["agent"]
    out[algo] = {"losses": [[float(r[k]) for k in ("critic_loss", "actor_loss", "value_loss")] for r in rows],
                 "updates": a.updates, "fits": [h.step for h in a.ace.history["fits"]],
                 "weights": a.ace.weights.tolist(), "repr_dim": a.encoder.repr_dim}
print("RESULT" + json.dumps(out))
"""


@pytest.mark.slow
def test_pixel_run_of_both_variants_in_a_fresh_process(tmp_path):
    """Pixels need MUJOCO_GL before dm_control's first import: run in a subprocess so the
    other tests of this pytest process (state DMC envs) cannot have chosen a backend."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("MUJOCO_GL", None)  # configure_rendering picks osmesa on a CPU, egl with CUDA
    proc = subprocess.run([sys.executable, "-c", _PIXEL_RUN, str(tmp_path)], capture_output=True, text=True,
                          env=env, timeout=500, cwd=ROOT)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    assert proc.returncode == 0 and line, proc.stderr[-3000:]
    res = json.loads(line[0][len("RESULT"):])
    for algo in ("ace-drm", "drm"):
        r = res[algo]
        assert r["updates"] == 8 and r["repr_dim"] == 32 * 9 * 9  # 32x32 frames -> 9x9x32 conv output
        assert len(r["losses"]) >= 2 and all(math.isfinite(x) for row in r["losses"] for x in row)
    assert res["ace-drm"]["fits"] == [40]  # causal weights fitted on the 8 encoder features
    assert abs(sum(res["ace-drm"]["weights"]) - 6.0) < 1e-4


def test_a_log_step_without_an_update_still_logs_the_last_update(tmp_path):
    """DrM updates every 2nd step and returns {} between: an odd log_every still logs every row."""
    train(tiny(tmp_path, algo="drm", log_every=15))
    rows = read_csv(tmp_path / "run" / "train.csv")
    assert [int(r["step"]) for r in rows] == [30, 45, 60, 64]  # and the last, partial interval (64 steps)
    assert all(math.isfinite(float(r["critic_loss"])) for r in rows)


def test_flatten_frame_stack_refuses_what_is_not_stacked_frames():
    from integrations.common.pixels import FlattenFrameStack

    with pytest.raises(TypeError, match=r"stacked frames.*\(stack, C, H, W\)"):
        FlattenFrameStack(gym.make("Pendulum-v1"))
