"""Recovery and pose metrics.

Images are on the photometric scale, so PSNR and SSIM use ``data_range = 1``. The paper's
PSNR (79.9 dB at a mean MSE of 8.36e-4) matches a peak of 255 applied to [0, 1] images:
``10 log10(255^2 / 8.36e-4) = 78.9`` dB for the mean MSE, and the paper's figure is a mean
of per-image PSNRs, never below that (Jensen; 1 dB above it for per-image MSEs spread
log-normally with sigma 0.68), whereas the correct ``data_range = 1`` figure for that MSE
is ``10 log10(1 / 8.36e-4) = 30.8`` dB: the paper's PSNRs are ``48.1`` dB too high
(``20 log10 255``). :func:`paper_psnr` converts.

Most of a frame is black sky, which flatters every method in whole-frame scores, so
each image metric is also reported on the object's footprint: the pixels where the
clean image exceeds ``FOOTPRINT_LEVEL``, dilated by ``FOOTPRINT_DILATION_PX``.

References
----------
Wang, Bovik, Sheikh & Simoncelli (2004), Image quality assessment: from error visibility
to structural similarity, IEEE TIP 13(4): SSIM with Gaussian weights, sigma 1.5.
Huynh (2009), Metrics for 3D rotations, J. Math. Imaging Vis. 35: the geodesic distance.
Kisantal et al. (2020), Satellite pose estimation challenge, IEEE TAES 56(5): the SPEED score.
Park et al. (2023), Satellite pose estimation competition 2021, Adv. Space Res. 71: SPEED+
scores, errors below the label precision counted as 0.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import binary_dilation
from skimage.metrics import structural_similarity

FOOTPRINT_LEVEL = 1e-3
FOOTPRINT_DILATION_PX = 3
PAPER_PEAK = 255.0


def _pair(estimate, truth) -> tuple[np.ndarray, np.ndarray]:
    estimate = np.asarray(estimate, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if estimate.shape != truth.shape:
        raise ValueError(f"estimate shape {estimate.shape} differs from truth shape {truth.shape}")
    return estimate, truth


def footprint(truth: np.ndarray) -> np.ndarray:
    """Boolean mask of the object's footprint in a clean (H, W) image."""
    mask = np.asarray(truth) > FOOTPRINT_LEVEL
    return binary_dilation(mask, iterations=FOOTPRINT_DILATION_PX) if mask.any() else mask


def mse(estimate, truth, mask: np.ndarray | None = None) -> float:
    """Mean squared error of one image (over ``mask`` if given)."""
    estimate, truth = _pair(estimate, truth)
    diff = (estimate - truth) ** 2
    return float(diff[mask].mean() if mask is not None else diff.mean())


def psnr(estimate, truth, mask: np.ndarray | None = None, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(data_range^2 / MSE)``."""
    error = mse(estimate, truth, mask)
    return float("inf") if error == 0 else float(10 * np.log10(data_range**2 / error))


def ssim(estimate, truth, mask: np.ndarray | None = None) -> float:
    """SSIM with Wang et al.'s settings (Gaussian weights, sigma 1.5, population
    covariance, K1 = 0.01, K2 = 0.03), data_range 1, via scikit-image; averaged over
    ``mask`` if given."""
    estimate, truth = _pair(estimate, truth)
    value, full = structural_similarity(truth, estimate, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                        use_sample_covariance=False, full=True)
    return float(full[mask].mean()) if mask is not None else float(value)


def paper_psnr(mse_value: float) -> float:
    """The PSNR the paper would report for an MSE on [0, 1] images (peak 255)."""
    return float(10 * np.log10(PAPER_PEAK**2 / mse_value))


def image_metrics(estimate, truth) -> dict[str, float]:
    """MSE, PSNR and SSIM of one image, on the whole frame and on the object's footprint."""
    mask = footprint(truth)
    row = {"mse": mse(estimate, truth), "psnr": psnr(estimate, truth), "ssim": ssim(estimate, truth)}
    if mask.any():
        row.update(mse_footprint=mse(estimate, truth, mask), psnr_footprint=psnr(estimate, truth, mask),
                   ssim_footprint=ssim(estimate, truth, mask))
    else:
        row.update(mse_footprint=float("nan"), psnr_footprint=float("nan"), ssim_footprint=float("nan"))
    row["footprint_px"] = int(mask.sum())
    return row


ROTATION_TOL = 1e-4
ACCURACY_DEG = (5, 10, 20, 30)
SPEED_PRECISION_DEG = 0.169


def check_rotations(matrices, field: str = "rotation") -> np.ndarray:
    """(N, 3, 3) float64 rotation matrices, or SpecError naming ``field``.

    Allowed: finite, orthonormal within :data:`ROTATION_TOL` (max abs entry of
    ``R^T R - I``) and determinant +1 within the same tolerance.
    """
    from ..errors import SpecError

    r = np.asarray(matrices, dtype=np.float64)
    if r.ndim == 2:
        r = r[None]
    if r.ndim != 3 or r.shape[1:] != (3, 3):
        raise SpecError(field, f"shape {r.shape}", "(N, 3, 3) rotation matrices")
    bad = ~np.isfinite(r).all(axis=(1, 2))
    if bad.any():
        raise SpecError(field, f"{int(bad.sum())} matrices with non-finite entries", "finite rotation matrices")
    ortho = np.abs(np.einsum("nki,nkj->nij", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad = (ortho > ROTATION_TOL) | (np.abs(det - 1) > ROTATION_TOL)
    if bad.any():
        k = int(np.argmax(bad))
        raise SpecError(field, f"matrix {k}: |R^T R - I| max {ortho[k]:.2e}, det {det[k]:.6f}",
                        f"rotation matrices: orthonormal within {ROTATION_TOL:g} and determinant +1")
    return r


def _rotation_pair(predicted, truth) -> tuple[np.ndarray, np.ndarray]:
    predicted = check_rotations(predicted, "predicted")
    truth = check_rotations(truth, "truth")
    if predicted.shape != truth.shape:
        raise ValueError(f"predicted shape {predicted.shape} differs from truth shape {truth.shape}")
    return predicted, truth


def angular_error(predicted, truth) -> np.ndarray:
    """Geodesic distance between rotations, radians in [0, pi], per pair (N,).

    ``2 asin(||R1 - R2||_F / (2 sqrt 2))``, which is precise near zero, unlike
    ``arccos((tr(R1^T R2) - 1) / 2)`` (Huynh 2009). Both arguments must be rotations
    (:func:`check_rotations`).
    """
    predicted, truth = _rotation_pair(predicted, truth)
    chord = np.linalg.norm(predicted - truth, axis=(1, 2)) / (2 * np.sqrt(2))
    return 2 * np.arcsin(np.clip(chord, 0.0, 1.0))


def rotation_mse(predicted, truth) -> np.ndarray:
    """Mean of the squared differences of the 9 matrix entries, per pair (N,) (the
    paper's Table 3)."""
    predicted, truth = _rotation_pair(predicted, truth)
    return ((predicted - truth) ** 2).mean(axis=(1, 2))


def speed_orientation_score(predicted, truth) -> np.ndarray:
    """The SPEED+ orientation score per pair: the angular error in radians, 0 below the
    ground truth's precision of 0.169 degrees (Park et al. 2023; Kisantal et al. 2020's
    SPEED score without the threshold is :func:`angular_error`)."""
    error = angular_error(predicted, truth)
    return np.where(np.degrees(error) < SPEED_PRECISION_DEG, 0.0, error)


# The worst value a pose metric can take: what a failed or missing row counts as in every
# figure that ranks (docs/metrics.md). Two rotations a half-turn apart: angle pi, and
# ||R1 - R2||_F^2 = 2 (3 - tr(R1^T R2)) = 8, a mean over the 9 entries of 8/9.
WORST_POSE = {"angular_error": math.pi, "rotation_mse": 8.0 / 9.0, "speed_score": math.pi}
# Recovery metrics where a higher value is worse (the others, PSNR and SSIM, the opposite).
HIGHER_IS_WORSE = ("mse", "mse_footprint")


def worst_recovery_value(metric: str, method_values: np.ndarray, none_value: float) -> float:
    """What a failed recovery row counts as for ``metric``: the worse of ``none``'s value on
    that image (no recovery: the degraded image itself) and the method's own worst row
    (``method_values``, its successful rows); ``none``'s alone where it has none. (The
    worst of the method's rows and ``none``'s value together: no better than either.)"""
    values = np.asarray(method_values, dtype=np.float64)
    candidates = np.append(values[np.isfinite(values)], none_value)
    candidates = candidates[np.isfinite(candidates)]
    if not len(candidates):
        return float("nan")
    return float(candidates.max() if metric in HIGHER_IS_WORSE else candidates.min())


def pose_summary(errors) -> dict[str, float]:
    """:func:`summarize` of angular errors (radians) plus the share within 5, 10, 20 and
    30 degrees (``acc_5deg``...), over the finite values."""
    summary = summarize(errors)
    values = np.asarray(errors, dtype=np.float64)
    values = values[np.isfinite(values)]
    for deg in ACCURACY_DEG:
        summary[f"acc_{deg}deg"] = float(np.mean(values <= np.radians(deg))) if len(values) else float("nan")
    return summary


def summarize(values) -> dict[str, float]:
    """Mean, std, median, quartiles, min and max of the finite values, and ``n``: how
    many values they were taken over."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if not len(values):
        return {"n": 0}
    q1, median, q3 = np.percentile(values, [25, 50, 75])
    return {"n": int(len(values)), "mean": float(values.mean()), "std": float(values.std()),
            "median": float(median), "q1": float(q1), "q3": float(q3),
            "min": float(values.min()), "max": float(values.max())}
