"""Geometry: where the object is, as seen by a ground observer, and where the sun is.

The chain (see DESIGN.md, "Geometry"):

1. ``sgp4`` propagates the two-line element set (TLE) and gives the object's position in
   TEME (km).
2. astropy turns TEME into the Earth-fixed ITRS (Earth rotation from the bundled IERS
   tables, polar motion included).
3. The observer's ITRS position (WGS84 geodetic latitude, longitude and height through
   :class:`astropy.coordinates.EarthLocation`) is subtracted, and the *topocentric* ITRS
   vector goes to AltAz (``ITRS(..., location=observer) -> AltAz``, pressure 0, so no
   refraction). Going from geocentric ITRS straight to AltAz would ignore the observer's
   offset from the geocentre (hundreds of metres of error and more at low elevation).
4. The sun (:func:`astropy.coordinates.get_sun`, apparent geocentric position) is taken
   to ITRS too; its topocentric AltAz gives the sun's elevation at the observer, and the
   vector *from the object* to the sun gives the light direction and the phase angle.

Conventions
-----------
- Times are UTC. A naive :class:`datetime` or an ISO 8601 string without an offset is
  read as UTC; an aware one is converted to UTC. Leap seconds: a time is a UTC calendar
  label (as in a TLE); grids of times step in UTC calendar seconds.
- Positions are geometric and instantaneous: no light-time correction (the ISS moves
  ~15-50 m during the 2-7 ms the light takes to reach the observer) and no refraction.
- Azimuth runs from north through east; elevation is geometric.
- ``sunlit``: the straight line from the object towards the centre of the sun clears the
  WGS84 ellipsoid. This is the cylindrical shadow model with the Earth's real (oblate)
  shape and the sun at its real distance; it ignores the penumbra (the sun's disc is
  0.27 deg in radius: at ISS height the object crosses the penumbra in ~8 s, and is
  counted sunlit for the half of it in which the sun's centre is visible) and the
  atmosphere's extinction and refraction near the limb.
- Camera frame (OpenCV: x right, y down, z along the line of sight), built in ITRS:

  * ``z`` = unit vector observer -> object;
  * ``x`` = normalize(cross(z, up)), with ``up`` the local geodetic zenith at the
    observer, so ``x`` is horizontal (looking north at the horizon, ``x`` points east);
  * ``y`` = cross(z, x): 'down' in the image, towards the horizon side of the line of
    sight.

  The frame is orthonormal and right-handed (x cross y = z). At the zenith (z parallel to
  up, where cross(z, up) vanishes) the local north takes the place of ``up``: x =
  normalize(cross(z, north)), y = cross(z, x). Looking straight up this puts north at
  the top of the image and west to the right (the limit of looking south ever higher).
  ``Observation.sun_direction_cam`` is the unit vector object -> sun in this frame; the
  object -> observer direction is ``-z``, so the phase angle is the angle between
  ``sun_direction_cam`` and (0, 0, -1).

IERS data: the module sets ``astropy.utils.iers.conf.auto_download = False`` at import,
so astropy never reaches for the network and uses the IERS tables bundled with
``astropy-iers-data``. Inside this module's computations astropy's age check of those
tables (``auto_max_age``) is turned off, so a bundled table that is more than 30 days old
still serves. For times outside the bundled table (before 1973 or after its last
prediction) astropy extrapolates UT1-UTC and uses mean polar motion; this module then
issues one :class:`GeometryAccuracyWarning` (positions can be off by up to a few hundred
metres) instead of astropy's and ERFA's many warnings.
"""

from __future__ import annotations

import contextlib
import math
import re
import warnings
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Sequence

import numpy as np
from astropy.utils import iers

iers.conf.auto_download = False

import astropy.units as u  # noqa: E402
from astropy.coordinates import (  # noqa: E402
    ITRS,
    TEME,
    AltAz,
    CartesianRepresentation,
    EarthLocation,
    get_sun,
)
from astropy.time import Time  # noqa: E402
from astropy.utils.exceptions import AstropyWarning  # noqa: E402
from erfa import ErfaWarning  # noqa: E402
from sgp4.api import SGP4_ERRORS, Satrec  # noqa: E402

from rsobench.errors import GeometryError, SpecError, check_number  # noqa: E402
from rsobench.sim.units import ARCSEC_PER_RAD  # noqa: E402

__all__ = [
    "Observer",
    "Observation",
    "GeometryAccuracyWarning",
    "parse_tle",
    "tle_epoch",
    "observe",
    "observe_many",
    "find_best_pass",
    "camera_basis",
    "pixel_scale_arcsec",
    "diffraction_fwhm_arcsec",
]

# WGS84, the ellipsoid EarthLocation.from_geodetic uses by default.
WGS84_A_KM = 6378.137
WGS84_F = 1.0 / 298.257223563
WGS84_B_KM = WGS84_A_KM * (1.0 - WGS84_F)

_UNIX_EPOCH_JD = 2440587.5
_US_PER_DAY = 86_400_000_000

# find_best_pass grids
_COARSE_STEP_S = 30.0
_FINE_STEP_S = 1.0
_FINEST_STEP_S = 0.01
_SUN_NODE_STEP_S = 600.0
_ELEVATION_MARGIN_DEG = 5.0   # coarse samples this far below the threshold are refined
_SUN_MARGIN_DEG = 2.0         # ... and this far above the dark-sky limit (sun: <0.13 deg/30 s)
_MAX_DAYS = 30.0


class GeometryAccuracyWarning(UserWarning):
    """Times outside the bundled IERS tables: Earth orientation is extrapolated."""


# ----------------------------------------------------------------------------- observer


@dataclass(frozen=True)
class Observer:
    """A ground observer on the WGS84 ellipsoid.

    Parameters
    ----------
    latitude_deg : float
        Geodetic latitude, degrees, north positive, in [-90, 90].
    longitude_deg : float
        Longitude, degrees, east positive, in [-180, 360].
    altitude_m : float
        Height above the WGS84 ellipsoid, metres, in [-1000, 50000].
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float

    def __post_init__(self) -> None:
        check_number("observer.latitude_deg", self.latitude_deg, -90.0, 90.0, unit="degrees")
        check_number("observer.longitude_deg", self.longitude_deg, -180.0, 360.0,
                     unit="degrees, east positive")
        check_number("observer.altitude_m", self.altitude_m, -1000.0, 50000.0,
                     unit="metres above the WGS84 ellipsoid")

    def location(self) -> EarthLocation:
        """The observer as an astropy :class:`EarthLocation` (WGS84)."""
        return EarthLocation.from_geodetic(
            lon=self.longitude_deg * u.deg, lat=self.latitude_deg * u.deg,
            height=self.altitude_m * u.m, ellipsoid="WGS84")

    def up_north_itrs(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit vectors of the local geodetic zenith and of north, in ITRS."""
        lat = math.radians(self.latitude_deg)
        lon = math.radians(self.longitude_deg)
        up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon),
                       math.sin(lat)])
        north = np.array([-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon),
                          math.cos(lat)])
        return up, north


# ----------------------------------------------------------------------------- TLE


def _tle_checksum(line: str) -> int:
    return sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in line[:68]) % 10


_FIELD_NUMBER = re.compile(r"^\s*[+-]?(\d+\.?\d*|\.\d+)\s*$")


def _number_field(field: str, line: str, first: int, last: int, name: str,
                  lo: float, hi: float, *, hi_open: bool = False) -> float:
    """Columns first..last (1-based, inclusive) of ``line`` as a number in [lo, hi]."""
    text = line[first - 1:last]
    where = f"columns {first}-{last} ({name})"
    if not _FIELD_NUMBER.match(text):
        raise SpecError(field, text, f"{where}: a number, got {text!r}")
    value = float(text)
    ok = lo <= value < hi if hi_open else lo <= value <= hi
    if not ok:
        bracket = ")" if hi_open else "]"
        raise SpecError(field, text, f"{where}: a number in [{lo:g}, {hi:g}{bracket}")
    return value


def parse_tle(line1: str, line2: str) -> Satrec:
    """Validate a two-line element set and parse it with ``sgp4``.

    Checks, in order, for each line: it is a string of 69 characters once trailing
    whitespace is stripped; it starts with ``'1 '`` (line 1) or ``'2 '`` (line 2); its
    last character is the modulo-10 checksum of the first 68 (digits count their value,
    ``'-'`` counts 1, everything else 0); the numeric fields that sgp4 reads are numbers
    in range. Then both lines must carry the same catalogue number (columns 3-7), and
    sgp4 must initialise the orbit (``sat.error == 0``).

    Raises
    ------
    SpecError
        Naming ``orbit.tle[0]`` (line 1) or ``orbit.tle[1]`` (line 2), the offending
        value, and what is allowed.
    """
    lines = []
    for index, (line, tag) in enumerate(((line1, "1"), (line2, "2"))):
        field = f"orbit.tle[{index}]"
        if not isinstance(line, str):
            raise SpecError(field, line, f"a string: TLE line {tag}")
        line = line.rstrip()
        if len(line) != 69:
            raise SpecError(field, line, f"69 characters (got {len(line)}) for TLE line {tag}")
        if not line.isascii():
            raise SpecError(field, line, "ASCII characters only")
        if not line.startswith(tag + " "):
            raise SpecError(field, line, f"TLE line {tag} starts with {tag + ' '!r}, "
                                         f"not {line[:2]!r}")
        check = line[68]
        if not check.isdigit():
            raise SpecError(field, line, f"a checksum digit in column 69, not {check!r}")
        total = _tle_checksum(line)
        if total != int(check):
            raise SpecError(field, line, f"checksum digit {check} but the line sums to "
                                         f"{total} (mod 10; digits count their value, "
                                         f"'-' counts 1)")
        lines.append(line)
    line1, line2 = lines

    # Numeric fields that sgp4 reads (1-based inclusive columns, as in the TLE format).
    _number_field("orbit.tle[0]", line1, 19, 20, "epoch year", 0, 99)
    _number_field("orbit.tle[0]", line1, 21, 32, "epoch day of year", 1, 367, hi_open=True)
    _number_field("orbit.tle[1]", line2, 9, 16, "inclination, deg", 0, 180)
    _number_field("orbit.tle[1]", line2, 18, 25, "right ascension of the ascending node, deg",
                  0, 360)
    ecc = line2[26:33]
    if not (re.fullmatch(r"[\d ]{7}", ecc) and ecc.strip()):
        raise SpecError("orbit.tle[1]", ecc, "columns 27-33 (eccentricity, decimal point "
                                             f"assumed): 7 digits, got {ecc!r}")
    _number_field("orbit.tle[1]", line2, 35, 42, "argument of perigee, deg", 0, 360)
    _number_field("orbit.tle[1]", line2, 44, 51, "mean anomaly, deg", 0, 360)
    _number_field("orbit.tle[1]", line2, 53, 63, "mean motion, rev/day", 0, 20, hi_open=True)

    cat1, cat2 = line1[2:7].strip(), line2[2:7].strip()
    if not cat1:
        raise SpecError("orbit.tle[0]", line1[2:7], "columns 3-7: a catalogue number")
    if cat1 != cat2:
        raise SpecError("orbit.tle[1]", cat2, f"the catalogue number of orbit.tle[0] "
                                              f"({cat1!r}) in columns 3-7")

    try:
        sat = Satrec.twoline2rv(line1, line2)
    except (ValueError, RuntimeError) as exc:  # pragma: no cover - fields checked above
        raise SpecError("orbit.tle[1]", line2, f"a TLE that sgp4 can read ({exc})") from exc
    if sat.error != 0:
        raise SpecError("orbit.tle[1]", line2,
                        f"elements that sgp4 can initialise (error {sat.error}: "
                        f"{SGP4_ERRORS.get(sat.error, 'unknown')})")
    return sat


def tle_epoch(sat: Satrec) -> datetime:
    """The TLE's epoch as a timezone-aware UTC :class:`datetime` (to the microsecond)."""
    whole_days = sat.jdsatepoch - _UNIX_EPOCH_JD  # exact: jdsatepoch ends in .5
    micro = round(whole_days) * _US_PER_DAY + round(sat.jdsatepochF * _US_PER_DAY)
    return datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(microseconds=micro)


# ----------------------------------------------------------------------------- times


def _as_utc_datetime(value: object, field: str) -> datetime:
    allowed = ("a UTC time: a datetime or an ISO 8601 string such as "
               "'2008-09-20T12:25:40Z' (no offset means UTC)")
    if isinstance(value, str):
        try:
            value = datetime.fromisoformat(value.strip())
        except ValueError:
            raise SpecError(field, value, allowed) from None
    if not isinstance(value, datetime):
        raise SpecError(field, value, allowed)
    if value.tzinfo is None:
        return value.replace(tzinfo=timezone.utc)
    return value.astimezone(timezone.utc)


def _to_datetime64(dt: datetime) -> np.datetime64:
    return np.datetime64(dt.astimezone(timezone.utc).replace(tzinfo=None), "us")


def _iso_z(t64: np.datetime64) -> str:
    """ISO 8601 UTC with 'Z': whole seconds, milliseconds or microseconds as needed."""
    micro = int(t64.astype("datetime64[us]").astype(np.int64) % 1_000_000)
    if micro == 0:
        unit = "s"
    elif micro % 1000 == 0:
        unit = "ms"
    else:
        unit = "us"
    return str(t64.astype(f"datetime64[{unit}]")) + "Z"


def _sgp4_jd(t64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Julian date split (whole, fraction) in the TLE's convention (86400 s a day)."""
    us = t64.astype("datetime64[us]").astype(np.int64)
    days, rem = np.divmod(us, _US_PER_DAY)
    return _UNIX_EPOCH_JD + days.astype(float), rem / _US_PER_DAY


# ----------------------------------------------------------------------------- IERS


_IERS_RANGE: tuple[float, float] | None = None


def _iers_mjd_range() -> tuple[float, float]:
    global _IERS_RANGE
    if _IERS_RANGE is None:
        with iers.conf.set_temp("auto_max_age", None):
            table = iers.earth_orientation_table.get()
            mjd = np.asarray(table["MJD"].to_value(u.d) if hasattr(table["MJD"], "unit")
                             else table["MJD"], dtype=float)
        _IERS_RANGE = (float(mjd[0]), float(mjd[-1]))
    return _IERS_RANGE


def _warn_outside_iers(t64: np.ndarray, stacklevel: int) -> None:
    """One GeometryAccuracyWarning if any of ``t64`` lies outside the IERS table."""
    lo, hi = _iers_mjd_range()
    us = t64.astype("datetime64[us]").astype(np.int64)
    mjd_lo = us.min() / _US_PER_DAY + 40587.0
    mjd_hi = us.max() / _US_PER_DAY + 40587.0
    if mjd_lo < lo or mjd_hi > hi:
        def day(m: float) -> str:
            return str(np.datetime64(int(round((m - 40587.0) * 86400)), "s").astype(
                "datetime64[D]"))
        warnings.warn(
            f"times {day(mjd_lo)} to {day(mjd_hi)} reach outside the bundled IERS "
            f"Earth-orientation table ({day(lo)} to {day(hi)}): UT1-UTC is extrapolated "
            "and polar motion set to its mean, so positions may be off by up to a few "
            "hundred metres; update astropy-iers-data for full accuracy",
            GeometryAccuracyWarning, stacklevel=stacklevel + 1)


@contextlib.contextmanager
def _earth_orientation():
    """Offline and quiet astropy: no downloads, no age check, no IERS/ERFA warnings.

    Callers check the time range first (:func:`_warn_outside_iers`).
    """
    with contextlib.ExitStack() as stack:
        stack.enter_context(iers.conf.set_temp("auto_download", False))
        stack.enter_context(iers.conf.set_temp("auto_max_age", None))
        stack.enter_context(iers.conf.set_temp("iers_degraded_accuracy", "ignore"))
        stack.enter_context(warnings.catch_warnings())
        warnings.filterwarnings("ignore", category=ErfaWarning, message=".*dubious year")
        warnings.filterwarnings("ignore", category=AstropyWarning,
                                message=".*(IERS|polar motion|leap-second).*")
        yield


# ----------------------------------------------------------------------------- core


@dataclass(frozen=True)
class Observation:
    """The object seen from the observer at one time.

    Attributes
    ----------
    time_utc : str
        ISO 8601 UTC with 'Z' (seconds, milliseconds or microseconds as needed).
    range_m : float
        Topocentric slant range observer -> object, metres.
    elevation_deg : float
        Topocentric geometric elevation (no refraction), degrees.
    azimuth_deg : float
        From north through east, degrees in [0, 360).
    sun_elevation_deg : float
        Geometric elevation of the sun's centre at the observer, degrees.
    sunlit : bool
        The object is outside the Earth's shadow (module docstring: the line to the
        sun's centre clears the WGS84 ellipsoid).
    phase_angle_deg : float
        Angle at the object between the directions to the sun and to the observer
        (0 = fully lit face towards the observer).
    sun_direction_cam : tuple of 3 floats
        Unit vector object -> sun in the OpenCV camera frame (module docstring: z along
        the line of sight, x horizontal to the right, y down towards the horizon side).
    """

    time_utc: str
    range_m: float
    elevation_deg: float
    azimuth_deg: float
    sun_elevation_deg: float
    sunlit: bool
    phase_angle_deg: float
    sun_direction_cam: tuple[float, float, float]

    def to_dict(self) -> dict:
        """Plain JSON-able dict (floats, a bool, a list of 3 floats)."""
        return {
            "time_utc": self.time_utc,
            "range_m": float(self.range_m),
            "elevation_deg": float(self.elevation_deg),
            "azimuth_deg": float(self.azimuth_deg),
            "sun_elevation_deg": float(self.sun_elevation_deg),
            "sunlit": bool(self.sunlit),
            "phase_angle_deg": float(self.phase_angle_deg),
            "sun_direction_cam": [float(c) for c in self.sun_direction_cam],
        }


def camera_basis(observer: Observer, line_of_sight_itrs: np.ndarray) -> np.ndarray:
    """Rows x, y, z of the OpenCV camera frame, in ITRS, for lines of sight (..., 3).

    z = unit(line of sight), x = unit(cross(z, up)), y = cross(z, x); at the zenith
    north replaces up (module docstring). Returns an array (..., 3, 3) whose rows are
    x, y, z, so ``basis @ v`` expresses an ITRS vector ``v`` in the camera frame.
    """
    los = np.asarray(line_of_sight_itrs, dtype=float)
    z = los / np.linalg.norm(los, axis=-1, keepdims=True)
    up, north = observer.up_north_itrs()
    x = np.cross(z, up)
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    at_zenith = norm[..., 0] < 1e-12
    if np.any(at_zenith):
        x = np.where(at_zenith[..., None], np.cross(z, north), x)
        norm = np.linalg.norm(x, axis=-1, keepdims=True)
    x = x / norm
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-2)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors along the last axis, robust near 0 and 180 deg."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1),
                                 np.sum(a * b, axis=-1)))


def _sun_itrs_km(t: Time) -> np.ndarray:
    """Apparent geocentric sun in ITRS, km, shape (N, 3)."""
    sun = get_sun(t).transform_to(ITRS(obstime=t))
    return sun.cartesian.xyz.to_value(u.km).T


def _sunlit(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Does the ray from p (km, ITRS) towards the sun at s clear the WGS84 ellipsoid?"""
    scale = np.array([1.0, 1.0, WGS84_A_KM / WGS84_B_KM])  # ellipsoid -> sphere of radius a
    ps = p * scale
    d = (s - p) * scale
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    along = np.sum(ps * d, axis=-1)
    perp2 = np.sum(ps * ps, axis=-1) - along ** 2
    return (along >= 0.0) | (perp2 > WGS84_A_KM ** 2)


def _evaluate(sat: Satrec, observer: Observer, t64: np.ndarray,
              sun_itrs_km: np.ndarray | None = None, *,
              check_range: bool = True) -> dict[str, np.ndarray]:
    """Vectorised geometry at UTC times ``t64`` (datetime64 array).

    ``sun_itrs_km`` may be given (e.g. interpolated); otherwise astropy computes it.
    Returns arrays; ``error`` holds the sgp4 error code (0 = fine) and rows with an error
    carry meaningless numbers. ``check_range=False``: the caller has already warned
    about times outside the IERS table.
    """
    t64 = np.atleast_1d(np.asarray(t64, dtype="datetime64[us]"))
    if check_range:
        _warn_outside_iers(t64, stacklevel=3)
    with _earth_orientation():
        t = Time(t64, scale="utc")
        jd, fr = _sgp4_jd(t64)
        err, r_teme, _v = sat.sgp4_array(jd, fr)
        err = np.asarray(err)
        bad = err != 0
        if np.any(bad):  # keep astropy away from NaNs; these rows are masked later
            r_teme = np.where(bad[:, None], np.array([WGS84_A_KM + 1000.0, 0.0, 0.0]), r_teme)
        teme = TEME(CartesianRepresentation(r_teme.T * u.km), obstime=t)
        p = teme.transform_to(ITRS(obstime=t)).cartesian.xyz.to_value(u.km).T

        loc = observer.location()
        o = loc.get_itrs(t).cartesian.xyz.to_value(u.km).T
        topo = p - o
        altaz_frame = AltAz(obstime=t, location=loc, pressure=0 * u.hPa)
        aa = ITRS(CartesianRepresentation(topo.T * u.km), obstime=t,
                  location=loc).transform_to(altaz_frame)

        s = _sun_itrs_km(t) if sun_itrs_km is None else np.asarray(sun_itrs_km, float)
        sun_aa = ITRS(CartesianRepresentation((s - o).T * u.km), obstime=t,
                      location=loc).transform_to(altaz_frame)

    to_sun = s - p
    to_sun /= np.linalg.norm(to_sun, axis=-1, keepdims=True)
    basis = camera_basis(observer, topo)
    sun_cam = np.einsum("nij,nj->ni", basis, to_sun)
    return {
        "t64": t64,
        "error": err,
        "range_m": aa.distance.to_value(u.m),
        "elevation_deg": aa.alt.to_value(u.deg),
        "azimuth_deg": aa.az.to_value(u.deg),
        "sun_elevation_deg": sun_aa.alt.to_value(u.deg),
        "sunlit": _sunlit(p, s),
        "phase_angle_deg": _angle_deg(to_sun, -topo),
        "sun_direction_cam": sun_cam,
    }


def _raise_sgp4_errors(sat: Satrec, geo: dict) -> None:
    bad = np.flatnonzero(geo["error"])
    if bad.size:
        code = int(geo["error"][bad[0]])
        raise GeometryError(
            f"sgp4 cannot propagate catalogue number {sat.satnum} to "
            f"{_iso_z(geo['t64'][bad[0]])} ({bad.size} of {geo['error'].size} times fail): "
            f"error {code}, {SGP4_ERRORS.get(code, 'unknown')}")


def _observation(geo: dict, i: int) -> Observation:
    return Observation(
        time_utc=_iso_z(geo["t64"][i]),
        range_m=float(geo["range_m"][i]),
        elevation_deg=float(geo["elevation_deg"][i]),
        azimuth_deg=float(geo["azimuth_deg"][i]),
        sun_elevation_deg=float(geo["sun_elevation_deg"][i]),
        sunlit=bool(geo["sunlit"][i]),
        phase_angle_deg=float(geo["phase_angle_deg"][i]),
        sun_direction_cam=tuple(float(c) for c in geo["sun_direction_cam"][i]),
    )


def observe(sat: Satrec, observer: Observer, time_utc: datetime | str) -> Observation:
    """The object as seen by ``observer`` at ``time_utc`` (see the module docstring).

    Raises
    ------
    SpecError
        ``orbit.time`` is not a datetime or ISO 8601 string.
    GeometryError
        sgp4 cannot propagate the TLE to that time (e.g. the orbit has decayed).
    """
    t64 = np.array([_to_datetime64(_as_utc_datetime(time_utc, "orbit.time"))])
    geo = _evaluate(sat, observer, t64)
    _raise_sgp4_errors(sat, geo)
    return _observation(geo, 0)


def observe_many(sat: Satrec, observer: Observer,
                 times_utc: Sequence[datetime | str] | np.ndarray) -> list[Observation]:
    """:func:`observe` for many times at once (vectorised; ~0.2 ms a time).

    ``times_utc`` is a sequence of datetimes / ISO strings, or a ``datetime64`` array
    (read as UTC). Gives exactly what :func:`observe` gives for each time.
    """
    if isinstance(times_utc, np.ndarray) and np.issubdtype(times_utc.dtype, np.datetime64):
        t64 = times_utc.astype("datetime64[us]").ravel()
    else:
        t64 = np.array([_to_datetime64(_as_utc_datetime(v, "orbit.time"))
                        for v in times_utc], dtype="datetime64[us]")
    if t64.size == 0:
        return []
    geo = _evaluate(sat, observer, t64)
    _raise_sgp4_errors(sat, geo)
    return [_observation(geo, i) for i in range(t64.size)]


# ----------------------------------------------------------------------------- passes


def _qualifies(geo: dict, min_el: float, max_sun: float) -> np.ndarray:
    return ((geo["error"] == 0) & (geo["elevation_deg"] > min_el) & geo["sunlit"]
            & (geo["sun_elevation_deg"] < max_sun))


class _SunInterpolator:
    """Sun in ITRS from astropy at 10-minute nodes, cubic spline in between.

    The ITRS sun turns 2.5 deg in 10 minutes; the spline's error is ~1e-7 rad (0.02"),
    while astropy's sun for every one of ~10^4 times would cost seconds.
    """

    def __init__(self, t0: np.datetime64, span_s: float):
        from scipy.interpolate import CubicSpline

        n = int(math.ceil(span_s / _SUN_NODE_STEP_S)) + 5
        self.t0 = t0
        node_s = (np.arange(n) - 2) * _SUN_NODE_STEP_S
        nodes = t0 + (node_s * 1e6).astype("timedelta64[us]")
        with _earth_orientation():
            sun = _sun_itrs_km(Time(nodes, scale="utc"))
        self.spline = CubicSpline(node_s, sun, axis=0)

    def __call__(self, t64: np.ndarray) -> np.ndarray:
        sec = (t64 - self.t0).astype("timedelta64[us]").astype(np.int64) / 1e6
        return self.spline(sec)


def find_best_pass(sat: Satrec, observer: Observer, start_utc: datetime | str | None = None,
                   days: float = 3.0, min_elevation_deg: float = 10.0,
                   max_sun_elevation_deg: float = -6.0) -> Observation:
    """The highest-elevation moment at which the object can be imaged.

    Searches ``days`` after ``start_utc`` (default: the TLE epoch) for the moment of
    greatest elevation at which the object is above ``min_elevation_deg``, sunlit, and
    the sun is below ``max_sun_elevation_deg`` at the observer (a dark sky).

    Method: a 30 s grid over the whole window (sgp4 and astropy vectorised, the sun
    splined from 10-minute nodes); every stretch of that grid within 5 deg of the
    elevation limit and 2 deg of the sun limit (with one sample either side) is redone at
    1 s, and the best qualifying second at 0.01 s around it. The result is
    :func:`observe` at that moment (to the millisecond), which meets all three
    constraints. Qualifying windows shorter than the refined stretches are not missed;
    passes that stay more than 5 deg below the limit on the 30 s grid are ignored.

    Raises
    ------
    SpecError
        For a bad ``start_utc`` / ``days`` / threshold (fields ``pass.*``).
    GeometryError
        No moment qualifies; the message gives the window, the observer, the
        thresholds and why (never above the limit, only in a bright sky, only in the
        Earth's shadow, or sgp4 failures).
    """
    start = tle_epoch(sat) if start_utc is None else _as_utc_datetime(start_utc,
                                                                       "pass.start_utc")
    check_number("pass.days", days, 1e-3, _MAX_DAYS, unit="days")
    check_number("pass.min_elevation_deg", min_elevation_deg, -90.0, 90.0, unit="degrees")
    check_number("pass.max_sun_elevation_deg", max_sun_elevation_deg, -90.0, 90.0,
                 unit="degrees")
    min_el, max_sun = float(min_elevation_deg), float(max_sun_elevation_deg)

    t0 = _to_datetime64(start)
    span_s = float(days) * 86400.0
    _warn_outside_iers(np.array([t0, t0 + np.timedelta64(int(span_s * 1e6), "us")]),
                       stacklevel=2)
    sun = _SunInterpolator(t0, span_s)

    def at(offsets_s: np.ndarray) -> dict:
        t64 = t0 + np.round(offsets_s * 1e6).astype("timedelta64[us]")
        return _evaluate(sat, observer, t64, sun(t64), check_range=False)

    # 1. coarse grid over the whole window
    coarse_s = np.arange(0.0, span_s, _COARSE_STEP_S)
    coarse_s = np.append(coarse_s, span_s)
    coarse = at(coarse_s)
    ok = coarse["error"] == 0
    near = (ok & (coarse["elevation_deg"] > min_el - _ELEVATION_MARGIN_DEG)
            & (coarse["sun_elevation_deg"] < max_sun + _SUN_MARGIN_DEG))

    # 2. fine grid over the stretches that could hold a qualifying moment
    best_geo, best_i = None, -1
    if np.any(near):
        grow = near.copy()
        grow[1:] |= near[:-1]
        grow[:-1] |= near[1:]
        idx = np.flatnonzero(grow)
        breaks = np.flatnonzero(np.diff(idx) > 1)
        starts = idx[np.r_[0, breaks + 1]]
        ends = idx[np.r_[breaks, idx.size - 1]]
        fine_s = np.concatenate([
            np.arange(coarse_s[a], coarse_s[b] + 0.5 * _FINE_STEP_S, _FINE_STEP_S)
            for a, b in zip(starts, ends)])
        fine_s = fine_s[fine_s <= span_s]
        fine = at(fine_s)
        q = _qualifies(fine, min_el, max_sun)
        if np.any(q):
            i = np.flatnonzero(q)[np.argmax(fine["elevation_deg"][q])]
            # 3. finest grid around the best second
            finest_s = fine_s[i] + np.arange(-100, 101) * _FINEST_STEP_S
            finest_s = finest_s[(finest_s >= 0.0) & (finest_s <= span_s)]
            finest = at(finest_s)
            qq = _qualifies(finest, min_el, max_sun)
            order = np.flatnonzero(qq)[np.argsort(-finest["elevation_deg"][qq])]
            # 4. the answer is observe() itself at a millisecond time: take the best
            #    candidate that still qualifies there (the fine second always does
            #    unless it sits within microseconds of a boundary).
            candidates = [finest["t64"][j] for j in order[:3]] + [fine["t64"][i]]
            for t64 in candidates:
                t_ms = t64.astype("datetime64[ms]")
                geo = _evaluate(sat, observer, np.array([t_ms]), check_range=False)
                if _qualifies(geo, min_el, max_sun)[0]:
                    best_geo, best_i = geo, 0
                    break
    if best_geo is not None:
        return _observation(best_geo, best_i)

    raise GeometryError(_no_pass_message(sat, observer, t0, span_s, coarse, min_el,
                                         max_sun))


def _no_pass_message(sat: Satrec, observer: Observer, t0: np.datetime64, span_s: float,
                     coarse: dict, min_el: float, max_sun: float) -> str:
    end = t0 + np.timedelta64(int(round(span_s * 1e6)), "us")
    ok = coarse["error"] == 0
    el = coarse["elevation_deg"]
    up = ok & (el > min_el)
    dark = up & (coarse["sun_elevation_deg"] < max_sun)
    lit = dark & coarse["sunlit"]
    n = el.size
    head = (f"no moment qualifies for catalogue number {sat.satnum} from "
            f"{_iso_z(t0.astype('datetime64[s]'))} to {_iso_z(end.astype('datetime64[s]'))} "
            f"({span_s / 86400.0:g} days, sampled every {_COARSE_STEP_S:g} s and refined "
            f"at {_FINE_STEP_S:g} s near passes) for the observer at latitude "
            f"{observer.latitude_deg:g} deg, longitude {observer.longitude_deg:g} deg, "
            f"altitude {observer.altitude_m:g} m, with elevation > {min_el:g} deg, sunlit, "
            f"and sun elevation < {max_sun:g} deg")
    if not np.any(ok):
        code = int(coarse["error"][0])
        why = f"sgp4 fails throughout (error {code}: {SGP4_ERRORS.get(code, 'unknown')})"
    elif not np.any(up):
        why = (f"the object is never above {min_el:g} deg (highest "
               f"{np.max(el[ok]):.1f} deg)")
    elif not np.any(dark):
        why = (f"the object is above {min_el:g} deg for about "
               f"{up.sum() * _COARSE_STEP_S / 60:.0f} min, but never while the sun is "
               f"below {max_sun:g} deg (lowest sun then "
               f"{np.min(coarse['sun_elevation_deg'][up]):.1f} deg)")
    elif not np.any(lit):
        why = (f"the object is above {min_el:g} deg in a dark sky for about "
               f"{dark.sum() * _COARSE_STEP_S / 60:.0f} min, but always in the Earth's "
               "shadow then (never sunlit in a dark sky)")
    else:  # pragma: no cover - the fine grid covers every qualifying coarse sample
        why = "only at isolated samples that failed refinement"
    if np.any(~ok):
        why += f"; sgp4 failed at {np.count_nonzero(~ok)} of {n} samples"
    return f"{head}: {why}"


# ----------------------------------------------------------------------------- optics


def pixel_scale_arcsec(pixel_pitch_um: float, focal_length_m: float) -> float:
    """Angular size of one pixel, arcsec: pitch / focal length (small angle).

    E.g. 2.9 um pixels binned 8x (23.2 um) at f = 8 m give ~0.598"/px.
    """
    check_number("camera.pixel_pitch_um", pixel_pitch_um, 1e-6, 1e6, unit="micrometres")
    check_number("camera.focal_length_m", focal_length_m, 1e-6, 1e6, unit="metres")
    return float(pixel_pitch_um) * 1e-6 / float(focal_length_m) * ARCSEC_PER_RAD


def diffraction_fwhm_arcsec(aperture_m: float, wavelength_m: float = 550e-9) -> float:
    """FWHM of an unobstructed circular aperture's Airy core, 1.03 lambda / D, arcsec.

    Informational: from the ground the seeing (r0 of a few cm) dominates.
    """
    check_number("camera.aperture_m", aperture_m, 1e-6, 1e3, unit="metres")
    check_number("camera.wavelength_m", wavelength_m, 1e-9, 1e-3, unit="metres")
    return 1.03 * float(wavelength_m) / float(aperture_m) * ARCSEC_PER_RAD
