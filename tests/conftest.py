"""Shared pytest fixtures."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import torch

if TYPE_CHECKING:
    from tests.user_envs import EnvPackage


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """Run a test with one intra-op torch thread, restoring the previous count after.

    For tests that train tiny networks: on a busy 2-core machine two OpenMP threads make
    such updates about 30 times slower, not faster. Use it with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def _no_final_plots(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """In-process online runs skip their closing PNG plots (matplotlib costs 1-2 s per run on
    a busy machine, and about forty tests train in-process); a test that reads the plots says
    so with ``@pytest.mark.plots``. Subprocess runs (studies, signals, examples) draw them.
    Replaced where :meth:`~integrations.common.runtime.run.TrainingRun.summary` reads it."""
    if request.node.get_closest_marker("plots") is not None:
        return
    from integrations.common.runtime import run

    monkeypatch.setattr(run, "final_figures", lambda *args, **kwargs: {})


@pytest.fixture(scope="module")
def ray_session():
    """One embedded Ray per test module (starting it costs seconds): tests/test_study*.py."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def env_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[EnvPackage]:
    """A user's package registering ``<name>/Tiny-v0`` and ``<name>/NoRender-v0``, on
    ``sys.path`` for the test (tests/user_envs.py)."""
    from tests.user_envs import installed_env_package

    yield from installed_env_package(tmp_path, monkeypatch)


@pytest.fixture(scope="module")
def pendulum_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small random Pendulum dataset in D4RL format, made by the project's command."""
    from integrations.make_dataset import MakeDatasetConfig, make_dataset

    path = tmp_path_factory.mktemp("data") / "data.npz"
    make_dataset(MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=400, seed=1, minari_id="none",
                                   d4rl_path=str(path), ref_min=-1500.0, ref_max=-150.0, progress=False))
    return path
