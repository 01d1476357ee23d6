"""The learned recovery methods as benchmark methods: ``unet`` and ``gk-unet``.

Both load a checkpoint written by ``rsobench train`` (:mod:`rsobench.learn.train`) and
restore images in batches without gradients, on the GPU when there is one. ``gk-unet``
first restores with Golub-Kahan-Tikhonov(10), as its training inputs were, then applies
the network. Without a ``checkpoint`` parameter the harness takes the best checkpoint
of the default preset under ``checkpoints/<dataset_id>/<condition>/`` (see
:meth:`UNetRecovery.resolve_params`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import SpecError
from ..files import sha256_file
from .checkpoint import load_checkpoint

CHECKPOINTS_DIR = "checkpoints"


class UNetRecovery:
    """U-Net trained on degraded / clean pairs (the paper's best recovery method).

    Parameters
    ----------
    preset : str
        The preset the checkpoint must be of (``cpu`` or ``paper``).
    checkpoint : path
        A ``best.pt`` or ``last.pt`` written by ``rsobench train``.
    batch_size : int
        Images per forward pass.
    device : {"auto", "cpu", "cuda"}
    """

    name = "unet"
    task = "recovery"
    description = "U-Net trained on degraded/clean pairs"

    def __init__(self, preset: str = "cpu", checkpoint: str | None = None, batch_size: int = 8, device: str = "auto"):
        import torch

        from .train import changed_settings, resolve_device
        from .unet import UNet, UNetConfig

        if checkpoint is None:
            raise SpecError("--checkpoint", None, f"a checkpoint file; train one with `rsobench train {self.name} "
                                                  "--dataset PATH`")
        data = load_checkpoint(checkpoint, "--checkpoint", self.name)
        if data["settings"]["preset"] != preset:
            raise SpecError("--checkpoint", str(checkpoint), f"a checkpoint of preset {preset!r} (this one is of "
                                                             f"{data['settings']['preset']!r}); pass preset=...")
        try:
            model = UNet(UNetConfig(**data["model_config"]))
            model.load_state_dict(data["model_state"])
        except (TypeError, RuntimeError) as exc:
            raise SpecError("--checkpoint", str(checkpoint), f"weights of the architecture it names "
                                                             f"({str(exc).splitlines()[0][:120]})") from None
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        self.batch_size = int(batch_size)
        self.checkpoint_sha256 = sha256_file(checkpoint)
        self.training = {"dataset": data["dataset"], "condition": data["condition"], "input": data["input"],
                         "epoch": data["epoch"], "best_epoch": data["best_epoch"],
                         "best_val_loss": data["best_val_loss"], "settings": data["settings"]}
        self.checkpoint_info = {"path": str(checkpoint), "sha256": self.checkpoint_sha256, **self.training}
        # the settings the run changed from its preset: the label names them as the run folder does
        changed = changed_settings(self.name, data["settings"])
        self.params = {"preset": preset, **changed, "checkpoint": str(checkpoint)}
        self._torch = torch

    @classmethod
    def resolve_params(cls, params: dict, dataset: Path, manifest: dict, condition: str) -> dict:
        """``params`` with the default checkpoint filled in: the best checkpoint of the
        preset for this dataset and condition under ``checkpoints/``."""
        if params.get("checkpoint"):
            return params
        from ..methods.registry import baseline_params

        preset = params.get("preset", baseline_params(cls.name).get("preset", "cpu"))
        path = Path(CHECKPOINTS_DIR) / manifest["dataset_id"] / condition / f"{cls.name}-{preset}" / "best.pt"
        if not path.is_file():
            raise SpecError("--checkpoint", None, f"a checkpoint: none at {path}; train one with `rsobench train "
                                                  f"{cls.name} --dataset {dataset} --condition {condition}`")
        return {**params, "checkpoint": str(path)}

    def network_inputs(self, images, psf, noise_sigma) -> np.ndarray:
        """What the network sees: the degraded images themselves."""
        return np.asarray(images, dtype=np.float32)

    def restore(self, images, psf, noise_sigma):
        torch = self._torch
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
