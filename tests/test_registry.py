"""The one agent registry (integrations/registry.py): the console commands and the study read
it, and each agent's --population support is the agent's own word."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from integrations import cli, registry
from integrations.study.plan import agent_of

ROOT = Path(__file__).resolve().parent.parent


def test_console_commands_are_the_registrys_and_the_wheels() -> None:
    assert cli.COMMANDS == registry.commands()
    assert [c for c in cli.COMMANDS if c not in registry.TOOLS] == [a.command for a in registry.AGENTS]
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {c: "integrations.cli:main" for c in cli.COMMANDS}  # one dispatcher, the registry's names
    for agent in registry.AGENTS:
        assert cli.COMMANDS[agent.command] == (agent.module, "main") and agent.available()
        assert callable(agent.load().main) and isinstance(agent.config_class(), type)


def test_study_agents_are_the_online_ones_and_train_their_own_algos() -> None:
    assert [a.name for a in registry.study_agents()] == ["sac", "redq", "bac", "td3", "drm"]
    for agent in registry.study_agents():
        for algo in agent.algos():
            assert agent_of(algo) is agent
    assert "cql" not in {a.name for a in registry.study_agents()}
    with pytest.raises(KeyError, match="no agent named 'ppo'"):
        registry.agent_named("ppo")


def test_population_support_is_read_from_each_agent() -> None:
    supported = {a.name: a.supports_population() for a in registry.AGENTS}
    assert supported == {"sac": True, "redq": True, "bac": True, "td3": True, "drm": False, "cql": False}
    drm = registry.agent_named("drm")
    reason = drm.population_unsupported()
    assert reason and reason == drm.load().DrMAgent.POPULATION_UNSUPPORTED  # the class's own reason
    assert registry.agent_named("td3").population_unsupported() is None
