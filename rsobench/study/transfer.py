"""The transfer table: which methods hold up when the seeing, the sky, the exposure, the
range or the object changes (from records; never re-runs a method).

A column is a (dataset, condition) of one split: an object, a pass and a condition. A row
is a method and, for a learned one, the domain it learnt in (``trained in
<dataset_id>/<condition>``, the record's ``trained_in``; see
:func:`rsobench.bench.records.trained_elsewhere`):

- recovery: every method in every column, scored by footprint MSE and SSIM; a classical
  method runs with each column's own ePSF. A learned method trained in a reference domain
  is one row across the columns (its transfer results, and its own domain); the same method
  retrained in each column is the row ``<label> (in domain)``, the reference a transfer row
  is measured against;
- pose: the mean angular error of each pose row (recovery variant in the label), the
  learned ones trained in the reference domain and scored in the other columns; the
  controls (``nearest-train``, ``random``) fit each column's own train split.

Learned cells pool their seeds (records that differ only in seed): the mean over seeds of
the record means, with the std over seeds. ``ratio`` is a cell over its column's ``none``
(recovery: whether the method still helps) or over the row's value in the domain its
model learnt in (pose: how far it falls; controls: over the reference domain); both go
into the heat map. ``rank`` orders the rows of a column (recovery: by footprint MSE,
in-domain rows left out). :func:`transfer_paired_frame` says which differences are
measurable: paired on the same test images, seeds pooled.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..figures import new_figure, save_figure
from ..bench.compare import error_matrix, paired_difference, shared_images
from ..bench.leaderboard import RECOVERY_ORDER, _order, _write_md_csv, board_records, by_seed, is_oracle, row_label

IN_DOMAIN = "in domain"
RECOVERY_CELLS = (("mse_footprint", "MSE fp", "{:.3e}"), ("ssim_footprint", "SSIM fp", "{:.4f}"))
POSE_CELLS = (("angular_error", "Angular error (rad)", "{:.3f}"),)


def write_transfer_tables(results: str | Path, out: str | Path) -> str:
    """Per split whose records under ``results`` hold transfer results (a learned method
    scored outside the dataset and condition it learnt in):
    ``<out>/<reference>-<split>-transfer.{md,csv,png}`` and its paired comparisons
    ``-transfer-paired.{md,csv}``. Returns their Markdown ("" where there are none)."""
    results, out = Path(results), Path(out)
    items = list(board_records(results, out).values())
    texts = []
    for split in sorted({record["split"] for _, record in items}):
        chosen = [(path, record) for path, record in items if record["split"] == split]
        records = [record for _, record in chosen]
        reference = reference_domain(records)
        if reference is None:
            continue
        frame = transfer_frame(records, reference)
        dataset_id, _, condition = reference.partition("/")
        stem = out / f"{dataset_id}-{condition}-{split}-transfer"
        title = f"Transfer: methods learnt on {reference}, scored on every (dataset, condition), {split} split"
        markdown = transfer_markdown(frame, title, reference)
        _write_md_csv(stem, frame, markdown)
        heat_map(frame, stem.with_name(stem.name + ".png"), title)
        paired = transfer_paired_frame(chosen, frame)
        paired_text = transfer_paired_markdown(paired, f"Transfer, paired: {split} split")
        _write_md_csv(stem.with_name(stem.name + "-paired"), paired, paired_text)
        texts.append(markdown + "\n" + paired_text)
    return "\n".join(texts)


def domain_name(dataset_id: str, condition: str) -> str:
    """A (dataset, condition) as one name: ``<dataset_id>/<condition>``."""
    return f"{dataset_id}/{condition}"


def column_of(record: dict) -> str:
    """A record's column."""
    return domain_name(record["dataset"]["dataset_id"], record["condition"])


def trained_domain(record: dict) -> str | None:
    """Where a learned record's model learnt (its own column when not a transfer); None
    for a method that does not learn."""
    if not record.get("checkpoint"):
        return None
    trained_in = record.get("trained_in")
    return domain_name(**trained_in) if trained_in else column_of(record)


def _base_label(record: dict) -> str:
    label = row_label(record)
    return f"{label} after {record['recovery']['label']}" if record["task"] == "pose" else label


def reference_domain(records: list[dict]) -> str | None:
    """The domain most transfer records learnt in (None without a transfer record)."""
    domains = pd.Series([domain_name(**r["trained_in"]) for r in records if r.get("trained_in")])
    return None if domains.empty else str(domains.value_counts().index[0])


def _sources(records: list[dict]) -> dict[tuple[str, str], set[str]]:
    """(task, base label) -> the domains its transfer results learnt in."""
    sources: dict[tuple[str, str], set[str]] = {}
    for r in records:
        if r.get("trained_in"):
            sources.setdefault((r["task"], _base_label(r)), set()).add(domain_name(**r["trained_in"]))
    return sources


def _row(record: dict, sources: dict[tuple[str, str], set[str]]) -> str | None:
    """A record's row (see :func:`transfer_frame`); None for the oracles, which are no row."""
    if (record["task"] == "pose" and is_oracle(record)) or (record["task"] == "recovery"
                                                            and record["method"]["label"] == "clean"):
        return None
    base, domain = _base_label(record), trained_domain(record)
    if domain is None:
        return base
    if domain in sources.get((record["task"], base), ()):
        return f"{base} (trained in {domain})"
    return f"{base} ({IN_DOMAIN})"


def transfer_frame(records: list[dict], reference: str) -> pd.DataFrame:
    """One row per (task, row, column, metric): the seed-pooled cell, its seed std and
    count, the domain its model learnt in, its ratio and its rank (see the module docstring).

    A learned method's row is ``<label> (trained in <domain>)`` for a domain it was scored
    outside of (its transfer results and its own domain's), and ``<label> (in domain)``
    for the runs retrained in each column and scored only there."""
    sources = _sources(records)
    cells: dict[tuple, list[float]] = {}
    for r in records:
        row, domain = _row(r, sources), trained_domain(r)
        if row is None:
            continue
        for metric, _, _ in (RECOVERY_CELLS if r["task"] == "recovery" else POSE_CELLS):
            value = r["metrics"].get(metric, {}).get("mean", np.nan)
            cells.setdefault((r["task"], row, column_of(r), metric, domain), []).append(value)
    rows = [{"task": task, "row": row, "column": column, "metric": metric, "trained_in": domain,
             "value": float(np.mean(values)),
             "seed_std": float(np.std(values, ddof=1)) if len(values) > 1 else np.nan, "seeds": len(values)}
            for (task, row, column, metric, domain), values in cells.items()]
    frame = pd.DataFrame(rows, columns=["task", "row", "column", "metric", "trained_in", "value", "seed_std",
                                        "seeds"])
    if frame.empty:
        return frame.assign(ratio=[], rank=[])
    frame["ratio"] = [_ratio(frame, row, reference) for row in frame.itertuples()]
    frame["rank"] = np.nan
    ranked = (frame.task == "recovery") & (frame.metric == "mse_footprint") & ~frame.row.str.endswith(f"({IN_DOMAIN})")
    frame.loc[ranked, "rank"] = frame[ranked].groupby("column").value.rank(method="min")
    return frame


def _ratio(frame: pd.DataFrame, row, reference: str) -> float:
    """Recovery: over the column's ``none``; pose: over the row's value where its model
    learnt (controls: in the reference domain)."""
    same = frame[(frame.task == row.task) & (frame.metric == row.metric)]
    if row.task == "recovery":
        base = same[(same.row == "none") & (same.column == row.column)]
    else:
        base = same[(same.row == row.row) & (same.column == (row.trained_in or reference))]
    return float(row.value / base.value.iloc[0]) if len(base) and base.value.iloc[0] else np.nan


def _ordered(frame: pd.DataFrame, task: str) -> tuple[list[str], list[str]]:
    part = frame[frame.task == task]
    rows = sorted(part.row.unique(), key=lambda r: (_order(r, RECOVERY_ORDER) if task == "recovery" else (0, r)))
    columns = sorted(part.column.unique())
    return rows, columns


def transfer_markdown(frame: pd.DataFrame, title: str, reference: str) -> str:
    """Markdown: per task and metric, rows against columns, with seeds and ratios."""
    texts = [f"### {title}", "", f"Reference domain (where the transfer rows learnt): `{reference}`. "
             "Learned cells: mean over seeds (std over seeds, number of seeds); in brackets the ratio to the "
             "column's `none` (recovery) or to the row's value where its model learnt (pose; controls: the "
             "reference domain)."]
    for task, specs in (("recovery", RECOVERY_CELLS), ("pose", POSE_CELLS)):
        rows, columns = _ordered(frame, task)
        for metric, name, fmt in specs:
            part = frame[(frame.task == task) & (frame.metric == metric)].set_index(["row", "column"])
            if part.empty:
                continue
            texts += ["", f"#### {task.capitalize()}: {name}", "",
                      "| Method | " + " | ".join(f"`{c}`" for c in columns) + " |", "|" + "---|" * (len(columns) + 1)]
            for row in rows:
                cells = []
                for column in columns:
                    if (row, column) not in part.index:
                        cells.append("-")
                        continue
                    cell = part.loc[(row, column)]
                    spread = (f" ({fmt.format(cell.seed_std)}, {int(cell.seeds)})" if cell.seeds > 1 else "")
                    ratio = "" if pd.isna(cell.ratio) else f" [{cell.ratio:.2f}]"
                    cells.append(fmt.format(cell.value) + spread + ratio)
                texts.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(texts) + "\n"


def transfer_paired_frame(items: list[tuple[Path, dict]], frame: pd.DataFrame) -> pd.DataFrame:
    """Paired differences (``row - against``) on the same test images, seeds pooled
    (:func:`rsobench.bench.compare.paired_difference`):

    - recovery, footprint MSE: each learned row of a column against the column's best row
      that does not learn (lowest footprint MSE: does the learned method still beat the
      classical ones there?), and a transfer row against the column's in-domain row (what
      retraining would win back);
    - pose, angular error: a transfer row in each column of its own dataset against the same
      row where its model learnt (the same test frames under another condition: how far it
      falls), and each learned row against the column's ``nearest-train`` on the same
      recovery (a template fitted to that column's own train split: does learning still
      beat it?).

    ``items`` are (record path, record) pairs, each record's per-sample results file beside
    it; ``frame`` is their :func:`transfer_frame`.
    """
    sources = _sources([r for _, r in items])
    samples: dict[tuple[str, str, str], list[pd.DataFrame]] = {}
    for path, r in by_seed(items, record=lambda item: item[1]):
        row = _row(r, sources)
        if row is not None:
            samples.setdefault((r["task"], row, column_of(r)), []).append(
                pd.read_parquet(Path(path).parent / r["results_file"]))
    pairs = []
    recovery = frame[(frame.task == "recovery") & (frame.metric == "mse_footprint")]
    for column, part in recovery.groupby("column"):
        classical = part[part.trained_in.isna()]
        if classical.empty:
            continue
        best = classical.row[classical.value.idxmin()]
        for row in part.row[part.trained_in.notna()]:
            pairs.append(("recovery", "mse_footprint", row, column, best, column))
            own = f"{row.rpartition(' (trained in ')[0]} ({IN_DOMAIN})"
            if not row.endswith(f"({IN_DOMAIN})") and own in set(part.row):
                pairs.append(("recovery", "mse_footprint", row, column, own, column))
    pose = frame[(frame.task == "pose") & (frame.metric == "angular_error")]
    templates = pose[pose.row.str.startswith("nearest-train ")]
    for cell in pose[pose.trained_in.notna()].itertuples():
        if cell.column != cell.trained_in and cell.column.split("/")[0] == cell.trained_in.split("/")[0]:
            pairs.append(("pose", "angular_error", cell.row, cell.column, cell.row, cell.trained_in))
        recovery = cell.row.partition(" after ")[2].rpartition(" (")[0]
        for template in templates.row[(templates.column == cell.column)
                                      & (templates.row == f"nearest-train after {recovery}")]:
            pairs.append(("pose", "angular_error", cell.row, cell.column, template, cell.column))
    rows = []
    for task, metric, row, column, against, against_column in pairs:
        these, others = samples.get((task, row, column)), samples.get((task, against, against_column))
        if not these or not others:
            continue
        ids = shared_images(these, others, column=metric)
        if not len(ids):
            continue
        diff = paired_difference(error_matrix(these, ids, metric), error_matrix(others, ids, metric))
        rows.append({"task": task, "metric": metric, "row": row, "column": column, "against": against,
                     "against_column": against_column, "images": diff.images, "seeds": diff.seeds_variant,
                     "against_seeds": diff.seeds_reference, "difference": diff.mean, "low": diff.low,
                     "high": diff.high, "verdict": _VERDICTS[diff.verdict]})
    return pd.DataFrame(rows, columns=["task", "metric", "row", "column", "against", "against_column", "images",
                                       "seeds", "against_seeds", "difference", "low", "high", "verdict"])


_VERDICTS = {"helps": "lower", "hurts": "higher", "no measurable difference": "no measurable difference"}


def transfer_paired_markdown(frame: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`transfer_paired_frame`."""
    texts = [f"### {title}", "", "`row - against` on the same test images, seeds pooled, with a 95% bootstrap "
             "interval over images and seeds; *lower*/*higher*: the interval excludes 0."]
    for task, name, fmt in (("recovery", "footprint MSE", "{:+.2e}"), ("pose", "angular error (rad)", "{:+.3f}")):
        part = frame[frame.task == task]
        if part.empty:
            continue
        texts += ["", f"#### {task.capitalize()}: {name}", "",
                  "| Row | Column | Against | Images | Seeds | Difference [95%] | Verdict |", "|---|---|---|---|---|---|---|"]
        for r in part.itertuples():
            against = (r.against if r.against_column == r.column else
                       f"{'itself' if r.against == r.row else r.against} in `{r.against_column}`")
            texts.append(f"| {r.row} | `{r.column}` | {against} | {r.images} | {r.seeds} vs {r.against_seeds} | "
                         f"{fmt.format(r.difference)} [{fmt.format(r.low)}, {fmt.format(r.high)}] | {r.verdict} |")
    return "\n".join(texts) + "\n"


def heat_map(frame: pd.DataFrame, path, title: str) -> None:
    """The ratios as heat maps: recovery footprint MSE over the column's ``none``, pose
    angular error over the row's value where its model learnt (log colour scale, 1 = white)."""
    panels = [(task, metric) for task, metric in (("recovery", "mse_footprint"), ("pose", "angular_error"))
              if ((frame.task == task) & (frame.metric == metric)).any()]
    if not panels:
        return
    sizes = [_ordered(frame, task) for task, _ in panels]
    fig = new_figure(max(7.0, 1.4 * max(len(c) for _, c in sizes) + 4),
                     sum(0.38 * len(r) + 1.4 for r, _ in sizes), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(panels), 1, squeeze=False,
                                      height_ratios=[len(r) + 2 for r, _ in sizes])[:, 0])
    for ax, (task, metric), (rows, columns) in zip(axes, panels, sizes):
        part = frame[(frame.task == task) & (frame.metric == metric)].set_index(["row", "column"]).ratio
        grid = np.array([[part.get((r, c), np.nan) for c in columns] for r in rows], dtype=float)
        image = ax.imshow(np.log2(grid), cmap="RdBu_r", vmin=-2, vmax=2, aspect="auto")
        for (i, j), value in np.ndenumerate(grid):
            if np.isfinite(value):
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(columns)), columns, rotation=20, ha="right", fontsize=7)
        ax.set_yticks(range(len(rows)), rows, fontsize=7)
        against = "the column's none" if task == "recovery" else "the row where its model learnt"
        ax.set_title(f"{task}: {metric} / {against}", fontsize=9)
        fig.colorbar(image, ax=ax, label="log2 ratio", shrink=0.8)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, path, dpi=110)
