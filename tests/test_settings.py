"""ACE's settings in one home (issue 31): :class:`ace_plug.ACESettings`, the one table of
presets, and every agent's ACE built from it."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from ace_plug import ACE, ACE_PRESETS, ACESettings, DormancyGuidedReset
from ace_plug.dormancy import orthogonal_init
from ace_plug.settings import AUTHORS_CAUSAL_METHOD, preset_values


def test_defaults_are_the_papers_table() -> None:
    s = ACESettings()
    assert (s.causal_sample_size, s.causal_interval, s.causal_temperature) == (10_000, 10_000, 1.0)
    assert (s.reset_interval, s.reset_start, s.dormancy_tau, s.eta_min, s.eta_max) == (200_000, 5_000, 0.025, 0.0, 0.8)
    assert not s.dormancy_strict and not s.reset_zero_based and (s.reset_init, s.target_reset) == ("default", "shared")
    assert ACESettings.preset("paper") == s


@pytest.mark.parametrize("delay, interval, start", [(1, 100_000, 5_001), (2, 50_000, 2_501), (3, 33_333, 1_667)])
def test_the_authors_counts_convert_to_policy_updates(delay: int, interval: int, start: int) -> None:
    """The authors reset at their (0-based) update 100,000 after update 5,000; at policy delay
    d their update n is policy update n / d: interval 100,000 // d, first due after 5,000 // d."""
    s = ACESettings.preset("authors", policy_delay=delay)
    assert (s.reset_interval, s.reset_start, s.reset_zero_based) == (interval, start, True)
    assert (s.dormancy_tau, s.dormancy_strict, s.eta_min, s.reset_init, s.target_reset) == (
        0.05, True, 0.1, "orthogonal", "own")
    assert s.causal_method == AUTHORS_CAUSAL_METHOD and s.causal_sync
    assert ACE_PRESETS["authors"]["reset_interval"] == 100_000  # the table keeps the authors' own count


def test_overrides_win_and_unknown_names_are_refused() -> None:
    assert ACESettings.preset("authors", reset_interval=7).reset_interval == 7
    with pytest.raises(TypeError, match="no field"):
        ACESettings.preset("authors", reset_intervall=7)
    with pytest.raises(ValueError, match="unknown ACE preset 'author'"):
        preset_values("author")


@pytest.mark.parametrize("field, value, words", [
    ("causal_sample_size", 5, "causal_sample_size must be >= 10"), ("reset_interval", 0, "reset_interval must be >= 1"),
    ("causal_temperature", 0.0, "causal_temperature must be > 0"), ("eta_min", 0.9, "eta_min <= eta_max"),
    ("reset_init", "xavier", "reset_init must be one of"), ("target_reset", "mine", "target_reset must be one of"),
    ("measure_every", 0, "measure_every must be >= 1"), ("dormancy_tau", float("nan"), "dormancy_tau must be >= 0"),
])
def test_bad_values_name_the_field(field: str, value: object, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        ACESettings(**{field: value})


def test_build_equals_the_hand_built_reset() -> None:
    """``build`` hands every reset setting to DormancyGuidedReset: the same seed and
    gradients give the same reset as one built by hand with the same arguments."""
    def nets() -> tuple[torch.nn.Module, torch.nn.Module, torch.optim.Optimizer, torch.optim.Optimizer]:
        torch.manual_seed(0)
        actor, critic = torch.nn.Linear(4, 3), torch.nn.Linear(5, 1)
        return actor, critic, torch.optim.Adam(actor.parameters()), torch.optim.Adam(critic.parameters())

    s = ACESettings.preset("authors", reset_interval=2, reset_start=1)
    a1, c1, ao1, co1 = nets()
    ace = s.build(3, a1, ao1, causal=False, others=[(c1, co1, [])], generator=3)
    a2, c2, ao2, co2 = nets()
    ref = DormancyGuidedReset(a2, ao2, others=[(c2, co2, [])], interval=2, start=1, tau=0.05, eta_min=0.1,
                              eta_max=0.8, strict=True, init_fn=orthogonal_init, target_init="own",
                              zero_based=True, generator=3)
    x = torch.randn(8, 4)
    for _ in range(3):
        for actor, opt in ((a1, ao1), (a2, ao2)):
            opt.zero_grad()
            actor(x).pow(2).sum().backward()
            opt.step()
        got, want = ace.after_actor_backward(), ref.step()
        assert (got is None) == (want is None)
        if got is not None and want is not None:
            assert (got.update, got.reset, got.eta) == (want.update, want.reset, want.eta)
    assert ace.history["resets"] and torch.equal(a1.weight, a2.weight) and torch.equal(c1.weight, c2.weight)
    assert ace.updates == ref.updates == 3  # one count: the reset's


def test_every_agents_config_reads_the_one_table() -> None:
    """The agents' ``--preset authors`` ACE values are ACESettings.preset('authors') for
    their policy delay (SAC 2, TD3 2, REDQ 1), and the SB3 options' the same at delay 1."""
    from ace_plug.sb3 import SB3ACEOptions, ace_settings
    from integrations.redq_ace import REDQConfig
    from integrations.sac_ace import SACConfig
    from integrations.td3_ace import TD3Config

    keys = [f.name for f in dataclasses.fields(ACESettings) if f.name not in ("measure_every", "causal_options",
                                                                              "causal_sample_size",
                                                                              "causal_interval")]
    for cfg in (SACConfig(preset="authors"), TD3Config(preset="authors"), REDQConfig(preset="authors")):
        want = ACESettings.preset("authors", policy_delay=cfg.policy_delay)
        got = cfg.ace_settings()
        assert {k: getattr(got, k) for k in keys} == {k: getattr(want, k) for k in keys}, type(cfg).__name__
        assert got.measure_every == cfg.log_every
    sb3 = ace_settings(SB3ACEOptions(preset="authors"))
    assert {k: getattr(sb3, k) for k in keys} == {k: getattr(ACESettings.preset("authors"), k) for k in keys}
    assert SACConfig().ace_settings().replace(measure_every=None) == ACESettings()


# -- ACE built from an ACESettings: its fields spelled once -----------------------------------
def _reset_values(ace: ACE) -> tuple:
    r = ace.ace_reset
    return (r.interval, r.start, r.tau, r.strict, r.eta_min, r.eta_max, r.zero_based, r.target_init, r.init_fn,
            r.measure_every)


def test_ace_from_settings_equals_ace_from_keywords() -> None:
    actor = nn.Linear(3, 4)
    opt = torch.optim.Adam(actor.parameters())
    s = ACESettings.preset("authors", reset_interval=7, causal_method="reward-row", causal_sample_size=50)
    by_settings = ACE(2, actor, opt, settings=s)
    by_build = s.build(2, actor, opt)
    by_keywords = ACE(2, actor, opt, **{f.name: getattr(s, f.name) for f in dataclasses.fields(s)})
    for ace in (by_settings, by_build, by_keywords):
        assert ace.settings == s
        assert _reset_values(ace) == (7, 5001, 0.05, True, 0.1, 0.8, True, "own", orthogonal_init, None)
        assert (ace.causal_tracker.sample_size, ace.causal_tracker.method_name, ace.causal_tracker.background) == (
            50, "reward-row", False)  # causal_sync=True: foreground
        ace.close()
    over = ACE(2, actor, opt, settings=s, reset_interval=9, eta_min=0.2)  # keywords win over settings
    assert (over.ace_reset.interval, over.ace_reset.eta_min, over.ace_reset.tau) == (9, 0.2, 0.05)
    assert ACE(2, actor, opt).settings == ACESettings()  # the paper's table by default


def test_ace_keywords_are_the_settings_fields_with_two_older_aliases() -> None:
    actor = nn.Linear(3, 4)
    ace = ACE(2, actor, causal=False, tau=0.1, strict=True)
    assert (ace.settings.dormancy_tau, ace.settings.dormancy_strict, ace.ace_reset.tau, ace.ace_reset.strict) == (
        0.1, True, 0.1, True)
    with pytest.raises(TypeError, match="dormancy_tau= or its older name tau="):
        ACE(2, actor, tau=0.1, dormancy_tau=0.2)
    with pytest.raises(TypeError, match=r"unknown ACE setting\(s\) \['reset_intervall'\].*'reset_interval'"):
        ACE(2, actor, reset_intervall=5)
    with pytest.raises(TypeError, match="settings must be an ACESettings"):
        ACE(2, actor, settings={"reset_interval": 5})


def test_a_callable_reset_init_is_the_fresh_networks_initialiser() -> None:
    calls = []

    def init(module: nn.Module) -> None:
        calls.append(type(module).__name__)
        if isinstance(module, nn.Linear):
            nn.init.zeros_(module.weight)

    actor = nn.Linear(3, 4)
    actor(torch.randn(5, 3)).pow(2).sum().backward()
    ace = ACE(2, actor, causal=False, reset_interval=1, reset_start=0, reset_init=init, eta_min=1.0, eta_max=1.0)
    assert ace.settings.init_fn is init
    event = ace.after_actor_backward()
    assert event.reset and "Linear" in calls and torch.count_nonzero(actor.weight) == 0  # eta 1: all fresh
    with pytest.raises(ValueError, match="reset_init must be one of .* or a per-module initialiser"):
        ACESettings(reset_init="xavier")


@pytest.mark.parametrize("make", [
    lambda: ACESettings(eta_min=0.9, eta_max=0.5),
    lambda: ACE(2, nn.Linear(3, 4), eta_min=0.9, eta_max=0.5),
    lambda: DormancyGuidedReset(nn.Linear(3, 4), eta_min=0.9, eta_max=0.5),
])
def test_the_eta_range_has_one_check(make) -> None:
    with pytest.raises(ValueError, match=r"needs 0 <= eta_min <= eta_max <= 1, got eta_min=0.9, eta_max=0.5"):
        make()
