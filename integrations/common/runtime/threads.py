"""Devices and CPU threads of a run: :func:`resolve_device` (``--device auto``) and the torch
CPU threads of ``--threads`` (:func:`choose_threads`, :func:`threads_of`, :func:`set_threads`).

``--threads auto`` (the default) picks the threads from the networks' size
(:func:`choose_threads`); the loops say so at start and record the choice in
``config.json``'s ``"resolved"``.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["resolve_device", "AUTO_THREADS_GEMM", "AUTO_THREADS_MAX", "ThreadChoice", "cpu_cores", "choose_threads",
           "threads_of", "set_threads"]

def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> cuda if available, else cpu; otherwise ``torch.device(name)``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


#: ``--threads auto``: one thread while the largest matrix product of an update (batch x
#: width x width multiply-adds, times a population's size) is at most this. Measured on the
#: project's 2-core machine under load: one thread ran 64-256 wide networks several times
#: faster than torch's default (the README's main job, 128 wide, batch 128: 15.1 s for its
#: first 3,000 steps against 82.6 s).
AUTO_THREADS_GEMM: int = 256 * 256 * 256
#: ``--threads auto``: the most threads it takes for larger products (a cap so that one run
#: does not take every core of a shared machine; not measured beyond).
AUTO_THREADS_MAX: int = 4


@dataclass(frozen=True)
class ThreadChoice:
    """The torch CPU threads of a run (:func:`choose_threads`): ``threads`` (0: torch's
    default), why, and whether ``--threads auto`` chose them (then the run says so at start
    and records them in ``config.json``'s ``"resolved"``)."""

    threads: int
    why: str
    auto: bool

    def line(self) -> str:
        """The line a run prints at start: ``threads: 1 (auto: ...)``."""
        count = f"torch's default ({torch.get_num_threads()})" if self.threads == 0 else str(self.threads)
        return f"threads: {count} ({'auto: ' if self.auto else ''}{self.why})"


def cpu_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def choose_threads(threads: int | str | float, *, device: str | torch.device = "cpu", width: int | None = None,
                   batch: int | None = None, population: int = 1, pixels: bool = False,
                   cores: int | None = None) -> ThreadChoice:
    """The torch CPU threads of ``--threads threads`` for networks ``width`` wide trained on
    batches of ``batch`` (``population`` members batched together, a pixel encoder when
    ``pixels``) on ``device``.

    A count is taken as it is (0: torch's default). ``"auto"``:

    * 1 when the networks run on an accelerator (the CPU only steps environments);
    * 1 on a CPU while ``batch * width**2 * population <= AUTO_THREADS_GEMM`` (256 wide at
      batch 256): for products this small, threads cost more in synchronisation than they
      save, and on a busy machine each waits for a core (measured: several times slower);
    * else (wider networks, larger batches, a pixel encoder's convolutions) the CPU's cores,
      at most :data:`AUTO_THREADS_MAX`; 1 when the size is not known.

    The choice depends on the configuration and the number of cores only, never on the
    machine's load of the moment, so the same command on the same machine runs the same.

    Example:
        >>> choose_threads("auto", width=128, batch=128, cores=8)
        ThreadChoice(threads=1, why='networks 128 wide, batch 128 on cpu: one thread is fastest for networks this small', auto=True)
        >>> choose_threads("auto", width=512, batch=512, cores=8).threads, choose_threads("auto", width=512, batch=512, cores=2).threads
        (4, 2)
        >>> choose_threads("auto", device="cuda", width=1024, batch=1024).threads, choose_threads(0).threads
        (1, 0)
    """
    if isinstance(threads, str):
        if threads != "auto":
            raise ValueError(f"threads must be 'auto' or an integer >= 0, got {threads!r}")
    else:
        if isinstance(threads, bool) or not float(threads).is_integer() or threads < 0:
            raise ValueError(f"threads must be 'auto' or an integer >= 0, got {threads!r}")
        count = int(threads)
        return ThreadChoice(count, "torch's default (--threads 0)" if count == 0 else "--threads", auto=False)
    kind = torch.device(device).type
    if kind != "cpu":
        return ThreadChoice(1, f"the networks run on {kind}: the CPU only steps the environments", auto=True)
    if width is None or batch is None:
        return ThreadChoice(1, "the network size is not known here", auto=True)
    size = f"networks {width} wide, batch {batch}" + (f", population {population}" if population > 1 else "")
    size += " with a pixel encoder" if pixels else ""
    if not pixels and batch * width * width * max(1, population) <= AUTO_THREADS_GEMM:
        return ThreadChoice(1, f"{size} on cpu: one thread is fastest for networks this small", auto=True)
    have = cpu_cores() if cores is None else int(cores)
    n = max(1, min(have, AUTO_THREADS_MAX))
    return ThreadChoice(n, f"{size} on cpu: {n} of the {have} cores (at most {AUTO_THREADS_MAX}); --threads 1 "
                           "may be faster on a busy machine", auto=True)


def threads_of(cfg: Any, threads: int | str | None = None) -> ThreadChoice:
    """:func:`choose_threads` of a run configuration: its ``threads`` (or ``threads`` when
    given), ``device``, ``hidden`` (the networks' width), ``batch_size``, ``population`` and
    ``obs`` (``"pixels"``: DrM's encoder), each where the configuration has it."""
    return choose_threads(
        getattr(cfg, "threads", "auto") if threads is None else threads, device=resolve_device(str(getattr(cfg, "device", "cpu"))),
        width=getattr(cfg, "hidden", None), batch=getattr(cfg, "batch_size", None),
        population=int(getattr(cfg, "population", 1)), pixels=getattr(cfg, "obs", None) == "pixels",
    )


def set_threads(threads: int | str, cfg: Any = None) -> ThreadChoice:
    """Set torch's CPU threads for ``--threads threads`` (:func:`choose_threads`; the sizes
    from ``cfg`` when given: :func:`threads_of`): ``torch.set_num_threads`` unless the choice
    is torch's default (0). An ``"auto"`` choice is printed to stderr (:meth:`ThreadChoice.line`).
    Returns the choice."""
    choice = threads_of(cfg, threads) if cfg is not None else choose_threads(threads)
    if choice.threads:
        torch.set_num_threads(choice.threads)
    if choice.auto:
        print(choice.line(), file=sys.stderr)
    return choice
