"""``--precision {fp32,bf16,fp64}``: bfloat16 forward passes in the agents' updates, or every
tensor of a run in float64.

With ``bf16`` the forward passes of actor, critics and targets in an agent's update run
under ``torch.autocast(device_type, dtype=torch.bfloat16)`` (the matmuls, ``baddbmm`` and
convolutions go to bfloat16; elementwise ops on float32 inputs stay float32). The networks
cast what they return back to float32 (``.float()``), so everything the update computes
from them is float32: the critic target ``y``, every loss, the log-probabilities and the
temperature. Master weights, their gradients, the Adam state and the Polyak targets stay
float32 (autocast casts a weight to bfloat16 inside the forward pass, with a differentiable
cast, so ``.grad`` is float32): gradient dormancy and the soft reset read float32
gradients. Acting (``agent.act``) and the causal fit (numpy, float64) are untouched.

With ``fp32`` (the default) :func:`autocast_for` is a ``contextlib.nullcontext``: the float32
code path is the one before this module existed, bit for bit.

With ``fp64`` the run builds and trains every network, target, optimiser state, temperature
and loss in float64 (:func:`default_dtype` makes float64 torch's default dtype for the run,
and the agents cast inputs to it). The replay buffer and the environment interface keep
their float32 storage (an exact, CPU-independent rounding). Use it for numerical reference
runs: float32 kernels of different CPU families (AVX2, AVX-512, AMX) round differently,
and a few hundred updates amplify that to differences of several percent, while in float64
the same differences stay near 1e-12 (``tests/test_numbers_unchanged.py`` relies on it).
About 2x slower than fp32 on a CPU; MPS has no float64.

Hardware. bfloat16 matmuls are fast on CPUs with AMX (Intel Sapphire Rapids and later:
``amx_bf16``), on CPUs with AVX512-BF16 (measured on an AMD EPYC without AMX, one thread,
``benchmarks/results/gemm.md``: 3.1-4.9x the float32 rate on a P = 16 population's 64-wide
layer, a 256-wide layer at batch 256 and the paper's 512-wide layer at batch 512, but 0.71x on
one 64-wide layer at batch 128) and on current GPUs. Today's ``--precision bf16`` runs
on autocast and autograd, whose overhead eats that gain at small widths. On a CPU with
neither AMX nor AVX512-BF16, oneDNN emulates them (converting to float32 for each product)
and an update is *slower* than in float32, with the same rounding as on a fast machine. :func:`check_precision` warns once per process and device in those cases
and on a CUDA device without bfloat16 support; it never refuses (the numbers are the same
kind, only the speed differs).
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "PRECISIONS", "autocast_dtype", "autocast_for", "check_precision", "cpu_bf16_support", "cpu_model",
    "bf16_is_fast", "default_dtype", "full_precision", "master_dtype",
]

#: ``--precision`` choices: float32 everywhere, bfloat16 autocast in the update's forward passes,
#: or float64 everywhere (numerical reference runs).
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "fp64")

_DTYPES: dict[str, torch.dtype | None] = {"fp32": None, "bf16": torch.bfloat16, "fp64": None}
_MASTER: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.float32, "fp64": torch.float64}
_WARNED: set[str] = set()


def autocast_dtype(precision: str) -> torch.dtype | None:
    """The autocast dtype of ``precision``: None for ``fp32``, ``torch.bfloat16`` for ``bf16``.

    Example:
        >>> autocast_dtype("fp32") is None, autocast_dtype("bf16")
        (True, torch.bfloat16)

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`.
    """
    try:
        return _DTYPES[precision]
    except (KeyError, TypeError):
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}") from None


def master_dtype(precision: str) -> torch.dtype:
    """The dtype of the weights, optimiser state, targets and losses under ``precision``:
    float64 for ``fp64``, float32 otherwise (``bf16`` autocasts only the forward passes).

    Example:
        >>> master_dtype("fp32"), master_dtype("bf16"), master_dtype("fp64")
        (torch.float32, torch.float32, torch.float64)

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`.
    """
    autocast_dtype(precision)  # validates
    return _MASTER[precision]


@contextlib.contextmanager
def default_dtype(precision: str) -> Iterator[torch.dtype]:
    """Make :func:`master_dtype` torch's default dtype inside the block (a whole run), and
    restore the previous default after it, also on an error.

    Networks built inside the block (``nn.Linear``, ``torch.tensor(1.5)``) get that dtype;
    the agents cast observations and sampled batches to ``torch.get_default_dtype()``.

    Example:
        >>> with default_dtype("fp64"):
        ...     torch.nn.Linear(2, 1).weight.dtype
        torch.float64
        >>> torch.get_default_dtype()
        torch.float32
    """
    dtype = master_dtype(precision)
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield dtype
    finally:
        torch.set_default_dtype(previous)


def full_precision(x: torch.Tensor) -> torch.Tensor:
    """``x`` in float32 when it is a reduced-precision autocast output (bfloat16/float16),
    else ``x`` itself: what a network returns under ``--precision bf16`` becomes float32,
    while float32 (a no-op, the same tensor) and float64 (``fp64``) outputs pass unchanged.

    Example:
        >>> full_precision(torch.ones(2, dtype=torch.bfloat16)).dtype, full_precision(torch.ones(2, dtype=torch.float64)).dtype
        (torch.float32, torch.float64)
    """
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return set(line.split(":", 1)[1].split())
    return set()


@functools.cache
def cpu_bf16_support() -> dict[str, Any]:
    """What this CPU offers bfloat16 matmuls: ``{"capability": torch's vector ISA
    (``torch.backends.cpu.get_cpu_capability()``), "amx_bf16": bool, "avx512_bf16": bool}``.

    AMX and AVX512-BF16 are read from torch's own probes (``torch.cpu._is_amx_tile_supported``,
    ``torch.cpu._is_avx512_bf16_supported``) where this torch has them, else from the
    ``/proc/cpuinfo`` flags ``amx_bf16`` / ``avx512_bf16`` (False where neither says).
    """
    flags = _cpu_flags()

    def probe(name: str, flag: str) -> bool:
        fn: Callable[[], bool] | None = getattr(torch.cpu, name, None)
        if fn is not None:
            try:
                return bool(fn())
            except RuntimeError:  # pragma: no cover - a torch built without the probe
                pass
        return flag in flags

    return {
        "capability": str(torch.backends.cpu.get_cpu_capability()),
        "amx_bf16": probe("_is_amx_tile_supported", "amx_bf16") or "amx_bf16" in flags,
        "avx512_bf16": probe("_is_avx512_bf16_supported", "avx512_bf16"),
    }


@functools.cache
def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def bf16_is_fast(device: torch.device | str) -> bool:
    """Whether bfloat16 matmuls have hardware support on ``device``: AMX or AVX512-BF16 on
    a CPU, ``torch.cuda.is_bf16_supported()`` on CUDA; True for other device types (not
    checked)."""
    device = torch.device(device)
    if device.type == "cpu":
        support = cpu_bf16_support()
        return bool(support["amx_bf16"] or support["avx512_bf16"])
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return True


def check_precision(precision: str, device: torch.device | str) -> None:
    """Validate ``precision`` and warn (once per process and device type) when ``bf16`` is
    asked for where it is slower than float32 (see the module docstring).

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`, or ``fp64`` on an MPS
            device (which has no float64).
    """
    if master_dtype(precision) == torch.float64 and torch.device(device).type == "mps":
        raise ValueError("--precision fp64: MPS devices have no float64; use --device cpu or --precision fp32")
    if autocast_dtype(precision) is None:
        return
    device = torch.device(device)
    if device.type in _WARNED or bf16_is_fast(device):
        return
    _WARNED.add(device.type)
    if device.type == "cpu":
        why = (f"this CPU ({cpu_model()}, torch capability {cpu_bf16_support()['capability']}) has neither AMX "
               "(amx_bf16) nor AVX512-BF16, so oneDNN emulates bfloat16 matmuls and updates run slower than in fp32")
    else:
        why = f"{device} reports no bfloat16 support, so bf16 updates may be slower than fp32 or fail"
    warnings.warn(f"--precision bf16: {why}; the results are still bf16-autocast results. Use --precision fp32 "
                  "for speed here.", RuntimeWarning, stacklevel=2)


def autocast_for(precision: str, device: torch.device | str) -> contextlib.AbstractContextManager[Any]:
    """The context of an update's forward passes: ``torch.autocast(device.type,
    dtype=torch.bfloat16)`` for ``bf16``, ``contextlib.nullcontext()`` for ``fp32`` (so the
    float32 path is literally unchanged).

    Example:
        >>> import torch
        >>> with autocast_for("bf16", "cpu"):
        ...     y = torch.nn.Linear(4, 3)(torch.ones(2, 4))
        >>> y.dtype, y.float().dtype
        (torch.bfloat16, torch.float32)
        >>> with autocast_for("fp32", "cpu"):
        ...     torch.nn.Linear(4, 3)(torch.ones(2, 4)).dtype
        torch.float32

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`.
    """
    dtype = autocast_dtype(precision)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=dtype)
