"""Recovery and pose metrics.

Images are on the photometric scale, so PSNR and SSIM use ``data_range = 1``. The paper's
PSNR (79.9 dB at a mean MSE of 8.36e-4) matches a peak of 255 applied to [0, 1] images:
``10 log10(255^2 / 8.36e-4) = 78.9`` dB for the mean MSE, and the mean of per-image PSNRs
is higher than that (Jensen), whereas the correct ``data_range = 1`` figure for that MSE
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
"""

from __future__ import annotations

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


def _rotations(predicted, truth) -> tuple[np.ndarray, np.ndarray]:
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, 3, 3)
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 3, 3)
    if predicted.shape != truth.shape:
        raise ValueError(f"predicted shape {predicted.shape} differs from truth shape {truth.shape}")
    return predicted, truth


def angular_error(predicted, truth) -> np.ndarray:
    """Geodesic distance between rotation matrices, radians in [0, pi], per pair (N,)."""
    predicted, truth = _rotations(predicted, truth)
    cos = (np.einsum("nij,nij->n", predicted, truth) - 1) / 2
    return np.arccos(np.clip(cos, -1.0, 1.0))


def rotation_mse(predicted, truth) -> np.ndarray:
    """Mean of the squared differences of the 9 matrix entries, per pair (N,)."""
    predicted, truth = _rotations(predicted, truth)
    return ((predicted - truth) ** 2).mean(axis=(1, 2))


def summarize(values) -> dict[str, float]:
    """Mean, std, median and quartiles of finite values."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if not len(values):
        return {"n": 0}
    q1, median, q3 = np.percentile(values, [25, 50, 75])
    return {"n": int(len(values)), "mean": float(values.mean()), "std": float(values.std()),
            "median": float(median), "q1": float(q1), "q3": float(q3),
            "min": float(values.min()), "max": float(values.max())}
