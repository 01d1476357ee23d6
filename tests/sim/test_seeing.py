"""The simulated seeing against an independent model: GalSim's von Kármán profile.

For the same Fried parameter (at 500 nm, scaled to the field's zenith angle), outer scale,
wavelengths, obstructed aperture, mount jitter and pixel, GalSim (Rowe et al. 2015) draws
the long-exposure PSF from its own ``VonKarman`` and ``Airy`` profiles; its FWHM is the
yardstick of rsobench's. Checked for every condition of every shipped spec:

- the ``"long-exposure"`` model (the exact long-exposure OTF) puts into the star frames the
  PSF GalSim draws, to 1%: for every condition, including r0 = 3.3 cm at 10 deg, which
  the phase screens cannot sample within the FFT cap;
- ePSFs built from such frames (photutils) land within 2% of GalSim;
- the ePSFs the ``"screens"`` model gave the committed datasets (their cards) are 0.5-4%
  narrower than GalSim's: the finite phase screens miss large-scale power (the theory on
  the same grid agrees with GalSim, the bank's mean does not).

Reference: Rowe, B. et al. 2015, "GALSIM: The modular galaxy image simulation toolkit",
Astronomy and Computing 10, 121.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from rsobench.dataset.spec import load_spec
from rsobench.errors import SpecError
from rsobench.sim.epsf import build_epsf, kernel_fwhm_px
from rsobench.sim.stars import StarFieldSpec, _Sampling, simulate_star_frames, true_mean_psf

from conftest import DATASETS, REPO

galsim = pytest.importorskip("galsim")


def galsim_fwhm_arcsec(stars: StarFieldSpec, size: int = 81) -> float:
    """FWHM of GalSim's PSF for the star field: the equal-weight mean over the wavelengths of
    VonKarman(r0 at 500 nm and the zenith angle, L0) * Airy(aperture, obstruction), then the
    Gaussian jitter and the square pixel (drawImage's default), measured as rsobench
    measures its kernels (the half-maximum area's diameter)."""
    r0_500 = stars.r0_m * math.cos(math.radians(stars.zenith_angle_deg)) ** 0.6
    parts = [galsim.Convolve(galsim.VonKarman(lam=w, r0_500=r0_500, L0=stars.outer_scale_m),
                             galsim.Airy(lam=w, diam=stars.aperture_m, obscuration=stars.central_obstruction))
             .withFlux(1 / len(stars.wavelengths_nm)) for w in stars.wavelengths_nm]
    psf = galsim.Convolve(galsim.Add(parts), galsim.Gaussian(sigma=stars.jitter_arcsec))
    image = psf.drawImage(nx=size, ny=size, scale=stars.pixel_scale_arcsec).array
    return kernel_fwhm_px(image) * stars.pixel_scale_arcsec


def _specs():
    return {spec.dataset_id: spec for spec in map(load_spec, sorted(DATASETS.glob("*.toml")))}


CONDITIONS = [(dataset_id, c.name) for dataset_id, spec in _specs().items() for c in spec.conditions
              if c.psf_file is None]
# a rung the screens refuse (a 1,458-point screen FFT): r0 = 3.3 cm at zenith, seen at 10 deg
LOW_AND_BAD = dict(r0_m=0.033, zenith_angle_deg=79.97, frame_size_px=(1024, 1024))


@pytest.mark.parametrize("dataset_id, condition", CONDITIONS)
def test_long_exposure_model_matches_galsim(dataset_id, condition):
    spec = _specs()[dataset_id]
    stars = dataclasses.replace(spec.star_field(spec.condition(condition)), psf_model="long-exposure")
    size = spec.condition(condition).kernel_px + 10
    ours = kernel_fwhm_px(true_mean_psf(stars, size)) * stars.pixel_scale_arcsec
    assert ours == pytest.approx(galsim_fwhm_arcsec(stars), rel=0.01)


def test_the_rung_the_screens_refuse_is_possible_with_the_exact_model():
    """r0 = 3.3 cm at 10 deg: the phase screens would need a 1,458-point FFT (above the cap);
    the exact model samples it (iss-ladder-low 1.2.0's r0-33mm) at GalSim's FWHM."""
    screens = load_spec(DATASETS / "iss-ladder-low-1.1.0.toml")
    stars = dataclasses.replace(screens.star_field(screens.conditions[0]), **LOW_AND_BAD)
    with pytest.raises(SpecError) as exc:
        _Sampling.from_spec(stars)
    assert exc.value.field == "psf.r0_m" and "1024" in exc.value.allowed
    rung = load_spec(DATASETS / "iss-ladder-low.toml").condition("r0-33mm")
    exact = load_spec(DATASETS / "iss-ladder-low.toml").star_field(rung)
    assert exact == dataclasses.replace(stars, psf_model="long-exposure", frames=24, stars_per_frame=150)
    ours = kernel_fwhm_px(true_mean_psf(exact, rung.kernel_px)) * exact.pixel_scale_arcsec
    assert ours == pytest.approx(rung.psf_fwhm_arcsec, rel=0.01)
    assert ours == pytest.approx(galsim_fwhm_arcsec(exact), rel=0.01)
    with pytest.raises(SpecError) as exc:
        dataclasses.replace(stars, psf_model="speckle").validate()
    assert exc.value.field == "psf.psf_model" and "long-exposure" in exc.value.allowed


def test_epsf_from_long_exposure_frames_matches_galsim(tmp_path):
    """Anderson's ePSF (photutils), built from ~200 stars of the exact model under the
    ladder's poor night, lands within 2% of GalSim's FWHM."""
    ladder = load_spec(DATASETS / "iss-ladder.toml")
    condition = ladder.condition("r0-50mm")
    stars = dataclasses.replace(ladder.star_field(condition), psf_model="long-exposure", frames=2,
                                stars_per_frame=150, frame_size_px=(512, 512), seed=3)
    result = build_epsf(simulate_star_frames(stars, tmp_path), kernel_px=condition.kernel_px, maxiters=5)
    assert result.n_stars > 100
    assert result.fwhm_px * stars.pixel_scale_arcsec == pytest.approx(galsim_fwhm_arcsec(stars), rel=0.02)


def _cards():
    cards = {}
    for path in sorted(REPO.glob("leaderboard/**/datasets/*.json")):
        card = json.loads(path.read_text())
        cards.setdefault(card["dataset_id"], card)
    return cards


def test_committed_epsfs_against_galsim():
    """Every committed dataset card's built ePSF against GalSim for its condition: the
    ``"screens"`` model's come out 0.5-4% narrower (the screens miss large-scale power), the
    exact model's within 2%."""
    specs, checked = _specs(), 0
    for dataset_id, card in _cards().items():
        spec = specs.get(dataset_id)
        if spec is None:
            continue
        for name, facts in card["conditions"].items():
            stars = spec.star_field(spec.condition(name))
            ratio = facts["fwhm_arcsec"] / galsim_fwhm_arcsec(stars)
            if stars.psf_model == "screens":
                assert 0.96 < ratio < 0.995, (dataset_id, name, ratio)
            else:
                assert ratio == pytest.approx(1.0, abs=0.02), (dataset_id, name, ratio)
            checked += 1
    assert checked >= 5                 # the ladder's five rungs at least
