"""The blur operator (:class:`rsobench.sim.blur.BlurOperator`): FFT against direct convolution.

``forward`` on a batch of 16 frames (the generator's degradation batch) with the 25 px
ePSF, one core: by FFT in float64 (what the generator blurs with), in float32 (what the
Krylov baselines use by default), and by direct convolution per image
(:class:`~rsobench.sim.blur.DirectBlurOperator`, ``scipy.signal.convolve2d``, as TRIPS-Py
blurs). The ratios FFT / direct and float32 / float64 are in the summary and in the
numerator's ``extra_info``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("one_core")

BATCH = 16          # rsobench.dataset.work.DEGRADE_BATCH

OPERATORS = {"fft-float64": ("BlurOperator", np.float64), "fft-float32": ("BlurOperator", np.float32),
             "direct-float64": ("DirectBlurOperator", np.float64)}


@pytest.mark.benchmark(group="blur")
@pytest.mark.parametrize("operator", list(OPERATORS))
def test_blur(benchmark, record_images, operator, clean, psf):
    from rsobench.sim import blur

    name, dtype = OPERATORS[operator]
    op = getattr(blur, name)(psf, clean.shape[-2:], dtype=dtype)
    images = clean[:BATCH].astype(dtype)
    result = benchmark(op.forward, images)
    assert result.shape == images.shape
    record_images(BATCH, kernel_px=psf.shape[0], dtype=np.dtype(dtype).name,
                  fft_shape=getattr(op, "fft_shape", None))
