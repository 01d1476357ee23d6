"""The CPU pose recipe, found by measurement: an ablation of ``resnet18-svd`` around its
preset, run as the ``recipe`` study (:mod:`rsobench.study.studies`).

Each row of :data:`ROWS` is a set of settings over the ``cpu`` preset of
``baselines/resnet18-svd.toml`` (the row ``preset`` is the preset itself); each is trained
once per seed on the train split of a recovery variant's output, selected on val and scored
on val and test (:func:`recipe_stage`). A row's runs and records live in their own folder
(``records/<row>/`` in the board, ``<row>/`` in the cache; a row that changes only the
epochs would otherwise share the preset's run): ablation rows never enter the main
leaderboard. :func:`write_recipe_table` writes
``<board>/<dataset_id>-<condition>-test-pose-recipe.{md,csv}`` from the board's records: per
row the settings that differ from the preset, epochs, samples seen, minutes of training per
model, and over the seeds the mean and std of the test mean angular error, the mean of the
medians and of the share within 30 degrees, the paired difference to the row it is compared
with, and ``nearest-train``'s figures on the same images as the reference line.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from ..bench.compare import error_matrix, paired_difference, shared_images
from ..bench.records import load_record
from ..files import atomic_write
from ..methods.store import method_label
from .engine import Sitting, Stage
from .stages import RECORDS, first_condition, record_files, recovery_label, split_size

# (row name, what it varies, settings over the cpu preset). Every row but ``preset`` and
# those whose settings name their ``epochs`` trains for ABLATION_EPOCHS (half the preset's
# budget, so that 3 seeds of every row fit in a few hours) and is compared with
# ``epochs-20``, the preset at that budget; the others with ``preset``. The paper's choices
# are rows even where they lose: Lookahead (k = 6, alpha = 0.5), a constant lr, the 384-96
# head, a 3-channel stem (ImageNet's).
ABLATION_EPOCHS = 20
EVALUATION_PARAMS = ("tta_shift_px",)     # settings of the method at test time, not of its training
ROWS = [
    ("preset", "the preset (50 epochs)", {}),
    ("epochs-20", "budget: 20 epochs (the reference of the 20-epoch rows)", {}),
    ("lookahead", "optimiser: Adam in Lookahead k=6, alpha=0.5 (the paper's)", {"lookahead_alpha": 0.5}),
    ("lr-constant", "lr schedule: constant (the paper's)", {"lr_schedule": "constant"}),
    ("lr-onecycle", "lr schedule: one-cycle", {"lr_schedule": "onecycle"}),
    ("lr-1e-3", "lr 1e-3", {"lr": 1e-3}),
    ("lr-1e-4", "lr 1e-4 (the paper's)", {"lr": 1e-4}),
    ("input-96", "resolution: the 96 px crop as cut", {"input_px": 0}),
    ("input-48", "resolution: the 96 px crop at 48 px", {"input_px": 48}),
    ("crop-128", "crop 128 px at 64 px", {"crop_px": 128}),
    ("stem-3", "3-channel stem (the image replicated)", {"channels": 3}),
    ("stretch-linear", "linear stretch", {"stretch": "linear"}),
    ("head-384-96", "head 512-384-96-9 (the paper's)", {"head": [384, 96]}),
    ("batch-16", "batch 16", {"batch_size": 16}),
    ("no-shift", "augmentation: none (no shift)", {"jitter_px": 0}),
    ("noise-2", "augmentation: shift and noise up to 2x", {"noise_jitter": 2.0}),
    ("scale-0.1", "augmentation: shift and scale +-10%", {"scale_jitter": 0.1}),
    ("rotation-6d", "rotation head: 6D (Gram-Schmidt)", {"rotation": "6d"}),
    ("rotation-quat", "rotation head: quaternion", {"rotation": "quat"}),
    ("rotation-euler", "rotation head: XYZ Euler angles (the paper's suspect)", {"rotation": "euler"}),
    ("no-tta", "prediction: the crop alone (the preset's runs)", {"tta_shift_px": 0}),
    ("tta-4", "prediction: the mean over the crop and its shifts by 4 px (the preset's runs)", {"tta_shift_px": 4}),
    ("preset-no-shift", "the preset (50 epochs) without the shift (no-shift at the full budget)",
     {"epochs": 50, "jitter_px": 0}),
]
DEFAULT_SEEDS = (0, 1, 2)
METHOD = "resnet18-svd"


def row_settings(name: str, params: dict) -> tuple[dict, int | None, int | None, dict]:
    """(params, epochs, batch_size, evaluation params) of a row for
    :func:`rsobench.learn.train.train` and :func:`rsobench.bench.evaluate.evaluate`."""
    params = dict(params)
    at_test = {k: params.pop(k) for k in EVALUATION_PARAMS if k in params}
    budget = None if name == "preset" or (at_test and not params) else ABLATION_EPOCHS
    return params, params.pop("epochs", budget), params.pop("batch_size", None), at_test


def compared_with(name: str, epochs: int) -> str | None:
    """The row that ``name`` is compared with: ``epochs-20`` for a row at the ablation
    budget, ``preset`` for one at another budget (``epochs-20`` itself included)."""
    if name == "preset":
        return None
    return "epochs-20" if epochs == ABLATION_EPOCHS and name != "epochs-20" else "preset"


def paired_to_reference(runs: pd.DataFrame) -> pd.DataFrame:
    """Per row, the paired difference of its test angular errors to those of the row it is
    compared with (:func:`compared_with`), on the same images with seeds pooled
    (:func:`rsobench.bench.compare.paired_difference`), read from each run's per-image table
    (the ``record``'s ``.parquet``); negative: the row's error is lower."""
    frames = {name: [pd.read_parquet(Path(record).with_suffix(".parquet")) for record in group.record]
              for name, group in runs.groupby("row")}
    verdicts = {"helps": "better", "hurts": "worse"}
    lines = []
    for name, group in runs.groupby("row"):
        reference = compared_with(name, int(group.epochs.iloc[0]))
        if reference not in frames:
            continue
        ids = shared_images(frames[name], frames[reference])
        difference = paired_difference(error_matrix(frames[name], ids), error_matrix(frames[reference], ids))
        lines.append({"row": name, "against": reference, "difference": difference.mean, "low": difference.low,
                      "high": difference.high, "verdict": verdicts.get(difference.verdict, difference.verdict)})
    return pd.DataFrame(lines, columns=["row", "against", "difference", "low", "high", "verdict"])


def recipe_table(runs: pd.DataFrame, reference: dict | None, paired: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per recipe row: the mean and std over seeds of the test mean angular error,
    the means over seeds of the median and accuracy, the budget, and (``paired``, from
    :func:`paired_to_reference`) the paired difference to the row it is compared with."""
    rows = []
    order = [name for name, _, _ in ROWS]
    described = {name: (what, params) for name, what, params in ROWS}
    for name, group in sorted(runs.groupby("row"), key=lambda item: order.index(item[0])):
        what, params = described[name]
        means = group["mean"].to_numpy()
        rows.append({"row": name, "varies": what, "settings": json.dumps(params, sort_keys=True) if params else "-",
                     "seeds": len(group), "epochs": int(group.epochs.iloc[0]),
                     "samples_seen": int(group.samples_seen.iloc[0]),
                     "train_minutes": float(group.train_minutes.mean()),
                     "mean": float(means.mean()), "mean_std": float(means.std(ddof=1)) if len(means) > 1 else np.nan,
                     "median": float(group["median"].mean()), "acc_30deg": float(group.acc_30deg.mean()),
                     "val_mean": float(group.val_mean.mean()) if "val_mean" in group else np.nan})
    table = pd.DataFrame(rows)
    if paired is not None:
        table = table.merge(paired, on="row", how="left")
    if reference is not None:
        table = pd.concat([table, pd.DataFrame([reference])], ignore_index=True)
    return table


def recipe_markdown(table: pd.DataFrame, title: str, preset: dict) -> str:
    head = ["Row", "Varies", "Settings over the preset", "Seeds", "Epochs", "Samples seen", "Train min/model",
            "Mean (rad), mean over seeds", "std over seeds", "Median (rad)", "<= 30 deg", "Val mean (rad)",
            "Against", "Paired difference (rad) [95%]", "Verdict"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in table.iterrows():
        std = "-" if pd.isna(r.mean_std) else f"{r.mean_std:.3f}"
        cells = [r.row, r.varies, r.settings, "-" if pd.isna(r.seeds) else f"{int(r.seeds)}",
                 "-" if pd.isna(r.epochs) else f"{int(r.epochs)}",
                 "-" if pd.isna(r.samples_seen) else f"{int(r.samples_seen):,}",
                 "-" if pd.isna(r.train_minutes) else f"{r.train_minutes:.1f}", f"{r['mean']:.3f}", std,
                 f"{r['median']:.3f}", f"{100 * r.acc_30deg:.0f}%",
                 "-" if pd.isna(r.get("val_mean", np.nan)) else f"{r.val_mean:.3f}"]
        paired = not pd.isna(r.get("difference", np.nan))
        cells += [r.against, f"{r.difference:+.3f} [{r.low:+.3f}, {r.high:+.3f}]", r.verdict] if paired else ["-"] * 3
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"The preset: {json.dumps(preset, sort_keys=True)}. Each row trains a ResNet18 from random "
              f"initialisation on 2 CPU cores for the epochs of its column; a row at {ABLATION_EPOCHS} epochs "
              "is compared with epochs-20 (the preset at that budget), the others with the preset: the paired "
              "difference is to that row on the same test images, seeds pooled, with a bootstrap interval over "
              "images and seeds. Minutes include the val pass after each epoch and depend on the load of "
              "the machine."]
    return "\n".join(lines) + "\n"


def recipe_stage(spec, row: str, row_params: dict, seed: int, recovery: str = "none",
                 condition: str | None = None) -> Stage:
    """Train (or resume) one row and seed in the cache on ``condition`` (default: the
    spec's first), score it on val and test, and keep both records under ``records/<row>/``
    in the board. A row that changes only how the method predicts scores the preset's runs
    (trained again where the cache lost them)."""
    from ..bench.evaluate import evaluate
    from ..learn.train import changed_settings, train, train_settings

    params, epochs, batch_size, at_test = row_settings(row, row_params)
    settings = train_settings(METHOD, params, epochs, batch_size, seed)
    trained_as = "preset" if at_test and not params else row
    condition = condition or first_condition(spec)
    label = method_label(METHOD, {"preset": settings.preset, **changed_settings(METHOD, asdict(settings)), **at_test})
    outputs = tuple(f for split in ("val", "test") for f in record_files(
        spec, condition, "pose", label, recovery_label(recovery), split, folder=row))

    def run(sitting: Sitting) -> None:
        folder = sitting.dataset(spec)
        result = train(METHOD, folder, condition, params=params, epochs=epochs, batch_size=batch_size, seed=seed,
                       recovery=recovery, out=sitting.checkpoints / trained_as,
                       results=sitting.results / trained_as, device=sitting.device, progress=sitting.progress)
        sitting.note_training(result)
        for split in ("val", "test"):
            scored = evaluate(METHOD, folder, split=split, condition=condition, recovery=recovery,
                              out=sitting.results / row,
                              params={"checkpoint": str(result.best), **at_test}, progress=sitting.progress)
            sitting.publish_record(scored, row)

    expect = {"spec_sha256": spec.sha256(), "method": METHOD, "preset": settings.preset}
    return Stage(f"train/{spec.dataset_id}/{condition}/recipe/{row}/seed{seed}", "train",
                 f"recipe row {row}, seed {seed} ({settings.epochs} epochs)", outputs, run,
                 settings.epochs * split_size(spec, "train"), "samples", f"train:{METHOD}",
                 {o: expect for o in outputs}, needed_by=())


def recipe_runs(board: Path, spec, rows: list[str], seeds: tuple[int, ...]) -> pd.DataFrame:
    """One line per (row, seed) whose test record is in the board: its budget and scores."""
    condition = first_condition(spec)
    lines = []
    for row in rows:
        for path in sorted((board / RECORDS / row / spec.dataset_id / condition / "test" / "pose" / "none")
                           .glob("*.json")):
            record = load_record(path)
            training = record["checkpoint"]
            if training["settings"]["seed"] not in seeds:
                continue
            val = load_record(Path(str(path).replace("/test/pose/", "/val/pose/")))
            error, budget = record["metrics"]["angular_error"], training["budget"]
            lines.append({"row": row, "seed": training["settings"]["seed"], "label": record["method"]["label"],
                          "epochs": budget["epochs"], "best_epoch": training["best_epoch"],
                          "samples_seen": budget["samples_seen"], "train_minutes": budget["train_seconds"] / 60,
                          "mean": error["mean"], "median": error["median"], "acc_30deg": error["acc_30deg"],
                          "val_mean": val["metrics"]["angular_error"]["mean"], "record": str(path)})
    return pd.DataFrame(lines)


def write_recipe_table(board: Path, spec, rows: list[str], seeds: tuple[int, ...], nearest: str) -> str:
    """``<board>/<dataset_id>-<condition>-test-pose-recipe.{md,csv}`` from the board's
    records (``nearest``: the board path of ``nearest-train``'s record on the same input; its
    line is left out while that record is not in the board)."""
    from ..learn.train import train_settings

    condition = first_condition(spec)
    runs = recipe_runs(board, spec, rows, seeds)
    reference = None
    if (board / nearest).is_file():
        error = load_record(board / nearest)["metrics"]["angular_error"]
        reference = {"row": "nearest-train", "varies": "template matching (no learning)", "settings": "-",
                     "mean": error["mean"], "median": error["median"], "acc_30deg": error["acc_30deg"]}
    table = recipe_table(runs, reference, paired_to_reference(runs))
    stem = board / f"{spec.dataset_id}-{condition}-test-pose-recipe"
    preset = {k: v for k, v in asdict(train_settings(METHOD)).items() if k not in ("preset", "seed", "weights_file")}
    markdown = recipe_markdown(table, f"Pose recipe: {METHOD} on {spec.dataset_id} ({condition}, test), after none",
                               preset)
    atomic_write(stem.with_name(stem.name + ".md"), lambda tmp: tmp.write_text(markdown))
    atomic_write(stem.with_name(stem.name + ".csv"), lambda tmp: table.to_csv(tmp, index=False))
    return markdown
