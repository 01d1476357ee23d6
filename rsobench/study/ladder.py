"""The severity ladder: where does recovery help pose, and by how much?

The station on one pass (2008-09-22 over Bristol) at two moments, ``iss-ladder`` (the
peak: 26 deg, 733 km, ~62 px across) and ``iss-ladder-low`` (rising: 10 deg, 1,318 km,
~35 px), each seen on nights of several Fried parameters: a **rung** is a (dataset,
condition), and rungs are ordered by how many of their built ePSF's FWHMs span the object.
Both datasets hold the same 5,500 uniform rotations in the same splits (4,000 / 500 /
1,000), so every comparison, within a rung or across rungs, pairs on the same test
rotations.

What the study measures on each rung (``rsobench study run ladder``):

1. **Headroom**: the pose preset (``resnet18-svd``, a budget of :data:`POSE_SAMPLES`
   training samples) on ``none`` and on the clean renders, 3 seeds, and ``nearest-train``
   on both. ``clean - none`` paired on the same test images, seeds pooled
   (:func:`rsobench.bench.compare.paired_difference`), says whether any recovery can help.
   The clean renders do not depend on the seeing, so the rungs of one dataset share its
   clean models (trained under its first condition).
2. **Recovery's share**: every recovery row (``none``, ``gk-tikhonov``, ``unet`` and
   ``gk-unet`` trained in the rung's domain) scored on every rung; and, on each rung where
   clean is measurably better than none, the pose preset on each recovery variant, 3 seeds,
   with the gap it closes, ``(none - variant) / (none - clean)``
   (:func:`rsobench.bench.compare.gap_closed`). The gated stages join the study once
   their rung's headroom records are in the board (screen first, then spend).
3. **Learning against lookup** on the nominal rung: the preset's mean and median against
   ``nearest-train``, from the same records, beside the rows of :data:`LOOKUP_ROWS` (a
   change within the budget, and the preset at 4x the budget: which limit remains), 3 seeds
   each, trained as rows of the pose recipe (:func:`rsobench.study.recipe.recipe_stage`, their
   records under ``records/<row>/``).

Outputs (``leaderboard/ladder/``): ``<stem>-ladder.{md,csv,png}`` (:func:`write_ladder_tables`),
``<stem>-learning.csv`` (:func:`learning_frame`), each rung's recovery and pose tables, ``STUDY.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..bench.compare import error_matrix, gap_closed, median_difference, paired_difference, shared_images
from ..figures import new_figure, save_figure
from ..files import atomic_write
from ..methods.store import CLEAN
from .engine import DATASET_CARDS, Sitting, Stage
from .headroom import headroom, load_errors, measurably_helps
from .protocols import UNETS
from .recipe import recipe_stage
from .stages import (budget_epochs, control_stage, dataset_stage, first_condition, pose_stage, record_inputs,
                     report_stage, restore_stage, split_size, unet_checkpoint, unet_score_stage, unet_train_stage)

# the spec files of the ladder's board (leaderboard/ladder/): its first versions, at 64 fixed
# samples per pixel; the datasets' names (the first element of each rung) are those of every version
LADDER_SPECS = ("iss-ladder-1.0.0", "iss-ladder-low-1.0.0")
# (dataset name, condition): the nominal rung first (the main leaderboard's dataset)
RUNGS = (("iss-ladder", "r0-105mm"), ("iss-ladder", "r0-50mm"), ("iss-ladder", "r0-33mm"),
         ("iss-ladder-low", "r0-105mm"), ("iss-ladder-low", "r0-50mm"))
NOMINAL = RUNGS[0]
# the pose preset's budget: its 50 epochs on iss-small's 800 training images (10 epochs of 4,000)
POSE_SAMPLES = 40_000
VARIANTS = ("gk-tikhonov", "unet", "gk-unet")
INPUTS = ("none", *VARIANTS, CLEAN)
RECOVERY_ROWS = ("none", "gk-tikhonov", *UNETS)
POSE_METHOD = "resnet18-svd"
CHANCE_RAD = math.pi / 2 + 2 / math.pi
STEM = "iss-ladder-test"
# Section 3, on the nominal rung's none, beside the preset's screen runs: (row, what it
# changes, settings over the preset, training samples). ``no-shift`` learnt faster than the
# preset at a short budget on iss-small (docs/results.md, the recipe); ``budget-4x`` is the
# preset given 4x the samples: whether the budget is the limit that remains.
LOOKUP_ROWS = (("no-shift", "no shift augmentation, within the budget", {"jitter_px": 0}, POSE_SAMPLES),
               ("budget-4x", "the preset at 4x its budget of samples", {}, 4 * POSE_SAMPLES))


@dataclass
class Rung:
    """One rung's declared records (board paths of the record JSON files): the pose
    preset's per input (one per seed), ``nearest-train``'s per input, the recovery rows'."""

    dataset_id: str
    condition: str
    pose: dict[str, list[str]] = field(default_factory=dict)
    nearest: dict[str, str] = field(default_factory=dict)
    recovery: dict[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.dataset_id}/{self.condition}"


def _json(outputs: tuple[str, ...]) -> str:
    return next(o for o in outputs if o.endswith(".json"))


@dataclass
class LadderPlan:
    """The ladder's declared stages (without the table and the report), its rungs in ``rungs``
    order, the rows of :data:`LOOKUP_ROWS` (name to test records) and every record the tables
    read (``inputs``)."""

    stages: list[Stage]
    rungs: list[Rung]
    lookup_rows: dict[str, list[str]]
    inputs: tuple[str, ...]


def ladder_plan(sitting: Sitting, specs: dict, rungs=RUNGS, pose_samples: int = POSE_SAMPLES,
                unet_epochs: int | None = None, gated: bool = True, lookup: bool = True,
                pose_params: dict | None = None) -> LadderPlan:
    """The ladder's stages in the order they pay off: datasets; ``nearest-train`` on none
    and clean; the headroom screen (per seed: each dataset's clean model, then each rung's
    ``none`` model); per rung, its U-Nets (trained in the rung's domain, seed 0), its
    recovery rows and, with ``gated``, where its headroom is measured and positive, the pose
    models on its recovery variants; with ``lookup``, the rows of :data:`LOOKUP_ROWS` on the
    nominal rung. ``specs``: the dataset specs by dataset name (those of ``rungs``);
    ``pose_params``: the pose models' settings over the default preset (``preset`` names
    another), each trained for ``pose_samples``."""
    seeds = sitting.seeds
    table = {key: Rung(specs[key[0]].dataset_id, key[1]) for key in rungs}
    screen, controls, recovery, gated_stages, blocks = [], [], [], [], []
    clean_pose: dict[str, list[str]] = {}
    for seed in seeds:
        for name, spec in specs.items():
            stage = pose_stage(spec, CLEAN, {}, seed, None, first_condition(spec), params=pose_params,
                               samples=pose_samples)
            screen.append(stage)
            clean_pose.setdefault(name, []).append(_json(stage.outputs))
        for key in rungs:
            stage = pose_stage(specs[key[0]], "none", {}, seed, None, key[1], params=pose_params,
                               samples=pose_samples)
            screen.append(stage)
            table[key].pose.setdefault("none", []).append(_json(stage.outputs))
    for name, spec in specs.items():
        stage = control_stage(spec, "nearest-train", CLEAN, condition=first_condition(spec))
        controls.append(stage)
        for key in rungs:
            if key[0] == name:
                table[key].pose[CLEAN] = clean_pose[name]
                table[key].nearest[CLEAN] = _json(stage.outputs)
    for key in rungs:
        spec, condition, rung = specs[key[0]], key[1], table[key]
        stage = control_stage(spec, "nearest-train", "none", condition=condition)
        controls.append(stage)
        rung.nearest["none"] = _json(stage.outputs)
        block = []                             # this rung's recovery rows, then its gated pose models
        for method in ("none", "gk-tikhonov"):
            block.append(restore_stage(spec, method, condition=condition))
            rung.recovery[method] = _json(block[-1].outputs)
        checkpoints = {m: unet_checkpoint(spec, m, 0, unet_epochs, condition) for m in UNETS}
        users = {m: [] for m in UNETS}
        for method in UNETS:
            block.append(unet_score_stage(spec, method, checkpoints[method], condition=condition))
            users[method].append(block[-1].key)
            rung.recovery[method] = _json(block[-1].outputs)
        recovery += block
        if gated and measurably_helps(headroom(sitting.board, rung.pose.get("none", []), rung.pose.get(CLEAN, []))):
            for variant in VARIANTS:
                params = {"checkpoint": checkpoints[variant]} if variant in UNETS else {}
                for seed in seeds:
                    stage = pose_stage(spec, variant, params, seed, None, condition, params=pose_params,
                                       samples=pose_samples)
                    gated_stages.append(stage)
                    block.append(stage)
                    rung.pose.setdefault(variant, []).append(_json(stage.outputs))
                    if variant in UNETS:
                        users[variant].append(stage.key)
        # the U-Nets right before the stages that use them: a sitting that stops between them
        # leaves a checkpoint (in the board, git-ignored) that a new machine has to train again
        blocks += [unet_train_stage(spec, m, 0, unet_epochs, needed_by=tuple(users[m]), condition=condition)
                   for m in UNETS] + block
    lookup_rows: dict[str, list[str]] = {"preset": table[NOMINAL].pose.get("none", []) if NOMINAL in table else []}
    learning = []
    if lookup and NOMINAL in table:
        spec = specs[NOMINAL[0]]
        for row, _, params, samples in LOOKUP_ROWS:
            epochs = budget_epochs(samples, split_size(spec, "train"))
            for seed in seeds:
                stage = recipe_stage(spec, row, {**params, "epochs": epochs}, seed)
                learning.append(stage)
                lookup_rows.setdefault(row, []).append(
                    next(o for o in stage.outputs if "/test/" in o and o.endswith(".json")))
    rows = screen + controls + recovery + gated_stages + learning
    datasets = [dataset_stage(spec, needed_by=tuple(s.key for s in rows + blocks)) for spec in specs.values()]
    return LadderPlan(datasets + controls + screen + blocks + learning, [table[key] for key in rungs],
                      lookup_rows if lookup else {}, record_inputs(rows))


def ladder_stages(sitting: Sitting, specs: dict, rungs=RUNGS, pose_samples: int = POSE_SAMPLES,
                  unet_epochs: int | None = None) -> list[Stage]:
    """The ladder's stages (:func:`ladder_plan`), then its tables and figure
    (:func:`write_ladder_tables`) and the report."""
    plan = ladder_plan(sitting, specs, rungs, pose_samples, unet_epochs)
    outputs = tuple(f"{STEM}-ladder.{ext}" for ext in ("md", "csv", "png"))
    nominal = plan.rungs[rungs.index(NOMINAL)] if NOMINAL in rungs else None

    def tables(sitting: Sitting) -> None:
        from ..bench.leaderboard import build_leaderboard

        text = build_leaderboard(sitting.board / "records", sitting.board, [s.dataset_id for s in specs.values()])
        lookup = nominal.nearest.get("none") if nominal else None
        sitting.echo(text + "\n" + write_ladder_tables(sitting.board, plan.rungs, sitting.seeds, plan.lookup_rows,
                                                        lookup))

    stage = Stage("table/ladder", "table", "the ladder table and figure, each rung's tables", outputs, tables,
                  inputs=plan.inputs)
    return plan.stages + [stage, report_stage(plan.inputs, lambda s: f"rsobench study run {s.study.name}")]


# ----------------------------------------------------------------------------------------
# The table and the figure


def _card(board: Path, dataset_id: str) -> dict:
    import json

    path = board / DATASET_CARDS / f"{dataset_id}.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def _fmt(value, spec: str, missing: str = "-") -> str:
    return missing if value is None or (isinstance(value, float) and not math.isfinite(value)) else spec.format(value)


def ladder_frame(board: str | Path, rungs: list[Rung]) -> pd.DataFrame:
    """One row per rung: its observation (range, elevation, airmass, built and specified
    FWHM, object size, FWHMs across), per input the pose preset's mean angular error (the
    mean over seeds of each seed's mean, with the std over seeds, and the seeds counted) and
    its interval (images and seeds resampled), ``nearest-train`` on none and on clean, the
    headroom ``clean - none`` with its interval and verdict, and each variant's gap closed
    with its interval and its paired verdict against none; the recovery rows' footprint MSE
    (mean and median) and SSIM. Cells whose records are not in the board are NaN."""
    board = Path(board)
    rows = []
    for rung in rungs:
        card = _card(board, rung.dataset_id)
        geo, facts = card.get("geometry", {}), card.get("conditions", {}).get(rung.condition, {})
        row = {"rung": rung.name, "dataset_id": rung.dataset_id, "condition": rung.condition,
               "range_km": geo.get("range_m", math.nan) / 1e3, "elevation_deg": geo.get("elevation_deg", math.nan),
               "airmass": geo.get("airmass", math.nan), "fwhm_px": facts.get("fwhm_px") or math.nan,
               "fwhm_arcsec": facts.get("fwhm_arcsec") or math.nan,
               "fwhm_arcsec_spec": facts.get("psf_fwhm_arcsec") or math.nan,
               "object_px": geo.get("object_span_px", math.nan), "fwhms_across": facts.get("fwhms_across") or math.nan}
        errors = {i: load_errors(board, rung.pose[i], every=False) for i in INPUTS if rung.pose.get(i)}
        errors = {i: e for i, e in errors.items() if e}          # the seeds in the board so far
        lookups = {i: load_errors(board, [rung.nearest[i]], every=False) for i in rung.nearest}
        lookups = {i: e for i, e in lookups.items() if e}
        found = [*errors.values(), *lookups.values()]
        ids = shared_images(*found) if found else np.array([], dtype=np.int64)
        matrices = {i: error_matrix(e, ids) for i, e in errors.items()} if len(ids) else {}
        for name in INPUTS:
            m = matrices.get(name)
            row[f"{name}_mean"] = float(m.mean()) if m is not None else math.nan
            row[f"{name}_seed_std"] = float(m.mean(axis=1).std(ddof=1)) if m is not None and len(m) > 1 else math.nan
            row[f"{name}_median"] = float(np.median(m)) if m is not None else math.nan
            row[f"{name}_seeds"] = len(m) if m is not None else 0
            interval = paired_difference(m, np.zeros((1, m.shape[1]))) if m is not None else None
            row[f"{name}_low"] = interval.low if interval else math.nan
            row[f"{name}_high"] = interval.high if interval else math.nan
        for name in ("none", CLEAN):
            frames = lookups.get(name)
            m = error_matrix(frames, ids) if frames and len(ids) else None
            row[f"nearest_{name}_mean"] = float(m.mean()) if m is not None else math.nan
            row[f"nearest_{name}_median"] = float(np.median(m)) if m is not None else math.nan
            learned = matrices.get(name)
            for statistic, compare in (("mean", paired_difference), ("median", median_difference)):
                d = compare(learned, m) if m is not None and learned is not None else None
                row[f"learned_vs_lookup_{name}_{statistic}"] = d.mean if d else math.nan
                row[f"learned_vs_lookup_{name}_{statistic}_low"] = d.low if d else math.nan
                row[f"learned_vs_lookup_{name}_{statistic}_high"] = d.high if d else math.nan
                row[f"learned_vs_lookup_{name}_{statistic}_verdict"] = d.verdict if d else "pending"
        row["images"] = len(ids)
        if "none" in matrices and CLEAN in matrices:
            d = paired_difference(matrices[CLEAN], matrices["none"])
            row.update(headroom=d.mean, headroom_low=d.low, headroom_high=d.high, headroom_verdict=d.verdict)
        else:
            row.update(headroom=math.nan, headroom_low=math.nan, headroom_high=math.nan, headroom_verdict="pending")
        for variant in VARIANTS:
            if {"none", variant, CLEAN} <= set(matrices):
                g = gap_closed(matrices["none"], matrices[variant], matrices[CLEAN])
                d = paired_difference(matrices[variant], matrices["none"])
                row.update({f"{variant}_gap": g.share, f"{variant}_gap_low": g.low, f"{variant}_gap_high": g.high,
                            f"{variant}_vs_none": d.mean, f"{variant}_vs_none_low": d.low,
                            f"{variant}_vs_none_high": d.high, f"{variant}_vs_none_verdict": d.verdict})
            else:
                row.update({f"{variant}_gap": math.nan, f"{variant}_gap_low": math.nan,
                            f"{variant}_gap_high": math.nan, f"{variant}_vs_none": math.nan,
                            f"{variant}_vs_none_low": math.nan, f"{variant}_vs_none_high": math.nan,
                            f"{variant}_vs_none_verdict": "-"})
        for method in RECOVERY_ROWS:
            metrics = _recovery_metrics(board, rung.recovery.get(method))
            row[f"mse_fp_{method}"] = metrics.get("mse_footprint", {}).get("mean", math.nan)
            row[f"mse_fp_median_{method}"] = metrics.get("mse_footprint", {}).get("median", math.nan)
            row[f"ssim_fp_{method}"] = metrics.get("ssim_footprint", {}).get("mean", math.nan)
        rows.append(row)
    frame = pd.DataFrame(rows)
    return frame.sort_values("fwhms_across", ascending=False, na_position="last", kind="stable").reset_index(drop=True)


def _recovery_metrics(board: Path, relative: str | None) -> dict:
    import json

    if not relative or not (board / relative).is_file():
        return {}
    return {k: v for k, v in json.loads((board / relative).read_text())["metrics"].items() if isinstance(v, dict)}


def _cell(row, name: str) -> str:
    if not row[f"{name}_seeds"]:
        return "pending"
    spread = f" ± {row[f'{name}_seed_std']:.3f}" if row[f"{name}_seeds"] > 1 else ""
    return f"{row[f'{name}_mean']:.3f}{spread} ({row[f'{name}_seeds']})"


def _gap(row, variant: str) -> str:
    if not math.isfinite(row[f"{variant}_gap"]):
        return "-"
    return (f"{row[f'{variant}_gap']:+.2f} [{_fmt(row[f'{variant}_gap_low'], '{:+.2f}', '-inf')}, "
            f"{_fmt(row[f'{variant}_gap_high'], '{:+.2f}', '+inf')}]")


def ladder_markdown(frame: pd.DataFrame, seeds: tuple[int, ...], variants: tuple[str, ...] = VARIANTS,
                    study: str = "ladder", preset: str | None = None) -> str:
    """The ladder table, its recovery table and how to read them; ``variants``: the recovery
    variants whose pose models the study runs (none: the screen alone); ``preset``: what the
    pose preset is (default: ``resnet18-svd`` at :data:`POSE_SAMPLES`)."""
    inputs = ("none", *variants, CLEAN)
    preset = preset or f"`{POSE_METHOD}`, {POSE_SAMPLES:,} training samples"
    lines = ["# The severity ladder: when does recovery help pose?", "",
             f"The pose preset ({preset}) on each input, mean angular "
             f"error in rad over the test images (± the std over seeds; seeds counted), on every rung; chance "
             f"{CHANCE_RAD:.2f}. *Headroom* is clean - none paired on the same test images, seeds and images "
             "resampled (95% interval): recovery can help pose only where it is measurably below 0. *Gap closed* "
             "is (none - variant) / (none - clean): 1 is the clean oracle's error, 0 no recovery's. Rungs run "
             "from the most FWHMs of seeing across the object to the fewest.", "",
             "| Rung | Range km | Elev. deg | Airmass | FWHM px (arcsec; spec) | FWHMs across | "
             + " | ".join(inputs) + " | nearest-train (none; clean) | headroom clean - none | verdict |"
             + "".join(f" gap closed: {v} |" for v in variants),
             "|---|" + "---:|" * 5 + "---:|" * (len(inputs) + 1) + "---|---|" + "---|" * len(variants)]
    for _, row in frame.iterrows():
        headroom_text = (f"{row.headroom:+.3f} [{row.headroom_low:+.3f}, {row.headroom_high:+.3f}]"
                         if math.isfinite(row.headroom) else "pending")
        lines.append(
            f"| {row.rung} | {_fmt(row.range_km, '{:.0f}')} | {_fmt(row.elevation_deg, '{:.1f}')} | "
            f"{_fmt(row.airmass, '{:.2f}')} | {_fmt(row.fwhm_px, '{:.2f}')} ({_fmt(row.fwhm_arcsec, '{:.2f}')}\"; "
            f"{_fmt(row.fwhm_arcsec_spec, '{:.2f}')}\") | {_fmt(row.fwhms_across, '{:.1f}')} | "
            + " | ".join(_cell(row, name) for name in inputs)
            + f" | {_fmt(row.nearest_none_mean, '{:.3f}')}; {_fmt(row.nearest_clean_mean, '{:.3f}')} | "
            f"{headroom_text} | {row.headroom_verdict} |" + "".join(f" {_gap(row, v)} |" for v in variants))
    lines += ["", "## Recovery on every rung", "",
              "Footprint MSE over the test images, mean; median (mean footprint SSIM); U-Nets trained in the "
              "rung's domain (seed 0). A few saturated glints can set a row's mean: the median ranks the rows "
              "by the typical image.", "",
              "| Rung | FWHMs across | " + " | ".join(RECOVERY_ROWS) + " |", "|---|---:|" + "---:|" * len(RECOVERY_ROWS)]
    for _, row in frame.iterrows():
        cells = [f"{_fmt(row[f'mse_fp_{m}'], '{:.3e}')}; {_fmt(row[f'mse_fp_median_{m}'], '{:.3e}')} "
                 f"({_fmt(row[f'ssim_fp_{m}'], '{:.4f}')})" for m in RECOVERY_ROWS]
        lines.append(f"| {row.rung} | {_fmt(row.fwhms_across, '{:.1f}')} | " + " | ".join(cells) + " |")
    lines += ["", "## Learning against lookup", "",
              "The pose preset - `nearest-train` (the template lookup of the same input's train split), paired on "
              "the same test images: on the mean and on the median angular error (rad), with 95% intervals; "
              "negative: the learned model is better.", "",
              "| Rung | Input | Preset mean | Lookup mean | Preset - lookup (mean) | Preset median | Lookup median | "
              "Preset - lookup (median) |", "|---|---|---:|---:|---|---:|---:|---|"]
    for _, row in frame.iterrows():
        for name in ("none", CLEAN):
            cells = []
            for statistic in ("mean", "median"):
                key = f"learned_vs_lookup_{name}_{statistic}"
                verdict = {"helps": "preset better", "hurts": "lookup better"}.get(row[key + "_verdict"],
                                                                                     row[key + "_verdict"])
                cells.append(f"{row[key]:+.3f} [{row[key + '_low']:+.3f}, {row[key + '_high']:+.3f}] {verdict}"
                             if math.isfinite(row[key]) else "pending")
            lines.append(f"| {row.rung} | {name} | {_fmt(row[f'{name}_mean'], '{:.3f}')} | "
                         f"{_fmt(row[f'nearest_{name}_mean'], '{:.3f}')} | {cells[0]} | "
                         f"{_fmt(row[f'{name}_median'], '{:.3f}')} | {_fmt(row[f'nearest_{name}_median'], '{:.3f}')} | "
                         f"{cells[1]} |")
    scope = ("Recovery variants' pose models run only on rungs whose headroom is measured and below 0 (`-` "
             "elsewhere)." if variants else "This board runs the headroom screen alone (no recovery variant's pose "
                                            "models).")
    lines += ["", f"Seeds: {', '.join(map(str, seeds))}. {scope} Made by `rsobench study run {study}` from the "
                  "records under `records/`; `docs/studies.md`."]
    return "\n".join(lines) + "\n"


def ladder_figure(frame: pd.DataFrame, path: str | Path) -> None:
    """Left: mean angular error against FWHMs across the object (log axis), one line per
    input and pass with its interval band, ``nearest-train`` dashed, chance. Right: the
    recovery rows' median footprint MSE on each rung (the mean follows a few saturated
    glints). Each pass (render) has its own marker: rungs of two ranges differ in object
    size and phase angle as well as seeing, so their lines are not joined."""
    from matplotlib.ticker import FuncFormatter

    fig = new_figure(11, 4.2)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    colours = dict(zip(INPUTS, ("#444444", "#1f77b4", "#2ca02c", "#9467bd", "#d62728")))
    passes = sorted(frame.groupby("dataset_id", sort=False), key=lambda item: item[1].range_km.min())
    markers = "os^Dv"

    def lines(ax, column: str, label: str, colour: str, style: str = "-", band: str | None = None) -> None:
        """One line per pass of ``column``; ``band``: the input whose ``_low``/``_high`` interval is shaded."""
        for number, (_, part) in enumerate(passes):
            x, y = part.fwhms_across.to_numpy(float), part[column].to_numpy(float)
            ok = np.isfinite(x) & np.isfinite(y)
            if not ok.any():
                continue
            order = np.argsort(x[ok])
            marker = markers[number % len(markers)] if style == "-" else ""
            ax.plot(x[ok][order], y[ok][order], marker=marker, ls=style, color=colour, lw=1.4 if band else 1.1,
                    ms=4, label=label if number == 0 else None)
            if band:
                ax.fill_between(x[ok][order], part[f"{band}_low"].to_numpy(float)[ok][order],
                                part[f"{band}_high"].to_numpy(float)[ok][order], color=colour,
                                alpha=0.15, lw=0)

    for name in INPUTS:
        lines(left, f"{name}_mean", name, colours[name], band=name)
    for name, style in (("none", "--"), (CLEAN, ":")):
        lines(left, f"nearest_{name}_mean", f"nearest-train ({name})", "grey", style)
    left.axhline(CHANCE_RAD, color="black", lw=0.8, ls="-.", label=f"chance {CHANCE_RAD:.2f}")
    left.set_ylabel("mean angular error (rad)")
    left.set_title("Pose on each input, by rung", fontsize=9)
    for method in RECOVERY_ROWS:
        lines(right, f"mse_fp_median_{method}", method, colours.get(method, "#ff7f0e"))
    right.set_yscale("log")
    right.set_ylabel("median footprint MSE")
    right.set_title("Recovery on each rung", fontsize=9)
    x = frame.fwhms_across.to_numpy(float)
    for ax in (left, right):
        for number, (_, part) in enumerate(passes):
            ax.plot([], [], marker=markers[number % len(markers)], ls="none", color="black",
                    label=f"{part.range_km.min():.0f} km, {part.elevation_deg.min():.0f} deg pass")
        ax.set_xscale("log")
        ax.set_xlabel("seeing FWHMs across the object")
        ax.legend(fontsize=7, loc="center right" if ax is left else "best")
        ax.set_xticks([t for t in (3, 4, 6, 8, 12, 16, 24, 32) if np.nanmin(x) * 0.8 <= t <= np.nanmax(x) * 1.25]
                      if np.isfinite(x).any() else [])
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    fig.tight_layout()
    save_figure(fig, path)


def learning_frame(board: str | Path, rows: dict[str, list[str]], lookup: str,
                   described: dict[str, str] | None = None) -> pd.DataFrame:
    """Section 3: one line per row of learned runs (``rows``: row name to its test records,
    one per seed; ``preset`` first; ``described``: what each changes, by default
    :data:`LOOKUP_ROWS`'), then ``nearest-train`` (``lookup``, its record). Per
    row its budget (samples seen, epochs, minutes a model), the mean over seeds of the mean
    angular error with the std over seeds, the median and the share within 30 degrees of
    the errors pooled over seeds, the paired difference to the lookup on the mean and on the
    median, and to ``preset`` on the mean (95% intervals, images and seeds resampled). Rows
    with no record in the board yet are left out."""
    import json

    board = Path(board)
    reference = load_errors(board, [lookup]) if lookup else None
    if not reference:
        return pd.DataFrame()
    found = {name: load_errors(board, paths, every=False) for name, paths in rows.items()}
    found = {name: frames for name, frames in found.items() if frames}
    ids = shared_images(reference, *found.values())
    lookup_matrix = error_matrix(reference, ids)
    matrices = {name: error_matrix(frames, ids) for name, frames in found.items()}
    described = described or {row: what for row, what, _, _ in LOOKUP_ROWS}
    lines = []
    for name, m in matrices.items():
        budgets = [json.loads((board / p).read_text())["checkpoint"]["budget"] for p in rows[name]
                   if (board / p).is_file()]
        line = {"row": name, "changes": described.get(name, f"the preset ({POSE_SAMPLES:,} samples)"),
                "samples_seen": budgets[0]["samples_seen"], "epochs": budgets[0]["epochs"],
                "train_minutes": float(np.mean([b["train_seconds"] for b in budgets])) / 60, "seeds": len(m),
                "mean": float(m.mean()), "seed_std": float(m.mean(axis=1).std(ddof=1)) if len(m) > 1 else math.nan,
                "median": float(np.median(m)), "acc_30deg": float((m <= math.radians(30)).mean())}
        for statistic, compare in (("mean", paired_difference), ("median", median_difference)):
            d = compare(m, lookup_matrix)
            line.update({f"vs_lookup_{statistic}": d.mean, f"vs_lookup_{statistic}_low": d.low,
                         f"vs_lookup_{statistic}_high": d.high, f"vs_lookup_{statistic}_verdict": d.verdict})
        d = paired_difference(m, matrices["preset"]) if name != "preset" and "preset" in matrices else None
        line.update({"vs_preset": d.mean if d else math.nan, "vs_preset_low": d.low if d else math.nan,
                     "vs_preset_high": d.high if d else math.nan, "vs_preset_verdict": d.verdict if d else "-"})
        lines.append(line)
    lines.append({"row": "nearest-train", "changes": "template lookup of the train split (no learning)",
                  "seeds": 1, "mean": float(lookup_matrix.mean()), "median": float(np.median(lookup_matrix)),
                  "acc_30deg": float((lookup_matrix <= math.radians(30)).mean())})
    frame = pd.DataFrame(lines)
    frame.insert(1, "images", len(ids))
    return frame


def learning_markdown(frame: pd.DataFrame, rung: str) -> str:
    """The section-3 table: each row against the lookup on the mean and the median."""
    verdicts = {"helps": "learned better", "hurts": "lookup better"}

    def difference(row, key: str) -> str:
        if not isinstance(row.get(key), float) or not math.isfinite(row[key]):
            return "-"
        verdict = {"helps": "better", "hurts": "worse"} if key == "vs_preset" else verdicts
        return (f"{row[key]:+.3f} [{row[key + '_low']:+.3f}, {row[key + '_high']:+.3f}] "
                f"{verdict.get(row[key + '_verdict'], row[key + '_verdict'])}")

    lines = [f"### Recipe rows on {rung}, none", "",
             "Each row's test errors against `nearest-train`'s on the same images (seeds pooled, images and seeds "
             "resampled; 95% intervals), and against the preset on the mean.", "",
             "| Row | Changes | Seeds | Samples seen | Epochs | Train min/model | Mean (rad) ± seed std | Median | "
             "<= 30 deg | - lookup (mean) | - lookup (median) | - preset (mean) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---|---|"]
    for _, row in frame.iterrows():
        learned = row.row != "nearest-train"
        spread = f" ± {row.seed_std:.3f}" if learned and math.isfinite(row.seed_std) else ""
        lines.append(f"| {row.row} | {row.changes} | {int(row.seeds)} | "
                     f"{_fmt(row.get('samples_seen'), '{:,.0f}')} | {_fmt(row.get('epochs'), '{:.0f}')} | "
                     f"{_fmt(row.get('train_minutes'), '{:.1f}')} | {row['mean']:.3f}{spread} | {row['median']:.3f} | "
                     f"{100 * row.acc_30deg:.0f}% | " + " | ".join(difference(row, k) for k in
                                                                   ("vs_lookup_mean", "vs_lookup_median", "vs_preset"))
                     + " |")
    return "\n".join(lines) + "\n"


def write_ladder_tables(board: str | Path, rungs: list[Rung], seeds: tuple[int, ...],
                        lookup_rows: dict[str, list[str]] | None = None, lookup: str | None = None,
                        variants: tuple[str, ...] = VARIANTS, study: str = "ladder", preset: str | None = None) -> str:
    """``<board>/<STEM>-ladder.{md,csv,png}``, and with ``lookup_rows`` and ``lookup`` (see
    :func:`learning_frame`) ``<board>/<STEM>-learning.csv`` and its table in the Markdown;
    ``variants``, ``study`` and ``preset`` as :func:`ladder_markdown`; returns the Markdown."""
    board = Path(board)
    frame = ladder_frame(board, rungs)
    markdown = ladder_markdown(frame, seeds, variants, study, preset)
    learning = learning_frame(board, lookup_rows, lookup) if lookup_rows else pd.DataFrame()
    if len(learning):
        markdown += "\n" + learning_markdown(learning, rungs[0].name)
        atomic_write(board / f"{STEM}-learning.csv", lambda tmp: learning.to_csv(tmp, index=False))
    stem = board / f"{STEM}-ladder"
    atomic_write(stem.with_suffix(".md"), lambda tmp: tmp.write_text(markdown))
    atomic_write(stem.with_suffix(".csv"), lambda tmp: frame.to_csv(tmp, index=False))
    ladder_figure(frame, stem.with_suffix(".png"))
    return markdown
