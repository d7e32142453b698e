"""The console commands of an installed ace-plug (``[project.scripts]`` in ``pyproject.toml``).

One command per reference agent, as CleanRL and rl-baselines3-zoo users run one script per
algorithm, and one per tool; both lists are :mod:`integrations.registry`'s
(:data:`~integrations.registry.AGENTS`: ``ace-sac`` is ``python -m integrations.sac_ace``, and
so on; :data:`~integrations.registry.TOOLS`: ``ace-make-dataset``, ``ace-study``,
``ace-report``, ``ace-plot``). Each command is its module's ``main``, so the flags and their
``--help`` are the script's.

The installer's wrapper calls ``sys.exit(command())``: an agent's ``main`` returns its run
summary (a dict), which ``sys.exit`` would print and turn into status 1, so each command
here returns an exit status instead. A module is imported only when its command runs
(``ace-sac --help`` does not import the study's or DrM's dependencies).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

from integrations.registry import commands

__all__ = ["COMMANDS", "prog", "bac", "cql", "drm", "make_dataset", "plot", "redq", "report", "sac", "study", "td3"]

#: Console command -> (module, its entry function), from :mod:`integrations.registry`.
COMMANDS: dict[str, tuple[str, str]] = commands()


def prog(module_form: str) -> str:
    """The program name of a parser's usage line: the console command when one runs
    (``ace-study``), else ``module_form`` (``python -m integrations.study``).

    >>> prog("python -m integrations.study") in ("python -m integrations.study", Path(sys.argv[0]).name)
    True
    """
    name = Path(sys.argv[0]).name
    return name if name in COMMANDS else module_form


def _run(command: str, argv: Sequence[str] | None) -> int:
    """Call ``command``'s entry function on ``argv``; its int result, else 0 (it returned normally)."""
    module, name = COMMANDS[command]
    result = getattr(importlib.import_module(module), name)(argv)
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def sac(argv: Sequence[str] | None = None) -> int:
    """``ace-sac``: SAC, ACE and their ablations (:mod:`integrations.sac_ace`)."""
    return _run("ace-sac", argv)


def redq(argv: Sequence[str] | None = None) -> int:
    """``ace-redq``: REDQ with ACE (:mod:`integrations.redq_ace`)."""
    return _run("ace-redq", argv)


def bac(argv: Sequence[str] | None = None) -> int:
    """``ace-bac``: BAC with ACE (:mod:`integrations.bac_ace`)."""
    return _run("ace-bac", argv)


def td3(argv: Sequence[str] | None = None) -> int:
    """``ace-td3``: TD3, ACE-TD3 and TD3 + reset (:mod:`integrations.td3_ace`)."""
    return _run("ace-td3", argv)


def drm(argv: Sequence[str] | None = None) -> int:
    """``ace-drm``: DrM with ACE, pixels or states (:mod:`integrations.drm_ace`)."""
    return _run("ace-drm", argv)


def cql(argv: Sequence[str] | None = None) -> int:
    """``ace-cql``: offline CQL with ACE (:mod:`integrations.cql_ace`)."""
    return _run("ace-cql", argv)


def make_dataset(argv: Sequence[str] | None = None) -> int:
    """``ace-make-dataset``: offline datasets for ``ace-cql`` (:mod:`integrations.make_dataset`)."""
    return _run("ace-make-dataset", argv)


def study(argv: Sequence[str] | None = None) -> int:
    """``ace-study``: algorithms x environments x seeds and their report (:mod:`integrations.study`)."""
    return _run("ace-study", argv)


def report(argv: Sequence[str] | None = None) -> int:
    """``ace-report``: a study's report rebuilt from its run folders (:mod:`integrations.analysis.report`)."""
    return _run("ace-report", argv)


def plot(argv: Sequence[str] | None = None) -> int:
    """``ace-plot``: a run folder's figures redrawn (:mod:`integrations.analysis.plot_run`)."""
    return _run("ace-plot", argv)
