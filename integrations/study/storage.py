"""Run folders on a ``pyarrow.fs`` URI (``--storage s3://...``, ``gs://``, ``hdfs://``,
``file://``): copied up and down file by file, and the ``study_done`` markers read there."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

from integrations.study.plan import DONE


def is_uri(storage: str | os.PathLike[str] | None) -> bool:
    """Whether ``storage`` names a ``pyarrow.fs`` URI rather than a path."""
    return storage is not None and "://" in str(storage)


def uri_fs(uri: str) -> tuple[Any, str]:
    """The ``pyarrow.fs`` file system of ``uri`` and the path on it."""
    import pyarrow.fs

    fs, path = pyarrow.fs.FileSystem.from_uri(uri)
    return fs, str(path)


def _uri_exists(fs: Any, path: str) -> bool:
    """Whether ``path`` is on the file system ``fs``."""
    import pyarrow.fs

    return bool(fs.get_file_info(path).type != pyarrow.fs.FileType.NotFound)


def sync_dir(src: str, dst: str, *, upload: bool, fs: Any, skip: Sequence[str] = ()) -> None:
    """Copy the folder ``src`` to ``dst`` (one side local, the other on ``fs``), file by file;
    names in ``skip`` are left out."""
    import pyarrow.fs

    local = pyarrow.fs.LocalFileSystem()
    src_fs, dst_fs = (local, fs) if upload else (fs, local)
    selector = pyarrow.fs.FileSelector(src, recursive=True, allow_not_found=True)
    for info in src_fs.get_file_info(selector):
        if info.type != pyarrow.fs.FileType.File:
            continue
        rel = info.path[len(src.rstrip("/")) + 1:]
        if any(part in skip for part in rel.split("/")):
            continue
        target = f"{dst.rstrip('/')}/{rel}"
        dst_fs.create_dir(target.rsplit("/", 1)[0], recursive=True)
        pyarrow.fs.copy_files(info.path, target, source_filesystem=src_fs, destination_filesystem=dst_fs)


def uri_marker_matches(uri: str, rel: str, argv: Sequence[str]) -> bool:
    """Whether the ``study_done`` marker of the run folder ``rel`` under ``uri`` records exactly ``argv``."""
    fs, base = uri_fs(uri)
    path = f"{base.rstrip('/')}/{rel}/{DONE}"
    if not _uri_exists(fs, path):
        return False
    with fs.open_input_stream(path) as fh:
        try:
            return tuple(json.loads(fh.read().decode()).get("argv", ())) == tuple(argv)
        except json.JSONDecodeError:
            return False
