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
classical recovery rows on the test split; the U-Nets trained and scored; for each pose
input (``none``, ``gk-tikhonov``, ``gk-unet``, ``unet`` and the clean oracle) the CPU pose
recipe trained and scored per seed and ``nearest-train``; the representation ablation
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

A ledger (``<results>/reproduce-ledger.json``, written atomically after every stage)
holds each finished stage's outputs and measured time: a stage counts as done when its
entry is there and its outputs exist. A stage stopped half way restarts from what its
function keeps (the renderer's finished frames, the restored-image store, a training's
``last.pt``), so the same command goes on after Ctrl-C or a kill.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from ..errors import SpecError
from ..files import write_json
from .protocols import CLASSICAL, PAPER_POSE_METHOD, POSE_INPUTS, POSE_METHOD, PROTOCOL_NAMES, PROTOCOLS, UNETS

POSE_SAMPLES = 40_000          # the cpu recipe on iss-small: 50 epochs of 800 images
UNET_SAMPLES = 2_400           # the cpu U-Net on iss-small: 3 epochs of 800 images
CURVE_SIZES = (800, 2_000, 5_000)      # and the whole train split
REPRESENTATION = "euler"       # claim 7: the representation the paper suspects
PAPER_GRID = 24
LEDGER_FILE = "reproduce-ledger.json"
# Seconds per unit on 2 CPU cores of the development machine, for the plan's estimates
# until the ledger holds measured rates: frames/s of `generate` at 64 spp (bench_generate:
# 4.04 frames/s) plus the degradation; ms an image of each method on iss-small's test
# split (leaderboard/*-recovery.md); training at ~55 s per 800 U-Net images and ~12 s per
# 800 pose images an epoch, validation included.
RATES = {"render": 0.30, "degrade": 0.03, "restore:none": 0.0005, "restore:clean": 0.0005,
         "restore:arnoldi-tikhonov": 0.037, "restore:hgmres": 0.037, "restore:gk-tikhonov": 0.015,
         "restore:unet": 0.045, "restore:gk-unet": 0.052, "train:unet": 0.075, "train:gk-unet": 0.075,
         "train:resnet18-svd": 0.015, "train:resnet50-svd": 0.06, "evaluate": 0.005, "report": 1.0}


@dataclass
class Stage:
    """One unit of work: ``action()`` runs it and returns its outputs (paths under
    ``"paths"`` must exist for the stage to count as done later)."""

    key: str
    kind: str                  # dataset, restore, train, evaluate, report
    protocol: str
    what: str
    units: int
    unit: str
    rate: str
    action: Callable[[], dict]
    done: bool = False
    seconds: float | None = None       # measured, for a done stage


@dataclass
class ReproduceResult:
    """What a run did: the stages it ran and reused, and where the report is."""

    ran: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)
    report: Path | None = None
    seconds: float = 0.0


class Ledger:
    """The finished stages and their outputs (``<results>/reproduce-ledger.json``)."""

    def __init__(self, path: Path):
        import json

        self.path = path
        self.entries: dict = json.loads(path.read_text())["stages"] if path.is_file() else {}

    def done(self, key: str) -> bool:
        entry = self.entries.get(key)
        return entry is not None and all(Path(p).exists() for p in entry["outputs"].get("paths", []))

    def outputs(self, key: str) -> dict:
        return self.entries[key]["outputs"]

    def finish(self, stage: Stage, outputs: dict, seconds: float) -> None:
        self.entries[stage.key] = {"protocol": stage.protocol, "kind": stage.kind, "rate": stage.rate,
                                   "units": stage.units, "seconds": seconds, "outputs": outputs,
                                   "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        write_json(self.path, {"stages": self.entries})

    def rate(self, name: str) -> float | None:
        """Measured seconds per unit of finished stages of this rate."""
        done = [e for e in self.entries.values() if e["rate"] == name and e["units"]]
        units = sum(e["units"] for e in done)
        return sum(e["seconds"] for e in done) / units if units else None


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


def _label(params: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in sorted(params.items()))


def _key(*parts) -> str:
    return "/".join(str(p) for p in parts if p not in (None, ""))


class Plan:
    """The stages of a reproduce run, built from what is on disk and in the ledger."""

    def __init__(self, specs: dict, seeds: list[int], device: str, data: Path, results: Path, checkpoints: Path,
                 out: Path, progress: bool, curve_sizes: tuple[int, ...] = CURVE_SIZES,
                 pose_samples: int = POSE_SAMPLES, unet_samples: int = UNET_SAMPLES):
        self.specs, self.seeds, self.device = specs, seeds, device
        self.data, self.results, self.checkpoints, self.out = data, results, checkpoints, out
        self.progress, self.curve_sizes = progress, curve_sizes
        self.pose_samples, self.unet_samples = pose_samples, unet_samples
        self.ledger = Ledger(results / LEDGER_FILE)
        self.stages: list[Stage] = []
        self.not_run: list[str] = []
        self._counts: dict[str, dict] = {}        # split sizes of the datasets made

    # --- what the stages need ------------------------------------------------------
    def folder(self, protocol: str) -> Path:
        from ..dataset.generate import dataset_folder

        return dataset_folder(self.specs[protocol], self.data)

    def split_sizes(self, protocol: str) -> dict:
        """The dataset's split sizes (its manifest's, or the spec's fractions before it exists)."""
        from ..dataset.layout import load_manifest

        if protocol in self._counts:
            return self._counts[protocol]
        folder = self.folder(protocol)
        if (folder / "manifest.json").is_file():           # read once: a grid's manifest lists every file
            self._counts[protocol] = load_manifest(folder)["counts"]
            return self._counts[protocol]
        spec = self.specs[protocol]
        total = frames(spec)
        return {"train": round(total * spec.splits.train), "val": round(total * spec.splits.val),
                "test": round(total * spec.splits.test), "total": total}

    def variant_params(self, protocol: str, variant: str) -> dict | None:
        """The recovery parameters of a pose input (a U-Net's checkpoint once it is trained;
        None before)."""
        if variant == "gk-tikhonov":
            return dict(PROTOCOLS[protocol].gk_params)
        if variant in UNETS:
            key = self.key(protocol, "train", variant)
            return {"checkpoint": self.ledger.outputs(key)["checkpoint"]} if self.ledger.done(key) else None
        return {}

    def key(self, protocol: str, *parts) -> str:
        """A stage's ledger key: the protocol's dataset id, then what the stage does (so the
        stages of two grids in one results folder never stand for each other)."""
        return _key(self.specs[protocol].dataset_id, *parts)

    def add(self, key: str, kind: str, protocol: str, what: str, units: int, unit: str, rate: str,
            action: Callable[[], dict]) -> None:
        done = self.ledger.done(key)
        seconds = self.ledger.entries[key]["seconds"] if done else None
        self.stages.append(Stage(key, kind, protocol, what, units, unit, rate, action, done, seconds))

    # --- the stages -----------------------------------------------------------------
    def build(self) -> "Plan":
        from ..learn.train import resolve_device

        self.stages, self.not_run = [], []
        cuda = str(resolve_device(self.device)).startswith("cuda")
        rendered: set[str] = set()
        for protocol in self.specs:
            self._dataset(protocol, rendered)
            self._recovery(protocol, cuda)
            for variant in POSE_INPUTS:
                self._pose(protocol, variant)
            if protocol == "rsobench":
                self._pose(protocol, "none", extra={"rotation": REPRESENTATION}, nearest=False)
            self._paper_pose(protocol)
            self.add(self.key(protocol, "evaluate", "random"), "evaluate", protocol, "random (chance)",
                     self.split_sizes(protocol)["test"], "images", "evaluate",
                     lambda p=protocol: self._evaluate(p, "random", "none", {}, {}))
            if protocol == "rsobench":
                self._curve(protocol)
        if not cuda:
            self.not_run.append("unet and gk-unet, preset paper (31.0M parameters, 100 epochs): need a GPU "
                                "(--device cuda); the cpu preset's rows are run")
        return self

    def _dataset(self, protocol: str, rendered: set) -> None:
        from ..dataset.generate import generate

        spec = self.specs[protocol]
        n = frames(spec)
        render = spec.render_sha256()
        own = self.folder(protocol)
        shared = render in rendered or any(_renders_of(p) == render for p in self.data.glob("*/manifest.json")
                                           if p.parent != own)
        rendered.add(render)
        units, rate = (n, "degrade") if shared else (n, "render")

        def action():
            result = generate(spec, out=self.data, progress=self.progress)
            return {"paths": [str(result.folder / "manifest.json")], "rendered": result.rendered,
                    "reused": result.reused}

        what = f"dataset {spec.dataset_id}" + (" (the renders reused)" if shared else "")
        self.add(self.key(protocol, "dataset"), "dataset", protocol, what, units, "frames", rate, action)

    def _recovery(self, protocol: str, cuda: bool) -> None:
        proto = PROTOCOLS[protocol]
        sizes = self.split_sizes(protocol)
        for method in CLASSICAL:
            params = dict(proto.gk_params) if method == "gk-tikhonov" else {}
            self.add(self.key(protocol, "restore", method, _label(params)), "restore", protocol,
                     f"{method}{f' [{_label(params)}]' if params else ''} on test", sizes["test"], "images",
                     f"restore:{method}", lambda m=method, q=params: self._evaluate(protocol, m, None, {}, q))
        presets = ["cpu", "paper"] if cuda else ["cpu"]
        for preset in presets:
            for method in UNETS:
                name = method if preset == "cpu" else f"{method}-paper"
                params = {} if preset == "cpu" else {"preset": "paper"}
                epochs = self.epochs(protocol, self.unet_samples) if preset == "cpu" else None
                upstream = dict(proto.gk_params) if method == "gk-unet" else {}
                self.add(self.key(protocol, "train", name), "train", protocol,
                         f"train {name}" + (f" on GK [{_label(upstream)}]" if upstream else ""),
                         (epochs or 100) * sizes["train"], "samples", f"train:{method}",
                         lambda m=method, q=params, u=upstream, cpu=preset == "cpu": self._train(
                             protocol, m, q, self.epochs(protocol, self.unet_samples) if cpu else None, 0, "none", u))
                self.add(self.key(protocol, "restore", name), "restore", protocol, f"{name} on test", sizes["test"],
                         "images", f"restore:{method}",
                         lambda n=name, m=method: self._evaluate(
                             protocol, m, None, {}, {"checkpoint": self.ledger.outputs(self.key(protocol, "train", n))
                                                     ["checkpoint"]}))

    def _pose(self, protocol: str, variant: str, extra: dict | None = None, nearest: bool = True,
              train_samples: int = 0) -> None:
        sizes = self.split_sizes(protocol)
        extra = {**(extra or {}), **({"train_samples": train_samples} if train_samples else {})}
        n_train = train_samples or sizes["train"]
        epochs = self.epochs(protocol, self.pose_samples, train_samples)
        tag = _label(extra)
        for seed in self.seeds:
            key = self.key(protocol, "train", POSE_METHOD, variant, tag, f"seed{seed}")
            self.add(key, "train", protocol, f"train {POSE_METHOD} on {variant}{f' [{tag}]' if tag else ''}, "
                                             f"seed {seed} ({epochs} epochs)",
                     epochs * n_train, "samples", f"train:{POSE_METHOD}",
                     lambda s=seed: self._train(protocol, POSE_METHOD, extra,
                                                self.epochs(protocol, self.pose_samples, train_samples), s, variant,
                                                self.variant_params(protocol, variant)))
            self.add(self.key(protocol, "evaluate", POSE_METHOD, variant, tag, f"seed{seed}"), "evaluate", protocol,
                     f"{POSE_METHOD} on {variant}{f' [{tag}]' if tag else ''}, seed {seed}", sizes["test"], "images",
                     "evaluate", lambda k=key: self._evaluate(protocol, POSE_METHOD, variant,
                                                              self.variant_params(protocol, variant),
                                                              {"checkpoint": self.ledger.outputs(k)["checkpoint"],
                                                               "device": self.device}))
        if nearest:
            params = {"train_samples": train_samples} if train_samples else {}
            self.add(self.key(protocol, "evaluate", "nearest-train", variant, _label(params)), "evaluate", protocol,
                     f"nearest-train on {variant}{f' [{_label(params)}]' if params else ''}", sizes["test"], "images",
                     "evaluate", lambda: self._evaluate(protocol, "nearest-train", variant,
                                                        self.variant_params(protocol, variant), params))

    def _paper_pose(self, protocol: str) -> None:
        from ..learn.resnet import cached_imagenet_weights

        if cached_imagenet_weights("resnet50") is None:
            if not any(PAPER_POSE_METHOD in line for line in self.not_run):
                self.not_run.append(f"{PAPER_POSE_METHOD} (the paper's pose model): torchvision's ImageNet "
                                    "weights of ResNet50 are not in torch's cache (copy resnet50-11ad3fa6.pth there)")
            return
        sizes = self.split_sizes(protocol)
        for variant in POSE_INPUTS:
            for seed in self.seeds:
                key = self.key(protocol, "train", PAPER_POSE_METHOD, variant, f"seed{seed}")
                self.add(key, "train", protocol, f"train {PAPER_POSE_METHOD} on {variant}, seed {seed}",
                         sizes["train"] + sizes["val"], "images", f"train:{PAPER_POSE_METHOD}",
                         lambda s=seed, v=variant: self._train(protocol, PAPER_POSE_METHOD, {}, None, s, v,
                                                               self.variant_params(protocol, v)))
                self.add(self.key(protocol, "evaluate", PAPER_POSE_METHOD, variant, f"seed{seed}"), "evaluate",
                         protocol, f"{PAPER_POSE_METHOD} on {variant}, seed {seed}", sizes["test"], "images",
                         "evaluate", lambda k=key, v=variant: self._evaluate(
                             protocol, PAPER_POSE_METHOD, v, self.variant_params(protocol, v),
                             {"checkpoint": self.ledger.outputs(k)["checkpoint"], "device": self.device}))

    def _curve(self, protocol: str) -> None:
        best = self.best_variant(protocol)
        sizes = [n for n in self.curve_sizes if n < self.split_sizes(protocol)["train"]]
        for variant in ("none", best):
            if variant is None:
                self.not_run.append("the learning curve on the best recovery variant: planned once every "
                                    f"{POSE_METHOD} row of {protocol} is scored (the next run, or later in this one)")
                continue
            for n in sizes:
                self._pose(protocol, variant, train_samples=n)

    def best_variant(self, protocol: str) -> str | None:
        """The recovery variant (not ``none``, not the oracle) with the lowest mean angular
        error of the pose recipe, seeds pooled; None until all of them are scored."""
        import numpy as np

        from ..bench.records import load_record

        means = {}
        for variant in POSE_INPUTS:
            if variant in ("none", "clean"):
                continue
            keys = [self.key(protocol, "evaluate", POSE_METHOD, variant, f"seed{s}") for s in self.seeds]
            if not all(self.ledger.done(k) for k in keys):
                return None
            means[variant] = np.mean([load_record(self.ledger.outputs(k)["record"])["metrics"]["angular_error"]
                                      ["mean"] for k in keys])
        return min(means, key=means.get) if means else None

    def epochs(self, protocol: str, samples: int, train_samples: int = 0) -> int:
        """Epochs (at least 1) of a training budget of ``samples`` on the dataset's train
        split, or a subset of ``train_samples`` (the split's actual size once it is made:
        an action reads it when it runs)."""
        return max(1, math.ceil(samples / max(train_samples or self.split_sizes(protocol)["train"], 1)))

    # --- the actions ------------------------------------------------------------------
    def _train(self, protocol: str, method: str, params: dict, epochs: int | None, seed: int, recovery: str,
               recovery_params: dict | None) -> dict:
        from ..learn.train import train

        if recovery_params is None:
            raise SpecError("reproduce", f"{method} on {recovery}", "the stage that trains that recovery first")
        upstream_gk = method == "gk-unet"
        result = train(method, self.folder(protocol), params=params, epochs=epochs, seed=seed,
                       recovery="none" if upstream_gk else recovery, recovery_params=recovery_params,
                       out=self.checkpoints, results=self.results, device=self.device, progress=self.progress,
                       noise=PROTOCOLS[protocol].noise)
        return {"paths": [str(result.best)], "checkpoint": str(result.best), "epochs": result.epochs,
                "best_epoch": result.best_epoch}

    def _evaluate(self, protocol: str, method: str, recovery: str | None, recovery_params: dict | None,
                  params: dict) -> dict:
        from ..bench.evaluate import evaluate

        if recovery_params is None:
            raise SpecError("reproduce", f"{method} on {recovery}", "the stage that trains that recovery first")
        pose = recovery is not None
        result = evaluate(method, self.folder(protocol), params=params, out=self.results, progress=self.progress,
                          noise=PROTOCOLS[protocol].noise,
                          **({"recovery": recovery, "recovery_params": recovery_params} if pose else {}))
        metrics = result.record["metrics"]
        summary = (f"mean {metrics['angular_error']['mean']:.3f} rad" if pose
                   else f"MSE {metrics['mse']['mean']:.3e}, SSIM {metrics['ssim']['mean']:.4f}")
        return {"paths": [str(result.record_path)], "record": str(result.record_path), "summary": summary}

    # --- estimates and the printed plan ---------------------------------------------------
    def estimate(self, stage: Stage) -> float:
        rate = self.ledger.rate(stage.rate) or RATES[stage.rate]
        return stage.units * rate

    def text(self) -> str:
        todo = [s for s in self.stages if not s.done]
        lines = [f"rsobench reproduce: {', '.join(self.specs)}; seeds {' '.join(map(str, self.seeds))}; "
                 f"device {self.device}; {len(self.stages) - len(todo)} of {len(self.stages)} stages done"]
        for protocol in self.specs:
            lines.append(f"  {protocol}: {PROTOCOLS[protocol].description} ({self.specs[protocol].dataset_id})")
        width = max((len(s.what) for s in self.stages), default=10)
        for s in self.stages:
            status = f"done in {_duration(s.seconds)}" if s.done else f"to do, ~{_duration(self.estimate(s))}"
            lines.append(f"  {s.protocol:9s} {s.kind:9s} {s.what:{width}s}  {s.units:>9,} {s.unit:8s} {status}")
        left = sum(self.estimate(s) for s in todo)
        lines.append(f"  to do: {len(todo)} stages, ~{_duration(left)} on this machine (estimates: measured rates "
                     "of finished stages, else 2-core figures)")
        lines += [f"  not run here: {line}" for line in self.not_run]
        return "\n".join(lines)


def frames(spec) -> int:
    """Frames of a spec: the grid's product, or the uniform count."""
    o = spec.orientations
    return math.prod(o.steps) if o.kind == "euler-grid" else o.count


def _renders_of(manifest_path: Path) -> str | None:
    import json

    try:
        return json.loads(manifest_path.read_text()).get("render_sha256")
    except ValueError:
        return None


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def reproduce(protocols: tuple[str, ...] = PROTOCOL_NAMES, seeds: int = 3, device: str = "auto",
              data: str | Path = "data", results: str | Path = "results-paper",
              checkpoints: str | Path = "checkpoints-paper", out: str | Path | None = None,
              grid: int = PAPER_GRID, specs: dict | None = None, plan_only: bool = False, progress: bool = True,
              curve_sizes: tuple[int, ...] = CURVE_SIZES, pose_samples: int | None = None,
              unet_samples: int | None = None, echo: Callable[[str], None] = print) -> ReproduceResult:
    """Run (or resume) the paper's study under ``protocols``, then write the report.

    Parameters
    ----------
    protocols : tuple of {"paper", "rsobench"}
    seeds : int
        Seeds ``0 .. seeds-1`` of every learned pose row (at least 1).
    device : {"auto", "cpu", "cuda"}
    data, results, checkpoints, out : path
        Datasets; records, the restored-image store and the ledger; training runs; the report
        and tables (by default ``leaderboard/paper``, or ``leaderboard/paper-grid<N>`` on a
        reduced grid). Grids can share ``data``, ``results`` and ``checkpoints``.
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
    echo : callable
        Where the plan and the progress lines go.
    """
    from ..learn.train import resolve_device

    start = time.perf_counter()
    for name in protocols:
        if name not in PROTOCOLS:
            raise SpecError("--protocol", name, f"one of {', '.join(PROTOCOLS)}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 100:
        raise SpecError("--seeds", seeds, "an integer from 1 to 100 (seeds 0 .. N-1)")
    resolve_device(device)
    specs = {p: (specs or {}).get(p) or protocol_spec(p, grid) for p in protocols}
    if out is None:
        out = Path("leaderboard") / ("paper" if grid == PAPER_GRID else f"paper-grid{grid}")
    scale = min(1.0, max(frames(s) for s in specs.values()) / PAPER_GRID ** 3)
    pose_samples = pose_samples or max(1, round(POSE_SAMPLES * scale))
    unet_samples = unet_samples or max(1, round(UNET_SAMPLES * scale))
    plan = Plan(specs, list(range(seeds)), device, Path(data), Path(results), Path(checkpoints), Path(out), progress,
                tuple(curve_sizes), pose_samples, unet_samples).build()
    echo(plan.text())
    result = ReproduceResult(not_run=list(plan.not_run))
    if plan_only:
        return result
    result.reused = [s.key for s in plan.stages if s.done]
    while True:
        todo = [s for s in plan.stages if not s.done]
        if not todo:
            break
        again = [s.key for s in todo if s.key in result.ran]
        if again:          # a stage whose outputs vanished as it finished: stop rather than loop
            raise RuntimeError(f"reproduce: stage {again[0]} ran but its outputs are missing")
        for i, stage in enumerate(todo, 1):
            t0 = time.perf_counter()
            left = sum(plan.estimate(s) for s in todo[i - 1:])      # the rates measured so far
            echo(f"[{i}/{len(todo)}] {stage.protocol}: {stage.what} (~{_duration(plan.estimate(stage))}; "
                 f"~{_duration(left)} left)")
            outputs = stage.action()
            seconds = time.perf_counter() - t0
            plan.ledger.finish(stage, outputs, seconds)
            result.ran.append(stage.key)
            echo(f"    done in {_duration(seconds)}" + (f": {outputs['summary']}" if outputs.get("summary") else ""))
        plan.build()                 # stages that the finished ones made possible (the curve's best variant)
        result.not_run = list(plan.not_run)
    report = Path(out) / "REPORT.md"
    if result.ran or not report.is_file():
        result.report = write_report(plan)
    else:
        result.report = report
    result.seconds = time.perf_counter() - start
    echo(f"reproduce: {len(result.ran)} stages run, {len(result.reused)} reused, in {_duration(result.seconds)}; "
         f"report: {result.report}")
    return result


def write_report(plan: Plan) -> Path:
    """The leaderboard tables of every protocol's records, the learning curve and
    ``REPORT.md`` (the findings) in ``plan.out``."""
    from .findings import write_findings
    from ..bench.leaderboard import build_leaderboard

    from .curve import write_learning_curve

    datasets = {p: plan.specs[p].dataset_id for p in plan.specs}
    build_leaderboard(plan.results, plan.out, datasets.values())
    if "rsobench" in plan.specs:
        write_learning_curve(plan.results, plan.out, datasets["rsobench"])
    stages = {s.key: plan.ledger.entries[s.key] for s in plan.stages if s.key in plan.ledger.entries}
    return write_findings(plan.results, plan.out, datasets, stages, plan.not_run,
                          {p: plan.folder(p) for p in plan.specs})
