"""The torch Dataset over a generated dataset (rsobench.learn.data)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rsobench.dataset.exr import read_exr
from rsobench.dataset.layout import load_index
from rsobench.errors import SpecError
from rsobench.learn.data import RSODataset


def test_torch_dataset_items_match_the_index(tiny_dataset):
    train = RSODataset(tiny_dataset, split="train")
    index = load_index(tiny_dataset, "nominal").set_index("sample_id")
    assert len(train) == (index.split == "train").sum()
    image, target = train[0]
    assert image.shape == (1, 135, 240) and image.dtype == torch.float32
    row = index.loc[target["sample_id"]]
    np.testing.assert_allclose(image[0].numpy(), read_exr(tiny_dataset / row.clean_path))
    np.testing.assert_allclose(target["R"].numpy(), row[[f"r{i}{j}" for i in range(3) for j in range(3)]]
                               .to_numpy(float).reshape(3, 3), atol=1e-7)
    np.testing.assert_allclose(target["q"].numpy(), row[["qw", "qx", "qy", "qz"]].to_numpy(float), atol=1e-7)
    np.testing.assert_allclose(target["euler"].numpy(), row[["euler_x", "euler_y", "euler_z"]].to_numpy(float),
                               atol=1e-7)
    assert target["rotation_group"] == row.rotation_group
    lazy = RSODataset(tiny_dataset, split="test", preload=False)
    assert torch.equal(lazy[1][0], RSODataset(tiny_dataset, split="test")[1][0])


def test_torch_dataset_pairs_and_errors(tiny_dataset):
    pairs = RSODataset(tiny_dataset, split="val", image="degraded_path", condition="poor-seeing", pair=True)
    degraded, clean, target = pairs[0]
    assert degraded.shape == clean.shape == (1, 135, 240)
    assert not torch.equal(degraded, clean) and target["noise_sigma_true"] > 0
    with pytest.raises(SpecError, match="split = 'holdout': one of train, val, test, all"):
        RSODataset(tiny_dataset, split="holdout")
    with pytest.raises(SpecError, match="condition = 'cloudy': one of this dataset's conditions"):
        RSODataset(tiny_dataset, condition="cloudy")


def test_torch_dataset_all_splits_a_transform_and_a_bad_column(tiny_dataset):
    every = RSODataset(tiny_dataset, split="all", preload=False)
    nominal = load_index(tiny_dataset, "nominal")
    assert len(every) == len(nominal) == 32
    assert sorted(int(every[i][1]["sample_id"]) for i in range(len(every))) == list(range(32))
    flipped = RSODataset(tiny_dataset, split="test", transform=lambda image: image.flip(-1) * 2)
    plain = RSODataset(tiny_dataset, split="test")
    assert torch.equal(flipped[0][0], plain[0][0].flip(-1) * 2)
    assert torch.equal(flipped[0][1]["R"], plain[0][1]["R"])          # the transform touches the image only
    with pytest.raises(SpecError, match="image = 'qw': an image path column of the index: clean_path, degraded_path"):
        RSODataset(tiny_dataset, image="qw")
