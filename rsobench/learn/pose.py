"""The learned pose methods: training ``resnet18-svd`` and ``resnet50-svd``, and running them.

The paper's model (``resnet50-svd``): ResNet50 ImageNet features, frozen, the head
2048 -> 384 -> 96 -> 9 and SVD special orthogonalisation (:mod:`rsobench.learn.resnet`),
the squared Frobenius loss against the label ``R`` (body to camera), Adam (lr 1e-4)
inside Lookahead (k = 6), selection and early stopping on the val split's mean angular
error. With frozen ImageNet weights the features of each (dataset, condition, split,
recovery variant, backbone, weights, crop) are computed once and cached next to the
restored images (``features-<key12>.npy`` in the store entry), so training the head takes
seconds; ``finetune = true`` trains the whole network from those weights instead.

ImageNet weights cannot be downloaded everywhere, so the same code has CPU defaults as
``resnet18-svd``: a ResNet18 that learns from random initialisation (``weights =
"none"``) on a 96 px crop centred on the object, with a random shift of the crop of up to
``jitter_px`` pixels as its only augmentation (a flip or a perspective change would
change the pose the label states), and one linear layer from its 512 features to the 9
outputs (``head = []``): from random initialisation the paper's 384-96 head kept the val
error near chance (1.96-2.17 rad) for 10 epochs here, where the linear head was at 1.63
rad after 5.

Every pose method learns from, and is scored on, the output of a recovery method
(``recovery``; ``none``: the degraded images), taken from the restored-image store for
the train, val and test splits alike. Without a ``checkpoint`` parameter the harness takes
the best checkpoint of the default preset trained on the same recovery variant, under
``checkpoints/<dataset_id>/<condition>/pose/<recovery_label>/<method>-<preset>/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SpecError, check_number
from ..files import canonical_sha256, write_npy
from ..methods.store import restored_images, split_rows
from .checkpoint import TrainedMethod
from .train import TrainSettings, seeded_model

FEATURE_BATCH = 32


@dataclass(frozen=True)
class PoseSettings(TrainSettings):
    """A pose run: the backbone, its initial weights, the head's representation, the
    crop's jitter, over the common settings."""

    backbone: str
    weights: str
    weights_file: str
    finetune: bool
    rotation: str
    head: list
    jitter_px: int

    def validate(self) -> None:
        from .resnet import check_backbone
        from .rotations import check_representation

        super().validate()
        check_backbone(self.backbone)
        check_representation(self.rotation)
        if self.crop_px and self.crop_px < 32:
            raise SpecError("crop_px", self.crop_px, "0 (full frames) or at least 32 (a ResNet reduces by 32)")
        if self.weights not in ("none", "imagenet"):
            raise SpecError("weights", self.weights, "'none' (random initialisation) or 'imagenet'")
        if not isinstance(self.weights_file, str):
            raise SpecError("weights_file", self.weights_file, "a path, or '' for torchvision's cache")
        if not isinstance(self.finetune, bool):
            raise SpecError("finetune", self.finetune, "true or false")
        check_number("jitter_px", self.jitter_px, 0, max(self.crop_px // 4, 0), integer=True)
        if not isinstance(self.head, list) or not all(isinstance(w, int) and 0 < w <= 65536 for w in self.head):
            raise SpecError("head", self.head, "a list of hidden layer widths (integers), e.g. [384, 96] or []")

    @property
    def frozen(self) -> bool:
        """True when only the head trains, on cached features of pretrained weights."""
        return self.weights != "none" and not self.finetune


def restored_split(folder: Path, recovery: str, recovery_params: dict, split: str, condition: str,
                   results: Path, progress: bool):
    """A split's images as the recovery variant gives them (the store), every one usable."""
    restored = restored_images(folder, recovery, split, condition, recovery_params, results, progress=progress)
    if restored.entry["failed"]:
        raise SpecError(f"{restored.entry['label']} on {split}", f"{restored.entry['failed']} failed images",
                        "a recovery that restores every image a pose method learns from")
    return restored


def cached_features(net, backbone: str, restored, crop_px: int, weights_info: dict, device,
                    progress: bool) -> np.ndarray:
    """(N, F) backbone features of a store entry's images, computed once and kept in the entry."""
    import torch
    from tqdm.auto import tqdm

    from .resnet import STRETCH, network_input

    key = canonical_sha256({"images_sha256": restored.sha256, "weights": weights_info, "crop_px": crop_px,
                            "stretch": STRETCH, "backbone": backbone})
    path = restored.folder / f"features-{key[:12]}.npy"
    if path.is_file():
        features = np.load(path)
        if len(features) == len(restored.images):
            return features
    net.backbone.eval()
    chunks = []
    with torch.no_grad():
        for start in tqdm(range(0, len(restored.images), FEATURE_BATCH), desc="features", unit="batch",
                          disable=not progress, dynamic_ncols=True):
            x = network_input(restored.images[start:start + FEATURE_BATCH], crop_px).to(device)
            chunks.append(net.backbone(x).cpu().numpy())
    features = np.concatenate(chunks).astype(np.float32)
    write_npy(path, features)
    return features


def angular_errors(predicted, truth):
    """Geodesic angles (rad) between (N, 3, 3) rotation tensors (roma's, for val scores)."""
    import roma

    return roma.rotmat_geodesic_distance(predicted, truth)


class PoseJob:
    """What :func:`~rsobench.learn.train.fit` needs to train ``resnet18-svd`` or ``resnet50-svd``."""

    settings_class = PoseSettings
    selection = "val_angular_error"
    log_columns = ("val_angular_error", "val_median_error", "val_acc_30deg")

    def __init__(self, method: str, settings: PoseSettings, folder: Path, condition: str | None, results: Path,
                 device, progress: bool, recovery: str, recovery_params: dict):
        import torch

        from ..dataset.layout import ROTATION_COLUMNS
        from .resnet import PoseNet, backbone_weights

        self.method, self.settings, self.device = method, settings, device
        self.manifest, condition, train_rows = split_rows(folder, condition, "train")
        _, _, val_rows = split_rows(folder, condition, "val")
        self.condition = condition
        state, weights_info = backbone_weights(settings.backbone, settings.weights, settings.weights_file)
        train = restored_split(folder, recovery, recovery_params, "train", condition, results, progress)
        val = restored_split(folder, recovery, recovery_params, "val", condition, results, progress)
        self.recovery_label = train.entry["label"]
        self.model = seeded_model(lambda: PoseNet(settings.backbone, settings.rotation, settings.head),
                                  settings.seed)
        if state is not None:
            self.model.backbone.load_state_dict(state, strict=False)
        self.model.to(device)
        self.model_config = {"backbone": settings.backbone, "rotation": settings.rotation, "head": settings.head}
        self.provenance = {"method": method, "dataset": {"dataset_id": self.manifest["dataset_id"],
                                                         "spec_sha256": self.manifest["spec_sha256"]},
                           "condition": condition, "split_sizes": {"train": len(train_rows), "val": len(val_rows)},
                           "input": {"recovery": recovery, "label": self.recovery_label,
                                     "params": train.entry["key"]["params"], "images_sha256": train.sha256},
                           "backbone_weights": weights_info}
        self.r_train = torch.tensor(train_rows[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3), dtype=torch.float32)
        self.r_val = torch.tensor(val_rows[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3), dtype=torch.float32)
        self.train_size = len(train_rows)
        if settings.frozen:
            for p in self.model.backbone.parameters():
                p.requires_grad_(False)
            self.trainable = self.model.head
            self.x_train, self.x_val = (
                torch.from_numpy(cached_features(self.model, settings.backbone, restored, settings.crop_px,
                                                 weights_info, device, progress)) for restored in (train, val))
        else:
            from ..methods.pose import object_centres

            from .resnet import network_input

            self.trainable = self.model
            self.train_images = train.images
            self.centres = object_centres(train.images)
            self.x_val = network_input(val.images, settings.crop_px)      # fixed: prepared once

    def run_dir(self, out: Path, label: str) -> Path:
        return out / self.manifest["dataset_id"] / self.condition / "pose" / self.recovery_label / label

    def _inputs(self, index, generator):
        """Network inputs of training images ``index`` (cached features, or crops with jitter)."""
        import torch

        from .resnet import network_input

        if self.settings.frozen:
            return self.x_train[index]
        offsets = None
        if self.settings.jitter_px:
            jitter = self.settings.jitter_px
            offsets = torch.randint(-jitter, jitter + 1, (len(index), 2), generator=generator).numpy()
        return network_input(self.train_images[index], self.settings.crop_px, self.centres[index], offsets)

    def batches(self, generator):
        import torch

        order = torch.randperm(self.train_size, generator=generator)
        for start in range(0, self.train_size, self.settings.batch_size):
            index = order[start:start + self.settings.batch_size].numpy()
            yield self._inputs(index, generator).to(self.device), self.r_train[index].to(self.device)

    def _outputs(self, x):
        return self.model.head(x) if self.settings.frozen else self.model(x)

    def loss(self, x, y):
        from .rotations import rotation_loss

        return rotation_loss(self._outputs(x), y, self.settings.rotation)

    def validate(self) -> dict:
        import torch

        predicted = []
        with torch.no_grad():
            for start in range(0, len(self.r_val), FEATURE_BATCH):
                x = self.x_val[start:start + FEATURE_BATCH]
                predicted.append(self.model.rotations(self._outputs(x.to(self.device))).cpu())
        errors = angular_errors(torch.cat(predicted).double(), self.r_val.double()).numpy()
        return {"val_angular_error": float(errors.mean()), "val_median_error": float(np.median(errors)),
                "val_acc_30deg": float((errors <= np.radians(30)).mean())}


class ResNetPose(TrainedMethod):
    """ResNet features and a rotation head, trained by ``rsobench train`` (CPU defaults:
    ResNet18 from random initialisation on a 96 px object-centred crop, SVD head).
    Parameters as :class:`~rsobench.learn.checkpoint.TrainedMethod`."""

    name = "resnet18-svd"
    task = "pose"
    description = "ResNet18 from random initialisation, SVD rotation head (CPU defaults)"

    def __init__(self, preset: str = "cpu", checkpoint: str | None = None, batch_size: int = 32,
                 device: str = "auto"):
        super().__init__(preset, checkpoint, batch_size, device)
        self.crop_px = int(self.training["settings"]["crop_px"])

    def build_model(self, data: dict):
        from .resnet import PoseNet

        return PoseNet(**data["model_config"])

    @classmethod
    def run_folder(cls, manifest: dict, condition: str, preset: str, recovery: dict | None) -> Path:
        if recovery is None:
            raise SpecError("--recovery", None, f"the recovery variant whose output {cls.name} sees")
        return Path(manifest["dataset_id"]) / condition / "pose" / recovery["label"] / f"{cls.name}-{preset}"

    def predict(self, images) -> np.ndarray:
        import torch

        from .resnet import network_input

        images = np.asarray(images)
        out = np.empty((len(images), 3, 3))
        with torch.no_grad():
            for start in range(0, len(images), self.batch_size):
                x = network_input(images[start:start + self.batch_size], self.crop_px).to(self.device)
                out[start:start + len(x)] = self.model.rotations(self.model(x)).double().cpu().numpy()
        return out


class ResNet50Pose(ResNetPose):
    """The paper's pose model: frozen ResNet50 ImageNet features, head 2048-384-96-9, SVD."""

    name = "resnet50-svd"
    description = "ResNet50 ImageNet features (frozen), head 2048-384-96-9, SVD (the paper's)"

    def __init__(self, preset: str = "paper", checkpoint: str | None = None, batch_size: int = 32,
                 device: str = "auto"):
        super().__init__(preset, checkpoint, batch_size, device)
