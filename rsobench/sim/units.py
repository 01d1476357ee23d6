"""Unit constants shared by the simulation modules.

Pure Python, no imports beyond :mod:`math`, so that any module (including those that
must not import astropy at import time) can use them.
"""

from __future__ import annotations

import math

__all__ = ["ARCSEC_PER_RAD", "FWHM_PER_SIGMA"]

ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0
"""Arcseconds per radian (206264.806...)."""

FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
"""FWHM of a Gaussian over its standard deviation, 2 sqrt(2 ln 2) = 2.3548..."""
