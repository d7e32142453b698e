"""Crash-safe checkpoints that load without unpickling code.

A checkpoint is written by :func:`save_checkpoint` with ``torch.save`` into a temporary
file that is renamed over the old one (a crash while writing leaves the previous
checkpoint intact), and read back by :func:`load_checkpoint` with
``torch.load(weights_only=True)``: the restricted unpickler of PyTorch, which rebuilds
tensors, numbers, strings, bytes, ``None`` and dict / OrderedDict / list / tuple / set
containers and nothing else, so a crafted ``checkpoint.pt`` cannot run code on
``--resume`` (a plain ``torch.load`` would call whatever callable the pickle names).

What the agents put in a checkpoint beyond that (replay buffers and the causal tracker's
D_c as numpy arrays, numpy's RNG state tuples, numpy scalars) is encoded on save into
plain data and decoded on load, bit for bit and type for type:

* ``np.ndarray`` (numeric, bool or string dtype) -> ``{"__ace_plug__": "ndarray",
  "dtype": "<f4", "shape": [...], "data": <uint8 tensor of the raw bytes>}``;
* numpy scalars (``np.float32(1.5)``, ``np.int64(3)``) -> the same with ``"npscalar"``;
* a dict that happens to have the key ``"__ace_plug__"`` -> ``{"__ace_plug__": "dict",
  "items": [[key, value], ...]}``.

Python's RNG state (tuples of ints), ``np.random.Generator.bit_generator.state`` (dicts
with 128-bit ints for PCG64) and ``dataclasses.asdict`` configurations need no encoding.
Anything else (a dataclass instance, a callable, an arbitrary object) is refused at save
time with a ``TypeError`` naming where it sits, rather than written into a file that
could not be loaded safely. The file holds ``{"format": "ace-plug-checkpoint",
"version": 1, "state": ...}``; files without that marker are refused on load.
"""

from __future__ import annotations

import errno
import os
import pickle
import random
import shutil
import warnings
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "load_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]

#: The marker in every file written by :func:`save_checkpoint`.
CHECKPOINT_FORMAT = "ace-plug-checkpoint"
#: Version of the layout (bumped when the encoding changes; older files are still read).
CHECKPOINT_VERSION = 1

_TAG = "__ace_plug__"
_ARRAY_KINDS = "biufcSU"  # bool, signed/unsigned int, float, complex, bytes, unicode
_PLAIN = (type(None), bool, int, float, complex, str, bytes, torch.dtype, torch.device, torch.Size)
_RECREATE = "it was written by an older ace-plug or not by ace-plug; re-create it (or start afresh without --resume)"


class CheckpointError(ValueError):
    """A checkpoint file that exists but cannot be used: empty, corrupt, foreign, unsafe."""


def rng_state() -> dict[str, Any]:
    """Python, numpy (global) and torch RNG states (CUDA too when available)."""
    state: dict[str, Any] = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` captured."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ------------------------------------------------------------------------- encoding
def _encode_array(arr: np.ndarray[Any, Any], where: str, kind: str) -> dict[str, Any]:
    if arr.dtype.kind not in _ARRAY_KINDS or arr.dtype.fields is not None:
        raise TypeError(
            f"checkpoint entry {where} is a numpy array of dtype {arr.dtype}: only numeric, bool and "
            "string arrays can be stored (object arrays would need pickle)"
        )
    flat = np.ascontiguousarray(arr).reshape(-1)
    return {_TAG: kind, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": torch.from_numpy(flat.view(np.uint8))}


def _encode(obj: Any, where: str) -> Any:
    """``obj`` as plain data that ``torch.load(weights_only=True)`` rebuilds (see the module
    docstring); containers whose content needs no change are returned as they are."""
    if isinstance(obj, torch.Tensor) or type(obj) in _PLAIN:
        return obj
    if isinstance(obj, np.ndarray):
        return _encode_array(obj, where, "ndarray")
    if isinstance(obj, np.generic):
        return _encode_array(np.asarray(obj), where, "npscalar")
    if type(obj) in (dict, OrderedDict):
        for key in obj:
            if type(key) not in _PLAIN:
                raise TypeError(f"checkpoint entry {where} has a key {key!r} of type {type(key).__name__}: "
                                "keys must be str, int, float, bool or None")
        items = [(k, _encode(v, f"{where}[{k!r}]")) for k, v in obj.items()]
        if _TAG in obj:
            return {_TAG: "dict", "items": [[k, v] for k, v in items]}
        if all(new is old for (_, new), old in zip(items, obj.values(), strict=True)):
            return obj
        out = type(obj)(items)
        if type(obj) is OrderedDict and hasattr(obj, "_metadata"):  # nn.Module.state_dict()
            out._metadata = obj._metadata
        return out
    if type(obj) in (list, tuple, set, frozenset):
        items = [_encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        if all(new is old for new, old in zip(items, obj, strict=True)):
            return obj
        return type(obj)(items)
    raise TypeError(
        f"checkpoint entry {where} is a {type(obj).__module__}.{type(obj).__qualname__}: a checkpoint holds "
        "only tensors, numpy arrays and scalars, numbers, strings, bytes, None and dict/list/tuple/set of them "
        "(so that it loads with torch.load(weights_only=True)); convert it in the state_dict() that returns it "
        "(a dataclass: dataclasses.asdict)"
    )


def _decode(obj: Any, path: Path) -> Any:
    if type(obj) in (dict, OrderedDict):
        if _TAG in obj:
            kind = obj[_TAG]
            if kind in ("ndarray", "npscalar"):
                try:
                    dtype = np.dtype(obj["dtype"])
                    if dtype.kind not in _ARRAY_KINDS:
                        raise TypeError(f"dtype {dtype} is not allowed")
                    data = obj["data"].detach().cpu().numpy()
                    shape = tuple(int(n) for n in obj["shape"])
                    arr = data.view(dtype).reshape(shape)
                except (KeyError, TypeError, ValueError, AttributeError) as exc:
                    raise CheckpointError(f"{path}: a stored numpy array is damaged ({type(exc).__name__}: {exc})") from exc
                return arr[()] if kind == "npscalar" else arr
            if kind == "dict":
                return {k: _decode(v, path) for k, v in obj["items"]}
            raise CheckpointError(f"{path}: unknown encoded entry {kind!r} (written by a newer ace-plug?)")
        items = [(k, _decode(v, path)) for k, v in obj.items()]
        if all(new is old for (_, new), old in zip(items, obj.values(), strict=True)):
            return obj
        out = type(obj)(items)
        if hasattr(obj, "_metadata"):
            out._metadata = obj._metadata
        return out
    if type(obj) in (list, tuple, set, frozenset):
        items = [_decode(v, path) for v in obj]
        if all(new is old for new, old in zip(items, obj, strict=True)):
            return obj
        return type(obj)(items)
    return obj


# ---------------------------------------------------------------------------- save
def _no_space(exc: BaseException) -> bool:
    """Whether ``exc`` (or what it was raised from) is a full disk or quota."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            return True
        if "No space left on device" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__  # type: ignore[assignment]
    return False


def _mount_point(path: Path) -> Path:
    path = path.resolve()
    while not os.path.ismount(path) and path.parent != path:
        path = path.parent
    return path


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> Path:
    """Write ``state`` with ``torch.save`` to ``<path>.tmp``, fsync it, then rename it over ``path``.

    ``state`` is encoded as the module docstring says (numpy arrays and scalars become
    tagged tensors; anything that would need pickle is refused), so that
    :func:`load_checkpoint` can read it with ``torch.load(weights_only=True)``.
    A crash while writing leaves the previous checkpoint intact; on any failure the
    temporary file is removed.

    Raises:
        TypeError: ``state`` holds something a safe load could not rebuild (the message
            names the entry, e.g. ``state['agent']['history'][0]``).
        OSError: ``errno.ENOSPC`` "no space left on <mount point> ... while writing the
            checkpoint <path>" when the disk (or quota) is full; other write errors as raised.
    """
    path = Path(path)
    payload = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "state": _encode(state, "state")}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        if _no_space(exc):
            mount = _mount_point(path.parent)
            try:
                free = f"{shutil.disk_usage(path.parent).free / 2**20:.1f} MiB free"
            except OSError:
                free = "free space unknown"
            raise OSError(
                errno.ENOSPC,
                f"no space left on {mount} ({free}) while writing the checkpoint {path}: the partial "
                f"{tmp.name} was removed and the previous checkpoint, if any, is untouched; free some space "
                "or write the run elsewhere (--out)",
                str(path),
            ) from exc
        raise
    return path


# ---------------------------------------------------------------------------- load
def _unsafe_reason(exc: BaseException) -> str:
    """The line of torch's weights-only refusal that names what the file wanted to run."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if "Unsupported" in ln or "GLOBAL" in ln:
            return ln[:300]
    return lines[0][:300] if lines else type(exc).__name__


def load_checkpoint(
    path: str | os.PathLike[str],
    map_location: str | torch.device = "cpu",
    require: Iterable[str] = (),
) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`, refusing what it cannot load safely.

    The file is read with ``torch.load(weights_only=True)``: a pickle that names any
    callable or class beyond plain data and tensors is refused, never executed.

    Args:
        path: the checkpoint file.
        map_location: where tensors go (``torch.load``'s argument).
        require: top-level keys the caller needs (e.g. ``("agent", "step")``); a missing
            one raises :class:`CheckpointError` naming the file and the keys.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is empty, truncated or corrupt, not a torch file, not an
            ace-plug checkpoint (no ``format`` marker: an older ace-plug wrote numpy
            pickles), holds objects it will not unpickle, or lacks a required key.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}: nothing to resume")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): a write cut short or not a checkpoint; "
                              "delete it or start afresh without --resume")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. "Detected pickle protocol 4" on a foreign pickle
            payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        reason = _unsafe_reason(exc)
        if "GLOBAL" in reason:
            raise CheckpointError(
                f"checkpoint {path} holds Python objects beyond tensors and plain data ({reason}); it will not be "
                f"unpickled, since unpickling can run arbitrary code. If you did not craft it, {_RECREATE}"
            ) from None
        raise CheckpointError(
            f"checkpoint {path} is not a torch checkpoint that loads as plain data ({reason}): corrupt, a plain "
            f"pickle or not a checkpoint; it will not be unpickled. {_RECREATE[0].upper() + _RECREATE[1:]}"
        ) from None
    except (EOFError, RuntimeError, ValueError, OSError, AttributeError, IndexError, KeyError, TypeError) as exc:
        raise CheckpointError(
            f"checkpoint {path} is not a readable torch file ({type(exc).__name__}: {str(exc)[:300]}): truncated, "
            f"corrupt or not a checkpoint; {_RECREATE}"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        what = f"a dict with keys {sorted(map(str, payload))[:10]}" if isinstance(payload, dict) else f"a {type(payload).__name__}"
        raise CheckpointError(f"{path} is a torch file but not an ace-plug checkpoint (it holds {what}, without the "
                              f"{CHECKPOINT_FORMAT!r} marker): {_RECREATE}")
    version = payload.get("version")
    if not isinstance(version, int) or version > CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path} has layout version {version!r}; this ace-plug reads up to "
                              f"{CHECKPOINT_VERSION}: upgrade ace-plug to resume it")
    state = _decode(payload.get("state"), path)
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(state).__name__}, not a dict of state")
    missing = [k for k in require if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {missing} (it has {sorted(map(str, state))}): it was not "
                              "written by this kind of run")
    return state
