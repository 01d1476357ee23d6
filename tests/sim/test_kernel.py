"""PSF kernels: the one check every blur kernel passes (its tolerances), and kernel files."""

from __future__ import annotations

import numpy as np
import pytest
from astropy.io import fits

from rsobench.errors import SpecError
from rsobench.sim.kernel import check_kernel, read_psf_kernel


def _kernel_file(tmp_path, kernel, name="k.fits"):
    path = tmp_path / name
    fits.writeto(path, np.asarray(kernel, dtype=float))
    return path


def gaussian(size=11, sigma=1.5, x0=0.0, y0=0.0):
    yy, xx = np.indices((size, size)) - (size - 1) / 2
    kernel = np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * sigma**2))
    return kernel / kernel.sum()


def test_check_kernel_tolerances():
    """One set of tolerances: sum within 1e-6, centroid within 0.5 px, peak within 1 px."""
    good = gaussian()
    out = check_kernel(good.astype(np.float32) / good.astype(np.float32).sum())
    assert out.dtype == np.float64
    assert check_kernel(np.full((3, 5), 1 / 15)).shape == (3, 5)  # flat: the peak is everywhere
    check_kernel(good * (1 + 9e-7))                                # sum within 1e-6
    check_kernel(gaussian(x0=0.45, y0=-0.45))                      # centroid within 0.5 px
    off_peak = np.zeros((5, 5))
    off_peak[1, 2], off_peak[3, 2] = 0.49, 0.51                    # centroid 0.02, peak 1 px away
    check_kernel(off_peak)
    for bad, words in [(good * (1 + 2e-6), "sums to 1 (within 1e-06)"),
                       (gaussian(x0=0.55), "centroid within 0.5 px"),
                       (gaussian(y0=-0.55), "centroid within 0.5 px"),
                       (_two_peaks(), "maximum within 1 px"),
                       (np.ones((3, 4)) / 12, "odd sizes"),
                       (np.ones((1, 1, 1)), "2-D"),
                       ([["a"]], "real numbers"),
                       (np.array([[0.5, -0.1, 0.6]]), "non-negative"),
                       (np.array([[np.inf]]), "finite"),
                       (np.zeros((3, 3)), "positive maximum")]:
        with pytest.raises(SpecError) as err:
            check_kernel(bad, "kernel")
        assert err.value.field == "kernel" and words in err.value.allowed
        assert str(err.value).startswith(f"kernel = {err.value.value!r}: ")


def _two_peaks() -> np.ndarray:
    """Centroid at the centre, but the maximum 2 px away from it."""
    kernel = np.zeros((7, 7))
    kernel[3, 1], kernel[3, 5], kernel[3, 3] = 0.4, 0.35, 0.25
    return kernel / kernel.sum()


def test_read_psf_kernel_checks(tmp_path):
    good = gaussian()
    np.testing.assert_allclose(read_psf_kernel(_kernel_file(tmp_path, good)), good)

    # Tiny negatives are clipped; a sum within 1e-3 of 1 is renormalised, with a warning.
    nearly = good * (1 + 5e-4)
    nearly[0, 0] = -1e-9
    with pytest.warns(UserWarning, match="renormalised"):
        kernel = read_psf_kernel(_kernel_file(tmp_path, nearly, "nearly.fits"))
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
            read_psf_kernel(path)
        assert err.value.field == "psf.file" and str(path) in str(err.value)
        assert words in str(err.value)
        path.unlink()
