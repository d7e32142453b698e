"""What one suite of :func:`~integrations.common.envs.make_env` is, and its errors.

:class:`Suite` is one entry of the suite registry
(:data:`~integrations.common.envs.registry.SUITES`): how its names are written and
classified, the paper's environments of it with their shapes, whether it reports task
success (which decides ``sparse=True``), the packages and versions it needs (which the
error messages and the README's table state), and the function that builds it. The
builders receive their own entry, so their diagnostics quote the registry's pins.

This module imports nothing else of the package, so that builders and registry can both
use it.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import gymnasium as gym

__all__ = ["BuildOptions", "Builder", "Suite", "SuiteUnavailableError", "UnknownEnvironmentError"]


class SuiteUnavailableError(RuntimeError):
    """A suite's package is missing or does not work with the installed versions."""


class UnknownEnvironmentError(ValueError):
    """A name that no suite knows (neither a suite prefix nor a registered gymnasium id)."""


@dataclass(frozen=True)
class BuildOptions:
    """The options of :func:`~integrations.common.envs.make_env` that a builder uses.

    Attributes:
        max_episode_steps: truncate episodes after this many agent steps (``None``: the
            suite's own limit).
        action_repeat: control steps per agent step (DeepMind Control only).
        include_goal: append ``desired_goal`` to goal-conditioned observations.
        task_seed: seed of a fixed task (Meta-World), ``None``: the env's ``seed``.
        env_kwargs: more keyword arguments for the suite's own constructor.
        render_mode: ``"rgb_array"``: the environment renders frames (videos); ``None``: it
            need not render.
    """

    max_episode_steps: int | None = None
    action_repeat: int = 1
    include_goal: bool = False
    task_seed: int | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    render_mode: str | None = None


#: ``build(suite, name, seed, options)``: the raw environment of one suite, before
#: :func:`~integrations.common.envs.make_env`'s common wrappers.
Builder = Callable[["Suite", str, "int | None", BuildOptions], gym.Env]

_DIST_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


@dataclass(frozen=True)
class Suite:
    """One suite of the paper's benchmarks (paper, Appendix "Environment setup").

    Attributes:
        name: short suite name, as returned by :func:`~integrations.common.envs.env_suite`.
        title: what the README's table calls it.
        pattern: how its environment names are written, e.g. ``metaworld/<task>``.
        examples: the paper's environments of this suite (valid names).
        shapes: ``(observation dim, action dim)`` of each of ``examples``, in order, as
            :func:`~integrations.common.envs.make_env` builds them.
        has_success: whether its environments report ``info["success"]``: ``True``,
            ``False`` (then ``sparse=True`` needs ``success_threshold``), or ``None``
            (depends on the environment; checked when it is built and at its first step).
        extra: the ``ace-plug`` extra that installs it (``None``: the core install).
        requires: the pip requirements it needs, as that extra pins them.
        build: the function that builds its environments (see :data:`Builder`).
        prefixes: names starting with one of these belong to this suite.
        entry_points: registered gymnasium ids whose entry point starts with one of these
            belong to this suite.
    """

    name: str
    title: str
    pattern: str
    examples: tuple[str, ...]
    shapes: tuple[tuple[int, int], ...]
    has_success: bool | None
    extra: str | None
    requires: tuple[str, ...]
    build: Builder = field(repr=False, compare=False)
    prefixes: tuple[str, ...] = ()
    entry_points: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.examples:
            raise ValueError(f"suite {self.name!r} needs at least one example")
        if len(self.shapes) != len(self.examples):
            raise ValueError(
                f"suite {self.name!r} has {len(self.examples)} examples but {len(self.shapes)} shapes"
            )

    def matches(self, name: str, entry_point: str | None) -> bool:
        """Whether ``name`` (registered with ``entry_point``, or ``None``) is of this suite."""
        if self.prefixes and name.startswith(self.prefixes):
            return True
        return bool(self.entry_points and entry_point and entry_point.startswith(self.entry_points))

    def installed_versions(self) -> dict[str, str | None]:
        """The installed version of each distribution in :attr:`requires` (``None``: absent)."""
        found: dict[str, str | None] = {}
        for requirement in self.requires:
            match = _DIST_NAME.match(requirement)
            if match is None:
                continue
            dist = match.group(0)
            try:
                found[dist] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                found[dist] = None
        return found

    def install_hint(self) -> str:
        """How to install what this suite needs, with the pinned versions.

        >>> from integrations.common.envs import list_suites
        >>> list_suites()["dmc"].install_hint()
        "pip install 'ace-plug[dmc]' (dm_control>=1.0.20,<1.0.45, mujoco>=3.3,<3.12)"
        """
        target = f"ace-plug[{self.extra}]" if self.extra else "ace-plug"
        return f"pip install '{target}' ({', '.join(self.requires)})"

    def unavailable(self, problem: str) -> SuiteUnavailableError:
        """The error for ``problem``, with the installed versions and :meth:`install_hint`."""
        installed = ", ".join(
            f"{dist} {version}" if version else f"{dist} not installed"
            for dist, version in self.installed_versions().items()
        )
        return SuiteUnavailableError(f"{problem}. Installed: {installed}. Fix: {self.install_hint()}")
