"""Benchmark: how many Cycles samples per pixel a spec needs, by its render noise.

A render at ``spp`` samples differs from the noise-free image by Monte Carlo noise. That
noise matters only where it is comparable with the sensor's. For each spec this renders a
few of its test rotations at several sample counts and once at a high reference count
(another ``cycles.seed``, so the two noises are independent), blurs both by a Gaussian of
the spec's sharpest condition (``psf_fwhm_arcsec``: what reaches the sensor), and compares,
over the object's footprint (reference above 1% of its peak):

- the render noise: the rms of ``blur(spp) - blur(reference)``, corrected for the
  reference's own noise (which falls as 1 / sqrt(samples));
- the sensor noise at the least noise scale the spec draws: shot noise of the blurred
  signal and the sky, read noise and ADU quantisation
  (:meth:`rsobench.sim.degrade.SensorModel.noise_sigma` per pixel).

It prints, per spec and sample count, the ratio of the two rms figures and the seconds a
frame. A ratio of 0.1 adds 0.5% to the noise variance of a degraded image.

Usage: ``python benchmarks/bench_render_noise.py datasets/iss-ladder.toml
datasets/iss-ladder-low.toml [--spp 16 32 64 128] [--reference 1024] [--frames 6]``
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time

import numpy as np
from scipy import ndimage

from rsobench.dataset.generate import resolve_observation, sample_table, scene_config
from rsobench.dataset.spec import load_spec
from rsobench.sim.geometry import pixel_scale_arcsec
from rsobench.sim.scene import SceneRenderer
from rsobench.sim.units import FWHM_PER_SIGMA


def render_set(config, eulers) -> tuple[np.ndarray, float]:
    """The frames of ``eulers`` under ``config`` and the seconds a frame (after the build)."""
    with tempfile.TemporaryDirectory() as scratch, SceneRenderer(config, scratch) as renderer:
        renderer.render(tuple(eulers[0]))            # builds the scene; not timed
        start = time.perf_counter()
        frames = np.stack([renderer.render(tuple(e)) for e in eulers])
        return frames, (time.perf_counter() - start) / len(eulers)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="+", help="dataset spec TOML files")
    parser.add_argument("--spp", type=int, nargs="+", default=[16, 32, 64, 128])
    parser.add_argument("--reference", type=int, default=1024, help="samples of the reference render")
    parser.add_argument("--frames", type=int, default=6, help="test rotations rendered")
    args = parser.parse_args()

    for path in args.specs:
        spec = load_spec(path)
        obs = resolve_observation(spec)
        table = sample_table(spec, obs).drop_duplicates("sample_id")
        eulers = table[table.split == "test"][["euler_x", "euler_y", "euler_z"]].to_numpy()[:args.frames]
        base = scene_config(spec, obs, threads=0)
        scale = pixel_scale_arcsec(spec.telescope.pixel_pitch_um, spec.telescope.focal_length_m)
        sharpest = min(spec.conditions, key=lambda c: c.psf_fwhm_arcsec or np.inf)
        sigma_px = (sharpest.psf_fwhm_arcsec or 1.55) / scale / FWHM_PER_SIGMA
        blur = lambda images: ndimage.gaussian_filter(images, (0, sigma_px, sigma_px))  # noqa: E731
        reference, _ = render_set(dataclasses.replace(base, samples=args.reference, seed=1), eulers)
        reference = blur(reference)
        footprint = reference > 0.01 * reference.max(axis=(1, 2), keepdims=True)
        sensor = sharpest.sensor
        least = min(sensor.noise_scale)
        sensor_rms = float(np.sqrt(np.mean([sensor.noise_sigma(least, v) ** 2 for v in reference[footprint]])))
        print(f"{spec.dataset_id}: range {obs.range_m / 1e3:.0f} km, {args.frames} test rotations, blur FWHM "
              f"{sharpest.psf_fwhm_arcsec:g}\" ({sharpest.name}), footprint {footprint.sum() / args.frames:.0f} px, "
              f"sensor noise {sensor_rms:.3g} (noise scale {least:g})")
        for spp in args.spp:
            frames, seconds = render_set(dataclasses.replace(base, samples=spp), eulers)
            diff = blur(frames)[footprint] - reference[footprint]
            render_rms = float(np.sqrt(max(np.mean(diff**2) * (1 - spp / (spp + args.reference)), 0.0)))
            print(f"  {spp:5d} spp: render noise {render_rms:.3g}, ratio {render_rms / sensor_rms:.3f}, "
                  f"{seconds:.3f} s a frame", flush=True)


if __name__ == "__main__":
    main()
