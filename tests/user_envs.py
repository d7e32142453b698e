"""A user's own environment package, written into a test's temporary folder.

:func:`write_env_package` writes a package that registers two gymnasium ids when imported
(as a user's ``mypkg`` does): ``<package>/Tiny-v0``, a 50-step Pendulum whose ``rgb_array``
frames are drawn with numpy (no OpenGL), and ``<package>/NoRender-v0``, which declares no
render mode. Importing it also appends a line to ``<folder>/imported.log``, so a test sees
whether (and in which process) the package was imported.
"""

from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import pytest

_INIT = '''
import os
from pathlib import Path

import gymnasium as gym

with open(Path(__file__).resolve().parent.parent / "imported.log", "a") as log:
    log.write(f"{{os.getpid()}}\\n")
gym.register("{name}/Tiny-v0", entry_point="{name}.envs:Tiny", max_episode_steps=50)
gym.register("{name}/NoRender-v0", entry_point="{name}.envs:NoRender", max_episode_steps=50)
'''

_ENVS = '''
import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv


class Tiny(PendulumEnv):
    """Pendulum with 32 x 32 frames: a white column where the pole points."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def render(self):
        frame = np.zeros((32, 32, 3), np.uint8)
        frame[:, int(16 + 12 * np.sin(self.state[0]))] = 255
        return frame


class NoRender(PendulumEnv):
    metadata = {"render_modes": [], "render_fps": 20}
'''


@dataclass(frozen=True)
class EnvPackage:
    """A package written by :func:`write_env_package`: its import name, the folder to put on
    ``sys.path`` / ``PYTHONPATH``, and its ids."""

    name: str
    folder: Path

    @property
    def tiny(self) -> str:
        return f"{self.name}/Tiny-v0"

    @property
    def no_render(self) -> str:
        return f"{self.name}/NoRender-v0"

    def imports(self) -> list[str]:
        """The pids of the processes that imported it, in order."""
        log = self.folder / "imported.log"
        return log.read_text().split() if log.is_file() else []


def write_env_package(root: Path) -> EnvPackage:
    """Write a fresh package (a unique name, so that no earlier import or id stands in) under ``root``."""
    name = f"acetest_{uuid.uuid4().hex[:10]}"
    pkg = root / "site" / name
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(_INIT.format(name=name))
    (pkg / "envs.py").write_text(_ENVS)
    return EnvPackage(name, root / "site")


def installed_env_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[EnvPackage]:
    """The body of a test module's ``env_package`` fixture: a package of
    :func:`write_env_package` importable in this process and its children (``sys.path`` and
    ``PYTHONPATH``); its module and ids are removed again afterwards."""
    package = write_env_package(tmp_path)
    monkeypatch.syspath_prepend(str(package.folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(package.folder), os.environ.get("PYTHONPATH")) if p))
    yield package
    for module in [m for m in sys.modules if m == package.name or m.startswith(package.name + ".")]:
        del sys.modules[module]
    for env_id in (package.tiny, package.no_render):
        gym.registry.pop(env_id, None)



#: Agent flags of a tiny SAC run on ``<name>/Tiny-v0`` (the tests add the steps they need).
TINY_FLAGS = ["--hidden", "16", "--batch-size", "16", "--eval-episodes", "1", "--no-progress", "--threads", "1",
              "--device", "cpu", "--learning-starts", "40", "--causal-sample-size", "40", "--causal-interval", "50",
              "--log-every", "50", "--buffer-size", "1000"]
