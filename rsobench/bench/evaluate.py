"""Scoring a method on a dataset split: per-sample results and one record.

``evaluate`` restores the split's degraded images under one condition with a recovery
method, scores them against the clean images (:mod:`rsobench.bench.metrics`), and writes under
``<out>/<dataset_id>/<condition>/<split>/``:

- ``<label>.parquet``: one row per sample (metrics, time share, the method's per-image
  info such as the regularization parameter and whether the discrepancy principle was met);
- ``<label>.json``: the record (schema version, dataset name/version/spec hash, method
  name and parameters, metric summaries, time per image, hardware, rsobench version, git
  commit);
- ``<label>.examples.npz``: degraded, restored and clean images of the best and worst
  sample per metric, for the leaderboard's figures.

``label`` is the method name, with a short hash of the parameters when they differ from
the baseline's defaults. Methods never read the spec; the leaderboard never re-runs a method.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
import warnings
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from . import __version__
from .data import load_images
from .dataset import load_index, load_manifest, write_json_atomic, write_parquet_atomic
from .errors import SpecError
from .methods import BUILTIN, baseline_params, get_method
from .metrics import image_metrics, summarize
from .psf import read_psf_kernel
from .spec import canonical_sha256
from .tasks import psf_relpath

RECORD_SCHEMA_VERSION = 1
SUMMARY_METRICS = ("mse", "psnr", "ssim", "mse_footprint", "psnr_footprint", "ssim_footprint")
EXAMPLE_METRICS = {"mse": "min", "psnr": "max", "ssim": "max"}   # which end is best


@dataclass(frozen=True)
class EvaluateResult:
    """Where :func:`evaluate` wrote, and the record it wrote."""

    record: dict
    record_path: Path
    samples_path: Path


def method_label(name: str, params: dict | None) -> str:
    """File label of a run: the method name, plus a hash of the parameters given when they
    change the defaults."""
    base = name.replace(":", "-")
    defaults = baseline_params(name) if name in BUILTIN else {}
    if not params or {**defaults, **params} == defaults:
        return base
    return f"{base}-{canonical_sha256(params)[:8]}"


def evaluate(method: str, dataset: str | Path, split: str = "test", condition: str | None = None,
             params: dict | None = None, out: str | Path = "results", batch_size: int = 8,
             progress: bool = True) -> EvaluateResult:
    """Restore a split's degraded images with a recovery method and score them.

    Parameters
    ----------
    method : str
        A registered name (``none``, ``gk-tikhonov``, ...) or ``module:Class``.
    dataset : path
        A finished dataset folder.
    split : {"train", "val", "test"}
    condition : str, optional
        Degradation condition (default: the dataset's first).
    params : dict, optional
        Method parameters, over the baseline's defaults.
    out : path
        Results folder.
    batch_size : int
        Images per ``restore`` call.
    """
    folder = Path(dataset)
    manifest = load_manifest(folder)
    condition = condition or next(iter(manifest["conditions"]))
    index = load_index(folder, condition)
    if split not in ("train", "val", "test"):
        raise SpecError("--split", split, "one of train, val, test")
    rows = index[index.split == split].reset_index(drop=True)
    if rows.empty:
        raise SpecError("--split", split, f"a split with samples (this dataset has {manifest['counts']})")
    if batch_size < 1:
        raise SpecError("--batch-size", batch_size, "an integer of at least 1")
    instance = get_method(method, **(params or {}))
    psf = read_psf_kernel(folder / psf_relpath(condition))

    results, seconds = [], 0.0
    wall = time.perf_counter()
    bar = tqdm(total=len(rows), desc=f"{method} on {manifest['dataset_id']} {condition}/{split}",
               unit="image", disable=not progress, dynamic_ncols=True)
    try:
        for start in range(0, len(rows), batch_size):
            batch = rows.iloc[start:start + batch_size]
            degraded = load_images(folder, batch.degraded_path).astype(np.float64)
            clean = load_images(folder, batch.clean_path)
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                # per-image flags (e.g. discrepancy_met) go into the results and the record
                warnings.simplefilter("ignore", RuntimeWarning)
                restored = np.asarray(instance.restore(degraded, psf, batch.noise_sigma.to_numpy()))
            elapsed = time.perf_counter() - t0
            seconds += elapsed
            if restored.shape != degraded.shape:
                raise SpecError("restore", f"shape {restored.shape}", f"the input shape {degraded.shape}")
            info = getattr(instance, "last_info", {}) or {}
            for k, (row, est, truth) in enumerate(zip(batch.itertuples(), restored, clean)):
                result = {"sample_id": int(row.sample_id), "rotation_group": int(row.rotation_group),
                          "noise_scale": float(row.noise_scale), **image_metrics(est, truth),
                          "seconds": elapsed / len(batch)}
                result.update({key: _scalar(values[k]) for key, values in info.items()})
                results.append(result)
            bar.update(len(batch))
    finally:
        bar.close()
    wall = time.perf_counter() - wall
    table = pd.DataFrame(results)

    label = method_label(method, params)
    target = Path(out) / manifest["dataset_id"] / condition / split
    target.mkdir(parents=True, exist_ok=True)
    samples_path = target / f"{label}.parquet"
    write_parquet_atomic(samples_path, table)
    _write_examples(target / f"{label}.examples.npz", table, rows, instance, psf, folder)
    record = {
        "record_schema_version": RECORD_SCHEMA_VERSION,
        "dataset": {"name": manifest["name"], "version": manifest["version"], "dataset_id": manifest["dataset_id"],
                    "spec_sha256": manifest["spec_sha256"]},
        "condition": condition,
        "split": split,
        "task": "recovery",
        "method": {"name": method, "label": label, "class": f"{type(instance).__module__}.{type(instance).__qualname__}",
                   "params": getattr(instance, "params", params or {})},
        "metrics": {name: summarize(table[name]) for name in SUMMARY_METRICS},
        "discrepancy_not_met": int((~table.discrepancy_met.astype(bool)).sum()) if "discrepancy_met" in table else None,
        "samples": len(table),
        "seconds_per_image": seconds / len(table),
        "wall_seconds": wall,
        "hardware": hardware(),
        "rsobench_version": __version__,
        "git_commit": git_commit(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "results_file": samples_path.name,
    }
    record_path = target / f"{label}.json"
    write_json_atomic(record_path, record)
    return EvaluateResult(record, record_path, samples_path)


def _scalar(value):
    value = np.asarray(value).item()
    return bool(value) if isinstance(value, (bool, np.bool_)) else value


def _write_examples(path: Path, table: pd.DataFrame, rows: pd.DataFrame, method, psf, folder: Path) -> None:
    """Best and worst sample per metric: degraded, restored (re-run on those few), clean."""
    picks = {}
    for metric, best in EXAMPLE_METRICS.items():
        order = table[metric].to_numpy()
        finite = np.isfinite(order)
        if not finite.any():
            continue
        ids = table.sample_id.to_numpy()[finite]
        values = order[finite]
        picks[f"{metric}_best"] = ids[values.argmin() if best == "min" else values.argmax()]
        picks[f"{metric}_worst"] = ids[values.argmax() if best == "min" else values.argmin()]
    chosen = rows.set_index("sample_id").loc[list(picks.values())]
    degraded = load_images(folder, chosen.degraded_path).astype(np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        restored = np.asarray(method.restore(degraded, psf, chosen.noise_sigma.to_numpy()), dtype=np.float32)
    arrays = {"keys": np.array(list(picks)), "sample_ids": np.array(list(picks.values())),
              "degraded": degraded.astype(np.float32), "restored": restored,
              "clean": load_images(folder, chosen.clean_path)}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def hardware() -> dict:
    """The machine a record was made on."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        memory = None
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": round(memory, 1) if memory else None,
            "machine": platform.machine(), "system": platform.system(), "python": platform.python_version()}


def git_commit() -> str | None:
    """The commit of the rsobench checkout, or None outside a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def load_record(path: str | Path) -> dict:
    """A record written by :func:`evaluate`."""
    return json.loads(Path(path).read_text())
