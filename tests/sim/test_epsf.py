"""The ePSF built from star frames, against the PSF that was put into them; PSF files.

Fast settings throughout (small PSF banks, few screens, two frames, few EPSFBuilder
iterations).
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from astropy.io import fits

from rsobench.errors import SpecError
from rsobench.sim.epsf import build_epsf, kernel_fwhm_px, write_psf_fits
from rsobench.sim.kernel import check_kernel, read_psf_kernel
from rsobench.sim.stars import StarFieldSpec, simulate_star_frames, true_mean_psf

# ~200 usable stars: 2 frames of 150 stars (10% in close pairs), fluxes up to 8e5 e so that
# ~10% of the stars saturate (the peak pixel holds ~11% of a star's light; full well 6e4).
FAST = dict(bank_size=24, screens_per_star=16, frames=2, stars_per_frame=150,
            frame_size_px=(448, 448), star_flux_e=(2e4, 8e5), seed=3)


def l2_residual(kernel: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(kernel - truth) / np.linalg.norm(truth))


def centroid_offset(kernel: np.ndarray) -> tuple[float, float]:
    ny, nx = kernel.shape
    cy = (kernel.sum(axis=1) * np.arange(ny)).sum() / kernel.sum() - (ny - 1) / 2
    cx = (kernel.sum(axis=0) * np.arange(nx)).sum() / kernel.sum() - (nx - 1) / 2
    return cx, cy


def half_maximum_diameter(kernel: np.ndarray, step: float = 0.1) -> float:
    """An independent FWHM: the kernel resampled every ``step`` samples by scipy.ndimage's
    cubic B-spline interpolation, the area at or above half its maximum, the diameter of
    the circle of that area."""
    from scipy.ndimage import map_coordinates

    axes = [np.arange(0, n - 1 + step / 2, step) for n in kernel.shape]
    fine = map_coordinates(kernel, np.meshgrid(*axes, indexing="ij"), order=3)
    return float(2 * np.sqrt((fine >= 0.5 * fine.max()).sum() * step**2 / np.pi))


def test_fwhm_of_gaussians_against_the_formula():
    """FWHM = 2 sqrt(2 ln 2) sigma, and the geometric mean of the axes for an ellipse."""
    y, x = np.mgrid[-20:21, -20:21]
    for sx, sy in ((1.2, 1.2), (2.0, 2.0), (1.5, 3.0)):
        kernel = np.exp(-x**2 / (2 * sx**2) - y**2 / (2 * sy**2))
        assert kernel_fwhm_px(kernel) == pytest.approx(2 * np.sqrt(2 * np.log(2)) * np.sqrt(sx * sy), rel=0.01)


@pytest.fixture(scope="module")
def epsf_case(tmp_path_factory):
    spec = StarFieldSpec(**FAST)
    frames = simulate_star_frames(spec, tmp_path_factory.mktemp("stars"))
    result = build_epsf(frames, maxiters=5)
    return spec, frames, result, true_mean_psf(spec, 25)


# ---------------------------------------------------------------------------- ePSF


def test_epsf_matches_the_true_psf(epsf_case):
    """~200 stars and 5 iterations rebuild the PSF put into the frames.

    Measured: FWHM within ~1%, L2 residual ~0.01; asserted: 5% and 0.05.
    """
    spec, frames, result, truth = epsf_case
    assert 2.0 < kernel_fwhm_px(truth) < 3.0  # the default system: 2-3 px on the detector
    assert truth.sum() == pytest.approx(1.0) and truth.min() >= 0
    assert 150 <= result.n_stars <= 300
    assert result.fwhm_px == pytest.approx(kernel_fwhm_px(truth), rel=0.05)
    assert l2_residual(result.kernel, truth) < 0.05


def test_selection_has_work_to_do(epsf_case):
    """The frames hold saturated stars and close pairs that the selection must reject."""
    spec, frames, result, truth = epsf_case
    saturated = pairs = 0
    for path in frames:
        with fits.open(path) as hdul:
            saturated += int(np.count_nonzero(hdul[0].data >= hdul[0].header["SATURATE"]))
            pairs += int(np.count_nonzero(hdul["STARS"].data["in_pair"]))
    assert saturated > 0 and pairs > 0
    assert result.n_stars <= spec.frames * spec.stars_per_frame - pairs


def test_kernel_properties(epsf_case):
    spec, frames, result, truth = epsf_case
    kernel = result.kernel
    assert kernel.shape == (25, 25)
    assert kernel.min() >= 0
    assert kernel.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.unravel_index(np.argmax(kernel), kernel.shape) == (12, 12)
    assert max(map(abs, centroid_offset(kernel))) < 0.1
    np.testing.assert_array_equal(check_kernel(kernel), kernel)  # what every blur takes
    check_kernel(truth)
    assert result.epsf.shape == (51, 51) and result.oversampling == 2
    assert result.fwhm_px == pytest.approx(half_maximum_diameter(kernel), rel=0.03)
    assert result.source_sha256 == [hashlib.sha256(p.read_bytes()).hexdigest() for p in frames]
    assert result.stars.shape == (25, 25, 25)
    np.testing.assert_allclose(result.stars.sum(axis=(1, 2)), 1.0, rtol=0.05)


def test_kernel_size_and_max_stars(epsf_case):
    spec, frames, result, truth = epsf_case
    # (With ~40 stars photutils' cubic fill of empty ePSF samples can take tens of seconds.)
    small = build_epsf(frames, kernel_px=15, maxiters=2, max_stars=60)
    assert small.kernel.shape == (15, 15) and small.n_stars == 60
    assert small.kernel.sum() == pytest.approx(1.0, abs=1e-12)
    check_kernel(small.kernel)


def test_write_and_read_psf_fits(epsf_case, tmp_path):
    spec, frames, result, truth = epsf_case
    path, preview = tmp_path / "psf.fits", tmp_path / "psf.png"
    write_psf_fits(result, path, preview=preview)
    np.testing.assert_allclose(read_psf_kernel(path), result.kernel, rtol=0, atol=1e-15)
    with fits.open(path) as hdul:
        header = hdul[0].header
        assert header["NSTARS"] == result.n_stars
        assert header["OVERSAMP"] == 2
        assert header["KERNSIZE"] == 25
        assert header["FWHMPX"] == pytest.approx(result.fwhm_px, abs=1e-4)
        assert header["NSRC"] == 2
        assert [header["SRC0001"], header["SRC0002"]] == result.source_sha256
        assert "rsobench" in header["CREATOR"]
        np.testing.assert_array_equal(hdul["EPSF"].data, result.epsf)
    assert preview.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["psf.fits", "psf.png"]


# ---------------------------------------------------------------------------- bad inputs


def test_bad_frames(tmp_path, epsf_case):
    spec, frames, result, truth = epsf_case
    data = fits.getdata(frames[0]).astype(np.float32)
    nan_frame = tmp_path / "nan.fits"
    data[100, 100] = np.nan
    fits.writeto(nan_frame, data)
    text = tmp_path / "notes.fits"
    text.write_text("not a FITS file")
    cube = tmp_path / "cube.fits"
    fits.writeto(cube, np.zeros((2, 8, 8)))
    for bad, words in [(nan_frame, "NaN"), (text, "FITS"), (cube, "2-D"),
                       (tmp_path / "missing.fits", "no such file")]:
        with pytest.raises(SpecError) as err:
            build_epsf([frames[0], bad])
        assert err.value.field == "frames" and str(bad) in str(err.value)
        assert words in str(err.value)

    with pytest.raises(SpecError) as err:
        build_epsf(frames, kernel_px=24)
    assert err.value.field == "kernel_px"


def test_pure_noise_has_no_usable_stars(tmp_path):
    spec = StarFieldSpec(bank_size=3, screens_per_star=4, frames=2, stars_per_frame=0,
                         frame_size_px=(256, 256))
    frames = simulate_star_frames(spec, tmp_path)
    with pytest.raises(SpecError) as err:
        build_epsf(frames)
    assert err.value.field == "frames"
    assert "sources detected in 2 frame(s), none usable" in str(err.value)
