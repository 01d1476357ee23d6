"""The ladder again with a pose preset that has learned (``rsobench study run ladder-learned``).

The ladder's answer to "when does recovery help pose?" (:mod:`rsobench.study.ladder`) was
measured with a preset still learning: at its 40,000 samples it loses to the template
lookup of its own training split on every rung. This study runs the same plan
(:func:`rsobench.study.ladder.ladder_plan`) on the 1.1.0 renders with the recipe row
:data:`LEARNED_ROW` of ``ladder-recipe`` (:data:`rsobench.study.converge.ROWS`) as the
pose preset: the headroom screen (the preset on none and clean, 3 seeds, every rung) first,
then, on each rung where the headroom is measurable, the preset on each recovery variant
(``gk-tikhonov``, ``unet``, ``gk-unet``), 3 seeds. Everything else is borrowed: the
datasets' renders (ladder-truth's render archives), the recovery rows, the rungs' U-Nets
and ``nearest-train`` from ``ladder-truth``; the preset's runs on the two targets of
``ladder-recipe`` from that board (the same stages).

Its tables: the ladder table of the learned preset (``iss-ladder-test-ladder.*``, with
learning against lookup on every rung), and the answer side by side with the still-learning
preset (:mod:`rsobench.study.sidebyside`, ``iss-ladder-test-side-by-side.{md,csv,png}``):
its headroom on the same 1.1.0 renders (``ladder-truth``) and its variants on 1.0.0
(``ladder``, the only renders on which the still-learning preset's variants were run).
"""

from __future__ import annotations

from pathlib import Path

from .converge import ROWS, Row
from .engine import Sitting, Stage
from .ladder import POSE_METHOD, POSE_SAMPLES, RUNGS, STEM, ladder_plan, write_ladder_tables
from .sidebyside import Preset, write_side_by_side
from .stages import report_stage

# the recipe row the ladder runs with: the one of ladder-recipe's rows that fits 20 minutes a
# model on a typical 2-core machine (docs/results.md says what it measured against the lookup)
LEARNED_ROW = "span-tight-3x"
STILL_LEARNING_BOARDS = ("leaderboard/ladder-truth", "leaderboard/ladder")   # 1.1.0 screen; 1.0.0 variants
SIDE_STEM = f"{STEM}-side-by-side"


def learned_row(name: str = LEARNED_ROW) -> Row:
    """The recipe row of :data:`rsobench.study.converge.ROWS` called ``name``."""
    return next(row for row in ROWS if row.name == name)


def preset_text(row: Row) -> str:
    """What the learned preset is, in a table's words."""
    changed = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in sorted(row.params.items()))
    return f"`{POSE_METHOD}` recipe row `{row.name}`: {row.samples:,} training samples" + (f", {changed}" if changed
                                                                                           else "")


def _board(sitting: Sitting, relative: str) -> Path:
    """A borrowed board by its path as the study names it (``leaderboard/...``)."""
    return next((b for b in sitting.borrows if b.as_posix().endswith(relative)), Path(relative))


def learned_stages(sitting: Sitting, specs: dict, old_specs: dict, row: Row | None = None, rungs=RUNGS) -> list[Stage]:
    """The ladder's plan with ``row`` (default :data:`LEARNED_ROW`) as the pose preset on
    ``specs`` (by dataset name, 1.1.0), then the ladder table, the side-by-side table with
    the still-learning preset (its 1.1.0 screen on ``ladder-truth``'s board, its variants on
    ``old_specs`` in ``ladder``'s) and the report."""
    row = row or learned_row()
    plan = ladder_plan(sitting, specs, rungs, pose_samples=row.samples, lookup=False, pose_params=row.params)
    nominal = plan.rungs[0]
    outputs = (*(f"{STEM}-ladder.{ext}" for ext in ("md", "csv", "png")),
               *(f"{SIDE_STEM}.{ext}" for ext in ("md", "csv", "png")))

    def tables(sitting: Sitting) -> None:
        truth_board, ladder_board = (_board(sitting, b) for b in STILL_LEARNING_BOARDS)
        # the records the other boards' plans declare (a plan reads its board only for its gates)
        screen = ladder_plan(Sitting(sitting.study, truth_board, sitting.cache, sitting.seeds),
                             specs, rungs, gated=False, lookup=False).rungs
        variants = ladder_plan(Sitting(sitting.study, ladder_board, sitting.cache, sitting.seeds),
                               old_specs, rungs, lookup=False).rungs
        text = write_ladder_tables(sitting.board, plan.rungs, sitting.seeds, {"preset": nominal.pose.get("none", [])},
                                   nominal.nearest.get("none"), study=sitting.study.name, preset=preset_text(row))
        side = write_side_by_side(sitting.board / SIDE_STEM, [
            Preset("still-learning", truth_board, tuple(screen),
                   f"`{POSE_METHOD}` at {POSE_SAMPLES:,} training samples, the ladder's preset (headroom on the 1.1.0 "
                   "renders: `leaderboard/ladder-truth`; its variants were run on the 1.0.0 renders alone: "
                   "`leaderboard/ladder`)", ladder_board, tuple(variants)),
            Preset("learned", sitting.board, tuple(plan.rungs), preset_text(row))])
        sitting.echo(text + "\n" + side)

    stage = Stage("table/learned", "table", "the ladder table of the learned preset, the side-by-side table and "
                  "figure", outputs, tables, inputs=plan.inputs)
    return plan.stages + [stage, report_stage(plan.inputs, lambda s: f"rsobench study run {s.study.name}")]
