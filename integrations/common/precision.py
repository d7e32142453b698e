"""``--precision {fp32,bf16,fp64,auto}``: bfloat16 matrix products in the agents' updates, every
tensor of a run in float64, or bf16 where it pays (``auto``).

With ``bf16`` the forward passes of actor, critics and targets in an agent's update run
under ``torch.autocast(device_type, dtype=torch.bfloat16)`` (the matmuls, ``baddbmm`` and
convolutions go to bfloat16; elementwise ops on float32 inputs stay float32). The networks
cast what they return back to float32 (``.float()``), so everything the update computes
from them is float32: the critic target ``y``, every loss, the log-probabilities and the
temperature. Master weights, their gradients, the Adam state and the Polyak targets stay
float32 (autocast casts a weight to bfloat16 inside the forward pass, with a differentiable
cast, so ``.grad`` is float32): gradient dormancy and the soft reset read float32
gradients. Where an update runs on the closed-form gradients (:mod:`integrations.common.analytic`,
the plan says ``bf16 matmuls``), their matrix products take the same bfloat16 operands without
autocast, and hand back float32 outputs and gradients. Acting (``agent.act``) and the causal
fit (numpy, float64) are untouched.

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

Hardware (``benchmarks/results/gemm.md``, one thread, float32 and bfloat16 alternating, best
of 5). Measured on one CPU family only: an AMD EPYC with AVX512-BF16 and no AMX. There a
bfloat16 matrix product ran 3.1x the float32 rate on a P = 16 population's 64-wide layer
(``bmm`` 16 x 128x64x64), 3.6x on a 256-wide layer at batch 256, 4.9x on a P = 8
population's 256-wide layer and 4.4x on the paper's 512-wide layer at batch 512, but 0.71x
on a single 64-wide layer at batch 128 (one 64x2 network, P = 1): bf16 pays for wide networks
and batched populations, not for one small network. A whole SAC update (512x2, batch 512,
the closed forms in bfloat16 matmuls) was about 3.7x as fast as in float32 (a rough timing,
not a results file). Intel AMX (``amx_bf16``, Sapphire Rapids and later) was not measured in
this project (it has no such CPU); :func:`bf16_is_fast` counts it as fast. On a CPU with neither AVX512-BF16 nor AMX, oneDNN
emulates bfloat16 products (converting to float32 for each) and an update is *slower* than in
float32, with the same rounding as on a fast machine. :func:`check_precision` warns once per
process and device in that case (an explicit ``--precision bf16`` only; never on an
AVX512-BF16 or AMX CPU) and on a CUDA device without bfloat16 support; it never refuses (the
numbers are the same kind, only the speed differs).

``--precision auto`` (opt-in; ``fp32`` stays the default until learning parity with fp32 is
shown) picks ``bf16`` where the device has fast bfloat16 and the update's products are large
enough for it to pay, else ``fp32`` (:func:`choose_precision`; never ``fp64``). A run
resolves it once, before its agent is built (:func:`run_precision`): the agent sees the
concrete precision, the choice and why are said on stderr at start, and ``config.json``
keeps ``"precision": "auto"`` with the choice under ``"resolved"`` (``"precision"``,
``"precision_why"``); a resumed ``auto`` run is compared by the precision it resolved to
(:mod:`integrations.common.runtime.resume`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import sys
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "PRECISIONS", "PRECISION_CHOICES", "AUTO_BF16_GEMM", "GEMM_MEASURED", "PrecisionChoice", "autocast_dtype",
    "autocast_for", "check_precision", "choose_precision", "cpu_bf16_support", "cpu_model", "bf16_is_fast",
    "default_dtype", "full_precision", "master_dtype", "precision_of", "run_precision",
]

#: The precisions an agent runs in: float32 everywhere, bfloat16 matrix products in the
#: update, or float64 everywhere (numerical reference runs).
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "fp64")
#: ``--precision`` choices: :data:`PRECISIONS` and ``auto`` (resolved to one of them, ``fp32``
#: or ``bf16``, before the agent is built: :func:`run_precision`).
PRECISION_CHOICES: tuple[str, ...] = (*PRECISIONS, "auto")

#: ``benchmarks/results/gemm.md`` (AMD EPYC, AVX512-BF16, no AMX; one thread): multiply-adds
#: of one product (batch x width x width, times the batched members), the shape, and the
#: bfloat16 rate over the float32 rate.
GEMM_MEASURED: tuple[tuple[int, str, float], ...] = (
    (128 * 64 * 64, "128x64x64 (one 64-wide layer, batch 128)", 0.71),
    (16 * 128 * 64 * 64, "bmm 16 x 128x64x64 (a P = 16 population's 64-wide layer)", 3.13),
    (256 * 256 * 256, "256^3 (a 256-wide layer, batch 256)", 3.62),
    (512 * 512 * 512, "512^3 (a 512-wide layer, batch 512)", 4.38),
)
#: ``--precision auto``: bf16 once an update's hidden products (``batch * hidden**2 *
#: population`` multiply-adds) reach this many: 2**23, the smallest product measured to pay
#: (:data:`GEMM_MEASURED`: a P = 16 population's 64-wide layer at batch 128, 3.1x fp32; also
#: a 256-wide layer at batch 128). The largest measured below it, one 64-wide layer at batch
#: 128 (2**19), ran 0.71x; between the two nothing was measured, so ``auto`` stays fp32 there.
AUTO_BF16_GEMM: int = 16 * 128 * 64 * 64

_DTYPES: dict[str, torch.dtype | None] = {"fp32": None, "bf16": torch.bfloat16, "fp64": None}
_MASTER: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.float32, "fp64": torch.float64}
_WARNED: set[str] = set()
_AUTO_UNRESOLVED = ("--precision auto is resolved before the agent is built (integrations.common.precision."
                    "run_precision); an agent runs in fp32, bf16 or fp64")


def autocast_dtype(precision: str) -> torch.dtype | None:
    """The autocast dtype of ``precision``: None for ``fp32``, ``torch.bfloat16`` for ``bf16``.

    Example:
        >>> autocast_dtype("fp32") is None, autocast_dtype("bf16")
        (True, torch.bfloat16)

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS`.
    """
    if precision == "auto":
        raise ValueError(_AUTO_UNRESOLVED)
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
    asked for where it is slower than float32: a CPU with neither AVX512-BF16 nor AMX
    (oneDNN emulates the bfloat16 products there), or a CUDA device without bfloat16
    support. No warning on an AVX512-BF16 or AMX CPU, even for networks too small to gain
    (0.71x fp32 for one 64-wide layer at batch 128 on the measured AMD EPYC: ``bf16`` was
    asked for; ``auto`` would pick fp32 there, :func:`choose_precision`).

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISIONS` (``auto`` included: it is
            resolved before an agent is built), or ``fp64`` on an MPS device (which has no
            float64).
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


@dataclass(frozen=True)
class PrecisionChoice:
    """The precision a run's agent is built with (:func:`choose_precision`): one of
    :data:`PRECISIONS`, why, and whether ``--precision auto`` chose it (then the run says so
    at start and records it in ``config.json``'s ``"resolved"``)."""

    precision: str
    why: str
    auto: bool

    def line(self) -> str:
        """The line a run prints at start: ``precision: bf16 (auto: ...)``."""
        return f"precision: {self.precision} ({'auto: ' if self.auto else ''}{self.why})"

    def record(self) -> dict[str, str]:
        """What ``config.json``'s ``"resolved"`` (and the checkpoint) keep of an ``auto``
        choice: ``{"precision", "precision_why"}``; empty for a precision given as it is."""
        return {"precision": self.precision, "precision_why": self.why} if self.auto else {}

    def apply(self, cfg: Any) -> Any:
        """``cfg`` with ``precision`` the concrete one when it says ``auto`` (a copy:
        ``dataclasses.replace``), else ``cfg`` itself: the configuration an agent is built with."""
        if getattr(cfg, "precision", None) != "auto":
            return cfg
        return dataclasses.replace(cfg, precision=self.precision)


def _measured_at(size: int) -> tuple[int, str, float]:
    """The largest product of :data:`GEMM_MEASURED` at most ``size`` (the smallest when none is)."""
    below = [m for m in GEMM_MEASURED if m[0] <= size]
    return below[-1] if below else GEMM_MEASURED[0]


def choose_precision(precision: str, *, device: torch.device | str = "cpu", width: int | None = None,
                     batch: int | None = None, population: int = 1,
                     cpu: dict[str, Any] | None = None) -> PrecisionChoice:
    """The precision of ``--precision precision`` for networks ``width`` wide trained on
    batches of ``batch`` (``population`` members batched together) on ``device``; ``cpu``:
    what the CPU offers (:func:`cpu_bf16_support`'s keys; this CPU's when None).

    ``fp32``, ``bf16`` and ``fp64`` are taken as they are. ``auto`` (opt-in) is ``bf16`` when
    both hold, else ``fp32`` (never ``fp64``):

    * the device has fast bfloat16: a CPU with AVX512-BF16 or AMX (:func:`cpu_bf16_support`,
      :func:`bf16_is_fast`), a CUDA device where ``torch.cuda.is_bf16_supported()``; other
      devices (MPS) were not measured and get fp32;
    * the update's hidden products are large enough: ``batch * width**2 * population >=``
      :data:`AUTO_BF16_GEMM` (2**23 multiply-adds). Measured on an AMD EPYC with AVX512-BF16
      (``benchmarks/results/gemm.md``): one 64-wide layer at batch 128 (2**19) ran 0.71x
      fp32, a P = 16 population of them (2**23) 3.1x, 256^3 3.6x, 512^3 4.4x. So the
      paper's 512x2 at batch 512, 256 wide at batch >= 128, and 64 wide with a population of
      16 at batch 128 take bf16; one 64- or 128-wide network at batch 128 stays fp32. The
      count is of the MLPs' products only: a pixel encoder's convolutions and the critic
      ensemble's width are not counted, and GPUs use the CPU's crossover (not measured).

    Example:
        >>> epyc = {"capability": "AVX512", "amx_bf16": False, "avx512_bf16": True}  # AVX512-BF16, no AMX
        >>> choose_precision("auto", width=512, batch=512, cpu=epyc).line()
        'precision: bf16 (auto: AVX512-BF16 CPU, networks 512 wide, batch 512: bf16 matmuls measured 4.38x fp32 at 512^3 (a 512-wide layer, batch 512))'
        >>> [choose_precision("auto", width=64, batch=128, population=p, cpu=epyc).precision for p in (1, 8, 16)]
        ['fp32', 'fp32', 'bf16']
        >>> avx2 = {"capability": "AVX2", "amx_bf16": False, "avx512_bf16": False}
        >>> choose_precision("auto", width=512, batch=512, cpu=avx2).precision, choose_precision("fp64").precision
        ('fp32', 'fp64')

    Raises:
        ValueError: ``precision`` is not one of :data:`PRECISION_CHOICES`.
    """
    if precision != "auto":
        autocast_dtype(precision)  # validates
        return PrecisionChoice(precision, "--precision", auto=False)
    device = torch.device(device)
    if device.type == "cpu":
        support = cpu_bf16_support() if cpu is None else cpu
        if not (support.get("amx_bf16") or support.get("avx512_bf16")):  # bf16_is_fast's test
            return PrecisionChoice("fp32", f"this CPU ({cpu_model()}, torch capability {support['capability']}) has "
                                           "neither AVX512-BF16 nor AMX: bfloat16 matmuls are emulated there and "
                                           "slower than fp32", auto=True)
        where = f"{'AMX' if support['amx_bf16'] else 'AVX512-BF16'} CPU"
    elif device.type == "cuda":
        if not bf16_is_fast(device):
            return PrecisionChoice("fp32", f"{device} reports no bfloat16 support", auto=True)
        where = f"{device} with bfloat16 (GPU speed-up not measured; the CPU's crossover)"
    else:
        return PrecisionChoice("fp32", f"bfloat16 speed on {device.type} is not measured", auto=True)
    if width is None or batch is None:
        return PrecisionChoice("fp32", f"{where}, but the network size is not known here", auto=True)
    p = max(1, int(population))
    size = batch * width * width * p
    shape = f"networks {width} wide, batch {batch}" + (f", population {p}" if p > 1 else "")
    _, label, ratio = _measured_at(size)
    if size >= AUTO_BF16_GEMM:
        return PrecisionChoice("bf16", f"{where}, {shape}: bf16 matmuls measured {ratio:.2f}x fp32 at {label}", auto=True)
    paying = _measured_at(AUTO_BF16_GEMM)
    return PrecisionChoice("fp32", f"{where}, but {shape}: products this small ran {ratio:.2f}x fp32 in bf16 at "
                                   f"{label}; bf16 pays from {AUTO_BF16_GEMM:,} multiply-adds per product "
                                   f"({paying[2]:.2f}x at {paying[1].split(' (')[0]})", auto=True)


def precision_of(cfg: Any) -> PrecisionChoice:
    """:func:`choose_precision` of a run configuration: its ``precision``, ``device``
    (``auto``: cuda when available), ``hidden`` (the networks' width; unknown with
    ``layers = 0``), ``batch_size`` and ``population``, each where the configuration has it.
    The same configuration on the same machine always gives the same choice (what a
    resumed run compares)."""
    from integrations.common.runtime.threads import resolve_device

    width = getattr(cfg, "hidden", None)
    if getattr(cfg, "layers", 1) == 0:
        width = None
    return choose_precision(
        str(getattr(cfg, "precision", "fp32")), device=resolve_device(str(getattr(cfg, "device", "cpu"))),
        width=width, batch=getattr(cfg, "batch_size", None), population=int(getattr(cfg, "population", 1)),
    )


@contextlib.contextmanager
def run_precision(cfg: Any) -> Iterator[PrecisionChoice]:
    """The precision of a run, resolved once before its agent is built: ``--precision auto``
    chosen (:func:`precision_of`) and said on stderr (:meth:`PrecisionChoice.line`), and
    :func:`default_dtype` of the concrete precision for the block. Build the agent (each
    member's, in a population) with :meth:`PrecisionChoice.apply` of its configuration;
    give the loop the configuration as it was (``config.json`` keeps ``"auto"``; the loop
    records the choice under ``"resolved"``).

    Example::

        with run_precision(cfg) as precision:
            agent = MyAgent(obs_dim, action_space, precision.apply(cfg), device)
            run_off_policy(agent, env, eval_env, buffer, cfg)
    """
    choice = precision_of(cfg)
    if choice.auto:
        print(choice.line(), file=sys.stderr, flush=True)
    with default_dtype(choice.precision):
        yield choice
