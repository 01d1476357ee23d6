"""Tests of rsobench.bench.render_noise: the noise figures that choose a spec's sampling,
against a direct computation from known noise, and of the benchmark that prints them."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from rsobench.bench.metrics import footprint
from rsobench.sim.degrade import SensorModel
from rsobench.bench.render_noise import render_noise
from rsobench.sim.units import FWHM_PER_SIGMA

REPO = Path(__file__).resolve().parents[2]


def _truth(n=6, shape=(64, 96)):
    """A bright bar and a dim plate on black, different in each frame."""
    truth = np.zeros((n, *shape))
    for k in range(n):
        truth[k, 20 + k:30 + k, 30:70] = 0.05
        truth[k, 24 + k, 40:44] = 0.6            # a glint
    return truth


def test_figures_match_a_direct_computation():
    """Frames = truth + known noise, references = truth + noise of another level: the figures
    equal the rms of the known noise (blurred, over the blurred object; unblurred, over the
    object's pixels and over the metrics' footprint), not the rms of frames - references
    (which carries the references' noise too)."""
    rng = np.random.default_rng(0)
    truth = _truth()
    noise = rng.normal(0, 0.01, truth.shape) * (truth > 0)       # render noise lives on the object
    a = truth + rng.normal(0, 0.007, truth.shape) * (truth > 0)
    b = truth + rng.normal(0, 0.007, truth.shape) * (truth > 0)
    fwhm = 3.0
    sensor = SensorModel()
    got = render_noise(truth + noise, a, b, fwhm, sensor, 1.0)

    sigma = fwhm / FWHM_PER_SIGMA
    blur = lambda x: ndimage.gaussian_filter(x, (0, sigma, sigma))  # noqa: E731
    mean = blur((a + b) / 2)
    mask = mean > 0.01 * mean.max(axis=(1, 2), keepdims=True)
    render_rms = np.sqrt(np.mean(blur(noise)[mask] ** 2))
    sensor_rms = np.sqrt(np.mean([sensor.noise_sigma(1.0, v) ** 2 for v in mean[mask]]))
    reference = (a + b) / 2
    object_mask = reference > 0.01 * reference.max(axis=(1, 2), keepdims=True)
    truth_noise = np.sqrt(np.mean(noise[object_mask] ** 2)) / reference[object_mask].mean()
    scored = np.stack([footprint(t) for t in reference])
    assert got.render_rms == pytest.approx(render_rms, rel=0.05)
    assert got.sensor_rms == pytest.approx(sensor_rms, rel=1e-9)
    assert got.ratio == pytest.approx(render_rms / sensor_rms, rel=0.05)
    assert got.truth_noise == pytest.approx(truth_noise, rel=0.05)
    assert got.truth_mse_footprint == pytest.approx(np.mean(noise[scored] ** 2), rel=0.1)
    naive = np.sqrt(np.mean((truth + noise - reference)[object_mask] ** 2)) / reference[object_mask].mean()
    assert naive > 1.08 * truth_noise                    # the references' own noise is taken out
    assert render_noise(truth, truth, truth, fwhm, sensor, 1.0).truth_noise == 0.0
    with pytest.raises(ValueError):
        render_noise(truth[:2], a, b, fwhm, sensor, 1.0)


def _direct_figures(frames, a, b, fwhm_px, sensor):
    """The figures from their definitions, by plain numpy: a second implementation."""
    sigma = fwhm_px / FWHM_PER_SIGMA
    blur = lambda x: ndimage.gaussian_filter(x.astype(float), (0, sigma, sigma))  # noqa: E731
    out = {}
    bx, ba, bb = blur(frames), blur(a), blur(b)
    m = (ba + bb) / 2
    mask = m > 0.01 * m.max(axis=(1, 2), keepdims=True)
    var = np.mean((bx - m)[mask] ** 2) - np.mean((ba - bb)[mask] ** 2) / 4
    sensor_rms = np.sqrt(np.mean([sensor.noise_sigma(1.0, v) ** 2 for v in m[mask]]))
    out["ratio"] = np.sqrt(max(var, 0)) / sensor_rms
    t = (a.astype(float) + b) / 2
    mask = t > 0.01 * t.max(axis=(1, 2), keepdims=True)
    var = np.mean((frames - t)[mask] ** 2) - np.mean((a.astype(float) - b)[mask] ** 2) / 4
    out["truth_noise"] = np.sqrt(max(var, 0)) / t[mask].mean()
    return out


def test_benchmark_on_the_tiny_spec(monkeypatch, capsys):
    """bench_render_noise on iss-tiny (real renders, a few samples): one row per sampling, each
    row's figures equal to a direct computation from the same renders (bit-identical: the same
    seeds), and the fixed 4-spp render noisier than the adaptive one capped at 64."""
    import dataclasses

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    sys.modules.pop("bench_render_noise", None)
    import bench_render_noise
    from rsobench.dataset.generate import resolve_observation, sample_table, scene_config
    from rsobench.dataset.spec import load_spec

    path = REPO / "datasets" / "iss-tiny.toml"
    rows = bench_render_noise.main([str(path), "--sampling", "4", "a64:0.02:4", "--reference", "64", "--frames", "2"])
    assert [r["sampling"] for r in rows] == ["4 spp", "adaptive 64, 0.02, min 4"]
    assert "truth noise" in capsys.readouterr().out
    spec = load_spec(path)
    obs = resolve_observation(spec)
    table = sample_table(spec, obs).drop_duplicates("sample_id")
    eulers = table[table.split == "test"][["euler_x", "euler_y", "euler_z"]].to_numpy()[:2]
    base = scene_config(spec, obs)
    fixed = dataclasses.replace(base, samples=64)
    a, _ = bench_render_noise.render_set(dataclasses.replace(fixed, seed=1), eulers)
    b, _ = bench_render_noise.render_set(dataclasses.replace(fixed, seed=2), eulers)
    condition, fwhm_px = bench_render_noise.sharpest_condition(spec)
    assert condition.name == "nominal" and 2.0 < fwhm_px < 3.0          # 1.5", not poor-seeing's 2.2"
    for row, config in zip(rows, (dataclasses.replace(base, samples=4, seed=0),
                                  dataclasses.replace(base, samples=64, adaptive_threshold=0.02,
                                                      adaptive_min_samples=4, seed=0)), strict=True):
        frames, _ = bench_render_noise.render_set(config, eulers)
        direct = _direct_figures(frames, a, b, fwhm_px, condition.sensor)
        assert row["ratio"] == pytest.approx(direct["ratio"], rel=1e-6)
        assert row["truth_noise"] == pytest.approx(direct["truth_noise"], rel=1e-6)
    assert rows[0]["truth_noise"] > rows[1]["truth_noise"] and rows[0]["ratio"] > rows[1]["ratio"]
