"""Packages that register a user's own gymnasium ids (the agents' and the study's ``--gym-packages``).

A package of one's own registers its environments with ``gymnasium.register`` when it is
imported (as rl-baselines3-zoo's ``--gym-packages`` expects)::

    # mypkg/__init__.py
    import gymnasium as gym
    gym.register("MyEnv-v0", entry_point="mypkg.envs:MyEnv")

``--gym-packages mypkg --env MyEnv-v0`` then imports ``mypkg`` before the environments are
built. Environment ids stay plain names: :func:`~integrations.common.envs.make_env` never
imports a module named in an id (gymnasium's ``"mypkg:MyEnv-v0"`` form is refused, with a
pointer to ``--gym-packages``), and nothing read from a file (a run's ``config.json``, a
checkpoint, a study spec) is ever imported: packages are imported only when a command line
(or a Python caller) names them. See :func:`import_gym_packages`.
"""

from __future__ import annotations

import importlib
import re
import sys
from collections.abc import Sequence

import gymnasium as gym

__all__ = ["GymPackageError", "check_package_names", "import_gym_packages"]

#: A dotted module name (``mypkg``, ``mypkg.envs``): no path, no file, no ``module:attr``.
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


class GymPackageError(ImportError):
    """A package of ``--gym-packages`` is not a module name or cannot be imported."""


def check_package_names(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` as a tuple, each checked to be a dotted module name.

    Raises:
        TypeError: ``names`` is a string (one name must be a sequence of one) or holds a
            non-string.
        ValueError: a name is not a module name (a path, ``module:attr``, empty).

    >>> check_package_names(["mypkg", "other.envs"])
    ('mypkg', 'other.envs')
    >>> check_package_names(["./mypkg.py"])
    Traceback (most recent call last):
        ...
    ValueError: gym package './mypkg.py' is not a module name (like mypkg or mypkg.envs): pass the package's import name, installed or on PYTHONPATH, not a path
    """
    if isinstance(names, str):
        raise TypeError(f"gym packages must be a sequence of module names, got the string {names!r}")
    out = []
    for name in names:
        if not isinstance(name, str):
            raise TypeError(f"gym package names must be strings, got {type(name).__name__} {name!r}")
        if not _MODULE.fullmatch(name):
            raise ValueError(f"gym package {name!r} is not a module name (like mypkg or mypkg.envs): pass the "
                             "package's import name, installed or on PYTHONPATH, not a path")
        out.append(name)
    return tuple(out)


def import_gym_packages(names: Sequence[str]) -> dict[str, list[str]]:
    """Import each package of ``names`` (in order), which registers its gymnasium ids.

    Returns ``{package: the gymnasium ids its import registered}`` for the packages
    imported by this call (a package imported before registers nothing new and is left out).

    Raises:
        TypeError, ValueError: a name is not a module name (:func:`check_package_names`).
        GymPackageError: a package cannot be imported (the message names it, the error, and
            the Python it was looked for in).
    """
    imported: dict[str, list[str]] = {}
    for name in check_package_names(names):
        if name in sys.modules:
            continue
        before = set(gym.registry)
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise GymPackageError(
                f"--gym-packages {name}: cannot import it ({type(err).__name__}: {err}). Install it into the Python "
                f"that runs the agent ({sys.executable}) or put the folder that holds it on PYTHONPATH"
            ) from err
        imported[name] = sorted(set(gym.registry) - before)
    return imported
