"""Degradation (:func:`rsobench.sim.degrade.degrade_batch`) of a batch of 16 clean frames, one core.

Blur by FFT (the ePSF alone, or the ePSF with the default wide halo: the generator's
kernel), bloom, sky, shot and read noise, whole ADU, clipping; one generator per image,
created in the timed call as the generator does. The aim is at least 100 images/s per core.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("one_core")

BATCH = 16          # rsobench.dataset.work.DEGRADE_BATCH


@pytest.mark.benchmark(group="degrade")
@pytest.mark.parametrize("halo", [False, True], ids=["psf-only", "psf-halo"])
def test_degrade(benchmark, record_images, halo, clean, psf, sensor):
    import dataclasses

    from rsobench.sim.blur import BlurOperator
    from rsobench.sim.degrade import degrade_batch, effective_kernel

    sensor = sensor if halo else dataclasses.replace(sensor, halo_fraction=0.0)
    blur = BlurOperator(effective_kernel(psf, sensor), clean.shape[-2:])
    images = clean[:BATCH]

    def degrade():
        return degrade_batch(images, blur, sensor, [np.random.default_rng(i) for i in range(BATCH)])

    degraded, _ = benchmark(degrade)
    assert degraded.dtype == np.float32 and degraded.shape == images.shape
    record_images(BATCH, kernel_px=blur.psf.shape[0], halo_fraction=sensor.halo_fraction)
