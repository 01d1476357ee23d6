"""Benchmark: what rendering each distinct rotation once (``render.duplicates = "once"``) changes.

An Euler grid names many rotations more than once (the paper's 24^3 grid: 13,824 samples,
6,384 rotations). Blender builds each object matrix from the Euler triple in float32, so
two triples of one rotation give matrices that differ in the last bits, and Cycles' paths
differ where that moves a ray across an edge. This renders, for a few rotation groups, two
of their triples with the same ``cycles.seed``, and for comparison one triple with another
seed (an independent Monte Carlo draw), and prints over the object's footprint (above 1% of
the peak), blurred by a Gaussian of the sharpest condition (what reaches the sensor):

- the rms of the two triples' difference (what "once" removes between duplicates);
- the rms of the two seeds' difference (the render's own Monte Carlo noise);
- the sensor noise at the least noise scale the spec draws;
- the renders "each" and "once" take, and the seconds a frame.

Usage: ``python benchmarks/bench_duplicate_renders.py datasets/iss-paper.toml [--groups 6]``
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from scipy import ndimage

from bench_render_noise import render_set
from rsobench.dataset.generate import render_groups, resolve_observation, sample_table, scene_config
from rsobench.dataset.spec import load_spec
from rsobench.sim.geometry import pixel_scale_arcsec
from rsobench.sim.units import FWHM_PER_SIGMA


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", help="a dataset spec TOML file with an Euler grid")
    parser.add_argument("--groups", type=int, default=6, help="rotation groups rendered")
    args = parser.parse_args()

    spec = load_spec(args.spec)
    obs = resolve_observation(spec)
    samples = sample_table(spec, obs).drop_duplicates("sample_id")
    groups = [ids for ids in render_groups(samples, "once").values() if len(ids) > 1]
    if not groups:
        raise SystemExit(f"{args.spec}: no rotation is named twice; 'once' changes nothing")
    picked = [groups[k] for k in np.random.default_rng(0).choice(len(groups), args.groups, replace=False)]
    euler = samples.set_index("sample_id")[["euler_x", "euler_y", "euler_z"]]
    first = euler.loc[[ids[0] for ids in picked]].to_numpy()
    second = euler.loc[[ids[1] for ids in picked]].to_numpy()
    config = scene_config(spec, obs, threads=0)
    a, seconds = render_set(config, first)
    b, _ = render_set(config, second)
    c, _ = render_set(dataclasses.replace(config, seed=config.seed + 1), first)

    scale = pixel_scale_arcsec(spec.telescope.pixel_pitch_um, spec.telescope.focal_length_m)
    sharpest = min(spec.conditions, key=lambda cond: cond.psf_fwhm_arcsec or np.inf)
    fwhm = sharpest.psf_fwhm_arcsec or 1.55
    blur = lambda images: ndimage.gaussian_filter(images, (0, fwhm / scale / FWHM_PER_SIGMA,  # noqa: E731
                                                           fwhm / scale / FWHM_PER_SIGMA))
    a, b, c = blur(a), blur(b), blur(c)
    footprint = a > 0.01 * a.max(axis=(1, 2), keepdims=True)
    rms = lambda d: float(np.sqrt(np.mean(d[footprint] ** 2)))  # noqa: E731
    sensor = sharpest.sensor
    least = min(sensor.noise_scale)
    sensor_rms = float(np.sqrt(np.mean([sensor.noise_sigma(least, v) ** 2 for v in a[footprint]])))
    duplicates, monte_carlo = rms(a - b), rms(a - c)
    print(f"{spec.dataset_id}: {len(samples)} samples, {len(render_groups(samples, 'once'))} distinct rotations "
          f"({len(samples) / len(render_groups(samples, 'once')):.2f}x fewer renders with 'once'); "
          f"{args.groups} groups, blur FWHM {fwhm:g}\", footprint {footprint.sum() / args.groups:.0f} px, "
          f"{seconds:.3f} s a frame")
    print(f"  two triples of one rotation, one seed: rms {duplicates:.3g}")
    print(f"  one triple, two seeds (Monte Carlo):   rms {monte_carlo:.3g}  (duplicates / Monte Carlo "
          f"{duplicates / monte_carlo:.2f})")
    print(f"  sensor noise (scale {least:g}):         rms {sensor_rms:.3g}  (duplicates / sensor "
          f"{duplicates / sensor_rms:.3f})")


if __name__ == "__main__":
    main()
