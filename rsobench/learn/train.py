"""Training the learned methods: ``rsobench train unet|gk-unet|resnet18-svd|resnet50-svd``.

One loop (:func:`fit`) serves both tasks: Adam inside Lookahead (k = 6, alpha = 0.5 by
default, the paper's), batches drawn from a generator seeded by (seed, epoch), model
selection and early stopping on a val metric (lower is better), and checkpoints after
every epoch. What a method trains on, its loss and its val metric are a *job*:

- :class:`rsobench.learn.recovery.RecoveryJob` (``unet``, ``gk-unet``): MSE against the
  clean images, selected on the val MSE;
- :class:`rsobench.learn.pose.PoseJob` (``resnet18-svd``, ``resnet50-svd``): the
  rotation loss against the labels ``R``, selected on the val mean angular error, on the
  output of a recovery method (``recovery``), taken from the restored-image store.

A run lives in ``<out>/<dataset_id>/<condition>/<label>/`` (recovery) or
``<out>/<dataset_id>/<condition>/pose/<recovery_label>/<label>/`` (pose), where the label
is ``<method>-<preset>`` with a hash of the settings that differ from the preset's:
``last.pt`` after every epoch, ``best.pt`` at the best val metric, ``log.csv`` (one row
per epoch). A finished run can be extended (more epochs, the same settings otherwise)
from its ``last.pt``; one that holds the weights alone, without the optimiser's state,
ends a run that is finished and is refused for one that must go on. Every random draw
comes from a generator seeded by (seed, epoch) and deterministic algorithms are on while
training (with ``deterministic = true`` also instead of oneDNN's convolutions, whose
rounding may differ between processes), so a run killed at any moment and started again
with the same command resumes from ``last.pt`` and ends with the same weights, bit for
bit, as an uninterrupted run on the same CPU.

Three settings make a step cheaper without changing the recipe: ``precision = "bf16"``
runs the forward pass and the loss under a bfloat16 autocast (the weights, their
gradients and Adam stay in float32, and the losses are taken in float32: the pose head's
SVD outside the autocast), ``channels_last`` keeps activations and weights in NHWC, and
``fused_adam`` takes Adam's step in one fused kernel. ``precision = "fp32"``,
``channels_last = false`` and ``fused_adam = false`` are the path from before them, bit
for bit (``LATER_SETTINGS``: also what a checkpoint or a baseline file without them
ran). The val pass stays in float32, so its figures are what ``rsobench evaluate`` gives.
"""

from __future__ import annotations

import importlib
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import load_baseline
from ..errors import SpecError, check_number
from ..files import atomic_write
from ..methods.store import method_label
from .checkpoint import load_checkpoint, save_checkpoint

JOBS = {"unet": "rsobench.learn.recovery:RecoveryJob", "gk-unet": "rsobench.learn.recovery:RecoveryJob",
        "resnet18-svd": "rsobench.learn.pose:PoseJob", "resnet50-svd": "rsobench.learn.pose:PoseJob"}
LR_SCHEDULES = ("constant", "cosine", "onecycle")
ONECYCLE_WARMUP = 0.3          # share of the steps that warm the lr up (Smith & Topin 2019's default)
ONECYCLE_DIV = 25.0            # the warm-up starts at lr / 25
NOT_IN_LABEL = ("epochs", "preset", "weights_file")   # a run may be extended; a file is named by its sha256
PRECISIONS = ("fp32", "bf16", "auto")
# settings newer than some checkpoints and baseline files: what a run did before they existed
LATER_SETTINGS = {"precision": "fp32", "channels_last": False, "fused_adam": False}


@dataclass(frozen=True)
class TrainSettings:
    """What every training run has: the data crop, the recipe and the seed. Each job
    adds its architecture (:class:`~rsobench.learn.recovery.UNetSettings`,
    :class:`~rsobench.learn.pose.PoseSettings`)."""

    preset: str
    crop_px: int
    epochs: int
    batch_size: int
    lr: float
    lr_schedule: str
    lookahead_k: int
    lookahead_alpha: float
    patience: int
    deterministic: bool
    precision: str
    channels_last: bool
    fused_adam: bool
    seed: int

    def validate(self) -> None:
        check_number("crop_px", self.crop_px, 0, 4096, integer=True)
        check_number("--epochs", self.epochs, 1, 100_000, integer=True)
        check_number("--batch-size", self.batch_size, 1, 4096, integer=True)
        check_number("lr", self.lr, 1e-8, 1.0)
        if self.lr_schedule not in LR_SCHEDULES:
            raise SpecError("lr_schedule", self.lr_schedule, f"one of {', '.join(LR_SCHEDULES)}")
        check_number("lookahead_k", self.lookahead_k, 1, 1000, integer=True)
        check_number("lookahead_alpha", self.lookahead_alpha, 0.0, 1.0)
        check_number("patience", self.patience, 1, 100_000, integer=True)
        check_number("--seed", self.seed, 0, 2**63 - 1, integer=True)
        if not isinstance(self.deterministic, bool):
            raise SpecError("deterministic", self.deterministic, "true or false")
        if self.precision not in PRECISIONS:
            raise SpecError("precision", self.precision, "'fp32' (float32 throughout), 'bf16' (bfloat16 autocast "
                                                         "of the forward pass; weights, optimiser and loss in float32) "
                                                         "or 'auto' (bf16 where the device computes it natively)")
        for name in ("channels_last", "fused_adam"):
            if not isinstance(getattr(self, name), bool):
                raise SpecError(name, getattr(self, name), "true or false")

    def identity(self) -> dict:
        """What a resumed run must share with the run it continues (all but ``epochs``)."""
        return {k: v for k, v in asdict(self).items() if k != "epochs"}


@dataclass(frozen=True)
class TrainResult:
    """Where a training run wrote, and how it ended."""

    folder: Path
    best: Path
    last: Path
    log: Path
    epochs: int
    best_epoch: int
    selection: str            # the val metric of model selection (val_loss, val_angular_error)
    best_val: float
    stopped_early: bool
    resumed_from: int
    precision: str            # what the forward passes computed in: fp32 or bf16 (:func:`precision_on`)
    device: str               # where it trained: cpu, cuda:0
    prepare_seconds: float = 0.0   # making the job's inputs: restoring its splits where the store lacked them


def job_class(method: str):
    """The training job of a learned method (SpecError for any other name)."""
    if method not in JOBS:
        raise SpecError("method", method, f"a learned method: {', '.join(JOBS)}")
    module, _, name = JOBS[method].partition(":")
    return getattr(importlib.import_module(module), name)


def train_settings(method: str, params: dict | None = None, epochs: int | None = None,
                   batch_size: int | None = None, seed: int = 0) -> TrainSettings:
    """The settings of a run: the preset's and the recipe's defaults from
    ``baselines/<method>.toml``, overridden by ``params`` and the options."""
    settings_class = job_class(method).settings_class
    baseline = load_baseline(method)
    params = {"preset": baseline.params["preset"], **(params or {})}       # other [params] are the method's
    preset = params.pop("preset")
    if preset not in baseline.presets:
        raise SpecError("preset", preset, f"one of {', '.join(baseline.presets)}")
    values = {**LATER_SETTINGS, **baseline.presets[preset], **baseline.train, "seed": seed}
    allowed = [f.name for f in fields(settings_class) if f.name not in ("preset", "seed")]
    for key, value in params.items():
        if key not in allowed:
            raise SpecError(f"--param {key}", value, f"one of preset, {', '.join(allowed)}")
        values[key] = value
    if epochs is not None:
        values["epochs"] = epochs
    if batch_size is not None:
        values["batch_size"] = batch_size
    try:
        settings = settings_class(preset=preset, **values)
    except TypeError as exc:            # a baseline file without a setting the job needs
        raise SpecError(f"baselines/{method}.toml", preset, f"every setting of {settings_class.__name__} "
                                                            f"({exc})") from None
    settings.validate()
    return settings


def changed_settings(method: str, settings: dict) -> dict:
    """The settings of a run (a dict of its settings' fields) that differ from its
    preset's defaults with seed 0; ``epochs`` and ``weights_file`` do not count."""
    defaults = asdict(train_settings(method, {"preset": settings["preset"]}))
    return {k: v for k, v in settings.items() if k not in NOT_IN_LABEL and defaults.get(k) != v}


def run_label(method: str, settings: TrainSettings) -> str:
    """``<method>-<preset>``, with a hash of the settings that differ from the preset's
    (a second seed is a second run)."""
    return method_label(method, {"preset": settings.preset, **changed_settings(method, asdict(settings))})


def resolve_device(device: str):
    """``auto`` (CUDA when there is a GPU), ``cpu`` or ``cuda`` as a torch device."""
    import torch

    if device not in ("auto", "cpu", "cuda") and not str(device).startswith("cuda:"):
        raise SpecError("--device", device, "auto, cpu or cuda")
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise SpecError("--device", device, "auto or cpu: torch sees no CUDA device here")
    return torch.device(device)


def epoch_generator(seed: int, epoch: int):
    """The torch generator of one epoch's draws (batch order, crops, augmentation)."""
    import torch

    state = np.random.SeedSequence(seed, spawn_key=(epoch,)).generate_state(2, np.uint64)
    return torch.Generator().manual_seed(int(state[0] % 2**63))


def scheduled_lr(settings: TrainSettings, progress: float) -> float:
    """The learning rate at ``progress`` (finished steps / all steps, in [0, 1)): ``lr``
    throughout (``constant``, the paper's); from ``lr`` down along half a cosine
    (``cosine``; Loshchilov & Hutter 2017, without restarts); or ``onecycle`` (Smith &
    Topin 2019): up from ``lr / 25`` to ``lr`` along half a cosine over the first 30% of
    the steps, then down along half a cosine towards 0. It depends on the step alone,
    so a resumed run continues the same schedule."""
    if settings.lr_schedule == "constant":
        return settings.lr
    if settings.lr_schedule == "cosine":
        return 0.5 * settings.lr * (1 + math.cos(math.pi * progress))
    if progress < ONECYCLE_WARMUP:
        start = settings.lr / ONECYCLE_DIV
        return start + (settings.lr - start) * 0.5 * (1 - math.cos(math.pi * progress / ONECYCLE_WARMUP))
    return 0.5 * settings.lr * (1 + math.cos(math.pi * (progress - ONECYCLE_WARMUP) / (1 - ONECYCLE_WARMUP)))


def precision_on(settings: TrainSettings, device) -> str:
    """The precision a run computes in on ``device``: ``fp32`` or ``bf16`` as set, and for
    ``auto`` bf16 where the device computes bfloat16 natively (:func:`rsobench.machine.native_bf16`:
    a CUDA GPU that supports it, a CPU with AVX-512 BF16 or AMX), else fp32. Elsewhere
    bfloat16 is emulated: a U-Net step of the cpu preset was 7.4x slower than in float32 on
    an AVX2 CPU (``benchmarks/bench_bf16_step.py``), where it is 2.3x faster on AVX-512 BF16."""
    from ..machine import native_bf16

    if settings.precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return settings.precision


def autocast(settings: TrainSettings, device):
    """The autocast of a run's training forward passes: bfloat16 where :func:`precision_on`
    says bf16 (weights, gradients and the optimiser stay in float32), none for fp32."""
    import torch

    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision_on(settings, device) == "bf16")


def seeded_model(build, seed: int):
    """``build()`` with the initial weights drawn from ``seed`` (the global RNG is restored)."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def train(method: str, dataset: str | Path, condition: str | None = None, params: dict | None = None,
          epochs: int | None = None, batch_size: int | None = None, out: str | Path = "checkpoints",
          device: str = "auto", seed: int = 0, progress: bool = True, results: str | Path = "results",
          recovery: str = "none", recovery_params: dict | None = None, noise: str = "estimated") -> TrainResult:
    """Train a learned method on a dataset's train split, selecting on val.

    Parameters
    ----------
    method : {"unet", "gk-unet", "resnet18-svd", "resnet50-svd"}
    dataset : path
        A finished dataset folder.
    condition : str, optional
        Degradation condition (default: the dataset's first).
    params : dict, optional
        ``preset`` and any setting of the method's settings over ``baselines/<method>.toml``.
    epochs, batch_size : int, optional
        Over the preset's.
    out : path
        Checkpoint folder (see the module docstring for the run folder).
    device : {"auto", "cpu", "cuda"}
    seed : int
        Seeds the initial weights, the batch order, the crops and the augmentation.
    results : path
        Results folder whose restored-image store gives gk-unet and the pose methods
        their inputs.
    recovery, recovery_params : str, dict
        Pose methods: the recovery method whose output they learn from (``none``: the
        degraded images). ``gk-unet``: ``recovery_params`` are those of its
        Golub-Kahan-Tikhonov input (default ``iterations = 10``).
    noise : {"estimated", "oracle"}
        The noise figure of the recovery that makes the training inputs (the store's
        ``noise``; evaluate the run with the same).
    """
    from ..methods.store import NOISE_MODES

    if noise not in NOISE_MODES:
        raise SpecError("--noise", noise, f"one of {', '.join(NOISE_MODES)}")
    settings = train_settings(method, params, epochs, batch_size, seed)
    start = time.perf_counter()
    job = job_class(method)(method, settings, Path(dataset), condition, Path(results), resolve_device(device),
                            progress, recovery, dict(recovery_params or {}), noise)
    prepared = time.perf_counter() - start
    return replace(fit(job, job.run_dir(Path(out), run_label(method, settings)), progress), prepare_seconds=prepared)


def fit(job, run_dir: Path, progress: bool = True) -> TrainResult:
    """The training loop of any job, with checkpoints, resume and early stopping.

    A job has ``method``, ``settings``, ``device``, ``model`` (the whole network, initial
    weights), ``trainable`` (the module whose parameters are optimised: the model, or
    only its head on frozen features), ``provenance`` (dataset, condition, split sizes,
    inputs), ``manifest`` (of the training dataset: its frame size goes into the
    checkpoint), ``model_config``, ``train_size``, ``selection`` and ``log_columns`` (the keys
    ``validate`` returns), and the methods ``batches(generator)`` (yields (x, y) on the
    device), ``loss(x, y)`` and ``validate()``.
    """
    import torch
    from tqdm.auto import tqdm

    from .lookahead import Lookahead

    settings, device = job.settings, job.device
    last_path, best_path, log_path = run_dir / "last.pt", run_dir / "best.pt", run_dir / "log.csv"
    adam = torch.optim.Adam(job.trainable.parameters(), lr=settings.lr, fused=settings.fused_adam or None)
    optimizer = Lookahead(adam, k=settings.lookahead_k, alpha=settings.lookahead_alpha)
    state = {"epoch": 0, "best_epoch": 0, "best_val": math.inf, "stale_epochs": 0, "val_curve": []}
    resumed_from = 0
    if last_path.exists():
        previous = load_checkpoint(last_path, "checkpoint", job.method)
        _check_resumable(previous, job.provenance, settings, last_path, job.method, precision_on(settings, device))
        job.model.load_state_dict(previous["model_state"])
        state = {k: previous[k] for k in state}
        if "optimizer_state" in previous:
            optimizer.load_state_dict(previous["optimizer_state"])
        elif not _finished(state, settings):      # weights alone (a best.pt copied, a file slimmed to save disk)
            raise SpecError("--out", str(last_path), "a last.pt that holds the optimiser's state, to resume or extend "
                                                     "the run bit for bit (this one has the weights alone: remove it "
                                                     "to train again)")
        resumed_from = state["epoch"]
    job.model.to(device)
    if settings.channels_last:           # NHWC, oneDNN's own layout: no reorder around each convolution
        job.model.to(memory_format=torch.channels_last)
    _move_optimizer(optimizer, device)

    saved_flags = torch.are_deterministic_algorithms_enabled(), torch.backends.mkldnn.enabled
    torch.use_deterministic_algorithms(True, warn_only=True)
    # oneDNN's CPU convolutions may round differently from one process to another
    # (measured for the U-Net: val losses 1e-9 apart after a resume); torch's own do not
    torch.backends.mkldnn.enabled = not settings.deterministic
    try:
        while not _finished(state, settings):
            epoch = state["epoch"] + 1
            t0 = time.perf_counter()
            steps = math.ceil(job.train_size / settings.batch_size)
            job.trainable.train()
            total, seen = 0.0, 0
            bar = tqdm(total=job.train_size, desc=f"{job.method} epoch {epoch}/{settings.epochs}", unit="image",
                       disable=not progress, dynamic_ncols=True)
            try:
                for step, (x, y) in enumerate(job.batches(epoch_generator(settings.seed, epoch))):
                    for group in optimizer.optimizer.param_groups:
                        group["lr"] = scheduled_lr(settings, (epoch - 1 + step / steps) / settings.epochs)
                    if settings.channels_last and x.dim() == 4:
                        x = x.contiguous(memory_format=torch.channels_last)
                    with autocast(settings, device):
                        loss = job.loss(x, y)             # in float32: the jobs' losses cast their outputs
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    total += loss.item() * len(x)
                    seen += len(x)
                    bar.update(len(x))
                    bar.set_postfix(loss=f"{total / seen:.3e}", img_s=f"{seen / (time.perf_counter() - t0):.1f}")
            finally:
                bar.close()
            torch.backends.mkldnn.enabled = saved_flags[1]      # inference: the weights are not touched
            job.model.eval()
            scores = job.validate()         # in float32 (its figures are what rsobench evaluate would give)
            torch.backends.mkldnn.enabled = not settings.deterministic
            row = {"epoch": epoch, "train_loss": total / seen, **scores, "seconds": time.perf_counter() - t0}
            state["val_curve"] = [*state["val_curve"], row]
            state["epoch"] = epoch
            improved = scores[job.selection] < state["best_val"]
            if improved:
                state.update(best_epoch=epoch, best_val=scores[job.selection], stale_epochs=0)
            else:
                state["stale_epochs"] += 1
            checkpoint = {**job.provenance, "model_config": job.model_config,
                          "frame_size": [job.manifest["camera"]["height"], job.manifest["camera"]["width"]],
                          "model_state": {k: v.detach().cpu() for k, v in job.model.state_dict().items()},
                          "optimizer_state": _cpu(optimizer.state_dict()), **state, "selection": job.selection,
                          "settings": asdict(settings),
                          "versions": {"rsobench": __version__, "torch": str(torch.__version__)},
                          "device": str(device), "precision_ran": precision_on(settings, device)}
            if improved:           # for inference: the optimiser's state (2/3 of a ResNet's file) stays in last.pt
                save_checkpoint(best_path, {k: v for k, v in checkpoint.items() if k != "optimizer_state"})
            save_checkpoint(last_path, checkpoint)
            _write_log(log_path, ("epoch", "train_loss", *job.log_columns, "seconds"), state["val_curve"])
    finally:
        torch.use_deterministic_algorithms(saved_flags[0])
        torch.backends.mkldnn.enabled = saved_flags[1]
    return TrainResult(run_dir, best_path, last_path, log_path, state["epoch"], state["best_epoch"], job.selection,
                       state["best_val"], state["stale_epochs"] >= settings.patience, resumed_from,
                       precision_on(settings, device), str(device))


def _check_resumable(previous: dict, provenance: dict, settings: TrainSettings, path: Path, method: str,
                     precision: str) -> None:
    """A ``last.pt`` must be of this very run (dataset, condition, inputs, settings), and
    go on in the precision it ran in (``precision``: :func:`precision_on` here; an ``auto``
    run is not continued in float32 on a machine without native bfloat16, nor the other
    way). A setting that the checkpoint predates counts as what the run did before the
    setting existed: its value in ``LATER_SETTINGS`` (e.g. ``precision = "fp32"``), else the
    preset's default."""
    same_data = all(previous.get(k) == v for k, v in provenance.items() if k != "method")
    defaults = asdict(train_settings(method, {"preset": settings.preset}, seed=settings.seed))
    ran = {k: v for k, v in {**defaults, **LATER_SETTINGS, **previous.get("settings", {})}.items() if k != "epochs"}
    if not same_data or ran != settings.identity():
        other = [f"{k} = {v!r}" for k, v in ran.items() if settings.identity().get(k) != v]
        named = f" ({', '.join(other)} there)" if other else ""
        raise SpecError("--out", str(path.parent), f"a folder without another run's checkpoint: this last.pt is of "
                                                   f"other data or settings{named}; remove it or choose another --out")
    ran_in = previous.get("precision_ran", previous.get("settings", {}).get("precision", "fp32"))
    if ran_in != precision:
        raise SpecError("--out", str(path.parent), f"a run that goes on in the precision it ran in: this last.pt "
                                                   f"trained in {ran_in} and this machine would go on in {precision}; "
                                                   "continue it on a machine like the first, or remove it to train "
                                                   "again")


def _finished(state: dict, settings) -> bool:
    """All epochs run, or stopped early (``patience`` epochs without a better val metric)."""
    return state["epoch"] >= settings.epochs or state["stale_epochs"] >= settings.patience


def _move_optimizer(optimizer, device) -> None:
    for state in optimizer.optimizer.state.values():
        for key, value in state.items():
            if hasattr(value, "to"):
                state[key] = value.to(device)
    optimizer.slow = [[s.to(device) for s in group] for group in optimizer.slow]


def _cpu(value):
    """A state dict with every tensor on the CPU (checkpoints load anywhere)."""
    if hasattr(value, "detach"):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: _cpu(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_cpu(v) for v in value]
    return value


def _write_log(path: Path, columns: tuple[str, ...], curve: list[dict]) -> None:
    lines = [",".join(columns)] + [",".join(f"{row[c]:.6g}" if c != "epoch" else str(row[c]) for c in columns)
                                   for row in curve]
    atomic_write(path, lambda tmp: tmp.write_text("\n".join(lines) + "\n"))
