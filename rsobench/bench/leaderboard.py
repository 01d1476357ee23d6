"""Leaderboard tables and plots from evaluation records (never re-runs a method).

``build_leaderboard(results, out)`` reads every record under ``results``, copies records,
per-sample results and examples under ``out/records/``, and writes per dataset,
condition and split: a table in Markdown, CSV and LaTeX (like the paper's Table 1, with
time per image added), box plots of MSE, PSNR and SSIM per method, and the best and worst
example per metric for each method (as the paper's figures).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

PAPER_ORDER = ("none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov")
COLUMNS = [("mse", "MSE", "{:.3e}"), ("psnr", "PSNR (dB)", "{:.2f}"), ("ssim", "SSIM", "{:.4f}"),
           ("mse_footprint", "MSE fp", "{:.3e}"), ("psnr_footprint", "PSNR fp (dB)", "{:.2f}"),
           ("ssim_footprint", "SSIM fp", "{:.4f}")]


def find_records(results: str | Path) -> list[Path]:
    """Record files (JSON with ``record_schema_version``) under a folder."""
    found = []
    for path in sorted(Path(results).rglob("*.json")):
        try:
            if "record_schema_version" in json.loads(path.read_text()):
                found.append(path)
        except (ValueError, UnicodeDecodeError):
            continue
    return found


def _order(label: str) -> tuple:
    return (PAPER_ORDER.index(label) if label in PAPER_ORDER else len(PAPER_ORDER), label)


def table_frame(records: list[dict]) -> pd.DataFrame:
    """One row per method: mean (std) of each metric, time per image, discrepancy flags."""
    rows = []
    for r in sorted(records, key=lambda r: _order(r["method"]["label"])):
        row = {"method": r["method"]["label"], "samples": r["samples"]}
        for key, _, _ in COLUMNS:
            summary = r["metrics"].get(key, {})
            row[key] = summary.get("mean", np.nan)
            row[f"{key}_std"] = summary.get("std", np.nan)
        row["ms_per_image"] = 1e3 * r["seconds_per_image"]
        row["discrepancy_not_met"] = r.get("discrepancy_not_met")
        rows.append(row)
    return pd.DataFrame(rows)


def to_markdown(frame: pd.DataFrame, title: str) -> str:
    """A Markdown table of means with std in parentheses."""
    head = ["Method", *[name for _, name, _ in COLUMNS], "ms/image", "DP not met"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, row in frame.iterrows():
        cells = [row.method]
        for key, _, fmt in COLUMNS:
            cells.append(f"{fmt.format(row[key])} ({fmt.format(row[key + '_std'])})")
        cells.append(f"{row.ms_per_image:.1f}")
        cells.append("-" if pd.isna(row.discrepancy_not_met) else f"{int(row.discrepancy_not_met)}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_latex(frame: pd.DataFrame, caption: str) -> str:
    """A booktabs LaTeX table of the means, as the paper's Table 1 (time per image added)."""
    head = ["Method", *[name.replace("fp", "(fp)") for _, name, _ in COLUMNS], "ms/image"]
    lines = [r"\begin{table}[h]", r"\centering", rf"\caption{{{caption}}}",
             r"\begin{tabular}{l" + "r" * (len(head) - 1) + "}", r"\toprule", " & ".join(head) + r" \\",
             r"\midrule"]
    for _, row in frame.iterrows():
        cells = [row.method.replace("_", r"\_")] + [fmt.format(row[key]) for key, _, fmt in COLUMNS]
        cells.append(f"{row.ms_per_image:.1f}")
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def box_plots(samples: dict[str, pd.DataFrame], path: Path, title: str) -> None:
    """Box plots of MSE, PSNR and SSIM per method (the paper's recovery figures)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(samples)
    fig, axes = plt.subplots(1, 3, figsize=(4 * 3, 3.6))
    for ax, (key, name) in zip(axes, (("mse", "MSE"), ("psnr", "PSNR (dB)"), ("ssim", "SSIM"))):
        ax.boxplot([samples[m][key].to_numpy() for m in labels], showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right", fontsize=8)
        ax.set_title(name)
        if key == "mse":
            ax.set_yscale("log")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def example_figure(examples: dict[str, dict], path: Path, title: str) -> None:
    """Best and worst sample per metric for each method: degraded, restored, clean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(m, k, i) for m, ex in examples.items() for i, k in enumerate(ex["keys"])]
    fig, axes = plt.subplots(len(rows), 3, figsize=(7.5, 1.5 * len(rows)), squeeze=False)
    for ax_row, (method, key, i) in zip(axes, rows):
        ex = examples[method]
        for ax, (name, image) in zip(ax_row, (("degraded", ex["degraded"][i]), ("restored", ex["restored"][i]),
                                             ("clean", ex["clean"][i]))):
            ax.imshow(np.sqrt(np.clip(image, 0, 1)), cmap="gray", vmin=0, vmax=0.8)
            ax.set_title(f"{method} {key} #{ex['sample_ids'][i]}: {name}", fontsize=6)
            ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def build_leaderboard(results: str | Path = "results", out: str | Path = "leaderboard") -> str:
    """Write tables and plots for every (dataset, condition, split) in ``results``.

    Returns the Markdown of all tables.
    """
    results, out = Path(results), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    latest: dict[tuple, tuple[Path, dict]] = {}
    for path in find_records(results):
        if out.resolve() in path.resolve().parents and results.resolve() != out.resolve():
            continue          # our own copies from an earlier run (e.g. results/leaderboard)
        record = json.loads(path.read_text())
        key = (record["dataset"]["dataset_id"], record["condition"], record["split"], record["method"]["label"])
        if key not in latest or record["created_utc"] > latest[key][1]["created_utc"]:
            latest[key] = (path, record)
    groups: dict[tuple, list[tuple[Path, dict]]] = {}
    for (dataset_id, condition, split, _), item in latest.items():
        groups.setdefault((dataset_id, condition, split), []).append(item)
    texts = []
    for (dataset_id, condition, split), items in sorted(groups.items()):
        stem = f"{dataset_id}-{condition}-{split}"
        records = [r for _, r in items]
        frame = table_frame(records)
        title = f"{dataset_id}, condition {condition}, {split} split ({records[0]['samples']} images)"
        markdown = to_markdown(frame, title)
        (out / f"{stem}.md").write_text(markdown)
        frame.to_csv(out / f"{stem}.csv", index=False)
        (out / f"{stem}.tex").write_text(to_latex(frame, f"Image recovery on {dataset_id} ({condition}, {split})"))
        samples, examples = {}, {}
        records_dir = out / "records" / dataset_id / condition / split
        records_dir.mkdir(parents=True, exist_ok=True)
        for path, record in sorted(items, key=lambda item: _order(item[1]["method"]["label"])):
            label = record["method"]["label"]
            parquet = path.with_name(record["results_file"])
            npz = path.with_name(f"{label}.examples.npz")
            samples[label] = pd.read_parquet(parquet)
            if npz.exists():
                with np.load(npz) as data:
                    examples[label] = {k: data[k] for k in data.files}
            for source in (path, parquet, npz):
                if source.exists() and source.resolve() != (records_dir / source.name).resolve():
                    shutil.copyfile(source, records_dir / source.name)
        box_plots(samples, out / f"{stem}-boxplots.png", title)
        if examples:
            example_figure(examples, out / f"{stem}-examples.png", title)
        texts.append(markdown)
    return "\n".join(texts)
