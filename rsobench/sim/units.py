"""Unit constants and conversions shared by the simulation modules.

Pure Python, no imports beyond :mod:`math` and :mod:`rsobench.errors`, so that any module
(including those that must not import astropy at import time) can use them.
"""

from __future__ import annotations

import math

from ..errors import check_number

__all__ = ["ARCSEC_PER_RAD", "FWHM_PER_SIGMA", "airmass"]

ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0
"""Arcseconds per radian (206264.806...)."""

FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
"""FWHM of a Gaussian over its standard deviation, 2 sqrt(2 ln 2) = 2.3548..."""


def airmass(elevation_deg: float) -> float:
    """Relative air mass at an apparent elevation, by Kasten & Young's formula (1989, Appl.
    Opt. 28, 4735): ``1 / (sin h + 0.50572 (h + 6.07995)^-1.6364)``, h in degrees; 1 at the
    zenith, ~2.0 at 30 degrees, ~5.6 at 10 degrees (sec z overstates it near the horizon)."""
    h = check_number("elevation_deg", elevation_deg, 0.0, 90.0, unit="degrees")
    return 1.0 / (math.sin(math.radians(h)) + 0.50572 * (h + 6.07995) ** -1.6364)
