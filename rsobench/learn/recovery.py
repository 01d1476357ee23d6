"""The learned recovery methods: training ``unet`` and ``gk-unet``, and running them.

Training (:class:`RecoveryJob`, run by :func:`rsobench.learn.train.train`) follows the
paper's recipe: MSE loss, Adam (lr 1e-3) inside Lookahead (k = 6), random perspective
augmentation applied identically to input and target, selection and early stopping on
the val MSE. ``unet`` learns from the degraded images, ``gk-unet`` from their
Golub-Kahan-Tikhonov(10) restorations, taken from the restored-image store
(:mod:`rsobench.methods.store`: computed once, reused by later runs). Targets are the
clean images on the photometric scale.

As benchmark methods, :class:`UNetRecovery` and :class:`GKUNetRecovery` load a
checkpoint and restore images in batches without gradients, on the GPU when there is
one; ``gk-unet`` first restores with GK-Tikhonov(10), as its training inputs were.
Without a ``checkpoint`` parameter the harness takes the best checkpoint of the default
preset under ``checkpoints/<dataset_id>/<condition>/<method>-<preset>/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..dataset.layout import load_images
from ..errors import SpecError, check_number
from ..methods.pose import object_centres
from ..methods.store import method_label, restored_images, split_rows
from .trained import TrainedMethod
from .train import TrainSettings, seeded_model

UPSTREAM = {"unet": None, "gk-unet": ("gk-tikhonov", {"iterations": 10})}   # method -> input recovery


@dataclass(frozen=True)
class UNetSettings(TrainSettings):
    """A U-Net run: the architecture, the loss and the augmentation, over the common settings."""

    base_filters: int
    depth: int
    residual: bool
    loss: str
    perspective_p: float
    perspective_scale: float

    def validate(self) -> None:
        super().validate()
        self.model_config()            # base_filters, depth and residual: checked by UNetConfig
        if self.crop_px and self.crop_px % 2 ** self.depth:
            raise SpecError("crop_px", self.crop_px, f"0 (full frames) or a multiple of 2**depth = {2 ** self.depth}")
        if self.loss != "mse":
            raise SpecError("loss", self.loss, "'mse' (the paper's)")
        check_number("perspective_p", self.perspective_p, 0.0, 1.0)
        check_number("perspective_scale", self.perspective_scale, 0.0, 0.9)

    def model_config(self):
        from .unet import UNetConfig

        return UNetConfig(base_filters=self.base_filters, depth=self.depth, residual=self.residual)


def training_batch(inputs, targets, centroids, index, settings: UNetSettings, generator):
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


def training_inputs(method: str, folder: Path, rows, split: str, condition: str, results: Path, progress: bool,
                    upstream_params: dict | None = None, noise: str = "estimated"):
    """The training inputs of a split: degraded images (unet) or their GK restorations
    from the store (gk-unet, with ``upstream_params`` over its defaults and the store's
    ``noise``), and a description for the checkpoint."""
    upstream = UPSTREAM[method]
    if upstream is None:
        return load_images(folder, rows.degraded_path), {"recovery": "none", "label": "none", "params": {}}
    name, params = upstream
    restored = restored_images(folder, name, split, condition, {**params, **(upstream_params or {})}, results,
                               noise=noise, progress=progress)
    if restored.entry["failed"]:
        raise SpecError(f"{name} on {split}", f"{restored.entry['failed']} failed images",
                        "a recovery that restores every training image")
    return restored.images, {"recovery": name, "label": restored.entry["label"],
                             "params": restored.entry["key"]["params"], "images_sha256": restored.sha256}


class RecoveryJob:
    """What :func:`~rsobench.learn.train.fit` needs to train ``unet`` or ``gk-unet``."""

    settings_class = UNetSettings
    selection = "val_loss"
    log_columns = ("val_loss", "val_psnr")

    def __init__(self, method: str, settings: UNetSettings, folder: Path, condition: str | None, results: Path,
                 device, progress: bool, recovery: str, recovery_params: dict, noise: str = "estimated"):
        import torch

        from .unet import UNet

        if recovery != "none":
            raise SpecError("--recovery", recovery, f"none: {method} learns from "
                                                    + ("GK-Tikhonov(10) restorations (set its parameters with "
                                                       "--recovery-param)" if UPSTREAM[method]
                                                       else "the degraded images"))
        if recovery_params and not UPSTREAM[method]:
            raise SpecError("--recovery-param", recovery_params, f"none: {method} learns from the degraded images")
        self.method, self.settings, self.device = method, settings, device
        self.manifest, condition, train_rows = split_rows(folder, condition, "train")
        _, _, val_rows = split_rows(folder, condition, "val")
        self.condition = condition
        inputs = dict(results=results, progress=progress, upstream_params=recovery_params, noise=noise)
        train_x, input_info = training_inputs(method, folder, train_rows, "train", condition, **inputs)
        self.val_x, _ = training_inputs(method, folder, val_rows, "val", condition, **inputs)
        self.input_label = input_info["label"]
        train_y = load_images(folder, train_rows.clean_path)
        self.val_y = load_images(folder, val_rows.clean_path)
        self.centroids = object_centres(train_y)     # on the clean images: sky 0, no threshold
        self.x_train, self.y_train = torch.from_numpy(train_x), torch.from_numpy(train_y)
        self.train_size = len(train_rows)
        self.provenance = {"method": method, "dataset": {"dataset_id": self.manifest["dataset_id"],
                                                         "spec_sha256": self.manifest["spec_sha256"]},
                           "condition": condition, "split_sizes": {"train": len(train_rows), "val": len(val_rows)},
                           "input": input_info}
        self.model = seeded_model(lambda: UNet(settings.model_config()), settings.seed)
        self.trainable = self.model
        self.model_config = settings.model_config().to_dict()

    def run_dir(self, out: Path, label: str) -> Path:
        """``<dataset>/<condition>/<label>``, with ``-on-<input label>`` for a gk-unet whose
        GK input is not the default's (other parameters or noise figure)."""
        default = (None, "none", method_label(*UPSTREAM[self.method]) if UPSTREAM[self.method] else None)
        suffix = "" if self.input_label in default else f"-on-{self.input_label}"
        return out / self.manifest["dataset_id"] / self.condition / f"{label}{suffix}"

    def batches(self, generator):
        import torch

        order = torch.randperm(self.train_size, generator=generator)
        for start in range(0, self.train_size, self.settings.batch_size):
            index = order[start:start + self.settings.batch_size].numpy()
            x, y = training_batch(self.x_train, self.y_train, self.centroids, index, self.settings, generator)
            yield x.to(self.device), y.to(self.device)

    def loss(self, x, y):
        import torch

        return torch.nn.functional.mse_loss(self.model(x).float(), y)      # float32 under a bf16 autocast

    def validate(self) -> dict:
        val_loss, val_psnr = evaluate_loss(self.model, self.val_x, self.val_y, self.device, self.settings.batch_size)
        return {"val_loss": val_loss, "val_psnr": val_psnr}


class UNetRecovery(TrainedMethod):
    """U-Net trained on degraded / clean pairs (the paper's best recovery method).
    Parameters as :class:`~rsobench.learn.trained.TrainedMethod` (presets ``cpu``,
    ``paper``)."""

    name = "unet"
    task = "recovery"
    description = "U-Net trained on degraded/clean pairs"

    def __init__(self, preset: str = "cpu", checkpoint: str | None = None, batch_size: int = 8, device: str = "auto"):
        super().__init__(preset, checkpoint, batch_size, device)

    def build_model(self, data: dict):
        from .unet import UNet, UNetConfig

        return UNet(UNetConfig(**data["model_config"]))

    @classmethod
    def run_folder(cls, manifest: dict, condition: str, preset: str, recovery: dict | None) -> Path:
        return Path(manifest["dataset_id"]) / condition / f"{cls.name}-{preset}"

    def network_inputs(self, images, psf, noise_sigma) -> np.ndarray:
        """What the network sees: the degraded images themselves."""
        return np.asarray(images, dtype=np.float32)

    def restore(self, images, psf, noise_sigma):
        import torch

        x = self.network_inputs(images, psf, noise_sigma)
        out = np.empty(x.shape, dtype=np.float64)
        with torch.no_grad():
            for start in range(0, len(x), self.batch_size):
                batch = torch.from_numpy(np.ascontiguousarray(x[start:start + self.batch_size]))[:, None]
                out[start:start + len(batch)] = self.model(batch.to(self.device))[:, 0].cpu().numpy()
        return out


class GKUNetRecovery(UNetRecovery):
    """Golub-Kahan-Tikhonov(10), then the U-Net trained on its restorations."""

    name = "gk-unet"
    description = "U-Net trained on GK-Tikhonov(10) restorations"

    def network_inputs(self, images, psf, noise_sigma) -> np.ndarray:
        from ..methods.registry import get_method

        upstream = self.training["input"]
        restored, _ = get_method(upstream["recovery"], **upstream["params"]).restore(images, psf, noise_sigma)
        return np.asarray(restored, dtype=np.float32)
