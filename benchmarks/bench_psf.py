"""Benchmark: ePSF build time from ~1,500 stars (as the paper), and the star-frame simulation.

It simulates the default star field (``StarFieldSpec()``: 0.5 m, 0.598"/px, r0 = 7 cm at
500 nm, 30 deg from zenith) with enough frames for ~1,500 usable stars (11 frames of 200
stars by default; the default spec's 8 frames give ~1,070), timing the simulation with a
cold PSF bank. Then it times ``build_epsf(frames, oversampling=2, maxiters=10)`` ``repeats``
times and reports the median, with the ePSF's quality against the PSF put into the frames
(FWHM and normalised L2 residual) and the von Kármán seeing formula.

Usage: ``python benchmarks/bench_psf.py [--repeats 3] [--frames 11] [--maxiters 10]``
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from rsobench.sim import stars
from rsobench.sim.epsf import build_epsf, kernel_fwhm_px
from rsobench.sim.units import FWHM_PER_SIGMA


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="ePSF builds to time")
    parser.add_argument("--frames", type=int, default=11, help="star frames to simulate")
    parser.add_argument("--maxiters", type=int, default=10, help="EPSFBuilder iterations")
    args = parser.parse_args()

    spec = dataclasses.replace(stars.StarFieldSpec(), frames=args.frames)
    print(f"star field: {spec.frames} frames of {spec.stars_per_frame} stars, "
          f"{spec.frame_size_px[1]} x {spec.frame_size_px[0]} px, "
          f"{spec.pixel_scale_arcsec:.3f}\"/px, PSF bank {spec.bank_size} x "
          f"{spec.screens_per_star} screens x {len(spec.wavelengths_nm)} wavelengths, "
          f"{stars._cores()} cores")
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        stars._psf_bank(stars._Optics.from_spec(spec))
        bank_s = time.perf_counter() - start
        frames = stars.simulate_star_frames(spec, Path(out))
        simulate_s = time.perf_counter() - start
        print(f"simulation: {simulate_s:.1f} s ({bank_s:.1f} s PSF bank, "
              f"{(simulate_s - bank_s) / spec.frames:.2f} s per frame)")

        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            result = build_epsf(frames, oversampling=2, maxiters=args.maxiters)
            times.append(time.perf_counter() - start)
        print(f"ePSF build ({result.n_stars} stars, oversampling 2, maxiters "
              f"{args.maxiters}): median {statistics.median(times):.1f} s of "
              f"{', '.join(f'{t:.1f}' for t in times)} s")

    truth = stars.true_mean_psf(spec, result.kernel.shape[0])
    l2 = np.linalg.norm(result.kernel - truth) / np.linalg.norm(truth)
    seeing = np.mean([stars.seeing_fwhm_arcsec(spec.r0_m, w, spec.zenith_angle_deg,
                                               spec.outer_scale_m) for w in spec.wavelengths_nm])
    optical, step = stars.mean_optical_psf(spec)
    theory, _ = stars.theoretical_optical_psf(spec)
    scale = spec.pixel_scale_arcsec
    print(f"FWHM: ePSF kernel {result.fwhm_px:.3f} px, true mean PSF "
          f"{kernel_fwhm_px(truth):.3f} px (on the detector: jitter and pixel included)")
    print(f"      optical PSF (no pixel) {kernel_fwhm_px(optical) * step:.3f}\", its "
          f"theory {kernel_fwhm_px(theory) * step:.3f}\", seeing formula {seeing:.3f}\" "
          f"({seeing / scale:.2f} px), with the jitter in quadrature "
          f"{math.hypot(seeing, FWHM_PER_SIGMA * spec.jitter_arcsec):.3f}\"")
    print(f"normalised L2 residual, ePSF kernel vs true mean PSF: {l2:.4f}")


if __name__ == "__main__":
    main()
