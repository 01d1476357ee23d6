"""Training the learned recovery methods: ``rsobench train unet|gk-unet``.

The paper's recipe: MSE loss, Adam (lr 1e-3) inside Lookahead (k = 6, alpha = 0.5),
random perspective augmentation applied identically to input and target, the dataset's
train split for training and its val split for model selection, early stopping on the
val loss. ``unet`` learns from the degraded images, ``gk-unet`` from their
Golub-Kahan-Tikhonov(10) restorations, taken from the restored-image store
(:mod:`rsobench.methods.store`: computed once, reused by later runs). Targets are the
clean images on the photometric scale.

A run lives in ``<out>/<dataset_id>/<condition>/<label>/`` (label: ``unet-cpu``...):
``last.pt`` after every epoch, ``best.pt`` at the best val loss, ``log.csv`` (epoch,
train loss, val loss, val PSNR, seconds). Every random draw comes from a generator
seeded by (seed, epoch), and deterministic algorithms are on while training (with
``deterministic = true``, the default, also instead of oneDNN's convolutions, whose
rounding differs between processes), so a run killed at any moment and started again
with the same command resumes from ``last.pt`` and ends with the same weights, bit for
bit, as an uninterrupted run on the same CPU.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import load_baseline
from ..dataset.layout import load_images
from ..errors import SpecError, check_number
from ..files import atomic_write
from ..methods.store import method_label, restored_images, split_rows
from .checkpoint import load_checkpoint, save_checkpoint

LEARNED = {"unet": None, "gk-unet": ("gk-tikhonov", {"iterations": 10})}   # method -> input recovery
LOG_COLUMNS = ("epoch", "train_loss", "val_loss", "val_psnr", "seconds")


@dataclass(frozen=True)
class TrainSettings:
    """Everything that determines a training run (architecture, data, recipe, seed)."""

    preset: str
    base_filters: int
    depth: int
    residual: bool
    crop_px: int
    epochs: int
    batch_size: int
    loss: str
    lr: float
    lookahead_k: int
    lookahead_alpha: float
    perspective_p: float
    perspective_scale: float
    patience: int
    deterministic: bool
    seed: int

    def validate(self) -> None:
        self.model_config()            # base_filters, depth and residual: checked by UNetConfig
        check_number("crop_px", self.crop_px, 0, 4096, integer=True)
        if self.crop_px and self.crop_px % 2 ** self.depth:
            raise SpecError("crop_px", self.crop_px, f"0 (full frames) or a multiple of 2**depth = {2 ** self.depth}")
        check_number("--epochs", self.epochs, 1, 100_000, integer=True)
        check_number("--batch-size", self.batch_size, 1, 4096, integer=True)
        if self.loss != "mse":
            raise SpecError("loss", self.loss, "'mse' (the paper's)")
        check_number("lr", self.lr, 1e-8, 1.0)
        check_number("lookahead_k", self.lookahead_k, 1, 1000, integer=True)
        check_number("lookahead_alpha", self.lookahead_alpha, 0.0, 1.0)
        check_number("perspective_p", self.perspective_p, 0.0, 1.0)
        check_number("perspective_scale", self.perspective_scale, 0.0, 0.9)
        check_number("patience", self.patience, 1, 100_000, integer=True)
        check_number("--seed", self.seed, 0, 2**63 - 1, integer=True)
        if not isinstance(self.deterministic, bool):
            raise SpecError("deterministic", self.deterministic, "true or false")

    def model_config(self):
        from .unet import UNetConfig

        return UNetConfig(base_filters=self.base_filters, depth=self.depth, residual=self.residual)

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
    best_val_loss: float
    stopped_early: bool
    resumed_from: int


def check_learned(method: str) -> None:
    if method not in LEARNED:
        raise SpecError("method", method, f"a learned recovery method: {', '.join(LEARNED)}")


def train_settings(method: str, params: dict | None = None, epochs: int | None = None,
                   batch_size: int | None = None, seed: int = 0) -> TrainSettings:
    """The settings of a run: the preset's and the recipe's defaults from
    ``baselines/<method>.toml``, overridden by ``params`` and the options."""
    check_learned(method)
    baseline = load_baseline(method)
    params = {**baseline.params, **(params or {})}
    preset = params.pop("preset")
    if preset not in baseline.presets:
        raise SpecError("preset", preset, f"one of {', '.join(baseline.presets)}")
    values = {**baseline.presets[preset], **baseline.train, "seed": seed}
    allowed = [f.name for f in fields(TrainSettings) if f.name not in ("preset", "seed")]
    for key, value in params.items():
        if key not in allowed:
            raise SpecError(f"--param {key}", value, f"one of preset, {', '.join(allowed)}")
        values[key] = value
    if epochs is not None:
        values["epochs"] = epochs
    if batch_size is not None:
        values["batch_size"] = batch_size
    settings = TrainSettings(preset=preset, **values)
    settings.validate()
    return settings


def changed_settings(method: str, settings: dict) -> dict:
    """The settings of a run (a dict of :class:`TrainSettings` fields) that differ from its
    preset's defaults with seed 0; ``epochs`` does not count (a run may be extended)."""
    defaults = asdict(train_settings(method, {"preset": settings["preset"]}))
    return {k: v for k, v in settings.items() if k not in ("epochs", "preset") and defaults[k] != v}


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


def _epoch_generator(seed: int, epoch: int):
    import torch

    state = np.random.SeedSequence(seed, spawn_key=(epoch,)).generate_state(2, np.uint64)
    return torch.Generator().manual_seed(int(state[0] % 2**63))


def _centroids(clean: np.ndarray) -> np.ndarray:
    """(N, 2) intensity centroids (row, column) of clean images: where the object is."""
    weights = np.clip(clean, 0, None).astype(np.float64)
    total = weights.sum(axis=(1, 2))
    h, w = clean.shape[1:]
    rows = (weights.sum(axis=2) * np.arange(h)).sum(axis=1) / np.where(total > 0, total, 1)
    cols = (weights.sum(axis=1) * np.arange(w)).sum(axis=1) / np.where(total > 0, total, 1)
    rows[total <= 0], cols[total <= 0] = h / 2, w / 2
    return np.stack([rows, cols], axis=1)


def training_batch(inputs, targets, centroids, index, settings: TrainSettings, generator):
    """One batch: crops near the object (``crop_px``), then the same random perspective
    for input and target (the input's border filled with its median, the sky; the
    target's with 0)."""
    import torch
    import torchvision.transforms.v2.functional as TF

    x, y = inputs[index], targets[index]
    n, h, w = x.shape
    size_y, size_x = (min(settings.crop_px, h), min(settings.crop_px, w)) if settings.crop_px else (h, w)
    jitter = torch.rand((n, 2), generator=generator) - 0.5
    xs, ys = [], []
    for k in range(n):
        cy, cx = centroids[index[k]]
        y0 = int(np.clip(round(cy - size_y / 2 + jitter[k, 0].item() * size_y / 2), 0, h - size_y))
        x0 = int(np.clip(round(cx - size_x / 2 + jitter[k, 1].item() * size_x / 2), 0, w - size_x))
        pair = torch.stack([x[k, y0:y0 + size_y, x0:x0 + size_x], y[k, y0:y0 + size_y, x0:x0 + size_x]])
        draws = torch.rand(9, generator=generator)
        if draws[0].item() < settings.perspective_p:
            dy, dx = settings.perspective_scale * size_y / 2, settings.perspective_scale * size_x / 2
            start = [[0, 0], [size_x - 1, 0], [size_x - 1, size_y - 1], [0, size_y - 1]]
            sign = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
            end = [[int(round(px + sx * draws[1 + 2 * i].item() * dx)),
                    int(round(py + sy * draws[2 + 2 * i].item() * dy))]
                   for i, ((px, py), (sx, sy)) in enumerate(zip(start, sign))]
            pair = TF.perspective(pair, start, end, fill=[float(pair[0].median()), 0.0])
        xs.append(pair[0])
        ys.append(pair[1])
    return torch.stack(xs)[:, None], torch.stack(ys)[:, None]


def _inputs(method: str, folder: Path, rows, split: str, condition: str, results: Path, progress: bool):
    """The training inputs of a split: degraded images (unet) or their GK restorations
    from the store (gk-unet), and a description for the checkpoint."""
    upstream = LEARNED[method]
    if upstream is None:
        return load_images(folder, rows.degraded_path), {"recovery": "none", "params": {}}
    name, params = upstream
    restored = restored_images(folder, name, split, condition, params, results, progress=progress)
    if restored.entry["failed"]:
        raise SpecError(f"{name} on {split}", f"{restored.entry['failed']} failed images",
                        "a recovery that restores every training image")
    return restored.images, {"recovery": name, "params": restored.entry["key"]["params"],
                             "images_sha256": restored.sha256}


def train(method: str, dataset: str | Path, condition: str | None = None, params: dict | None = None,
          epochs: int | None = None, batch_size: int | None = None, out: str | Path = "checkpoints",
          device: str = "auto", seed: int = 0, progress: bool = True, results: str | Path = "results") -> TrainResult:
    """Train ``unet`` or ``gk-unet`` on a dataset's train split, selecting on val.

    Parameters
    ----------
    method : {"unet", "gk-unet"}
    dataset : path
        A finished dataset folder.
    condition : str, optional
        Degradation condition (default: the dataset's first).
    params : dict, optional
        ``preset`` and any setting of :class:`TrainSettings` over ``baselines/<method>.toml``.
    epochs, batch_size : int, optional
        Over the preset's.
    out : path
        Checkpoint folder (the run goes to ``<out>/<dataset_id>/<condition>/<label>/``).
    device : {"auto", "cpu", "cuda"}
    seed : int
        Seeds the initial weights, the batch order, the crops and the augmentation.
    results : path
        Results folder whose restored-image store gives gk-unet its inputs.
    """
    import torch
    from tqdm.auto import tqdm

    from .lookahead import Lookahead
    from .unet import UNet

    settings = train_settings(method, params, epochs, batch_size, seed)
    torch_device = resolve_device(device)
    folder = Path(dataset)
    manifest, condition, train_rows = split_rows(folder, condition, "train")
    _, _, val_rows = split_rows(folder, condition, "val")
    train_x, input_info = _inputs(method, folder, train_rows, "train", condition, Path(results), progress)
    val_x, _ = _inputs(method, folder, val_rows, "val", condition, Path(results), progress)
    train_y = load_images(folder, train_rows.clean_path)
    val_y = load_images(folder, val_rows.clean_path)
    centroids = _centroids(train_y)

    run_dir = Path(out) / manifest["dataset_id"] / condition / run_label(method, settings)
    last_path, best_path, log_path = run_dir / "last.pt", run_dir / "best.pt", run_dir / "log.csv"
    provenance = {"method": method, "dataset": {"dataset_id": manifest["dataset_id"],
                                                "spec_sha256": manifest["spec_sha256"]},
                  "condition": condition, "split_sizes": {"train": len(train_rows), "val": len(val_rows)},
                  "input": input_info}

    model = _initial_model(UNet, settings)
    optimizer = Lookahead(torch.optim.Adam(model.parameters(), lr=settings.lr), k=settings.lookahead_k,
                          alpha=settings.lookahead_alpha)
    state = {"epoch": 0, "best_epoch": 0, "best_val_loss": math.inf, "stale_epochs": 0, "val_curve": []}
    resumed_from = 0
    if last_path.exists():
        previous = load_checkpoint(last_path, "checkpoint", method)
        _check_resumable(previous, provenance, settings, last_path)
        model.load_state_dict(previous["model_state"])
        optimizer.load_state_dict(previous["optimizer_state"])
        state = {k: previous[k] for k in state}
        resumed_from = state["epoch"]
    model.to(torch_device)
    _move_optimizer(optimizer, torch_device)

    x_train, y_train = torch.from_numpy(train_x), torch.from_numpy(train_y)
    saved_flags = torch.are_deterministic_algorithms_enabled(), torch.backends.mkldnn.enabled
    torch.use_deterministic_algorithms(True, warn_only=True)
    # oneDNN's CPU convolutions round differently from one process to another (measured:
    # val losses 1e-9 apart after a resume); torch's own kernels do not, at ~2.3x the time
    torch.backends.mkldnn.enabled = not settings.deterministic
    try:
        while state["epoch"] < settings.epochs and state["stale_epochs"] < settings.patience:
            epoch = state["epoch"] + 1
            t0 = time.perf_counter()
            generator = _epoch_generator(settings.seed, epoch)
            order = torch.randperm(len(x_train), generator=generator)
            model.train()
            total, seen = 0.0, 0
            bar = tqdm(total=len(order), desc=f"{method} epoch {epoch}/{settings.epochs}", unit="image",
                       disable=not progress, dynamic_ncols=True)
            try:
                for start in range(0, len(order), settings.batch_size):
                    index = order[start:start + settings.batch_size].numpy()
                    x, y = training_batch(x_train, y_train, centroids, index, settings, generator)
                    x, y = x.to(torch_device), y.to(torch_device)
                    loss = torch.nn.functional.mse_loss(model(x), y)
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    total += loss.item() * len(index)
                    seen += len(index)
                    bar.update(len(index))
                    bar.set_postfix(loss=f"{total / seen:.3e}",
                                    img_s=f"{seen / (time.perf_counter() - t0):.1f}")
            finally:
                bar.close()
            torch.backends.mkldnn.enabled = saved_flags[1]      # inference: the weights are not touched
            val_loss, val_psnr = evaluate_loss(model, val_x, val_y, torch_device, settings.batch_size)
            torch.backends.mkldnn.enabled = not settings.deterministic
            seconds = time.perf_counter() - t0
            state["val_curve"] = [*state["val_curve"], {"epoch": epoch, "train_loss": total / seen,
                                                        "val_loss": val_loss, "val_psnr": val_psnr,
                                                        "seconds": seconds}]
            state["epoch"] = epoch
            improved = val_loss < state["best_val_loss"]
            if improved:
                state.update(best_epoch=epoch, best_val_loss=val_loss, stale_epochs=0)
            else:
                state["stale_epochs"] += 1
            checkpoint = {**provenance, "model_config": settings.model_config().to_dict(),
                          "model_state": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                          "optimizer_state": _cpu(optimizer.state_dict()), **state,
                          "settings": asdict(settings),
                          "versions": {"rsobench": __version__, "torch": str(torch.__version__)},
                          "device": str(torch_device)}
            if improved:
                save_checkpoint(best_path, checkpoint)
            save_checkpoint(last_path, checkpoint)
            _write_log(log_path, state["val_curve"])
    finally:
        torch.use_deterministic_algorithms(saved_flags[0])
        torch.backends.mkldnn.enabled = saved_flags[1]
    return TrainResult(run_dir, best_path, last_path, log_path, state["epoch"], state["best_epoch"],
                       state["best_val_loss"], state["stale_epochs"] >= settings.patience, resumed_from)


def _initial_model(unet_class, settings: TrainSettings):
    """The network with weights drawn from ``settings.seed`` (the global RNG is restored)."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed)
        return unet_class(settings.model_config())


def evaluate_loss(model, inputs: np.ndarray, targets: np.ndarray, device, batch_size: int) -> tuple[float, float]:
    """Mean MSE and mean PSNR (data_range 1) over full frames, without gradients."""
    import torch

    model.eval()
    errors = []
    with torch.no_grad():
        for start in range(0, len(inputs), batch_size):
            x = torch.from_numpy(inputs[start:start + batch_size])[:, None].to(device)
            y = torch.from_numpy(targets[start:start + batch_size])[:, None].to(device)
            errors.append(((model(x) - y) ** 2).mean(dim=(1, 2, 3)).cpu().numpy())
    errors = np.concatenate(errors).astype(np.float64)
    return float(errors.mean()), float(np.mean(10 * np.log10(1.0 / np.maximum(errors, 1e-30))))


def _check_resumable(previous: dict, provenance: dict, settings: TrainSettings, path: Path) -> None:
    """A ``last.pt`` must be of this very run (dataset, condition, inputs, settings)."""
    theirs = {k: previous.get(k) for k in ("dataset", "condition", "split_sizes")}
    ours = {k: provenance[k] for k in ("dataset", "condition", "split_sizes")}
    same_settings = {k: v for k, v in previous.get("settings", {}).items() if k != "epochs"} == settings.identity()
    if theirs != ours or not same_settings or previous.get("input", {}).get("recovery") != \
            provenance["input"]["recovery"]:
        raise SpecError("--out", str(path.parent), "a folder without another run's checkpoint: this last.pt is of "
                                                   "other data or settings; remove it or choose another --out")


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


def _write_log(path: Path, curve: list[dict]) -> None:
    lines = [",".join(LOG_COLUMNS)] + [",".join(f"{row[c]:.6g}" if c != "epoch" else str(row[c]) for c in LOG_COLUMNS)
                                      for row in curve]
    atomic_write(path, lambda tmp: tmp.write_text("\n".join(lines) + "\n"))
