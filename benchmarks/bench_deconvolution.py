"""Benchmark: images/s of the deconvolution baselines on one core, FFT vs direct convolution.

A batch of synthetic satellite images (135 x 240, a body, a truss and four solar bars on
black) is blurred by a 25 x 25 Gaussian PSF (FWHM 2.6 px) with noise sigma 1e-3. Each
method runs on batches of 4, 8 and 16 (``batch_size`` equal to the batch) with a prebuilt
operator, ``repeats`` times after a warm-up; the table gives the median images/s, the
range, and the blurs (forward + adjoint) per image. GK-Tikhonov (10 iterations) then runs
on the same images with ``DirectBlurOperator`` (``scipy.signal.convolve2d`` /
``correlate2d`` per image, as TRIPS-Py blurs) in the same run, and the ratio of the two
medians is printed with the largest difference between their restorations.

One core: BLAS and OpenMP are limited to one thread (set before numpy is imported) and
the FFTs run under ``scipy.fft.set_workers(1)``. The load average is printed, since other
processes on the machine slow every number here.

Usage: ``python benchmarks/bench_deconvolution.py [--repeats 5] [--batches 4 8 16]
[--direct-images 4] [--direct-repeats 3]``
"""

from __future__ import annotations

import os

for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft  # noqa: E402

from rsobench.sim.blur import BlurOperator, DirectBlurOperator  # noqa: E402
from rsobench.methods.deconvolution import (  # noqa: E402
    arnoldi_tikhonov,
    gk_tikhonov,
    hybrid_gmres,
)

SHAPE = (135, 240)
SIGMA = 1e-3


def gaussian_psf(size: int = 25, fwhm: float = 2.6) -> np.ndarray:
    r = size // 2
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    kernel = np.exp(-(xx ** 2 + yy ** 2) / (2 * (fwhm / 2.3548) ** 2))
    return kernel / kernel.sum()


def satellites(n: int, rng: np.random.Generator) -> np.ndarray:
    h, w = SHAPE
    truth = np.zeros((n, h, w))
    for i in range(n):
        cy, cx = h // 2 + rng.integers(-10, 11), w // 2 + rng.integers(-20, 21)
        truth[i, cy - 12:cy + 12, cx - 20:cx + 20] = 0.8
        truth[i, cy - 3:cy + 3, cx - 90:cx + 90] = 0.5
        for side in (-1, 1):
            truth[i, cy - 30:cy + 30, cx + side * 65 - 5:cx + side * 65 + 5] = 0.35
    return truth


def time_method(method, images, op, iterations, repeats):
    """Median and range of images/s over ``repeats`` runs after a warm-up, and blurs/image."""
    kwargs = dict(iterations=iterations, operator=op, batch_size=len(images))
    method(images, None, SIGMA, **kwargs)
    rates = []
    op.n_forward = op.n_adjoint = 0
    for _ in range(repeats):
        start = time.perf_counter()
        restored, _ = method(images, None, SIGMA, **kwargs)
        rates.append(len(images) / (time.perf_counter() - start))
    blurs = (op.n_forward + op.n_adjoint) / (repeats * len(images))
    return statistics.median(rates), min(rates), max(rates), blurs, restored


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per row")
    parser.add_argument("--batches", type=int, nargs="+", default=[4, 8, 16],
                        help="batch sizes")
    parser.add_argument("--direct-images", type=int, default=4,
                        help="images for the direct-convolution run")
    parser.add_argument("--direct-repeats", type=int, default=3,
                        help="timed runs with direct convolution")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)  # GK at 10 steps cannot meet the DP

    rng = np.random.default_rng(0)
    psf = gaussian_psf()
    fft = BlurOperator(psf, SHAPE)
    fft32 = BlurOperator(psf, SHAPE, dtype=np.float32)
    truth = satellites(max(args.batches), rng)
    images = fft.forward(truth) + SIGMA * rng.standard_normal(truth.shape)

    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, one used; "
          f"numpy {np.__version__}, scipy {scipy.__version__}; load average "
          f"{os.getloadavg()[0]:.2f}")
    print(f"images {SHAPE[0]} x {SHAPE[1]}, PSF {psf.shape[0]} x {psf.shape[1]}, FFT grid "
          f"{fft.fft_shape[0]} x {fft.fft_shape[1]}, noise sigma {SIGMA}, "
          f"{args.repeats} repeats, medians")
    rows = [("gk_tikhonov", gk_tikhonov, 10, "FFT float64", fft),
            ("gk_tikhonov", gk_tikhonov, 10, "FFT float32", fft32),
            ("arnoldi_tikhonov", arnoldi_tikhonov, 20, "FFT float64", fft),
            ("hybrid_gmres", hybrid_gmres, 20, "FFT float64", fft)]
    header = (f"{'method':<17} {'iter':>4}  {'operator':<12} {'batch':>5}  {'images/s':>8}  "
              f"{'range':>13}  {'blurs/img':>9}")
    print(header)
    print("-" * len(header))
    results = {}
    with scipy.fft.set_workers(1):
        for name, method, iterations, label, op in rows:
            for batch in args.batches:
                median, low, high, blurs, _ = time_method(method, images[:batch], op,
                                                          iterations, args.repeats)
                results[name, label, batch] = median
                print(f"{name:<17} {iterations:>4}  {label:<12} {batch:>5}  {median:>8.1f}  "
                      f"{low:>6.1f}-{high:<6.1f}  {blurs:>9.0f}")

        few = images[:args.direct_images]
        direct_rate, low, high, blurs, direct = time_method(
            gk_tikhonov, few, DirectBlurOperator(psf, SHAPE), 10, args.direct_repeats)
        print(f"{'gk_tikhonov':<17} {10:>4}  {'direct':<12} {len(few):>5}  "
              f"{direct_rate:>8.2f}  {low:>6.2f}-{high:<6.2f}  {blurs:>9.0f}")
        fft_rate, *_, restored = time_method(gk_tikhonov, few, fft, 10, args.repeats)
    difference = np.abs(restored - direct).max()
    best = max(results["gk_tikhonov", "FFT float64", b] for b in args.batches)
    print(f"\nGK-Tikhonov (10 iterations), FFT float64 / direct convolution: "
          f"{fft_rate / direct_rate:.1f}x on the same {len(few)} images "
          f"({best / direct_rate:.1f}x at the best batch above); "
          f"largest difference between their restorations {difference:.1e}")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
