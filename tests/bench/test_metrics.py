"""Metrics against scikit-image and independent formulas."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_cdt
from scipy.spatial.transform import Rotation
from skimage.metrics import mean_squared_error, peak_signal_noise_ratio, structural_similarity

from rsobench.bench.metrics import (angular_error, footprint, image_metrics, mse, paper_psnr, pose_summary, psnr,
                                    rotation_mse, speed_orientation_score, ssim, summarize)
from rsobench.errors import SpecError
from rsobench.methods.pose import RandomRotation


@pytest.fixture
def pair():
    rng = np.random.default_rng(3)
    truth = np.zeros((135, 240))
    truth[50:80, 100:140] = rng.random((30, 40)) * 0.6
    estimate = np.clip(truth + rng.normal(0, 0.02, truth.shape), 0, 1)
    return estimate, truth


def test_metrics_match_scikit_image(pair):
    estimate, truth = pair
    assert mse(estimate, truth) == pytest.approx(mean_squared_error(truth, estimate), rel=1e-12)
    assert psnr(estimate, truth) == pytest.approx(peak_signal_noise_ratio(truth, estimate, data_range=1), rel=1e-12)
    expected = structural_similarity(truth, estimate, data_range=1, gaussian_weights=True, sigma=1.5,
                                     use_sample_covariance=False)
    assert ssim(estimate, truth) == pytest.approx(expected, rel=1e-12)
    assert ssim(truth, truth) == pytest.approx(1.0)


def test_footprint_scores_are_harsher(pair):
    from scipy.ndimage import gaussian_filter

    _, truth = pair
    estimate = gaussian_filter(truth, 1.5)      # a blur: the black sky stays right
    mask = footprint(truth)
    # independently: every pixel within 3 steps (4-connected) of one brighter than 1e-3
    expected = distance_transform_cdt(truth <= 1e-3, metric="taxicab") <= 3
    np.testing.assert_array_equal(mask, expected)
    assert mask[60, 120] and not mask[5, 5]
    row = image_metrics(estimate, truth)
    assert row["mse_footprint"] > row["mse"] and row["ssim_footprint"] < row["ssim"]
    assert row["mse_footprint"] == pytest.approx(((estimate - truth)[mask] ** 2).mean())


def test_paper_psnr_relation():
    # The paper's MSE 8.36e-4 on [0, 1] images with a peak of 255 gives 78.9 dB for the mean
    # MSE; the paper reports 79.9 dB, a mean of per-image PSNRs, which is never below the
    # PSNR of the mean MSE (Jensen) and is 1 dB above it for a log-normal spread of the
    # per-image MSEs with sigma 0.68 (10 / ln 10 * sigma^2 / 2 = 1.0 dB).
    assert paper_psnr(8.36e-4) == pytest.approx(78.9, abs=0.05)
    assert paper_psnr(8.36e-4) - 10 * np.log10(1 / 8.36e-4) == pytest.approx(20 * np.log10(255))
    per_image = np.random.default_rng(0).lognormal(0.0, 0.68, 200_000)
    per_image *= 8.36e-4 / per_image.mean()
    mean_of_psnrs = np.mean([paper_psnr(m) for m in per_image[:20_000]])
    assert mean_of_psnrs > paper_psnr(per_image.mean())
    assert mean_of_psnrs == pytest.approx(79.9, abs=0.1)


def test_rotation_metrics_against_scipy():
    a = Rotation.random(50, random_state=1)
    b = Rotation.random(50, random_state=2)
    np.testing.assert_allclose(angular_error(a.as_matrix(), b.as_matrix()), (a.inv() * b).magnitude(), atol=1e-7)
    np.testing.assert_allclose(angular_error(a.as_matrix(), a.as_matrix()), 0, atol=1e-7)
    flip = Rotation.from_rotvec([0, 0, np.pi]).as_matrix()
    assert angular_error(flip, np.eye(3))[0] == pytest.approx(np.pi)
    np.testing.assert_allclose(rotation_mse(a.as_matrix(), b.as_matrix()),
                               ((a.as_matrix() - b.as_matrix()) ** 2).reshape(50, 9).mean(axis=1))


def test_angular_error_is_precise_near_zero():
    for angle in (1e-9, 1e-7, 1e-4):
        small = Rotation.from_rotvec([angle, 0, 0]).as_matrix()
        assert angular_error(small, np.eye(3))[0] == pytest.approx(angle, rel=1e-6)


def test_angular_error_refuses_matrices_that_are_not_rotations():
    reflection = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(SpecError, match=r"predicted = 'matrix 0: .*det -1.000000': rotation matrices"):
        angular_error(reflection, np.eye(3))
    sheared = np.eye(3)
    sheared[0, 1] = 1e-3
    with pytest.raises(SpecError, match="orthonormal within 0.0001"):
        angular_error(np.eye(3), sheared)
    with pytest.raises(SpecError, match=r"predicted = 'shape \(1, 2, 2\)': \(N, 3, 3\) rotation matrices"):
        rotation_mse(np.eye(2), np.eye(3))


def test_speed_score_and_pose_summary():
    tiny = Rotation.from_rotvec([np.radians(0.1), 0, 0]).as_matrix()
    big = Rotation.from_rotvec([0, np.radians(25), 0]).as_matrix()
    scores = speed_orientation_score(np.stack([tiny, big]), np.stack([np.eye(3)] * 2))
    assert scores[0] == 0 and scores[1] == pytest.approx(np.radians(25))
    summary = pose_summary(np.radians([1.0, 8.0, 15.0, 25.0, np.nan]))
    assert summary["n"] == 4
    assert [summary[f"acc_{d}deg"] for d in (5, 10, 20, 30)] == [0.25, 0.5, 0.75, 1.0]


def test_random_rotations_score_chance():
    # the mean geodesic error of uniform rotations is pi/2 + 2/pi = 2.21 rad
    predicted = RandomRotation(seed=4).predict(np.zeros((20000, 2, 2)))
    errors = angular_error(predicted, np.repeat(np.eye(3)[None], 20000, axis=0))
    assert errors.mean() == pytest.approx(np.pi / 2 + 2 / np.pi, abs=0.02)
    np.testing.assert_array_equal(predicted, RandomRotation(seed=4).predict(np.zeros((20000, 2, 2))))


def test_summarize_and_shape_errors():
    s = summarize([1.0, 2.0, 3.0, 4.0, np.nan])
    assert s["n"] == 4 and s["median"] == 2.5 and s["q1"] == 1.75 and s["q3"] == 3.25
    with pytest.raises(ValueError, match="shape"):
        mse(np.zeros((3, 3)), np.zeros((3, 4)))
