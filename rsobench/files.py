"""File helpers shared by every stage: sha256 of a file or of canonical JSON, and atomic writes.

Every file rsobench writes goes to ``<name>.tmp`` first and is renamed into place, so a
run killed at any moment leaves no broken file (only ``*.tmp`` files, which the next run
removes). The writers for each format rsobench uses (JSON, Parquet, ``.npy``, ``.npz``,
copies and hard links) are here, so no stage renames files of its own.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """sha256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def canonical_sha256(data: object) -> str:
    """sha256 hex digest of sorted-key compact JSON (the identity of specs, parameters, keys)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)``, then rename the temporary file onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: str | Path, data: dict) -> None:
    """Write indented JSON atomically."""
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(data, indent=2) + "\n"))


def write_parquet(path: str | Path, frame) -> None:
    """Write a pandas DataFrame as zstd-compressed Parquet atomically (no index column)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def write_npy(path: str | Path, array) -> None:
    """Write one array as ``.npy`` atomically."""
    import numpy as np

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.save(f, array)

    atomic_write(path, write)


def write_npz(path: str | Path, **arrays) -> None:
    """Write named arrays as a compressed ``.npz`` atomically."""
    import numpy as np

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    atomic_write(path, write)


def copy_file(source: str | Path, target: str | Path, link: bool = False) -> None:
    """Copy ``source`` to ``target`` atomically; with ``link``, hard-link where the file
    system allows it (renders shared between datasets), else copy."""
    def write(tmp: Path) -> None:
        if link:
            try:
                os.link(source, tmp)
                return
            except OSError:
                pass
        shutil.copyfile(source, tmp)

    atomic_write(target, write)
