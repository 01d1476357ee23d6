"""The recovery baselines (``none``, ``arnoldi-tikhonov``, ``hgmres``, ``gk-tikhonov``), one core.

- ``test_recovery``: each method as ``rsobench evaluate`` runs it (from the registry with the
  defaults of ``baselines/<name>.toml``: 20, 20 and 10 iterations, float32 FFTs), restoring
  one evaluation batch of 8 degraded frames with the ePSF and the estimated noise figure.
- ``test_gk_tikhonov_operator``: Golub-Kahan-Tikhonov (10 iterations) on the same 4 frames
  (sky subtracted, as the method does) with a prebuilt operator: FFT float64, FFT float32,
  and direct convolution (:class:`~rsobench.sim.blur.DirectBlurOperator`, as TRIPS-Py
  blurs). The ratios are in the summary; the largest difference of each restoration from
  the FFT float64 one is in ``extra_info``.
- ``test_gk_tikhonov_batch``: the same on 16 frames (float32 FFTs) with ``batch_size``
  2 to 16, the images per batched recurrence (small batches keep a batch's bases in cache).

GK-Tikhonov at 10 iterations cannot meet the discrepancy principle on these frames; its
warning is silenced here.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = [pytest.mark.usefixtures("one_core"),
              pytest.mark.filterwarnings("ignore::rsobench.methods.deconvolution.DiscrepancyWarning")]

EVALUATE_BATCH = 8      # rsobench evaluate --batch-size
OPERATOR_IMAGES = 4
OPERATORS = {"fft-float64": ("BlurOperator", np.float64), "fft-float32": ("BlurOperator", np.float32),
             "direct-float64": ("DirectBlurOperator", np.float64)}
_restored: dict[str, np.ndarray] = {}


@pytest.mark.benchmark(group="recovery")
@pytest.mark.parametrize("method", ["none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov"])
def test_recovery(benchmark, record_images, method, degraded, psf, noise_sigma):
    from rsobench.methods.registry import get_method

    recovery = get_method(method, task="recovery")
    images, sigma = degraded[:EVALUATE_BATCH], noise_sigma[:EVALUATE_BATCH]
    result = benchmark(recovery.restore, images, psf, sigma)
    restored = result[0] if isinstance(result, tuple) else result
    assert restored.shape == images.shape
    record_images(EVALUATE_BATCH, **recovery.params)


def _sky_subtracted(degraded, count):
    images = np.asarray(degraded[:count], dtype=np.float64)
    return images - np.median(images, axis=(-2, -1), keepdims=True)


@pytest.mark.benchmark(group="gk-tikhonov operator")
@pytest.mark.parametrize("operator", list(OPERATORS))
def test_gk_tikhonov_operator(benchmark, record_images, slow_rounds, operator, degraded, psf, noise_sigma):
    from rsobench.methods.deconvolution import gk_tikhonov
    from rsobench.sim import blur

    name, dtype = OPERATORS[operator]
    images = _sky_subtracted(degraded, OPERATOR_IMAGES)
    op = getattr(blur, name)(psf, images.shape[-2:], dtype=dtype)
    kwargs = dict(iterations=10, operator=op, batch_size=OPERATOR_IMAGES)
    sigma = noise_sigma[:OPERATOR_IMAGES]
    if name == "DirectBlurOperator":        # ~2 s a call: fixed rounds, nothing to warm up
        restored, _ = benchmark.pedantic(gk_tikhonov, (images, None, sigma), kwargs, rounds=slow_rounds)
    else:
        restored, _ = benchmark(gk_tikhonov, images, None, sigma, **kwargs)
    info = {"iterations": 10, "batch_size": OPERATOR_IMAGES, "fft_dtype": np.dtype(dtype).name}
    _restored[operator] = restored
    if operator != "fft-float64" and "fft-float64" in _restored:
        info["max_abs_difference_vs_fft_float64"] = float(np.abs(restored - _restored["fft-float64"]).max())
    record_images(OPERATOR_IMAGES, **info)


@pytest.mark.benchmark(group="gk-tikhonov batch")
@pytest.mark.parametrize("batch_size", [2, 4, 8, 16])
def test_gk_tikhonov_batch(benchmark, record_images, batch_size, degraded, psf, noise_sigma):
    from rsobench.methods.deconvolution import gk_tikhonov
    from rsobench.sim.blur import BlurOperator

    images = _sky_subtracted(degraded, 16)
    op = BlurOperator(psf, images.shape[-2:], dtype=np.float32)
    benchmark(gk_tikhonov, images, None, noise_sigma[:16], iterations=10, operator=op, batch_size=batch_size)
    record_images(16, iterations=10, batch_size=batch_size, fft_dtype="float32")
