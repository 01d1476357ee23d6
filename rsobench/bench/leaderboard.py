"""Leaderboard tables and plots from evaluation records (never re-runs a method).

``build_leaderboard(results, out)`` reads every record under ``results`` (the newest
record of each run wins), copies the records it used, their per-sample results and
examples under ``out/records/`` (same layout as ``results``), and writes per dataset,
condition and split, with ``<stem> = <dataset_id>-<condition>-<split>``:

- ``<stem>-recovery.{md,csv,tex}``: one row per recovery method, the paper's Table 1
  (MSE, PSNR, SSIM, on the whole frame and on the object's footprint) with time per
  image, failures and images where the discrepancy principle was not met;
  ``<stem>-recovery-boxplots.png`` (MSE, PSNR, SSIM per method) and
  ``<stem>-recovery-examples.png`` (the best and worst image by footprint MSE, crops
  centred on the object, one row per method);
- ``<stem>-pose.{md,csv,tex}``: one row per (pose method, recovery variant), the paper's
  Table 2 (angular error mean and std) and Table 3 (rotation-matrix MSE mean and std),
  with the model of a learned method (backbone, initialisation, crop, rotation
  representation, and its training input where that differs: a transfer result),
  median angular error, accuracy within 10 and 30 degrees and failures;
  ``<stem>-pose-violins.png`` (angular error per recovery variant and pose method);
- ``<stem>-pose-errors.{md,csv}``: per pose record, the share of errors above 150 degrees
  and how many of those are flips about a body axis (:mod:`rsobench.bench.pose_analysis`),
  and ``<stem>-pose-errors.png`` (error CDFs against chance, the axes of the large
  errors, error against viewing direction); records whose results hold no rotations
  (written before rsobench kept them) are left out;
- ``<stem>-pose-ablation.{md,csv}``, where learned records differ only in their rotation
  representation (same method, recovery, training data and other settings): mean and
  median angular error and accuracy within 30 degrees per representation;
- ``<stem>-pose-seeds.{md,csv}``, where learned records differ only in their seed (and
  epochs): per group the seeds, the mean and sample std (ddof 1) over seeds of the mean
  angular error, and each seed's mean.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..dataset.layout import ROTATION_COLUMNS
from ..errors import SpecError
from ..files import atomic_write, copy_file
from ..figures import STRETCH, new_figure, object_window, save_figure, show_image
from .pose_analysis import PRED_COLUMNS, error_figure, error_summary
from .records import find_records, load_record, split_dir

RECOVERY_ORDER = ("none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov", "gk-unet", "unet")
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


def latest_records(results: Path, skip: Path | None = None) -> dict[tuple, tuple[Path, dict]]:
    """The newest record of each run under ``results`` (ignoring those under ``skip``)."""
    latest: dict[tuple, tuple[Path, dict]] = {}
    for path in find_records(results):
        if skip is not None and skip in path.resolve().parents:
            continue
        record = load_record(path)
        if record.get("record_schema_version", 0) < 2:
            continue          # records of rsobench 0.1 before the two-task layout
        key = _record_key(record)
        if key not in latest or record["created_utc"] > latest[key][1]["created_utc"]:
            latest[key] = (path, record)
    return latest


def recovery_frame(records: list[dict]) -> pd.DataFrame:
    """One row per recovery method: mean and std of each metric, time, failures."""
    rows = []
    for r in sorted(records, key=lambda r: _order(r["method"]["label"], RECOVERY_ORDER)):
        row = {"method": r["method"]["label"], "samples": r["samples"], "failed": r["failed"]}
        for key, _, _ in RECOVERY_COLUMNS:
            summary = r["metrics"].get(key, {})
            row[key] = summary.get("mean", np.nan)
            row[f"{key}_std"] = summary.get("std", np.nan)
            row[f"{key}_n"] = summary.get("n", 0)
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


def pose_frame(records: list[dict]) -> pd.DataFrame:
    """One row per (pose method, recovery variant): Tables 2 and 3 and more."""
    rows = []
    for r in sorted(records, key=_pose_key):
        angle, matrix = r["metrics"]["angular_error"], r["metrics"]["rotation_mse"]
        rows.append({
            "method": r["method"]["label"], "recovery": r["recovery"]["label"], "model": model_description(r),
            "samples": r["samples"], "failed": r["failed"], "n": angle.get("n", 0),
            "angular_error": angle.get("mean", np.nan), "angular_error_std": angle.get("std", np.nan),
            "angular_error_median": angle.get("median", np.nan),
            "rotation_mse": matrix.get("mean", np.nan), "rotation_mse_std": matrix.get("std", np.nan),
            "acc_10deg": angle.get("acc_10deg", np.nan), "acc_30deg": angle.get("acc_30deg", np.nan),
            "ms_per_image": 1e3 * r["seconds_per_image"],
        })
    return pd.DataFrame(rows)


def _family(record: dict) -> str:
    """A pose method's name (``resnet18-svd``): the record's, else its label up to the preset."""
    method = record["method"]
    if method.get("name"):
        return method["name"]
    preset = method.get("params", {}).get("preset")
    base = method["label"].rpartition(f"-{preset}")[0] if preset else ""
    return base or method["label"]


def _varied_groups(records: list[dict], varied: str, ignored: tuple[str, ...] = ()) -> list[list[dict]]:
    """Groups of learned records of one method, recovery and training data whose checkpoint
    settings differ only in ``varied`` (and ``ignored``), holding two values of it or more."""
    groups: dict[str, list[dict]] = {}
    for r in sorted(records, key=_pose_key):
        checkpoint = r.get("checkpoint") or {}
        settings = checkpoint.get("settings", {})
        if varied not in settings:
            continue
        rest = {k: v for k, v in settings.items() if k != varied and k not in ignored}
        key = json.dumps([_family(r), r["recovery"]["label"], checkpoint.get("dataset"), checkpoint.get("condition"),
                          checkpoint.get("input", {}).get("label"), rest], sort_keys=True, default=str)
        groups.setdefault(key, []).append(r)
    return [group for group in groups.values() if len({r["checkpoint"]["settings"][varied] for r in group}) > 1]


def pose_error_frame(records: list[dict], samples: dict[tuple[str, str], pd.DataFrame]) -> pd.DataFrame:
    """One row per pose record (``samples`` keyed by method and recovery label): its
    :func:`~rsobench.bench.pose_analysis.error_summary`."""
    return pd.DataFrame([{"method": r["method"]["label"], "recovery": r["recovery"]["label"],
                          "model": model_description(r), **error_summary(samples[_run(r)])}
                         for r in sorted(records, key=_pose_key)])


def pose_ablation_frame(records: list[dict]) -> pd.DataFrame:
    """One row per record of each group differing only in the rotation representation."""
    rows = []
    for group in _varied_groups(records, "rotation"):
        for r in sorted(group, key=lambda r: _order(r["checkpoint"]["settings"]["rotation"], ROTATION_ORDER)):
            angle = r["metrics"]["angular_error"]
            rows.append({"family": _family(r), "method": r["method"]["label"], "recovery": r["recovery"]["label"],
                         "model": model_description(r), "rotation": r["checkpoint"]["settings"]["rotation"],
                         "n": angle.get("n", 0), "angular_error": angle.get("mean", np.nan),
                         "angular_error_median": angle.get("median", np.nan),
                         "acc_30deg": angle.get("acc_30deg", np.nan)})
    return pd.DataFrame(rows)


def pose_seed_frame(records: list[dict]) -> pd.DataFrame:
    """One row per group of records differing only in seed (and epochs): the mean and the
    sample std (ddof 1) over seeds of the mean angular error, and each seed's mean."""
    rows = []
    for group in _varied_groups(records, "seed", ignored=("epochs",)):
        group = sorted(group, key=lambda r: r["checkpoint"]["settings"]["seed"])
        means = np.array([r["metrics"]["angular_error"].get("mean", np.nan) for r in group])
        rows.append({"family": _family(group[0]), "recovery": group[0]["recovery"]["label"],
                     "model": model_description(group[0]), "seeds": len(group),
                     "seed_values": ", ".join(str(r["checkpoint"]["settings"]["seed"]) for r in group),
                     "angular_error": float(means.mean()), "angular_error_std": float(means.std(ddof=1)),
                     "per_seed_means": ", ".join(f"{m:.4f}" for m in means)})
    return pd.DataFrame(rows)


def _fmt(value, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and np.isnan(value)) else fmt.format(value)


def recovery_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown: means with std in parentheses, time, failures, discrepancy principle."""
    head = ["Method", *[name for _, name, _ in RECOVERY_COLUMNS], "ms/image", "failed", "DP not met"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, row in frame.iterrows():
        cells = [row.method] + [f"{_fmt(row[k], f)} ({_fmt(row[k + '_std'], f)})" for k, _, f in RECOVERY_COLUMNS]
        cells += [f"{row.ms_per_image:.1f}", f"{int(row.failed)}",
                  "-" if pd.isna(row.discrepancy_not_met) else f"{int(row.discrepancy_not_met)}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _markdown(title: str, head: list[str], body: list[list[str]], note: str = "") -> str:
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines + ([f"\n{note}"] if note else [])) + "\n"


def _percent(value) -> str:
    return _fmt(100 * value, "{:.0f}%")


def pose_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown: the paper's Tables 2 and 3 side by side, with median and accuracy."""
    head = ["Pose method", "Recovery", "Model", "Angular error (rad)", "Median (rad)", "Rotation MSE", "<= 10 deg",
            "<= 30 deg", "ms/image", "failed"]
    body = [[row.method, row.recovery, row.model,
             f"{_fmt(row.angular_error, '{:.3f}')} ({_fmt(row.angular_error_std, '{:.3f}')})",
             _fmt(row.angular_error_median, "{:.3f}"),
             f"{_fmt(row.rotation_mse, '{:.4f}')} ({_fmt(row.rotation_mse_std, '{:.4f}')})",
             _percent(row.acc_10deg), _percent(row.acc_30deg), f"{row.ms_per_image:.2f}", f"{int(row.failed)}"]
            for _, row in frame.iterrows()]
    return _markdown(title, head, body)


def pose_errors_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`pose_error_frame`."""
    head = ["Pose method", "Recovery", "Model", "n", "> 150 deg", "near x", "near y", "near z", "near none",
            "Median (rad)"]
    body = [[row.method, row.recovery, row.model, f"{int(row.n)}", _percent(row.above_150deg),
             *[_percent(row[f"near_{a}"]) for a in ("x", "y", "z", "none")], _fmt(row.angular_error_median, "{:.3f}")]
            for _, row in frame.iterrows()]
    return _markdown(title, head, body, "Near an axis: of the errors above 150 deg, those whose error rotation "
                                        "R_est^T R turns about an axis within 20 deg of that body axis (a flip).")


def pose_ablation_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`pose_ablation_frame`."""
    head = ["Pose method", "Recovery", "Model", "Rotation", "Angular error (rad)", "Median (rad)", "<= 30 deg"]
    body = [[row.method, row.recovery, row.model, row.rotation, _fmt(row.angular_error, "{:.3f}"),
             _fmt(row.angular_error_median, "{:.3f}"), _percent(row.acc_30deg)] for _, row in frame.iterrows()]
    return _markdown(title, head, body)


def pose_seeds_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`pose_seed_frame`."""
    head = ["Pose method", "Recovery", "Model", "Seeds", "Angular error (rad), mean over seeds", "std over seeds",
            "Per-seed means (rad)"]
    body = [[row.family, row.recovery, row.model, f"{int(row.seeds)} ({row.seed_values})",
             _fmt(row.angular_error, "{:.3f}"), _fmt(row.angular_error_std, "{:.3f}"), row.per_seed_means]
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
    head = ["Pose method", "Recovery", "Model", "Angular error (rad)", "std", "Rotation MSE", "std", "median (rad)",
            "failed"]
    body = [[row.method, row.recovery, row.model, _fmt(row.angular_error, "{:.3f}"),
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


def violin_plots(samples: dict[tuple[str, str], pd.DataFrame], path: Path, title: str) -> None:
    """Violin plots of angular error per recovery variant, one panel per pose method."""
    methods = list(dict.fromkeys(m for m, _ in samples))
    fig = new_figure(max(7.0, 1.3 * max(sum(1 for k in samples if k[0] == m) for m in methods) + 1.5),
                     3.2 * len(methods), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(methods), 1, squeeze=False)[:, 0])
    for ax, method in zip(axes, methods):
        keys = [k for k in samples if k[0] == method]
        data = [samples[k].angular_error.dropna().to_numpy() for k in keys]
        shown = [i for i, d in enumerate(data) if len(d)]
        if shown:
            ax.violinplot([data[i] for i in shown], positions=[i + 1 for i in shown], showmedians=True)
        ax.axhline(np.pi / 2 + 2 / np.pi, color="grey", lw=0.8, ls="--", label="chance: mean 2.21 rad")
        ax.set_xticks(range(1, len(keys) + 1), [k[1] for k in keys], rotation=20, ha="right", fontsize=8)
        ax.set_ylim(0, np.pi)
        ax.set_ylabel("angular error (rad)")
        ax.set_title(f"{method}, by recovery variant", fontsize=9)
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


def build_leaderboard(results: str | Path = "results", out: str | Path = "leaderboard") -> str:
    """Write tables and plots for every (dataset, condition, split) in ``results``.

    Returns the Markdown of all tables. Raises SpecError when ``results`` holds no record.
    """
    results, out = Path(results), Path(out)
    skip = out.resolve() if results.resolve() != out.resolve() else None   # our own copies of an earlier run
    latest = latest_records(results, skip)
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
    return "\n".join(texts)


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
    frame = pose_frame(records)
    title = f"Pose estimation: {dataset_id}, condition {condition}, {split} split ({records[0]['samples']} images)"
    texts = [pose_markdown(frame, title)]
    _write_tables(out / f"{stem}-pose", frame, texts[0],
                  pose_latex(frame, f"Pose estimation on {dataset_id} ({condition}, {split}): angular error (rad) "
                                    "and rotation-matrix MSE"))
    samples = {_run(r): pd.read_parquet(p.parent / r["results_file"]) for p, r in items}
    violin_plots(samples, out / f"{stem}-pose-violins.png", title)

    analysed = [r for r in records if set(ROTATION_COLUMNS + PRED_COLUMNS) <= set(samples[_run(r)])]   # older: none
    if analysed:
        errors = pose_error_frame(analysed, samples)
        texts.append(pose_errors_markdown(errors, f"Large pose errors: {dataset_id}, {condition}, {split}"))
        _write_md_csv(out / f"{stem}-pose-errors", errors, texts[-1])
        learned = [r for r in analysed if r.get("checkpoint")]
        best = min(learned, key=lambda r: r["metrics"]["angular_error"].get("mean", np.inf)) if learned else None
        shown = [r for r in analysed if _family(r) != "random"] or analysed    # chance is the figure's dashed curve
        names = {_run(r): "{} after {}".format(*_run(r)) for r in shown}
        error_figure({names[_run(r)]: samples[_run(r)] for r in shown}, out / f"{stem}-pose-errors.png", title,
                     highlight=names[_run(best)] if best else None)
    for suffix, frame_of, markdown_of, what in (
            ("ablation", pose_ablation_frame, pose_ablation_markdown, "rotation representation"),
            ("seeds", pose_seed_frame, pose_seeds_markdown, "seeds")):
        table = frame_of(records)
        if len(table):
            texts.append(markdown_of(table, f"Pose {what}: {dataset_id}, {condition}, {split}"))
            _write_md_csv(out / f"{stem}-pose-{suffix}", table, texts[-1])
    return "\n".join(texts)
