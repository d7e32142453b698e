"""Shared pytest fixtures."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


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
