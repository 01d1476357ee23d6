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
never overwrite each other. What a method receives carries no ground truth: the noise
figure is estimated from the degraded frame and the sensor model
(:func:`rsobench.sim.degrade.estimate_noise_sigma`) unless ``noise = "oracle"``, and the
kernel is the condition's ePSF unless ``kernel = "effective"`` (the ePSF with the halo
that the degradation added, an oracle).
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..errors import SpecError
from ..files import canonical_sha256, sha256_file, write_json, write_npy, write_parquet
from ..dataset.layout import SPLITS, condition_sensor, load_images, load_index, load_kernel, load_manifest
from .base import restore_output
from .registry import BUILTIN, baseline_params, get_method, method_class

NOISE_MODES = ("estimated", "oracle")
KERNELS = ("epsf", "effective")
STORE_DIR = "restored"
ENTRY_FILE = "entry.json"
STORE_SCHEMA_VERSION = 1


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
                    kernel: str = "epsf", batch_size: int = 8, progress: bool = True) -> Restored:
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
    """
    check_run_options(split, noise, kernel, batch_size)
    folder = Path(dataset)
    manifest, condition, rows = split_rows(folder, condition, split)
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

    psf = deconvolution_kernel(folder, manifest, condition, kernel)
    sensor = condition_sensor(manifest, condition)
    from ..sim.degrade import estimate_noise_sigma

    height, width = manifest["camera"]["height"], manifest["camera"]["width"]
    images = np.full((len(rows), height, width), np.nan, dtype=np.float32)
    per_sample: list[dict] = []
    bar = tqdm(total=len(rows), desc=f"{label} on {manifest['dataset_id']} {condition}/{split}", unit="image",
               disable=not progress, dynamic_ncols=True)
    try:
        for start in range(0, len(rows), batch_size):
            batch = rows.iloc[start:start + batch_size]
            degraded = load_images(folder, batch.degraded_path).astype(np.float64)
            sigma = (batch.noise_sigma_true.to_numpy() if noise == "oracle"
                     else estimate_noise_sigma(degraded, sensor))
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                from .deconvolution import DiscrepancyWarning

                # recorded per image (discrepancy_met); every other warning is shown
                warnings.simplefilter("ignore", DiscrepancyWarning)
                output = instance.restore(degraded, psf, sigma)
            elapsed = time.perf_counter() - t0
            restored, info = restore_output(output, degraded.shape)
            for k, row in enumerate(batch.itertuples()):
                failure = _failure(restored, k, degraded.shape)
                if failure is None:
                    images[start + k] = restored[k]
                result = {"sample_id": int(row.sample_id), "failed": failure is not None,
                          "failure": failure or "", "noise_sigma_input": float(sigma[k]),
                          "seconds": elapsed / len(batch)}
                result.update({name: _cell(values[k]) for name, values in info.items()})
                per_sample.append(result)
            bar.update(len(batch))
    finally:
        bar.close()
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
    return Restored(images, samples, entry, entry_dir, computed=True, method=instance)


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


def _cell(value):
    """A per-image info value as a Parquet cell: a scalar, or a list for a path."""
    value = np.asarray(value)
    if value.ndim:
        return value.astype(float).tolist()
    value = value.item()
    return bool(value) if isinstance(value, (bool, np.bool_)) else value
