"""Benchmark: degradation throughput on 240 x 135 images with a 25 x 25 kernel.

Times :func:`rsobench.sim.degrade.degrade_batch` (PSF + halo convolution by FFT, bloom,
sky, shot and read noise, ADU, clipping) on batches of 16 images with one core, against
the same blur done by direct convolution (``scipy.signal.convolve2d``) in the same run.
Reports the median of ``repeats`` runs. Aim: at least 100 images/s per core.

Usage: ``python benchmarks/bench_degrade.py [--repeats 5] [--images 256]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import scipy.fft
from scipy.signal import convolve2d

from rsobench.sim.blur import BlurOperator
from rsobench.sim.degrade import SensorModel, degrade_batch, effective_kernel


def gaussian_kernel(sigma: float, size: int = 25) -> np.ndarray:
    y, x = np.mgrid[:size, :size] - size // 2
    k = np.exp(-(x**2 + y**2) / (2 * sigma**2))
    return k / k.sum()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--images", type=int, default=256)
    parser.add_argument("--batch", type=int, default=16)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    clean = np.zeros((args.images, 135, 240))
    clean[:, 40:95, 90:150] = rng.random((args.images, 55, 60)) * 0.6
    kernel = gaussian_kernel(1.1)
    rows = []
    for label, sensor in (("PSF only (no halo)", SensorModel(halo_fraction=0.0)),
                          ("PSF + halo (default)", SensorModel())):
        blur = BlurOperator(effective_kernel(kernel, sensor), (135, 240))
        rates = []
        with scipy.fft.set_workers(1):
            for _ in range(args.repeats):
                start = time.perf_counter()
                for i in range(0, args.images, args.batch):
                    rngs = [np.random.default_rng(j) for j in range(i, i + args.batch)]
                    degrade_batch(clean[i:i + args.batch], blur, sensor, rngs)
                rates.append(args.images / (time.perf_counter() - start))
        rows.append((label, blur.psf.shape[0], statistics.median(rates)))
    direct = []
    for _ in range(max(1, args.repeats // 2)):
        start = time.perf_counter()
        for image in clean[:32]:
            convolve2d(image, kernel, mode="same")
        direct.append(32 / (time.perf_counter() - start))
    print(f"degradation on one core, 240 x 135, batches of {args.batch}, median of {args.repeats}:")
    for label, size, rate in rows:
        print(f"  {label:22s} kernel {size:3d} px: {rate:7.1f} images/s")
    print(f"  direct convolution of the 25 px kernel alone (scipy.signal.convolve2d): {statistics.median(direct):.1f} images/s")


if __name__ == "__main__":
    main()
