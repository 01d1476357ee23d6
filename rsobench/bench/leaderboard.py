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
  with median angular error, accuracy within 10 and 30 degrees and failures;
  ``<stem>-pose-violins.png`` (angular error per recovery variant and pose method).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import SpecError
from ..files import atomic_write, copy_file
from ..figures import STRETCH, new_figure, object_window, save_figure, show_image
from .records import find_records, load_record, split_dir

RECOVERY_ORDER = ("none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov", "gk-unet", "unet")
POSE_ORDER = ("random", "nearest-train", "resnet18-svd", "resnet50-svd")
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


def pose_frame(records: list[dict]) -> pd.DataFrame:
    """One row per (pose method, recovery variant): Tables 2 and 3 and more."""
    rows = []
    for r in sorted(records, key=lambda r: (_order(r["method"]["label"], POSE_ORDER),
                                            _order(r["recovery"]["label"], RECOVERY_ORDER))):
        angle, matrix = r["metrics"]["angular_error"], r["metrics"]["rotation_mse"]
        rows.append({
            "method": r["method"]["label"], "recovery": r["recovery"]["label"],
            "samples": r["samples"], "failed": r["failed"], "n": angle.get("n", 0),
            "angular_error": angle.get("mean", np.nan), "angular_error_std": angle.get("std", np.nan),
            "angular_error_median": angle.get("median", np.nan),
            "rotation_mse": matrix.get("mean", np.nan), "rotation_mse_std": matrix.get("std", np.nan),
            "acc_10deg": angle.get("acc_10deg", np.nan), "acc_30deg": angle.get("acc_30deg", np.nan),
            "ms_per_image": 1e3 * r["seconds_per_image"],
        })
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


def pose_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown: the paper's Tables 2 and 3 side by side, with median and accuracy."""
    head = ["Pose method", "Recovery", "Angular error (rad)", "Median (rad)", "Rotation MSE", "<= 10 deg",
            "<= 30 deg", "ms/image", "failed"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, row in frame.iterrows():
        lines.append("| " + " | ".join([
            row.method, row.recovery, f"{_fmt(row.angular_error, '{:.3f}')} ({_fmt(row.angular_error_std, '{:.3f}')})",
            _fmt(row.angular_error_median, "{:.3f}"),
            f"{_fmt(row.rotation_mse, '{:.4f}')} ({_fmt(row.rotation_mse_std, '{:.4f}')})",
            _fmt(100 * row.acc_10deg, "{:.0f}%"), _fmt(100 * row.acc_30deg, "{:.0f}%"),
            f"{row.ms_per_image:.2f}", f"{int(row.failed)}"]) + " |")
    return "\n".join(lines) + "\n"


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
    head = ["Pose method", "Recovery", "Angular error (rad)", "std", "Rotation MSE", "std", "median (rad)", "failed"]
    body = [[row.method, row.recovery, _fmt(row.angular_error, "{:.3f}"), _fmt(row.angular_error_std, "{:.3f}"),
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
    records = [r for _, r in items]
    frame = pose_frame(records)
    title = f"Pose estimation: {dataset_id}, condition {condition}, {split} split ({records[0]['samples']} images)"
    markdown = pose_markdown(frame, title)
    _write_tables(out / f"{stem}-pose", frame, markdown,
                  pose_latex(frame, f"Pose estimation on {dataset_id} ({condition}, {split}): angular error (rad) "
                                    "and rotation-matrix MSE"))
    samples = {(r["method"]["label"], r["recovery"]["label"]): pd.read_parquet(p.parent / r["results_file"])
               for p, r in items}
    ordered = {k: samples[k] for k in sorted(samples, key=lambda k: (_order(k[0], POSE_ORDER),
                                                                      _order(k[1], RECOVERY_ORDER)))}
    violin_plots(ordered, out / f"{stem}-pose-violins.png", title)
    return markdown
