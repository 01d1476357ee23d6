"""The effective PSF (ePSF) that blurs the renders, built from star frames.

:func:`build_epsf` is the genuine pipeline, as in the paper (which built its ePSF from
~1,500 real stars), for real frames or those of :func:`rsobench.sim.stars.simulate_star_frames`:
background, detection, selection of bright, isolated, unsaturated stars away from the
edges, cutouts and Anderson's iterative ePSF ([AK2000]_, [A2016]_) through photutils'
:class:`photutils.psf.EPSFBuilder` ([PU]_). The ePSF is the pixel-convolved PSF: its value
at an offset is the fraction of a star's light that falls into a pixel at that offset
from the star. The kernel that degrades the renders is the ePSF sampled at whole-pixel
offsets, which passes :func:`rsobench.sim.kernel.check_kernel` (odd-sized, centred,
non-negative, summing to 1). :func:`kernel_fwhm_px` measures a sampled PSF's FWHM without
assuming its shape; :func:`write_psf_fits` writes the kernel and the ePSF as FITS, with a
PNG preview of the stars used and the ePSF. astropy and photutils are imported only
inside the functions that use them.

References
----------
.. [AK2000] Anderson, J. & King, I. R. 2000, "Toward High-Precision Astrometry with WFPC2.
   I. Deriving an Accurate Point-Spread Function", PASP 112, 1360.
.. [A2016] Anderson, J. 2016, "Empirical Models for the WFC3/IR PSF", WFC3 ISR 2016-12.
.. [PU] photutils documentation, "Building an effective Point Spread Function (ePSF)",
   https://photutils.readthedocs.io/en/stable/user_guide/epsf.html
"""

from __future__ import annotations

import math
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline
from scipy.spatial import cKDTree

from .. import __version__
from ..errors import SpecError, check_number, require
from ..figures import new_figure, save_figure
from ..files import atomic_write, sha256_file
from .kernel import check_kernel, read_fits_image

__all__ = [
    "EPSFResult",
    "build_epsf",
    "kernel_fwhm_px",
    "write_psf_fits",
]

# ePSF star selection.
MIN_PEAK_SNR = 20.0           # "bright": peak above 20 x the background rms
SATURATION_MARGIN = 0.95      # reject a star if any nearby pixel reaches 95% of SATURATE
DETECT_SNR = 5.0              # detection threshold, in background rms
FIRST_GUESS_FWHM_PX = 3.0     # FWHM guess for the first detection pass
PREVIEW_STARS = 25


@dataclass(frozen=True)
class EPSFResult:
    """An ePSF built from star frames.

    Attributes
    ----------
    kernel : numpy.ndarray
        The blur kernel at the frames' pixel scale: odd-sized, centred, non-negative,
        summing to 1 (the ePSF at whole-pixel offsets).
    epsf : numpy.ndarray
        The oversampled ePSF from photutils (``cutout_px * oversampling + 1`` wide).
    oversampling : int
        The ePSF's oversampling.
    n_stars : int
        Stars that the ePSF was built from.
    fwhm_px : float
        FWHM of the kernel (pixels), see :func:`kernel_fwhm_px`.
    source_sha256 : list of str
        sha256 of each input frame file.
    stars : numpy.ndarray
        ``(k, n, n)`` sample (up to 25, spread from the brightest to the faintest) of the
        star cutouts used, each divided by its flux.
    """

    kernel: np.ndarray
    epsf: np.ndarray
    oversampling: int
    n_stars: int
    fwhm_px: float
    source_sha256: list[str]
    stars: np.ndarray


def _header_float(header, key: str) -> float | None:
    value = header.get(key)
    real = isinstance(value, (int, float)) and not isinstance(value, bool)
    return float(value) if real and math.isfinite(value) and value > 0 else None


def _background(data: np.ndarray):
    """Background and its rms (photutils ``Background2D``, sources masked).

    Sources are masked first: pixels above a 3-sigma-clipped median + 3 rms, grown by 5 px.
    Boxes of 64 px (or 1/4 of a smaller frame), median background, 3 x 3 median filter.
    """
    from astropy.stats import SigmaClip, sigma_clipped_stats
    from photutils.background import Background2D, MedianBackground

    _, median, std = sigma_clipped_stats(data, sigma=3.0)
    mask = ndimage.binary_dilation(data > median + 3 * std, iterations=5)
    box = min(64, max(8, min(data.shape) // 4))
    bkg = Background2D(data, box, mask=mask, filter_size=3, sigma_clip=SigmaClip(sigma=3.0),
                       bkg_estimator=MedianBackground(), exclude_percentile=50)
    return bkg.background, float(bkg.background_rms_median)


def _detect(data: np.ndarray, rms: float):
    """Detected sources (an astropy table with ``xcentroid, ycentroid, peak, flux``) or None.

    Two passes: ``IRAFStarFinder`` with a 3 px FWHM guess measures the stars' FWHM (median
    of its moment FWHMs); ``DAOStarFinder`` then detects at 5 x rms with that FWHM.
    Saturated stars need not be detected: selection looks for saturated pixels directly.
    """
    from photutils.detection import DAOStarFinder, IRAFStarFinder

    from photutils.utils.exceptions import NoDetectionsWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoDetectionsWarning)  # reported by build_epsf
        first = IRAFStarFinder(threshold=2 * DETECT_SNR * rms, fwhm=FIRST_GUESS_FWHM_PX,
                               minsep_fwhm=2.5)(data)
        fwhm = FIRST_GUESS_FWHM_PX
        if first is not None and len(first) >= 3:
            fwhm = float(np.clip(np.median(first["fwhm"]), 1.0, 20.0))
        return DAOStarFinder(threshold=DETECT_SNR * rms, fwhm=fwhm)(data)


def _select(sources, data: np.ndarray, data_sub: np.ndarray, rms: float,
            saturation: float, cutout_px: int) -> tuple[np.ndarray, Counter]:
    """Indices of bright, isolated, unsaturated sources away from the edges, and reasons.

    - edge: the centre is closer than ``cutout_px // 2 + 1`` px to an edge;
    - crowded: another detected source lies within ``cutout_px`` px;
    - saturated: a pixel within ``cutout_px`` px (a box) reaches ``SATURATION_MARGIN``
      times the saturation level (this also catches undetected saturated neighbours);
    - faint: the peak is below ``MIN_PEAK_SNR`` times the background rms.
    """
    x = np.asarray(sources["xcentroid"], dtype=float)
    y = np.asarray(sources["ycentroid"], dtype=float)
    ny, nx = data.shape
    margin = cutout_px // 2 + 1
    saturated_px = ndimage.maximum_filter(data >= SATURATION_MARGIN * saturation,
                                          size=2 * cutout_px + 1, mode="constant")
    xy = np.column_stack([x, y])
    nearest = cKDTree(xy).query(xy, k=2)[0][:, 1] if len(xy) > 1 else np.full(len(xy), np.inf)
    reasons: Counter = Counter()
    keep = []
    for i in range(len(x)):
        ix, iy = int(round(x[i])), int(round(y[i]))
        if not (margin <= x[i] <= nx - 1 - margin and margin <= y[i] <= ny - 1 - margin):
            reasons["edge"] += 1
        elif nearest[i] < cutout_px:
            reasons["crowded"] += 1
        elif saturated_px[iy, ix]:
            reasons["saturated"] += 1
        elif data_sub[iy - 1:iy + 2, ix - 1:ix + 2].max() < MIN_PEAK_SNR * rms:
            reasons["faint"] += 1
        else:
            keep.append(i)
    return np.asarray(keep, dtype=int), reasons


def _kernel_from_epsf(epsf: np.ndarray, oversampling: int, kernel_px: int) -> np.ndarray:
    """Sample the ePSF at whole-pixel offsets, clip negatives, renormalise to sum 1."""
    centre = (epsf.shape[0] - 1) // 2
    half = kernel_px // 2
    index = centre + oversampling * np.arange(-half, half + 1)
    kernel = np.clip(epsf[np.ix_(index, index)], 0.0, None)
    return kernel / kernel.sum()


def build_epsf(frames: Sequence[Path], oversampling: int = 2, cutout_px: int = 25,
               kernel_px: int = 25, maxiters: int = 10, max_stars: int | None = None,
               progress: bool = False) -> EPSFResult:
    """Build an ePSF from star frames with Anderson's method ([AK2000]_, [A2016]_, [PU]_).

    For each frame (the first 2-D image HDU of a FITS file; real or simulated):

    1. background: photutils ``Background2D`` with sources masked (:func:`_background`);
    2. detection: ``IRAFStarFinder`` to measure the FWHM, then ``DAOStarFinder`` at 5 x
       the background rms (:func:`_detect`);
    3. selection (:func:`_select`): bright (peak >= 20 x rms), isolated (no other source
       within ``cutout_px``), unsaturated (no pixel within ``cutout_px`` reaching 95% of
       ``SATURATE`` from the header; without ``SATURATE``, of the frame's maximum pixel
       value, so the brightest star of each such frame is given up) and at least
       ``cutout_px // 2 + 1`` px from the edges; the brightest ``max_stars`` overall;
    4. cutouts of ``cutout_px`` from the background-subtracted frame
       (``extract_stars`` on an ``NDData`` whose uncertainty is the background rms plus
       the stars' shot noise when ``GAIN`` is in the header).

    Then ``EPSFBuilder(oversampling, maxiters, EPSFFitter(fit_boxsize=5))``, which
    alternates ePSF estimation (sigma-clipped mean of the stars' residuals on the
    oversampled grid, smoothing, recentring) and fitting the star positions and fluxes.
    The kernel is the ePSF at whole-pixel offsets through its centre (every
    ``oversampling``-th sample), negatives clipped, renormalised to sum 1; it must pass
    :func:`rsobench.sim.kernel.check_kernel` (centred, etc.), as every blur kernel.

    Parameters
    ----------
    frames : sequence of pathlib.Path
        FITS star frames.
    oversampling : int, optional
        ePSF oversampling (2 rebuilt a known PSF best; 4 was noisier).
    cutout_px : int, optional
        Odd cutout size (pixels).
    kernel_px : int, optional
        Odd kernel size (pixels), at most ``cutout_px``.
    maxiters : int, optional
        EPSFBuilder iterations.
    max_stars : int or None, optional
        Use at most this many of the brightest selected stars.
    progress : bool, optional
        Show progress bars.

    Raises
    ------
    SpecError
        For bad arguments; a frame that is missing, not a 2-D FITS image or holds NaNs
        (field ``frames``); no usable star in any frame (with what was detected and why
        each was rejected).
    """
    from astropy.nddata import NDData, StdDevUncertainty
    from astropy.table import Table
    from photutils.psf import EPSFBuilder, EPSFFitter, EPSFStars, extract_stars
    from tqdm.auto import tqdm

    frames = [Path(f) for f in frames]
    require(len(frames) > 0, "frames", frames, "at least one FITS star frame")
    oversampling = check_number("oversampling", oversampling, 1, 8, integer=True)
    cutout_px = check_number("cutout_px", cutout_px, low=7, integer=True, unit="px")
    require(cutout_px % 2 == 1, "cutout_px", cutout_px, "an odd integer >= 7 (px)")
    kernel_px = check_number("kernel_px", kernel_px, 3, cutout_px, integer=True,
                             unit="px, at most cutout_px")
    require(kernel_px % 2 == 1, "kernel_px", kernel_px, f"an odd integer in 3-{cutout_px} (cutout_px)")
    maxiters = check_number("maxiters", maxiters, low=1, integer=True)
    if max_stars is not None:
        max_stars = check_number("max_stars", max_stars, low=1, integer=True)

    candidates = []  # (DAOStarFinder flux, order, EPSFStar): only cutouts are kept
    hashes = []
    detected, reasons = 0, Counter()
    for path in tqdm(frames, desc="star frames", disable=not progress):
        data, header = read_fits_image(path, "frames")
        bad = int(np.count_nonzero(~np.isfinite(data)))
        require(bad == 0, "frames", str(path),
               f"finite pixel values (it has {bad} NaN/inf pixels; mask or interpolate them)")
        hashes.append(sha256_file(path))
        background, rms = _background(data)
        data_sub = data - background
        sources = _detect(data_sub, rms)
        if sources is None:
            continue
        detected += len(sources)
        saturation = _header_float(header, "SATURATE") or float(data.max())
        keep, why = _select(sources, data, data_sub, rms, saturation, cutout_px)
        reasons += why
        if len(keep) == 0:
            continue
        gain = _header_float(header, "GAIN")
        variance = rms**2 + (np.clip(data_sub, 0, None) / gain if gain else 0.0)
        image = NDData(data_sub, uncertainty=StdDevUncertainty(np.sqrt(variance)))
        catalog = Table({"x": sources["xcentroid"][keep], "y": sources["ycentroid"][keep]})
        for flux, star in zip(sources["flux"][keep], extract_stars(image, catalog, size=cutout_px),
                              strict=True):
            candidates.append((float(flux), len(candidates), star))

    if not candidates:
        why = ", ".join(f"{count} {reason}" for reason, count in sorted(reasons.items()))
        raise SpecError("frames", [str(f) for f in frames],
                        f"at least one usable star; {detected} sources detected in "
                        f"{len(frames)} frame(s), none usable ({why or 'nothing to reject'}). "
                        f"Usable: peak >= {MIN_PEAK_SNR:g} x background rms, no other source "
                        f"within {cutout_px} px, no pixel >= {SATURATION_MARGIN:g} x SATURATE "
                        f"nearby, >= {cutout_px // 2 + 1} px from the edges")
    candidates.sort(key=lambda c: (-c[0], c[1]))
    stars = EPSFStars([star for _, _, star in candidates[:max_stars]])

    builder = EPSFBuilder(oversampling=oversampling, maxiters=maxiters, progress_bar=progress,
                          fitter=EPSFFitter(fit_boxsize=5))
    try:
        epsf, fitted = builder(stars)
    except ValueError as err:  # "The ePSF fitting failed for all stars."
        raise SpecError("frames", [str(f) for f in frames],
                        f"frames whose {len(stars)} selected stars can be fitted ({err})") from None
    used = sorted(fitted.all_good_stars, key=lambda star: -star.flux)
    sample = np.linspace(0, len(used) - 1, min(PREVIEW_STARS, len(used))).round().astype(int)
    kernel = _kernel_from_epsf(np.asarray(epsf.data, dtype=float), oversampling, kernel_px)
    try:
        check_kernel(kernel, "kernel")
    except SpecError as err:  # the kernel every blur takes: centred, etc.
        raise SpecError("frames", [str(f) for f in frames],
                        f"frames whose ePSF gives a usable kernel, {err.allowed} "
                        f"(it has {err.value})") from None
    return EPSFResult(kernel=kernel, epsf=np.asarray(epsf.data, dtype=float),
                      oversampling=oversampling, n_stars=len(used),
                      fwhm_px=kernel_fwhm_px(kernel), source_sha256=hashes,
                      stars=np.stack([used[i].data / used[i].flux for i in sample]))


# ----------------------------------------------------------------------------------------
# Kernel files


def kernel_fwhm_px(kernel: np.ndarray) -> float:
    """FWHM of a sampled PSF, in its samples: the half-maximum area's equivalent diameter.

    The PSF is interpolated with a bicubic spline at 1/10 of a sample; the FWHM is
    ``2 sqrt(A / pi)`` with ``A`` the area of the connected region, around the maximum,
    where the interpolated PSF is at least half its maximum. Model-free (no Gaussian or
    Moffat shape is assumed) and, for an elliptical PSF, the geometric mean of the two
    axes' FWHM.
    """
    kernel = np.asarray(kernel, dtype=float)
    require(kernel.ndim == 2 and min(kernel.shape) >= 4 and np.isfinite(kernel).all()
           and kernel.max() > 0, "kernel", kernel.shape,
           "a finite 2-D array, at least 4 x 4, with a positive maximum")
    rows, cols = np.nonzero(kernel >= 0.2 * kernel.max())
    y0, y1 = max(rows.min() - 2, 0), min(rows.max() + 3, kernel.shape[0])
    x0, x1 = max(cols.min() - 2, 0), min(cols.max() + 3, kernel.shape[1])
    spline = RectBivariateSpline(np.arange(kernel.shape[0]), np.arange(kernel.shape[1]), kernel)
    step = 0.1
    fine = spline(np.arange(y0, y1 - 1 + step / 2, step), np.arange(x0, x1 - 1 + step / 2, step))
    labels, _ = ndimage.label(fine >= 0.5 * fine.max())
    peak = labels[np.unravel_index(np.argmax(fine), fine.shape)]
    area = np.count_nonzero(labels == peak) * step**2
    return 2.0 * math.sqrt(area / math.pi)


def _write_preview(result: EPSFResult, path: Path) -> None:
    """PNG: a 5 x 5 grid of the sample of stars used and the ePSF, each on a log stretch.

    The star cutouts are divided by their fluxes (not on the photometric scale of the
    renders), so each is shown on a logarithmic stretch from its peak down; the titles
    say how far.
    """
    from matplotlib.colors import LogNorm

    def show(ax, image: np.ndarray, depth: float) -> None:
        peak = float(image.max())
        ax.imshow(np.clip(image, peak * depth, None), origin="lower", cmap="magma",
                  norm=LogNorm(vmin=peak * depth, vmax=peak))

    star_depth, epsf_depth = 1e-3, 1e-4
    fig = new_figure(11, 5.2, layout="constrained")
    left, right = fig.subfigures(1, 2, width_ratios=(1, 1))
    for k, ax in enumerate(left.subplots(5, 5).flat):
        ax.set_axis_off()
        if k < len(result.stars):
            show(ax, result.stars[k], star_depth)
    left.suptitle(f"{len(result.stars)} of the {result.n_stars} stars used\n"
                  f"(log stretch, {star_depth:g} to 1 x each star's peak)")
    ax = right.subplots()
    show(ax, result.epsf, epsf_depth)
    ax.set_title(f"ePSF from {result.n_stars} stars, oversampling {result.oversampling}\n"
                 f"kernel FWHM {result.fwhm_px:.2f} px (log stretch, {epsf_depth:g} to 1 x peak)")
    ax.set_xlabel("x (oversampled px)")
    ax.set_ylabel("y (oversampled px)")
    save_figure(fig, path, dpi=100)


def write_psf_fits(result: EPSFResult, path: Path, preview: Path | None = None) -> None:
    """Write the kernel (primary HDU) and the oversampled ePSF (extension ``EPSF``).

    Header: ``NSTARS``, ``OVERSAMP``, ``FWHMPX``, ``KERNSIZE``, ``CUTOUT``, ``NSRC`` and
    ``SRC0001``... (sha256 of each source frame), ``PSFMETH``, ``CREATOR``. Written to a
    temporary name, then renamed. With ``preview``, also a PNG of 25 stars used and the
    ePSF (as the paper's figures), log stretch.
    """
    import photutils
    from astropy.io import fits

    header = fits.Header()
    header["NSTARS"] = (result.n_stars, "stars the ePSF was built from")
    header["OVERSAMP"] = (result.oversampling, "ePSF oversampling")
    header["FWHMPX"] = (round(result.fwhm_px, 4), "[px] kernel FWHM (half-max area)")
    header["KERNSIZE"] = (result.kernel.shape[0], "[px] kernel size")
    header["CUTOUT"] = (result.stars.shape[-1], "[px] star cutout size")
    header["PSFMETH"] = ("Anderson ePSF", "Anderson & King 2000; photutils EPSFBuilder")
    header["CREATOR"] = (f"rsobench {__version__}, photutils {photutils.__version__}",
                         "software")
    header["NSRC"] = (len(result.source_sha256), "source frames")
    for k, digest in enumerate(result.source_sha256, start=1):
        header[f"SRC{k:04d}"] = digest  # sha256 of source frame k (no room for a comment)
    hdus = fits.HDUList([fits.PrimaryHDU(result.kernel.astype(np.float64), header),
                         fits.ImageHDU(result.epsf.astype(np.float64), name="EPSF")])
    atomic_write(Path(path), lambda tmp: hdus.writeto(tmp))
    if preview is not None:
        _write_preview(result, preview)

