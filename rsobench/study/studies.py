"""The shipped studies, each declared here with every stage it runs.

- ``tiny``: a stage of each kind on ``iss-tiny`` in a couple of minutes (the tests' study);
- ``leaderboard``: the committed main leaderboard on the ladder's nominal rung,
  ``iss-ladder-1.0.0`` under ``r0-105mm`` (``make leaderboard``): the classical recovery
  rows, ``unet`` and ``gk-unet`` (seed 0), the pose preset (a budget of 40,000 samples) on
  every recovery variant and on the clean oracle with 3 seeds, ``nearest-train`` on each,
  ``random``, the tables. Stages the ladder has run are copied from its board
  (:attr:`~rsobench.study.engine.Study.borrows`), not trained twice;
- ``small``: the same rows on ``iss-small-1.0.0`` (800 / 100 / 100 images), the main
  leaderboard before the ladder, kept in ``leaderboard/iss-small/``;
- ``demo``: the small leaderboard's stages on a demo budget (1 U-Net epoch, 3 pose epochs,
  seed 0; ``make demo``), in a board that is never committed;
- ``transfer``: methods learnt on the station's nominal condition scored on every (object,
  pass, condition) column, with in-domain references (``make transfer``);
- ``ladder``: the severity ladder (:mod:`rsobench.study.ladder`): headroom for pose on rungs
  of seeing and range, then recovery's share of it where there is some;
- ``ladder-truth``: the ladder's headroom screen and recovery rows on the renders without
  their Monte Carlo noise (``iss-ladder-1.1.0``; :mod:`rsobench.study.truth`), each paired
  against the same row of the ladder's board;
- ``recipe``: the pose recipe's ablation on ``iss-small-1.0.0`` (:mod:`rsobench.study.recipe`),
  every row with 3 seeds;
- ``ladder-recipe``: rows of the pose recipe toward a preset that has learned
  (:mod:`rsobench.study.converge`), 3 seeds, on the ladder's nominal rung and its 10 deg
  pass (``iss-ladder-1.1.0``, ``iss-ladder-low-1.1.0``), each against the lookup;
- ``ladder-learned``: the ladder again on the 1.1.0 renders with ``ladder-recipe``'s row
  :data:`~rsobench.study.learned.LEARNED_ROW` as the pose preset (:mod:`rsobench.study.learned`),
  its recovery rows and U-Nets borrowed from ``ladder-truth``, and the answer side by side
  with the still-learning preset's.

Run one with ``rsobench study run NAME`` (:mod:`rsobench.study.engine`).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SpecError
from .engine import Sitting, Stage, Study
from .ladder import LADDER_SPECS, NOMINAL, POSE_SAMPLES, RUNGS, ladder_stages
from .protocols import CLASSICAL, POSE_INPUTS, UNETS
from .converge import ROWS as CONVERGE_ROWS, TARGETS, converge_stages
from .learned import LEARNED_ROW, STILL_LEARNING_BOARDS, learned_stages
from .recipe import ROWS, recipe_stage, write_recipe_table
from .truth import REFERENCE_BOARD, TRUTH_SPECS, truth_stages
from .stages import (board_tables, control_stage, dataset_stage, pose_stage, record_inputs, report_stage,
                     restore_stage, table_stage, unet_checkpoint, unet_score_stage, unet_stage, unet_train_stage)

LEADERBOARD_SPEC = LADDER_SPECS[0]    # the ladder's nominal rung: iss-ladder-1.0.0 under its first condition
SMALL_SPEC = "iss-small-1.0.0"        # the demo's dataset, and the recipe's
# the transfer table: the station (every condition of iss-small 1.1.0 and the high pass) and
# the rocket body; methods learnt on the station's nominal condition (pose: on each object's)
STATION, HIGH_PASS, ROCKET_BODY = "iss-small", "iss-small-high", "sl16-small"
REFERENCE_CONDITION = "nominal"
IN_DOMAIN = (("iss-small", "poor-seeing"), ("iss-small", "twilight"))    # columns whose U-Nets are retrained there
DEMO_BUDGET = {"unet": 1, "pose": 3}        # epochs: the demo budget (the pose table's Epochs column shows it)


def _spec(name: str):
    from ..dataset.spec import find_spec, load_spec

    return load_spec(find_spec(name))


def leaderboard_stages(spec, seeds: tuple[int, ...], unet_epochs: int | None = None,
                       pose_epochs: int | None = None, variants: tuple[str, ...] = POSE_INPUTS,
                       classical: tuple[str, ...] = CLASSICAL, pose_samples: int | None = None) -> list[Stage]:
    """Every row of a dataset's leaderboard (under its first condition): ``classical``
    recovery rows; ``unet`` and ``gk-unet`` trained (seed 0) and scored; for each pose input
    of ``variants`` the pose recipe trained (``pose_epochs``, or a budget of
    ``pose_samples``; else the preset's epochs) and scored per seed, and ``nearest-train``;
    ``random``; the tables and the study's report."""
    rows: list[Stage] = [restore_stage(spec, method) for method in classical]
    checkpoints = {m: unet_checkpoint(spec, m, 0, unet_epochs, spec.conditions[0].name) for m in UNETS}
    users: dict[str, list[str]] = {m: [] for m in UNETS}      # the stages that restore with each U-Net

    def add(stage: Stage, unet: str | None = None) -> None:
        rows.append(stage)
        if unet:
            users[unet].append(stage.key)

    for method in UNETS:
        add(unet_score_stage(spec, method, checkpoints[method]), method)
    for variant in variants:
        unet = variant if variant in checkpoints else None
        params = {"checkpoint": checkpoints[variant]} if unet else {}
        for seed in seeds:
            add(pose_stage(spec, variant, params, seed, pose_epochs, samples=pose_samples), unet)
        add(control_stage(spec, "nearest-train", variant, params), unet)
    add(control_stage(spec, "random"))
    trains = [unet_train_stage(spec, m, 0, unet_epochs, needed_by=tuple(users[m])) for m in UNETS]
    inputs = record_inputs(rows)
    stages = [dataset_stage(spec, needed_by=tuple(s.key for s in trains + rows)), *trains, *rows]
    return stages + [table_stage([spec], inputs, board_tables(spec)),
                     report_stage(inputs, lambda sitting: f"rsobench study run {sitting.study.name}")]


def transfer_stages(seeds: tuple[int, ...], in_domain: tuple = IN_DOMAIN) -> list[Stage]:
    """The transfer table: the classical recovery rows on every column (each with its own
    ePSF); ``unet`` and ``gk-unet`` trained on the station's nominal condition and scored on
    every column; ``resnet18-svd`` trained on each object's nominal condition and scored on
    that object's columns (a pose means something only for the object it was learnt on),
    with ``nearest-train`` fitted in each column; ``unet`` and ``gk-unet`` retrained in the
    ``in_domain`` columns (each column's in-domain reference); the tables."""
    specs = {name: _spec(name) for name in (STATION, HIGH_PASS, ROCKET_BODY)}
    station = [(specs[n], c.name) for n in (STATION, HIGH_PASS) for c in specs[n].conditions]
    body = [(specs[ROCKET_BODY], c.name) for c in specs[ROCKET_BODY].conditions]
    home, rows = specs[STATION], []
    for target, condition in station + body:
        rows += [restore_stage(target, method, condition=condition) for method in CLASSICAL]
    for method in UNETS:
        rows += [unet_stage(home, method, seed, tuple(station + body), condition=REFERENCE_CONDITION)
                 for seed in seeds]
    for columns in (station, body):
        spec = columns[0][0]
        others = tuple(c for c in columns if c != (spec, REFERENCE_CONDITION))
        rows += [pose_stage(spec, "none", {}, seed, None, REFERENCE_CONDITION, score_on=others) for seed in seeds]
        rows += [control_stage(t, "nearest-train", condition=c) for t, c in columns]
    for name, condition in in_domain:
        rows += [unet_stage(specs[name], method, seed, ((specs[name], condition),), condition=condition)
                 for method in UNETS for seed in seeds]
    inputs = record_inputs(rows)
    users = tuple(s.key for s in rows)
    reference = f"{home.dataset_id}-{REFERENCE_CONDITION}-test"
    tables = (f"{reference}-transfer.md", f"{reference}-transfer-paired.md", f"{reference}-recovery.md")
    return ([dataset_stage(spec, needed_by=users) for spec in specs.values()] + rows
            + [table_stage(list(specs.values()), inputs, tables, transfer=True),
               report_stage(inputs, lambda sitting: f"rsobench study run {sitting.study.name}")])


def recipe_stages(seeds: tuple[int, ...], rows=ROWS, spec_name: str = SMALL_SPEC) -> list[Stage]:
    """Every row of the pose recipe (``rows``: name, what it varies, settings) per seed,
    ``nearest-train`` on the same input (the reference line), the recipe table and the
    report."""
    spec = _spec(spec_name)
    runs = [recipe_stage(spec, name, params, seed) for name, _, params in rows for seed in seeds]
    nearest = control_stage(spec, "nearest-train")
    inputs = record_inputs(runs + [nearest])
    names = [name for name, _, _ in rows]
    stem = f"{spec.dataset_id}-{spec.conditions[0].name}-test-pose-recipe"

    def table(sitting: Sitting) -> None:
        sitting.echo(write_recipe_table(sitting.board, spec, names, sitting.seeds, nearest.outputs[0]))

    return [dataset_stage(spec, needed_by=tuple(s.key for s in runs + [nearest])), *runs, nearest,
            Stage("table/recipe", "table", f"the recipe table of {spec.dataset_id}", (f"{stem}.md", f"{stem}.csv"),
                  table, inputs=inputs),
            report_stage(inputs, lambda sitting: f"rsobench study run {sitting.study.name}")]


def _tiny(sitting: Sitting) -> list[Stage]:
    spec = _spec("iss-tiny")
    return leaderboard_stages(spec, sitting.seeds, unet_epochs=1, pose_epochs=1, variants=("none", "unet"),
                              classical=("none", "gk-tikhonov"))


def _leaderboard(sitting: Sitting) -> list[Stage]:
    return leaderboard_stages(_spec(LEADERBOARD_SPEC), sitting.seeds, pose_samples=POSE_SAMPLES)


def _small(sitting: Sitting) -> list[Stage]:
    return leaderboard_stages(_spec(SMALL_SPEC), sitting.seeds)


def _demo(sitting: Sitting) -> list[Stage]:
    return leaderboard_stages(_spec(SMALL_SPEC), sitting.seeds, DEMO_BUDGET["unet"], DEMO_BUDGET["pose"])


def _transfer(sitting: Sitting) -> list[Stage]:
    return transfer_stages(sitting.seeds)


def _ladder(sitting: Sitting) -> list[Stage]:
    return ladder_stages(sitting, {spec.name: spec for spec in map(_spec, LADDER_SPECS)})


def _truth(sitting: Sitting) -> list[Stage]:
    return truth_stages(sitting, {spec.name: spec for spec in map(_spec, TRUTH_SPECS)},
                        {spec.name: spec for spec in map(_spec, LADDER_SPECS)}, Path(REFERENCE_BOARD))


def _recipe(sitting: Sitting) -> list[Stage]:
    return recipe_stages(sitting.seeds)


def _converge(sitting: Sitting) -> list[Stage]:
    return converge_stages(sitting, {spec.name: spec for spec in map(_spec, TRUTH_SPECS)})


def _learned(sitting: Sitting) -> list[Stage]:
    return learned_stages(sitting, {spec.name: spec for spec in map(_spec, TRUTH_SPECS)},
                          {spec.name: spec for spec in map(_spec, LADDER_SPECS)})


STUDIES = {
    "tiny": Study("tiny", "a stage of each kind on iss-tiny (32 frames): two recovery rows, a U-Net, the pose "
                          "recipe on none and on the U-Net's output with nearest-train, random, the tables "
                          "(1 epoch each; a couple of minutes)", "leaderboard/tiny", (0,), _tiny),
    "leaderboard": Study("leaderboard", f"the main leaderboard on {LEADERBOARD_SPEC}/{NOMINAL[1]} (the "
                                        "ladder's nominal rung; 4,000 / 500 / 1,000 images): the classical recovery "
                                        "rows, unet and gk-unet (seed 0), resnet18-svd on every recovery variant and "
                                        f"the clean oracle (3 seeds, {POSE_SAMPLES:,} samples each), nearest-train on "
                                        "each, random; what the ladder ran is copied from its board", "leaderboard",
                         (0, 1, 2), _leaderboard, borrows=("leaderboard/ladder",)),
    "small": Study("small", f"the leaderboard's rows on {SMALL_SPEC} (800 / 100 / 100 images; the main "
                            "leaderboard before the ladder) at the presets' budgets, 3 seeds", "leaderboard/iss-small",
                   (0, 1, 2), _small),
    "demo": Study("demo", f"the small leaderboard's stages on {SMALL_SPEC} at a demo budget (U-Nets "
                          f"{DEMO_BUDGET['unet']} epoch, resnet18-svd {DEMO_BUDGET['pose']} epochs, seed 0)",
                  "leaderboard/demo", (0,), _demo),
    "transfer": Study("transfer", "methods learnt on iss-small-1.1.0/nominal scored on every condition of the "
                                  "station, the high pass and the SL-16 rocket body, with in-domain U-Nets "
                                  "retrained in the poor-seeing and twilight columns (3 seeds)", "leaderboard/transfer",
                      (0, 1, 2), _transfer),
    "ladder": Study("ladder", f"the severity ladder: {len(RUNGS)} rungs of seeing and range on "
                              f"{' and '.join(LADDER_SPECS)} (5,500 rotations each, 1,000 test); the pose preset on "
                              "none and clean (3 seeds) first, then every recovery row, then the pose preset on each "
                              "recovery variant where clean is measurably better than none, then two recipe rows "
                              "against the lookup on the nominal rung", "leaderboard/ladder",
                    (0, 1, 2), _ladder, borrows=("leaderboard",)),
    "ladder-truth": Study("ladder-truth", f"the ladder's headroom screen (the pose preset on none and clean, 3 "
                                          f"seeds, nearest-train on both) and every recovery row on "
                                          f"{' and '.join(TRUTH_SPECS)} (the renders sampled where their noise "
                                          f"is), each paired against the same row of {REFERENCE_BOARD}/ (1.0.0, 64 "
                                          "spp) on the same test rotations; the board keeps their renders "
                                          "(renders/)", "leaderboard/ladder-truth", (0, 1, 2),
                          _truth, render_archives=True),
    "recipe": Study("recipe", f"the pose recipe: resnet18-svd's cpu preset and {len(ROWS) - 1} rows that each change "
                              f"it, on {SMALL_SPEC} none, 3 seeds, scored on val and test", "leaderboard/recipe",
                    (0, 1, 2), _recipe),
    "ladder-recipe": Study("ladder-recipe", f"toward a pose preset that has learned: {len(CONVERGE_ROWS)} rows of "
                                            "resnet18-svd's recipe (budgets, a crop that follows the object's span) "
                                            f"on {' and '.join(f'{n}/{c}' for n, c in TARGETS)} of "
                                            f"{' and '.join(TRUTH_SPECS)}, none, 3 seeds, each against nearest-train "
                                            "on the mean and the median", "leaderboard/ladder-recipe", (0, 1, 2),
                           _converge, borrows=("leaderboard/ladder-truth",), render_archives=True),
    "ladder-learned": Study("ladder-learned", f"the ladder again with a pose preset that has learned (ladder-recipe's "
                                              f"row {LEARNED_ROW}) on {' and '.join(TRUTH_SPECS)}: the headroom "
                                              "screen (3 seeds) on every rung, then each recovery variant's pose "
                                              "models where the headroom is measurable; recovery rows and U-Nets "
                                              "borrowed from ladder-truth; the answer side by side with the "
                                              "still-learning preset's", "leaderboard/ladder-learned", (0, 1, 2),
                            _learned, borrows=("leaderboard/ladder-recipe", *STILL_LEARNING_BOARDS),
                            render_archives=True),
}


def get_study(name: str) -> Study:
    """The shipped study of that name (SpecError naming the allowed ones)."""
    if name not in STUDIES:
        raise SpecError("study", name, f"one of {', '.join(STUDIES)}")
    return STUDIES[name]
