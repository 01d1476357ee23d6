"""Leaderboard tables and plots from evaluation records (never re-runs a method).

``build_leaderboard(results, out)`` reads every record under ``results`` (the newest
record of each run wins), copies the records it used, their per-sample results and
examples under ``out/records/`` (same layout as ``results``), and writes per dataset,
condition and split, with ``<stem> = <dataset_id>-<condition>-<split>``:

- ``<stem>-recovery.{md,csv,tex}``: one row per recovery method, the paper's Table 1
  (MSE, PSNR, SSIM, on the whole frame and on the object's footprint) with the median
  footprint MSE, time per image, failures and images where the discrepancy principle was not met;
  ``<stem>-recovery-boxplots.png`` (MSE, PSNR, SSIM per method) and
  ``<stem>-recovery-examples.png`` (the best and worst image by footprint MSE, crops
  centred on the object, one row per method);
- ``<stem>-pose.{md,csv,tex}``: one row per (pose method, recovery variant), the paper's
  Table 2 (angular error mean and std) and Table 3 (rotation-matrix MSE mean and std),
  with the model of a learned method (backbone, initialisation, crop, rotation
  representation, and its training input where that differs: a transfer result),
  median angular error, accuracy within 10 and 30 degrees and failures. A learned row
  pools its seeds (records that differ only in seed and epochs): the mean over seeds of
  each metric, the std over seeds of the mean angular error beside it, the epochs, and
  the share of the degradation gap closed, ``(none - variant) / (none - clean)``. Only
  runs of a preset as shipped (no setting changed but the seed) are rows here; a run
  that changes a setting is labelled by it (``resnet18-svd-cpu [rotation=quat]``) and
  appears in the ablation tables. The clean-image oracle (``--recovery clean``) is
  marked and never ranked; ``<stem>-pose-violins.png``: one panel per pose method, one
  violin per recovery variant (seeds pooled), the oracle last and shaded;
- ``<stem>-pose-paired.{md,csv}``: for each pose method and recovery variant against
  ``none`` (and against ``clean``), and for the variant of lowest mean error against each
  other variant, the paired difference of angular error on the same
  test images, pooled over seeds, with its bootstrap interval and a verdict
  (:mod:`rsobench.bench.compare`);
- ``<stem>-pose-errors.{md,csv}``: per pose record, the share of errors above 150 degrees
  and how many of those are flips about a body axis (:mod:`rsobench.bench.pose_analysis`),
  and ``<stem>-pose-errors.png`` (error CDFs against chance, the axes of the large
  errors, error against viewing direction); records whose results hold no rotations
  (written before rsobench kept them) are left out;
- ``<stem>-pose-ablation.{md,csv}``, where learned records differ only in their rotation
  representation (same method, recovery, training data and other settings): mean and
  median angular error and accuracy within 30 degrees per representation;
- ``<stem>-pose-seeds.{md,csv}``: one row per learned record (each seed of each row),
  with its budget (epochs, minutes of training);

The transfer table of records that are transfer results is written beside these by
:func:`rsobench.study.transfer.write_transfer_tables`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from ..dataset.layout import ROTATION_COLUMNS
from ..errors import SpecError
from ..figures import STRETCH, new_figure, object_window, save_figure, show_image
from ..files import atomic_write, copy_file
from ..methods.registry import baseline_params
from .compare import error_matrix, paired_difference, shared_images
from .pose_analysis import PRED_COLUMNS, error_figure, error_summary
from .records import find_records, load_record, split_dir

RECOVERY_ORDER = ("none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov", "gk-unet", "unet", "clean")
ORACLE = "clean"            # the oracle input of pose methods (rsobench.methods.store.CLEAN)
SUBMITTED = "submitted"     # the kind of a method scored from a file (rsobench.bench.score)
NOT_VARIANT = ("preset", "checkpoint", "seed")      # record params that do not make another row
POSE_ORDER = ("random", "nearest-train", "resnet18-svd", "resnet50-svd")
ROTATION_ORDER = ("svd", "6d", "quat", "euler")
RECOVERY_COLUMNS = [("mse", "MSE", "{:.3e}"), ("psnr", "PSNR (dB)", "{:.2f}"), ("ssim", "SSIM", "{:.4f}"),
                    ("mse_footprint", "MSE fp", "{:.3e}"), ("psnr_footprint", "PSNR fp (dB)", "{:.2f}"),
                    ("ssim_footprint", "SSIM fp", "{:.4f}")]
EXAMPLE_CROP_PX = 72


def _order(label: str, order: tuple) -> tuple:
    base = next((name for name in order if label == name or label.startswith(name + "-")), None)
    return (order.index(base) if base else len(order), label)


def _record_key(record: dict) -> tuple:
    recovery = record.get("recovery", {}).get("label") if record["task"] == "pose" else None
    return (record["dataset"]["dataset_id"], record["condition"], record["split"], record["task"], recovery,
            record["method"]["label"])


def latest_records(results: Path, skip: Path | None = None,
                   by_dataset: bool = False) -> dict[tuple, tuple[Path, dict]]:
    """The newest record of each run under ``results`` (ignoring those under ``skip`` and,
    with ``by_dataset``, those not under ``results/<their dataset_id>/``)."""
    latest: dict[tuple, tuple[Path, dict]] = {}
    for path in find_records(results):
        if skip is not None and skip in path.resolve().parents:
            continue
        record = load_record(path)
        if record.get("record_schema_version", 0) < 2:
            continue          # records of rsobench 0.1 before the two-task layout
        if by_dataset and path.resolve().relative_to(results.resolve()).parts[0] != record["dataset"]["dataset_id"]:
            continue
        key = _record_key(record)
        if key not in latest or record["created_utc"] > latest[key][1]["created_utc"]:
            latest[key] = (path, record)
    return latest


def board_records(results: Path, out: Path) -> dict[tuple, tuple[Path, dict]]:
    """The newest record of each run under ``results`` for a board in ``out``: the copies
    under ``out`` are left out (an earlier run's), unless ``results`` is the board's own
    ``records/`` folder. There, only the records laid out by dataset
    (``records/<dataset_id>/...``) count: rows kept apart under ``records/<folder>/`` (a
    recipe row, whose label may be a main row's: epochs are not in a label) never enter the
    main tables, nor are they copied over a main row's record."""
    inside = out.resolve() in (results.resolve(), *results.resolve().parents)
    own = results.resolve() == (out / "records").resolve()
    return latest_records(results, None if inside else out.resolve(), by_dataset=own)


def recovery_frame(records: list[dict]) -> pd.DataFrame:
    """One row per recovery method: mean and std of each metric, time, failures."""
    rows = []
    for r in sorted(records, key=lambda r: _order(r["method"]["label"], RECOVERY_ORDER)):
        submitted = " (submitted)" if r["method"].get("kind") == SUBMITTED else ""
        row = {"method": r["method"]["label"] + submitted, "samples": r["samples"], "failed": r["failed"]}
        for key, _, _ in RECOVERY_COLUMNS:
            summary = r["metrics"].get(key, {})
            row[key] = summary.get("mean", np.nan)
            row[f"{key}_std"] = summary.get("std", np.nan)
            row[f"{key}_n"] = summary.get("n", 0)
        row["mse_footprint_median"] = r["metrics"].get("mse_footprint", {}).get("median", np.nan)
        row["ms_per_image"] = 1e3 * r["seconds_per_image"]
        row["discrepancy_not_met"] = r.get("discrepancy_not_met")
        row["noise"], row["kernel"] = r["inputs"]["noise"], r["inputs"]["kernel"]
        rows.append(row)
    return pd.DataFrame(rows)


def _pose_key(record: dict) -> tuple:
    return _order(record["method"]["label"], POSE_ORDER), _order(record["recovery"]["label"], RECOVERY_ORDER)


def _run(record: dict) -> tuple[str, str]:
    """A pose record's (method label, recovery label)."""
    return record["method"]["label"], record["recovery"]["label"]


def model_description(record: dict) -> str:
    """The model of a learned pose record in words, e.g. ``resnet18, random init, crop 96
    px, svd``, with ``trained on <label>`` when its training input was another recovery's
    output than the record's (a transfer result); ``-`` without a checkpoint (controls)."""
    checkpoint = record.get("checkpoint")
    if record["method"].get("kind") == SUBMITTED:
        return f"submitted: {record['method']['params']['file']} (sha256 {record['method']['params']['sha256'][:12]})"
    if not checkpoint:
        return "-"
    settings = checkpoint.get("settings", {})
    if settings.get("weights", "none") == "none":
        weights = "random init"
    else:
        weights = "ImageNet fine-tuned" if settings.get("finetune") else "ImageNet frozen"
    crop = f"crop {settings['crop_px']} px" if settings.get("crop_px") else "full frame"
    parts = [settings.get("backbone"), weights, crop, settings.get("rotation")]
    trained_on = checkpoint.get("input", {}).get("label")
    if trained_on and trained_on != record["recovery"]["label"]:
        parts.append(f"trained on {trained_on}")
    return ", ".join(part for part in parts if part)


def is_oracle(record: dict) -> bool:
    """True for a pose record on the clean renders (the oracle input)."""
    return bool(record.get("oracle")) or record["recovery"]["label"] == ORACLE


def row_label(record: dict) -> str:
    """A pose row's label: the method (``-<preset>`` for a learned one), then the settings
    it changed from the preset in brackets, without the seed: ``resnet18-svd-cpu
    [rotation=quat]``. A control's label is its name, then the settings it changed from
    its shipped defaults in brackets: ``nearest-train [train_samples=800]``."""
    params = record["method"].get("params", {})
    if not record.get("checkpoint"):
        name = record["method"].get("name") or record["method"]["label"]
        defaults = baseline_params(name)
        settings = {k: v for k, v in params.items() if k not in NOT_VARIANT}
        changed = {k: v for k, v in settings.items() if k in defaults and defaults[k] != v}
        if record["method"]["label"] == name or not changed or not settings.keys() <= defaults.keys():
            return record["method"]["label"]          # as shipped, or settings the defaults do not name
        return f"{name} [{', '.join(f'{k}={_value(v)}' for k, v in sorted(changed.items()))}]"
    changed = {k: v for k, v in params.items() if k not in NOT_VARIANT}
    base = f"{_family(record)}-{params['preset']}" if params.get("preset") else record["method"]["label"]
    if not changed:
        return base
    return f"{base} [{', '.join(f'{k}={_value(v)}' for k, v in sorted(changed.items()))}]"


def _value(value) -> str:
    if isinstance(value, list):
        return "[" + ",".join(str(v) for v in value) + "]"
    return str(value)


def _seed(record: dict):
    return (record.get("checkpoint") or {}).get("settings", {}).get("seed")


def by_seed(items: list, record=lambda item: item) -> list:
    """Records (or items holding one: ``record`` gets it) in the order of their training
    seeds (a control, which has none, last): the order of the rows of a row's
    :func:`rsobench.bench.compare.error_matrix`, which the bootstrap's draws follow, so that
    every table draws one interval for one comparison."""
    return sorted(items, key=lambda item: (_seed(record(item)) is None, _seed(record(item)) or 0))


def pose_groups(records: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """Records by (row label, recovery label): a learned row's seeds together (the same
    method, settings, training data and input), each control on its own, in table order."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in sorted(records, key=_pose_key):
        checkpoint = r.get("checkpoint") or {}
        key = (row_label(r), r["recovery"]["label"])
        if r.get("trained_in"):                # learnt on another dataset or condition: a transfer result
            key = (f"{key[0]} (trained in {r['trained_in']['dataset_id']}/{r['trained_in']['condition']})", key[1])
        if checkpoint and checkpoint.get("input", {}).get("label") not in (None, r["recovery"]["label"]):
            key = (f"{key[0]} (trained on {checkpoint['input']['label']})", key[1])      # a transfer result
        groups.setdefault(key, []).append(r)
    groups = {key: by_seed(group) for key, group in groups.items()}
    order = sorted(groups, key=lambda k: (_order(groups[k][0]["method"]["label"], POSE_ORDER),
                                          is_oracle(groups[k][0]), _order(k[1], RECOVERY_ORDER), k[0]))
    return {k: groups[k] for k in order}


def main_groups(groups: dict) -> dict:
    """The groups of the main table: controls and learned rows of a preset as shipped
    (transfer results included: their label says what they were trained on)."""
    return {k: g for k, g in groups.items() if "[" not in k[0]}


def pose_frame(records: list[dict], groups: dict | None = None) -> pd.DataFrame:
    """One row per (pose method, recovery variant), seeds pooled: Tables 2 and 3 and more."""
    groups = main_groups(pose_groups(records)) if groups is None else groups
    rows = []
    for (label, recovery), group in groups.items():
        angles = [r["metrics"]["angular_error"] for r in group]
        matrices = [r["metrics"]["rotation_mse"] for r in group]
        means = np.array([a.get("mean", np.nan) for a in angles])
        checkpoints = [r.get("checkpoint") or {} for r in group]
        epochs = sorted({(c.get("budget") or {}).get("epochs", c.get("epoch")) for c in checkpoints} - {None})
        learned = bool(group[0].get("checkpoint"))
        rows.append({
            "method": label, "recovery": recovery, "oracle": is_oracle(group[0]), "model": model_description(group[0]),
            "seeds": len(group) if learned else np.nan,
            "epochs": ", ".join(str(e) for e in epochs) if epochs else ("?" if learned else "-"),
            "samples": group[0]["samples"], "failed": int(sum(r["failed"] for r in group)),
            "n": int(sum(a.get("n", 0) for a in angles)),
            "angular_error": float(np.mean(means)),
            "angular_error_seed_std": float(np.std(means, ddof=1)) if len(means) > 1 else np.nan,
            "angular_error_std": float(np.mean([a.get("std", np.nan) for a in angles])),
            "angular_error_median": float(np.mean([a.get("median", np.nan) for a in angles])),
            "rotation_mse": float(np.mean([m.get("mean", np.nan) for m in matrices])),
            "rotation_mse_std": float(np.mean([m.get("std", np.nan) for m in matrices])),
            "acc_10deg": float(np.mean([a.get("acc_10deg", np.nan) for a in angles])),
            "acc_30deg": float(np.mean([a.get("acc_30deg", np.nan) for a in angles])),
            "ms_per_image": 1e3 * float(np.mean([r["seconds_per_image"] for r in group])),
        })
    frame = pd.DataFrame(rows)
    if len(frame):
        frame["gap_closed"] = [_gap_closed(frame, row) for _, row in frame.iterrows()]
    return frame


def _gap_closed(frame: pd.DataFrame, row) -> float:
    """``(none - variant) / (none - clean)`` of a learned row's mean error (NaN without both)."""
    if pd.isna(row.seeds) or row.oracle or row.recovery == "none":
        return np.nan
    same = frame[frame.method == row.method]
    none, clean = same[same.recovery == "none"], same[same.oracle]
    if none.empty or clean.empty or none.angular_error.iloc[0] == clean.angular_error.iloc[0]:
        return np.nan
    return float((none.angular_error.iloc[0] - row.angular_error)
                 / (none.angular_error.iloc[0] - clean.angular_error.iloc[0]))


def measurable_gaps(frame: pd.DataFrame, paired: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with the share of the gap closed left out (NaN) for a method whose oracle
    is not measurably better than ``none`` (the paired verdict of clean against none is not
    "helps"): a share of a gap that the images cannot show is noise over noise."""
    frame = frame.copy()
    if "gap_closed" not in frame or paired.empty:
        return frame
    gap = paired[paired.reference.eq("none") & paired.recovery.eq(ORACLE)]
    shown = set(gap[gap.verdict == "helps"].method)
    frame.loc[~frame.method.isin(shown), "gap_closed"] = np.nan
    return frame


def _best_variant(groups: dict, samples: dict, label: str) -> tuple[str, list[str]]:
    """The recovery variant of ``label`` (not ``none``, not the oracle) with the lowest mean
    angular error on the images all its variants share, seeds pooled, and the others."""
    variants = sorted(recovery for (method, recovery), group in groups.items()
                      if method == label and recovery != "none" and not is_oracle(group[0]))
    if len(variants) < 2:
        return "", []
    rows = {v: [samples[_run(r)] for r in groups[(label, v)]] for v in variants}
    ids = shared_images(*rows.values())
    if not len(ids):
        return "", []
    best = min(variants, key=lambda v: error_matrix(rows[v], ids).mean())
    return best, [v for v in variants if v != best]


def paired_frame(groups: dict, samples: dict) -> pd.DataFrame:
    """For each method, each recovery variant against ``none`` and against the oracle, the
    oracle against ``none`` (the gap), and the best variant (lowest mean error) against each
    other one (is it measurably the best?): the paired difference of angular error on the
    shared test images, seeds pooled (:func:`rsobench.bench.compare.paired_difference`)."""
    pairs = []
    for (label, recovery), group in groups.items():
        if is_oracle(group[0]):
            pairs.append((label, recovery, "none"))
        else:
            pairs += [(label, recovery, reference) for reference in ("none", ORACLE)
                      if recovery not in ("none", reference)]
    for label in sorted({method for method, _ in groups}):
        best, others = _best_variant(groups, samples, label)
        pairs += [(label, best, other) for other in others]
    rows = []
    for label, recovery, reference in sorted(pairs, key=lambda p: is_oracle(groups[p[:2]][0])):
        if (label, reference) not in groups:
            continue
        these = [samples[_run(r)] for r in groups[(label, recovery)]]
        others = [samples[_run(r)] for r in groups[(label, reference)]]
        ids = shared_images(these, others)
        if not len(ids):
            continue
        diff = paired_difference(error_matrix(these, ids), error_matrix(others, ids))
        rows.append({"method": label, "recovery": recovery, "reference": reference, "images": diff.images,
                     "seeds": diff.seeds_variant, "reference_seeds": diff.seeds_reference,
                     "difference": diff.mean, "low": diff.low, "high": diff.high, "verdict": diff.verdict})
    return pd.DataFrame(rows)


def _family(record: dict) -> str:
    """A pose method's name (``resnet18-svd``): the record's, else its label up to the preset."""
    method = record["method"]
    if method.get("name"):
        return method["name"]
    preset = method.get("params", {}).get("preset")
    base = method["label"].rpartition(f"-{preset}")[0] if preset else ""
    return base or method["label"]


def _varied_groups(records: list[dict], varied: str) -> list[list[dict]]:
    """Groups of learned records of one method, recovery and training data whose checkpoint
    settings differ only in ``varied``, holding two values of it or more."""
    groups: dict[str, list[dict]] = {}
    for r in sorted(records, key=_pose_key):
        checkpoint = r.get("checkpoint") or {}
        settings = checkpoint.get("settings", {})
        if varied not in settings:
            continue
        rest = {k: v for k, v in settings.items() if k != varied}
        key = json.dumps([_family(r), r["recovery"]["label"], checkpoint.get("dataset"), checkpoint.get("condition"),
                          checkpoint.get("input", {}).get("label"), rest], sort_keys=True, default=str)
        groups.setdefault(key, []).append(r)
    return [group for group in groups.values() if len({r["checkpoint"]["settings"][varied] for r in group}) > 1]


def pose_error_frame(records: list[dict], samples: dict[tuple[str, str], pd.DataFrame]) -> pd.DataFrame:
    """One row per pose record (``samples`` keyed by method and recovery label): its
    :func:`~rsobench.bench.pose_analysis.error_summary`."""
    return pd.DataFrame([{"method": row_label(r), "recovery": r["recovery"]["label"], "seed": _seed(r),
                          "model": model_description(r), **error_summary(samples[_run(r)])}
                         for r in sorted(records, key=_pose_key)])


def pose_ablation_frame(records: list[dict]) -> pd.DataFrame:
    """One row per record of each group differing only in the rotation representation."""
    rows = []
    for group in _varied_groups(records, "rotation"):
        for r in sorted(group, key=lambda r: _order(r["checkpoint"]["settings"]["rotation"], ROTATION_ORDER)):
            angle = r["metrics"]["angular_error"]
            rows.append({"family": _family(r), "method": row_label(r), "recovery": r["recovery"]["label"],
                         "seed": _seed(r), "model": model_description(r),
                         "rotation": r["checkpoint"]["settings"]["rotation"],
                         "n": angle.get("n", 0), "angular_error": angle.get("mean", np.nan),
                         "angular_error_median": angle.get("median", np.nan),
                         "acc_30deg": angle.get("acc_30deg", np.nan)})
    return pd.DataFrame(rows)


def pose_seed_frame(groups: dict) -> pd.DataFrame:
    """One row per learned record of each row (``groups`` from :func:`pose_groups`): its
    seed, budget and test scores; the main table's figures are their means."""
    rows = []
    for (label, recovery), group in groups.items():
        for r in group:
            checkpoint = r.get("checkpoint")
            if not checkpoint:
                continue
            angle, budget = r["metrics"]["angular_error"], checkpoint.get("budget") or {}
            rows.append({"method": label, "recovery": recovery, "oracle": is_oracle(r), "seed": _seed(r),
                         "record_label": r["method"]["label"], "epochs": budget.get("epochs", checkpoint.get("epoch")),
                         "best_epoch": checkpoint.get("best_epoch"), "samples_seen": budget.get("samples_seen"),
                         "train_minutes": budget["train_seconds"] / 60 if "train_seconds" in budget else np.nan,
                         "angular_error": angle.get("mean", np.nan),
                         "angular_error_median": angle.get("median", np.nan),
                         "acc_30deg": angle.get("acc_30deg", np.nan)})
    return pd.DataFrame(rows)


def _fmt(value, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and np.isnan(value)) else fmt.format(value)


def recovery_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown: means with std in parentheses, the median footprint MSE (one saturated glint
    can rank rows by their mean alone), time, failures, discrepancy principle."""
    head = ["Method", *[name for _, name, _ in RECOVERY_COLUMNS], "MSE fp median", "ms/image", "failed",
            "DP not met"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, row in frame.iterrows():
        cells = [row.method] + [f"{_fmt(row[k], f)} ({_fmt(row[k + '_std'], f)})" for k, _, f in RECOVERY_COLUMNS]
        cells += [_fmt(row.mse_footprint_median, "{:.3e}"), f"{row.ms_per_image:.1f}", f"{int(row.failed)}",
                  "-" if pd.isna(row.discrepancy_not_met) else f"{int(row.discrepancy_not_met)}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _markdown(title: str, head: list[str], body: list[list[str]], note: str = "") -> str:
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines + ([f"\n{note}"] if note else [])) + "\n"


def _seed_cell(value) -> str:
    return "-" if value is None or pd.isna(value) else str(int(value))


def _percent(value) -> str:
    return _fmt(100 * value, "{:.0f}%")


def pose_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown: the paper's Tables 2 and 3 side by side, seeds pooled, with median,
    accuracy and the share of the degradation gap closed."""
    head = ["Pose method", "Recovery", "Model", "Seeds", "Epochs", "Angular error (rad)", "seed std", "Median (rad)",
            "Rotation MSE", "<= 10 deg", "<= 30 deg", "Gap closed", "ms/image", "failed"]
    body = [[row.method, f"{row.recovery} (oracle)" if row.oracle else row.recovery, row.model,
             "-" if pd.isna(row.seeds) else f"{int(row.seeds)}", str(row.epochs),
             f"{_fmt(row.angular_error, '{:.3f}')} ({_fmt(row.angular_error_std, '{:.3f}')})",
             _fmt(row.angular_error_seed_std, "{:.3f}"), _fmt(row.angular_error_median, "{:.3f}"),
             f"{_fmt(row.rotation_mse, '{:.4f}')} ({_fmt(row.rotation_mse_std, '{:.4f}')})",
             _percent(row.acc_10deg), _percent(row.acc_30deg), _percent(row.gap_closed), f"{row.ms_per_image:.2f}",
             f"{int(row.failed)}"]
            for _, row in frame.iterrows()]
    return _markdown(title, head, body, "Learned rows: the mean over seeds of each figure; the std across images "
                                        "in parentheses, the std over seeds of the mean beside it. Gap closed: "
                                        "(none - variant) / (none - clean) of the mean angular error, shown only "
                                        "where clean is measurably better than none (the paired table). clean is an "
                                        "oracle (the clean renders): a bound, not a method, and never ranked.")


def paired_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`paired_frame`."""
    head = ["Pose method", "Recovery", "Against", "Images", "Seeds", "Mean difference (rad)", "95% interval",
            "Verdict"]
    body = [[row.method, row.recovery, row.reference, f"{int(row.images)}",
             f"{int(row.seeds)} vs {int(row.reference_seeds)}", f"{row.difference:+.3f}",
             f"[{row.low:+.3f}, {row.high:+.3f}]", row.verdict] for _, row in frame.iterrows()]
    return _markdown(title, head, body, "Paired on the same test images: the variant's angular error minus the "
                                        "reference's, averaged over images and seeds (negative: lower error). "
                                        "Rows against another recovery variant compare the variant of lowest "
                                        "mean error with each other one. "
                                        "The interval is a bootstrap that resamples the images (jointly) and each "
                                        "row's seeds (rsobench.bench.compare).")


def pose_errors_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`pose_error_frame`."""
    head = ["Pose method", "Recovery", "Seed", "Model", "n", "> 150 deg", "near x", "near y", "near z", "near none",
            "Median (rad)"]
    body = [[row.method, row.recovery, _seed_cell(row.seed), row.model, f"{int(row.n)}", _percent(row.above_150deg),
             *[_percent(row[f"near_{a}"]) for a in ("x", "y", "z", "none")], _fmt(row.angular_error_median, "{:.3f}")]
            for _, row in frame.iterrows()]
    return _markdown(title, head, body, "Near an axis: of the errors above 150 deg, those whose error rotation "
                                        "R_est^T R turns about an axis within 20 deg of that body axis (a flip).")


def pose_ablation_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`pose_ablation_frame`."""
    head = ["Pose method", "Recovery", "Seed", "Model", "Rotation", "Angular error (rad)", "Median (rad)",
            "<= 30 deg"]
    body = [[row.method, row.recovery, _seed_cell(row.seed), row.model, row.rotation, _fmt(row.angular_error, "{:.3f}"),
             _fmt(row.angular_error_median, "{:.3f}"), _percent(row.acc_30deg)] for _, row in frame.iterrows()]
    return _markdown(title, head, body)


def pose_seeds_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`pose_seed_frame`."""
    head = ["Pose method", "Recovery", "Seed", "Epochs (best)", "Samples seen", "Train min", "Angular error (rad)",
            "Median (rad)", "<= 30 deg", "Record"]
    body = [[row.method, f"{row.recovery} (oracle)" if row.oracle else row.recovery, _seed_cell(row.seed),
             f"{_fmt(row.epochs, '{}')} ({_fmt(row.best_epoch, '{}')})", _fmt(row.samples_seen, "{:,}"),
             _fmt(row.train_minutes, "{:.1f}"), _fmt(row.angular_error, "{:.3f}"),
             _fmt(row.angular_error_median, "{:.3f}"), _percent(row.acc_30deg), row.record_label]
            for _, row in frame.iterrows()]
    return _markdown(title, head, body)


def _latex(head: list[str], body: list[list[str]], caption: str) -> str:
    lines = [r"\begin{table}[h]", r"\centering", rf"\caption{{{caption}}}",
             r"\begin{tabular}{l" + "r" * (len(head) - 1) + "}", r"\toprule", " & ".join(head) + r" \\", r"\midrule"]
    lines += [" & ".join(cell.replace("_", r"\_").replace("%", r"\%") for cell in row) + r" \\" for row in body]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def recovery_latex(frame: pd.DataFrame, caption: str) -> str:
    """booktabs LaTeX of the means, as the paper's Table 1 (time and failures added)."""
    head = ["Method", *[name.replace("fp", "(fp)") for _, name, _ in RECOVERY_COLUMNS], "ms/image", "failed"]
    body = [[row.method, *[_fmt(row[k], f) for k, _, f in RECOVERY_COLUMNS], f"{row.ms_per_image:.1f}",
             f"{int(row.failed)}"] for _, row in frame.iterrows()]
    return _latex(head, body, caption)


def pose_latex(frame: pd.DataFrame, caption: str) -> str:
    """booktabs LaTeX: the paper's Tables 2 and 3 (mean and std) in one table."""
    head = ["Pose method", "Recovery", "Model", "Seeds", "Angular error (rad)", "std", "Rotation MSE", "std",
            "median (rad)", "failed"]
    body = [[row.method, f"{row.recovery} (oracle)" if row.oracle else row.recovery, row.model,
             "-" if pd.isna(row.seeds) else f"{int(row.seeds)}", _fmt(row.angular_error, "{:.3f}"),
             _fmt(row.angular_error_std, "{:.3f}"),
             _fmt(row.rotation_mse, "{:.4f}"), _fmt(row.rotation_mse_std, "{:.4f}"),
             _fmt(row.angular_error_median, "{:.3f}"), f"{int(row.failed)}"] for _, row in frame.iterrows()]
    return _latex(head, body, caption)


def box_plots(samples: dict[str, pd.DataFrame], path: Path, title: str) -> None:
    """Box plots of MSE, PSNR and SSIM per recovery method (the paper's figures)."""
    labels = list(samples)
    fig = new_figure(12, 3.8, layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, (key, name) in zip(axes, (("mse", "MSE"), ("psnr", "PSNR (dB)"), ("ssim", "SSIM"))):
        ax.boxplot([samples[m][key].dropna().to_numpy() for m in labels], showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right", fontsize=8)
        ax.set_title(name)
        if key == "mse":
            ax.set_yscale("log")
    fig.suptitle(title, fontsize=9)
    save_figure(fig, path, dpi=110)


def violin_plots(pooled: dict[tuple[str, str], np.ndarray], oracle: set, path: Path, title: str) -> None:
    """Violins of angular error: one panel per pose method, one violin per recovery
    variant (``pooled``: the errors of all its seeds), the oracle variants last and shaded."""
    methods = list(dict.fromkeys(m for m, _ in pooled))
    widest = max(sum(1 for k in pooled if k[0] == m) for m in methods)
    fig = new_figure(max(7.0, 1.3 * widest + 1.5), 3.2 * len(methods), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(methods), 1, squeeze=False)[:, 0])
    for ax, method in zip(axes, methods):
        keys = sorted((k for k in pooled if k[0] == method), key=lambda k: k in oracle)
        data = [pooled[k] for k in keys]
        shown = [i for i, d in enumerate(data) if len(d)]
        if shown:
            parts = ax.violinplot([data[i] for i in shown], positions=[i + 1 for i in shown], showmedians=True)
            for body, i in zip(parts["bodies"], shown):
                if keys[i] in oracle:
                    body.set_facecolor("lightgrey")
                    body.set_hatch("//")
            for i in shown:
                if keys[i] in oracle:
                    ax.axvspan(i + 0.5, i + 1.5, color="0.93", zorder=0)
        ax.axhline(np.pi / 2 + 2 / np.pi, color="grey", lw=0.8, ls="--", label="chance: mean 2.21 rad")
        ax.set_xticks(range(1, len(keys) + 1), [f"{k[1]} (oracle)" if k in oracle else k[1] for k in keys],
                      rotation=20, ha="right", fontsize=8)
        ax.set_ylim(0, np.pi)
        ax.set_ylabel("angular error (rad)")
        ax.set_title(f"{method}, by recovery variant (seeds pooled)", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=9)
    save_figure(fig, path, dpi=110)


def example_figure(examples: dict[str, dict], path: Path, title: str) -> None:
    """One row per method: the best and the worst image by footprint MSE, each as
    degraded / restored / clean crops centred on the object, one stated stretch."""
    methods = list(examples)
    fig = new_figure(9.6, 1.75 * len(methods) + 0.7, layout="constrained")
    axes = fig.subplots(len(methods), 6, squeeze=False)
    for ax_row, method in zip(axes, methods):
        ex = examples[method]
        for j, key in enumerate(("best", "worst")):
            if key not in list(ex["keys"]):
                continue
            i = list(ex["keys"]).index(key)
            window = object_window(ex["clean"][i], EXAMPLE_CROP_PX)
            for k, name in enumerate(("degraded", "restored", "clean")):
                caption = f"{method}\n{key} #{ex['sample_ids'][i]}: {name}" if k == 0 else f"{key}: {name}"
                if name == "restored":
                    caption += f"\nfp MSE {ex['values'][i]:.2e}"
                show_image(ax_row[3 * j + k], ex[name][i][window], caption, fontsize=6)
    fig.suptitle(f"{title}\n{EXAMPLE_CROP_PX} x {EXAMPLE_CROP_PX} px crops centred on the object; {STRETCH}",
                 fontsize=8)
    save_figure(fig, path, dpi=100)


def build_leaderboard(results: str | Path = "results", out: str | Path = "leaderboard",
                      datasets: Iterable[str] | None = None) -> str:
    """Write tables and plots for every (dataset, condition, split) in ``results``, or
    for the dataset ids in ``datasets`` alone.

    Returns the Markdown of all tables. Raises SpecError when ``results`` holds no record.
    """
    results, out = Path(results), Path(out)
    latest = board_records(results, out)
    if datasets is not None:
        keep = set(datasets)
        latest = {key: item for key, item in latest.items() if key[0] in keep}
    if not latest:
        raise SpecError("--results", str(results), "a folder holding records written by rsobench evaluate")
    out.mkdir(parents=True, exist_ok=True)
    groups: dict[tuple, list[tuple[Path, dict]]] = {}
    for key, item in latest.items():
        groups.setdefault(key[:3], []).append(item)
    texts = []
    for (dataset_id, condition, split), items in sorted(groups.items()):
        stem = f"{dataset_id}-{condition}-{split}"
        copies = split_dir(out / "records", dataset_id, condition, split)
        for path, record in items:
            _copy_record(path, record, results, copies)
        recovery = [(p, r) for p, r in items if r["task"] == "recovery"]
        pose = [(p, r) for p, r in items if r["task"] == "pose"]
        if recovery:
            texts.append(_recovery_outputs(recovery, out, stem, dataset_id, condition, split))
        if pose:
            texts.append(_pose_outputs(pose, out, stem, dataset_id, condition, split))
    return "\n".join(text for text in texts if text)


def _copy_record(path: Path, record: dict, results: Path, copies: Path) -> None:
    """Copy a record, its per-sample results and examples, keeping the task layout."""
    task_dir = path.parent
    target = copies / ("recovery" if record["task"] == "recovery" else f"pose/{record['recovery']['label']}")
    target.mkdir(parents=True, exist_ok=True)
    label = record["method"]["label"]
    for source in (path, task_dir / record["results_file"], task_dir / f"{label}.examples.npz"):
        if source.exists() and source.resolve() != (target / source.name).resolve():
            copy_file(source, target / source.name)


def _write_tables(stem: Path, frame: pd.DataFrame, markdown: str, latex: str) -> None:
    """``<stem>.md``, ``.csv`` and ``.tex``, each written atomically."""
    atomic_write(stem.with_name(stem.name + ".md"), lambda tmp: tmp.write_text(markdown))
    atomic_write(stem.with_name(stem.name + ".csv"), lambda tmp: frame.to_csv(tmp, index=False))
    atomic_write(stem.with_name(stem.name + ".tex"), lambda tmp: tmp.write_text(latex))


def _write_md_csv(stem: Path, frame: pd.DataFrame, markdown: str) -> None:
    """``<stem>.md`` and ``.csv``, each written atomically."""
    atomic_write(stem.with_name(stem.name + ".md"), lambda tmp: tmp.write_text(markdown))
    atomic_write(stem.with_name(stem.name + ".csv"), lambda tmp: frame.to_csv(tmp, index=False))


def _recovery_outputs(items, out: Path, stem: str, dataset_id: str, condition: str, split: str) -> str:
    items = sorted(items, key=lambda item: _order(item[1]["method"]["label"], RECOVERY_ORDER))
    records = [r for _, r in items]
    frame = recovery_frame(records)
    title = f"Image recovery: {dataset_id}, condition {condition}, {split} split ({records[0]['samples']} images)"
    markdown = recovery_markdown(frame, title)
    _write_tables(out / f"{stem}-recovery", frame, markdown,
                  recovery_latex(frame, f"Image recovery on {dataset_id} ({condition}, {split})"))
    samples, examples = {}, {}
    for path, record in items:
        label = record["method"]["label"]
        samples[label] = pd.read_parquet(path.parent / record["results_file"])
        npz = path.parent / f"{label}.examples.npz"
        if npz.exists():
            with np.load(npz) as data:
                examples[label] = {k: data[k] for k in data.files}
    box_plots(samples, out / f"{stem}-recovery-boxplots.png", title)
    if examples:
        example_figure(examples, out / f"{stem}-recovery-examples.png", title)
    return markdown


def _pose_outputs(items, out: Path, stem: str, dataset_id: str, condition: str, split: str) -> str:
    items = sorted(items, key=lambda item: _pose_key(item[1]))
    records = [r for _, r in items]
    samples = {_run(r): pd.read_parquet(p.parent / r["results_file"]) for p, r in items}
    groups = pose_groups(records)
    main = main_groups(groups)
    frame = pose_frame(records, main)
    paired = paired_frame(main, samples)
    frame = measurable_gaps(frame, paired)
    title = f"Pose estimation: {dataset_id}, condition {condition}, {split} split ({records[0]['samples']} images)"
    texts = [pose_markdown(frame, title)]
    _write_tables(out / f"{stem}-pose", frame, texts[0],
                  pose_latex(frame, f"Pose estimation on {dataset_id} ({condition}, {split}): angular error (rad) "
                                    "and rotation-matrix MSE"))
    pooled = {key: np.concatenate([samples[_run(r)].angular_error.dropna().to_numpy() for r in group])
              for key, group in main.items()}
    violin_plots(pooled, {key for key, group in main.items() if is_oracle(group[0])},
                 out / f"{stem}-pose-violins.png", title)
    if len(paired):
        texts.append(paired_markdown(paired, f"Does recovery help pose? Paired differences: {dataset_id}, "
                                             f"{condition}, {split}"))
        _write_md_csv(out / f"{stem}-pose-paired", paired, texts[-1])

    analysed = [r for r in records if set(ROTATION_COLUMNS + PRED_COLUMNS) <= set(samples[_run(r)])]   # older: none
    if analysed:
        errors = pose_error_frame(analysed, samples)
        texts.append(pose_errors_markdown(errors, f"Large pose errors: {dataset_id}, {condition}, {split}"))
        _write_md_csv(out / f"{stem}-pose-errors", errors, texts[-1])
        learned = [r for r in analysed if r.get("checkpoint") and not is_oracle(r)]
        best = min(learned, key=lambda r: r["metrics"]["angular_error"].get("mean", np.inf)) if learned else None
        shown = [r for r in analysed if _family(r) != "random"] or analysed    # chance is the figure's dashed curve
        names = {_run(r): "{} after {}".format(*_run(r)) for r in shown}
        error_figure({names[_run(r)]: samples[_run(r)] for r in shown}, out / f"{stem}-pose-errors.png", title,
                     highlight=names[_run(best)] if best else None)
    ablation = pose_ablation_frame(records)
    if len(ablation):
        texts.append(pose_ablation_markdown(ablation, f"Pose rotation representation: {dataset_id}, {condition}, "
                                                      f"{split}"))
        _write_md_csv(out / f"{stem}-pose-ablation", ablation, texts[-1])
    seeds = pose_seed_frame(groups)
    if len(seeds):
        texts.append(pose_seeds_markdown(seeds, f"Pose seeds: {dataset_id}, {condition}, {split}"))
        _write_md_csv(out / f"{stem}-pose-seeds", seeds, texts[-1])
    return "\n".join(texts)
