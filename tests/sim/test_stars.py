"""Simulated star frames: seeing, phase screens, long-exposure PSFs, the frames.

The physics is checked against theory (the seeing formula, the von Kármán structure
function, the long-exposure OTF); the frames for determinism, noise and header. Fast
settings throughout (small PSF banks, few screens).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from astropy.io import fits

from rsobench.errors import SpecError
from rsobench.sim import stars
from rsobench.sim.epsf import kernel_fwhm_px
from rsobench.sim.stars import (StarFieldSpec, mean_optical_psf, phase_screens, r0_at, seeing_fwhm_arcsec,
                                simulate_star_frames, theoretical_optical_psf, von_karman_structure_function)
from rsobench.sim.units import ARCSEC_PER_RAD, FWHM_PER_SIGMA


# ---------------------------------------------------------------------------- physics


def test_seeing_formula():
    # Kolmogorov: 0.976 lambda / r0; at 500 nm, zenith, r0 = 0.1 m: 1.0066".
    assert seeing_fwhm_arcsec(0.1, 500.0, 0.0) == pytest.approx(
        0.976 * 500e-9 / 0.1 * 180 / math.pi * 3600, rel=1e-12)
    # r0 scales as lambda^(6/5) cos(z)^(3/5), so the FWHM as lambda^(-1/5) cos(z)^(-3/5).
    assert seeing_fwhm_arcsec(0.1, 1000.0, 60.0) == pytest.approx(
        seeing_fwhm_arcsec(0.1, 500.0, 0.0) * 2 ** -0.2 * 0.5 ** -0.6, rel=1e-9)
    # The outer scale narrows it: Tokovinin's factor sqrt(1 - 2.183 (r0/L0)^0.356).
    r0 = r0_at(0.07, 550.0, 30.0)
    assert seeing_fwhm_arcsec(0.07, 550.0, 30.0, 25.0) == pytest.approx(
        seeing_fwhm_arcsec(0.07, 550.0, 30.0) * math.sqrt(1 - 2.183 * (r0 / 25.0) ** 0.356))


def test_structure_function_theory_limits():
    r = np.array([0.01, 0.05, 0.2])
    kolmogorov = von_karman_structure_function(r, 0.1, math.inf)
    # 6.88 (r/r0)^(5/3), to the precision of the PSD constant 0.023 (exact: 0.0229).
    np.testing.assert_allclose(kolmogorov, 6.88 * (r / 0.1) ** (5 / 3), rtol=0.01)
    # von Kármán tends to it as L0 grows (relative deficit ~1.5 (r / L0)^(1/3)).
    np.testing.assert_allclose(von_karman_structure_function(r, 0.1, 1e6), kolmogorov,
                               rtol=0.01)
    # A finite outer scale lowers it, most at large separations.
    ratio = von_karman_structure_function(r, 0.1, 25.0) / kolmogorov
    assert np.all(ratio < 1) and np.all(np.diff(ratio) < 0)


def test_phase_screen_structure_function():
    """With subharmonics the screens' D(r) is within 10% of theory; plain FFT ones are not.

    400 screens of 128 x 128 over 1 m (r0 = 6 cm, L0 = 25 m): separations of 1/32, 1/8 and
    1/4 of the grid (the PSF is set by separations up to ~r0, ~1/16 of the grid in the
    simulation). Measured: 0.96, 0.94, 0.91 with subharmonics; 0.78, 0.62, 0.48 without.
    """
    n, dx, r0, outer = 128, 1.0 / 128, 0.06, 25.0

    def ratios(subharmonics: bool) -> np.ndarray:
        screens = phase_screens(np.random.default_rng(0), 400, n, dx, r0, outer,
                                    subharmonics=subharmonics).astype(float)
        out = []
        for lag in (4, 16, 32):
            measured = 0.5 * (np.mean((screens[:, :, lag:] - screens[:, :, :-lag]) ** 2)
                              + np.mean((screens[:, lag:] - screens[:, :-lag]) ** 2))
            out.append(measured / von_karman_structure_function(lag * dx, r0, outer))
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
    spec = StarFieldSpec(wavelengths_nm=(550.0,), bank_size=48, screens_per_star=40,
                             jitter_arcsec=0.0)
    seeing = seeing_fwhm_arcsec(spec.r0_m, 550.0, spec.zenith_angle_deg, spec.outer_scale_m)
    for jitter in (0.0, 0.2):
        case = dataclasses.replace(spec, jitter_arcsec=jitter)
        simulated, step = mean_optical_psf(case)
        theory, theory_step = theoretical_optical_psf(case)
        assert step == theory_step and simulated.shape == theory.shape
        assert simulated.sum() == pytest.approx(1.0) and theory.sum() == pytest.approx(1.0)
        fwhm = kernel_fwhm_px(simulated) * step
        assert fwhm == pytest.approx(kernel_fwhm_px(theory) * step, rel=0.06)
        assert np.linalg.norm(simulated - theory) / np.linalg.norm(theory) < 0.1
        expected = math.hypot(seeing, FWHM_PER_SIGMA * jitter)
        assert fwhm == pytest.approx(expected, rel=0.10)


# ---------------------------------------------------------------------------- frames


TINY = dict(bank_size=3, screens_per_star=4, frames=2, stars_per_frame=12,
            frame_size_px=(128, 128))


def test_frames_are_deterministic(tmp_path):
    spec = StarFieldSpec(**TINY)
    first = simulate_star_frames(spec, tmp_path / "a")
    stars._BANKS.clear()  # recompute the PSF bank too
    second = simulate_star_frames(spec, tmp_path / "b")
    other = simulate_star_frames(dataclasses.replace(spec, seed=1), tmp_path / "c")
    assert [p.name for p in first] == ["stars-0000.fits", "stars-0001.fits"]
    for a, b, c in zip(first, second, other, strict=True):
        assert a.read_bytes() == b.read_bytes()
        assert not np.array_equal(fits.getdata(a), fits.getdata(c))
    assert not np.array_equal(fits.getdata(first[0]), fits.getdata(first[1]))


def test_frame_noise_and_header(tmp_path):
    """Away from the stars: mean sky / gain, variance (sky + read^2) / gain^2."""
    spec = StarFieldSpec(bank_size=2, screens_per_star=4, frames=1, stars_per_frame=20,
                             frame_size_px=(512, 512))
    (path,) = simulate_star_frames(spec, tmp_path)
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
        [seeing_fwhm_arcsec(0.07, w, 30.0, 25.0) for w in (450, 550, 650)]))


def test_spec_validation():
    spec = StarFieldSpec()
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
                         (dict(r0_m=0.003), "psf.r0_m"),
                         (dict(aperture_m=0.0), "psf.aperture_m"),
                         (dict(read_noise_e=float("nan")), "psf.read_noise_e"),
                         (dict(seed=True), "psf.seed"),
                         (dict(wavelengths_nm=(550.0, 50.0)), "psf.wavelengths_nm[1]"),
                         (dict(frame_size_px=(512, 63)), "psf.frame_size_px[1]"),
                         (dict(star_flux_e=(2e4, "many")), "psf.star_flux_e[1]")]:
        with pytest.raises(SpecError) as err:
            dataclasses.replace(spec, **change).validate()
        assert err.value.field == name
        assert repr(err.value.value) in str(err.value) and err.value.allowed in str(err.value)
    # What is allowed is said in numbers and units.
    with pytest.raises(SpecError, match=r"zenith_angle_deg = 85\.0: a finite number \(deg.*from 0 to 80"):
        dataclasses.replace(spec, zenith_angle_deg=85.0).validate()
    with pytest.raises(SpecError, match=r"aperture_m = 0\.0: a finite number \(m\) > 0"):
        dataclasses.replace(spec, aperture_m=0.0).validate()
    dataclasses.replace(spec, outer_scale_m=float("inf")).validate()  # Kolmogorov


def test_units():
    assert ARCSEC_PER_RAD == pytest.approx(206264.806, abs=1e-3)
    assert FWHM_PER_SIGMA == pytest.approx(2.3548, abs=1e-4)
