"""Benchmark: the render noise a spec's sampling leaves, and what it costs a frame.

A render differs from the noise-free image by Monte Carlo noise, which matters where it
is comparable with the sensor's noise or with the differences the recovery metrics
score. For each spec this renders a few of its test rotations under each sampling asked
for and twice at a high reference count (``cycles.seed`` 1 and 2, so that the reference's
own noise is measured and taken out), then prints per sampling
(:func:`rsobench.bench.render_noise.render_noise`):

- the **ratio**: rms render noise after a Gaussian of the sharpest condition's FWHM over
  the sensor's least noise (the least noise scale the spec draws), over the blurred
  footprint; a ratio of 0.5 adds a quarter to the noise variance of a degraded image;
- the **truth noise**: rms render noise of the unblurred frame over its mean signal, on the
  object's pixels (above 1% of the peak), and the **truth MSE**: its mean square over the
  recovery metrics' footprint, which every recovery row's footprint MSE carries;
- the seconds a frame on this machine (after the scene is built).

The references may sample adaptively too (the default: at least 1,024 and at most 65,536
samples, threshold 0.0005): their noise is measured from their difference, not assumed.

A sampling is ``SPP`` (fixed, e.g. ``64``), ``aMAX:THRESHOLD`` or ``aMAX:THRESHOLD:MIN``
(adaptive: at most MAX samples, Cycles' noise threshold, at least MIN samples; e.g.
``a1024:0.01:64``), or ``spec`` (the spec's own ``[render]`` sampling).

Usage: ``python benchmarks/bench_render_noise.py datasets/iss-ladder.toml
datasets/iss-ladder-low.toml [--sampling 64 256 a1024:0.01 spec] [--reference a65536:0.0005:1024] [--frames 6]``
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time

import numpy as np

from rsobench.bench.render_noise import render_noise
from rsobench.dataset.generate import resolve_observation, sample_table, scene_config
from rsobench.dataset.spec import load_spec
from rsobench.errors import SpecError
from rsobench.sim.geometry import pixel_scale_arcsec
from rsobench.sim.scene import SceneRenderer


def render_set(config, eulers) -> tuple[np.ndarray, float]:
    """The frames of ``eulers`` under ``config`` and the seconds a frame (after the build)."""
    with tempfile.TemporaryDirectory() as scratch, SceneRenderer(config, scratch) as renderer:
        renderer.render(tuple(eulers[0]))            # builds the scene; not timed
        start = time.perf_counter()
        frames = np.stack([renderer.render(tuple(e)) for e in eulers])
        return frames, (time.perf_counter() - start) / len(eulers)


def sampling(text: str, base) -> tuple[str, object]:
    """A sampling argument as a label and the scene config it gives."""
    if text == "spec":
        label = (f"spec: adaptive {base.samples}, {base.adaptive_threshold:g}, min {base.adaptive_min_samples}"
                 if base.adaptive_threshold > 0 else f"spec: {base.samples} spp")
        return label, base
    try:
        if text.startswith("a"):
            parts = text[1:].split(":")
            most, threshold = int(parts[0]), float(parts[1])
            least = int(parts[2]) if len(parts) > 2 else 0
            if len(parts) > 3:
                raise ValueError
            return (f"adaptive {most}, {threshold:g}, min {least}",
                    dataclasses.replace(base, samples=most, adaptive_threshold=threshold, adaptive_min_samples=least))
        return f"{int(text)} spp", dataclasses.replace(base, samples=int(text), adaptive_threshold=0.0,
                                                       adaptive_min_samples=0)
    except (ValueError, IndexError):
        raise SpecError("--sampling", text, "SPP (e.g. 64), aMAX:THRESHOLD[:MIN] (e.g. a1024:0.01:64) or "
                                            "'spec'") from None


def sharpest_condition(spec):
    """The spec's condition of the narrowest PSF and its FWHM in pixels: the condition's
    ``psf_fwhm_arcsec``, else (a PSF file, or no figure) that of its kernel as the generator
    would have it: the file's, or the exact long-exposure PSF of its star field."""
    from rsobench.sim.epsf import kernel_fwhm_px
    from rsobench.sim.kernel import read_psf_kernel
    from rsobench.sim.stars import true_mean_psf

    scale = pixel_scale_arcsec(spec.telescope.pixel_pitch_um, spec.telescope.focal_length_m)

    def fwhm_px(condition) -> float:
        if condition.psf_fwhm_arcsec:
            return condition.psf_fwhm_arcsec / scale
        if condition.psf_file is not None:
            return kernel_fwhm_px(read_psf_kernel(condition.psf_path(spec.base_dir)))
        stars = dataclasses.replace(spec.star_field(condition), psf_model="long-exposure")
        return kernel_fwhm_px(true_mean_psf(stars, condition.kernel_px))

    widths = {c.name: fwhm_px(c) for c in spec.conditions}
    sharpest = min(spec.conditions, key=lambda c: widths[c.name])
    return sharpest, widths[sharpest.name]


def measure(path: str, samplings: list[str], reference: str, count: int, echo=print) -> list[dict]:
    """The noise figures of each sampling on ``count`` test rotations of the spec at ``path``;
    one dict a sampling (label, ratio, truth_noise, seconds_per_frame and the raw figures)."""
    spec = load_spec(path)
    obs = resolve_observation(spec)
    table = sample_table(spec, obs).drop_duplicates("sample_id")
    eulers = table[table.split == "test"][["euler_x", "euler_y", "euler_z"]].to_numpy()[:count]
    base = scene_config(spec, obs, threads=0)
    configs = [sampling(text, base) for text in samplings]
    sharpest, fwhm_px = sharpest_condition(spec)
    reference_label, reference_config = sampling(reference, base)
    ref_a, ref_seconds = render_set(dataclasses.replace(reference_config, seed=1), eulers)
    ref_b, _ = render_set(dataclasses.replace(reference_config, seed=2), eulers)
    least = min(sharpest.sensor.noise_scale)
    scale = pixel_scale_arcsec(spec.telescope.pixel_pitch_um, spec.telescope.focal_length_m)
    echo(f"{spec.dataset_id}: range {obs.range_m / 1e3:.0f} km, {len(eulers)} test rotations, blur FWHM "
         f"{fwhm_px * scale:.3g}\" ({sharpest.name}), references 2 x {reference_label} "
         f"({ref_seconds:.2f} s a frame), noise scale {least:g}")
    rows = []
    for label, config in configs:
        frames, seconds = render_set(dataclasses.replace(config, seed=0), eulers)
        noise = render_noise(frames, ref_a, ref_b, fwhm_px, sharpest.sensor, least)
        rows.append({"spec": spec.dataset_id, "sampling": label, "ratio": noise.ratio, "truth_noise": noise.truth_noise,
                     "seconds_per_frame": seconds, **dataclasses.asdict(noise)})
        echo(f"  {label:28s} ratio {noise.ratio:.3f}, truth noise {noise.truth_noise:6.2%}, truth MSE "
             f"{noise.truth_mse_footprint:.2e}, {seconds:.3f} s a frame (render rms {noise.render_rms:.3g}, "
             f"sensor {noise.sensor_rms:.3g})")
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="+", help="dataset spec TOML files")
    parser.add_argument("--sampling", nargs="+", default=["64", "256", "a1024:0.01", "spec"],
                        help="samplings to measure: SPP, aMAX:THRESHOLD[:MIN] or spec")
    parser.add_argument("--reference", default="a65536:0.0005:1024",
                        help="the sampling of each of the two reference renders (as --sampling)")
    parser.add_argument("--frames", type=int, default=6, help="test rotations rendered")
    args = parser.parse_args(argv)
    rows = []
    for path in args.specs:
        rows += measure(path, args.sampling, args.reference, args.frames)
    return rows


if __name__ == "__main__":
    main()
