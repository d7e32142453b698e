"""ACE for stable-baselines3 (ace_plug/sb3/): equivalence with SB3's SAC, the
weighted losses by hand, D_c fed from VecEnvs, the soft reset, logging, save/load."""

from __future__ import annotations

import copy
import math
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

from ace_plug import causal_log_prob, gradient_dormancy
from ace_plug.dormancy import fresh_init
from ace_plug.sb3 import ACESAC, ACEActor
from tests.sb3_helpers import params, synthetic

TINY = dict(learning_starts=50, batch_size=32, policy_kwargs={"net_arch": [32, 32]}, device="cpu")


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py



# -- (1) equivalence with SB3's SAC ----------------------------------------------------
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "synthetic"])
def test_plugins_off_is_sb3_sac_bit_for_bit(env_id: str) -> None:
    make = (lambda: "Pendulum-v1") if env_id == "Pendulum-v1" else synthetic
    ref = SAC("MlpPolicy", make(), seed=3, **TINY).learn(150)
    ace = ACESAC("MlpPolicy", make(), seed=3, causal=False, reset=False, **TINY).learn(150)
    assert ref._n_updates == ace._n_updates == 100
    assert ace.causal_tracker is None and ace.ace_reset is None
    for a, b in zip(params(ref), params(ace), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(ref.log_ent_coef, ace.log_ent_coef)


def test_uniform_causal_weights_match_sb3_sac_to_rounding() -> None:
    """causal=True with w = 1 (no fit yet) runs the weighted code path: same SAC up to float rounding."""
    ref = SAC("MlpPolicy", synthetic(), seed=5, **TINY).learn(150)
    ace = ACESAC("MlpPolicy", synthetic(), seed=5, reset=False, causal_sample_size=1_000,
                 causal_interval=1_000, **TINY).learn(150)
    assert ace.causal_tracker is not None and ace.causal_tracker.history == []
    assert ace.actor.causal_weights.tolist() == [1.0, 1.0, 1.0]
    assert ace._n_updates == 100
    for a, b in zip(params(ref), params(ace), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ref.log_ent_coef, ace.log_ent_coef, rtol=1e-5, atol=1e-6)


def test_per_dim_terms_sum_to_sb3_log_prob() -> None:
    model = ACESAC("MlpPolicy", synthetic(), seed=0, **TINY)
    obs = torch.randn(64, 4, dtype=torch.float64).float()
    torch.manual_seed(1)
    actions, per_dim = model.actor.per_dim_log_prob(obs)
    torch.manual_seed(1)
    ref_actions, ref_logp = Actor_action_log_prob(model.actor, obs)
    assert per_dim.shape == (64, 3)
    torch.testing.assert_close(actions, ref_actions, rtol=0, atol=0)
    torch.testing.assert_close(per_dim.sum(1), ref_logp, rtol=1e-5, atol=1e-5)


def Actor_action_log_prob(actor: ACEActor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """SB3's unweighted ``Actor.action_log_prob`` on the same network."""
    from stable_baselines3.sac.policies import Actor

    return Actor.action_log_prob(actor, obs)


# -- (2) the weights enter the three losses: a hand computation on a fixed batch ----------
def _hand_losses(model: SAC, weights: torch.Tensor, np_seed: int, torch_seed: int, batch: int):
    """SB3's SAC losses written out from scratch (Haarnoja et al. 2018) with weighted log-probs."""
    actor = copy.deepcopy(model.actor)
    critic, target = copy.deepcopy(model.critic), copy.deepcopy(model.critic_target)
    np.random.seed(np_seed)
    data = model.replay_buffer.sample(batch)
    torch.manual_seed(torch_seed)
    eps_pi = torch.empty(batch, 3).normal_()
    eps_next = torch.empty(batch, 3).normal_()

    def logp(obs: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = actor.latent_pi(actor.extract_features(obs, actor.features_extractor))
        mu, log_std = actor.mu(h), actor.log_std(h).clamp(-20, 2)
        u = mu + log_std.exp() * eps
        a = torch.tanh(u)
        per_dim = -0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi) - torch.log(1 - a**2 + 1e-6)
        return a, (per_dim * weights).sum(1)

    log_alpha = model.log_ent_coef.detach().clone()
    alpha = log_alpha.exp()
    with torch.no_grad():
        a_pi, lp_pi = logp(data.observations, eps_pi)
        a_next, lp_next = logp(data.next_observations, eps_next)
        q_next = torch.min(*target(data.next_observations, a_next)) - alpha * lp_next.unsqueeze(1)
        y = data.rewards + (1 - data.dones) * model.gamma * q_next
        q1, q2 = critic(data.observations, data.actions)
        critic_loss = 0.5 * (((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean())
    alpha_loss = -(log_alpha * (lp_pi + model.target_entropy)).mean()
    return critic_loss.item(), alpha_loss.item(), a_pi, lp_pi, alpha


def _train_once(model: SAC, np_seed: int, torch_seed: int, batch: int) -> dict[str, float]:
    np.random.seed(np_seed)
    torch.manual_seed(torch_seed)
    model.train(gradient_steps=1, batch_size=batch)
    return dict(model.logger.name_to_value)


def test_weighted_losses_equal_hand_computation_and_differ_from_sb3(tmp_path: Path) -> None:
    kw = dict(TINY, learning_starts=10_000, ent_coef="auto_0.5")  # only collect: networks stay at init
    ace = ACESAC("MlpPolicy", synthetic(), seed=1, reset=False, **kw).learn(200)
    ref = SAC("MlpPolicy", synthetic(), seed=1, **kw).learn(200)
    ref.policy.load_state_dict({k: v for k, v in ace.policy.state_dict().items() if k != "actor.causal_weights"})
    w = torch.tensor([2.0, 0.7, 0.3])
    ace.actor.causal_weights.copy_(w)
    for m in (ace, ref):
        m.set_logger(configure(str(tmp_path / type(m).__name__), ["csv"]))

    hand_w = _hand_losses(ace, w, 11, 12, 64)
    hand_1 = _hand_losses(ace, torch.ones(3), 11, 12, 64)
    got_ace = _train_once(ace, 11, 12, 64)
    got_ref = _train_once(ref, 11, 12, 64)
    for (crit, alpha_loss, _a_pi, _lp_pi, _alpha), got in ((hand_w, got_ace), (hand_1, got_ref)):
        assert got["train/critic_loss"] == pytest.approx(crit, rel=1e-5)
        assert got["train/ent_coef_loss"] == pytest.approx(alpha_loss, rel=1e-5, abs=1e-7)
    # actor loss = mean(alpha * logp_w - min Q(s, a_pi)), with the critic after its update (SB3's order)
    np.random.seed(11)
    data = ace.replay_buffer.sample(64)
    for (_crit, _alpha_loss, a_pi, lp_pi, alpha), model, got in ((hand_w, ace, got_ace), (hand_1, ref, got_ref)):
        with torch.no_grad():
            q_pi = torch.min(*model.critic(data.observations, a_pi)).squeeze(1)
        actor_loss = (alpha * lp_pi - q_pi).mean().item()
        assert got["train/actor_loss"] == pytest.approx(actor_loss, rel=1e-5)
    # far beyond float rounding (1e-6): the weights change all three losses
    assert abs(got_ace["train/actor_loss"] - got_ref["train/actor_loss"]) > 1e-2
    assert abs(got_ace["train/ent_coef_loss"] - got_ref["train/ent_coef_loss"]) > 1e-2
    assert got_ace["train/critic_loss"] != pytest.approx(got_ref["train/critic_loss"], rel=1e-4)


# -- causal weights from every collected transition --------------------------------------
def test_weights_fitted_on_multi_dim_env_enter_the_log_prob(tmp_path: Path) -> None:
    """SyntheticCausalEnv: true effects b = [2, 0.5, 0]; the refit weights follow them."""
    model = ACESAC("MlpPolicy", synthetic(), seed=0, reset=False, causal_sample_size=300,
                   causal_interval=300, **dict(TINY, learning_starts=400))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600, log_interval=1)
    tracker = model.causal_tracker
    assert [h.step for h in tracker.history] == [300, 600]
    w = model.actor.causal_weights
    assert torch.equal(w, torch.as_tensor(tracker.weights))
    assert w.sum().item() == pytest.approx(3.0, rel=1e-5)
    assert w.argsort(descending=True).tolist() == [0, 1, 2] and w[0] > 1.5 * w[2]
    np.testing.assert_allclose(tracker.effects, [2.0, 0.5, 0.0], atol=0.15)
    obs = torch.randn(16, 4)
    torch.manual_seed(3)
    _, logp = model.actor.action_log_prob(obs)
    torch.manual_seed(3)
    _, per_dim = model.actor.per_dim_log_prob(obs)
    torch.testing.assert_close(logp, causal_log_prob(per_dim, w))
    assert not torch.allclose(logp, per_dim.sum(1), rtol=1e-3)
    import csv
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    logged = [float(r["ace/causal_weight_0"]) for r in rows if r.get("ace/causal_weight_0")]
    assert logged[0] == 1.0 and logged[-1] == pytest.approx(w[0].item(), rel=1e-6)


def test_n_envs_2_feeds_every_transition_with_the_pre_step_obs() -> None:
    """Both envs' transitions, in order, with s_t before the step even across auto-resets."""
    venv = make_vec_env(lambda: synthetic(episode_length=7), n_envs=2, seed=4)
    model = ACESAC("MlpPolicy", venv, seed=4, reset=False, causal_sample_size=1_000, causal_interval=1_000,
                   **dict(TINY, learning_starts=30))
    model.learn(80)  # 40 vector steps: 5+ episodes per env, auto-resets at 7, 14, ...
    obs, act, rew = model.causal_tracker.buffer()
    assert model.causal_tracker.steps == len(rew) == 80
    rb = model.replay_buffer
    n = rb.pos
    np.testing.assert_allclose(obs, rb.observations[:n].reshape(2 * n, 4))
    np.testing.assert_allclose(act, model.policy.unscale_action(rb.actions[:n].reshape(2 * n, 3)), atol=1e-6)
    np.testing.assert_allclose(rew, rb.rewards[:n].reshape(2 * n), rtol=1e-6)
    # the reward model r = c.s_t + b.a_t + U(-0.5, 0.5) holds for every row: s_t is the pre-step obs
    env = synthetic()
    residual = rew - obs @ env.state_effects - act @ env.action_effects
    assert np.abs(residual).max() <= env.reward_noise + 1e-5
    # at an auto-reset the next row starts the new episode, not the terminal observation
    nxt = rb.next_observations[:n].reshape(2 * n, 4)
    ends = np.flatnonzero(rb.timeouts[:n].reshape(2 * n))
    assert len(ends) >= 8
    for i in ends[ends + 2 < 2 * n]:
        assert not np.allclose(obs[i + 2], nxt[i])  # rows interleave the 2 envs
    cont = np.setdiff1d(np.arange(2 * n - 2), ends)
    np.testing.assert_allclose(obs[cont + 2], nxt[cont])


def test_vecnormalize_feeds_raw_observations_and_rewards() -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env(lambda: synthetic(episode_length=9), n_envs=2, seed=6))
    model = ACESAC("MlpPolicy", venv, seed=6, causal_sample_size=500, causal_interval=500,
                   **dict(TINY, learning_starts=1_000))
    model.learn(60)
    obs, act, rew = model.causal_tracker.buffer()
    env = synthetic()
    residual = rew - obs @ env.state_effects - act @ env.action_effects
    assert len(rew) == 60 and np.abs(residual).max() <= env.reward_noise + 1e-5
    assert np.abs(obs).max() < 2.0  # raw states of this env; normalised ones would reach several std


def test_tensorboard_gets_the_causal_weights(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = ACESAC("MlpPolicy", synthetic(episode_length=20), seed=0, causal_sample_size=100, causal_interval=100,
                   tensorboard_log=str(tmp_path), **dict(TINY, learning_starts=1_000))
    model.learn(200, log_interval=1)
    (run,) = tmp_path.iterdir()
    assert run.name == "ACESAC_1"
    events = EventAccumulator(str(run))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert {"ace/causal_weight_0", "ace/causal_weight_2", "ace/causal/fits"} <= set(tags)
    last = events.Scalars("ace/causal_weight_0")[-1].value
    assert last == pytest.approx(model.actor.causal_weights[0].item(), rel=1e-6) and last != 1.0


# -- the dormancy-guided soft reset ------------------------------------------------------
def test_soft_reset_blends_actor_critic_and_target_toward_fresh_init(tmp_path: Path) -> None:
    """Reset at update 20 (the last): ACE's nets are (1 - eta) * SAC's + eta * phi (Eq. 4)."""
    kw = dict(TINY, learning_starts=50, seed=2)
    base = ACESAC("MlpPolicy", synthetic(), reset=False, causal=False, **kw).learn(70)
    ace = ACESAC("MlpPolicy", synthetic(), causal=False, reset_interval=20, reset_start=20,
                 dormancy_tau=0.3, eta_min=0.1, **kw)
    ace.set_logger(configure(str(tmp_path), ["csv"]))
    ace.learn(70)
    assert ace._n_updates == 20
    (event,) = ace.ace_reset.history
    assert event.update == 20 and event.reset and 0.1 <= event.eta <= 0.8
    # measured on the actor's gradients of that update (still in .grad after train())
    assert event.dormancy == pytest.approx(gradient_dormancy(ace.actor, 0.3))
    assert event.eta == pytest.approx(min(max(event.dormancy, 0.1), 0.8))
    g = torch.Generator().manual_seed(2)  # the schedule's generator: seed of the actor's phi, then the critic's
    phi_actor, phi_critic = fresh_init(base.actor, generator=g), fresh_init(base.critic, generator=g)
    eta, tau = event.eta, ace.tau
    for p, q, f in zip(ace.actor.parameters(), base.actor.parameters(), phi_actor.parameters(), strict=True):
        torch.testing.assert_close(p, (1 - eta) * q + eta * f)
    for p, q, f in zip(ace.critic.parameters(), base.critic.parameters(), phi_critic.parameters(), strict=True):
        torch.testing.assert_close(p, (1 - eta) * q + eta * f)
    # target: blended toward the critic's phi, then SB3's polyak update of that update
    for pt, qt, qc, f, pc in zip(ace.critic_target.parameters(), base.critic_target.parameters(),
                                 base.critic.parameters(), phi_critic.parameters(), ace.critic.parameters(),
                                 strict=True):
        before = (qt - tau * qc) / (1 - tau)
        torch.testing.assert_close(pt, (1 - tau) * ((1 - eta) * before + eta * f) + tau * pc, rtol=1e-4, atol=1e-5)
    assert len(ace.actor.optimizer.state) == 0 and len(ace.critic.optimizer.state) == 0  # Adam moments cleared
    ace.dump_logs()
    import csv
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert float(rows[-1]["ace/reset/eta"]) == pytest.approx(eta)
    assert float(rows[-1]["ace/dormancy"]) == pytest.approx(event.dormancy)


def test_dormancy_logged_without_reset() -> None:
    model = ACESAC("MlpPolicy", "Pendulum-v1", seed=0, reset=False, dormancy_log_every=10, **TINY).learn(80)
    assert model.ace_reset is None and model.ace.updates == 30
    # measured at update 30, the last one: its gradients are still in .grad
    assert model.last_dormancy == gradient_dormancy(model.actor, 0.025)
    assert model.logger.name_to_value["ace/dormancy"] == model.last_dormancy


# -- save / load -------------------------------------------------------------------------
@pytest.mark.slow
def test_save_load_keeps_weights_tracker_and_reset_schedule(tmp_path: Path) -> None:
    model = ACESAC("MlpPolicy", synthetic(), seed=0, causal_sample_size=200, causal_interval=200,
                   causal_options={"background": True}, reset_interval=40, reset_start=40, **TINY)
    model.learn(250)  # background fits in a worker process: the worker must not be pickled
    model.ace.wait(60)  # a fit still pending in the worker lands in ACE's weights
    assert torch.equal(model.ace.weights, torch.as_tensor(model.causal_tracker.weights))
    assert model.causal_tracker.history and model.causal_tracker.diagnostics["worker_pid"] is not None
    model._apply_causal_weights()
    model.save(tmp_path / "ace.zip")
    loaded = ACESAC.load(tmp_path / "ace.zip", env=synthetic(), device="cpu")
    try:
        assert loaded.causal and loaded.reset and loaded.causal_interval == 200
        assert torch.equal(loaded.actor.causal_weights, model.actor.causal_weights)
        assert not torch.equal(loaded.actor.causal_weights, torch.ones(3))
        a, b = model.causal_tracker.state_dict(), loaded.causal_tracker.state_dict()
        for key in ("obs", "actions", "rewards", "weights", "effects"):
            np.testing.assert_array_equal(a[key], b[key])
        assert a["steps"] == b["steps"] == 250 and a["history"] == b["history"]
        ra, rb = model.ace_reset.state_dict(), loaded.ace_reset.state_dict()
        assert ra["updates"] == rb["updates"] == 200 and ra["history"] == rb["history"] and len(ra["history"]) == 5
        assert torch.equal(ra["generator"], rb["generator"])
        for p, q in zip(params(model), params(loaded), strict=True):
            assert torch.equal(p, q)
        # the hook is re-registered on the loaded optimizer: training goes on with the schedule
        loaded.learn(40, reset_num_timesteps=False)
        assert loaded.ace_reset.updates == 240 and len(loaded.ace_reset.history) == 6
        assert loaded.causal_tracker.steps == 290
    finally:
        model.close()
        loaded.close()
    assert model.causal_tracker.diagnostics["worker_pid"] is None


def test_ace_state_saved_before_the_ace_object_still_loads() -> None:
    kw = dict(causal_sample_size=64, causal_interval=64, reset_interval=20, reset_start=20,
              causal_method="reward-ols", **TINY)
    src = ACESAC("MlpPolicy", synthetic(), seed=0, **kw).learn(90)
    assert len(src.causal_tracker.history) == 1 and not torch.equal(src.ace.weights, torch.ones(3))
    # the layout of ACESAC's saved ACE state before issue 11: tracker and schedule at the top
    old = {"causal": src.causal_tracker.state_dict(), "reset": src.ace_reset.state_dict(),
           "updates": src.ace.updates, "last_dormancy": src.last_dormancy}
    dst = ACESAC("MlpPolicy", synthetic(), seed=1, **kw)
    dst._load_ace_state(old)
    assert torch.equal(dst.ace.weights, src.ace.weights) and torch.equal(dst.actor.causal_weights, src.ace.weights)
    assert dst.ace.updates == src.ace.updates == 40 and dst.last_dormancy == src.last_dormancy
    assert dst.ace_reset.state_dict()["history"] == src.ace_reset.state_dict()["history"]
    new = ACESAC("MlpPolicy", synthetic(), seed=2, **kw)
    new._load_ace_state(src._ace_state())  # today's layout: the ACE object's state dict
    assert torch.equal(new.actor.causal_weights, src.ace.weights) and new.ace.updates == 40
    for model in (src, dst, new):
        model.close()


# -- bad input -----------------------------------------------------------------------------
def test_use_sde_and_plain_policies_are_refused() -> None:
    with pytest.raises(ValueError, match="use_sde"):
        ACESAC("MlpPolicy", "Pendulum-v1", use_sde=True)
    from stable_baselines3.sac.policies import SACPolicy

    with pytest.raises(TypeError, match="ACEActor"):
        ACESAC(SACPolicy, "Pendulum-v1")
    with pytest.raises(AssertionError, match="Box"):
        ACESAC("MlpPolicy", "CartPole-v1")
    with pytest.raises(ValueError, match="dormancy_log_every"):
        ACESAC("MlpPolicy", "Pendulum-v1", dormancy_log_every=-1)


# -- (3) it trains like SB3's SAC ----------------------------------------------------------
def _pendulum_return(model: SAC) -> float:
    """Mean return of 5 deterministic episodes on a separately seeded Pendulum."""
    mean, _ = evaluate_policy(model, make_vec_env("Pendulum-v1", n_envs=1, seed=123), n_eval_episodes=5,
                              deterministic=True)
    return float(mean)


@pytest.mark.slow
def test_pendulum_acesac_reaches_what_sac_reaches() -> None:
    """Same seed, same 5,000 steps: ACESAC, with its causal refits and a soft reset (Pendulum has
    1 action dim: w = 1), gets past -400 (random: about -1,400; solved: about -150), as SB3's SAC
    does with these settings and seed.

    SB3's SAC is trained only when ACESAC misses, to say in the failure whether the budget or
    ACESAC is at fault: its passing the bar tests SB3, not this package, and it was half the
    test's time. Measured with these settings (5 deterministic episodes every 500 steps):
    ACESAC returns SAC's numbers until its reset at step 3,500 (w = 1 keeps the updates SAC's),
    about -1,000 at 2,500 for seeds 0-2; after the reset seeds 0, 1, 2 return -265, -443, -404
    at 4,000, -211, -370, -212 at 4,500, and -155, -152, -155 at 5,000 (-154, -150, -153 at
    5,500, the former budget). The bar -400 leaves about 245 of margin at 5,000, more than the
    largest drop measured between two evaluations 500 steps apart once learning took off (187,
    seed 2 from 3,500 to 4,000, the reset's dip); 4,500 steps would leave 30."""
    kw = dict(learning_rate=1e-3, learning_starts=500, batch_size=64, policy_kwargs={"net_arch": [64, 64]},
              device="cpu", seed=0)
    budget, target = 5_000, -400.0
    ace = ACESAC("MlpPolicy", "Pendulum-v1", causal_sample_size=1_000, causal_interval=1_000,
                 reset_interval=3_000, reset_start=3_000, **kw).learn(budget)
    assert len(ace.ace_reset.history) == 1 and len(ace.causal_tracker.history) == 5
    got = _pendulum_return(ace)
    print(f"Pendulum-v1 after {budget} steps: ACESAC {got:.1f}")
    if got <= target:
        sac = _pendulum_return(SAC("MlpPolicy", "Pendulum-v1", **kw).learn(budget))
        pytest.fail(f"ACESAC returns {got:.1f} <= {target} after {budget} steps; SB3's SAC with the same "
                    f"settings and seed returns {sac:.1f} ({'so does SAC: the budget' if sac <= target else 'ACESAC'} "
                    "is at fault)")


# -- issue 17: fine-tune a plain SB3 SAC checkpoint; gSDE with ACE off -----------------------
def _plain_sac_checkpoint(tmp_path: Path) -> tuple[SAC, Path]:
    sac = SAC("MlpPolicy", synthetic(), seed=4, **TINY).learn(120)
    path = tmp_path / "sac.zip"
    sac.save(path)
    return sac, path


@pytest.mark.parametrize(("zero_based", "first"), [(False, 30), (True, 31)])
def test_load_warning_names_the_schedules_first_reset(tmp_path: Path, zero_based: bool, first: int) -> None:
    """The first reset the warning names is the schedule's own (DormancyGuidedReset.first_due),
    the authors' 0-based count included: a reset at 0-based update 30 is 1-based update 31."""
    _, path = _plain_sac_checkpoint(tmp_path)
    with pytest.warns(UserWarning, match=rf"first reset at update {first}\)") as caught:
        ace = ACESAC.load(path, env=synthetic(), device="cpu", causal_sample_size=50, causal_interval=50,
                          reset_interval=30, reset_start=30, reset_zero_based=zero_based)
    try:
        assert ace.ace.ace_reset is not None and ace.ace.ace_reset.first_due() == first
        assert sum("no ACE state" in str(w.message) for w in caught) == 1
    finally:
        ace.ace.close()


def test_load_of_a_plain_sac_checkpoint_starts_ace_fresh(tmp_path: Path) -> None:
    sac, path = _plain_sac_checkpoint(tmp_path)
    with pytest.warns(UserWarning, match="no ACE state.*starts fresh"):
        ace = ACESAC.load(path, env=synthetic(), device="cpu", causal_sample_size=50, causal_interval=50,
                          reset_interval=30, reset_start=30)
    try:
        assert isinstance(ace.actor, ACEActor) and type(ace.policy).__name__ == "ACEMlpPolicy"
        for a, b in zip(params(sac), params(ace), strict=True):  # networks, incl. the target, as trained
            assert torch.equal(a, b)
        assert torch.equal(sac.log_ent_coef, ace.log_ent_coef)
        sac_state, ace_state = sac.actor.optimizer.state_dict()["state"], ace.actor.optimizer.state_dict()["state"]
        assert sac_state.keys() == ace_state.keys() and len(sac_state) > 0
        for k in sac_state:
            assert torch.equal(sac_state[k]["exp_avg"], ace_state[k]["exp_avg"])
        assert ace.num_timesteps == 120 and ace._n_updates == sac._n_updates == 70
        # ACE state is fresh: w = 1, empty D_c, schedule at 0 with the options given to load
        assert ace.actor.causal_weights.tolist() == [1.0, 1.0, 1.0]
        assert ace.causal_tracker.steps == 0 and ace.ace_reset.updates == 0 and ace.ace_reset.interval == 30
        ace.learn(60, reset_num_timesteps=False)  # fine-tuning with ACE: fits and a reset happen
        assert ace.causal_tracker.steps == 60 and len(ace.causal_tracker.history) == 1
        assert ace.ace_reset.updates == 60 and [e.update for e in ace.ace_reset.history] == [30, 60]
        assert not torch.equal(ace.actor.causal_weights, torch.ones(3))
        # saved again, it is an ACE checkpoint: no warning, the ACE state comes back
        ace.save(tmp_path / "ace.zip")
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")
            again = ACESAC.load(tmp_path / "ace.zip", env=synthetic(), device="cpu")
        assert again.ace_reset.updates == 60 and again.causal_tracker.steps == 60
        assert torch.equal(again.actor.causal_weights, ace.actor.causal_weights)
    finally:
        ace.close()


def test_plain_sac_fine_tuned_with_ace_off_equals_sac_fine_tuned(tmp_path: Path) -> None:
    _, path = _plain_sac_checkpoint(tmp_path)
    ref = SAC.load(path, env=synthetic(), device="cpu")
    with pytest.warns(UserWarning, match="no ACE state"):
        ace = ACESAC.load(path, env=synthetic(), device="cpu", causal=False, reset=False)
    assert ace.causal_tracker is None and ace.ace_reset is None
    for model in (ref, ace):
        model.set_random_seed(9)
        model.learn(60, reset_num_timesteps=False)
    assert ref._n_updates == ace._n_updates == 130
    for a, b in zip(params(ref), params(ace), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(ref.log_ent_coef, ace.log_ent_coef)


def test_set_parameters_accepts_a_plain_sac_zip(tmp_path: Path) -> None:
    sac, path = _plain_sac_checkpoint(tmp_path)
    ace = ACESAC("MlpPolicy", synthetic(), seed=0, **TINY)
    ace.set_parameters(str(path), device="cpu")
    for a, b in zip(params(sac), params(ace), strict=True):
        assert torch.equal(a, b)
    assert ace.actor.causal_weights.tolist() == [1.0, 1.0, 1.0]
    ace.close()


def test_use_sde_with_ace_off_is_sb3_sac_with_gsde_bit_for_bit() -> None:
    kw = dict(TINY, use_sde=True, seed=3)
    ref = SAC("MlpPolicy", synthetic(), **kw).learn(100)
    ace = ACESAC("MlpPolicy", synthetic(), causal=False, reset=False, **kw).learn(100)
    assert ace.actor.use_sde and not ace.actor.causal
    assert ref._n_updates == ace._n_updates == 50
    for a, b in zip(params(ref), params(ace), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(ref.log_ent_coef, ace.log_ent_coef)
    with pytest.raises(ValueError, match="use_sde"):
        ace.actor.causal = True
    with pytest.raises(ValueError, match="gSDE"):
        ace.actor.per_dim_log_prob(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="causal=False, reset=False"):
        ACESAC("MlpPolicy", synthetic(), use_sde=True, **TINY)
    with pytest.raises(ValueError, match="reset=True"):
        ACESAC("MlpPolicy", synthetic(), use_sde=True, causal=False, **TINY)


# -- where it lives: ace_plug.sb3, optional; integrations.sb3_ace its former name ---------------
def test_the_former_module_gives_the_same_objects() -> None:
    import ace_plug.sb3 as sb3
    import integrations.sb3_ace as former

    assert former.__all__ == sb3.__all__
    for name in [*sb3.__all__, "ACETQCMlpPolicy", "ACECrossQActor", "ace_settings"]:
        assert getattr(former, name) is getattr(sb3, name), name
    # a pickle that names a class by its former module (what SB3 checkpoints of before the move hold)
    assert pickle.loads(b"cintegrations.sb3_ace\nACETQCMlpPolicy\n.") is sb3.ACETQCMlpPolicy
    for name in [*sb3.__all__, "ACETQCMlpPolicy", "ACECrossQActor"]:  # pickled by reference, found again
        obj = getattr(sb3, name)
        if isinstance(obj, type):
            assert pickle.loads(pickle.dumps(obj)) is obj, name
    assert sb3.ACETQCMlpPolicy.__module__ == "ace_plug.sb3"  # made by ace(): named in the package


def test_a_checkpoint_saved_under_the_former_module_loads(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import zipfile

    from ace_plug.sb3 import ACEMlpPolicy

    model = ACESAC("MlpPolicy", synthetic(), seed=0, **TINY)
    model.actor.causal_weights.copy_(torch.tensor([2.0, 0.5, 0.5]))
    with monkeypatch.context() as m:  # as saved before the move: the policy class named integrations.sb3_ace's
        m.setattr(ACEMlpPolicy, "__module__", "integrations.sb3_ace")
        model.save(tmp_path / "old.zip")
    with zipfile.ZipFile(tmp_path / "old.zip") as zf:
        assert '"__module__": "integrations.sb3_ace"' in zf.read("data").decode()
    loaded = ACESAC.load(tmp_path / "old.zip", env=synthetic(), device="cpu")
    try:
        assert loaded.policy_class is ACEMlpPolicy and loaded.actor.causal_weights.tolist() == [2.0, 0.5, 0.5]
        assert loaded.ace_options == model.ace_options
    finally:
        model.close()
        loaded.close()


def test_sb3_is_an_optional_part_of_the_package() -> None:
    """``import ace_plug`` imports no SB3; without SB3, ``import ace_plug.sb3`` names the extra."""
    script = textwrap.dedent("""
        import sys
        import ace_plug
        assert "ace_plug.sb3" not in sys.modules and "stable_baselines3" not in sys.modules, "ace_plug imports SB3"
        sys.modules["stable_baselines3"] = None  # as if not installed
        try:
            import ace_plug.sb3
        except ImportError as exc:
            print(exc)
        else:
            raise SystemExit("ace_plug.sb3 imported without stable-baselines3")
        """)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "pip install 'ace-plug[sb3]'" in out.stdout
