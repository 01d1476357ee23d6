"""The pose network: a torchvision ResNet as feature extractor and the paper's head.

:class:`PoseNet` is a torchvision ResNet (He et al. 2016) without its classifier, then
fully connected layers ``features -> 384 -> 96 -> size`` with ReLU between them (the
paper's head, 2048 features for ResNet50, 512 for ResNet18; ``head = []`` gives one
linear layer), whose ``size`` outputs a rotation representation maps to a rotation
(:mod:`rsobench.learn.rotations`; ``svd``: Levinson et al. 2020).

What the network sees (:class:`NetworkInput`, :func:`network_input`) is fixed per run: a
``crop_px`` square centred on the object (:func:`rsobench.methods.pose.object_centres`,
estimated from the image itself; 0 = the whole frame), resampled to ``input_px`` (area
average; 0 = the crop as is), stretched, as 1 channel or replicated to 3, and normalised
with the ImageNet mean and std. With ``object_px`` the crop follows the object's apparent
size: each image is taken as if resampled so that the object's span (its size over its
range, :func:`rsobench.methods.pose.apparent_spans`: what the orbit and the object's
catalogue size give an observer, never the label) is ``object_px`` pixels, and
``crop_px`` and the shift are in those pixels; the same object at two ranges then gives
the same input up to resampling. The default stretch is the square root, because the
photometric scale is dim (the object's peak is 0.1-0.8 of full scale, the sky ~3e-3, the
solar panels' faint parts ~1e-2): it brings them to 0.1-0.9, where ImageNet features
were learnt, and it is the variance-stabilising transform of photon noise; ``linear``
keeps the photometric scale. Training may shift the crop (``jitter_px``), scale it
(``scale_jitter``: the crop's side times a factor in [1 - s, 1 + s], resampled to the
same input size) and add noise (``noise_jitter``: Gaussian noise of up to that many times
the image's own robust noise level): none of them turns the object against the sun,
so the label stays exact.

Initial weights (:func:`backbone_weights`): ``none`` (random initialisation), or
``imagenet`` through torchvision's weights API and cache (``$TORCH_HOME/hub/checkpoints``),
or a local ``weights_file`` named as torchvision names them (``<arch>-<sha256 prefix>.pth``)
whose sha256 must begin with that prefix.

References
----------
He, K., Zhang, X., Ren, S. & Sun, J. (2016), Deep residual learning for image
recognition, CVPR.
Levinson, J. et al. (2020), An analysis of SVD for deep rotation estimation, NeurIPS.
"""

from __future__ import annotations

import re
import socket
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import SpecError
from ..files import sha256_file
from ..methods.pose import MAD_TO_SIGMA, centred_crops, object_centres
from .rotations import check_representation, to_rotation

BACKBONES = {"resnet18": ("ResNet18_Weights", "IMAGENET1K_V1"), "resnet50": ("ResNet50_Weights", "IMAGENET1K_V2")}
HEAD = (384, 96)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
STRETCHES = ("sqrt", "linear")
DOWNLOAD_TIMEOUT_S = 30


def check_backbone(name: str) -> None:
    if name not in BACKBONES:
        raise SpecError("backbone", name, f"one of {', '.join(BACKBONES)}")


class PoseNet(nn.Module):
    """ResNet features, then the head ``features -> *head -> size`` (ReLU between).

    Parameters
    ----------
    backbone : {"resnet18", "resnet50"}
    rotation : {"svd", "6d", "quat", "euler"}
        The head's rotation representation.
    head : sequence of int
        Widths of the head's hidden layers: the paper's (384, 96), or () for one linear
        layer from the features.
    channels : {1, 3}
        Input channels of the stem: 3 (torchvision's, the image replicated) or 1.
    """

    def __init__(self, backbone: str = "resnet18", rotation: str = "svd", head=HEAD, channels: int = 3):
        import torchvision

        super().__init__()
        check_backbone(backbone)
        size = check_representation(rotation)
        self.rotation = rotation
        self.backbone = getattr(torchvision.models, backbone)(weights=None)
        if channels == 1:
            self.backbone.conv1 = nn.Conv2d(1, 64, kernel_size=7, stride=2, padding=3, bias=False)
        elif channels != 3:
            raise SpecError("channels", channels, "1 or 3 (input channels of the stem)")
        width = self.backbone.fc.in_features
        self.backbone.fc = nn.Identity()
        layers: list[nn.Module] = []
        for hidden in head:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        self.head = nn.Sequential(*layers, nn.Linear(width, size))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) network inputs -> (N, size) head outputs."""
        return self.head(self.backbone(x))

    def rotations(self, outputs: torch.Tensor) -> torch.Tensor:
        """(N, size) head outputs -> (N, 3, 3) rotations, body to camera."""
        return to_rotation(outputs, self.rotation)


@dataclass(frozen=True)
class NetworkInput:
    """How images become network inputs (see the module docstring); a checkpoint's
    settings name it (:meth:`of`)."""

    crop_px: int = 96
    input_px: int = 0
    stretch: str = "sqrt"
    channels: int = 3
    object_px: float = 0.0

    @classmethod
    def of(cls, settings: dict) -> "NetworkInput":
        """From a run's settings (a checkpoint written before a field existed: its default)."""
        return cls(**{k: settings[k] for k in ("crop_px", "input_px", "stretch", "channels", "object_px")
                      if k in settings})

    def validate(self) -> None:
        if self.crop_px and self.crop_px < 32:
            raise SpecError("crop_px", self.crop_px, "0 (full frames) or at least 32 (a ResNet reduces by 32)")
        if self.input_px and (self.input_px < 32 or not self.crop_px):
            raise SpecError("input_px", self.input_px, "0 (the crop as is) or at least 32, with crop_px > 0")
        if self.stretch not in STRETCHES:
            raise SpecError("stretch", self.stretch, f"one of {', '.join(STRETCHES)}")
        if self.channels not in (1, 3):
            raise SpecError("channels", self.channels, "1 or 3 (input channels of the stem)")
        if not isinstance(self.object_px, (int, float)) or not (self.object_px == 0 or 8 <= self.object_px <= 4096):
            raise SpecError("object_px", self.object_px, "0 (the crop in the image's pixels) or 8-4096: the object's "
                                                         "apparent span that every image is resampled to")
        if self.object_px and not self.crop_px:
            raise SpecError("object_px", self.object_px, "0 with crop_px = 0 (full frames are not resampled)")


def network_input(images: np.ndarray, spec: NetworkInput, centres: np.ndarray | None = None,
                  offsets: np.ndarray | None = None, scales: np.ndarray | None = None,
                  noise: np.ndarray | None = None, generator=None, spans: np.ndarray | None = None) -> torch.Tensor:
    """(N, H, W) images on the photometric scale -> (N, C, S, S) network inputs.

    ``centres`` (N, 2) default to :func:`object_centres` of the images; ``offsets`` (N, 2)
    shift them, ``scales`` (N,) scale the crop's side, and ``noise`` (N,) adds Gaussian
    noise of that many times each image's robust noise level (median absolute deviation
    of the frame), drawn from ``generator`` (training augmentation). ``spans`` (N,) are the
    object's apparent spans in pixels, which a ``spec`` with ``object_px`` needs: the crop's
    side and the offsets, in pixels of an object ``object_px`` across, become
    ``spans / object_px`` times larger in the image.
    """
    images = np.asarray(images, dtype=np.float32)
    side = spec.input_px or spec.crop_px
    if spec.crop_px:
        zoom = np.ones(len(images))
        if spec.object_px:
            if spans is None or np.shape(spans) != (len(images),) or not np.all(np.asarray(spans) > 0):
                raise SpecError("object_span_px", None if spans is None else np.shape(spans),
                                f"the object's apparent span in pixels, one per image ({len(images)}, positive), for "
                                f"a network that sees the object {spec.object_px:g} px across")
            zoom = np.asarray(spans, dtype=np.float64) / spec.object_px
        centres = object_centres(images) if centres is None else centres
        centres = centres if offsets is None else centres + zoom[:, None] * offsets
        sizes = np.maximum(np.rint(spec.crop_px * zoom * (1 if scales is None else np.asarray(scales))), 8).astype(int)
        x = torch.empty((len(images), 1, side, side), dtype=torch.float32)
        for size in np.unique(sizes):        # each crop size at once: one size for a dataset's geometry
            index = np.flatnonzero(sizes == size)
            crops = torch.from_numpy(centred_crops(images[index], int(size), centres[index]))[:, None]
            if size != side:
                crops = torch.nn.functional.interpolate(crops, size=(side, side),
                                                        mode="area" if size >= side else "bilinear")
            x[index] = crops
    else:
        x = torch.from_numpy(images)[:, None]
    if noise is not None:
        flat = images.reshape(len(images), -1)
        sigma = MAD_TO_SIGMA * np.median(np.abs(flat - np.median(flat, axis=1, keepdims=True)), axis=1)
        scale = torch.from_numpy((np.asarray(noise) * sigma).astype(np.float32)).view(-1, 1, 1, 1)
        x = x + scale * torch.randn(x.shape, generator=generator)
    x = x.clamp(0.0, 1.0)
    if spec.stretch == "sqrt":
        x = x.sqrt()
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    if spec.channels == 1:
        mean, std = mean.mean(dim=1, keepdim=True), std.mean(dim=1, keepdim=True)
    return ((x.expand(-1, spec.channels, -1, -1) - mean) / std).contiguous()


def stem_weights(state: dict, channels: int) -> dict:
    """A torchvision state dict for a stem of ``channels`` inputs: for 1, the RGB filters
    of ``conv1`` summed (the image replicated to 3 channels gives the same response)."""
    if channels == 1:
        state = {**state, "conv1.weight": state["conv1.weight"].sum(dim=1, keepdim=True)}
    return state


def _official(backbone: str):
    import torchvision

    enum_name, member = BACKBONES[backbone]
    return getattr(getattr(torchvision.models, enum_name), member)


def cached_imagenet_weights(backbone: str) -> Path | None:
    """torchvision's ImageNet weights file of ``backbone`` in torch's cache, if it is there
    (nothing is downloaded)."""
    path = Path(torch.hub.get_dir()) / "checkpoints" / Path(_official(backbone).url).name
    return path if path.is_file() else None


def backbone_weights(backbone: str, weights: str, weights_file: str = "") -> tuple[dict | None, dict]:
    """The initial backbone state dict (None for random initialisation) and where it came from.

    Raises
    ------
    SpecError
        For ImageNet weights that are neither in torch's cache nor downloadable (saying
        how to provide them), and a ``weights_file`` that is missing, misnamed, not of
        this backbone or whose sha256 does not begin with the prefix in its name.
    """
    check_backbone(backbone)
    if weights == "none":
        if weights_file:
            raise SpecError("weights_file", weights_file, "empty with weights = 'none' (or set weights = 'imagenet')")
        return None, {"weights": "none"}
    if weights != "imagenet":
        raise SpecError("weights", weights, "'none' (random initialisation) or 'imagenet'")
    official = _official(backbone)
    expected_name = Path(official.url).name
    if weights_file:
        path = Path(weights_file)
        match = re.fullmatch(r".+-([0-9a-f]{8,64})\.pth", path.name)
        if not path.is_file() or match is None:
            raise SpecError("weights_file", weights_file, f"an existing file named <arch>-<sha256 prefix>.pth, as "
                                                          f"torchvision names them ({expected_name})")
        digest = sha256_file(path)
        if not digest.startswith(match.group(1)):
            raise SpecError("weights_file", weights_file, f"a file whose sha256 begins with {match.group(1)} (its "
                                                          f"name's prefix); this one's is {digest[:12]}: damaged?")
        state = torch.load(path, map_location="cpu", weights_only=True)
        info = {"weights": "imagenet", "file": path.name, "sha256": digest,
                "official": path.name == expected_name}
    else:
        cache = Path(torch.hub.get_dir()) / "checkpoints"
        previous = socket.getdefaulttimeout()
        socket.setdefaulttimeout(DOWNLOAD_TIMEOUT_S)
        try:
            state = official.get_state_dict(progress=False, check_hash=True)
        except (OSError, RuntimeError) as exc:        # URLError is an OSError; a bad hash a RuntimeError
            raise SpecError("weights", "imagenet", f"ImageNet weights of {backbone}: {expected_name} is not in "
                                                   f"torch's cache ({cache}) and could not be downloaded "
                                                   f"({str(exc).splitlines()[0][:80]}); copy the file there, or "
                                                   f"pass --param weights_file=PATH, or train from random "
                                                   f"initialisation with --param weights=none") from None
        finally:
            socket.setdefaulttimeout(previous)
        info = {"weights": "imagenet", "file": expected_name, "sha256": sha256_file(cache / expected_name),
                "official": True, "torchvision": f"{BACKBONES[backbone][0]}.{BACKBONES[backbone][1]}"}
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    missing = [k for k in PoseNet(backbone).backbone.state_dict() if k not in state]
    if missing:
        raise SpecError("weights_file", weights_file or expected_name,
                        f"weights of a torchvision {backbone} (missing {len(missing)} tensors, e.g. {missing[0]})")
    return state, info
