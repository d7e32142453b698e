"""ace_plug.ACE: the composed plug-ins equal the same loop written with the bare pieces."""

from __future__ import annotations

import copy
import logging
import math

import numpy as np
import pytest
import torch
from torch import nn

from ace_plug import (
    ACE,
    CausalWeights,
    DormancyGuidedReset,
    causal_log_prob,
    causal_noise_std,
    gradient_dormancy,
    squashed_gaussian,
)
from ace_plug.synthetic import synthetic_transitions

pytestmark = pytest.mark.usefixtures("one_torch_thread")

S, A = 4, 3


def _nets(seed: int = 0):
    torch.manual_seed(seed)
    actor = nn.Sequential(nn.Linear(S, 16), nn.ReLU(), nn.Linear(16, 2 * A))
    critic = nn.Sequential(nn.Linear(S + A, 16), nn.ReLU(), nn.Linear(16, 1))
    target = copy.deepcopy(critic)
    return actor, critic, target, torch.optim.Adam(actor.parameters(), 1e-3), torch.optim.Adam(critic.parameters(), 1e-3)


def _update(actor, critic, actor_opt, log_prob_fn, obs, g):
    """One actor step on a SAC-style loss whose log-prob goes through ``log_prob_fn``."""
    mean, log_std = actor(obs).chunk(2, -1)
    sample = squashed_gaussian(mean, log_std.clamp(-5, 2), generator=g)
    logp = log_prob_fn(sample.log_prob)
    q = critic(torch.cat([obs, sample.action], -1)).squeeze(-1)
    loss = (0.2 * logp - q).mean()
    actor_opt.zero_grad()
    loss.backward()
    actor_opt.step()
    return logp.detach()


def _run_with_ace(steps: int = 12):
    actor, critic, target, actor_opt, critic_opt = _nets()
    ace = ACE(A, actor, actor_opt, others=[(critic, critic_opt, target)], causal_sample_size=400,
              causal_interval=400, reset_interval=5, reset_start=3, tau=0.05, eta_min=0.1, generator=7,
              measure_every=2)
    s, a, r, _ = synthetic_transitions(800, state_dim=S, action_dim=A, seed=3)
    g = torch.Generator().manual_seed(11)
    logps, events, arrivals = [], [], []
    for k in range(steps):
        arrivals.append(ace.observe(s[k * 60:(k + 1) * 60], a[k * 60:(k + 1) * 60], r[k * 60:(k + 1) * 60]))
        obs = torch.as_tensor(s[k * 16:(k + 1) * 16], dtype=torch.float32)
        logps.append(_update(actor, critic, actor_opt, ace.log_prob, obs, g))
        events.append(ace.after_actor_backward())
    return ace, (actor, critic, target, actor_opt, critic_opt), logps, events, arrivals


def _run_by_hand(steps: int = 12):
    actor, critic, target, actor_opt, critic_opt = _nets()
    cw = CausalWeights(A, sample_size=400, interval=400)
    reset = DormancyGuidedReset(actor, actor_opt, others=[(critic, critic_opt, [target])], interval=5, start=3,
                                tau=0.05, eta_min=0.1, generator=7, measure_every=2)
    weights = torch.ones(A)
    s, a, r, _ = synthetic_transitions(800, state_dim=S, action_dim=A, seed=3)
    g = torch.Generator().manual_seed(11)
    logps, events, arrivals = [], [], []
    for k in range(steps):
        cw.add(s[k * 60:(k + 1) * 60], a[k * 60:(k + 1) * 60], r[k * 60:(k + 1) * 60])
        fitted = cw.maybe_refit()
        if fitted:
            weights = torch.as_tensor(cw.weights)
        arrivals.append(fitted)
        obs = torch.as_tensor(s[k * 16:(k + 1) * 16], dtype=torch.float32)
        logps.append(_update(actor, critic, actor_opt, lambda lp, w=weights: causal_log_prob(lp, w), obs, g))
        events.append(reset.step())
    return weights, (actor, critic, target, actor_opt, critic_opt), logps, events, arrivals, reset


def test_ace_equals_the_loop_written_with_the_bare_pieces():
    ace, nets, logps, events, arrivals = _run_with_ace()
    weights, ref_nets, ref_logps, ref_events, ref_arrivals, ref_reset = _run_by_hand()
    assert arrivals == ref_arrivals and sum(arrivals) == 1  # one fit, at the same step
    assert torch.equal(ace.weights, weights) and not torch.equal(weights, torch.ones(A))
    for lp, ref in zip(logps, ref_logps, strict=True):
        assert torch.equal(lp, ref)
    assert [e is None for e in events] == [e is None for e in ref_events]
    assert [(e.update, e.dormancy, e.eta, e.reset) for e in events if e] == \
        [(e.update, e.dormancy, e.eta, e.reset) for e in ref_events if e]
    assert sum(e.reset for e in events if e) == 2  # updates 5 and 10
    for net, ref in zip(nets[:3], ref_nets[:3], strict=True):
        for p, q in zip(net.parameters(), ref.parameters(), strict=True):
            assert torch.equal(p, q)
    for opt, ref in zip(nets[3:], ref_nets[3:], strict=True):  # optimiser state after the resets
        mine, theirs = opt.state_dict()["state"], ref.state_dict()["state"]
        assert mine.keys() == theirs.keys()
        for k in mine:
            for key in mine[k]:
                assert torch.equal(mine[k][key], theirs[k][key])
    assert ace.history["resets"][-1].eta == ref_reset.history[-1].eta
    assert ace.dormancy == events[-1].dormancy if events[-1] else True
    ace.close()


def test_a_reset_is_the_blend_of_eq_4():
    actor, critic, target, actor_opt, critic_opt = _nets()
    ace = ACE(A, actor, actor_opt, others=[(critic, critic_opt, target)], causal=False, reset_interval=1,
              reset_start=0, generator=5)
    before = [p.detach().clone() for p in actor.parameters()]
    obs = torch.randn(16, S)
    _update(actor, critic, actor_opt, ace.log_prob, obs, torch.Generator().manual_seed(0))
    stepped = [p.detach().clone() for p in actor.parameters()]
    probe = copy.deepcopy(actor)  # the same fresh init as the reset draws
    from ace_plug.dormancy import fresh_init

    phi = fresh_init(probe, generator=torch.Generator().manual_seed(5))
    eta = min(max(gradient_dormancy(actor, 0.025), 0.0), 0.8)
    event = ace.after_actor_backward()
    assert event.reset and event.eta == eta
    for p, s_, f in zip(actor.parameters(), stepped, phi.parameters(), strict=True):
        torch.testing.assert_close(p, (1 - eta) * s_ + eta * f, rtol=0, atol=1e-7)
    assert len(actor_opt.state) == 0 and len(critic_opt.state) == 0
    assert not all(torch.equal(p, b) for p, b in zip(actor.parameters(), before, strict=True))


def test_switched_off_pieces_are_plain_sac():
    actor, critic, target, actor_opt, critic_opt = _nets()
    ace = ACE(A, actor, actor_opt, causal=False, reset=False, measure_every=1)
    assert ace.causal_tracker is None and ace.ace_reset is None
    s, a, r, _ = synthetic_transitions(100, state_dim=S, action_dim=A)
    assert ace.observe(s, a, r) is False
    per_dim = torch.randn(8, A)
    assert torch.equal(ace.log_prob(per_dim), causal_log_prob(per_dim, torch.ones(A)))
    torch.testing.assert_close(ace.log_prob(per_dim), per_dim.sum(-1))
    _update(actor, critic, actor_opt, ace.log_prob, torch.randn(16, S), torch.Generator().manual_seed(0))
    event = ace.after_actor_backward()
    assert event is not None and not event.reset and event.dormancy == gradient_dormancy(actor, 0.025)
    assert ace.progress() == {"dormancy": event.dormancy}


def test_log_prob_shapes_and_noise_std():
    ace = ACE(A, causal=False, reset=False)
    ace.set_weights([2.0, 0.5, 0.5])
    per_dim = torch.randn(5, A)
    assert ace.log_prob(per_dim).shape == (5,)
    assert ace.log_prob(per_dim, keepdim=True).shape == (5, 1)
    assert torch.equal(ace.noise_std(0.3), causal_noise_std(0.3, torch.tensor([2.0, 0.5, 0.5])))


def test_prebuilt_pieces_are_used_as_given():
    actor, critic, target, actor_opt, critic_opt = _nets()
    cw = CausalWeights(A, sample_size=50, interval=50)
    reset = DormancyGuidedReset(actor, actor_opt, interval=3)
    ace = ACE(A, actor, actor_opt, causal=cw, reset=reset)
    assert ace.causal_tracker is cw and ace.ace_reset is reset


def test_state_dict_round_trip():
    ace, *_ = _run_with_ace(steps=8)
    state = ace.state_dict()
    fresh, *_ = _run_with_ace(steps=0)
    fresh.load_state_dict(state)
    assert torch.equal(fresh.weights, ace.weights)
    assert fresh.updates == ace.updates == 8
    assert fresh.causal_tracker.steps == ace.causal_tracker.steps
    assert fresh.ace_reset.history == ace.ace_reset.history
    assert (fresh.dormancy == ace.dormancy) or (math.isnan(fresh.dormancy) and math.isnan(ace.dormancy))
    ace.close()
    fresh.close()


def test_bad_arguments_are_named():
    actor, *_ = _nets()
    with pytest.raises(ValueError, match="needs the actor"):
        ACE(A, reset=True)
    with pytest.raises(ValueError, match="action_dim"):
        ACE(0, causal=False, reset=False)
    with pytest.raises(ValueError, match="action_dim 2"):
        ACE(A, actor, causal=CausalWeights(2), reset=False)
    with pytest.raises(TypeError, match="causal must be"):
        ACE(A, actor, causal="yes", reset=False)
    with pytest.raises(ValueError, match="finite"):
        ACE(A, causal=False, reset=False).set_weights([1.0, np.nan, 1.0])


def test_context_manager_closes_the_worker():
    with ACE(A, causal_method="directlingam", causal_sample_size=200, causal_interval=200, reset=False) as ace:
        s, a, r, _ = synthetic_transitions(200, state_dim=S, action_dim=A)
        ace.observe(s, a, r)
        assert ace.causal_tracker.pending
    assert not ace.causal_tracker.pending


def test_fit_on_fits_at_once_and_maybe_refit_adds_nothing():
    """The offline call sites: ``fit_on`` adds a batch and fits now (the bare tracker's
    ``add`` + ``refit``); ``maybe_refit`` only collects / starts due fits."""
    s, a, r, _ = synthetic_transitions(300, state_dim=S, action_dim=A, seed=5)
    ace = ACE(A, reset=False, causal_sample_size=300, causal_interval=300, causal_method="reward-ols")
    bare = CausalWeights(A, sample_size=300, interval=300, method="reward-ols")
    assert not ace.maybe_refit() and torch.equal(ace.weights, torch.ones(A))  # D_c empty: nothing due
    assert ace.fit_on(s, a, r)
    bare.add(s, a, r)
    assert bare.refit()
    assert torch.equal(ace.weights, torch.as_tensor(bare.weights)) and not torch.equal(ace.weights, torch.ones(A))
    assert ace.causal_tracker.steps == 300 and [h.step for h in ace.history["fits"]] == [300]
    assert not ace.maybe_refit() and ace.causal_tracker.steps == 300  # no data added, no fit due
    off = ACE(A, causal=False, reset=False)
    assert not off.fit_on(s, a, r) and not off.maybe_refit() and torch.equal(off.weights, torch.ones(A))
    ace.close()


def test_fit_history_and_the_causal_keys_come_from_the_fits():
    ace = ACE(3, causal_sample_size=200, causal_interval=200, reset=False, causal_sync=True)
    s, a, r, _ = synthetic_transitions(400, state_dim=4, action_dim=3)
    ace.observe(s[:200], a[:200], r[:200])
    ace.observe(s[200:], a[200:], r[200:])
    steps, weights = ace.fit_history()
    assert steps == [h.step for h in ace.history["fits"]] == [200, 400]
    np.testing.assert_allclose(weights[-1], ace.weights.numpy(), rtol=1e-6)
    progress = ace.progress()
    assert sorted(progress) == ["causal/failures", "causal/fits", "causal/skipped_fits", "causal/uniform_fits",
                                "causal/weight_spread", "weights"]
    assert progress["causal/fits"] == 2 and progress["causal/failures"] == 0
    assert progress["causal/weight_spread"] == pytest.approx(float(ace.weights.max() / ace.weights.min()), rel=1e-6)
    assert ACE(3, causal=False, reset=False).progress() == {}
    ace.close()


def test_the_reset_keys_count_resets_and_keep_the_last_eta():
    actor = nn.Linear(3, 2)
    opt = torch.optim.Adam(actor.parameters())
    ace = ACE(2, actor, opt, causal=False, reset_interval=2, reset_start=0)
    assert ace.progress()["reset/count"] == 0 and math.isnan(ace.progress()["reset/last_eta"])
    for _ in range(4):
        opt.zero_grad()
        actor(torch.randn(8, 3)).pow(2).sum().backward()
        opt.step()
        ace.after_actor_backward()
    events = ace.history["resets"]
    progress = ace.progress()
    assert (progress["reset/count"], progress["reset/last_eta"]) == (2, events[-1].eta)
    assert not any(k.startswith("reset/") for k in ACE(2, causal=False, reset=False).progress())


def _close_warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.name == "ace_plug.causal" and r.levelno == logging.WARNING and r.getMessage().startswith("ACE.close()")]


def test_close_says_when_no_causal_fit_ran(caplog: pytest.LogCaptureFixture) -> None:
    """A loop whose D_c never filled trained with w = 1 (plain SAC's entropy): close() says so, once."""
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    s, a, r, _ = synthetic_transitions(300, state_dim=S, action_dim=A, seed=1)
    ace = ACE(A, causal_sample_size=1000, causal_interval=1000, reset=False)
    for k in range(0, 300, 30):
        assert not ace.observe(s[k:k + 30], a[k:k + 30], r[k:k + 30])
    summary = ace.causal_summary()
    assert summary is not None
    assert "no causal fit ran (D_c held 300 of the 1000 transitions a fit needs)" in summary
    assert summary.endswith("plain SAC's throughout; a smaller causal_sample_size (N_c) or a longer run gives one")
    assert _close_warnings(caplog) == []  # nothing said before the run ends
    ace.close()
    assert _close_warnings(caplog) == [f"ACE.close(): {summary}"]
    ace.close()
    with ace:
        pass  # __exit__ closes again: still said once
    assert len(_close_warnings(caplog)) == 1
    assert ace.causal_summary() == summary  # and the end-of-run line stays the same


def test_close_names_a_loop_that_never_observed(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    ace = ACE(A, reset=False)
    ace.close()
    [message] = _close_warnings(caplog)
    assert "D_c held 0 of the 10000 transitions" in message and "observe() was never called" in message


def test_close_is_quiet_after_a_fit_and_without_the_causal_piece(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    s, a, r, _ = synthetic_transitions(200, state_dim=S, action_dim=A, seed=2)
    ace = ACE(A, causal_sample_size=200, causal_interval=200, reset=False, causal_sync=True)
    assert ace.observe(s, a, r)
    ace.close()
    summary = ace.causal_summary()
    assert summary == "0 of 1 fits gave uniform weights (0 skipped)"
    off = ACE(A, causal=False, reset=False)
    off.close()
    assert off.causal_summary() is None
    assert _close_warnings(caplog) == []


def test_close_says_the_first_background_fit_was_dropped(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    s, a, r, _ = synthetic_transitions(200, state_dim=S, action_dim=A)
    ace = ACE(A, causal_method="directlingam", causal_sample_size=200, causal_interval=200, reset=False)
    ace.observe(s, a, r)
    assert ace.causal_tracker.pending
    ace.close()
    [message] = _close_warnings(caplog)
    assert "the first fit, on the data at step 200, was still running" in message and "ace.wait()" in message
    assert not ace.causal_tracker.pending and torch.equal(ace.weights, torch.ones(A))
