"""Simulated star frames: the telescope, the turbulent atmosphere and the detector.

When no real star frames are given, the ePSF (:mod:`rsobench.sim.epsf`) is built from
frames simulated here, as realistic as a real night's:

- the seeing: the Fried parameter at a wavelength and zenith angle (:func:`r0_at`) and
  the long-exposure von Kármán seeing FWHM with Tokovinin's outer-scale correction
  (:func:`seeing_fwhm_arcsec`, [T2002]_);
- turbulence: Kolmogorov / von Kármán phase screens (:func:`phase_screens`): FFT screens
  plus subharmonics for the scales beyond the grid ([LGD1992]_, as in [JG1994]_), checked
  against the structure function (:func:`von_karman_structure_function`);
- long exposures: a telescope pupil with a central obstruction seen through many
  independent screens per star, polychromatic, mount jitter, pixel integration; a bank of
  such PSFs (:func:`mean_optical_psf`, and the theory it approaches,
  :func:`theoretical_optical_psf`);
- the frames (:func:`simulate_star_frames`): stars at random sub-pixel positions (some in
  close pairs), sky, shot and read noise, gain and saturation; FITS files with the header
  keywords a real frame carries (``PIXSCALE``, ``EXPTIME``, ``GAIN``, ``RDNOISE``,
  ``SATURATE``) plus the simulation parameters. :func:`true_mean_psf` is the PSF that was
  put in, the truth an ePSF kernel should recover.

:class:`StarFieldSpec` (the dataset spec's ``[psf]`` / ``stars`` section) holds every
parameter. astropy is imported only inside the functions that write FITS files.

References
----------
.. [LGD1992] Lane, R. G., Glindemann, A. & Dainty, J. C. 1992, "Simulation of a Kolmogorov
   phase screen", Waves in Random Media 2, 209.
.. [JG1994] Johansson, E. M. & Gavel, D. T. 1994, "Simulation of stellar speckle imaging",
   Proc. SPIE 2200, 372.
.. [T2002] Tokovinin, A. 2002, "From Differential Image Motion to Seeing", PASP 114, 1156.
.. [F1966] Fried, D. L. 1966, "Optical Resolution Through a Randomly Inhomogeneous Medium
   for Very Long and Very Short Exposures", JOSA 56, 1372.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.fft
from scipy import special

from .. import __version__
from ..errors import SpecError, check_number, require
from ..files import atomic_write
from .units import ARCSEC_PER_RAD

__all__ = [
    "StarFieldSpec",
    "mean_optical_psf",
    "phase_screens",
    "r0_at",
    "seeing_fwhm_arcsec",
    "simulate_star_frames",
    "theoretical_optical_psf",
    "true_mean_psf",
    "von_karman_structure_function",
]

# Phase-screen constants: the von Kármán phase PSD is PSD_CONST r0^(-5/3) (f^2 + 1/L0^2)^(-11/6).
PSD_CONST = 0.023
SUBHARMONIC_LEVELS = 3
# Simulation sampling: the PSF field of view (detector pixels, even), the least focal-plane
# oversampling, and the largest FFT the sampling may ask for.
MIN_FOV_PX = 48
MIN_OVERSAMPLING = 4
MAX_FFT = 1024
# The first element of the spawn key of the PSF bank's generators; frames use (frame_index,).
_BANK_KEY = 0x505346  # "PSF"
PSF_MODELS = ("screens", "long-exposure")      # StarFieldSpec.psf_model


def _check_tuple(field: str, values: object, allowed: str, length: int | None = None,
                 **bounds) -> list:
    """A tuple of ``length`` numbers (at least one if None), each through :func:`check_number`.

    The tuple is ``field`` in errors (with ``allowed``), element ``k`` is ``field[k]``.
    """
    require(isinstance(values, tuple) and (len(values) == length if length else len(values) > 0),
            field, values, allowed)
    return [check_number(f"{field}[{k}]", value, **bounds) for k, value in enumerate(values)]


@dataclass(frozen=True)
class StarFieldSpec:
    """The telescope, atmosphere, detector and star fields of simulated star frames.

    This is the spec's ``[psf]`` section; the defaults are a realistic system (the one the
    rest of rsobench uses): a 0.5 m f/16 telescope with 2.9 um pixels binned 8 x 8
    (0.598"/px); r0 = 7 cm at 500 nm at zenith (1.44" Kolmogorov seeing), observed 30 deg
    from zenith with L0 = 25 m (1.35" at 500 nm), which gives stars of ~2.6 px FWHM.

    Attributes
    ----------
    aperture_m : float
        Telescope aperture diameter (m).
    central_obstruction : float
        Diameter of the central obstruction as a fraction of the aperture diameter.
    focal_length_m : float
        Effective focal length (m).
    pixel_pitch_um : float
        Pixel pitch (um) of the (binned) detector pixel.
    wavelengths_nm : tuple of float
        Wavelengths (nm); the PSF is the equal-weight mean of the PSFs at these.
    r0_m : float
        Fried parameter (m) at 500 nm at zenith; see :func:`r0_at`.
    outer_scale_m : float
        von Kármán outer scale L0 (m); ``inf`` for Kolmogorov turbulence.
    zenith_angle_deg : float
        Zenith angle of the field (deg).
    jitter_arcsec : float
        rms mount jitter per axis (arcsec) over an exposure, as a Gaussian blur.
    screens_per_star : int
        Independent phase screens averaged into each star's (long-exposure) PSF, per
        wavelength.
    bank_size : int
        Number of independent long-exposure PSFs simulated; each star is drawn from this
        bank (with its own sub-pixel position and flux).
    exposure_s : float
        Exposure time (s), written as ``EXPTIME``; fluxes and sky are per exposure.
    sky_e_per_px : float
        Sky background (electrons per pixel per exposure).
    read_noise_e : float
        Gaussian read noise (electrons rms).
    gain_e_per_adu : float
        Gain (electrons per ADU).
    full_well_e : float
        Full-well capacity (electrons); pixels saturate there (``SATURATE`` in ADU).
    frames : int
        Number of frames.
    stars_per_frame : int
        Stars per frame (0 gives sky-only frames).
    frame_size_px : tuple of int
        Frame shape ``(ny, nx)`` in pixels.
    star_flux_e : tuple of float
        ``(low, high)`` total electrons per star; fluxes are log-uniform in this range.
        The brightest pixel of a star holds ~11% of its light with the default optics, so
        stars above ~5.4e5 e saturate a 6e4 e full well (none do with the default range).
    seed : int
        Root seed of all randomness.
    psf_model : str
        How the stars' PSFs are made. ``"screens"``: each of the ``bank_size`` PSFs is the
        mean of ``screens_per_star`` phase screens per wavelength (star-to-star variation,
        but the finite FFT screens miss large-scale phase power, so the mean PSF comes out
        ~2% narrower than the von Kármán theory: the shipped specs up to the ladder 1.1.0).
        ``"long-exposure"``: every star gets the exact long-exposure PSF, the pupil's
        autocorrelation times ``exp(-D / 2)`` of the von Kármán structure function times
        the jitter (:func:`theoretical_optical_psf`, [F1966]_), which matches GalSim's
        ``VonKarman`` profile; no screens, so no screen grid bounds the seeing.
    """

    aperture_m: float = 0.5
    central_obstruction: float = 0.3
    focal_length_m: float = 8.0
    pixel_pitch_um: float = 23.2
    wavelengths_nm: tuple[float, ...] = (450.0, 550.0, 650.0)
    r0_m: float = 0.07
    outer_scale_m: float = 25.0
    zenith_angle_deg: float = 30.0
    jitter_arcsec: float = 0.2
    screens_per_star: int = 40
    bank_size: int = 128
    exposure_s: float = 1.0
    sky_e_per_px: float = 200.0
    read_noise_e: float = 5.0
    gain_e_per_adu: float = 1.5
    full_well_e: float = 60000.0
    frames: int = 12
    stars_per_frame: int = 200
    frame_size_px: tuple[int, int] = (512, 512)
    star_flux_e: tuple[float, float] = (2e4, 4e5)
    seed: int = 0
    psf_model: str = "screens"

    @property
    def pixel_scale_arcsec(self) -> float:
        """Pixel scale (arcsec per pixel): pitch / focal length."""
        return self.pixel_pitch_um * 1e-6 / self.focal_length_m * ARCSEC_PER_RAD

    def validate(self) -> None:
        """Check every field; raise :class:`SpecError` naming ``psf.<field>`` if one is bad."""
        for name, unit in (("aperture_m", "m"), ("focal_length_m", "m"), ("pixel_pitch_um", "um"),
                           ("r0_m", "m"), ("exposure_s", "s"), ("gain_e_per_adu", "e-/ADU"),
                           ("full_well_e", "e-")):
            value = check_number(f"psf.{name}", getattr(self, name), unit=unit)
            require(value > 0, f"psf.{name}", getattr(self, name), f"a finite number ({unit}) > 0")
        for name, unit in (("jitter_arcsec", "arcsec"), ("sky_e_per_px", "e-/px"),
                           ("read_noise_e", "e-")):
            check_number(f"psf.{name}", getattr(self, name), low=0.0, unit=unit)
        for name, low in (("screens_per_star", 1), ("bank_size", 1), ("frames", 1),
                          ("stars_per_frame", 0), ("seed", 0)):
            check_number(f"psf.{name}", getattr(self, name), low=low, integer=True)
        obstruction = check_number("psf.central_obstruction", self.central_obstruction, 0.0, 1.0,
                                   unit="fraction of the aperture diameter")
        require(obstruction < 1, "psf.central_obstruction", self.central_obstruction,
                "a fraction of the aperture diameter in [0, 1)")
        waves = _check_tuple("psf.wavelengths_nm", self.wavelengths_nm,
                             "a non-empty tuple of wavelengths (nm)", low=100.0, high=20000.0,
                             unit="nm")
        zenith = check_number("psf.zenith_angle_deg", self.zenith_angle_deg, 0.0, 80.0,
                              unit="deg; r0 scales as cos(z)^(3/5), a plane-parallel atmosphere")
        outer = self.outer_scale_m
        r0_max = r0_at(self.r0_m, max(waves), zenith)
        if outer != math.inf:  # inf: Kolmogorov turbulence
            check_number("psf.outer_scale_m", outer, low=20 * r0_max,
                         unit=f"m; or inf. L0 >= 20 r0 at {max(waves):g} nm and this zenith angle, "
                              "for the von Kármán seeing formula")
        shape = _check_tuple("psf.frame_size_px", self.frame_size_px, "(ny, nx) in pixels",
                             length=2, low=64, high=16384, integer=True, unit="px")
        most = shape[0] * shape[1] // 400
        require(self.stars_per_frame <= most, "psf.stars_per_frame", self.stars_per_frame,
                f"at most {most} stars in a {shape[0]} x {shape[1]} frame (a mean spacing of "
                ">= 20 px, so that many stars are isolated)")
        flux = self.star_flux_e
        low, high = _check_tuple("psf.star_flux_e", flux, "(low, high) electrons", length=2,
                                 low=0.0, unit="e-")
        require(0 < low <= high, "psf.star_flux_e", flux, "(low, high) electrons with 0 < low <= high")
        require(self.psf_model in PSF_MODELS, "psf.psf_model", self.psf_model,
                f"one of {', '.join(map(repr, PSF_MODELS))} (phase-screen long exposures, or the exact "
                "long-exposure PSF)")
        _Sampling.from_spec(self)  # raises if the optics cannot be sampled affordably


def r0_at(r0_m: float, wavelength_nm: float, zenith_angle_deg: float) -> float:
    """The Fried parameter at a wavelength and zenith angle.

    ``r0(lambda, z) = r0 * (lambda / 500 nm)^(6/5) * cos(z)^(3/5)``, where ``r0_m`` is the
    value at 500 nm at zenith.
    """
    return r0_m * (wavelength_nm / 500.0) ** 1.2 * math.cos(math.radians(zenith_angle_deg)) ** 0.6


def seeing_fwhm_arcsec(r0_m: float, wavelength_nm: float, zenith_angle_deg: float,
                       outer_scale_m: float = math.inf) -> float:
    """The long-exposure seeing FWHM (arcsec) for von Kármán turbulence ([T2002]_).

    ``FWHM = 0.976 lambda / r0(lambda, z) * sqrt(1 - 2.183 (r0(lambda, z) / L0)^0.356)``;
    the square root is Tokovinin's fit of the outer-scale correction (for L0 / r0 of ~20
    and more; it falls to 0 at L0 / r0 ~ 9) and is 1 for ``outer_scale_m = inf``.
    It is the FWHM of the atmosphere alone, for an aperture much larger than r0.

    Parameters
    ----------
    r0_m : float
        Fried parameter (m) at 500 nm at zenith.
    wavelength_nm : float
        Wavelength (nm).
    zenith_angle_deg : float
        Zenith angle (deg).
    outer_scale_m : float, optional
        Outer scale L0 (m).
    """
    r0 = r0_at(r0_m, wavelength_nm, zenith_angle_deg)
    fwhm = 0.976 * wavelength_nm * 1e-9 / r0 * ARCSEC_PER_RAD
    if math.isinf(outer_scale_m):
        return fwhm
    factor = 1.0 - 2.183 * (r0 / outer_scale_m) ** 0.356
    require(factor > 0, "psf.outer_scale_m", outer_scale_m,
           f"an outer scale much larger than r0 = {r0:.3g} m")
    return fwhm * math.sqrt(factor)


def _expected_seeing_arcsec(spec: StarFieldSpec) -> float:
    """Mean over the spec's wavelengths of :func:`seeing_fwhm_arcsec`."""
    return float(np.mean([seeing_fwhm_arcsec(spec.r0_m, w, spec.zenith_angle_deg,
                                             spec.outer_scale_m)
                          for w in spec.wavelengths_nm]))


# ----------------------------------------------------------------------------------------
# Phase screens


def _phase_psd(f2: np.ndarray, r0: float, outer_scale: float) -> np.ndarray:
    """von Kármán phase PSD (rad^2 m^2) at squared spatial frequencies ``f2`` (cycles/m)^2."""
    return PSD_CONST * r0 ** (-5.0 / 3.0) * (f2 + 1.0 / outer_scale**2) ** (-11.0 / 6.0)


def von_karman_structure_function(r: np.ndarray | float, r0: float,
                                  outer_scale: float) -> np.ndarray:
    """The phase structure function D(r) (rad^2) of the von Kármán PSD used for the screens.

    From ``D(r) = 2 [B(0) - B(r)]`` with the covariance ``B`` the Hankel transform of
    ``PSD_CONST r0^(-5/3) (f^2 + f0^2)^(-11/6)``, ``f0 = 1 / L0``::

        D(r) = 2 B0 [1 - x^(5/6) K_(5/6)(x) / (2^(-1/6) Gamma(5/6))],  x = 2 pi r / L0,
        B0 = PSD_CONST * pi * (6/5) * (L0 / r0)^(5/3).

    For ``outer_scale = inf`` it is Kolmogorov's ``6.88 (r / r0)^(5/3)`` (6.92 with the
    rounded constant 0.023 used here and in the screens, for consistency).
    """
    r = np.asarray(r, dtype=float)
    if math.isinf(outer_scale):
        # The limit of the expression below for L0 -> inf, with the same PSD constant.
        coeff = (2 * PSD_CONST * math.pi * 1.2 * (2 * math.pi) ** (5 / 3) * 2 ** (-5 / 3)
                 * -special.gamma(-5 / 6) / special.gamma(5 / 6))
        return coeff * (r / r0) ** (5.0 / 3.0)
    x = 2 * math.pi * np.maximum(r, 1e-300) / outer_scale
    b0 = PSD_CONST * math.pi * 1.2 * (outer_scale / r0) ** (5.0 / 3.0)
    shape = x ** (5.0 / 6.0) * special.kv(5.0 / 6.0, x) / (2 ** (-1 / 6) * special.gamma(5 / 6))
    return np.where(r > 0, 2 * b0 * (1.0 - shape), 0.0)


def _subharmonics(rng: np.random.Generator, n: int, dx: float, r0: float, outer_scale: float,
                  x: np.ndarray) -> np.ndarray:
    """Low-frequency part of a pair of screens: [LGD1992]_ subharmonics, as in [JG1994]_.

    Level ``p`` adds the 8 frequencies ``(a, b) df / 3^p`` (``a, b`` in -1, 0, 1, not both
    0; ``df = 1 / (n dx)``) around the origin, each standing for a cell of side
    ``df / 3^p``, so the levels tile the FFT grid's missing central cell. Evaluated at the
    coordinates ``x`` (m) on both axes; returns a complex array whose real and imaginary
    parts belong to two independent screens.
    """
    low = np.zeros((len(x), len(x)), dtype=complex)
    for level in range(1, SUBHARMONIC_LEVELS + 1):
        df = 1.0 / (3**level * n * dx)
        f = np.array([-1.0, 0.0, 1.0]) * df
        psd = _phase_psd(f[:, None] ** 2 + f[None, :] ** 2, r0, outer_scale)
        psd[1, 1] = 0.0
        coeff = (rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3))) * np.sqrt(psd) * df
        wave = np.exp(2j * math.pi * f[:, None] * x[None, :])  # (3, len(x))
        low += wave.T @ coeff @ wave  # low[y, x] = sum_ab wave[a, y] coeff[a, b] wave[b, x]
    return low - low.mean()


def phase_screens(rng: np.random.Generator, count: int, n: int, dx: float, r0: float,
                  outer_scale: float, subharmonics: bool = True,
                  window: int | None = None) -> np.ndarray:
    """Independent von Kármán phase screens (rad) on an ``n x n`` grid of spacing ``dx`` (m).

    An FFT screen: complex Gaussian Fourier coefficients with variance
    ``2 PSD(f) df^2`` on the grid of frequencies ``k / (n dx)``; the real and imaginary
    parts of one inverse FFT are two independent screens. The FFT grid cannot hold scales
    beyond ``n dx`` (its structure function falls to 0.3-0.8 of theory at separations of
    1/8 to 1/2 of the grid), so ``subharmonics`` adds [LGD1992]_ subharmonics (see
    :func:`_subharmonics`), which bring it to ~0.9-0.97 of theory.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    count : int
        Number of screens.
    n : int
        Grid size (samples).
    dx : float
        Grid spacing (m).
    r0 : float
        Fried parameter (m) at the wavelength the phase is for.
    outer_scale : float
        Outer scale L0 (m), may be ``inf``.
    subharmonics : bool, optional
        Add the subharmonics (default); ``False`` gives plain FFT screens.
    window : int or None, optional
        Return only the central ``window x window`` part of each screen (default: all).

    Returns
    -------
    numpy.ndarray
        ``(count, window, window)`` float32 screens in radians.
    """
    window = n if window is None else window
    lo = (n - window) // 2
    x = (lo + np.arange(window)) * dx
    freq = np.fft.fftfreq(n, dx)
    psd = _phase_psd(freq[:, None] ** 2 + freq[None, :] ** 2, r0, outer_scale)
    psd[0, 0] = 0.0
    amplitude = (np.sqrt(psd) / (n * dx)).astype(np.float32)  # sqrt(PSD) df
    screens = np.empty((count + count % 2, window, window), dtype=np.float32)
    for k in range(0, count, 2):
        coeff = np.empty((n, n), dtype=np.complex64)
        coeff.real = rng.standard_normal((n, n), dtype=np.float32)
        coeff.imag = rng.standard_normal((n, n), dtype=np.float32)
        coeff *= amplitude
        pair = scipy.fft.ifft2(coeff, norm="forward")[lo:lo + window, lo:lo + window]
        if subharmonics:
            pair = pair + _subharmonics(rng, n, dx, r0, outer_scale, x)
        screens[k], screens[k + 1] = pair.real, pair.imag
    return screens[:count]


# ----------------------------------------------------------------------------------------
# Simulated PSFs


@dataclass(frozen=True)
class _Optics:
    """The fields of a :class:`StarFieldSpec` that determine the bank of long-exposure PSFs."""

    aperture_m: float
    central_obstruction: float
    focal_length_m: float
    pixel_pitch_um: float
    wavelengths_nm: tuple[float, ...]
    r0_m: float
    outer_scale_m: float
    zenith_angle_deg: float
    screens_per_star: int
    bank_size: int
    seed: int
    psf_model: str = "screens"

    @classmethod
    def from_spec(cls, spec: StarFieldSpec) -> _Optics:
        return cls(float(spec.aperture_m), float(spec.central_obstruction),
                   float(spec.focal_length_m), float(spec.pixel_pitch_um),
                   tuple(float(w) for w in spec.wavelengths_nm), float(spec.r0_m),
                   float(spec.outer_scale_m), float(spec.zenith_angle_deg),
                   int(spec.screens_per_star), int(spec.bank_size), int(spec.seed), spec.psf_model)

    @property
    def pixel_scale_rad(self) -> float:
        return self.pixel_pitch_um * 1e-6 / self.focal_length_m


@dataclass(frozen=True)
class _Sampling:
    """How the optics are sampled.

    The focal plane is sampled at ``1 / oversampling`` detector pixels over ``fov_px``
    pixels: an FFT of ``n_fft = fov_px * oversampling``. For wavelength ``lambda`` the
    pupil grid spacing is ``dx = lambda / (n_fft * pixel/oversampling)``, so that one FFT
    sample is exactly ``pixel / oversampling`` at every wavelength (then pixels are exact
    sums of ``oversampling^2`` samples in the Fourier domain, flux conserving). The pupil
    must fit in the FFT grid (``oversampling >= D pixel / lambda_min``, no aliasing of the
    field); the field of view spans 16 Kolmogorov seeing FWHMs (at least 48 px), which
    makes r0 span >= ~15 pupil samples. Phase screens are generated on a grid at least
    twice the pupil, so that pupil-scale separations are not wrapped by their periodicity
    (the ``"long-exposure"`` model has no screens: only the focal-plane FFT is bounded).
    """

    oversampling: int
    fov_px: int
    n_fft: int
    pupil_dx_m: tuple[float, ...]
    screen_n: tuple[int, ...]

    @classmethod
    def from_spec(cls, spec: StarFieldSpec) -> _Sampling:
        return cls.from_optics(_Optics.from_spec(spec))

    @classmethod
    def from_optics(cls, optics: _Optics) -> _Sampling:
        pixel = optics.pixel_scale_rad
        lam_min = min(optics.wavelengths_nm) * 1e-9
        oversampling = max(MIN_OVERSAMPLING, math.ceil(optics.aperture_m * pixel / lam_min))
        seeing_px = max(seeing_fwhm_arcsec(optics.r0_m, w, optics.zenith_angle_deg)
                        for w in optics.wavelengths_nm) / (pixel * ARCSEC_PER_RAD)
        fov_px = max(MIN_FOV_PX, 2 * math.ceil(8 * seeing_px))
        n_fft = fov_px * oversampling
        dxs = [w * 1e-9 / (n_fft * pixel / oversampling) for w in optics.wavelengths_nm]
        screen_ns = [scipy.fft.next_fast_len(max(n_fft, 2 * math.ceil(optics.aperture_m / dx)))
                     if optics.psf_model == "screens" else n_fft for dx in dxs]
        largest = max(n_fft, *screen_ns)
        if largest > MAX_FFT:
            wide = fov_px > MIN_FOV_PX
            raise SpecError(
                "psf.r0_m" if wide else "psf.pixel_pitch_um",
                optics.r0_m if wide else optics.pixel_pitch_um,
                f"a sampling that needs FFTs of <= {MAX_FFT} (it needs {largest}: "
                + (f"the seeing of {seeing_px:.3g} px needs a {fov_px} px field of view)" if wide
                   else f"{oversampling} samples per pixel for the aperture's diffraction)"))
        return cls(oversampling, fov_px, n_fft, tuple(dxs), tuple(screen_ns))


def _pupil(n: int, dx: float, diameter: float, obstruction: float) -> np.ndarray:
    """Annular pupil (True inside) on an ``n x n`` grid of spacing ``dx``, centred at n/2."""
    coord = (np.arange(n) - n / 2) * dx
    radius = np.hypot(coord[:, None], coord[None, :])
    return (radius <= diameter / 2) & (radius >= obstruction * diameter / 2)


def _long_exposure_psf(rng: np.random.Generator, optics: _Optics,
                       sampling: _Sampling) -> np.ndarray:
    """One polychromatic long-exposure PSF on the fine focal grid, origin at index 0.

    For each wavelength the mean of ``screens_per_star`` instantaneous PSFs
    ``|FFT(pupil exp(i phi))|^2``, each wavelength with its own independent screens (the
    same expectation as one optical-path screen seen at all wavelengths), normalised to
    unit flux; the wavelengths are averaged with equal weight.
    """
    n = sampling.n_fft
    total = np.zeros((n, n))
    for wavelength, dx, screen_n in zip(optics.wavelengths_nm, sampling.pupil_dx_m,
                                        sampling.screen_n, strict=True):
        r0 = r0_at(optics.r0_m, wavelength, optics.zenith_angle_deg)
        inside = _pupil(n, dx, optics.aperture_m, optics.central_obstruction)
        screens = phase_screens(rng, optics.screens_per_star, screen_n, dx, r0,
                                optics.outer_scale_m, window=n)
        field = np.zeros((optics.screens_per_star, n, n), dtype=np.complex64)
        field[:, inside] = np.exp(1j * screens[:, inside])
        intensity = np.abs(scipy.fft.fft2(field, overwrite_x=True)) ** 2
        mono = intensity.sum(axis=0, dtype=np.float64)
        total += mono / mono.sum()
    return total / len(optics.wavelengths_nm)


def _cores() -> int:
    """CPU cores this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _fine_frequencies(sampling: _Sampling) -> np.ndarray:
    """FFT frequencies of the fine focal grid in cycles per detector pixel."""
    return np.fft.fftfreq(sampling.n_fft, d=1.0 / sampling.oversampling)


_BANKS: dict[_Optics, np.ndarray] = {}
_BANKS_KEPT = 2


def _psf_bank(optics: _Optics, progress: bool = False) -> np.ndarray:
    """The bank of long-exposure PSFs as spectra on the fine grid, each recentred.

    Bank PSF ``b`` comes from ``SeedSequence(seed, spawn_key=(_BANK_KEY, b))``. Each is
    shifted so that its centroid is at the origin (it then carries no residual tilt, and a
    star drawn from it has its light centred on the star's position). Returns
    ``(bank_size, n_fft, n_fft)`` complex64 spectra with unit DC. The last few banks are
    kept in memory, so that :func:`true_mean_psf` after :func:`simulate_star_frames` is free.
    """
    if optics in _BANKS:
        return _BANKS[optics]
    if optics.psf_model == "long-exposure":          # one PSF for every star: the exact mean
        return _keep_bank(optics, _long_exposure_spectrum(optics, _Sampling.from_optics(optics))[None]
                          .astype(np.complex64))
    from tqdm.auto import tqdm

    sampling = _Sampling.from_optics(optics)
    n, q = sampling.n_fft, sampling.oversampling
    freq = _fine_frequencies(sampling)
    coord = (np.arange(n) - n // 2) / q  # detector pixels, fftshifted layout

    def member(b: int) -> np.ndarray:
        rng = np.random.default_rng(np.random.SeedSequence(optics.seed, spawn_key=(_BANK_KEY, b)))
        image = _long_exposure_psf(rng, optics, sampling)
        shifted = np.fft.fftshift(image)
        cy = float((shifted.sum(axis=1) * coord).sum())
        cx = float((shifted.sum(axis=0) * coord).sum())
        spectrum = scipy.fft.fft2(image)
        spectrum *= np.exp(2j * math.pi * (freq[:, None] * cy + freq[None, :] * cx))
        return (spectrum / spectrum[0, 0].real).astype(np.complex64)

    bank = np.empty((optics.bank_size, n, n), dtype=np.complex64)
    # Members are independent and numpy releases the GIL in the heavy parts: threads.
    with ThreadPoolExecutor(max_workers=_cores()) as pool:
        results = pool.map(member, range(optics.bank_size))
        for b, spectrum in enumerate(tqdm(results, total=optics.bank_size, desc="PSF bank",
                                          disable=not progress)):
            bank[b] = spectrum
    return _keep_bank(optics, bank)


def _keep_bank(optics: _Optics, bank: np.ndarray) -> np.ndarray:
    while len(_BANKS) >= _BANKS_KEPT:
        del _BANKS[next(iter(_BANKS))]
    _BANKS[optics] = bank
    return bank


def _detector_transfer(spec: StarFieldSpec, sampling: _Sampling, pixel_response: bool) -> np.ndarray:
    """Transfer function of the jitter (Gaussian) and, optionally, the square pixel."""
    freq = _fine_frequencies(sampling)
    sigma_px = spec.jitter_arcsec / spec.pixel_scale_arcsec
    one_d = np.exp(-2 * (math.pi * sigma_px * freq) ** 2)
    if pixel_response:
        one_d = one_d * np.sinc(freq)
    return np.outer(one_d, one_d)


def _to_samples(spectrum: np.ndarray, step: int) -> np.ndarray:
    """Samples every ``step`` fine samples of the image with this fine-grid spectrum.

    Decimation in space is the sum of the spectrum's aliases; the result is fftshifted
    (origin at the centre index ``m // 2``) and sums to 1.
    """
    n = spectrum.shape[-1]
    m = n // step
    folded = spectrum.reshape(step, m, step, m).sum(axis=(0, 2))
    image = scipy.fft.ifft2(folded).real / folded[0, 0].real
    return np.fft.fftshift(image)


def _crop(image: np.ndarray, size: int) -> np.ndarray:
    """The ``size x size`` window centred on ``image``'s centre index ``m // 2``."""
    centre, half = image.shape[0] // 2, size // 2
    return image[centre - half:centre + half + 1, centre - half:centre + half + 1]


def true_mean_psf(spec: StarFieldSpec, size: int = 25) -> np.ndarray:
    """The mean PSF that :func:`simulate_star_frames` puts into the frames, in pixels.

    The mean over the PSF bank (each bank PSF recentred), with jitter, integrated over
    detector pixels, for a star at a pixel centre: what an ePSF kernel of this size
    should recover. Normalised to sum 1 over the ``size x size`` window, as the kernel.

    Parameters
    ----------
    spec : StarFieldSpec
        The simulation.
    size : int, optional
        Odd window size (pixels), at most the simulated field of view minus 1.
    """
    spec.validate()
    sampling = _Sampling.from_spec(spec)
    size = check_number("size", size, 3, sampling.fov_px - 1, integer=True, unit="px")
    require(size % 2 == 1, "size", size, f"an odd size in 3-{sampling.fov_px - 1} px")
    spectrum = _psf_bank(_Optics.from_spec(spec)).mean(axis=0)
    spectrum = spectrum * _detector_transfer(spec, sampling, pixel_response=True)
    window = _crop(_to_samples(spectrum, sampling.oversampling), size)
    return window / window.sum()


def mean_optical_psf(spec: StarFieldSpec) -> tuple[np.ndarray, float]:
    """The mean PSF before pixel integration (atmosphere, telescope, jitter), finely sampled.

    Returns
    -------
    image : numpy.ndarray
        The PSF over the whole simulated field of view, centred on the centre index
        ``n // 2``, summing to 1.
    step_arcsec : float
        Its sample spacing (arcsec): the pixel scale over the internal oversampling.
    """
    spec.validate()
    sampling = _Sampling.from_spec(spec)
    spectrum = _psf_bank(_Optics.from_spec(spec)).mean(axis=0)
    spectrum = spectrum * _detector_transfer(spec, sampling, pixel_response=False)
    return _to_samples(spectrum, 1), spec.pixel_scale_arcsec / sampling.oversampling


def theoretical_optical_psf(spec: StarFieldSpec) -> tuple[np.ndarray, float]:
    """The expected mean optical PSF from theory, without phase screens.

    The long-exposure optical transfer function is the telescope's (the pupil's
    autocorrelation) times the atmosphere's, ``exp(-D(lambda f) / 2)`` with ``D`` the von
    Kármán structure function (:func:`von_karman_structure_function`, [F1966]_), times the
    jitter's Gaussian; averaged over the wavelengths. On the same grid as
    :func:`mean_optical_psf`, which should approach it as the number of screens grows (it
    comes out ~2% narrower: the screens miss large-scale power); the ``"long-exposure"``
    model gives every star this PSF.

    Returns
    -------
    image : numpy.ndarray
        The PSF, centred on the centre index ``n // 2``, summing to 1.
    step_arcsec : float
        Its sample spacing (arcsec).
    """
    spec.validate()
    sampling = _Sampling.from_spec(spec)
    spectrum = _long_exposure_spectrum(_Optics.from_spec(spec), sampling)
    spectrum = spectrum * _detector_transfer(spec, sampling, pixel_response=False)
    return _to_samples(spectrum, 1), spec.pixel_scale_arcsec / sampling.oversampling


def _long_exposure_spectrum(optics: _Optics, sampling: _Sampling) -> np.ndarray:
    """The spectrum (unit DC, fine grid) of the exact polychromatic long-exposure PSF of
    the telescope and the atmosphere, without jitter or pixel ([F1966]_)."""
    n = sampling.n_fft
    index = np.fft.fftfreq(n, 1.0 / n)
    lag = np.hypot(index[:, None], index[None, :])  # pupil-plane lag, in pupil samples
    total = np.zeros((n, n))
    for wavelength, dx in zip(optics.wavelengths_nm, sampling.pupil_dx_m, strict=True):
        pupil = _pupil(n, dx, optics.aperture_m, optics.central_obstruction).astype(float)
        telescope = scipy.fft.ifft2(np.abs(scipy.fft.fft2(pupil)) ** 2).real
        r0 = r0_at(optics.r0_m, wavelength, optics.zenith_angle_deg)
        atmosphere = np.exp(-0.5 * von_karman_structure_function(lag * dx, r0,
                                                                 optics.outer_scale_m))
        image = scipy.fft.fft2(telescope * atmosphere).real
        total += image / image.sum()
    spectrum = scipy.fft.fft2(total)
    return spectrum / spectrum[0, 0].real


# ----------------------------------------------------------------------------------------
# Star frames


def _star_positions(rng: np.random.Generator, count: int,
                    shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Star positions (x, y) in pixels and a flag for the members of close pairs.

    About 90% of the stars are thrown at random with a minimum separation of 0.7 x their
    mean spacing (so most of them are isolated), the rest are companions 5-15 px from a
    random one of those (close pairs, which an isolation criterion must reject).
    """
    ny, nx = shape
    companions = count // 10
    primaries = count - companions
    separation = 0.7 * math.sqrt(nx * ny / max(primaries, 1))
    xy = np.empty((count, 2))
    placed = 0
    attempts = 0
    while placed < primaries:
        candidate = rng.uniform((0.0, 0.0), (nx, ny))
        attempts += 1
        if attempts > 20 * primaries:  # crowded: relax the separation a little
            separation *= 0.95
            attempts = 0
        if placed and np.min(np.hypot(*(xy[:placed] - candidate).T)) < separation:
            continue
        xy[placed] = candidate
        placed += 1
    hosts = rng.integers(0, max(primaries, 1), companions)
    angle = rng.uniform(0, 2 * math.pi, companions)
    distance = rng.uniform(5.0, 15.0, companions)
    xy[primaries:, 0] = xy[hosts, 0] + distance * np.cos(angle)
    xy[primaries:, 1] = xy[hosts, 1] + distance * np.sin(angle)
    in_pair = np.zeros(count, dtype=bool)
    in_pair[primaries:] = True
    in_pair[hosts] = True
    return xy, in_pair


def _frame_header(spec: StarFieldSpec, index: int, sampling: _Sampling):
    """The FITS header of frame ``index``: what a real frame carries, and the simulation."""
    from astropy.io import fits

    header = fits.Header()
    cards = [
        ("BUNIT", "adu", "bias-subtracted counts"),
        ("EXPTIME", float(spec.exposure_s), "[s] exposure time"),
        ("PIXSCALE", spec.pixel_scale_arcsec, "[arcsec/px] pixel scale"),
        ("GAIN", float(spec.gain_e_per_adu), "[e-/adu] gain"),
        ("RDNOISE", float(spec.read_noise_e), "[e-] read noise"),
        ("SATURATE", spec.full_well_e / spec.gain_e_per_adu, "[adu] saturation level"),
        ("SKYLEVEL", spec.sky_e_per_px / spec.gain_e_per_adu, "[adu/px] sky background"),
        ("APERTURE", float(spec.aperture_m), "[m] aperture diameter"),
        ("OBSCURAT", float(spec.central_obstruction), "central obstruction (diameter ratio)"),
        ("FOCALLEN", float(spec.focal_length_m), "[m] focal length"),
        ("PIXSIZE", float(spec.pixel_pitch_um), "[um] pixel pitch"),
        ("AIRMASS", 1.0 / math.cos(math.radians(spec.zenith_angle_deg)), "sec(zenith angle)"),
        ("ZENANGLE", float(spec.zenith_angle_deg), "[deg] zenith angle"),
        ("R0_500", float(spec.r0_m), "[m] Fried parameter at 500 nm at zenith"),
        ("OUTSCALE", float(spec.outer_scale_m) if math.isfinite(spec.outer_scale_m) else "inf",
         "[m] von Karman outer scale"),
        ("WAVELNM", ",".join(f"{w:g}" for w in spec.wavelengths_nm), "[nm] wavelengths"),
        ("JITTER", float(spec.jitter_arcsec), "[arcsec] rms mount jitter per axis"),
        ("NSCREENS", int(spec.screens_per_star), "phase screens per star and wavelength"),
        ("PSFBANK", int(spec.bank_size), "independent long-exposure PSFs"),
        ("PSFOVER", sampling.oversampling, "focal-plane oversampling of the simulation"),
        ("SEEING", _expected_seeing_arcsec(spec), "[arcsec] von Karman seeing FWHM (mean)"),
        ("SEED", int(spec.seed), "root seed"),
        ("FRAMEIDX", index, "frame index (SeedSequence spawn key)"),
        ("NSTARS", int(spec.stars_per_frame), "stars in the frame"),
        ("ORIGIN", f"rsobench {__version__}", "simulated star frame"),
    ]
    if spec.psf_model != "screens":          # the screens' frames keep their earlier header
        cards.append(("PSFMODEL", spec.psf_model, "every star: the exact long-exposure PSF"))
    for key, value, comment in cards:
        header[key] = (value, comment)
    return header


def _render_frame(spec: StarFieldSpec, index: int, bank: np.ndarray, transfer: np.ndarray,
                  sampling: _Sampling):
    """One frame in ADU and its star table, from ``SeedSequence(seed, spawn_key=(index,))``."""
    from astropy.table import Table

    rng = np.random.default_rng(np.random.SeedSequence(int(spec.seed), spawn_key=(index,)))
    ny, nx = (int(n) for n in spec.frame_size_px)
    count = int(spec.stars_per_frame)
    xy, in_pair = _star_positions(rng, count, (ny, nx))
    low, high = spec.star_flux_e
    flux = np.exp(rng.uniform(math.log(low), math.log(high), count))
    which = rng.integers(0, len(bank), count)

    electrons = np.full((ny + 2 * sampling.fov_px, nx + 2 * sampling.fov_px), 0.0)
    freq = _fine_frequencies(sampling)
    half = sampling.fov_px // 2 - 1  # stamps are (fov_px - 1) px, centred
    for (x, y), f, b in zip(xy, flux, which, strict=True):
        ix, iy = round(x), round(y)
        shift = np.outer(np.exp(-2j * math.pi * freq * (y - iy)),
                         np.exp(-2j * math.pi * freq * (x - ix)))
        stamp = _to_samples(bank[b] * transfer * shift, sampling.oversampling)[1:, 1:]
        oy, ox = iy + sampling.fov_px - half, ix + sampling.fov_px - half
        electrons[oy:oy + 2 * half + 1, ox:ox + 2 * half + 1] += f * stamp
    pad = sampling.fov_px
    electrons = electrons[pad:pad + ny, pad:pad + nx] + spec.sky_e_per_px

    counts = rng.poisson(np.maximum(electrons, 0.0)).astype(np.float64)
    saturated = counts >= spec.full_well_e
    counts = np.minimum(counts, spec.full_well_e) + rng.normal(0.0, spec.read_noise_e, counts.shape)
    saturate_adu = spec.full_well_e / spec.gain_e_per_adu
    adu = np.minimum(counts / spec.gain_e_per_adu, saturate_adu)
    adu[saturated] = saturate_adu
    table = Table({"x": xy[:, 0], "y": xy[:, 1], "flux_e": flux, "psf": which,
                   "in_pair": in_pair})
    return adu.astype(np.float32), table


def simulate_star_frames(spec: StarFieldSpec, out_dir: Path, progress: bool = False) -> list[Path]:
    """Simulate star frames and write them as FITS files ``stars-0000.fits``, ...

    Each frame holds ``stars_per_frame`` stars at random sub-pixel positions (most
    isolated, some in close pairs), with log-uniform fluxes. A star's image is one of the
    ``bank_size`` long-exposure PSFs (each the mean of ``screens_per_star`` independent
    von Kármán screens through the obstructed pupil per wavelength, recentred), blurred by
    the Gaussian jitter, integrated over pixels and shifted to the star's position exactly
    (in the Fourier domain); its light is kept within ``fov_px - 1`` pixels (47 by
    default, > 99% of it). Then sky, Poisson shot noise, saturation at full well,
    Gaussian read noise, and gain to ADU (bias-subtracted, not quantised).

    Randomness: bank PSF ``b`` from ``SeedSequence(seed, spawn_key=(_BANK_KEY, b))``,
    frame ``i`` from ``SeedSequence(seed, spawn_key=(i,))``; same spec, same files.

    The primary HDU is the frame (float32, ADU) with the header a real frame carries
    (``PIXSCALE``, ``EXPTIME``, ``GAIN``, ``RDNOISE``, ``SATURATE``) and the simulation
    parameters; a ``STARS`` table extension holds the truth (x, y in 0-based pixel
    coordinates of pixel centres, flux in electrons, bank index, pair membership). Each
    file is written to a temporary name, then renamed.

    Parameters
    ----------
    spec : StarFieldSpec
        The simulation; validated first.
    out_dir : pathlib.Path
        Output folder (created if needed).
    progress : bool, optional
        Show progress bars.

    Returns
    -------
    list of pathlib.Path
        The frame files, in frame order.
    """
    from astropy.io import fits
    from tqdm.auto import tqdm

    spec.validate()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sampling = _Sampling.from_spec(spec)
    optics = _Optics.from_spec(spec)
    bank = _psf_bank(optics, progress)
    transfer = _detector_transfer(spec, sampling, pixel_response=True)
    paths = []
    for index in tqdm(range(int(spec.frames)), desc="star frames", disable=not progress):
        data, table = _render_frame(spec, index, bank, transfer, sampling)
        path = out_dir / f"stars-{index:04d}.fits"
        hdus = fits.HDUList([fits.PrimaryHDU(data, _frame_header(spec, index, sampling)),
                             fits.BinTableHDU(table, name="STARS")])
        atomic_write(path, lambda tmp: hdus.writeto(tmp))
        paths.append(path)
    return paths

