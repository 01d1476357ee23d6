"""``rsobench reproduce``: the paper's study run end to end, under its own protocol and a valid one.

Two protocols score the same renders (the datasets differ only in their split, so the
generator renders once and the second dataset reuses the frames):

- ``paper``: ``iss-paper-random``, the paper's random 80/10/10 split, in which most test
  rotations also occur in train; Golub-Kahan-Tikhonov at 3 iterations (what TRIPS-Py's
  Golub-Kahan ran whatever was asked) as the GK row, the input of GK-Tikhonov + U-Net and
  the pose variant; the true noise figure (``--noise oracle``), as a simulation study has
  it. The report adds PSNR with the paper's peak of 255.
- ``rsobench``: ``iss-paper``, grouped by rotation (no rotation in two splits), the
  paper's iteration counts, the observer's noise estimate.

Stages, each a function of the library, in the order their inputs need: the dataset; the
classical recovery rows on the test split; the U-Nets trained and scored; for ``none`` and
the clean oracle the CPU pose recipe trained and scored per seed and ``nearest-train``;
then for each recovery variant (``gk-tikhonov``, ``gk-unet``, ``unet``) the same with every
seed where the clean oracle is measurably better than ``none`` (:mod:`rsobench.study.headroom`),
else with seed 0 alone (the claims that recovery helps pose are then not testable); the representation ablation
(``rotation = euler``, for the paper's suspicion about Euler angles) and the learning
curve (nested train subsets, :func:`rsobench.dataset.layout.nested_subset`, on ``none``
and the best recovery variant) on the grouped protocol; ``random``; then the leaderboard
tables, the learning curve and the findings report (:mod:`rsobench.study.findings`).

Learned pose models train for a budget of samples, not epochs: the recipe's 40,000 (50
epochs of iss-small's 800 training images, about 10 minutes on 2 cores), so that each
model costs the same whatever its training set; the U-Nets for the cpu preset's 2,400
(at least one epoch). On ``--device cuda`` the paper's presets are also run (the U-Net's
``paper`` preset, 100 epochs); ``resnet50-svd`` runs where torchvision's ImageNet weights
are in torch's cache. What is not run, and why, is printed with the plan.

The study runs on the stage engine (:mod:`rsobench.study.engine`): a stage is done when
its records are in the board (``--out``, by default ``leaderboard/paper`` or
``leaderboard/paper-grid<N>``; the U-Nets' ``best.pt`` are kept there too, for the pose
models that learn from their restorations); the datasets, the restored-image store and
the training runs live in the cache, regenerated when a pending stage needs them. The
board's ``study.json`` holds each stage's measured time, which the report states. The
same command goes on after Ctrl-C, a kill, ``--until`` or a new machine.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from ..errors import SpecError
from .engine import (Ledger, Sitting, Stage, Study, StudyResult, cache_folder, plan, plan_text, rebuild_tables,
                     run_study)
from ..methods.store import CLEAN
from .headroom import headroom, measurably_helps
from .protocols import CLASSICAL, PAPER_POSE_METHOD, POSE_INPUTS, POSE_METHOD, PROTOCOL_NAMES, PROTOCOLS, UNETS

VARIANTS = tuple(v for v in POSE_INPUTS if v not in ("none", CLEAN))     # the recovery variants of Tables 2-3
from .stages import (RECORDS, control_stage, dataset_stage, first_condition, frames, pose_stage, record_inputs,
                     restore_stage, split_size, unet_checkpoint, unet_score_stage, unet_train_stage)

POSE_SAMPLES = 40_000          # the cpu recipe on iss-small: 50 epochs of 800 images
UNET_SAMPLES = 2_400           # the cpu U-Net on iss-small: 3 epochs of 800 images
CURVE_SIZES = (800, 2_000, 5_000)      # and the whole train split
REPRESENTATION = "euler"       # claim 7: the representation the paper suspects
PAPER_GRID = 24
CURVE_MODEL = f"{POSE_METHOD} (learning curve)"


def protocol_spec(protocol: str, grid: int = PAPER_GRID):
    """The dataset spec of a protocol: the shipped spec, or on a reduced grid (``grid``
    steps per Euler axis, the same duplicate structure) renamed ``<name>-grid<N>``."""
    from ..dataset.spec import find_spec, load_spec

    if protocol not in PROTOCOLS:
        raise SpecError("--protocol", protocol, f"one of {', '.join(PROTOCOLS)}")
    if isinstance(grid, bool) or not isinstance(grid, int) or not 2 <= grid <= 360:
        raise SpecError("--grid", grid, "an integer from 2 to 360 (the paper's is 24)")
    spec = load_spec(find_spec(PROTOCOLS[protocol].spec))
    if grid == PAPER_GRID:
        return spec
    return dataclasses.replace(spec, name=f"{spec.name}-grid{grid}",
                               orientations=dataclasses.replace(spec.orientations, steps=(grid, grid, grid)),
                               description=f"{spec.description} (reduced to a {grid}^3 grid)")


@dataclasses.dataclass
class PaperPlan:
    """The paper study's settings; :meth:`stages` declares its stages for a sitting."""

    specs: dict                        # protocol -> dataset spec
    seeds: tuple[int, ...]
    cuda: bool
    pose_samples: int
    unet_samples: int
    curve_sizes: tuple[int, ...]
    not_run: list[str] = dataclasses.field(default_factory=list)

    def stages(self, sitting: Sitting) -> list[Stage]:
        """Every protocol's stages, then the report (the learning curve's best variant once
        the variants' pose rows are in the board)."""
        from ..learn.resnet import cached_imagenet_weights

        self.not_run = []
        if not self.cuda:
            self.not_run.append("unet and gk-unet, preset paper (31.0M parameters, 100 epochs): need a GPU "
                                "(--device cuda); the cpu preset's rows are run")
        if cached_imagenet_weights("resnet50") is None:
            self.not_run.append(f"{PAPER_POSE_METHOD} (the paper's pose model): torchvision's ImageNet weights of "
                                "ResNet50 are not in torch's cache (copy resnet50-11ad3fa6.pth there)")
        stages: list[Stage] = []
        rendered: set[str] = set()
        for protocol, spec in self.specs.items():
            stages += self.protocol_stages(protocol, spec, sitting, cached_imagenet_weights("resnet50") is not None,
                                           spec.render_sha256() in rendered)
            rendered.add(spec.render_sha256())
        stages.append(self.report_stage(record_inputs(stages)))
        return stages

    def protocol_stages(self, protocol: str, spec, sitting: Sitting, resnet50: bool,
                        renders_shared: bool) -> list[Stage]:
        proto = PROTOCOLS[protocol]
        noise, gk = proto.noise, dict(proto.gk_params)
        condition = first_condition(spec)
        rows = [restore_stage(spec, m, gk if m == "gk-tikhonov" else None, noise=noise) for m in CLASSICAL]
        trains, users, inputs = [], {}, {"none": {}, "clean": {}, "gk-tikhonov": gk}
        for preset in ("cpu", "paper") if self.cuda else ("cpu",):
            for method in UNETS:
                params = None if preset == "cpu" else {"preset": "paper"}
                checkpoint = unet_checkpoint(spec, method, 0, None, condition, params)
                score = unet_score_stage(spec, method, checkpoint, noise=noise, params=params)
                rows.append(score)
                users[checkpoint] = [score.key]
                trains.append((method, params, checkpoint, gk if method == "gk-unet" else None))
                if preset == "cpu":
                    inputs[method] = {"checkpoint": checkpoint}

        def pose_rows(variant: str, params: dict | None = None, nearest: bool = True, model: str | None = None,
                      method: str = POSE_METHOD, seeds: tuple[int, ...] | None = None) -> list[str]:
            used = users.get(inputs[variant].get("checkpoint"))
            samples = self.pose_samples if method == POSE_METHOD else None
            records = []
            for seed in self.seeds if seeds is None else seeds:
                rows.append(pose_stage(spec, variant, inputs[variant], seed, None, noise=noise, params=params,
                                       method=method, samples=samples, model=model))
                records.append(next(o for o in rows[-1].outputs if o.endswith(".json")))
                if used is not None:
                    used.append(rows[-1].key)
            if nearest:
                subset = {"train_samples": params["train_samples"]} if params and "train_samples" in params else None
                rows.append(control_stage(spec, "nearest-train", variant, inputs[variant], subset, noise=noise))
                if used is not None:
                    used.append(rows[-1].key)
            return records

        # headroom first: the recovery variants get every seed only where clean - none is
        # measurably below 0 (else recovery's help for pose is not testable: 1 seed, for Tables 2-3)
        testable = measurably_helps(headroom(sitting.board, pose_rows("none"), pose_rows(CLEAN)))
        variant_seeds = self.seeds if testable else self.seeds[:1]
        if not testable and len(self.seeds) > 1:
            self.not_run.append(f"{protocol}: {POSE_METHOD} on the recovery variants with seeds "
                                f"{', '.join(map(str, self.seeds[1:]))}: clean - none is not (yet) measurably below "
                                "0, so whether recovery helps pose is not testable here; seed 0 alone gives Tables 2-3")
        for variant in VARIANTS:
            pose_rows(variant, seeds=variant_seeds)
        if protocol == "rsobench":
            pose_rows("none", {"rotation": REPRESENTATION}, nearest=False)
        if resnet50:
            for variant in POSE_INPUTS:
                pose_rows(variant, nearest=False, method=PAPER_POSE_METHOD)
        rows.append(control_stage(spec, "random", noise=noise))
        if protocol == "rsobench":
            best = best_variant(sitting.board, spec, variant_seeds, inputs, noise)
            sizes = [n for n in self.curve_sizes if n < split_size(spec, "train")]
            for variant in ("none", best):
                if variant is None:
                    self.not_run.append("the learning curve on the best recovery variant: planned once every "
                                        f"{POSE_METHOD} row of {protocol} is scored (the next run, or later in this one)")
                    continue
                for n in sizes:
                    pose_rows(variant, {"train_samples": n}, model=CURVE_MODEL)
        unets = [unet_train_stage(spec, m, 0, None, tuple(users[c]), condition, noise, upstream,
                                  samples=self.unet_samples if params is None else None, params=params)
                 for m, params, c, upstream in trains]
        every = unets + rows
        return [dataset_stage(spec, tuple(s.key for s in every), renders_shared), *every]

    def report_stage(self, inputs: tuple[str, ...]) -> Stage:
        """The leaderboard tables of both datasets, the learning curve and ``REPORT.md``."""
        specs = self.specs

        def run(sitting: Sitting) -> None:
            from ..bench.leaderboard import build_leaderboard
            from ..dataset.generate import dataset_folder
            from .curve import write_learning_curve
            from .findings import write_findings

            datasets = {p: spec.dataset_id for p, spec in specs.items()}
            records = sitting.board / RECORDS
            build_leaderboard(records, sitting.board, datasets.values())
            if "rsobench" in datasets:
                write_learning_curve(records, sitting.board, datasets["rsobench"], leaky_id=datasets.get("paper"))
            ledger = Ledger(sitting.board, sitting.study.name)
            entries = {}
            for key, entry in ledger.entries.items():
                protocol = next((p for p, d in datasets.items() if f"/{d}/" in f"/{key}/"), None)
                if protocol is not None:
                    entries[key] = {"protocol": protocol, "kind": entry["kind"], "seconds": entry["seconds"],
                                    "units": entry["units"], "outputs": entry.get("facts") or {}}
            folders = {}
            for p, spec in specs.items():
                cached, card = dataset_folder(spec, sitting.data), sitting.board / "datasets" / f"{spec.dataset_id}.json"
                folders[p] = cached if (cached / "manifest.json").is_file() else card if card.is_file() else None
            planned = [record for record in inputs if record.endswith(".json")]      # not their results files
            present = sum((sitting.board / record).is_file() for record in planned)
            write_findings(records, sitting.board, datasets, entries, self.not_run, folders, ledger.sittings,
                           progress=(present, len(planned)))

        return Stage("report/paper", "report", "the tables, the learning curve and REPORT.md", ("REPORT.md",), run,
                     inputs=inputs)


def best_variant(board: Path, spec, seeds: tuple[int, ...], inputs: dict, noise: str) -> str | None:
    """The recovery variant (not ``none``, not the oracle) with the lowest mean angular
    error of the pose recipe, seeds pooled, from the board's records; None until all of
    them are there."""
    import numpy as np

    from ..bench.records import load_record

    means = {}
    for variant in ("gk-tikhonov", "gk-unet", "unet"):
        stages = [pose_stage(spec, variant, inputs[variant], seed, None, noise=noise, samples=1) for seed in seeds]
        paths = [board / s.outputs[0] for s in stages]
        if not all(p.is_file() for p in paths):
            return None
        means[variant] = np.mean([load_record(p)["metrics"]["angular_error"]["mean"] for p in paths])
    return min(means, key=means.get)


def paper_study(specs: dict, seeds: tuple[int, ...], cuda: bool, pose_samples: int, unet_samples: int,
                curve_sizes: tuple[int, ...], name: str, board: Path) -> tuple[Study, PaperPlan]:
    """The paper study of ``specs`` (protocol -> spec) as an engine study."""
    settings = PaperPlan(specs, seeds, cuda, pose_samples, unet_samples, curve_sizes)
    description = "; ".join(f"{p}: {PROTOCOLS[p].description} ({specs[p].dataset_id})" for p in specs)
    return Study(name, f"the paper's study. {description}", str(board), seeds, settings.stages), settings


def reproduce(protocols: tuple[str, ...] = PROTOCOL_NAMES, seeds: int = 3, device: str = "auto",
              cache: str | Path | None = None, out: str | Path | None = None, grid: int = PAPER_GRID,
              specs: dict | None = None, plan_only: bool = False, progress: bool = True,
              curve_sizes: tuple[int, ...] = CURVE_SIZES, pose_samples: int | None = None,
              unet_samples: int | None = None, until: float | None = None, tables_only: bool = False,
              echo: Callable[[str], None] = print) -> StudyResult:
    """Run (or resume) the paper's study under ``protocols``, then write the report.

    Parameters
    ----------
    protocols : tuple of {"paper", "rsobench"}
    seeds : int
        Seeds ``0 .. seeds-1`` of every learned pose row (at least 1).
    device : {"auto", "cpu", "cuda"}
    cache : path, optional
        Big intermediates (default ``$RSOBENCH_CACHE``, else ``~/.cache/rsobench``).
    out : path
        The board: records, the U-Nets' checkpoints, the tables and ``REPORT.md`` (by
        default ``leaderboard/paper``, or ``leaderboard/paper-grid<N>`` on a reduced grid).
    grid : int
        Steps per Euler axis of the datasets (the paper's 24; 12 is the quick path).
    specs : dict, optional
        A spec per protocol instead of the shipped ones (tests pass tiny grids).
    plan_only : bool
        Print the plan and stop.
    curve_sizes : tuple of int
        The learning curve's nested train subsets (besides the whole split).
    pose_samples, unet_samples : int, optional
        Training budgets in samples (epochs = budget / train size, at least 1). By default
        :data:`POSE_SAMPLES` and :data:`UNET_SAMPLES` on the paper's grid, scaled by the
        grid's frames on a smaller one (the quick path trains as many epochs).
    until : float, optional
        Seconds: stop at a stage boundary before this deadline (see
        :func:`rsobench.study.engine.run_study`).
    tables_only : bool
        Rebuild the tables, the learning curve and ``REPORT.md`` from the board's records
        alone, running nothing else (a study in progress: the rows not yet run are left out).
    echo : callable
        Where the plan and the progress lines go.
    """
    from ..learn.train import resolve_device

    for name in protocols:
        if name not in PROTOCOLS:
            raise SpecError("--protocol", name, f"one of {', '.join(PROTOCOLS)}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 100:
        raise SpecError("--seeds", seeds, "an integer from 1 to 100 (seeds 0 .. N-1)")
    cuda = str(resolve_device(device)).startswith("cuda")
    specs = {p: (specs or {}).get(p) or protocol_spec(p, grid) for p in protocols}
    name = "paper" if grid == PAPER_GRID else f"paper-grid{grid}"
    board = Path(out) if out is not None else Path("leaderboard") / name
    scale = min(1.0, max(frames(s) for s in specs.values()) / PAPER_GRID ** 3)
    study, settings = paper_study(specs, tuple(range(seeds)), cuda, pose_samples or max(1, round(POSE_SAMPLES * scale)),
                                  unet_samples or max(1, round(UNET_SAMPLES * scale)), tuple(curve_sizes), name, board)
    sitting = Sitting(study, board, cache_folder(cache), study.seeds, device, progress, echo)
    if plan_only:
        statuses = plan(study, sitting)
        echo(plan_text(study, sitting, statuses) + "".join(f"\n  not run here: {line}" for line in settings.not_run))
        return StudyResult(done_before=[s.stage.key for s in statuses if s.done],
                           left=[s.stage.key for s in statuses if not s.done])
    if tables_only:
        return rebuild_tables(study, sitting)
    result = run_study(study, sitting, until)
    for line in settings.not_run:
        echo(f"  not run here: {line}")
    return result
