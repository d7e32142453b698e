"""ACE's settings in one home (issue 31): :class:`ace_plug.ACESettings`, the one table of
presets, and every agent's ACE built from it."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from ace_plug import ACE_PRESETS, ACESettings, DormancyGuidedReset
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
    from integrations.redq_ace import REDQConfig
    from integrations.sac_ace import SACConfig
    from integrations.sb3_ace import SB3ACEOptions, ace_settings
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
