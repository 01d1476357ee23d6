"""Orientation sets, rotation groups and splits, against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rsobench.sim.orientations import (assign_splits, canonical_quaternions, duplicate_statistics, orientation_set,
                                   rotation_groups, split_leakage)
from rsobench.seeds import condition_rng, sample_rng
from rsobench.dataset.spec import OrientationSpec, SplitSpec


@pytest.fixture(scope="module")
def paper_grid():
    euler, matrices = orientation_set(OrientationSpec(kind="euler-grid", steps=(24, 24, 24)), 0)
    return euler, matrices, rotation_groups(matrices)


def test_paper_grid_duplicates(paper_grid):
    euler, matrices, groups = paper_grid
    assert euler.shape == (13824, 3)
    np.testing.assert_allclose(np.unique(euler[:, 1]), np.deg2rad(np.arange(0, 360, 15)), atol=1e-12)
    stats = duplicate_statistics(groups)
    # every pose appears at least twice; at gimbal lock (y = +-90 deg) 24 times
    assert stats["distinct_rotations"] == 6384
    assert stats["max_samples_per_rotation"] == 24
    assert min(np.bincount(groups)) == 2


def test_groups_match_brute_force_on_a_small_grid():
    euler, matrices = orientation_set(OrientationSpec(kind="euler-grid", steps=(4, 4, 4)), 0)
    groups = rotation_groups(matrices)
    # independent: two samples share a rotation iff their matrices agree
    same = np.abs(matrices[:, None] - matrices[None]).max(axis=(2, 3)) < 1e-9
    assert np.array_equal(same, groups[:, None] == groups[None])


def test_matrices_follow_blender_xyz_euler():
    euler, matrices = orientation_set(OrientationSpec(kind="euler-grid", steps=(3, 5, 7)), 0)
    for e, m in zip(euler[::11], matrices[::11]):
        rx, ry, rz = (Rotation.from_rotvec(a * axis).as_matrix() for a, axis in zip(e, np.eye(3)))
        np.testing.assert_allclose(m, rz @ ry @ rx, atol=1e-12)   # extrinsic x, then y, then z


def test_uniform_set_is_seeded_and_uniform():
    spec = OrientationSpec(kind="uniform", count=4000)
    e1, m1 = orientation_set(spec, 5)
    e2, m2 = orientation_set(spec, 5)
    assert np.array_equal(m1, m2)
    assert not np.array_equal(m1, orientation_set(spec, 6)[1])
    np.testing.assert_allclose(Rotation.from_euler("xyz", e1).as_matrix(), m1, atol=1e-9)
    # uniform on SO(3): the rotation angle has density (1 - cos t) / pi, mean pi/2 + 2/pi
    angles = Rotation.from_matrix(m1).magnitude()
    assert abs(angles.mean() - (np.pi / 2 + 2 / np.pi)) < 0.03
    # and each column of R is uniform on the sphere: mean ~ 0
    assert np.abs(m1.mean(axis=0)).max() < 0.05


def test_canonical_quaternion():
    matrices = Rotation.random(500, random_state=1).as_matrix()
    q = canonical_quaternions(matrices)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(), matrices, atol=1e-12)


def test_grouped_split_keeps_rotations_apart(paper_grid):
    _, _, groups = paper_grid
    splits = assign_splits(groups, SplitSpec(), 3)
    counts = {k: int((splits == k).sum()) for k in ("train", "val", "test")}
    assert abs(counts["train"] / len(groups) - 0.8) < 0.01
    leak = split_leakage(groups, splits)
    assert leak["rotations_in_several_splits"] == 0
    assert leak["test_samples_with_rotation_in_train"] == 0
    assert np.array_equal(splits, assign_splits(groups, SplitSpec(), 3))


def test_random_split_leaks_as_the_paper(paper_grid):
    _, _, groups = paper_grid
    splits = assign_splits(groups, SplitSpec(method="random"), 3)
    leak = split_leakage(groups, splits)
    # about 80% of test images have their rotation in train
    assert 0.75 < leak["test_samples_with_rotation_in_train"] < 0.9


def test_sample_rng_independent_of_order():
    a = [sample_rng(11, i).random() for i in range(5)]
    b = [sample_rng(11, i).random() for i in reversed(range(5))][::-1]
    assert a == b and len(set(a)) == 5


def test_condition_streams_differ_and_are_stable():
    a = condition_rng(11, 3, "nominal").random()
    assert a == condition_rng(11, 3, "nominal").random()
    assert a != condition_rng(11, 3, "poor-seeing").random()
    assert a != sample_rng(11, 3).random()
