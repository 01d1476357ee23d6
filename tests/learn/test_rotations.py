"""Rotation representations for pose heads, against numpy's SVD and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rsobench.errors import SpecError
from rsobench.learn.rotations import SIZES, from_rotation, rotation_loss, to_rotation


def _numpy_special_svd(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


@pytest.mark.parametrize("kind", ["random", "near-singular", "reflection"])
def test_svd_projection_against_numpy(kind):
    rng = np.random.default_rng(1)
    m = rng.normal(size=(64, 3, 3))
    if kind == "near-singular":
        m[:, 2] = m[:, 0] + 1e-6 * rng.normal(size=(64, 3))
    if kind == "reflection":
        m = -np.abs(m) * np.sign(np.linalg.det(m))[:, None, None]
    rotations = to_rotation(torch.tensor(m.reshape(64, 9)), "svd").numpy()
    np.testing.assert_allclose(rotations, np.stack([_numpy_special_svd(x) for x in m]), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-9)
    # the closest rotation: no rotation scipy draws is nearer in Frobenius norm
    others = Rotation.random(500, random_state=2).as_matrix()
    best = np.linalg.norm(rotations - m, axis=(1, 2))
    assert all(best[k] <= np.linalg.norm(others - m[k], axis=(1, 2)).min() + 1e-9 for k in range(8))


@pytest.mark.parametrize("representation", list(SIZES))
def test_each_representation_round_trips(representation):
    truth = Rotation.random(100, random_state=3)
    matrices = torch.tensor(truth.as_matrix())
    encoded = from_rotation(matrices, representation)
    assert encoded.shape == (100, SIZES[representation])
    np.testing.assert_allclose(to_rotation(encoded, representation).numpy(), truth.as_matrix(), atol=1e-6)
    assert rotation_loss(encoded, matrices, representation).item() == pytest.approx(0.0, abs=1e-10)


def test_conventions_against_scipy():
    truth = Rotation.random(20, random_state=4)
    quat = from_rotation(torch.tensor(truth.as_matrix()), "quat").numpy()      # scalar first, qw >= 0
    scipy_quat = truth.as_quat()[:, [3, 0, 1, 2]]
    scipy_quat *= np.sign(scipy_quat[:, :1])
    np.testing.assert_allclose(quat, scipy_quat, atol=1e-7)
    angles = np.random.default_rng(5).uniform(-1, 1, size=(20, 3))
    np.testing.assert_allclose(to_rotation(torch.tensor(angles), "euler").numpy(),
                               Rotation.from_euler("xyz", angles).as_matrix(), atol=1e-9)


def test_quaternion_loss_is_sign_invariant_and_errors_name_the_field():
    q = from_rotation(torch.tensor(Rotation.random(5, random_state=6).as_matrix()), "quat")
    rotations = to_rotation(q, "quat")
    assert rotation_loss(-q, rotations, "quat").item() == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(SpecError, match="rotation = 'axis-angle': one of svd, 6d, quat, euler"):
        to_rotation(q, "axis-angle")
    with pytest.raises(SpecError, match="output = 'shape \\(5, 4\\)': \\(N, 9\\) for rotation = 'svd'"):
        to_rotation(q, "svd")
