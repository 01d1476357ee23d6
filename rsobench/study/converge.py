"""Toward a pose preset that has learned: recipe rows of ``resnet18-svd`` on two ladder rungs.

The ladder's pose preset (a budget of :data:`~rsobench.study.ladder.POSE_SAMPLES` samples)
loses to the template lookup of its own training split on every rung, and sits near chance
on the 10 deg pass, where the ~35 px object fills a third of its fixed 96 px crop. The study
(``rsobench study run ladder-recipe``) trains rows of the recipe (:data:`ROWS`: settings
over the ``cpu`` preset and a budget of training samples) with 3 seeds on each of
:data:`TARGETS` (the nominal rung, and the 10 deg pass at ~8 FWHMs of seeing across the
object), on ``none`` (the degraded images), each scored on val and test as a row of the
pose recipe (:func:`rsobench.study.recipe.recipe_stage`, records under ``records/<row>/``);
the ``preset`` row is the ladder's screen (the same stages as ``ladder-truth``'s, copied
from its board). Per target a table (:func:`write_converge_tables`) puts each row against
``nearest-train`` on the same test images, on the mean and on the median, and against the
preset, with its minutes of training a model: the rows a converged preset is chosen from.

Outputs (``leaderboard/ladder-recipe/``): ``<dataset_id>-<condition>-test-converge.{md,csv}``
and ``...-converge-against.csv`` (each row against the row it varies) per target, ``STUDY.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..bench.compare import error_matrix, median_difference, paired_difference, shared_images
from ..files import atomic_write
from .engine import Sitting, Stage
from .headroom import load_errors
from .ladder import POSE_SAMPLES, learning_frame, learning_markdown
from .recipe import recipe_stage
from .stages import budget_epochs, control_stage, dataset_stage, pose_stage, record_inputs, report_stage, split_size

# (dataset name, condition): the ladder's nominal rung (~62 px, 24 FWHMs across), and the
# 10 deg pass under the same night (~35 px, ~8 FWHMs across), where the preset is near chance
TARGETS = (("iss-ladder", "r0-105mm"), ("iss-ladder-low", "r0-105mm"))
# the object's span the `span` rows resample every image to: the nominal rung's (62.2 px), so
# that there the crop is the preset's to 0.3% and on the 10 deg pass the object fills it alike
SPAN_PX = 62.0


@dataclass(frozen=True)
class Row:
    """A recipe row: its name, what it changes, its settings over the ``cpu`` preset, its
    budget of training samples, the row it varies (``against``: the paired comparison that
    says what its change is worth) and the targets (dataset names) it runs on. A ``ladder``
    row is trained by the ladder's own pose stage (:func:`rsobench.study.stages.pose_stage`,
    scored on test), so that a ladder run with it as its preset (``ladder-learned``) copies
    these runs instead of training them again; the others are rows of the pose recipe
    (:func:`rsobench.study.recipe.recipe_stage`, scored on val and test)."""

    name: str
    changes: str
    params: dict
    samples: int
    against: str | None
    datasets: tuple[str, ...] = tuple(name for name, _ in TARGETS)
    ladder: bool = False


ROWS = (
    Row("preset", f"the ladder's preset ({POSE_SAMPLES:,} samples: the still-learning model)", {}, POSE_SAMPLES,
        None),
    Row("budget-5x", "the preset at 5x its budget", {}, 5 * POSE_SAMPLES, "preset"),
    # on the nominal rung the span's crop is the preset's (96 px to 0.3%): the row runs on the 10 deg pass
    Row("span-5x", f"5x, the crop following the object's span ({SPAN_PX:g} px, from its range)",
        {"object_px": SPAN_PX}, 5 * POSE_SAMPLES, "budget-5x", ("iss-ladder-low",)),
    Row("span-tight-5x", "5x, the span's crop at 80 px (1.3 spans, not 1.55) at 64 px",
        {"object_px": SPAN_PX, "crop_px": 80}, 5 * POSE_SAMPLES, "budget-5x"),
    # 5x is ~14 min a model at the 245 samples/s of a fast 2-core machine but ~33 min at the
    # ~100 of a typical one; 3x fits the 20 minutes a model there
    Row("span-tight-3x", "span-tight at 3x the budget (~20 min a model at ~100 samples/s)",
        {"object_px": SPAN_PX, "crop_px": 80}, 3 * POSE_SAMPLES, "span-tight-5x", ladder=True),
)


def _stem(spec, condition: str) -> str:
    return f"{spec.dataset_id}-{condition}-test-converge"


def converge_stages(sitting: Sitting, specs: dict, rows=ROWS, targets=TARGETS) -> list[Stage]:
    """Per target (``specs`` by dataset name): its dataset, ``nearest-train`` on none, then
    every row with every seed (a row's seeds together, so that a row's comparison is
    complete before the next row starts); then the tables (in ``targets`` order) and the
    report. The targets' stages run last target first: the 10 deg pass's dataset is the one
    ``ladder-truth`` renders last (its renders archived there), and the nominal rung's rows
    added since its first sitting need the peak's render again; a sitting that cannot render
    one target's dataset works on the other's."""
    stages, runs, tests, nearest = [], [], {}, {}
    for name, condition in reversed(targets):
        spec = specs[name]
        control = control_stage(spec, "nearest-train", "none", condition=condition)
        target = [control]
        nearest[name] = next(o for o in control.outputs if o.endswith(".json"))
        for row in rows:
            if name not in row.datasets:
                continue
            for seed in sitting.seeds:
                if row.name == "preset" or row.ladder:      # the ladder's own stage (the preset's: ladder-truth's)
                    stage = pose_stage(spec, "none", {}, seed, None, condition, params=row.params or None,
                                       samples=row.samples)
                else:
                    epochs = budget_epochs(row.samples, split_size(spec, "train"))
                    stage = recipe_stage(spec, row.name, {**row.params, "epochs": epochs}, seed,
                                         condition=condition)
                target.append(stage)
                tests.setdefault(name, {}).setdefault(row.name, []).append(
                    next(o for o in stage.outputs if "/test/" in o and o.endswith(".json")))
        stages += [dataset_stage(spec, needed_by=tuple(s.key for s in target)), *target]
        runs += target
    inputs = record_inputs(runs)
    outputs = tuple(f"{_stem(specs[n], c)}{ext}" for n, c in targets for ext in (".md", ".csv", "-against.csv"))

    def tables(sitting: Sitting) -> None:
        for name, condition in targets:
            sitting.echo(write_converge_tables(sitting.board, specs[name], condition, tests.get(name, {}),
                                               nearest[name], rows))

    table = Stage("table/converge", "table", "the recipe table of each target", outputs, tables, inputs=inputs)
    return [*stages, table, report_stage(inputs, lambda s: f"rsobench study run {s.study.name}")]


def against_frame(board: Path, tests: dict[str, list[str]], rows=ROWS) -> pd.DataFrame:
    """Per row whose records and whose ``against`` row's are in the board: the paired
    difference of its test angular errors to that row's, on the mean and on the median (the
    same images, seeds pooled; 95% bootstrap intervals over images and seeds)."""
    lines = []
    for row in rows:
        if row.against is None:
            continue
        mine, theirs = (load_errors(board, tests.get(name, []), every=False) for name in (row.name, row.against))
        if not mine or not theirs:
            continue
        ids = shared_images(mine, theirs)
        line = {"row": row.name, "against": row.against, "seeds": len(mine), "against_seeds": len(theirs)}
        for statistic, compare in (("mean", paired_difference), ("median", median_difference)):
            d = compare(error_matrix(mine, ids), error_matrix(theirs, ids))
            line.update({statistic: d.mean, f"{statistic}_low": d.low, f"{statistic}_high": d.high,
                         f"{statistic}_verdict": {"helps": "better", "hurts": "worse"}.get(d.verdict, d.verdict)})
        lines.append(line)
    return pd.DataFrame(lines)


def against_markdown(frame: pd.DataFrame) -> str:
    lines = ["", "Each row against the row it varies, paired on the same test images (seeds pooled; 95% intervals; "
             "negative: the row's error is lower).", "",
             "| Row | Against | Seeds | Row - against (mean) | Row - against (median) |", "|---|---|---:|---|---|"]
    for _, r in frame.iterrows():
        cells = [f"{r[s]:+.3f} [{r[s + '_low']:+.3f}, {r[s + '_high']:+.3f}] {r[s + '_verdict']}"
                 for s in ("mean", "median")]
        lines.append(f"| {r.row} | {r.against} | {int(r.seeds)} against {int(r.against_seeds)} | {cells[0]} | "
                     f"{cells[1]} |")
    return "\n".join(lines) + "\n"


def write_converge_tables(board: Path, spec, condition: str, tests: dict[str, list[str]], nearest: str,
                          rows=ROWS) -> str:
    """``<board>/<dataset_id>-<condition>-test-converge.{md,csv}``: each row of ``tests``
    (row name to its test records) against ``nearest-train`` (``nearest``) and the preset
    (:func:`rsobench.study.ladder.learning_frame`), then against the row it varies
    (:func:`against_frame`, ``...-converge-against.csv``); the Markdown, or a line saying
    what is missing while nothing can be compared yet."""
    frame = learning_frame(board, tests, nearest, {row.name: row.changes for row in rows})
    against = against_frame(board, tests, rows)
    stem = board / _stem(spec, condition)
    if frame.empty:
        text = f"### {spec.dataset_id}/{condition}: no records of nearest-train and a row yet\n"
    else:
        text = learning_markdown(frame, f"{spec.dataset_id}/{condition}")
        text += against_markdown(against) if len(against) else ""
    atomic_write(stem.with_name(stem.name + ".md"), lambda tmp: tmp.write_text(text))
    atomic_write(stem.with_name(stem.name + ".csv"), lambda tmp: frame.to_csv(tmp, index=False))
    atomic_write(stem.with_name(stem.name + "-against.csv"), lambda tmp: against.to_csv(tmp, index=False))
    return text
