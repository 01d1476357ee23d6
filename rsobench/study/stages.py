"""The stages studies are made of: a dataset, a recovery row, a U-Net, a pose model, a
control, the tables and the study's report (:class:`rsobench.study.engine.Stage`).

Each builder knows, before anything runs, which files its stage leaves in the board: a
record's place follows from the dataset, condition, split, method label and recovery label
(:func:`rsobench.bench.records.record_path`; labels from
:func:`rsobench.methods.store.method_label` and :func:`rsobench.learn.train.run_label`), so
a board committed by an earlier sitting, or by the runner scripts before the engine,
counts as done.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Callable

from ..bench.records import record_label, record_path
from ..files import write_json
from ..methods.store import CLEAN, method_label
from .engine import (DATASET_CARDS, LEDGER_FILE, Ledger, Sitting, Stage, dataset_card, duration,
                     sittings_markdown)

RECORDS = "records"


def frames(spec) -> int:
    """Frames of a spec: the grid's product, or the uniform count."""
    o = spec.orientations
    return math.prod(o.steps) if o.kind == "euler-grid" else o.count


@functools.lru_cache(maxsize=16)     # ~0.1 s on the 24^3 grid, asked by each of a study's stages
def renders(spec) -> int:
    """Renders a spec's dataset takes: its frames, or with ``render.duplicates = "once"``
    its distinct rotations."""
    if spec.render.duplicates == "each":
        return frames(spec)
    from ..sim.orientations import orientation_set, rotation_groups

    return int(rotation_groups(orientation_set(spec.orientations, spec.seed)[1]).max()) + 1


def render_rate(spec) -> str:
    """The rate (:attr:`rsobench.study.engine.Stage.rate`) of a spec's renders: ``render``
    for fixed sampling, one name for each adaptive sampling (``render:adaptive:MAX:THRESHOLD:MIN``:
    its seconds a frame depend on where the glints send the samples, not on a count)."""
    r = spec.render
    return "render" if not r.adaptive_threshold else \
        f"render:adaptive:{r.samples}:{r.adaptive_threshold:g}:{r.adaptive_min_samples}"


def split_size(spec, split: str) -> int:
    """Images of a split, from the spec's fractions (before the dataset exists)."""
    return max(1, round(frames(spec) * getattr(spec.splits, split)))


def first_condition(spec) -> str:
    return spec.conditions[0].name


def budget_epochs(samples: int, train_images: int) -> int:
    """Epochs (at least 1) of a training budget of ``samples`` on ``train_images``."""
    return max(1, math.ceil(samples / max(train_images, 1)))


def training_facts(result, model: str) -> dict:
    """What the ledger keeps of a training (a :class:`rsobench.learn.train.TrainResult`):
    its epochs, the model's name in reports, and where and in what precision it ran, so a
    report says which models the faster trainer's bfloat16 steps trained."""
    return {"epochs": result.epochs, "model": model, "precision": result.precision, "device": result.device,
            "prepare_seconds": round(result.prepare_seconds, 3)}


def dataset_generation(spec) -> tuple[str, int, str]:
    """A stage's preparation (:attr:`rsobench.study.engine.Stage.prepare`) where the cache
    lacks ``spec``'s dataset: generating it, its renders at the render rate."""
    return (f"data:{spec.dataset_id}/manifest.json", renders(spec), render_rate(spec))


def split_restoration(spec, condition: str, method: str, params: dict | None = None, noise: str = "estimated",
                      splits: tuple[str, ...] = ("train", "val")) -> tuple[tuple[str, int, str], ...]:
    """A training's preparations (:attr:`rsobench.study.engine.Stage.prepare`): restoring
    ``spec``'s train and val splits with a recovery method, before the first epoch; each
    keyed by the restored-image store's entry it leaves (:mod:`rsobench.methods.store`)."""
    label = recovery_label(method, params, noise)
    return tuple((f"results:{spec.dataset_id}/{condition}/{split}/restored/{label}-{'?' * 12}/entry.json",
                  split_size(spec, split), f"restore:{method}") for split in splits)


def _epochs(sitting: Sitting, folder: Path, epochs: int | None, samples: int | None, train_samples: int = 0):
    """A stage's epochs: as given, or those of a budget of ``samples`` on the dataset's
    actual train split (or its nested subset of ``train_samples``)."""
    if samples is None:
        return epochs
    import json

    counts = json.loads((folder / "manifest.json").read_text())["counts"]
    return budget_epochs(samples, train_samples or counts["train"])


def record_files(spec, condition: str, task: str, label: str, recovery_label: str | None = None,
                 split: str = "test", folder: str = "") -> tuple[str, str]:
    """A record and its per-image results, relative to the board (under ``records/``, or
    ``records/<folder>/`` for runs kept apart from the main tables)."""
    path = record_path(f"{RECORDS}/{folder}" if folder else RECORDS, spec.dataset_id, condition, split, task, label,
                       recovery_label)
    return path.as_posix(), path.with_suffix(".parquet").as_posix()


def recovery_label(method: str, params: dict | None = None, noise: str = "estimated") -> str:
    """The label of a pose input: a recovery run's label, or ``clean``."""
    return CLEAN if method == CLEAN else method_label(method, params, noise)


def trained_in(spec, condition: str, home_spec, home_condition: str) -> dict | None:
    """The domain a model learnt in, where it is scored elsewhere (the record label's suffix)."""
    if spec.sha256() == home_spec.sha256() and condition == home_condition:
        return None
    return {"dataset_id": home_spec.dataset_id, "condition": home_condition}


def _expect(outputs, method: str, preset: str | None = None) -> dict:
    """Each output's expectation: the spec of its dataset (``outputs``: (spec, files)
    pairs), the method and the preset."""
    return {f: {"spec_sha256": spec.sha256(), "method": method, "preset": preset} for spec, files in outputs
            for f in files}


def dataset_stage(spec, needed_by: tuple[str, ...], renders_shared: bool = False) -> Stage:
    """Generate a dataset into the cache; the board keeps its card (id, spec hash, counts,
    the sha256 of its files' hashes), against which a regenerated copy is checked. Needed
    only by the stages that read it. ``renders_shared``: another dataset of the study has
    the same renders, which the generator links (the estimate is the degradation's)."""
    card = f"{DATASET_CARDS}/{spec.dataset_id}.json"

    def run(sitting: Sitting) -> None:
        from ..dataset.generate import dataset_folder

        sitting.reused = (dataset_folder(spec, sitting.data) / "manifest.json").is_file()
        folder = sitting.dataset(spec)
        write_json(sitting.board / card, dataset_card(folder))

    return Stage(f"dataset/{spec.dataset_id}", "dataset",
                 f"dataset {spec.dataset_id}" + (" (the renders reused)" if renders_shared else ""), (card,), run,
                 frames(spec) if renders_shared else renders(spec), "frames", "degrade" if renders_shared else render_rate(spec),
                 needed_by=needed_by)


def restore_stage(spec, method: str, params: dict | None = None, condition: str | None = None,
                  noise: str = "estimated") -> Stage:
    """A recovery method scored on the test split (its record, per-image results and examples)."""
    from ..bench.evaluate import evaluate

    condition = condition or first_condition(spec)
    label = method_label(method, params, noise)
    files = record_files(spec, condition, "recovery", label)

    def run(sitting: Sitting) -> None:
        sitting.publish_record(evaluate(method, sitting.dataset(spec), condition=condition, params=params,
                                        out=sitting.results, progress=sitting.progress, noise=noise))

    return Stage(f"restore/{spec.dataset_id}/{condition}/{label}", "restore",
                 f"{label} on {spec.dataset_id}/{condition} test", files, run, split_size(spec, "test"), "images",
                 f"restore:{method}", _expect([(spec, files)], method), prepare=(dataset_generation(spec),))


def unet_checkpoint(spec, method: str, seed: int, epochs: int | None, condition: str,
                    params: dict | None = None) -> str:
    """Where a U-Net train stage leaves its ``best.pt`` in the board."""
    from ..learn.train import run_label, train_settings

    label = run_label(method, train_settings(method, params, epochs, None, seed))
    return f"checkpoints/{spec.dataset_id}/{condition}/{label}/best.pt"


def unet_train_stage(spec, method: str, seed: int, epochs: int | None, needed_by: tuple[str, ...],
                     condition: str | None = None, noise: str = "estimated", upstream: dict | None = None,
                     samples: int | None = None, params: dict | None = None) -> Stage:
    """Train a U-Net (``unet``, or ``gk-unet`` on GK-Tikhonov restorations with the
    parameters ``upstream``) and keep its ``best.pt`` and ``log.csv`` in the board: the
    stages that restore with it (its scores, the pose models on its output) need it. With
    ``samples`` it trains for that budget (epochs from the actual train split)."""
    from ..learn.train import train, train_settings

    condition = condition or first_condition(spec)
    if samples is not None:
        epochs = budget_epochs(samples, split_size(spec, "train"))
    checkpoint = unet_checkpoint(spec, method, seed, epochs, condition, params)
    settings = train_settings(method, params, epochs, None, seed)

    def run(sitting: Sitting) -> dict:
        folder = sitting.dataset(spec)
        result = train(method, folder, condition=condition, params=params, seed=seed,
                       epochs=_epochs(sitting, folder, epochs, samples), out=sitting.checkpoints,
                       results=sitting.results, device=sitting.device, progress=sitting.progress,
                       recovery_params=upstream, noise=noise)
        sitting.note_training(result)
        sitting.publish_file(result.log, str(Path(checkpoint).with_name("log.csv")))
        sitting.publish_file(result.best, checkpoint)
        return training_facts(result, method)

    what = f"train {method} on {spec.dataset_id}/{condition}, seed {seed} ({settings.epochs} epochs)"
    return Stage(f"train/{spec.dataset_id}/{condition}/{Path(checkpoint).parent.name}", "train", what,
                 (checkpoint, str(Path(checkpoint).with_name("log.csv"))), run,
                 settings.epochs * split_size(spec, "train"), "samples", f"train:{method}",
                 _expect([(spec, (checkpoint,))], method, settings.preset), needed_by=needed_by,
                 prepare=(dataset_generation(spec), *_unet_inputs(spec, condition, method, upstream, noise)))


def trained_label(method: str, params: dict | None, seed: int, noise: str = "estimated") -> str:
    """The record label of a learned method's run (as ``rsobench evaluate`` writes it)."""
    from dataclasses import asdict

    from ..learn.train import changed_settings, train_settings

    settings = train_settings(method, params, None, None, seed)
    return method_label(method, {"preset": settings.preset, **changed_settings(method, asdict(settings))}, noise)


def unet_score_stage(spec, method: str, checkpoint: str, home_spec=None, home_condition: str | None = None,
                     condition: str | None = None, noise: str = "estimated", seed: int = 0,
                     params: dict | None = None) -> Stage:
    """A trained U-Net (its ``checkpoint`` in the board) scored on a test split, in its own
    domain or (``home_spec``, ``home_condition``) as a transfer result."""
    from ..bench.evaluate import evaluate

    condition = condition or first_condition(spec)
    home_spec, home_condition = home_spec or spec, home_condition or condition
    label = record_label(trained_label(method, params, seed, noise), trained_in(spec, condition, home_spec,
                                                                                 home_condition))

    def run(sitting: Sitting) -> None:
        sitting.publish_record(evaluate(method, sitting.dataset(spec), condition=condition,
                                        params={"checkpoint": str(sitting.board / checkpoint)},
                                        out=sitting.results, progress=sitting.progress, noise=noise))

    files = record_files(spec, condition, "recovery", label)
    return Stage(f"restore/{spec.dataset_id}/{condition}/{label}", "restore", f"{label} on {spec.dataset_id}/{condition} "
                 "test", files, run, split_size(spec, "test"), "images", f"restore:{method}",
                 _expect([(spec, files)], method, (params or {}).get("preset", "cpu")),
                 prepare=(dataset_generation(spec),))


def unet_stage(spec, method: str, seed: int, targets: tuple, epochs: int | None = None,
               condition: str | None = None, noise: str = "estimated") -> Stage:
    """Train a U-Net on ``spec``'s ``condition`` and score it on each (spec, condition) of
    ``targets`` (its own domain among them, or transfer results elsewhere). Its checkpoint
    stays in the cache: the stage's outputs are its records (a deleted one reruns the
    stage, whose training resumes from the cache or runs again)."""
    from ..bench.evaluate import evaluate
    from ..learn.train import run_label, train, train_settings

    condition = condition or first_condition(spec)
    settings = train_settings(method, None, epochs, None, seed)
    label = trained_label(method, None, seed, noise)
    files = [(t, record_files(t, c, "recovery", record_label(label, trained_in(t, c, spec, condition))))
             for t, c in targets]
    outputs = tuple(f for _, pair in files for f in pair)

    def run(sitting: Sitting) -> dict:
        result = train(method, sitting.dataset(spec), condition=condition, epochs=epochs, seed=seed,
                       out=sitting.checkpoints, results=sitting.results, device=sitting.device,
                       progress=sitting.progress, noise=noise)
        sitting.note_training(result)
        for target, target_condition in targets:
            sitting.publish_record(evaluate(method, sitting.dataset(target), condition=target_condition,
                                            params={"checkpoint": str(result.best)}, out=sitting.results,
                                            progress=sitting.progress, noise=noise))
        return training_facts(result, method)

    where = f"{targets[0][0].dataset_id}/{targets[0][1]}" if len(targets) == 1 else f"{len(targets)} columns"
    return Stage(f"train/{spec.dataset_id}/{condition}/{run_label(method, settings)}", "train",
                 f"train {method} on {spec.dataset_id}/{condition}, seed {seed} ({settings.epochs} epochs), "
                 f"scored on {where}", outputs, run, settings.epochs * split_size(spec, "train"), "samples",
                 f"train:{method}", _expect(files, method, settings.preset),
                 prepare=(*_generations(t for t, _ in targets), *_unet_inputs(spec, condition, method, None, noise)))


def _unet_inputs(spec, condition: str, method: str, upstream: dict | None, noise: str) -> tuple:
    """A U-Net training's preparation: ``gk-unet`` restores its train and val splits with
    GK-Tikhonov (``upstream``: its parameters) first; ``unet`` reads the degraded frames."""
    return split_restoration(spec, condition, "gk-tikhonov", upstream, noise) if method == "gk-unet" else ()


def _generations(specs) -> tuple[tuple[str, int, str], ...]:
    """The dataset generations (:func:`dataset_generation`) of the distinct ``specs``, in order."""
    return tuple(dict.fromkeys(dataset_generation(spec) for spec in specs))


def pose_stage(spec, variant: str, variant_params: dict, seed: int, epochs: int | None,
               condition: str | None = None, noise: str = "estimated", params: dict | None = None,
               method: str = "resnet18-svd", score_on: tuple = (), samples: int | None = None,
               model: str | None = None) -> Stage:
    """Train a pose model on a recovery variant's output (``variant``, ``variant_params``; a
    U-Net's checkpoint as a board path) and score it on the test split, in its own domain
    and on each (spec, condition) of ``score_on`` (transfer results). Its checkpoint stays in
    the cache: the stage's outputs are its records. With ``samples`` it trains for that
    budget (epochs from the actual train split, or its ``train_samples`` subset); ``model``
    names it in the ledger's facts (default: the method)."""
    from ..bench.evaluate import evaluate
    from ..learn.train import run_label, train, train_settings

    condition = condition or first_condition(spec)
    subset = int((params or {}).get("train_samples", 0))
    if samples is not None:
        epochs = budget_epochs(samples, subset or split_size(spec, "train"))
    settings = train_settings(method, params, epochs, None, seed)
    label = run_label(method, settings)
    rlabel = recovery_label(variant, variant_params, noise)
    targets = [(spec, condition), *score_on]
    files = [(t, record_files(t, c, "pose", record_label(label, trained_in(t, c, spec, condition)), rlabel))
             for t, c in targets]
    outputs = tuple(f for _, pair in files for f in pair)

    def resolved(sitting: Sitting) -> dict:
        return {k: str(sitting.board / v) if k == "checkpoint" else v for k, v in variant_params.items()}

    def run(sitting: Sitting) -> dict:
        inputs = resolved(sitting)
        folder = sitting.dataset(spec)
        result = train(method, folder, condition=condition, params=params, seed=seed,
                       epochs=_epochs(sitting, folder, epochs, samples, subset), recovery=variant,
                       recovery_params=inputs, out=sitting.checkpoints, results=sitting.results,
                       device=sitting.device, progress=sitting.progress, noise=noise)
        sitting.note_training(result)
        for target, target_condition in targets:
            sitting.publish_record(evaluate(method, sitting.dataset(target), condition=target_condition,
                                            recovery=variant, recovery_params=inputs if target is spec else {},
                                            params={"checkpoint": str(result.best), "device": sitting.device},
                                            out=sitting.results, progress=sitting.progress, noise=noise))
        return training_facts(result, model or method)

    tag = f" [{', '.join(f'{k}={v}' for k, v in sorted(params.items()))}]" if params else ""
    what = f"train {method} on {variant} of {spec.dataset_id}/{condition}{tag}, seed {seed} ({settings.epochs} epochs)"
    if score_on:
        what += f", scored on {len(targets)} columns"
    return Stage(f"train/{spec.dataset_id}/{condition}/{method}/{rlabel}/{label}", "train", what, outputs, run,
                 settings.epochs * (subset or split_size(spec, "train")), "samples", f"train:{method}",
                 _expect(files, method, settings.preset),
                 prepare=(*_generations([spec, *(t for t, _ in score_on)]),
                          *_pose_inputs(spec, condition, variant, variant_params, noise)))


def _pose_inputs(spec, condition: str, variant: str, variant_params: dict, noise: str) -> tuple:
    """A pose training's preparation: restoring its train and val splits with the recovery
    variant (none for ``none`` and ``clean``, which read the frames as every training does)."""
    if variant in ("none", CLEAN):
        return ()
    return split_restoration(spec, condition, variant, variant_params, noise)


def control_stage(spec, method: str, variant: str = "none", variant_params: dict | None = None,
                  params: dict | None = None, condition: str | None = None, noise: str = "estimated") -> Stage:
    """A pose method that learns nothing (``nearest-train``, which fits the train split of
    its input, and ``random``) scored on a recovery variant's test output."""
    from ..bench.evaluate import evaluate

    condition = condition or first_condition(spec)
    variant_params = variant_params or {}
    label, rlabel = method_label(method, params), recovery_label(variant, variant_params, noise)

    def run(sitting: Sitting) -> None:
        inputs = {k: str(sitting.board / v) if k == "checkpoint" else v for k, v in variant_params.items()}
        sitting.publish_record(evaluate(method, sitting.dataset(spec), condition=condition, params=params,
                                        recovery=variant, recovery_params=inputs, out=sitting.results,
                                        progress=sitting.progress, noise=noise))

    files = record_files(spec, condition, "pose", label, rlabel)
    prepare = (dataset_generation(spec),)
    if method == "nearest-train" and variant not in ("none", CLEAN):      # it looks up the restored train split
        prepare += split_restoration(spec, condition, variant, variant_params, noise, splits=("train",))
    return Stage(f"evaluate/{spec.dataset_id}/{condition}/{method}/{rlabel}/{label}", "evaluate",
                 f"{label} on {rlabel} of {spec.dataset_id}/{condition}", files, run, split_size(spec, "test"),
                 "images", "evaluate", _expect([(spec, files)], method), prepare=prepare)


def record_inputs(stages: list[Stage]) -> tuple[str, ...]:
    """The records (JSON) that ``stages`` leave in the board: what tables are built from."""
    return tuple(sorted({o for s in stages for o in s.outputs if o.startswith(RECORDS + "/")}))


def table_stage(specs: list, inputs: tuple[str, ...], outputs: tuple[str, ...], transfer: bool = False) -> Stage:
    """The leaderboard tables and plots of ``specs``' datasets from the board's records
    (and the transfer table, with ``transfer``)."""
    from ..bench.leaderboard import build_leaderboard

    def run(sitting: Sitting) -> None:
        text = build_leaderboard(sitting.board / RECORDS, sitting.board, [s.dataset_id for s in specs])
        if transfer:
            from .transfer import write_transfer_tables

            text += "\n" + write_transfer_tables(sitting.board / RECORDS, sitting.board)
        sitting.echo(text)

    return Stage("table/leaderboard", "table", f"tables of {', '.join(s.dataset_id for s in specs)}", outputs, run,
                 inputs=inputs)


def board_tables(spec, condition: str | None = None, pose: bool = True) -> tuple[str, ...]:
    """The main tables a board holds for a dataset's condition."""
    stem = f"{spec.dataset_id}-{condition or first_condition(spec)}-test"
    return (f"{stem}-recovery.md",) + ((f"{stem}-pose.md",) if pose else ())


def recorded_seconds(board: Path, stage: Stage) -> float | None:
    """The time a stage's records say it took: each evaluation's wall time, and for a train
    stage the training behind them, once (for a stage made before the engine had a ledger)."""
    import json

    seconds, trainings = 0.0, {}
    for relative in stage.outputs:
        if not (relative.startswith(RECORDS + "/") and relative.endswith(".json")) or not (board / relative).is_file():
            continue
        record = json.loads((board / relative).read_text())
        seconds += float(record.get("wall_seconds") or 0.0)
        checkpoint = record.get("checkpoint") or {}
        if stage.kind == "train" and checkpoint.get("budget"):
            trainings[checkpoint.get("sha256")] = float(checkpoint["budget"].get("train_seconds") or 0.0)
    return (seconds + sum(trainings.values())) or None


def report_stage(inputs: tuple[str, ...], command: Callable[[Sitting], str]) -> Stage:
    """``STUDY.md``: the study's stages, each with its measured time and outputs, the total,
    and the command that resumes it; rebuilt when the records change."""

    def run(sitting: Sitting) -> None:
        from ..files import atomic_write
        from .engine import plan

        ledger = Ledger(sitting.board, sitting.study.name)
        statuses = plan(sitting.study, sitting)
        lines = [f"# Study `{sitting.study.name}`", "", sitting.study.description, "",
                 f"Resume or rerun: `{command(sitting)}`. A stage is done when its outputs are in this folder "
                 f"(`{LEDGER_FILE}` holds each stage's measured time); see `docs/studies.md`.", "",
                 "| Stage | Kind | Size | Measured | Outputs |", "|---|---|---|---|---|"]
        total = 0.0
        for s in statuses:
            entry = ledger.entries.get(s.stage.key)
            seconds = entry["seconds"] if entry else None
            state = duration(seconds) if seconds is not None else ("done" if s.done else "pending")
            if entry and entry.get("facts", {}).get("copied_from"):
                state, seconds = f"copied from `{entry['facts']['copied_from']}`", 0.0
            if seconds is None and s.done:
                seconds = recorded_seconds(sitting.board, s.stage)
                state = f"{duration(seconds)} (from its records)" if seconds else state
            total += seconds or 0.0
            if s.stage.key == "report/study":
                state = "this file"
            lines.append(f"| {s.stage.what} | {s.stage.kind} | {s.stage.units:,} {s.stage.unit} | {state} | "
                         f"{len(s.stage.outputs)} |")
        lines += ["", f"Measured time of the stages: {duration(total)} on the machines that ran them (2 CPU cores "
                      "unless a record says otherwise); a stage made before the engine is timed from its records "
                      "(the training's seconds and each evaluation's wall time)."]
        if ledger.sittings:
            lines += ["", "## Sittings", "", *sittings_markdown(ledger.sittings)]
        atomic_write(sitting.board / "STUDY.md", lambda tmp: tmp.write_text("\n".join(lines) + "\n"))

    return Stage("report/study", "report", "STUDY.md (stages, times, how to resume)", ("STUDY.md",), run,
                 inputs=inputs)
