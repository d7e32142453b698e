"""The one list of reference agents and console commands: the study and ``integrations.cli`` read it.

Each :class:`Agent` names its module (run as ``python -m <module>``), its console command
(``ace-<name>``), its config dataclass and agent class, and whether the study runs it
(``study``: the online agents; CQL trains from a dataset). What an agent trains and what it
can batch are read from the agent's own module, not kept here: its ``--algo`` values from
the module's ``ALGOS`` table (:meth:`Agent.algos`), its ``--population`` support from the
agent class's ``POPULATION_UNSUPPORTED`` (:meth:`Agent.population_unsupported`). A new agent is one entry of :data:`AGENTS`; a new
variant in an agent file needs no change here.

:data:`TOOLS` are the other console commands (datasets, the study, its report, a run's
plots). Nothing here imports an agent until one of its methods is called.

Example:
    >>> [a.command for a in AGENTS]
    ['ace-sac', 'ace-redq', 'ace-bac', 'ace-td3', 'ace-drm', 'ace-cql']
    >>> agent_named("drm").module
    'integrations.drm_ace'
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
from dataclasses import dataclass
from types import ModuleType

__all__ = ["Agent", "AGENTS", "TOOLS", "RegistryError", "agent_named", "algo_table", "commands", "study_agents"]


class RegistryError(LookupError):
    """An agent module does not say what it trains, or two agents claim one algorithm."""


@dataclass(frozen=True)
class Agent:
    """One reference agent: where it lives and how it is started."""

    #: Short name: the console command is ``ace-<name>``.
    name: str
    #: The agent's module (``python -m <module>``; its ``main(argv)`` is the command).
    module: str
    #: Its config dataclass (the flags), in ``module``.
    config: str
    #: Its agent class, in ``module`` (``POPULATION_UNSUPPORTED`` is read from it).
    agent_class: str
    #: Whether the study command runs it (an online agent).
    study: bool = True

    @property
    def command(self) -> str:
        """The console command (``[project.scripts]`` in ``pyproject.toml``)."""
        return f"ace-{self.name}"

    def available(self) -> bool:
        """Whether the module is there (a partial checkout may leave an agent out)."""
        return importlib.util.find_spec(self.module) is not None

    def load(self) -> ModuleType:
        """The agent's module (imported on first call)."""
        return importlib.import_module(self.module)

    def config_class(self) -> type:
        """The config dataclass."""
        cls: type = getattr(self.load(), self.config)
        return cls

    def algos(self) -> tuple[str, ...]:
        """The ``--algo`` values of this agent: its module's ``ALGOS`` table, else the keys of
        ``VARIANTS``, else the ``choices`` of its config's ``algo`` field.

        Raises:
            RegistryError: the module has none of them.
        """
        mod = self.load()
        table = tuple(getattr(mod, "ALGOS", None) or getattr(mod, "VARIANTS", None) or ())
        if not table:
            fields = {f.name: f for f in dataclasses.fields(self.config_class())}
            table = tuple(fields["algo"].metadata.get("choices", ())) if "algo" in fields else ()
        if not table:
            raise RegistryError(f"{self.module} has no ALGOS / VARIANTS table nor choices on its algo flag")
        return tuple(str(a) for a in table)

    def population_unsupported(self) -> str | None:
        """Why this agent cannot train a ``--population`` (None: it can).

        Read from the agent class itself: its ``POPULATION_UNSUPPORTED`` reason
        (:class:`integrations.common.agent.DeclaredState`; a class without the attribute
        is not batched).
        """
        cls = getattr(self.load(), self.agent_class)
        if not hasattr(cls, "POPULATION_UNSUPPORTED"):
            return f"{cls.__name__} does not declare POPULATION_UNSUPPORTED"
        reason = cls.POPULATION_UNSUPPORTED
        return None if reason is None else str(reason)

    def supports_population(self) -> bool:
        """Whether ``--population`` batches several seeds of this agent in one process."""
        return self.population_unsupported() is None


#: Every reference agent, in the order of the console commands.
AGENTS: tuple[Agent, ...] = (
    Agent("sac", "integrations.sac_ace", "SACConfig", "SACAgent"),
    Agent("redq", "integrations.redq_ace", "REDQConfig", "REDQAgent"),
    Agent("bac", "integrations.bac_ace", "BACConfig", "BACAgent"),
    Agent("td3", "integrations.td3_ace", "TD3Config", "TD3Agent"),
    Agent("drm", "integrations.drm_ace", "DrMConfig", "DrMAgent"),
    Agent("cql", "integrations.cql_ace", "CQLConfig", "CQLAgent", study=False),
)

#: The console commands that are not an agent: command -> (module, its entry function).
TOOLS: dict[str, tuple[str, str]] = {
    "ace-make-dataset": ("integrations.make_dataset", "main"),
    "ace-study": ("integrations.study", "main"),
    "ace-report": ("integrations.analysis.report", "_main"),
    "ace-plot": ("integrations.analysis.plots", "main"),
}


def commands() -> dict[str, tuple[str, str]]:
    """Every console command -> (module, its entry function): the agents' ``main``, then :data:`TOOLS`."""
    return {**{a.command: (a.module, "main") for a in AGENTS}, **TOOLS}


def agent_named(name: str) -> Agent:
    """The agent called ``name`` (``"sac"``, ``"drm"``, ...).

    Raises:
        KeyError: no agent has that name.
    """
    for agent in AGENTS:
        if agent.name == name:
            return agent
    raise KeyError(f"no agent named {name!r}; choose from {[a.name for a in AGENTS]}")


def study_agents() -> tuple[Agent, ...]:
    """The agents the study runs whose module is there."""
    return tuple(a for a in AGENTS if a.study and a.available())


@functools.cache
def algo_table() -> dict[str, Agent]:
    """``--algo`` value -> the study agent that trains it, from every agent's own table.

    Raises:
        RegistryError: two agents claim the same algorithm name.
    """
    table: dict[str, Agent] = {}
    for agent in study_agents():
        for algo in agent.algos():
            if algo in table:
                raise RegistryError(f"algorithm {algo!r} is claimed by both {table[algo].module} and {agent.module}")
            table[algo] = agent
    return table
