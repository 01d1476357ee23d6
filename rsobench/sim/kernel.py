"""PSF kernels: the one check every blur kernel passes, and kernel files.

A kernel is the effective PSF (the pixel-convolved PSF of Anderson & King 2000, PASP 112,
1360; see :mod:`rsobench.sim.epsf`) sampled at whole-pixel offsets from a star: the
fraction of the star's light that falls into the pixel at each offset. Every kernel that
blurs or deblurs an image, whether built from star frames
(:func:`rsobench.sim.epsf.build_epsf`), given by a user as a FITS file, or combined with
the sensor's halo (:func:`rsobench.sim.degrade.effective_kernel`), passes
:func:`check_kernel`, with one set of tolerances:

- 2-D with odd sizes on both axes (a central pixel);
- finite and non-negative, with a positive maximum;
- sums to 1 within :data:`SUM_TOL` (1e-6);
- centred: its centroid within :data:`CENTROID_TOL_PX` (0.5 px) of the central pixel on
  both axes, and its maximum reached within :data:`PEAK_TOL_PX` (1 px) of it.

:func:`read_psf_kernel` reads a kernel FITS file (from
:func:`rsobench.sim.epsf.write_psf_fits` or a user's), forgives what a file written in
single precision or by another tool can carry (negatives down to
:data:`FILE_NEGATIVE_TOL` x the maximum are clipped to 0; a sum within
:data:`FILE_SUM_TOL` of 1 is renormalised, with a warning beyond :data:`SUM_TOL`), then
applies :func:`check_kernel`. :func:`read_fits_image` reads the first 2-D image of any
FITS file (star frames too). astropy is imported only inside the functions that read files.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import SpecError

__all__ = [
    "CENTROID_TOL_PX",
    "FILE_NEGATIVE_TOL",
    "FILE_SUM_TOL",
    "PEAK_TOL_PX",
    "SUM_TOL",
    "check_kernel",
    "read_fits_image",
    "read_psf_kernel",
]

SUM_TOL = 1e-6            # |sum - 1| of every kernel
CENTROID_TOL_PX = 0.5     # centroid offset from the central pixel, per axis
PEAK_TOL_PX = 1           # the maximum is reached within this many pixels of the centre
FILE_SUM_TOL = 1e-3       # a kernel file summing within this of 1 is renormalised
FILE_NEGATIVE_TOL = 1e-6  # a kernel file's negatives down to -this x max are clipped to 0


def check_kernel(kernel, field: str = "psf") -> np.ndarray:
    """Check a PSF kernel and return it as a float64 array.

    Parameters
    ----------
    kernel : array_like
        The kernel: 2-D, odd-sized on both axes, finite, non-negative with a positive
        maximum, summing to 1 within :data:`SUM_TOL`, its centroid within
        :data:`CENTROID_TOL_PX` of the central pixel on both axes and its maximum reached
        within :data:`PEAK_TOL_PX` of it (a flat kernel passes: its maximum is everywhere).
    field : str, optional
        The name the errors give the kernel.

    Returns
    -------
    numpy.ndarray
        A float64 copy of the kernel.

    Raises
    ------
    SpecError
        Naming ``field``, what is wrong with the kernel (its shape, its minimum, its sum,
        its centroid or peak) and what is allowed, for the first condition that fails.
    """
    try:
        array = np.array(kernel, dtype=np.float64)
    except (TypeError, ValueError):
        raise SpecError(field, type(kernel).__name__, "a 2-D array of real numbers") from None
    if array.ndim != 2 or array.shape[0] % 2 == 0 or array.shape[1] % 2 == 0:
        raise SpecError(field, f"shape {array.shape}",
                        "a 2-D kernel with odd sizes on both axes (a central pixel)")
    bad = int(np.count_nonzero(~np.isfinite(array)))
    if bad:
        raise SpecError(field, f"{bad} NaN/inf values", "finite values")
    low, peak = float(array.min()), float(array.max())
    if low < 0:
        raise SpecError(field, f"minimum {low:.3g} (maximum {peak:.3g})", "non-negative values")
    if peak <= 0:
        raise SpecError(field, "all values 0", "a kernel with a positive maximum")
    total = float(array.sum())
    if abs(total - 1.0) > SUM_TOL:
        raise SpecError(field, f"sum {total:.8g}", f"a kernel that sums to 1 (within {SUM_TOL:g})")
    ny, nx = array.shape
    cy, cx = (ny - 1) // 2, (nx - 1) // 2
    dy = float((array.sum(axis=1) * np.arange(ny)).sum() / total) - cy
    dx = float((array.sum(axis=0) * np.arange(nx)).sum() / total) - cx
    if max(abs(dx), abs(dy)) > CENTROID_TOL_PX:
        raise SpecError(field, f"centroid off by ({dx:+.3f}, {dy:+.3f}) px in (x, y)",
                        f"a centred kernel: centroid within {CENTROID_TOL_PX:g} px of the "
                        f"central pixel (x, y) = ({cx}, {cy})")
    r = PEAK_TOL_PX
    if array[max(cy - r, 0):cy + r + 1, max(cx - r, 0):cx + r + 1].max() < peak:
        py, px = np.unravel_index(np.argmax(array), array.shape)
        raise SpecError(field, f"maximum at (x, y) = ({px}, {py})",
                        f"a centred kernel: maximum within {r} px of the central pixel "
                        f"(x, y) = ({cx}, {cy})")
    return array


def read_fits_image(path: Path, field: str) -> tuple[np.ndarray, object]:
    """The first 2-D image HDU of a FITS file as float64, with its header (and primary's).

    Raises :class:`SpecError` naming ``field`` if the file is missing, not FITS, or holds
    no 2-D image.
    """
    from astropy.io import fits

    path = Path(path)
    allowed = "a readable FITS file holding a 2-D image"
    if not path.is_file():
        raise SpecError(field, str(path), f"no such file; {allowed}")
    try:
        with fits.open(path, memmap=False) as hdul:
            for hdu in hdul:
                if hdu.is_image and hdu.data is not None and hdu.data.ndim == 2:
                    header = hdul[0].header.copy()
                    header.update(hdu.header)
                    return np.asarray(hdu.data, dtype=np.float64), header
            shapes = [None if h.data is None else getattr(h.data, "shape", None) for h in hdul]
    except (OSError, ValueError, TypeError, IndexError, fits.VerifyError) as err:   # VerifyError: a bad card
        raise SpecError(field, str(path), f"{allowed} ({type(err).__name__}: {err})") from None
    raise SpecError(field, str(path), f"{allowed}; its HDUs hold {shapes}")


def read_psf_kernel(path: Path) -> np.ndarray:
    """Load a PSF kernel FITS file, normalise it as a file allows, and check it.

    The kernel is the first 2-D image HDU. Negatives down to :data:`FILE_NEGATIVE_TOL`
    x its maximum are clipped to 0; a sum within :data:`FILE_SUM_TOL` of 1 is
    renormalised to 1 (with a warning when it was off by more than :data:`SUM_TOL`). The
    result must then pass :func:`check_kernel`.

    Returns
    -------
    numpy.ndarray
        The kernel, float64, summing to 1.

    Raises
    ------
    SpecError
        Naming ``psf.file``, the path, and what is allowed (with what the kernel has).
    """
    field = "psf.file"
    kernel, _ = read_fits_image(path, field)
    if np.isfinite(kernel).all() and kernel.max() > 0:
        tiny = (kernel < 0) & (kernel >= -FILE_NEGATIVE_TOL * kernel.max())
        kernel = np.where(tiny, 0.0, kernel)
        total = float(kernel.sum())
        if kernel.min() >= 0 and abs(total - 1.0) <= FILE_SUM_TOL:
            if abs(total - 1.0) > SUM_TOL:
                warnings.warn(f"{path}: PSF kernel sums to {total:.6g}; renormalised to 1",
                              stacklevel=2)
            kernel = kernel / total
    try:
        return check_kernel(kernel, field)
    except SpecError as err:
        raise SpecError(field, str(path), f"{err.allowed}; the kernel has {err.value}") from None
