"""The ePSF stage: simulated star frames, the ePSF built from them, kernel files.

Fast settings throughout (small PSF banks, few screens, two frames, few EPSFBuilder
iterations); the physics is checked against theory, the ePSF against the PSF that was put
into the frames.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest
from astropy.io import fits

from rsobench.sim import psf
from rsobench.errors import SpecError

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


@pytest.fixture(scope="module")
def epsf_case(tmp_path_factory):
    spec = psf.StarFieldSpec(**FAST)
    frames = psf.simulate_star_frames(spec, tmp_path_factory.mktemp("stars"))
    result = psf.build_epsf(frames, maxiters=5)
    return spec, frames, result, psf.true_mean_psf(spec, 25)


# ---------------------------------------------------------------------------- physics


def test_seeing_formula():
    # Kolmogorov: 0.976 lambda / r0; at 500 nm, zenith, r0 = 0.1 m: 1.0066".
    assert psf.seeing_fwhm_arcsec(0.1, 500.0, 0.0) == pytest.approx(
        0.976 * 500e-9 / 0.1 * 180 / math.pi * 3600, rel=1e-12)
    # r0 scales as lambda^(6/5) cos(z)^(3/5), so the FWHM as lambda^(-1/5) cos(z)^(-3/5).
    assert psf.seeing_fwhm_arcsec(0.1, 1000.0, 60.0) == pytest.approx(
        psf.seeing_fwhm_arcsec(0.1, 500.0, 0.0) * 2 ** -0.2 * 0.5 ** -0.6, rel=1e-9)
    # The outer scale narrows it: Tokovinin's factor sqrt(1 - 2.183 (r0/L0)^0.356).
    r0 = psf.r0_at(0.07, 550.0, 30.0)
    assert psf.seeing_fwhm_arcsec(0.07, 550.0, 30.0, 25.0) == pytest.approx(
        psf.seeing_fwhm_arcsec(0.07, 550.0, 30.0) * math.sqrt(1 - 2.183 * (r0 / 25.0) ** 0.356))


def test_structure_function_theory_limits():
    r = np.array([0.01, 0.05, 0.2])
    kolmogorov = psf.von_karman_structure_function(r, 0.1, math.inf)
    # 6.88 (r/r0)^(5/3), to the precision of the PSD constant 0.023 (exact: 0.0229).
    np.testing.assert_allclose(kolmogorov, 6.88 * (r / 0.1) ** (5 / 3), rtol=0.01)
    # von Kármán tends to it as L0 grows (relative deficit ~1.5 (r / L0)^(1/3)).
    np.testing.assert_allclose(psf.von_karman_structure_function(r, 0.1, 1e6), kolmogorov,
                               rtol=0.01)
    # A finite outer scale lowers it, most at large separations.
    ratio = psf.von_karman_structure_function(r, 0.1, 25.0) / kolmogorov
    assert np.all(ratio < 1) and np.all(np.diff(ratio) < 0)


def test_phase_screen_structure_function():
    """With subharmonics the screens' D(r) is within 10% of theory; plain FFT ones are not.

    400 screens of 128 x 128 over 1 m (r0 = 6 cm, L0 = 25 m): separations of 1/32, 1/8 and
    1/4 of the grid (the PSF is set by separations up to ~r0, ~1/16 of the grid in the
    simulation). Measured: 0.96, 0.94, 0.91 with subharmonics; 0.78, 0.62, 0.48 without.
    """
    n, dx, r0, outer = 128, 1.0 / 128, 0.06, 25.0

    def ratios(subharmonics: bool) -> np.ndarray:
        screens = psf.phase_screens(np.random.default_rng(0), 400, n, dx, r0, outer,
                                    subharmonics=subharmonics).astype(float)
        out = []
        for lag in (4, 16, 32):
            measured = 0.5 * (np.mean((screens[:, :, lag:] - screens[:, :, :-lag]) ** 2)
                              + np.mean((screens[:, lag:] - screens[:, :-lag]) ** 2))
            out.append(measured / psf.von_karman_structure_function(lag * dx, r0, outer))
        return np.array(out)

    np.testing.assert_allclose(ratios(True), 1.0, atol=0.1)
    assert np.all(ratios(False) < 0.85)


def test_mean_psf_matches_theory_and_seeing_formula():
    """The simulated long-exposure PSF: exact theory, and the seeing formula (Tokovinin 2002).

    At 550 nm, 48 x 40 screens. Theory (:func:`theoretical_optical_psf`: telescope OTF x
    exp(-D/2)) is the reference: the simulation is 3-5% narrower (measured 0.95-0.97 over
    seeds; 0.98 with the default 128 x 40 screens x 3 wavelengths), from the screens'
    ~5% deficit of phase variance and the residual speckle on the peak. Asserted: 6% in
    FWHM, 0.1 in normalised L2.

    The seeing formula is the atmosphere alone for D >> r0; here D / r0 = 7, and
    diffraction by the obstructed 0.5 m pupil widens the exact PSF by 6.6% (theory /
    formula, measured), the simulation by 2.4%: asserted 10%. With the 0.2" jitter the
    expectation is the formula and the jitter's Gaussian FWHM in quadrature (exact for
    Gaussians only): measured +4.8%, asserted 10%.
    """
    spec = psf.StarFieldSpec(wavelengths_nm=(550.0,), bank_size=48, screens_per_star=40,
                             jitter_arcsec=0.0)
    seeing = psf.seeing_fwhm_arcsec(spec.r0_m, 550.0, spec.zenith_angle_deg, spec.outer_scale_m)
    for jitter in (0.0, 0.2):
        case = dataclasses.replace(spec, jitter_arcsec=jitter)
        simulated, step = psf.mean_optical_psf(case)
        theory, theory_step = psf.theoretical_optical_psf(case)
        assert step == theory_step and simulated.shape == theory.shape
        assert simulated.sum() == pytest.approx(1.0) and theory.sum() == pytest.approx(1.0)
        fwhm = psf.kernel_fwhm_px(simulated) * step
        assert fwhm == pytest.approx(psf.kernel_fwhm_px(theory) * step, rel=0.06)
        assert l2_residual(simulated, theory) < 0.1
        expected = math.hypot(seeing, psf.FWHM_PER_SIGMA * jitter)
        assert fwhm == pytest.approx(expected, rel=0.10)


# ---------------------------------------------------------------------------- ePSF


def test_epsf_matches_the_true_psf(epsf_case):
    """~200 stars and 5 iterations rebuild the PSF put into the frames.

    Measured: FWHM within ~1%, L2 residual ~0.01; asserted: 5% and 0.05.
    """
    spec, frames, result, truth = epsf_case
    assert 2.0 < psf.kernel_fwhm_px(truth) < 3.0  # the default system: 2-3 px on the detector
    assert truth.sum() == pytest.approx(1.0) and truth.min() >= 0
    assert 150 <= result.n_stars <= 300
    assert result.fwhm_px == pytest.approx(psf.kernel_fwhm_px(truth), rel=0.05)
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
    assert result.epsf.shape == (51, 51) and result.oversampling == 2
    assert result.fwhm_px == psf.kernel_fwhm_px(kernel)
    assert result.source_sha256 == [hashlib.sha256(p.read_bytes()).hexdigest() for p in frames]
    assert result.stars.shape == (25, 25, 25)
    np.testing.assert_allclose(result.stars.sum(axis=(1, 2)), 1.0, rtol=0.05)


def test_kernel_size_and_max_stars(epsf_case):
    spec, frames, result, truth = epsf_case
    # (With ~40 stars photutils' cubic fill of empty ePSF samples can take tens of seconds.)
    small = psf.build_epsf(frames, kernel_px=15, maxiters=2, max_stars=60)
    assert small.kernel.shape == (15, 15) and small.n_stars == 60
    assert small.kernel.sum() == pytest.approx(1.0, abs=1e-12)


def test_write_and_read_psf_fits(epsf_case, tmp_path):
    spec, frames, result, truth = epsf_case
    path, preview = tmp_path / "psf.fits", tmp_path / "psf.png"
    psf.write_psf_fits(result, path, preview=preview)
    np.testing.assert_allclose(psf.read_psf_kernel(path), result.kernel, rtol=0, atol=1e-15)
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


# ---------------------------------------------------------------------------- frames


TINY = dict(bank_size=3, screens_per_star=4, frames=2, stars_per_frame=12,
            frame_size_px=(128, 128))


def test_frames_are_deterministic(tmp_path):
    spec = psf.StarFieldSpec(**TINY)
    first = psf.simulate_star_frames(spec, tmp_path / "a")
    psf._BANKS.clear()  # recompute the PSF bank too
    second = psf.simulate_star_frames(spec, tmp_path / "b")
    other = psf.simulate_star_frames(dataclasses.replace(spec, seed=1), tmp_path / "c")
    assert [p.name for p in first] == ["stars-0000.fits", "stars-0001.fits"]
    for a, b, c in zip(first, second, other, strict=True):
        assert a.read_bytes() == b.read_bytes()
        assert not np.array_equal(fits.getdata(a), fits.getdata(c))
    assert not np.array_equal(fits.getdata(first[0]), fits.getdata(first[1]))


def test_frame_noise_and_header(tmp_path):
    """Away from the stars: mean sky / gain, variance (sky + read^2) / gain^2."""
    spec = psf.StarFieldSpec(bank_size=2, screens_per_star=4, frames=1, stars_per_frame=20,
                             frame_size_px=(512, 512))
    (path,) = psf.simulate_star_frames(spec, tmp_path)
    with fits.open(path) as hdul:
        data, header, stars = hdul[0].data.astype(float), hdul[0].header, hdul["STARS"].data
    assert len(stars) == 20
    yy, xx = np.indices(data.shape)
    free = np.ones(data.shape, dtype=bool)
    for x, y in zip(stars["x"], stars["y"], strict=True):  # stamps reach 23 px
        free &= np.hypot(xx - x, yy - y) > 26
    values = data[free]
    assert values.size > 100_000
    gain, sky, read = spec.gain_e_per_adu, spec.sky_e_per_px, spec.read_noise_e
    assert values.mean() == pytest.approx(sky / gain, rel=0.002)
    assert values.var() == pytest.approx((sky + read**2) / gain**2, rel=0.03)

    assert header["PIXSCALE"] == pytest.approx(0.598, abs=0.001)
    assert header["SATURATE"] == pytest.approx(spec.full_well_e / gain)
    for key, value in [("EXPTIME", 1.0), ("GAIN", 1.5), ("RDNOISE", 5.0), ("R0_500", 0.07),
                       ("OUTSCALE", 25.0), ("ZENANGLE", 30.0), ("WAVELNM", "450,550,650"),
                       ("JITTER", 0.2), ("SEED", 0), ("NSCREENS", 4), ("NSTARS", 20)]:
        assert header[key] == value, key
    assert header["SEEING"] == pytest.approx(np.mean(
        [psf.seeing_fwhm_arcsec(0.07, w, 30.0, 25.0) for w in (450, 550, 650)]))


def test_spec_validation():
    spec = psf.StarFieldSpec()
    spec.validate()
    assert spec.pixel_scale_arcsec == pytest.approx(0.598, abs=0.001)
    for change, name in [(dict(r0_m=-0.1), "psf.r0_m"),
                         (dict(central_obstruction=1.0), "psf.central_obstruction"),
                         (dict(wavelengths_nm=()), "psf.wavelengths_nm"),
                         (dict(outer_scale_m=0.5), "psf.outer_scale_m"),
                         (dict(frames=0), "psf.frames"),
                         (dict(screens_per_star=2.5), "psf.screens_per_star"),
                         (dict(frame_size_px=(512,)), "psf.frame_size_px"),
                         (dict(star_flux_e=(5e5, 1e5)), "psf.star_flux_e"),
                         (dict(zenith_angle_deg=85.0), "psf.zenith_angle_deg"),
                         (dict(stars_per_frame=1000), "psf.stars_per_frame"),
                         (dict(r0_m=0.003), "psf.r0_m")]:
        with pytest.raises(SpecError) as err:
            dataclasses.replace(spec, **change).validate()
        assert err.value.field == name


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
            psf.build_epsf([frames[0], bad])
        assert err.value.field == "frames" and str(bad) in str(err.value)
        assert words in str(err.value)

    with pytest.raises(SpecError) as err:
        psf.build_epsf(frames, kernel_px=24)
    assert err.value.field == "kernel_px"


def test_pure_noise_has_no_usable_stars(tmp_path):
    spec = psf.StarFieldSpec(**{**TINY, "stars_per_frame": 0, "frame_size_px": (256, 256)})
    frames = psf.simulate_star_frames(spec, tmp_path)
    with pytest.raises(SpecError) as err:
        psf.build_epsf(frames)
    assert err.value.field == "frames"
    assert "sources detected in 2 frame(s), none usable" in str(err.value)


def _kernel_file(tmp_path, kernel, name="k.fits"):
    path = tmp_path / name
    fits.writeto(path, np.asarray(kernel, dtype=float))
    return path


def gaussian(size=11, sigma=1.5, x0=0.0, y0=0.0):
    yy, xx = np.indices((size, size)) - (size - 1) / 2
    kernel = np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * sigma**2))
    return kernel / kernel.sum()


def test_read_psf_kernel_checks(tmp_path):
    good = gaussian()
    np.testing.assert_allclose(psf.read_psf_kernel(_kernel_file(tmp_path, good)), good)

    # Tiny negatives are clipped; a sum within 1e-3 of 1 is renormalised, with a warning.
    nearly = good * (1 + 5e-4)
    nearly[0, 0] = -1e-9
    with pytest.warns(UserWarning, match="renormalised"):
        kernel = psf.read_psf_kernel(_kernel_file(tmp_path, nearly, "nearly.fits"))
    assert kernel.sum() == pytest.approx(1.0, abs=1e-12) and kernel.min() == 0

    negative = good.copy()
    negative[0, 0] = -0.01 * good.max()
    nan = good.copy()
    nan[0, 0] = np.nan
    for bad, words in [(gaussian(size=10), "odd sizes"),
                       (gaussian(x0=1.0), "centred"),
                       (negative, "non-negative"),
                       (good * 1.01, "sums to 1"),
                       (nan, "finite"),
                       (np.zeros((5, 5)), "positive maximum")]:
        path = _kernel_file(tmp_path, bad, "bad.fits")
        with pytest.raises(SpecError) as err:
            psf.read_psf_kernel(path)
        assert err.value.field == "psf.file" and str(path) in str(err.value)
        assert words in str(err.value)
        path.unlink()
