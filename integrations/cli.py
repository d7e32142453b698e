"""The console commands of an installed ace-plug (``[project.scripts]`` in ``pyproject.toml``).

One command per reference agent, as CleanRL and rl-baselines3-zoo users run one script per
algorithm, and one per tool; both lists are :mod:`integrations.registry`'s
(:data:`~integrations.registry.AGENTS`: ``ace-sac`` is ``python -m integrations.sac_ace``, and
so on; :data:`~integrations.registry.TOOLS`: ``ace-make-dataset``, ``ace-study``,
``ace-report``, ``ace-plot``). Each command is its module's ``main``, so the flags and their
``--help`` are the script's.

Every command of ``[project.scripts]`` is this module's :func:`main`, which runs the
registry's entry for the name it was started under (``ace-sac`` -> ``integrations.sac_ace:main``):
a new agent or tool gets its command by its registry entry and one line in ``pyproject.toml``
(``tests/test_registry.py`` checks the two lists are equal), no function here.

The installer's wrapper calls ``sys.exit(main())``: an agent's ``main`` returns its run
summary (a dict), which ``sys.exit`` would print and turn into status 1, so :func:`run`
returns an exit status instead. A module is imported only when its command runs
(``ace-sac --help`` does not import the study's or DrM's dependencies).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from integrations.registry import commands

__all__ = ["COMMANDS", "command_name", "main", "prog", "run"]

#: Console command -> (module, its entry function), from :mod:`integrations.registry`.
COMMANDS: dict[str, tuple[str, str]] = commands()


def prog(module_form: str) -> str:
    """The program name of a parser's usage line: the console command when one runs
    (``ace-study``), else ``module_form`` (``python -m integrations.study``).

    >>> prog("python -m integrations.study") in ("python -m integrations.study", command_name(sys.argv[0]))
    True
    """
    name = command_name(sys.argv[0])
    return name if name in COMMANDS else module_form


def run(command: str, argv: Sequence[str] | None = None) -> int:
    """Call ``command``'s entry function on ``argv``; its int result, else 0 (it returned normally).

    Raises:
        KeyError: ``command`` is no console command of the registry.
    """
    module, name = COMMANDS[command]
    result = getattr(importlib.import_module(module), name)(argv)
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def command_name(argv0: str) -> str:
    """The console command a process was started as: the file name of ``argv[0]`` without
    the ``.exe`` / ``-script.py`` that Windows launchers add.

    >>> command_name("/venv/bin/ace-sac"), command_name(r"C:\\venv\\Scripts\\ace-study.exe")
    ('ace-sac', 'ace-study')
    """
    name = argv0.replace("\\", "/").rsplit("/", 1)[-1]
    for suffix in (".exe", "-script.py", ".py"):
        name = name.removesuffix(suffix)
    return name


def main(argv: Sequence[str] | None = None) -> int:
    """Every console command: run the registry's entry of the name this process runs as.

    Raises:
        SystemExit: started under a name that is no console command (e.g. a renamed script).
    """
    command = command_name(sys.argv[0])
    if command not in COMMANDS:
        raise SystemExit(f"integrations.cli.main runs a console command ({', '.join(sorted(COMMANDS))}); "
                         f"started as {sys.argv[0]!r}")
    return run(command, argv)
