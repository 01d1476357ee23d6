"""What the render noise changed: the ladder's screen and recovery rows on renders without it.

``iss-ladder`` and ``iss-ladder-low`` 1.1.0 are their 1.0.0 with only the sampling changed
(adaptive sampling, chosen with ``benchmarks/bench_render_noise.py``: the render noise
after the sharpest PSF well below the sensor's least, the truth's noise a few percent of
its signal, where 64 fixed samples left 2.1-3.3x and 13-55%). Same rotations, splits,
conditions and seeds, so every test image of 1.1.0 has its twin in 1.0.0.

The study (``rsobench study run ladder-truth``) runs on 1.1.0 what the ladder's verdicts
rest on (:func:`rsobench.study.ladder.ladder_plan` without its gated rows and its recipe
rows): the headroom screen (the pose preset on none and on the clean renders, 3 seeds,
``nearest-train`` on both, every rung) and every recovery row (``none``, ``gk-tikhonov``
and the rung's own ``unet`` and ``gk-unet``). Its tables pair each row with the same row
of the ladder's board (1.0.0, :data:`REFERENCE_BOARD`) on the same test rotations
(:func:`truth_frame`): new - old, 95% bootstrap intervals (images and seeds resampled), and
the changes of the differences the ladder reads (the headroom ``clean - none``; the lookup's
``clean - none``; each recovery row against ``none``), as differences of paired differences
(:func:`rsobench.bench.compare.paired_contrast`).

Outputs (``leaderboard/ladder-truth/``): ``iss-ladder-truth.{md,csv}``, the ladder table of
the new renders (``iss-ladder-test-ladder.{md,csv,png}``), each rung's tables, ``STUDY.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..bench.compare import error_matrix, paired_contrast, paired_difference, shared_images
from ..files import atomic_write
from ..methods.store import CLEAN
from .engine import Sitting, Stage
from .headroom import load_errors
from .ladder import RECOVERY_ROWS, RUNGS, STEM, Rung, ladder_plan, write_ladder_tables
from .stages import report_stage

TRUTH_SPECS = ("iss-ladder-1.1.0", "iss-ladder-low-1.1.0")      # the spec files of 1.1.0
REFERENCE_BOARD = "leaderboard/ladder"                          # the ladder's board, on 1.0.0
TRUTH_STEM = "iss-ladder-truth"
RECOVERY_METRICS = (("mse_footprint", "footprint MSE", "{:.3e}"), ("psnr_footprint", "footprint PSNR dB", "{:.2f}"),
                    ("ssim_footprint", "footprint SSIM", "{:.4f}"))
POSE_INPUTS = ("none", CLEAN)


def truth_stages(sitting: Sitting, specs: dict, old_specs: dict, reference: Path, rungs=RUNGS) -> list[Stage]:
    """The screen and the recovery rows on ``specs`` (by dataset name), then the ladder table
    of this board and the comparison with the same rows of ``old_specs`` in the board
    ``reference``, and the report."""
    plan = ladder_plan(sitting, specs, rungs, gated=False, lookup=False)
    old = ladder_plan(sitting, old_specs, rungs, gated=False, lookup=False).rungs     # their records' paths
    # each dataset's stages right after its render (the ladder renders both first): a sitting
    # that cannot render the second works on the first
    order = [spec.dataset_id for spec in specs.values()]
    stages = sorted(plan.stages, key=lambda s: next((i for i, d in enumerate(order) if f"/{d}/" in f"/{s.key}/"),
                                                     len(order)))
    outputs = (f"{TRUTH_STEM}.md", f"{TRUTH_STEM}.csv", *(f"{STEM}-ladder.{ext}" for ext in ("md", "csv", "png")))

    def tables(sitting: Sitting) -> None:
        from ..bench.leaderboard import build_leaderboard

        text = build_leaderboard(sitting.board / "records", sitting.board, [s.dataset_id for s in specs.values()])
        ladder = write_ladder_tables(sitting.board, plan.rungs, sitting.seeds, variants=(), study=sitting.study.name)
        sitting.echo(text + "\n" + ladder + "\n" + write_truth_tables(sitting.board, plan.rungs, reference, old))

    stage = Stage("table/truth", "table", "the comparison with the 64-spp renders, the ladder table, each rung's "
                  "tables", outputs, tables, inputs=plan.inputs)
    return stages + [stage, report_stage(plan.inputs, lambda s: f"rsobench study run {s.study.name}")]


def _results(board: Path, relative: str | None) -> pd.DataFrame | None:
    frames = load_errors(board, [relative]) if relative else None
    return frames[0] if frames else None


def _interval(d) -> dict:
    return {"": d.mean, "_low": d.low, "_high": d.high, "_verdict": d.verdict} if d else {}


def truth_frame(board: str | Path, rungs: list[Rung], reference: str | Path, old: list[Rung]) -> pd.DataFrame:
    """One row per (rung, row): ``kind`` ``pose`` (the preset and ``nearest-train`` on none
    and clean, and the headroom), or ``recovery`` (one per recovery row). Each figure has its
    value on the old renders (``reference``'s records of ``old``, the same rungs), on the new
    (``board``'s of ``rungs``) and ``new - old`` paired on the test images both scored, with
    its interval and verdict (``helps``: lower on the new renders). Rows whose records are not
    all in both boards are left out."""
    board, reference = Path(board), Path(reference)
    lines = []
    for new_rung, old_rung in zip(rungs, old, strict=True):
        base = {"rung": f"{new_rung.dataset_id.rsplit('-', 1)[0]}/{new_rung.condition}",
                "dataset_new": new_rung.dataset_id, "dataset_old": old_rung.dataset_id}
        line = _pose_line(board, new_rung, reference, old_rung)
        if line:
            lines.append({**base, "kind": "pose", "row": "screen", **line})
        none = {side: _results(b, r.recovery.get("none")) for side, b, r in (("new", board, new_rung),
                                                                              ("old", reference, old_rung))}
        for method in RECOVERY_ROWS:
            found = {side: _results(b, r.recovery.get(method)) for side, b, r in (("new", board, new_rung),
                                                                                 ("old", reference, old_rung))}
            if any(v is None for v in (*found.values(), *none.values())):
                continue
            lines.append({**base, "kind": "recovery", "row": method,
                          **_recovery_line(found["new"], found["old"], none["new"], none["old"])})
    return pd.DataFrame(lines)


def _pose_line(board: Path, new: Rung, reference: Path, old: Rung) -> dict | None:
    """The preset's and the lookup's figures, each where its records are in both boards."""
    line = {}
    for who in ("preset", "nearest"):
        rows = {}
        for side, where, rung in (("new", board, new), ("old", reference, old)):
            for name in POSE_INPUTS:
                paths = rung.pose.get(name, []) if who == "preset" else [rung.nearest[name]] * (name in rung.nearest)
                rows[(side, name)] = load_errors(where, paths) if paths else None
        if any(not v for v in rows.values()):
            continue
        ids = shared_images(*rows.values())
        m = {key: error_matrix(frames, ids) for key, frames in rows.items()}
        line[f"{who}_images"] = len(ids)
        for name in POSE_INPUTS:
            key = f"{who}_{name}"
            line[f"{key}_old"], line[f"{key}_new"] = float(m[("old", name)].mean()), float(m[("new", name)].mean())
            line[f"{key}_seeds"] = len(m[("new", name)])
            line.update({f"{key}_change{k}": v for k, v in
                         _interval(paired_difference(m[("new", name)], m[("old", name)])).items()})
        # clean - none for this row on each side, and how it changed
        for side in ("old", "new"):
            d = paired_difference(m[(side, CLEAN)], m[(side, "none")])
            line.update({f"{who}_gap_{side}{k}": v for k, v in _interval(d).items()})
        d = paired_contrast([m[("new", CLEAN)], m[("new", "none")], m[("old", CLEAN)], m[("old", "none")]],
                            (1, -1, -1, 1))
        line.update({f"{who}_gap_change{k}": v for k, v in _interval(d).items()})
    return line or None


def _recovery_line(new: pd.DataFrame, old: pd.DataFrame, none_new: pd.DataFrame, none_old: pd.DataFrame) -> dict:
    line = {}
    frames = {"new": [new], "old": [old], "none_new": [none_new], "none_old": [none_old]}
    for column, _, _ in RECOVERY_METRICS:
        ids = shared_images(*frames.values(), column=column)
        m = {key: error_matrix(f, ids, column) for key, f in frames.items()}
        line["images"] = len(ids)
        line[f"{column}_old"], line[f"{column}_new"] = float(m["old"].mean()), float(m["new"].mean())
        line.update({f"{column}_change{k}": v for k, v in _interval(paired_difference(m["new"], m["old"])).items()})
        for side in ("old", "new"):            # the row against none on each side, and its change
            d = paired_difference(m[side], m[f"none_{side}"])
            line.update({f"{column}_vs_none_{side}{k}": v for k, v in _interval(d).items()})
        d = paired_contrast([m["new"], m["none_new"], m["old"], m["none_old"]], (1, -1, -1, 1))
        line.update({f"{column}_vs_none_change{k}": v for k, v in _interval(d).items()})
        if column == "mse_footprint":              # a few saturated glints can set the mean: the median too
            for side in ("old", "new"):
                line[f"mse_ratio_to_none_{side}"] = float(m[side].mean() / m[f"none_{side}"].mean())
                line[f"mse_footprint_median_{side}"] = float(np.median(m[side]))
    return line


CHANGE_WORDS = {"helps": "lower", "hurts": "higher", "no measurable difference": "no measurable difference"}
GAP_WORDS = {"helps": "clean better", "hurts": "degraded better", "no measurable difference": "no measurable difference"}


def _change(row, key: str, spec: str = "{:+.3f}", words: dict | None = CHANGE_WORDS) -> str:
    """``value [low, high]`` and, with ``words``, what its verdict says (``helps``: below 0);
    ``pending`` while its records are not in both boards."""
    value = row.get(key)
    if value is None or pd.isna(value):
        return "pending"
    text = f"{spec.format(value)} [{spec.format(row[key + '_low'])}, {spec.format(row[key + '_high'])}]"
    return f"{text} {words[row[key + '_verdict']]}" if words else text


def truth_markdown(frame: pd.DataFrame, cards: dict[str, dict]) -> str:
    """The comparison tables and how to read them."""
    lines = ["# What the render noise changed: the ladder on 1.1.0 against 1.0.0", "",
             "The same rotations, splits, conditions and seeds; only the renders' sampling differs "
             "(`benchmarks/bench_render_noise.py`, docs/conventions.md):", ""]
    for dataset_id, card in sorted(cards.items()):
        geo = card.get("geometry", {})
        sampling = (f"adaptive, threshold {geo['render_adaptive_threshold']:g}, "
                    f"{geo.get('render_adaptive_min_samples', 0)}-{geo['render_samples']} samples per pixel"
                    if geo.get("render_adaptive_threshold") else f"{geo.get('render_samples', '?')} samples per pixel")
        lines.append(f"- `{dataset_id}`: {sampling}")
    lines += ["", "Each figure on the old renders, on the new, and new - old paired on the same test images (95% "
                  "interval; images and seeds resampled, seeds pooled). A *change* of a difference (the headroom "
                  "clean - none, a row against none) is the difference of the two paired differences, with the "
                  "same bootstrap.", ""]
    pose = frame[frame.kind == "pose"] if len(frame) else frame
    lines += ["## Pose: the headroom screen", "",
              "The pose preset (3 seeds) and `nearest-train` on no recovery and on the clean renders, mean angular "
              "error (rad).", "",
              "| Rung | Images | Preset none old -> new (change) | Preset clean old -> new (change) | Headroom old | "
              "Headroom new | Headroom change | Lookup none old -> new (change) | Lookup clean old -> new (change) | "
              "Lookup clean - none, old | Lookup clean - none, new |",
              "|---|---:|---|---|---|---|---|---|---|---|---|"]
    for _, row in pose.iterrows():
        def trip(key):
            if pd.isna(row.get(key + "_old")):
                return "pending"
            return f"{row[key + '_old']:.3f} -> {row[key + '_new']:.3f} ({_change(row, key + '_change')})"
        images = next((int(row[k]) for k in ("preset_images", "nearest_images") if pd.notna(row.get(k))), 0)
        lines.append(f"| {row.rung} | {images} | {trip('preset_none')} | {trip('preset_clean')} | "
                     f"{_change(row, 'preset_gap_old', words=GAP_WORDS)} | "
                     f"{_change(row, 'preset_gap_new', words=GAP_WORDS)} | {_change(row, 'preset_gap_change')} | "
                     f"{trip('nearest_none')} | {trip('nearest_clean')} | "
                     f"{_change(row, 'nearest_gap_old', words=GAP_WORDS)} | "
                     f"{_change(row, 'nearest_gap_new', words=GAP_WORDS)} |")
    if not len(pose):
        lines.append("| pending | | | | | | | | | | |")
    recovery = frame[frame.kind == "recovery"] if len(frame) else frame
    lines += ["", "## Recovery rows", "",
              "Each row's footprint metrics on the old and the new renders, each scored against its own "
              "renders' truth (*lower*, *higher*: the new renders' figure, measurably); *MSE / none*: the row's "
              "mean footprint MSE over `none`'s on each side; *MSE vs none, change*: (row - none) on the new "
              "renders - (row - none) on the old, footprint MSE (*lower*: the row is further ahead of no "
              "recovery on the new renders).", "",
              "| Rung | Row | " + " | ".join(f"{label} old -> new (change)" for _, label, _ in RECOVERY_METRICS)
              + " | Median footprint MSE old -> new | MSE / none, old | MSE / none, new | MSE vs none, change |",
              "|---|---|" + "---|" * len(RECOVERY_METRICS) + "---:|---:|---:|---|"]
    for _, row in recovery.iterrows():
        cells = [f"{spec.format(row[c + '_old'])} -> {spec.format(row[c + '_new'])} "
                 f"({_change(row, c + '_change', '{:+.2e}' if 'mse' in c else '{:+.3f}')})"
                 for c, _, spec in RECOVERY_METRICS]
        against = "-" if row.row == "none" else _change(row, "mse_footprint_vs_none_change", "{:+.2e}")
        lines.append(f"| {row.rung} | {row.row} | " + " | ".join(cells)
                     + f" | {row.mse_footprint_median_old:.3e} -> {row.mse_footprint_median_new:.3e} | "
                     f"{row.mse_ratio_to_none_old:.3f} | {row.mse_ratio_to_none_new:.3f} | {against} |")
    if not len(recovery):
        lines.append("| pending |" + " |" * (len(RECOVERY_METRICS) + 5))
    lines += ["", "Made by `rsobench study run ladder-truth` from the records under `records/` and the ladder's "
                  f"board (`{REFERENCE_BOARD}/`); `docs/studies.md`."]
    return "\n".join(lines) + "\n"


def write_truth_tables(board: str | Path, rungs: list[Rung], reference: str | Path, old: list[Rung]) -> str:
    """``<board>/iss-ladder-truth.{md,csv}`` (:func:`truth_frame`, :func:`truth_markdown`);
    returns the Markdown."""
    from .engine import DATASET_CARDS

    board, reference = Path(board), Path(reference)
    frame = truth_frame(board, rungs, reference, old)
    cards = {}
    for where, rung_list in ((reference, old), (board, rungs)):
        for rung in rung_list:
            path = where / DATASET_CARDS / f"{rung.dataset_id}.json"
            if path.is_file():
                cards[rung.dataset_id] = json.loads(path.read_text())
    markdown = truth_markdown(frame, cards)
    atomic_write(board / f"{TRUTH_STEM}.md", lambda tmp: tmp.write_text(markdown))
    atomic_write(board / f"{TRUTH_STEM}.csv", lambda tmp: frame.to_csv(tmp, index=False))
    return markdown
