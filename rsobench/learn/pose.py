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

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import SpecError, check_number
from ..files import canonical_sha256, write_npy
from ..methods.store import restored_images, split_rows
from .trained import TrainedMethod
from .train import TrainSettings, seeded_model

FEATURE_BATCH = 32


@dataclass(frozen=True)
class PoseSettings(TrainSettings):
    """A pose run: the backbone, its initial weights, the head's representation, what the
    network sees (:class:`~rsobench.learn.resnet.NetworkInput`: crop, input size,
    stretch, stem channels, the object's span it is resampled to), the augmentation
    (shift, scale, noise) and how many training images it learns from (``train_samples``:
    a nested subset of the train split, :func:`~rsobench.dataset.layout.nested_subset`;
    0 = all), over the common settings."""

    backbone: str
    weights: str
    weights_file: str
    finetune: bool
    rotation: str
    head: list
    input_px: int
    stretch: str
    channels: int
    jitter_px: int
    scale_jitter: float
    noise_jitter: float
    train_samples: int
    object_px: float = 0.0          # newer than the first checkpoints: what they ran

    def validate(self) -> None:
        from .resnet import check_backbone
        from .rotations import check_representation

        super().validate()
        check_backbone(self.backbone)
        check_representation(self.rotation)
        check_number("input_px", self.input_px, 0, 4096, integer=True)
        self.network_input.validate()
        check_number("scale_jitter", self.scale_jitter, 0.0, 0.5)
        check_number("noise_jitter", self.noise_jitter, 0.0, 10.0)
        check_number("train_samples", self.train_samples, 0, 10**9, integer=True)
        if self.frozen and (self.scale_jitter or self.noise_jitter or self.jitter_px):
            raise SpecError("jitter_px, scale_jitter, noise_jitter", [self.jitter_px, self.scale_jitter,
                                                                      self.noise_jitter],
                            "0 with frozen features (they are computed once per image)")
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
    def network_input(self):
        """What the network sees (:class:`~rsobench.learn.resnet.NetworkInput`)."""
        from .resnet import NetworkInput

        return NetworkInput(self.crop_px, self.input_px, self.stretch, self.channels, self.object_px)

    @property
    def frozen(self) -> bool:
        """True when only the head trains, on cached features of pretrained weights."""
        return self.weights != "none" and not self.finetune


def restored_split(folder: Path, recovery: str, recovery_params: dict, split: str, condition: str,
                   results: Path, progress: bool, noise: str = "estimated"):
    """A split's images as the recovery variant gives them (the store), every one usable."""
    restored = restored_images(folder, recovery, split, condition, recovery_params, results, noise=noise,
                               progress=progress)
    if restored.entry["failed"]:
        raise SpecError(f"{restored.entry['label']} on {split}", f"{restored.entry['failed']} failed images",
                        "a recovery that restores every image a pose method learns from")
    return restored


def cached_features(net, backbone: str, restored, spec, weights_info: dict, device,
                    progress: bool, spans: np.ndarray) -> np.ndarray:
    """(N, F) backbone features of a store entry's images seen as ``spec``
    (:class:`~rsobench.learn.resnet.NetworkInput`; ``spans``: the object's apparent span
    in each), computed once and kept in the entry."""
    import torch
    from tqdm.auto import tqdm

    from .resnet import network_input

    key = canonical_sha256({"images_sha256": restored.sha256, "weights": weights_info, "backbone": backbone,
                            **asdict(spec)})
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
            x = network_input(restored.images[start:start + FEATURE_BATCH], spec,
                              spans=spans[start:start + FEATURE_BATCH]).to(device)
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
                 device, progress: bool, recovery: str, recovery_params: dict, noise: str = "estimated"):
        import torch

        from ..dataset.layout import ROTATION_COLUMNS, nested_subset
        from ..methods.pose import apparent_spans
        from .resnet import PoseNet, backbone_weights, stem_weights

        self.method, self.settings, self.device = method, settings, device
        self.manifest, condition, every_train_row = split_rows(folder, condition, "train")
        _, _, val_rows = split_rows(folder, condition, "val")
        kept = nested_subset(len(every_train_row), settings.train_samples)       # the learning curve's subsets
        train_rows = every_train_row.iloc[kept]
        self.condition = condition
        state, weights_info = backbone_weights(settings.backbone, settings.weights, settings.weights_file)
        train = restored_split(folder, recovery, recovery_params, "train", condition, results, progress, noise)
        val = restored_split(folder, recovery, recovery_params, "val", condition, results, progress, noise)
        self.recovery_label = train.entry["label"]
        self.model_config = {"backbone": settings.backbone, "rotation": settings.rotation, "head": settings.head,
                             "channels": settings.channels}
        self.model = seeded_model(lambda: PoseNet(**self.model_config), settings.seed)
        if state is not None:
            self.model.backbone.load_state_dict(stem_weights(state, settings.channels), strict=False)
        self.model.to(device)
        self.provenance = {"method": method, "dataset": {"dataset_id": self.manifest["dataset_id"],
                                                         "spec_sha256": self.manifest["spec_sha256"]},
                           "condition": condition, "split_sizes": {"train": len(train_rows), "val": len(val_rows)},
                           "input": {"recovery": recovery, "label": self.recovery_label,
                                     "params": train.entry["key"]["params"], "images_sha256": train.sha256},
                           "backbone_weights": weights_info}
        self.r_train = torch.tensor(train_rows[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3), dtype=torch.float32)
        self.r_val = torch.tensor(val_rows[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3), dtype=torch.float32)
        self.train_size = len(train_rows)
        every_span = apparent_spans(self.manifest, every_train_row)     # what the orbit gives, never the label
        self.spans, val_spans = every_span[kept], apparent_spans(self.manifest, val_rows)
        if settings.frozen:
            for p in self.model.backbone.parameters():
                p.requires_grad_(False)
            self.trainable = self.model.head
            self.x_train, self.x_val = (
                torch.from_numpy(cached_features(self.model, settings.backbone, restored, settings.network_input,
                                                 weights_info, device, progress, spans))
                for restored, spans in ((train, every_span), (val, val_spans)))
            self.x_train = self.x_train[kept]
        else:
            from ..methods.pose import object_centres

            from .resnet import network_input

            self.trainable = self.model
            self.train_images = train.images[kept]
            self.centres = object_centres(self.train_images)
            self.x_val = network_input(val.images, settings.network_input, spans=val_spans)   # prepared once

    def run_dir(self, out: Path, label: str) -> Path:
        return out / self.manifest["dataset_id"] / self.condition / "pose" / self.recovery_label / label

    def _inputs(self, index, generator):
        """Network inputs of training images ``index``: cached features, or crops with the
        augmentation (shift, scale, noise), each drawn from ``generator``."""
        import torch

        from .resnet import network_input

        settings, n = self.settings, len(index)
        if settings.frozen:
            return self.x_train[index]
        offsets = scales = noise = None
        if settings.jitter_px:
            offsets = torch.randint(-settings.jitter_px, settings.jitter_px + 1, (n, 2), generator=generator).numpy()
        if settings.scale_jitter:
            scales = (1 + settings.scale_jitter * (2 * torch.rand(n, generator=generator, dtype=torch.float64) - 1)
                      ).numpy()
        if settings.noise_jitter:
            noise = settings.noise_jitter * torch.rand(n, generator=generator, dtype=torch.float64).numpy()
        return network_input(self.train_images[index], settings.network_input, self.centres[index], offsets, scales,
                             noise, generator, self.spans[index])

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

    Parameters as :class:`~rsobench.learn.trained.TrainedMethod`, and ``tta_shift_px``:
    with a crop, the prediction is the chordal L2 mean (the mean of the rotation matrices
    projected back onto SO(3) by SVD; Hartley et al. 2013, "Rotation averaging", IJCV
    103) of the predictions for the crop and for the crop shifted by that many pixels
    left, right, up and down; 0: the crop alone (default: ``baselines/<method>.toml``'s;
    0 without a crop). ``object_span_px``: the object's apparent span in the images, which
    a network trained with ``object_px`` needs (the harness fills it in from the
    dataset's geometry, :meth:`resolve_params`; on a user's frame, its size over its range).
    """

    name = "resnet18-svd"
    task = "pose"
    description = "ResNet18 from random initialisation, SVD rotation head (CPU defaults)"

    def __init__(self, preset: str = "cpu", checkpoint: str | None = None, batch_size: int = 32,
                 device: str = "auto", tta_shift_px: int | None = None, object_span_px: float | None = None):
        from ..methods.registry import baseline_params
        from .resnet import NetworkInput

        super().__init__(preset, checkpoint, batch_size, device)
        self.network_input = NetworkInput.of(self.training["settings"])
        if self.network_input.object_px and object_span_px is None:
            raise SpecError("object_span_px", None, f"the object's apparent span in pixels (its size over its range): "
                                                    f"this network sees the object {self.network_input.object_px:g} px "
                                                    "across (--param object_span_px=SPAN)")
        self.object_span_px = None if object_span_px is None else check_number("object_span_px", object_span_px,
                                                                               1.0, 1e5)
        default = baseline_params(self.name).get("tta_shift_px", 0) if self.network_input.crop_px else 0
        shift = default if tta_shift_px is None else tta_shift_px
        check_number("tta_shift_px", shift, 0, self.network_input.crop_px // 4, integer=True)
        self.tta_offsets = np.array([(0, 0)] + ([(shift, 0), (-shift, 0), (0, shift), (0, -shift)] if shift else []),
                                    dtype=np.float64)
        if shift != default:              # a label names what differs from the default
            self.params["tta_shift_px"] = shift

    def build_model(self, data: dict):
        from .resnet import PoseNet

        return PoseNet(**data["model_config"])

    @classmethod
    def resolve_params(cls, params: dict, dataset: Path, manifest: dict, condition: str,
                       recovery: dict | None = None) -> dict:
        """The default checkpoint (:meth:`TrainedMethod.resolve_params`), and the object's
        apparent span from the dataset's geometry (the same for every sample of a dataset)."""
        from ..methods.pose import apparent_spans

        params = super().resolve_params(params, dataset, manifest, condition, recovery)
        if "object_span_px" in params or not (manifest.get("geometry") or {}).get("object_span_px"):
            return params
        return {**params, "object_span_px": float(apparent_spans(manifest)[0])}

    @classmethod
    def run_folder(cls, manifest: dict, condition: str, preset: str, recovery: dict | None) -> Path:
        if recovery is None:
            raise SpecError("--recovery", None, f"the recovery variant whose output {cls.name} sees")
        return Path(manifest["dataset_id"]) / condition / "pose" / recovery["label"] / f"{cls.name}-{preset}"

    def predict(self, images) -> np.ndarray:
        import roma
        import torch

        from ..methods.pose import object_centres
        from .resnet import network_input

        images = np.asarray(images)
        out = np.empty((len(images), 3, 3))
        with torch.no_grad():
            for start in range(0, len(images), self.batch_size):
                batch = images[start:start + self.batch_size]
                centres = object_centres(batch) if self.network_input.crop_px else None
                spans = None if self.object_span_px is None else np.full(len(batch), self.object_span_px)
                rotations = []
                for offset in self.tta_offsets:
                    shift = None if centres is None else np.broadcast_to(offset, centres.shape)
                    x = network_input(batch, self.network_input, centres, shift, spans=spans).to(self.device)
                    rotations.append(self.model.rotations(self.model(x)).double())
                mean = rotations[0] if len(rotations) == 1 else roma.special_procrustes(torch.stack(rotations).mean(0))
                out[start:start + len(batch)] = mean.cpu().numpy()
        return out


class ResNet50Pose(ResNetPose):
    """The paper's pose model: frozen ResNet50 ImageNet features, head 2048-384-96-9, SVD."""

    name = "resnet50-svd"
    description = "ResNet50 ImageNet features (frozen), head 2048-384-96-9, SVD (the paper's)"

    def __init__(self, preset: str = "paper", checkpoint: str | None = None, batch_size: int = 32,
                 device: str = "auto", tta_shift_px: int | None = None, object_span_px: float | None = None):
        super().__init__(preset, checkpoint, batch_size, device, tta_shift_px, object_span_px)
