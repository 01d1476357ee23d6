"""Scoring a method on a dataset split: per-sample results and one record.

``evaluate`` serves both tasks (see :mod:`rsobench.bench.records` for where results go):

- a **recovery** method restores the split's degraded images under one condition (through
  the restored-image store, :mod:`rsobench.methods.store`, which keeps them for later
  use) and is scored against the clean images (:mod:`rsobench.bench.metrics`): MSE,
  PSNR, SSIM on the whole frame and on the object's footprint;
- a **pose** method predicts rotations from the output of a recovery method
  (``recovery``, default ``none``: the degraded images), and is scored against the
  label of record ``R`` (geodesic angular error, rotation-matrix MSE, SPEED+ score). The
  recovery run is evaluated first if its record is missing, and the pose record names it.
  ``recovery = "clean"`` gives the pose method the clean renders instead (an oracle: the
  record says ``"oracle": true`` and names no recovery record).

An image whose output is non-finite, of the wrong shape or (pose) not a rotation is a
failure: ``failed = true`` in its row with its ``failure`` reason, counted in the record's
``failed``, and scored at the metric's worst value so that failing never pays
(:data:`rsobench.bench.metrics.WORST_POSE`: an angular error of pi; recovery:
:func:`rsobench.bench.metrics.worst_recovery_value`, the worse of no recovery's value on
that image and the method's own worst row). The record's ``metrics`` count every image;
``metrics_succeeded`` holds the same summaries over the images that did not fail.
Summaries say over how many images they were taken (``n``). Methods never read the spec;
the leaderboard never re-runs a method.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..dataset.layout import ROTATION_COLUMNS, load_images
from ..errors import SpecError
from ..files import sha256_file, write_npz, write_parquet
from ..methods.base import method_task
from ..methods.registry import get_method, method_class
from ..methods.store import CLEAN, check_run_options, method_label, restored_images, split_rows
from .metrics import (WORST_POSE, angular_error, check_rotations, image_metrics, pose_summary, rotation_mse,
                      speed_orientation_score, summarize, worst_recovery_value)
from .records import (load_record, new_record, record_label, record_path, split_dir, trained_elsewhere,
                      write_record)

RECOVERY_METRICS = ("mse", "psnr", "ssim", "mse_footprint", "psnr_footprint", "ssim_footprint")
EXAMPLE_METRIC = "mse_footprint"      # best and worst examples by the object's MSE
PRED_COLUMNS = [f"{c}_pred" for c in ROTATION_COLUMNS]


@dataclass(frozen=True)
class EvaluateResult:
    """Where :func:`evaluate` wrote, and the record it wrote."""

    record: dict
    record_path: Path
    samples_path: Path


def evaluate(method: str, dataset: str | Path, split: str = "test", condition: str | None = None,
             params: dict | None = None, out: str | Path = "results", batch_size: int = 8,
             progress: bool = True, recovery: str = "none", recovery_params: dict | None = None,
             noise: str = "estimated", kernel: str = "epsf", workers: int = 1,
             scheduler: str | None = None) -> EvaluateResult:
    """Score a recovery or pose method on one split of a dataset.

    Parameters
    ----------
    method : str
        A registered name (``none``, ``gk-tikhonov``, ``random``, ...) or ``module:Class``.
    dataset : path
        A finished dataset folder.
    split : {"train", "val", "test"}
    condition : str, optional
        Degradation condition (default: the dataset's first).
    params : dict, optional
        Method parameters, over the baseline's defaults.
    out : path
        Results folder (records, per-sample results, the restored-image store).
    batch_size : int
        Images per ``restore`` call.
    recovery, recovery_params : str, dict
        Pose methods only: the recovery method whose output the pose method sees.
    noise : {"estimated", "oracle"}
        The noise figure recovery methods get (see :mod:`rsobench.methods.store`).
    kernel : {"epsf", "effective"}
        The deconvolution kernel recovery methods get.
    workers, scheduler : int, str
        Where the recovery runs (chunks of batches on dask.distributed: a LocalCluster of
        ``workers`` processes, or the cluster of ``scheduler``); the per-sample results
        are the same as in this process. A pose method's ``predict`` runs here, once.
    """
    check_run_options(split, noise, kernel, batch_size)
    run = {"noise": noise, "kernel": kernel, "batch_size": batch_size, "progress": progress,
           "workers": workers, "scheduler": scheduler}
    if method_task(method_class(method), method) == "recovery":
        if recovery != "none" or recovery_params:
            raise SpecError("--recovery", recovery, "only with a pose method (this is a recovery method)")
        return _evaluate_recovery(method, dataset, split, condition, params, out, run)
    return _evaluate_pose(method, dataset, split, condition, params or {}, out, recovery, recovery_params or {}, run)


def _evaluate_recovery(method, dataset, split, condition, params, out, run: dict) -> EvaluateResult:
    wall = time.perf_counter()
    folder = Path(dataset)
    manifest, condition, rows = split_rows(folder, condition, split)
    restored = restored_images(folder, method, split, condition, params, out, **run)
    _warn_on_training_split(restored.method, manifest, condition, split)
    clean = load_images(folder, rows.clean_path)
    table = recovery_results(rows, restored.samples, restored.images, clean, folder)

    trained_in = trained_elsewhere(restored.method, manifest, condition)
    label = record_label(restored.entry["label"], trained_in)
    path = record_path(out, manifest["dataset_id"], condition, split, "recovery", label)
    samples_path = path.with_suffix(".parquet")
    write_parquet(samples_path, table)
    _write_examples(path.with_name(f"{label}.examples.npz"), table, rows, restored.images, clean, folder)
    record = new_record(manifest, condition, split, "recovery", method, label, restored.method)
    if getattr(restored.method, "training", None):     # a learned method: in its own domain, or a transfer result
        record["transfer"] = trained_in is not None
        record["trained_in"] = trained_in
    record.update({
        "inputs": {"noise": run["noise"], "kernel": run["kernel"]},
        "execution": _execution(run, restored.computed),
        "metrics": recovery_metrics(table),
        "metrics_succeeded": recovery_metrics(table[~table.failed.astype(bool)]),
        "samples": len(table),
        "failed": int(table.failed.sum()),
        "discrepancy_not_met": (int((~table.discrepancy_met.astype(bool) & ~table.failed).sum())
                                if "discrepancy_met" in table else None),
        "seconds_per_image": restored.entry["seconds_per_image"],
        "wall_seconds": time.perf_counter() - wall,
        "restored": {"entry": restored.folder.relative_to(split_dir(out, manifest["dataset_id"], condition, split))
                     .as_posix(), "images_sha256": restored.sha256, "key_sha256": restored.entry["key_sha256"],
                     "computed_now": restored.computed},
        "results_file": samples_path.name,
    })
    write_record(path, record)
    return EvaluateResult(record, path, samples_path)


def _evaluate_pose(method, dataset, split, condition, params, out, recovery, recovery_params,
                   run: dict) -> EvaluateResult:
    wall = time.perf_counter()
    folder = Path(dataset)
    manifest, condition, rows = split_rows(folder, condition, split)
    method_class(method)              # an unknown name fails before any recovery runs
    restored = restored_images(folder, recovery, split, condition, recovery_params, out, **run)
    variant = {"name": recovery, "label": restored.entry["label"]}
    upstream_path = record_path(out, manifest["dataset_id"], condition, split, "recovery",
                                record_label(variant["label"], trained_elsewhere(restored.method, manifest, condition)))
    if recovery == CLEAN:
        upstream_info = {"label": CLEAN, "name": CLEAN, "oracle": True, "params": {}, "record": None,
                         "record_sha256": None, "images_sha256": restored.sha256}
    else:
        upstream = load_record(upstream_path) if upstream_path.is_file() else None
        if upstream is None or upstream.get("restored", {}).get("images_sha256") != restored.sha256:
            upstream = _evaluate_recovery(recovery, folder, split, condition, recovery_params, out, run).record
        upstream_info = {"label": restored.entry["label"], "name": recovery, "oracle": False,
                         "params": upstream["method"]["params"],
                         "record": upstream_path.relative_to(split_dir(out, manifest["dataset_id"], condition, split))
                         .as_posix(), "record_sha256": sha256_file(upstream_path), "images_sha256": restored.sha256}
    resolve = getattr(method_class(method), "resolve_params", None)
    if resolve is not None:
        params = resolve(dict(params), folder, manifest, condition, recovery=variant)
    instance = get_method(method, task="pose", **params)
    fitted = None
    if callable(getattr(instance, "fit", None)):       # a method that needs the train split (nearest-train)
        reference = restored_images(folder, recovery, "train", condition, recovery_params, out, **run)
        train_rows = split_rows(folder, condition, "train")[2]
        ok = ~reference.samples.failed.to_numpy(bool)
        instance.fit(reference.images[ok], train_rows[ROTATION_COLUMNS].to_numpy(np.float64).reshape(-1, 3, 3)[ok])
        fitted = {"split": "train", "images": int(ok.sum()), "images_sha256": reference.sha256}

    _warn_on_training_split(instance, manifest, condition, split, fitted is not None)
    usable = ~restored.samples.failed.to_numpy(bool)
    n = len(rows)
    predicted = np.full((n, 3, 3), np.nan)
    failure = np.where(usable, "", "recovery failed").astype(object)
    t0 = time.perf_counter()
    output = np.asarray(instance.predict(restored.images[usable]), dtype=np.float64) if usable.any() else None
    seconds = time.perf_counter() - t0
    if output is not None:
        if output.shape != (int(usable.sum()), 3, 3):
            failure[usable] = f"predict returned shape {output.shape}, expected ({int(usable.sum())}, 3, 3)"
        else:
            predicted[usable] = output
    table = pose_results(rows, predicted, failure)
    failed = table.failed.to_numpy(bool)

    trained_in = trained_elsewhere(instance, manifest, condition)
    label = record_label(method_label(method, instance.params if hasattr(instance, "params") else params), trained_in)
    path = record_path(out, manifest["dataset_id"], condition, split, "pose", label, restored.entry["label"])
    samples_path = path.with_suffix(".parquet")
    write_parquet(samples_path, table)
    record = new_record(manifest, condition, split, "pose", method, label, instance)
    training = getattr(instance, "training", None)
    if training:           # trained on another dataset, condition or recovery variant: a transfer result
        record["transfer"] = trained_in is not None or training["input"]["label"] != variant["label"]
        record["trained_in"] = trained_in
    record.update({
        "recovery": upstream_info,
        "oracle": recovery == CLEAN,
        "inputs": {"noise": run["noise"], "kernel": run["kernel"]},
        "execution": _execution(run, restored.computed),
        "fit": fitted,
        "metrics": pose_metrics(table),
        "metrics_succeeded": pose_metrics(table[~failed]),
        "samples": n,
        "failed": int(failed.sum()),
        "seconds_per_image": seconds / max(int(usable.sum()), 1),
        "wall_seconds": time.perf_counter() - wall,
        "results_file": samples_path.name,
    })
    write_record(path, record)
    return EvaluateResult(record, path, samples_path)


def recovery_results(rows: pd.DataFrame, samples: pd.DataFrame, images: np.ndarray,
                     clean: np.ndarray, folder: Path) -> pd.DataFrame:
    """Per-sample recovery results: ``rows`` (the split's index rows) joined with the
    method's per-sample table ``samples`` (``sample_id``, ``failed`` and its info), and the
    metrics of each restored image against its clean one; a failed image scores each
    metric's worst value (:func:`rsobench.bench.metrics.worst_recovery_value`, from the
    degraded images of ``folder``, the dataset)."""
    table = rows[["sample_id", "rotation_group", "noise_scale", "noise_sigma_true"]].copy()
    table = table.merge(samples, on="sample_id", how="left", validate="one_to_one")
    failed = table.failed.to_numpy(bool)
    scores = [image_metrics(est, truth) if not bad else {} for est, truth, bad in zip(images, clean, failed)]
    table = pd.concat([table, pd.DataFrame(scores, index=table.index)], axis=1)
    for name in RECOVERY_METRICS:
        if name not in table:
            table[name] = np.nan
    if failed.any():
        where = np.flatnonzero(failed)
        degraded = load_images(folder, rows.degraded_path.iloc[where])
        nones = [image_metrics(image, clean[k]) for image, k in zip(degraded, where)]
        own = {name: table[name].to_numpy(np.float64)[~failed] for name in RECOVERY_METRICS}
        for name in RECOVERY_METRICS:
            table.loc[table.index[where], name] = [worst_recovery_value(name, own[name], none.get(name, np.nan))
                                                   for none in nones]
    return table


def recovery_metrics(table: pd.DataFrame) -> dict:
    """A recovery record's metric summaries."""
    return {name: summarize(table[name]) for name in RECOVERY_METRICS}


def pose_results(rows: pd.DataFrame, predicted: np.ndarray, failure: np.ndarray) -> pd.DataFrame:
    """Per-sample pose results: the angular error, rotation-matrix MSE and SPEED+ score of
    each predicted rotation ``predicted`` (N, 3, 3) against the label of record, the labels
    and predictions themselves, and ``failed``/``failure``. ``failure`` holds a reason
    per sample ("" for none); a prediction that is not a rotation becomes one. A failed row
    scores :data:`rsobench.bench.metrics.WORST_POSE` (its prediction stays in the table)."""
    failure = np.asarray(failure, dtype=object).copy()
    for k in np.flatnonzero(failure == ""):
        try:
            check_rotations(predicted[k])
        except SpecError as exc:
            failure[k] = f"not a rotation ({exc.value})"
    failed = failure != ""
    n = len(rows)
    truth = rows[ROTATION_COLUMNS].to_numpy(np.float64).reshape(-1, 3, 3)
    table = rows[["sample_id", "rotation_group"]].copy()
    table["failed"], table["failure"] = failed, failure.astype(str)
    for name, fn in (("angular_error", angular_error), ("rotation_mse", rotation_mse),
                     ("speed_score", speed_orientation_score)):
        values = np.full(n, WORST_POSE[name])          # a failed row counts at the worst value
        if (~failed).any():
            values[~failed] = fn(predicted[~failed], truth[~failed])
        table[name] = values
    table[ROTATION_COLUMNS] = truth.reshape(n, 9)        # the labels, for the leaderboard's error analysis
    table[PRED_COLUMNS] = predicted.reshape(n, 9)
    return table


def pose_metrics(table: pd.DataFrame) -> dict:
    """A pose record's metric summaries."""
    return {"angular_error": pose_summary(table.angular_error), "rotation_mse": summarize(table.rotation_mse),
            "speed_score": summarize(table.speed_score)}


def _execution(run: dict, computed: bool) -> dict:
    """Where the recovery ran: this process, a LocalCluster, or a scheduler (or read from
    the store, when it was computed before)."""
    if not computed:
        where = "store"
    elif run["scheduler"]:
        where = "scheduler"
    else:
        where = "process" if run["workers"] == 1 else "local-cluster"
    return {"recovery_ran_in": where, "workers": run["workers"] if where == "local-cluster" else None,
            "batch_size": run["batch_size"]}


def _warn_on_training_split(instance, manifest: dict, condition: str, split: str, fitted: bool = False) -> None:
    """A method scored on the very split it learnt from (a checkpoint's training split, or
    the split ``fit`` was given) gets a warning; a store entry of that split used as
    another method's training input does not."""
    training = getattr(instance, "training", None)
    trained_here = bool(training) and training["dataset"]["spec_sha256"] == manifest["spec_sha256"] \
        and training["condition"] == condition
    if split == "train" and (trained_here or fitted):
        warnings.warn(f"{manifest['dataset_id']} {condition}/train is the split this method learnt from: "
                      "its scores there measure fit, not generalisation", UserWarning, stacklevel=4)


def _write_examples(path: Path, table: pd.DataFrame, rows: pd.DataFrame, restored: np.ndarray, clean: np.ndarray,
                    folder: Path) -> None:
    """The best and the worst sample by footprint MSE: degraded, restored and clean."""
    values = table[EXAMPLE_METRIC].to_numpy(np.float64)
    finite = np.flatnonzero(np.isfinite(values) & ~table.failed.to_numpy(bool))     # a failed row has no image
    if not len(finite):
        return
    picks = {"best": finite[np.argmin(values[finite])], "worst": finite[np.argmax(values[finite])]}
    positions = list(picks.values())
    write_npz(path, keys=np.array(list(picks)), metric=np.array(EXAMPLE_METRIC),
              values=values[positions], sample_ids=table.sample_id.to_numpy()[positions],
              degraded=load_images(folder, rows.degraded_path.iloc[positions]), restored=restored[positions],
              clean=clean[positions])
