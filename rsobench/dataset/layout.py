"""Where a dataset keeps its files, and reading them back.

A dataset lives in ``<out>/<name>-<version>/``:

- ``spec.json``: the resolved spec, written first; it claims the folder for that spec.
- ``clean/<sample_id>.exr``: the clean renders (single channel, photometric scale).
- ``psf/<condition>.fits`` and ``.png``: each degradation condition's ePSF and preview;
  ``psf/<condition>.npy``: the same kernel as a plain array (what the methods read).
- ``degraded/<condition>/<sample_id>.exr``: what the sensor reads under that condition.
- ``index.parquet``: one row per sample and condition (labels, split, rotation group,
  per-sample degradation parameters and seed, paths, hashes).
- ``manifest.json``: written last; its presence means the dataset is complete.

This module imports neither bpy nor astropy nor torch, so that evaluating a method on a
dataset stays light.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..errors import DatasetError, SpecError
from .exr import read_exr

SPEC_FILE = "spec.json"
INDEX_FILE = "index.parquet"
MANIFEST_FILE = "manifest.json"
CLEAN_DIR = "clean"
DEGRADED_DIR = "degraded"
PSF_DIR = "psf"
SPLITS = ("train", "val", "test")
ROTATION_COLUMNS = [f"r{i}{j}" for i in range(3) for j in range(3)]
QUATERNION_COLUMNS = ["qw", "qx", "qy", "qz"]
EULER_COLUMNS = ["euler_x", "euler_y", "euler_z"]
SUBSET_SEED = 20241218       # the one order of the train split that every nested subset takes a prefix of


def clean_relpath(sample_id: int) -> str:
    """Relative path of a sample's clean image inside the dataset folder."""
    return f"{CLEAN_DIR}/{sample_id:06d}.exr"


def degraded_relpath(condition: str, sample_id: int) -> str:
    """Relative path of a sample's degraded image under one condition."""
    return f"{DEGRADED_DIR}/{condition}/{sample_id:06d}.exr"


def psf_relpath(condition: str, suffix: str = ".fits") -> str:
    """Relative path of a condition's ePSF: ``.fits`` (kernel and ePSF), ``.png`` (preview)
    or ``.npy`` (the kernel alone)."""
    return f"{PSF_DIR}/{condition}{suffix}"


def nested_subset(count: int, size: int, field: str = "train_samples") -> np.ndarray:
    """Positions (sorted) of the first ``size`` of ``count`` rows in one fixed random order.

    Subsets of different sizes are nested (each holds every smaller one), and a learned
    method and ``nearest-train`` given the same size see the same training images: a
    learning curve compares like with like. ``size = 0`` means all rows.
    """
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 0 <= size <= count:
        raise SpecError(field, size, f"an integer from 1 to the train split's {count} samples, or 0 for all")
    if size == 0:
        return np.arange(count)
    return np.sort(np.random.default_rng(SUBSET_SEED).permutation(count)[:size])


def require_dataset(path: str | Path) -> Path:
    """The folder of a finished dataset, or DatasetError saying what it is instead."""
    folder = Path(path)
    if not (folder / MANIFEST_FILE).is_file():
        if (folder / SPEC_FILE).is_file():
            raise DatasetError(f"{folder} is an unfinished dataset (no {MANIFEST_FILE}): "
                               "re-run `rsobench generate` with the same spec to finish it")
        raise DatasetError(f"{folder} is not an rsobench dataset (no {MANIFEST_FILE})")
    return folder


def load_manifest(path: str | Path) -> dict:
    """The manifest of a finished dataset."""
    folder = require_dataset(path)
    return json.loads((folder / MANIFEST_FILE).read_text())


def files_sha256(manifest: dict) -> str:
    """The fingerprint of a dataset's bytes: the sha256 of its manifest's per-file hashes.
    Two folders of one spec have the same one when they hold the same bytes; renders of
    one spec on CPUs with other vector units (AVX-512 or not) can differ in a few pixels."""
    from ..files import canonical_sha256

    return canonical_sha256({k: (v["sha256"] if isinstance(v, dict) else v) for k, v in manifest["files"].items()})


def files_sha256_by_part(manifest: dict, split_of: dict[int, str]) -> dict[str, str]:
    """:func:`files_sha256` of each part of a dataset: its images by folder and split
    (``clean/train``, ``degraded/nominal/test``; ``split_of`` maps sample ids to splits),
    the ePSFs (``psf``) and each other file, so that two folders of one spec that differ
    can say where."""
    from ..files import canonical_sha256

    parts: dict[str, dict] = {}
    for relative, value in manifest["files"].items():
        path = Path(relative)
        if path.suffix == ".exr" and path.stem.isdigit() and int(path.stem) in split_of:
            part = f"{path.parent.as_posix()}/{split_of[int(path.stem)]}"
        else:
            part = path.parts[0]
        parts.setdefault(part, {})[relative] = value["sha256"] if isinstance(value, dict) else value
    return {part: canonical_sha256(files) for part, files in sorted(parts.items())}


def load_index(path: str | Path, condition: str | None = None):
    """The index of a finished dataset as a pandas DataFrame.

    One row per sample and degradation condition; with ``condition``, only that
    condition's rows (one per sample).
    """
    import pyarrow.parquet as pq

    folder = require_dataset(path)
    index = pq.read_table(folder / INDEX_FILE).to_pandas()
    if condition is None:
        return index
    names = list(dict.fromkeys(index.condition))
    if condition not in names:
        raise SpecError("condition", condition, f"one of this dataset's conditions: {', '.join(names)}")
    return index[index.condition == condition].reset_index(drop=True)


def load_images(folder: str | Path, relpaths, threads: int = 8) -> np.ndarray:
    """Read EXR images into one (N, H, W) float32 array, with a thread pool."""
    folder = Path(folder)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        images = list(pool.map(lambda rel: read_exr(folder / rel), relpaths))
    return np.stack(images) if images else np.zeros((0, 0, 0), np.float32)


def load_kernel(path: str | Path, condition: str) -> np.ndarray:
    """A condition's ePSF kernel (``psf/<condition>.npy``), as the degradation used it."""
    folder = require_dataset(path)
    return np.load(folder / psf_relpath(condition, ".npy"))


def condition_sensor(manifest: dict, condition: str):
    """The :class:`~rsobench.sim.degrade.SensorModel` of a condition, from the manifest:
    what an observer knows of the sensor (gain, read noise, sky, full well)."""
    from ..sim.degrade import SensorModel

    if condition not in manifest["conditions"]:
        names = ", ".join(manifest["conditions"])
        raise SpecError("condition", condition, f"one of this dataset's conditions: {names}")
    fields = dict(manifest["conditions"][condition]["sensor"])
    fields["noise_scale"] = tuple(fields["noise_scale"])
    return SensorModel(**fields)
