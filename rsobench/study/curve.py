"""The pose learning curve: error against the number of training images.

The records of the pose recipe and of ``nearest-train`` trained (or fitted) on nested
subsets of the train split (``train_samples``,
:func:`rsobench.dataset.layout.nested_subset`) and scored on the same test images give
one point per (method, recovery variant, training-set size), seeds pooled. At each size
the table says where learning passes template matching (the learned row against
``nearest-train`` on the same variant) and whether recovery's benefit to pose grows or
shrinks with data (each variant against ``none`` for the same method), both as paired
differences on the same test images (:func:`rsobench.bench.compare.paired_difference`).
Given a second dataset of the same renders under a leaky split (the paper's random one,
where most test rotations occur in train), its full-train-set points on ``none`` are set
beside the curve's, each with what that split adds: leaky - grouped, unpaired (the two
splits' test images differ; :func:`rsobench.bench.compare.unpaired_difference`).
Writes ``<dataset>-<condition>-<split>-pose-learning-curve.{md,csv,png}``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..methods.registry import baseline_params
from ..files import atomic_write
from ..bench.compare import error_matrix, paired_difference, shared_images, unpaired_difference
from ..bench.leaderboard import NOT_VARIANT, by_seed, latest_records

CURVE_METHODS = ("resnet18-svd", "resnet50-svd", "nearest-train")


def training_images(record: dict) -> int | None:
    """How many training images a pose record's method learnt from or matched against."""
    checkpoint = record.get("checkpoint")
    if checkpoint:
        budget = checkpoint.get("budget") or {}
        return budget["samples_seen"] // budget["epochs"] if budget.get("epochs") else None
    return (record.get("fit") or {}).get("images") if record["method"]["params"].get("train_samples", 0) == 0 \
        else record["method"]["params"]["train_samples"]


def _on_curve(record: dict) -> bool:
    """A record of a curve method whose only change from its preset is the subset size."""
    if record["task"] != "pose" or record["method"].get("name") not in CURVE_METHODS:
        return False
    params = record["method"]["params"]
    defaults = baseline_params(record["method"]["name"]) if record["method"]["name"] == "nearest-train" else {}
    changed = {k for k, v in params.items()
               if k not in (*NOT_VARIANT, "train_samples", "device") and (k not in defaults or defaults[k] != v)}
    return not changed and not record.get("transfer")


def curve_points(records: list[dict], samples: dict) -> tuple[pd.DataFrame, dict]:
    """One row per (method, recovery variant, training images): the mean over seeds of the
    mean angular error, its seed std, the median, acc@30 deg; and the groups' per-sample
    tables (for the paired comparisons)."""
    groups: dict[tuple, list] = {}
    for record in records:
        if not _on_curve(record):
            continue
        key = (record["method"]["name"], record["recovery"]["label"], training_images(record))
        groups.setdefault(key, []).append(record)
    groups = {key: by_seed(group) for key, group in groups.items()}
    rows = []
    for (method, recovery, n), group in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2] or 0)):
        means = np.array([r["metrics"]["angular_error"]["mean"] for r in group])
        rows.append({"method": method, "recovery": recovery, "train_images": n, "seeds": len(group),
                     "angular_error": float(means.mean()),
                     "seed_std": float(means.std(ddof=1)) if len(means) > 1 else np.nan,
                     "median": float(np.mean([r["metrics"]["angular_error"]["median"] for r in group])),
                     "acc_30deg": float(np.mean([r["metrics"]["angular_error"]["acc_30deg"] for r in group]))})
    tables = {key: [samples[id(r)] for r in group] for key, group in groups.items()}
    return pd.DataFrame(rows), tables


def _paired(tables: dict, variant: tuple, reference: tuple) -> dict:
    if variant not in tables or reference not in tables:
        return {}
    ids = shared_images(tables[variant], tables[reference])
    if not len(ids):
        return {}
    diff = paired_difference(error_matrix(tables[variant], ids), error_matrix(tables[reference], ids))
    return {"difference": diff.mean, "low": diff.low, "high": diff.high, "verdict": diff.verdict}


def curve_frame(records: list[dict], samples: dict) -> tuple[pd.DataFrame, dict]:
    """:func:`curve_points` with, for each learned point, the paired difference against
    ``nearest-train`` at the same size and variant (``vs_nearest_*``) and against the same
    method on ``none`` at the same size (``vs_none_*``; negative: the variant helps); and
    the points' per-sample tables."""
    frame, tables = curve_points(records, samples)
    extra = []
    for row in frame.itertuples():
        point = (row.method, row.recovery, row.train_images)
        cells = {}
        if row.method != "nearest-train":
            cells.update({f"vs_nearest_{k}": v for k, v in
                          _paired(tables, point, ("nearest-train", row.recovery, row.train_images)).items()})
        if row.recovery != "none":
            cells.update({f"vs_none_{k}": v for k, v in
                          _paired(tables, point, (row.method, "none", row.train_images)).items()})
        extra.append(cells)
    return (pd.concat([frame, pd.DataFrame(extra, index=frame.index)], axis=1) if len(frame) else frame), tables


def leaky_frame(frame: pd.DataFrame, tables: dict, leaky_records: list[dict], leaky_samples: dict) -> pd.DataFrame:
    """The leaky split's points on ``none`` with the full train split (one per curve
    method), each with ``gain_*``: its seeds-pooled errors minus those of the same method's
    largest point on ``none`` of the grouped curve (``frame``, ``tables``), unpaired."""
    full = [r for r in leaky_records if r["recovery"]["name"] == "none"
            and r["method"]["params"].get("train_samples", 0) == 0]
    points, leaky_tables = curve_points(full, leaky_samples)
    rows = []
    for row in points.itertuples():
        grouped = frame[(frame.method == row.method) & (frame.recovery == "none")]
        cells = row._asdict()
        cells.pop("Index")
        if len(grouped):
            reference = grouped.loc[grouped.train_images.idxmax()]
            key = (row.method, row.recovery, row.train_images)
            diff = unpaired_difference(np.concatenate([t.angular_error.to_numpy() for t in leaky_tables[key]]),
                                       np.concatenate([t.angular_error.to_numpy() for t in
                                                       tables[(row.method, "none", reference.train_images)]]))
            cells.update(grouped_error=reference.angular_error, gain_difference=diff.mean, gain_low=diff.low,
                         gain_high=diff.high, gain_verdict=diff.verdict)
        rows.append(cells)
    return pd.DataFrame(rows)


def listed(words) -> str:
    """``a``, ``a and b``, ``a, b and c``: words as a sentence lists them."""
    words = [str(w) for w in words]
    return ", ".join(words[:-1]) + " and " + words[-1] if len(words) > 1 else "".join(words)


def lookup_comparison(frame: pd.DataFrame, method: str = "resnet18-svd", recovery: str = "none") -> str:
    """Where learning passes the template lookup, as a sentence: at which training-set
    sizes ``method`` on ``recovery`` is measurably below ``nearest-train`` on the same images
    (paired, ``vs_nearest_verdict`` "helps"), at which measurably above it, and at which
    neither; the curve need not be monotone, so each size says its own verdict."""
    part = frame[(frame.method == method) & (frame.recovery == recovery)].sort_values("train_images")
    part = part[part.vs_nearest_verdict.notna()] if "vs_nearest_verdict" in part else part.iloc[:0]
    if not len(part):
        return f"{method} on {recovery} has no nearest-train point at the same size to be compared with."
    sizes = ", ".join(f"{r.train_images:,}: {r.vs_nearest_difference:+.3f} [{r.vs_nearest_low:+.3f}, "
                      f"{r.vs_nearest_high:+.3f}]" for r in part.itertuples())
    outcome = {"helps": "measurably below nearest-train (learning passes the lookup)",
               "hurts": "measurably above nearest-train (the lookup is better)",
               "no measurable difference": "not measurably different from nearest-train"}
    said = []   # (the group's smallest size, its clause), told in the order of size
    for verdict, words in outcome.items():
        at = part[part.vs_nearest_verdict == verdict].train_images.tolist()
        if at:
            where = "every size" if len(at) == len(part) else f"{listed(f'{n:,}' for n in at)} training images"
            said.append((at[0], f"{words} at {where}"))
    clauses = "; ".join(clause for _, clause in sorted(said))
    return f"{method} on {recovery} is {clauses} (learned - nearest-train, rad, by size: {sizes})."


def _cell(row, prefix: str) -> str:
    value = getattr(row, f"{prefix}_difference", np.nan)
    if pd.isna(value):
        return "-"
    return (f"{value:+.3f} [{getattr(row, f'{prefix}_low'):+.3f}, {getattr(row, f'{prefix}_high'):+.3f}] "
            f"{getattr(row, f'{prefix}_verdict')}")


def curve_markdown(frame: pd.DataFrame, title: str) -> str:
    head = ["Method", "Recovery", "Train images", "Seeds", "Angular error (rad)", "seed std", "Median (rad)",
            "<= 30 deg", "Learned - nearest-train (95% CI)", "Variant - none (95% CI)"]
    body = [[r.method, r.recovery, f"{r.train_images:,}", str(r.seeds), f"{r.angular_error:.3f}",
             "-" if pd.isna(r.seed_std) else f"{r.seed_std:.3f}", f"{r.median:.3f}", f"{100 * r.acc_30deg:.0f}%",
             _cell(r, "vs_nearest"), _cell(r, "vs_none")] for r in frame.itertuples()]
    note = ("Nested subsets of the train split (each holds every smaller one); the same val and test images at "
            "every size. Differences are paired on the same test images, seeds pooled, with a 95% bootstrap "
            "interval over images and seeds: negative means the row's error is lower.")
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines + ["", note, ""])


def leaky_markdown(leaky: pd.DataFrame, leaky_id: str) -> str:
    """What the leaky split adds at the full train split, one row per method."""
    head = ["Method", "Train images", "Seeds", f"Angular error on {leaky_id} (rad)", "seed std",
            "Median (rad)", "Grouped split (rad)", "Leaky - grouped (95% CI, unpaired)"]
    body = [[r.method, f"{r.train_images:,}", str(r.seeds), f"{r.angular_error:.3f}",
             "-" if pd.isna(r.seed_std) else f"{r.seed_std:.3f}", f"{r.median:.3f}",
             "-" if pd.isna(getattr(r, "grouped_error", np.nan)) else f"{r.grouped_error:.3f}",
             _cell(r, "gain").replace("helps", "lower").replace("hurts", "higher")]
            for r in leaky.itertuples()]
    lines = [f"### What the random split adds: {leaky_id}, on `none`, the full train split", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    note = ("The same renders split at random (most test rotations also in train), against the grouped curve's "
            "largest point of the same method on `none`. The test images differ, so the interval is unpaired "
            "(each split's errors resampled on their own): negative means the random split gives a lower error.")
    return "\n".join(lines + ["", note, ""])


def curve_figure(frame: pd.DataFrame, path: Path, title: str, leaky: pd.DataFrame | None = None) -> None:
    """Mean angular error (seed std as bars) against training images, log scale, chance
    dotted; the leaky split's points (``leaky``) as open markers."""
    from ..figures import new_figure, save_figure

    fig = new_figure(8.6, 4.2)
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.08, right=0.68)
    colours = {}
    for (method, recovery), part in frame.groupby(["method", "recovery"], sort=True):
        part = part.sort_values("train_images")
        style = "--" if method == "nearest-train" else "-"
        line = ax.errorbar(part.train_images, part.angular_error, yerr=part.seed_std.fillna(0), fmt=f"o{style}",
                           capsize=3, label=f"{method} after {recovery}")
        colours[(method, recovery)] = line[0].get_color()
    for row in (leaky if leaky is not None else pd.DataFrame()).itertuples():
        ax.errorbar([row.train_images], [row.angular_error], yerr=[0 if pd.isna(row.seed_std) else row.seed_std],
                    fmt="s", mfc="none", ms=8, capsize=3, color=colours.get((row.method, "none")),
                    label=f"{row.method} after none, random split")
    ax.axhline(np.pi / 2 + 2 / np.pi, color="grey", linestyle=":", linewidth=1, label="chance (2.21 rad)")
    ax.set_xscale("log")
    ax.set_xlabel("training images")
    ax.set_ylabel("mean angular error (rad)")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=6, loc="center left", bbox_to_anchor=(1.01, 0.5))
    save_figure(fig, path, dpi=120)


def _curve_records(results: Path, dataset_id: str, split: str) -> tuple[list[dict], dict]:
    items = [(p, r) for p, r in latest_records(results).values()
             if r["dataset"]["dataset_id"] == dataset_id and r["split"] == split and _on_curve(r)]
    return [r for _, r in items], {id(r): pd.read_parquet(p.parent / r["results_file"]) for p, r in items}


def write_learning_curve(results: str | Path, out: str | Path, dataset_id: str, split: str = "test",
                         leaky_id: str | None = None) -> Path | None:
    """Write the learning curve of ``dataset_id`` from the records under ``results``, with
    the full-train-set points of ``leaky_id`` (the same renders under the random split)
    beside it; None when no curve method has records on more than one training-set size."""
    results, out = Path(results), Path(out)
    records, samples = _curve_records(results, dataset_id, split)
    if not records:
        return None
    condition = records[0]["condition"]
    frame, tables = curve_frame(records, samples)
    if frame.groupby(["method", "recovery"]).train_images.nunique().max() < 2:
        return None
    leaky = leaky_frame(frame, tables, *_curve_records(results, leaky_id, split)) if leaky_id else None
    if leaky is not None and not len(leaky):
        leaky = None
    stem = out / f"{dataset_id}-{condition}-{split}-pose-learning-curve"
    title = f"Pose learning curve: {dataset_id}, condition {condition}, {split} split"
    out.mkdir(parents=True, exist_ok=True)
    markdown = curve_markdown(frame, title)
    if leaky is not None:
        markdown += "\n" + leaky_markdown(leaky, leaky_id)
    path = stem.with_name(stem.name + ".md")
    atomic_write(path, lambda tmp: tmp.write_text(markdown))
    both = frame.assign(split_of=dataset_id) if leaky is None else \
        pd.concat([frame.assign(split_of=dataset_id), leaky.assign(split_of=leaky_id)], ignore_index=True)
    atomic_write(stem.with_name(stem.name + ".csv"), lambda tmp: both.to_csv(tmp, index=False))
    curve_figure(frame, stem.with_name(stem.name + ".png"), title, leaky)
    return path
