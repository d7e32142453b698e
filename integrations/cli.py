"""The console commands of an installed ace-plug (``[project.scripts]`` in ``pyproject.toml``).

One command per reference agent, as CleanRL and rl-baselines3-zoo users run one script per
algorithm; each is its module's ``main``, so the flags and their ``--help`` are the script's:

============================  ==========================================
``ace-sac``                   ``python -m integrations.sac_ace``
``ace-redq``                  ``python -m integrations.redq_ace``
``ace-bac``                   ``python -m integrations.bac_ace``
``ace-td3``                   ``python -m integrations.td3_ace``
``ace-drm``                   ``python -m integrations.drm_ace``
``ace-cql``                   ``python -m integrations.cql_ace``
``ace-make-dataset``          ``python -m integrations.make_dataset``
``ace-study``                 ``python -m integrations.study``
``ace-report``                ``python -m integrations.analysis.report``
``ace-plot``                  ``python -m integrations.analysis.plot_run``
============================  ==========================================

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

__all__ = ["COMMANDS", "prog", "bac", "cql", "drm", "make_dataset", "plot", "redq", "report", "sac", "study", "td3"]

#: Console command -> (module, its entry function).
COMMANDS: dict[str, tuple[str, str]] = {
    "ace-sac": ("integrations.sac_ace", "main"),
    "ace-redq": ("integrations.redq_ace", "main"),
    "ace-bac": ("integrations.bac_ace", "main"),
    "ace-td3": ("integrations.td3_ace", "main"),
    "ace-drm": ("integrations.drm_ace", "main"),
    "ace-cql": ("integrations.cql_ace", "main"),
    "ace-make-dataset": ("integrations.make_dataset", "main"),
    "ace-study": ("integrations.study", "main"),
    "ace-report": ("integrations.analysis.report", "_main"),
    "ace-plot": ("integrations.analysis.plots", "main"),
}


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
