"""How much Monte Carlo noise a render carries: the figures that choose a spec's sampling.

A Cycles render is the noise-free image plus Monte Carlo noise. Two figures say whether
that noise matters, both measured against two reference renders of two other
``cycles.seed`` values (so the three noises are independent):

- **ratio**: the rms render noise after a Gaussian blur of the sharpest condition's FWHM
  (what reaches the sensor), over the rms sensor noise at the least noise scale drawn
  (:meth:`rsobench.sim.degrade.SensorModel.noise_sigma` per pixel), both over the
  blurred object's footprint (the reference above 1% of its peak). Render noise of ratio
  r adds r^2 to the degraded image's noise variance;
- **truth noise**: the rms render noise of the unblurred frame over its mean signal, both
  over the object's pixels (the reference above 1% of its peak, unblurred): how far the
  clean image, the truth every recovery is scored against, lies from the noise-free one;
- **truth MSE**: the render noise's mean square over the recovery metrics' footprint
  (:func:`rsobench.bench.metrics.footprint`): what it adds to the expected footprint MSE of
  any restoration (one that does not see the truth's own noise), so the floor below which
  no recovery row can score.

The references' own noise is taken out exactly, whatever the sampling: with ``a`` and
``b`` the references and ``m = (a + b) / 2``, ``E[(x - m)^2] = var(x) + var(m)`` and
``var(m) = E[(a - b)^2] / 4``, so ``var(x) = mean((x - m)^2) - mean((a - b)^2) / 4``.
(Under adaptive sampling the noise of a pixel is not ``1 / samples``, so the usual
``samples`` correction does not apply there.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..sim.degrade import SensorModel
from ..sim.units import FWHM_PER_SIGMA
from .metrics import footprint

FOOTPRINT_OF_PEAK = 0.01          # the object's pixels: the (blurred or unblurred) reference above 1% of its peak


@dataclass(frozen=True)
class RenderNoise:
    """A set of renders' noise figures (see the module docstring)."""

    render_rms: float         # after the blur, over the blurred object's pixels
    sensor_rms: float         # the sensor's least noise over the same pixels
    truth_rms: float          # unblurred, over the unblurred object's pixels
    truth_signal: float       # the reference's mean over the same pixels
    truth_mse_footprint: float  # unblurred, the mean square over the recovery metrics' footprint
    footprint_px: float       # blurred object's pixels a frame

    @property
    def ratio(self) -> float:
        """Render noise over the sensor's least noise, after the sharpest blur."""
        return self.render_rms / self.sensor_rms

    @property
    def truth_noise(self) -> float:
        """The unblurred render noise as a fraction of the footprint's mean signal."""
        return self.truth_rms / self.truth_signal


def _excess_variance(frames: np.ndarray, a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    mean = (a + b) / 2
    return max(float(np.mean((frames - mean)[mask] ** 2) - np.mean((a - b)[mask] ** 2) / 4), 0.0)


def render_noise(frames, reference_a, reference_b, blur_fwhm_px: float, sensor: SensorModel,
                 noise_scale: float) -> RenderNoise:
    """The noise figures of ``frames`` (N, H, W) against two independent references.

    Parameters
    ----------
    frames, reference_a, reference_b : array_like, (N, H, W)
        The renders measured and two references of the same rotations, each with its own
        ``cycles.seed``, on the photometric scale.
    blur_fwhm_px : float
        FWHM of the Gaussian that stands for the sharpest condition's PSF, in pixels.
    sensor : SensorModel
        The condition's sensor; its noise at ``noise_scale`` (the least the spec draws) is
        the yardstick of the ratio.
    """
    frames, a, b = (np.asarray(x, dtype=np.float64) for x in (frames, reference_a, reference_b))
    if not frames.shape == a.shape == b.shape or frames.ndim != 3:
        raise ValueError(f"frames and references must be (N, H, W) of one shape, got {frames.shape}, "
                         f"{a.shape}, {b.shape}")
    sigma = blur_fwhm_px / FWHM_PER_SIGMA
    blur = lambda x: ndimage.gaussian_filter(x, (0, sigma, sigma))  # noqa: E731
    bx, ba, bb = blur(frames), blur(a), blur(b)
    mean = (ba + bb) / 2
    blurred_mask = mean > FOOTPRINT_OF_PEAK * mean.max(axis=(1, 2), keepdims=True)
    sensor_var = np.mean([sensor.noise_sigma(noise_scale, v) ** 2 for v in mean[blurred_mask]])
    truth = (a + b) / 2
    object_mask = truth > FOOTPRINT_OF_PEAK * truth.max(axis=(1, 2), keepdims=True)
    scored = np.stack([footprint(t) for t in truth])
    return RenderNoise(render_rms=float(np.sqrt(_excess_variance(bx, ba, bb, blurred_mask))),
                       sensor_rms=float(np.sqrt(sensor_var)),
                       truth_rms=float(np.sqrt(_excess_variance(frames, a, b, object_mask))),
                       truth_signal=float(truth[object_mask].mean()),
                       truth_mse_footprint=_excess_variance(frames, a, b, scored),
                       footprint_px=float(blurred_mask.sum() / len(frames)))
