"""The restored-image store: a split's images as a recovery method returns them, kept.

Pose on recovered images, and learned methods trained on another method's output (the
paper's GK-Tikhonov + U-Net), need the restored images of whole splits. 
:func:`restored_images` returns them for (dataset, condition, split, recovery method and
parameters, checkpoint hash, noise mode, kernel), computing and storing them when absent:

``<results>/<dataset_id>/<condition>/<split>/restored/<label>-<key12>/``
    ``images.npy``: (N, H, W) float32 in index order, NaN where the method failed;
    ``samples.parquet``: per image ``sample_id``, ``failed``, ``failure``,
    ``noise_sigma_input``, ``seconds`` and the method's per-image info;
    ``entry.json``: written last, the key, the sha256 of both files, the method's
    resolved parameters and class.

``key12`` is the first 12 hex digits of the key's sha256, so entries of different keys
never overwrite each other. While an entry is computed, each finished batch waits in
``partial-b<batch size>/batch-<start>.npz``, so an interrupted run resumes from the last
whole batch; the batches run in this process or as chunks on dask.distributed workers
(``workers``, ``scheduler``), with the same results either way (each image's restoration
depends only on its batch, and the batches are the same). What a method receives carries no ground truth: the noise
figure is estimated from the degraded frame and the sensor model
(:func:`rsobench.sim.degrade.estimate_noise_sigma`) unless ``noise = "oracle"``, and the
kernel is the condition's ePSF unless ``kernel = "effective"`` (the ePSF with the halo
that the degradation added, an oracle).

``clean`` (:data:`CLEAN`) is no recovery method but the oracle input of pose methods: the
clean renders themselves, kept in the store like a method's output (entry ``clean-<key12>``
with ``"oracle": true``), so that a pose method learns from and is scored on them by the
same path. It bounds what any recovery can give pose.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..errors import SpecError
from ..files import canonical_sha256, sha256_file, write_json, write_npy, write_npz, write_parquet
from ..dataset.layout import SPLITS, condition_sensor, load_images, load_index, load_kernel, load_manifest
from .base import restore_output
from .registry import BUILTIN, baseline_params, get_method, method_class

NOISE_MODES = ("estimated", "oracle")
KERNELS = ("epsf", "effective")
STORE_DIR = "restored"
ENTRY_FILE = "entry.json"
STORE_SCHEMA_VERSION = 1
PARTIAL_DIR = "partial"       # finished batches of an entry being computed
CLEAN = "clean"               # the oracle input of pose methods: the clean renders


@dataclass(frozen=True)
class Restored:
    """A split's restored images and what the method reported per image."""

    images: np.ndarray          # (N, H, W) float32, index order, NaN where failed
    samples: pd.DataFrame       # one row per image (see the module docstring)
    entry: dict                 # the entry.json
    folder: Path
    computed: bool              # True when computed by this call, False when read back
    method: object = None       # the method instance (its params, device, checkpoint)

    @property
    def sha256(self) -> str:
        """sha256 of ``images.npy``."""
        return self.entry["images_sha256"]


LABEL_IGNORED = ("checkpoint", "device", "batch_size")   # parameters that do not change what a method is


def method_label(name: str, params: dict | None = None, noise: str = "estimated", kernel: str = "epsf") -> str:
    """The file label of a method run: its name (and ``-<preset>`` for a learned method),
    a short hash of the parameters when they change the baseline's defaults, and
    ``-oracle-noise`` / ``-effective-kernel`` when the run used those oracles."""
    base = name.replace(":", "-")
    defaults = baseline_params(name) if name in BUILTIN else {}
    merged = {**defaults, **{k: v for k, v in (params or {}).items() if k not in LABEL_IGNORED}}
    if "preset" in merged:
        base = f"{base}-{merged['preset']}"
    changed = {k: v for k, v in merged.items() if k != "preset" and (k not in defaults or defaults[k] != v)}
    if changed:
        base = f"{base}-{canonical_sha256(changed)[:8]}"
    if noise == "oracle":
        base += "-oracle-noise"
    if kernel == "effective":
        base += "-effective-kernel"
    return base


def check_run_options(split: str, noise: str, kernel: str, batch_size: int) -> None:
    """SpecError for a split, noise mode, kernel or batch size that is not allowed."""
    if split not in SPLITS:
        raise SpecError("--split", split, f"one of {', '.join(SPLITS)}")
    if noise not in NOISE_MODES:
        raise SpecError("--noise", noise, f"one of {', '.join(NOISE_MODES)}")
    if kernel not in KERNELS:
        raise SpecError("--kernel", kernel, f"one of {', '.join(KERNELS)}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise SpecError("--batch-size", batch_size, "an integer of at least 1")


def deconvolution_kernel(folder: Path, manifest: dict, condition: str, kernel: str = "epsf") -> np.ndarray:
    """The kernel a recovery method gets: the condition's ePSF, or with ``"effective"``
    the ePSF convolved with the halo the degradation added (an oracle)."""
    psf = load_kernel(folder, condition)
    if kernel == "effective":
        from ..sim.degrade import effective_kernel

        psf = effective_kernel(psf, condition_sensor(manifest, condition))
    return psf


def split_rows(folder: Path, condition: str | None, split: str) -> tuple[dict, str, pd.DataFrame]:
    """(manifest, condition, the split's index rows) of a finished dataset."""
    manifest = load_manifest(folder)
    condition = condition or next(iter(manifest["conditions"]))
    rows = load_index(folder, condition)
    rows = rows[rows.split == split].reset_index(drop=True)
    if rows.empty:
        raise SpecError("--split", split, f"a split with samples (this dataset has {manifest['counts']})")
    return manifest, condition, rows


def restored_images(dataset: str | Path, method: str = "none", split: str = "test", condition: str | None = None,
                    params: dict | None = None, results: str | Path = "results", noise: str = "estimated",
                    kernel: str = "epsf", batch_size: int = 8, progress: bool = True, workers: int = 1,
                    scheduler: str | None = None) -> Restored:
    """The restored images of a split: read from the store, or computed and stored.

    Parameters
    ----------
    dataset : path
        A finished dataset folder.
    method : str
        A recovery method (registered name or ``module:Class``).
    split : {"train", "val", "test"}
    condition : str, optional
        Degradation condition (default: the dataset's first).
    params : dict, optional
        Method parameters over the baseline's defaults.
    results : path
        The results folder that holds the store.
    noise : {"estimated", "oracle"}
        The noise figure the method gets: estimated from the degraded frame and the
        sensor model, or the true one from the index.
    kernel : {"epsf", "effective"}
        The deconvolution kernel: the condition's ePSF, or the ePSF with the halo.
    batch_size : int
        Images per ``restore`` call.
    workers : int
        1: restore in this process; more: on a dask LocalCluster of that many worker
        processes (:mod:`rsobench.dataset.cluster`).
    scheduler : str, optional
        Address of a running dask scheduler to restore on instead (its workers must see
        ``dataset`` and ``results`` at the same paths).
    """
    check_run_options(split, noise, kernel, batch_size)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SpecError("--workers", workers, "an integer of at least 1")
    folder = Path(dataset)
    manifest, condition, rows = split_rows(folder, condition, split)
    if method == CLEAN:
        return _clean_entry(folder, manifest, condition, split, rows, params, Path(results))
    params = dict(params or {})
    resolve = getattr(method_class(method), "resolve_params", None)
    if resolve is not None:
        params = resolve(params, folder, manifest, condition)
    instance = get_method(method, task="recovery", **params)
    resolved = dict(getattr(instance, "params", params))
    key = {
        "dataset_id": manifest["dataset_id"], "spec_sha256": manifest["spec_sha256"], "condition": condition,
        "split": split, "method": method, "params": resolved, "noise": noise, "kernel": kernel,
        "checkpoint_sha256": getattr(instance, "checkpoint_sha256", None),
    }
    key_sha = canonical_sha256(key)
    label = method_label(method, resolved, noise, kernel)
    entry_dir = Path(results) / manifest["dataset_id"] / condition / split / STORE_DIR / f"{label}-{key_sha[:12]}"
    found = _read_entry(entry_dir, key_sha, instance)
    if found is not None:
        return found

    job = RestoreJob(str(folder), condition, split, method, json.dumps(resolved, sort_keys=True), noise, kernel,
                     batch_size, str(entry_dir / f"{PARTIAL_DIR}-b{batch_size}"))
    images, per_sample = _restore_split(job, instance, len(rows), workers, scheduler,
                                        f"{label} on {manifest['dataset_id']} {condition}/{split}", progress)
    samples = pd.DataFrame(per_sample)
    entry_dir.mkdir(parents=True, exist_ok=True)
    write_npy(entry_dir / "images.npy", images)
    write_parquet(entry_dir / "samples.parquet", samples)
    entry = {
        "store_schema_version": STORE_SCHEMA_VERSION, "key": key, "key_sha256": key_sha, "label": label,
        "method_class": f"{type(instance).__module__}.{type(instance).__qualname__}",
        "images_sha256": sha256_file(entry_dir / "images.npy"),
        "samples_sha256": sha256_file(entry_dir / "samples.parquet"),
        "samples": len(rows), "failed": int(samples.failed.sum()),
        "seconds_per_image": float(samples.seconds.mean()),
    }
    write_json(entry_dir / ENTRY_FILE, entry)
    shutil.rmtree(job.partial_dir, ignore_errors=True)
    return Restored(images, samples, entry, entry_dir, computed=True, method=instance)


def _clean_entry(folder: Path, manifest: dict, condition: str, split: str, rows: pd.DataFrame, params,
                 results: Path) -> Restored:
    """The store entry of the oracle input :data:`CLEAN`: the split's clean renders."""
    if params:
        raise SpecError("--recovery-param", params, f"none with --recovery {CLEAN} (the clean renders, an oracle)")
    key = {"dataset_id": manifest["dataset_id"], "spec_sha256": manifest["spec_sha256"], "condition": condition,
           "split": split, "method": CLEAN, "params": {}, "oracle": True}
    key_sha = canonical_sha256(key)
    entry_dir = results / manifest["dataset_id"] / condition / split / STORE_DIR / f"{CLEAN}-{key_sha[:12]}"
    found = _read_entry(entry_dir, key_sha, None)
    if found is not None:
        return found
    images = load_images(folder, rows.clean_path).astype(np.float32)
    samples = pd.DataFrame({"sample_id": rows.sample_id.to_numpy(), "failed": False, "failure": "",
                            "noise_sigma_input": np.nan, "seconds": 0.0})
    entry_dir.mkdir(parents=True, exist_ok=True)
    write_npy(entry_dir / "images.npy", images)
    write_parquet(entry_dir / "samples.parquet", samples)
    entry = {"store_schema_version": STORE_SCHEMA_VERSION, "key": key, "key_sha256": key_sha, "label": CLEAN,
             "oracle": True, "method_class": None, "images_sha256": sha256_file(entry_dir / "images.npy"),
             "samples_sha256": sha256_file(entry_dir / "samples.parquet"), "samples": len(rows), "failed": 0,
             "seconds_per_image": 0.0}
    write_json(entry_dir / ENTRY_FILE, entry)
    return Restored(images, samples, entry, entry_dir, computed=True)


@dataclass(frozen=True)
class RestoreJob:
    """What a process needs to restore batches of one split: in this process or on a dask
    worker, which makes the method from its name and resolved parameters."""

    folder: str
    condition: str
    split: str
    method: str
    params_json: str            # the resolved parameters, canonical JSON (hashable)
    noise: str
    kernel: str
    batch_size: int
    partial_dir: str            # where finished batches wait until the entry is written


def _restore_split(job: RestoreJob, instance, n_images: int, workers: int, scheduler: str | None,
                   description: str, progress: bool) -> tuple[np.ndarray, list[dict]]:
    """Restore every batch of a split (each written to ``job.partial_dir`` when done, so
    an interrupted run resumes), then gather them in index order."""
    partial = Path(job.partial_dir)
    partial.mkdir(parents=True, exist_ok=True)
    for tmp in partial.glob("*.tmp"):          # a batch a killed process was writing
        tmp.unlink(missing_ok=True)
    starts = list(range(0, n_images, job.batch_size))
    todo = [s for s in starts if not _batch_path(job, s).is_file()]
    done = n_images - sum(min(job.batch_size, n_images - s) for s in todo)
    if todo and workers == 1 and not scheduler:
        bar = tqdm(total=n_images, initial=done, desc=description, unit="image", disable=not progress,
                   dynamic_ncols=True)
        try:
            restore_batches(todo, job, instance, on_batch=bar.update)
        finally:
            bar.close()
    elif todo:
        from ..dataset.cluster import chunked, dask_client, run_chunks

        with dask_client(workers, scheduler) as client:
            slots = max(1, sum(client.nthreads().values()))       # threads of the workers now connected
            per_chunk = max(1, math.ceil(len(todo) / (4 * slots)))
            run_chunks(client, restore_batches, chunked(todo, per_chunk), job, description=description,
                       unit="image", total=n_images, initial=done, progress=progress)
    images, per_sample = [], []
    for start in starts:
        with np.load(_batch_path(job, start)) as batch:
            images.append(batch["images"])
            per_sample.extend(json.loads(str(batch["samples"])))
    return np.concatenate(images), per_sample


def _batch_path(job: RestoreJob, start: int) -> Path:
    return Path(job.partial_dir) / f"batch-{start:06d}.npz"


def restore_batches(starts: list[int], job: RestoreJob, instance=None, on_batch=None) -> tuple[int, None]:
    """Restore the batches of a split that begin at ``starts`` (index positions), skipping
    those already written; each is written as ``batch-<start>.npz`` (images, NaN where
    failed, and the per-image records as JSON), calling ``on_batch(n_images)`` after each.
    The work unit of :func:`_restore_split`; the split, kernel and sensor are read once per call.

    Returns
    -------
    (n_images, None) : tuple
        How many images the batches cover (for :func:`rsobench.dataset.cluster.run_chunks`).
    """
    from ..sim.degrade import estimate_noise_sigma

    folder = Path(job.folder)
    manifest, condition, rows = split_rows(folder, job.condition, job.split)
    instance = instance or _worker_method(job.method, job.params_json)
    psf = deconvolution_kernel(folder, manifest, condition, job.kernel)
    sensor = condition_sensor(manifest, condition)
    covered = 0
    for start in starts:
        batch = rows.iloc[start:start + job.batch_size]
        covered += len(batch)
        if _batch_path(job, start).is_file():
            continue
        degraded = load_images(folder, batch.degraded_path).astype(np.float64)
        sigma = (batch.noise_sigma_true.to_numpy() if job.noise == "oracle"
                 else estimate_noise_sigma(degraded, sensor))
        t0 = time.perf_counter()
        restored, info = run_restore(instance, degraded, psf, sigma)
        elapsed = time.perf_counter() - t0
        images = np.full(degraded.shape, np.nan, dtype=np.float32)
        records = []
        for k, row in enumerate(batch.itertuples()):
            failure = _failure(restored, k, degraded.shape)
            if failure is None:
                images[k] = restored[k]
            record = {"sample_id": int(row.sample_id), "failed": failure is not None, "failure": failure or "",
                      "noise_sigma_input": float(sigma[k]), "seconds": elapsed / len(batch)}
            record.update({name: info_value(values[k]) for name, values in info.items()})
            records.append(record)
        write_npz(_batch_path(job, start), images=images, samples=np.array(json.dumps(records)))
        if on_batch is not None:
            on_batch(len(batch))
    return covered, None


def run_restore(instance, degraded: np.ndarray, psf: np.ndarray, noise_sigma: np.ndarray):
    """``instance.restore`` as the harness calls it: the discrepancy-principle warning
    silenced (it is recorded per image, ``discrepancy_met``; every other warning shows),
    the output split into (images, per-image info) by :func:`restore_output`."""
    from .deconvolution import DiscrepancyWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DiscrepancyWarning)
        output = instance.restore(degraded, psf, noise_sigma)
    return restore_output(output, degraded.shape)


@functools.lru_cache(maxsize=2)
def _worker_method(method: str, params_json: str):
    """A worker process's instance of a method (made once per process and parameters)."""
    return get_method(method, task="recovery", **json.loads(params_json))


def _read_entry(entry_dir: Path, key_sha: str, instance) -> Restored | None:
    """A finished store entry whose key and file hashes match, else None (recompute)."""
    path = entry_dir / ENTRY_FILE
    if not path.is_file():
        return None
    try:
        entry = json.loads(path.read_text())
    except ValueError:
        return None
    images_path, samples_path = entry_dir / "images.npy", entry_dir / "samples.parquet"
    if (entry.get("key_sha256") != key_sha or not images_path.is_file() or not samples_path.is_file()
            or sha256_file(images_path) != entry["images_sha256"]
            or sha256_file(samples_path) != entry["samples_sha256"]):
        return None
    return Restored(np.load(images_path), pd.read_parquet(samples_path), entry, entry_dir, computed=False,
                    method=instance)


def _failure(restored: np.ndarray, k: int, shape: tuple[int, ...]) -> str | None:
    """Why image ``k`` of a batch's output is unusable, or None."""
    if restored.shape != shape:
        return f"output shape {restored.shape}, expected {shape}"
    bad = int(np.count_nonzero(~np.isfinite(restored[k])))
    return f"{bad} non-finite pixels" if bad else None


def info_value(value):
    """A per-image info value as a Parquet cell or JSON value: a scalar, or a list for a path."""
    value = np.asarray(value)
    if value.ndim:
        return value.astype(float).tolist()
    value = value.item()
    return bool(value) if isinstance(value, (bool, np.bool_)) else value
