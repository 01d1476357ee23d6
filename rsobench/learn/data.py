"""PyTorch access to a generated dataset.

>>> from rsobench.learn.data import RSODataset
>>> train = RSODataset("data/iss-small-1.0.0", split="train")
>>> image, target = train[0]      # image: (1, H, W) float32; target: dict of label tensors
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch.utils.data import Dataset

from ..dataset.exr import read_exr
from ..dataset.layout import ROTATION_COLUMNS, load_images, load_index, load_manifest
from ..errors import SpecError

SPLIT_NAMES = ("train", "val", "test", "all")


class RSODataset(Dataset):
    """A split of an rsobench dataset as a PyTorch ``Dataset``.

    Parameters
    ----------
    path : path
        The dataset folder (``<out>/<name>-<version>``).
    split : {"train", "val", "test", "all"}
    image : str
        Index column holding the image paths: ``"clean_path"`` (default) or
        ``"degraded_path"``.
    condition : str, optional
        Degradation condition (default: the dataset's first); each sample appears once.
    preload : bool
        Read every image of the split into memory at construction (fast for whole-split
        training; a 1,000-image split loads in about a second).
    transform : callable, optional
        Applied to the (1, H, W) image tensor.

    Each item is ``(image, target)``: ``image`` a (1, H, W) float32 tensor on the
    photometric scale, ``target`` a dict with ``R`` (3, 3), ``q`` (4,), ``euler`` (3,),
    ``sample_id``, ``rotation_group`` and ``noise_sigma_true`` (for analysis: it comes
    from the clean image). With ``image="degraded_path"``
    and ``pair=True``, items are ``(degraded, clean, target)`` for image recovery.
    """

    def __init__(self, path: str | Path, split: str = "train", image: str = "clean_path",
                 condition: str | None = None, pair: bool = False, preload: bool = True, transform=None):
        if split not in SPLIT_NAMES:
            raise SpecError("split", split, f"one of {', '.join(SPLIT_NAMES)}")
        self.folder = Path(path)
        self.condition = condition or next(iter(load_manifest(self.folder)["conditions"]))
        index = load_index(self.folder, self.condition)
        if image not in index.columns or not image.endswith("_path"):
            paths = [c for c in index.columns if c.endswith("_path")]
            raise SpecError("image", image, f"an image path column of the index: {', '.join(paths)}")
        self.index = index if split == "all" else index[index.split == split].reset_index(drop=True)
        self.image_column = image
        self.pair = pair
        self.transform = transform
        self.rotations = torch.tensor(self.index[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3), dtype=torch.float32)
        self.quaternions = torch.tensor(self.index[["qw", "qx", "qy", "qz"]].to_numpy(), dtype=torch.float32)
        self.eulers = torch.tensor(self.index[["euler_x", "euler_y", "euler_z"]].to_numpy(), dtype=torch.float32)
        self.images = torch.from_numpy(load_images(self.folder, self.index[image])) if preload else None
        self.clean = (torch.from_numpy(load_images(self.folder, self.index.clean_path))
                      if pair and preload else None)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int):
        image = self._image(self.images, self.image_column, i)
        target = {
            "R": self.rotations[i],
            "q": self.quaternions[i],
            "euler": self.eulers[i],
            "sample_id": int(self.index.sample_id.iat[i]),
            "rotation_group": int(self.index.rotation_group.iat[i]),
            "noise_sigma_true": float(self.index.noise_sigma_true.iat[i]),
        }
        if self.pair:
            return image, self._image(self.clean, "clean_path", i), target
        return image, target

    def _image(self, preloaded, column: str, i: int) -> torch.Tensor:
        if preloaded is not None:
            image = preloaded[i]
        else:
            image = torch.from_numpy(read_exr(self.folder / self.index[column].iat[i]))
        image = image.unsqueeze(0)
        return self.transform(image) if self.transform is not None else image
