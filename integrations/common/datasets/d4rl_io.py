"""D4RL-format files: load one (:func:`load_d4rl`), write one (:func:`save_d4rl`).

* :func:`load_d4rl` reads a D4RL-format ``.hdf5`` / ``.h5`` / ``.npz`` file. When
  ``next_observations`` is missing (D4RL's raw files), it is rebuilt like
  ``d4rl.qlearning_dataset``: ``o_{t+1}`` is the next row, and rows ending in a timeout
  are dropped (their successor is the next episode's first observation).
* :func:`save_d4rl` writes a dataset in that format (used by ``integrations/make_dataset.py``
  and :func:`~integrations.common.datasets.making.random_dataset`).

``.hdf5`` files need the ``[offline]`` extra (``h5py``); without it they are refused with one
line naming the extra (``pip install -e '.[offline]'``), and ``.npz`` files still work. ``.npz``
files are read with ``allow_pickle=False``: datasets are data, never code.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np

from integrations.common.datasets.core import (
    D4RL_KEYS,
    OFFLINE_EXTRA,
    DatasetError,
    OfflineDataset,
    d4rl_reference_scores,
)

__all__ = ["load_d4rl", "save_d4rl"]

def _h5py(path: Path) -> Any:
    """The ``h5py`` module, or an ``ImportError`` of one line naming the extra it comes with."""
    try:
        import h5py
    except ImportError:  # h5py is a dependency of the offline extra, not of [agents]
        raise ImportError(
            f"{path}: .hdf5/.h5 files need h5py, which the [offline] extra installs: {OFFLINE_EXTRA} (in the cloned "
            "folder; or pip install h5py). .npz files need nothing more"
        ) from None
    return h5py



def _read_arrays(path: Path) -> tuple[dict[str, np.ndarray[Any, Any]], dict[str, Any]]:
    suffix = path.suffix.lower()
    if suffix in (".hdf5", ".h5"):
        h5py = _h5py(path)
        with h5py.File(path, "r") as f:
            arrays = {k: np.asarray(f[k]) for k in D4RL_KEYS if k in f and isinstance(f[k], h5py.Dataset)}
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        return arrays, attrs
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: np.asarray(f[k]) for k in D4RL_KEYS if k in f.files}
            attrs = json.loads(str(f["metadata"])) if "metadata" in f.files else {}
        return arrays, attrs
    raise DatasetError(f"{path}: unknown D4RL file type {suffix!r} (use .hdf5, .h5 or .npz)")


def load_d4rl(path: str | os.PathLike[str], env_id: str | None = None) -> OfflineDataset:
    """Load a D4RL-format file (``.hdf5``/``.h5`` as D4RL ships them, or ``.npz``).

    Args:
        path: the file. Required arrays: ``observations``, ``actions``, ``rewards``,
            ``terminals``; ``timeouts`` defaults to zeros; without ``next_observations``
            they are rebuilt like ``d4rl.qlearning_dataset`` (rows ending in a timeout,
            and the last row, are dropped).
        env_id: evaluation environment (default: the file's ``env_id`` attribute).

    Reference returns: the file's ``ref_min_score`` / ``ref_max_score`` attributes, else
    :func:`d4rl_reference_scores` of the file's ``name`` attribute, the file name, then
    ``env_id``.

    Raises:
        FileNotFoundError: no such file.
        DatasetError: a required array is missing, shapes disagree, NaN entries.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no D4RL-format dataset file at {path}")
    arrays, attrs = _read_arrays(path)
    missing = [k for k in ("observations", "actions", "rewards", "terminals") if k not in arrays]
    if missing:
        raise DatasetError(f"{path} lacks the D4RL arrays {missing} (has {sorted(arrays)})")
    n = len(arrays["observations"])
    if "timeouts" not in arrays:
        arrays["timeouts"] = np.zeros(n, dtype=np.float32)
    if "next_observations" not in arrays:
        timeouts = np.asarray(arrays["timeouts"]).reshape(-1)
        if len(timeouts) != n:
            raise DatasetError(f"timeouts has {len(timeouts)} rows but observations has {n}")
        keep = np.flatnonzero(timeouts[: n - 1] == 0)
        arrays = {k: np.asarray(v)[keep] for k, v in arrays.items()} | {
            "next_observations": np.asarray(arrays["observations"])[keep + 1]
        }
    env_id = env_id or attrs.get("env_id") or None
    ref_min, ref_max = attrs.get("ref_min_score"), attrs.get("ref_max_score")
    if ref_min is None or ref_max is None:
        found = None
        for candidate in (attrs.get("name"), path.stem, env_id):
            if candidate and (found := d4rl_reference_scores(str(candidate))) is not None:
                break
        ref_min, ref_max = found if found is not None else (None, None)
    low, high = attrs.get("action_low"), attrs.get("action_high")
    return OfflineDataset(
        **cast(dict[str, Any], {k: arrays[k] for k in D4RL_KEYS}), name=str(attrs.get("name") or path), source="d4rl", env_id=env_id,
        ref_min_score=ref_min, ref_max_score=ref_max,  # checked (finite, max > min) by OfflineDataset
        action_low=None if low is None else np.asarray(low), action_high=None if high is None else np.asarray(high),
        provenance={"file": str(path.resolve()), "file_metadata": attrs},
    )


def save_d4rl(dataset: OfflineDataset, path: str | os.PathLike[str], metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``dataset`` as a D4RL-format ``.hdf5``/``.h5`` (h5py) or ``.npz`` file.

    The six arrays of :data:`D4RL_KEYS` plus metadata (``name``, ``env_id``, reference
    returns, action bounds, and the entries of ``metadata``) as HDF5 attributes (a dict
    entry of ``metadata`` as a JSON string), or as a JSON ``metadata`` entry in npz.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    h5py = _h5py(path) if suffix in (".hdf5", ".h5") else None  # refused before anything is written
    path.parent.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"name": dataset.name, "source": "ace-plug make_dataset", **dict(metadata or {})}
    for key in ("env_id", "ref_min_score", "ref_max_score"):
        if getattr(dataset, key) is not None:
            meta[key] = getattr(dataset, key)
    for key in ("action_low", "action_high"):
        if getattr(dataset, key) is not None:
            meta[key] = getattr(dataset, key).tolist()
    arrays = {k: getattr(dataset, k) for k in D4RL_KEYS}
    arrays["terminals"] = arrays["terminals"] > 0  # D4RL stores booleans
    arrays["timeouts"] = arrays["timeouts"] > 0
    if h5py is not None:
        with h5py.File(path, "w") as f:
            for k, v in arrays.items():
                f.create_dataset(k, data=v, compression="gzip")
            for k, v in meta.items():
                f.attrs[k] = json.dumps(v) if isinstance(v, dict) else v  # HDF5 attributes hold no mappings
    elif suffix == ".npz":
        np.savez_compressed(path, **arrays, metadata=np.array(json.dumps(meta)))
    else:
        raise DatasetError(f"{path}: unknown D4RL file type {suffix!r} (use .hdf5, .h5 or .npz)")
    return path
