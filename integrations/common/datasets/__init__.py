"""Offline datasets: load Minari datasets and D4RL-format files, write both formats.

Every dataset is an :class:`OfflineDataset`, a flat table of transitions in D4RL's layout,
whatever the source. One module per job; this package re-exports their public names, so
``from integrations.common.datasets import load_dataset, OfflineDataset`` works:

* :mod:`~integrations.common.datasets.core`: :class:`OfflineDataset`, :class:`DatasetError`,
  the checks of bad data, the reference returns (:data:`D4RL_REF_SCORES`,
  :func:`d4rl_reference_scores`), the evaluation environment (never built from code a
  dataset names), and the shared constants (:data:`DEFAULT_DATASET`, :data:`RANDOM_PREFIX`,
  :data:`OFFLINE_EXTRA`, :data:`MAKE_DATASET_KINDS`, :data:`D4RL_KEYS`);
* :mod:`~integrations.common.datasets.minari_io`: :func:`load_minari`, :func:`save_minari`,
  and the ids ``integrations/make_dataset.py`` writes (:func:`made_dataset_id`,
  :func:`make_dataset_command`);
* :mod:`~integrations.common.datasets.d4rl_io`: :func:`load_d4rl`, :func:`save_d4rl`
  (``.hdf5`` / ``.h5`` / ``.npz``);
* :mod:`~integrations.common.datasets.making`: the ``random:<env>`` datasets made here and
  cached (:func:`random_dataset`, :func:`collect`, :func:`dataset_cache_dir`,
  :data:`RANDOM_DATASET_STEPS`, :data:`RANDOM_DATASET_SEED`), and :func:`load_dataset`, which
  picks one of the sources (a file path, ``random:<env>``, else a Minari id).

Minari and ``.hdf5`` files need the ``[offline]`` extra (``minari``, ``h5py``); without it
they are refused with one line naming the extra (``pip install -e '.[offline]'``), and
``.npz`` files and ``random:<env>`` datasets still work. A Minari id that is not there is
refused with the ``make_dataset.py`` command that makes it (:func:`make_dataset_command`).

The names here are the same objects, so a test that replaces one (monkeypatch) must replace
it in the module that reads it, not here: e.g. ``datasets.making.RANDOM_DATASET_STEPS`` (read
by :func:`random_dataset`).
"""

from __future__ import annotations

from integrations.common.datasets.core import (
    D4RL_KEYS,
    D4RL_REF_SCORES,
    DEFAULT_DATASET,
    MAKE_DATASET_KINDS,
    OFFLINE_EXTRA,
    RANDOM_PREFIX,
    DatasetError,
    OfflineDataset,
    d4rl_reference_scores,
)
from integrations.common.datasets.d4rl_io import load_d4rl, save_d4rl
from integrations.common.datasets.making import (
    RANDOM_DATASET_SEED,
    RANDOM_DATASET_STEPS,
    collect,
    dataset_cache_dir,
    load_dataset,
    random_dataset,
)
from integrations.common.datasets.minari_io import load_minari, made_dataset_id, make_dataset_command, save_minari

__all__ = [
    "DatasetError",
    "OfflineDataset",
    "D4RL_KEYS",
    "D4RL_REF_SCORES",
    "d4rl_reference_scores",
    "load_dataset",
    "load_minari",
    "load_d4rl",
    "save_minari",
    "save_d4rl",
    "collect",
    "random_dataset",
    "dataset_cache_dir",
    "made_dataset_id",
    "make_dataset_command",
    "DEFAULT_DATASET",
    "RANDOM_PREFIX",
    "RANDOM_DATASET_STEPS",
    "RANDOM_DATASET_SEED",
    "OFFLINE_EXTRA",
    "MAKE_DATASET_KINDS",
]
