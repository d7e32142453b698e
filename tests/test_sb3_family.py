"""ACE on the rest of the SB3 family (ace_plug/sb3/): TQC and CrossQ through
``ace()`` (equivalence with ACE off, the weighted actor loss by hand, the soft reset),
TD3 / DDPG with ``CausalActionNoise`` (its std over a large sample, the reset, save/load),
and ``ACECallback`` on plain SB3 algorithms (D_c equals the replay rows, the reset)."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from sb3_contrib import TQC, CrossQ
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.noise import NormalActionNoise

from ace_plug import ACESettings, causal_noise_std
from ace_plug.dormancy import fresh_init
from ace_plug.sb3 import (
    ACEDDPG,
    ACESAC,
    ACETD3,
    ACETQC,
    ACEActorMixin,
    ACECallback,
    ACECrossQ,
    CausalActionNoise,
    SB3ACEOptions,
    ace,
)
from tests.sb3_helpers import params, synthetic

TQC_KW: dict[str, Any] = dict(learning_starts=50, batch_size=32, device="cpu",
                              policy_kwargs={"net_arch": [32, 32], "n_quantiles": 5})
CROSSQ_KW: dict[str, Any] = dict(learning_starts=50, batch_size=32, device="cpu",
                                 policy_kwargs={"net_arch": {"pi": [32, 32], "qf": [32, 32]}})
TD3_KW: dict[str, Any] = dict(learning_starts=50, batch_size=32, device="cpu", policy_kwargs={"net_arch": [32, 32]})
FAMILY = [(TQC, ACETQC, TQC_KW), (CrossQ, ACECrossQ, CROSSQ_KW)]


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py



# -- (1) one mechanism: ace(TQC), ace(CrossQ) ---------------------------------------------
def test_ace_factory_is_cached_and_builds_ace_actors() -> None:
    assert ace(TQC) is ACETQC and ace(CrossQ) is ACECrossQ and ace(SAC) is ACESAC and ace(TD3) is ACETD3
    assert issubclass(ACETQC, TQC) and issubclass(ACECrossQ, CrossQ) and issubclass(ACEDDPG, DDPG)
    for cls, kw in ((ACETQC, TQC_KW), (ACECrossQ, CROSSQ_KW)):
        model = cls("MlpPolicy", synthetic(), seed=0, **kw)
        assert isinstance(model.actor, ACEActorMixin) and model.actor.causal_weights.tolist() == [1.0] * 3
    with pytest.raises(TypeError, match="off-policy"):
        ace(int)  # type: ignore[arg-type]


@pytest.mark.parametrize(("base", "wrapped", "kw"), FAMILY, ids=["TQC", "CrossQ"])
def test_plugins_off_is_the_algorithm_bit_for_bit(base: type, wrapped: type, kw: dict[str, Any]) -> None:
    ref = base("MlpPolicy", synthetic(), seed=3, **kw).learn(150)
    got = wrapped("MlpPolicy", synthetic(), seed=3, causal=False, reset=False, **kw).learn(150)
    assert ref._n_updates == got._n_updates == 100
    assert got.causal_tracker is None and got.ace_reset is None
    for a, b in zip(params(ref), params(got), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(ref.log_ent_coef, got.log_ent_coef)


def _hand_actor_loss(model: Any, w: torch.Tensor, np_seed: int, torch_seed: int, batch: int) -> tuple:
    """What train() computes for its actor loss, with Eq. 2 written out: the sampled action
    ``a = tanh(mu + sigma * eps)`` and ``sum_i w_i log pi(a_i|s)`` from the actor's (mu, log sigma).

    Returns the pieces that need the critic after its update: (obs, a_pi, logp_w, alpha).
    """
    actor = copy.deepcopy(model.actor)
    np.random.seed(np_seed)
    data = model.replay_buffer.sample(batch)
    torch.manual_seed(torch_seed)
    crossq = isinstance(model, CrossQ)
    first, second = torch.empty(batch, 3).normal_(), torch.empty(batch, 3).normal_()
    eps = second if crossq else first  # CrossQ samples the next actions first, TQC the policy's
    if crossq:
        actor.set_bn_training_mode(True)  # CrossQ's actor loss: batch statistics of the batch
    with torch.no_grad():
        mu, log_std, _ = actor.get_action_dist_params(data.observations)
        a = torch.tanh(mu + log_std.exp() * eps)
        per_dim = -0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi) - torch.log(1 - a**2 + 1e-6)
        logp = (per_dim * w).sum(1, keepdim=True)
    return data.observations, a, logp, model.log_ent_coef.detach().exp()


@pytest.mark.parametrize(("base", "wrapped", "kw"), FAMILY, ids=["TQC", "CrossQ"])
def test_actor_loss_is_the_weighted_log_prob_by_hand(base: type, wrapped: type, kw: dict[str, Any],
                                                     tmp_path: Path) -> None:
    kw = dict(kw, learning_starts=10_000)  # only collect: the networks stay at their init
    if base is CrossQ:
        kw["policy_delay"] = 1
    model = wrapped("MlpPolicy", synthetic(), seed=1, reset=False, **kw).learn(120)
    w = torch.tensor([2.0, 0.7, 0.3])
    model.actor.causal_weights.copy_(w)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    obs, a_pi, logp, alpha = _hand_actor_loss(model, w, 11, 12, 64)
    _, _, logp_1, _ = _hand_actor_loss(model, torch.ones(3), 11, 12, 64)
    np.random.seed(11)
    torch.manual_seed(12)
    model.train(gradient_steps=1, batch_size=64)
    got = model.logger.name_to_value["train/actor_loss"]
    with torch.no_grad():  # the critic after its update, as in train()
        if base is TQC:
            q = model.critic(obs, a_pi).mean(dim=2).mean(dim=1, keepdim=True)
        else:
            model.critic.set_bn_training_mode(False)
            q = torch.cat(model.critic(obs, a_pi), dim=1).min(dim=1, keepdim=True).values
    assert got == pytest.approx((alpha * logp - q).mean().item(), rel=1e-5, abs=1e-6)
    assert abs(got - (alpha * logp_1 - q).mean().item()) > 1e-3  # the weights matter


@pytest.mark.parametrize(("base", "wrapped", "kw"), FAMILY, ids=["TQC", "CrossQ"])
def test_soft_reset_on_schedule_blends_toward_fresh_init(base: type, wrapped: type, kw: dict[str, Any]) -> None:
    """Reset at the 20th actor update (the last one): nets are (1 - eta) * old + eta * phi (Eq. 4).

    CrossQ updates the actor every ``policy_delay`` = 3 critic updates and has no critic target."""
    steps = 50 + (20 * 3 if base is CrossQ else 20)
    kw = dict(kw, seed=2)
    ref = wrapped("MlpPolicy", synthetic(), causal=False, reset=False, **kw).learn(steps)
    model = wrapped("MlpPolicy", synthetic(), causal=False, reset_interval=20, reset_start=20,
                    dormancy_tau=0.3, eta_min=0.1, **kw).learn(steps)
    (event,) = model.ace_reset.history
    assert event.update == 20 and model.ace.updates == 20 and event.reset
    # CrossQ's last sample had gradients: forget it, as the reset does, so that ref.actor deep-copies
    ref.actor.action_dist.distribution = ref.actor.action_dist.gaussian_actions = None
    g = torch.Generator().manual_seed(2)
    phi_actor, phi_critic = fresh_init(ref.actor, generator=g), fresh_init(ref.critic, generator=g)
    eta = event.eta
    for new, old, phi in ((model.actor, ref.actor, phi_actor), (model.critic, ref.critic, phi_critic)):
        for p, q, f in zip(new.parameters(), old.parameters(), phi.parameters(), strict=True):
            torch.testing.assert_close(p, (1 - eta) * q + eta * f)
    if base is TQC:  # the target moved toward the critic's phi, then TQC's Polyak step
        tau = model.tau
        for pt, qt, qc, f, pc in zip(model.critic_target.parameters(), ref.critic_target.parameters(),
                                     ref.critic.parameters(), phi_critic.parameters(), model.critic.parameters(),
                                     strict=True):
            before = (qt - tau * qc) / (1 - tau)
            torch.testing.assert_close(pt, (1 - tau) * ((1 - eta) * before + eta * f) + tau * pc,
                                       rtol=1e-4, atol=1e-5)
    else:
        assert not hasattr(model, "critic_target")
    assert len(model.actor.optimizer.state) == 0 and len(model.critic.optimizer.state) == 0



@pytest.mark.slow
@pytest.mark.parametrize(("base", "wrapped", "kw"), FAMILY, ids=["TQC", "CrossQ"])
def test_save_load_keeps_the_ace_state_and_plain_checkpoints_load(base: type, wrapped: type, kw: dict[str, Any],
                                                                 tmp_path: Path) -> None:
    env = make_vec_env(synthetic, n_envs=2, seed=0)
    model = wrapped("MlpPolicy", env, seed=0, causal_sample_size=100, causal_interval=100,
                    reset_interval=20, reset_start=20, **kw)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(220)  # 2 envs: 110 steps, 60 updates
    w = model.actor.causal_weights.clone()
    assert len(model.causal_tracker.history) == 2 and not torch.equal(w, torch.ones(3))
    assert torch.equal(w, model.ace.weights) and len(model.ace_reset.history) >= 1
    assert model.logger.name_to_value["ace/causal_weight_0"] == pytest.approx(w[0].item())
    model.save(tmp_path / "m")
    loaded = wrapped.load(tmp_path / "m", env=make_vec_env(synthetic, n_envs=2, seed=0))
    assert torch.equal(loaded.actor.causal_weights, w) and torch.equal(loaded.ace.weights, w)
    assert loaded.ace.updates == model.ace.updates
    assert [e.update for e in loaded.ace_reset.history] == [e.update for e in model.ace_reset.history]
    for a, b in zip(model.causal_tracker.buffer(), loaded.causal_tracker.buffer(), strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(params(model), params(loaded), strict=True):
        assert torch.equal(a, b)
    plain = base("MlpPolicy", synthetic(), seed=0, **kw)
    plain.save(tmp_path / "plain")
    with pytest.warns(UserWarning, match="no ACE state"):
        fresh = wrapped.load(tmp_path / "plain", env=synthetic())
    assert isinstance(fresh.actor, ACEActorMixin) and fresh.actor.causal_weights.tolist() == [1.0] * 3
    for a, b in zip(params(plain), [p for n, p in fresh.policy.named_parameters()], strict=True):
        assert torch.equal(a, b)

# -- (2) TD3 / DDPG: CausalActionNoise and the reset ----------------------------------------
@pytest.mark.parametrize("sigma", [0.2, np.array([0.1, 0.2, 0.4])], ids=["scalar", "per-dim"])
def test_causal_noise_has_mean_0_and_the_weights_rule_std(sigma: Any) -> None:
    from ace_plug import ACE

    w = np.array([2.0, 0.7, 0.3])
    source = ACE(3, reset=False)  # any object with .weights: here the ACE object, as ACETD3 attaches
    source.set_weights(w)
    noise = CausalActionNoise(np.zeros(3), sigma, weights=source)
    np.random.seed(0)
    one = noise()
    np.random.seed(0)
    draws = noise.sample(200_000)
    assert np.array_equal(draws[0], one)
    # std_i = sigma * w_i / mean(w) (causal_noise_std; mean(w) = 1 here, as ACE's weights)
    expected = causal_noise_std(sigma, w) if np.ndim(sigma) == 0 else sigma * causal_noise_std(1.0, w)
    np.testing.assert_allclose(expected, np.asarray(sigma) * w, rtol=1e-12)
    n = len(draws)
    assert np.all(np.abs(draws.mean(0)) < 5 * expected / math.sqrt(n))  # 5 standard errors
    assert np.all(np.abs(draws.std(0) - expected) < 5 * expected / math.sqrt(2 * n))
    source.set_weights(np.ones(3))  # read at every draw: unit weights give sigma everywhere
    np.testing.assert_allclose(noise.std(), np.broadcast_to(sigma, (3,)))


def test_causal_noise_with_unit_weights_is_normal_action_noise_bit_for_bit() -> None:
    mean, sigma = np.array([0.1, -0.2, 0.0]), np.array([0.3, 0.2, 0.1])
    ref, got = NormalActionNoise(mean, sigma), CausalActionNoise(mean, sigma)
    np.random.seed(4)
    a = np.stack([ref() for _ in range(50)])
    np.random.seed(4)
    b = np.stack([got() for _ in range(50)])
    assert np.array_equal(a, b) and b.dtype == np.float32
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        CausalActionNoise(mean, sigma, weights=np.ones(2))


@pytest.mark.parametrize(("base", "wrapped"), [(TD3, ACETD3), (DDPG, ACEDDPG)], ids=["TD3", "DDPG"])
def test_td3_ddpg_plugins_off_is_sb3_bit_for_bit(base: type, wrapped: type) -> None:
    noise = NormalActionNoise(np.zeros(3), 0.1 * np.ones(3))
    ref = base("MlpPolicy", synthetic(), seed=3, action_noise=copy.deepcopy(noise), **TD3_KW).learn(110)
    got = wrapped("MlpPolicy", synthetic(), seed=3, action_noise=copy.deepcopy(noise), causal=False, reset=False,
                  **TD3_KW).learn(110)
    assert type(got.action_noise) is NormalActionNoise
    for a, b in zip(params(ref), params(got), strict=True):
        assert torch.equal(a, b)


def _assert_blended(model: Any, ref: Any, eta: float, seed: int) -> None:
    """Actor, critic: (1 - eta) * old + eta * phi (Eq. 4), phi drawn by the schedule's seed (the
    actor's, then the critic's); their targets blended toward the same phi, then TD3's Polyak step."""
    g = torch.Generator().manual_seed(seed)
    phis = [fresh_init(ref.actor, generator=g), fresh_init(ref.critic, generator=g)]
    tau = model.tau
    for name, phi in zip(("actor", "critic"), phis, strict=True):
        new, old = getattr(model, name), getattr(ref, name)
        for p, q, f in zip(new.parameters(), old.parameters(), phi.parameters(), strict=True):
            torch.testing.assert_close(p, (1 - eta) * q + eta * f)
        for pt, qt, qc, f, pc in zip(getattr(model, f"{name}_target").parameters(),
                                     getattr(ref, f"{name}_target").parameters(), old.parameters(),
                                     phi.parameters(), new.parameters(), strict=True):
            before = (qt - tau * qc) / (1 - tau)
            torch.testing.assert_close(pt, (1 - tau) * ((1 - eta) * before + eta * f) + tau * pc,
                                       rtol=1e-4, atol=1e-5)
    assert len(model.actor.optimizer.state) == 0 and len(model.critic.optimizer.state) == 0


def test_td3_reset_blends_actor_critic_and_both_targets() -> None:
    """TD3 updates the actor every 2nd update: the 10th actor update (update 20, the last) resets."""
    kw = dict(TD3_KW, seed=2)
    ref = ACETD3("MlpPolicy", synthetic(), causal=False, reset=False, **kw).learn(70)
    model = ACETD3("MlpPolicy", synthetic(), causal=False, reset_interval=10, reset_start=10,
                   dormancy_tau=0.3, eta_min=0.1, **kw).learn(70)
    (event,) = model.ace_reset.history
    assert model._n_updates == 20 and event.update == 10 and event.reset
    _assert_blended(model, ref, event.eta, 2)


def test_td3_with_causal_noise_trains_and_save_load_keeps_the_ace_state(tmp_path: Path) -> None:
    model = ACETD3("MlpPolicy", synthetic(), seed=0, causal_sample_size=100, causal_interval=100,
                   reset_interval=30, reset_start=30, **TD3_KW)
    assert isinstance(model.action_noise, CausalActionNoise) and model.action_noise.source is model.ace
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(210)
    w = model.ace.weights.clone()
    assert len(model.causal_tracker.history) == 2 and not torch.equal(w, torch.ones(3))
    assert model.ace.updates == 80 and len(model.ace_reset.history) == 2  # actor updates 30, 60
    np.testing.assert_allclose(model.action_noise.std(), 0.1 * w.numpy(), rtol=1e-6)
    assert model.logger.name_to_value["ace/reset/count"] == 2
    model.save(tmp_path / "td3")
    loaded = ACETD3.load(tmp_path / "td3", env=synthetic())
    assert torch.equal(loaded.ace.weights, w) and loaded.ace.updates == 80
    assert loaded.action_noise.source is loaded.ace  # re-attached: reads the loaded weights
    np.testing.assert_allclose(loaded.action_noise.std(), model.action_noise.std())
    for a, b in zip(model.causal_tracker.buffer(), loaded.causal_tracker.buffer(), strict=True):
        assert np.array_equal(a, b)
    assert [e.update for e in loaded.ace_reset.history] == [30, 60]
    for a, b in zip(params(model), params(loaded), strict=True):
        assert torch.equal(a, b)
    loaded.learn(20, reset_num_timesteps=False)  # goes on training
    assert loaded.ace.updates == 90


# -- (3) ACECallback on plain SB3 algorithms --------------------------------------------------
def _replay_rows(model: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The replay buffer's (s_t, a_t in the env's box, r_t), oldest first."""
    buf = model.replay_buffer
    idx = (buf.pos + np.arange(buf.buffer_size)) % buf.buffer_size if buf.full else np.arange(buf.pos)
    n = len(idx) * buf.n_envs
    obs = buf.observations[idx].reshape(n, -1).astype(np.float64)
    actions = model.policy.unscale_action(buf.actions[idx].reshape(n, -1)).astype(np.float64)
    return obs, actions, buf.rewards[idx].reshape(n).astype(np.float64)


@pytest.mark.parametrize(("algo", "n_envs", "extra"), [
    (TD3, 1, {}), (TD3, 2, {}), (TD3, 1, {"optimize_memory_usage": True,
                                          "replay_buffer_kwargs": {"handle_timeout_termination": False}}),
    (TD3, 1, {"buffer_size": 50}), (TQC, 2, {}),
], ids=["TD3", "TD3-2envs", "TD3-optimize-memory", "TD3-wrap-around", "TQC-2envs"])
def test_callback_d_c_equals_the_replay_rows(algo: type, n_envs: int, extra: dict[str, Any]) -> None:
    """Episodes of 30 steps: auto-resets inside the run; D_c must be the replay rows, and the
    same rows as the subclass (ACETD3 / ACETQC, fed from _store_transition) gets on the same run."""
    kw = dict(TQC_KW if algo is TQC else TD3_KW, learning_starts=10_000, **extra)  # collect only: same runs
    env = make_vec_env(synthetic, n_envs=n_envs, seed=5)
    noise = {} if algo is TQC else {"action_noise": NormalActionNoise(np.zeros(3), 0.1 * np.ones(3))}
    model = algo("MlpPolicy", env, seed=5, **noise, **kw)
    callback = ACECallback(reset=False, causal_sample_size=1_000, causal_interval=1_000)
    model.learn(80 * n_envs, callback=callback)
    d_c = callback.ace.causal_tracker.buffer()
    assert len(d_c[0]) == 80 * n_envs
    rows = _replay_rows(model)  # the last buffer_size * n_envs rows once the ring buffer wrapped
    assert model.replay_buffer.full == ("buffer_size" in extra)
    for a, b in zip(d_c, rows, strict=True):
        assert np.array_equal(a[len(a) - len(b):], b)
    twin = ace(algo)("MlpPolicy", make_vec_env(synthetic, n_envs=n_envs, seed=5), seed=5, reset=False,
                     causal_sample_size=1_000, causal_interval=1_000, **kw).learn(80 * n_envs)
    for a, b in zip(d_c, twin.causal_tracker.buffer(), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)  # the replay buffer keeps float32


def test_callback_reset_on_schedule_blends_exactly_and_logs(tmp_path: Path) -> None:
    kw = dict(TD3_KW, seed=2)
    ref = TD3("MlpPolicy", synthetic(), **kw).learn(70)
    model = TD3("MlpPolicy", synthetic(), **kw)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = ACECallback(causal=False, reset_interval=10, reset_start=10, dormancy_tau=0.3, eta_min=0.1)
    model.learn(70, callback=callback)
    (event,) = callback.ace.ace_reset.history
    assert model._n_updates == 20 and event.update == 10 and event.reset
    _assert_blended(model, ref, event.eta, 2)  # the callback's seed: the model's
    assert model.logger.name_to_value["ace/reset/count"] == 1
    assert model.logger.name_to_value["ace/reset/eta"] == pytest.approx(event.eta)


def test_callback_weights_reach_a_causal_noise(tmp_path: Path) -> None:
    noise = CausalActionNoise(np.zeros(3), 0.1)
    model = TD3("MlpPolicy", synthetic(), action_noise=noise, **TD3_KW)
    callback = ACECallback(reset=False, causal_sample_size=100, causal_interval=100)
    model.learn(120, callback=callback)
    w = callback.ace.weights
    assert len(callback.ace.causal_tracker.history) == 1 and not torch.equal(w, torch.ones(3))
    assert model.action_noise.source is callback.ace
    np.testing.assert_allclose(model.action_noise.std(), 0.1 * w.numpy(), rtol=1e-6)


def test_one_options_object_feeds_models_and_callbacks() -> None:
    """SB3ACEOptions is the one list of ACE options: keywords or ``ace_options=`` give the same
    model and callback settings; a preset fills what is not given; mistakes raise TypeError."""
    opts = SB3ACEOptions(preset="authors", reset_interval=40, causal_interval=64)
    by_keywords = ACETD3("MlpPolicy", synthetic(), preset="authors", reset_interval=40, causal_interval=64, **TD3_KW)
    by_object = ACETD3("MlpPolicy", synthetic(), ace_options=opts, **TD3_KW)
    callback = ACECallback(opts)
    names = SB3ACEOptions.names()
    # ACE's fields are ACESettings' (spelled there once; measure_every is SB3's dormancy_log_every), plus SB3's own
    ace_fields = [f.name for f in dataclasses.fields(ACESettings) if f.name != "measure_every"]
    assert names == ("causal", "reset", "preset", "tanh_correction", "dormancy_log_every", *ace_fields)
    assert len(names) == 20
    for name in names:
        assert getattr(by_keywords, name) == getattr(by_object, name) == getattr(callback, name) == getattr(opts, name)
    assert (opts.reset_interval, opts.causal_interval) == (40, 64)  # given
    assert (opts.dormancy_tau, opts.eta_min, opts.reset_init) == (0.05, 0.1, "orthogonal")  # the preset's
    assert by_object.ace.ace_reset.interval == 40 and by_object.ace.causal_tracker.interval == 64
    assert by_keywords.batch_size == by_object.batch_size == TD3_KW["batch_size"]  # given wins over the preset
    assert by_object.ace_options == callback.ace_options == opts  # the plain attributes, read back as one object
    assert opts.settings == ACESettings.preset("authors", reset_interval=40, causal_interval=64, measure_every=1_000)
    assert SB3ACEOptions(dormancy_log_every=0).settings.measure_every is None  # 0: only at resets
    assert dataclasses.replace(opts, eta_min=0.2).values() == {**opts.values(), "eta_min": 0.2}
    with pytest.raises(TypeError, match="dormancy_log_every"):
        SB3ACEOptions(measure_every=5)
    with pytest.raises(ValueError, match="ACESettings needs 0 <= eta_min"):
        SB3ACEOptions(eta_min=-1.0)
    with pytest.raises(TypeError, match="causal_intervall"):
        ACECallback(causal_intervall=5)
    with pytest.raises(TypeError, match="not both"):
        ACECallback(opts, reset=False)
    with pytest.raises(TypeError, match="not both"):
        ACETD3("MlpPolicy", synthetic(), ace_options=opts, causal=False, **TD3_KW)
    with pytest.raises(TypeError, match="SB3ACEOptions"):
        ACECallback({"reset": False})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown preset"):
        ACECallback(preset="paper2")


def test_compare_table_pairs_seeds_and_its_interval_is_scipys(tmp_path: Path) -> None:
    """benchmarks/compare_sb3_family.py: finished runs are read back, not rerun, and the
    paired interval equals scipy's one-sample t interval of the per-seed differences."""
    import importlib.util

    from scipy import stats

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "compare_sb3_family.py"
    spec = importlib.util.spec_from_file_location("compare_sb3_family", path)
    compare = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare)
    plain, wrapped = [-300.0, -250.0, -410.0], [-60.0, -300.0, -100.0]
    runs = tmp_path / "runs"
    runs.mkdir()
    for seed, (u, w) in enumerate(zip(plain, wrapped, strict=True)):
        (runs / f"td3_s{seed}.json").write_text(json.dumps({"return": u, "seconds": 1.0}))
        (runs / f"ace-td3_s{seed}.json").write_text(json.dumps({"return": w, "seconds": 1.0}))
        (runs / f"ace-td3-noreset_s{seed}.json").write_text(json.dumps({"return": u + 1.0, "seconds": 1.0}))
    out = tmp_path / "table.md"
    compare.main(["--algos", "td3", "td3-noreset", "--seeds", "0", "1", "2", "--runs", str(runs), "--results",
                  str(out)])
    ablation = next(line for line in out.read_text().splitlines() if line.startswith("| td3-noreset |"))
    assert ablation.startswith("| td3-noreset | -300.0, -250.0, -410.0 |")  # TD3's own runs, not rerun
    assert "| ACETD3(reset=False) | -299.0, -249.0, -409.0 |" in ablation and "| 1.0 [1.0, 1.0] | 3 of 3 |" in ablation
    d = np.subtract(wrapped, plain)
    lo, hi = stats.ttest_1samp(d, 0.0).confidence_interval(0.95)
    row = next(line for line in out.read_text().splitlines() if line.startswith("| td3 |"))
    assert row == (f"| td3 | -300.0, -250.0, -410.0 | {np.mean(plain):.1f} | ACETD3 | -60.0, -300.0, -100.0 | "
                   f"{np.mean(wrapped):.1f} | {d.mean():.1f} [{lo:.1f}, {hi:.1f}] | 2 of 3 |")


def test_callback_warns_when_its_weights_reach_no_noise() -> None:
    """TD3 with SB3's NormalActionNoise: the callback's causal weights have nowhere to go."""
    import warnings

    def learn(noise: Any, **options: Any) -> list[str]:
        model = TD3("MlpPolicy", synthetic(), action_noise=noise, **dict(TD3_KW, learning_starts=10))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model.learn(20, callback=ACECallback(reset=False, causal_sample_size=100, causal_interval=100, **options))
        return [str(w.message) for w in caught if issubclass(w.category, UserWarning)]

    plain = NormalActionNoise(np.zeros(3), 0.1 * np.ones(3))
    (message,) = [m for m in learn(plain) if m.startswith("ACECallback")]
    assert "NormalActionNoise, which the causal weights do not reach" in message
    assert not [m for m in learn(CausalActionNoise(np.zeros(3), 0.1)) if m.startswith("ACECallback")]
    assert not [m for m in learn(plain, causal=False) if m.startswith("ACECallback")]
