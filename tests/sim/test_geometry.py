"""Tests of rsobench.sim.geometry against independent computations.

Reference system: the ISS TLE of Wikipedia's TLE article and an observer in Bristol.
The independent checks compute the observer's position on the WGS84 ellipsoid and the
ECEF -> ENU rotation here with plain numpy, and take only the object's and the sun's
Earth-fixed (ITRS) positions from astropy.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import warnings
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from rsobench.errors import GeometryError, SpecError
from rsobench.sim.geometry import (
    GeometryAccuracyWarning,
    Observation,
    Observer,
    camera_basis,
    diffraction_fwhm_arcsec,
    find_best_pass,
    observe,
    observe_many,
    parse_tle,
    pixel_scale_arcsec,
    tle_epoch,
)

import astropy.units as u  # noqa: E402  (rsobench.sim.geometry has set IERS offline)
from astropy.coordinates import (  # noqa: E402
    ITRS,
    TEME,
    AltAz,
    CartesianRepresentation,
    EarthLocation,
    get_body,
)
from astropy.time import Time  # noqa: E402
from astropy.utils import iers  # noqa: E402

L1 = "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927"
L2 = "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537"
BRISTOL = Observer(latitude_deg=51.50, longitude_deg=-2.55, altitude_m=60.0)
REPO = Path(__file__).resolve().parents[1]


def with_checksum(line: str) -> str:
    """Recompute column 69 of a TLE line (independent of rsobench)."""
    total = 0
    for c in line[:68]:
        if c.isdigit():
            total += int(c)
        elif c == "-":
            total += 1
    return line[:68] + str(total % 10)


@pytest.fixture(scope="module")
def sat():
    return parse_tle(L1, L2)


@pytest.fixture(scope="module")
def best(sat):
    return find_best_pass(sat, BRISTOL)


# ------------------------------------------------------------------ independent geometry


def wgs84_ecef_m(lat_deg: float, lon_deg: float, h_m: float) -> np.ndarray:
    a = 6378137.0
    f = 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = a / math.sqrt(1.0 - e2 * math.sin(lat) ** 2)
    return np.array([(n + h_m) * math.cos(lat) * math.cos(lon),
                     (n + h_m) * math.cos(lat) * math.sin(lon),
                     (n * (1.0 - e2) + h_m) * math.sin(lat)])


def ecef_to_enu_matrix(lat_deg: float, lon_deg: float) -> np.ndarray:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, sp, cp = math.sin(lon), math.cos(lon), math.sin(lat), math.cos(lat)
    return np.array([[-sl, cl, 0.0],
                     [-sp * cl, -sp * sl, cp],
                     [cp * cl, cp * sl, sp]])


def parse_iso(text: str) -> datetime:
    assert text.endswith("Z")
    return datetime.fromisoformat(text[:-1]).replace(tzinfo=timezone.utc)


def object_and_sun_itrs_m(sat, times: list[datetime]) -> tuple[np.ndarray, np.ndarray]:
    """ITRS positions (m) of the object (sgp4 + astropy TEME->ITRS) and of the sun
    (astropy get_body, not the get_sun that rsobench uses)."""
    jd = np.array([t.timestamp() / 86400.0 + 2440587.5 for t in times])
    whole = np.floor(jd - 0.5) + 0.5
    err, r, _ = sat.sgp4_array(whole, jd - whole)
    assert not np.any(err)
    t = Time([x.replace(tzinfo=None) for x in times], scale="utc")
    p = TEME(CartesianRepresentation(r.T * u.km), obstime=t).transform_to(ITRS(obstime=t))
    s = get_body("sun", t).transform_to(ITRS(obstime=t))
    return p.cartesian.xyz.to_value(u.m).T, s.cartesian.xyz.to_value(u.m).T


def independent_topocentric(observer: Observer, p_m: np.ndarray):
    o = wgs84_ecef_m(observer.latitude_deg, observer.longitude_deg, observer.altitude_m)
    enu = (ecef_to_enu_matrix(observer.latitude_deg, observer.longitude_deg) @ (p_m - o).T).T
    rng = np.linalg.norm(enu, axis=1)
    el = np.degrees(np.arcsin(enu[:, 2] / rng))
    az = np.degrees(np.arctan2(enu[:, 0], enu[:, 1])) % 360.0
    return rng, el, az, o


def angle_deg(a, b) -> np.ndarray:
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1),
                                 np.sum(a * b, axis=1)))


# ------------------------------------------------------------------ TLE


def test_parse_tle_accepts_reference_and_trailing_whitespace():
    sat = parse_tle(L1 + "  \r\n", L2 + " ")
    assert sat.satnum == 25544
    assert tle_epoch(sat) == datetime(2008, 9, 20, 12, 25, 40, 104192, tzinfo=timezone.utc)
    assert with_checksum(L1) == L1 and with_checksum(L2) == L2


def _spec_error(line1, line2) -> SpecError:
    with pytest.raises(SpecError) as info:
        parse_tle(line1, line2)
    return info.value


def test_parse_tle_rejects_changed_checksum():
    e = _spec_error(L1[:68] + "8", L2)
    assert e.field == "orbit.tle[0]"
    assert "orbit.tle[0]" in str(e) and L1[:68] + "8" in str(e)
    assert "checksum digit 8 but the line sums to 7" in str(e)
    e = _spec_error(L1, L2[:68] + "0")
    assert e.field == "orbit.tle[1]" and "sums to 7" in str(e) and L2[:60] in str(e)


def test_parse_tle_rejects_wrong_length():
    e = _spec_error(L1, L2[:-1])
    assert e.field == "orbit.tle[1]" and "69 characters (got 68)" in str(e)
    assert L2[:-1] in str(e)
    e = _spec_error(L1 + "5", L2)
    assert e.field == "orbit.tle[0]" and "got 70" in str(e)


def test_parse_tle_rejects_wrong_line_number():
    bad = with_checksum("3" + L1[1:])
    e = _spec_error(bad, L2)
    assert e.field == "orbit.tle[0]" and bad in str(e) and "'1 '" in str(e)
    e = _spec_error(L1, L1)
    assert e.field == "orbit.tle[1]" and "'2 '" in str(e)


def test_parse_tle_rejects_mismatched_catalogue_numbers():
    bad = with_checksum(L2[:2] + "25545" + L2[7:])
    e = _spec_error(L1, bad)
    assert e.field == "orbit.tle[1]" and e.value == "25545"
    assert "'25545'" in str(e) and "'25544'" in str(e)


def test_parse_tle_rejects_bad_fields_and_uninitialisable_elements():
    e = _spec_error(with_checksum(L1[:20] + "400.00000000" + L1[32:]), L2)
    assert e.field == "orbit.tle[0]" and "epoch day of year" in str(e)
    e = _spec_error(L1, with_checksum(L2[:8] + "191.6416" + L2[16:]))
    assert e.field == "orbit.tle[1]" and "inclination" in str(e)
    e = _spec_error(L1, with_checksum(L2[:52] + "00.00000000" + L2[63:]))
    assert e.field == "orbit.tle[1]" and "error 2" in str(e)


# ------------------------------------------------------------------ observe


def test_observe_matches_independent_topocentric_computation(sat, best):
    t_best = parse_iso(best.time_utc)
    times = [t_best + timedelta(seconds=s) for s in (-240, -90, 0, 60, 200)]
    times += [tle_epoch(sat) + timedelta(hours=h) for h in (0.0, 5.3, 17.9)]
    obs = [observe(sat, BRISTOL, t) for t in times]
    p, s = object_and_sun_itrs_m(sat, times)
    rng, el, az, o = independent_topocentric(BRISTOL, p)
    for i, ob in enumerate(obs):
        assert parse_iso(ob.time_utc) == times[i]
        assert abs(ob.range_m - rng[i]) < 1.0
        assert abs(ob.elevation_deg - el[i]) < 1e-3
        assert abs((ob.azimuth_deg - az[i] + 180.0) % 360.0 - 180.0) < 1e-3
        # the range is at least the object's geocentric distance minus the observer's
        assert ob.range_m >= np.linalg.norm(p[i]) - np.linalg.norm(o) - 1.0
        # phase angle from the independent positions (sun: get_body, not get_sun)
        assert abs(ob.phase_angle_deg - angle_deg(s[i] - p[i], o - p[i])[0]) < 1e-3
    # the geocentre -> AltAz shortcut would be wrong by far more than our tolerance
    assert any(abs(ob.elevation_deg) < 60 for ob in obs)


def test_sun_elevation_matches_astropy_altaz(sat, best):
    t_best = parse_iso(best.time_utc)
    times = [t_best, tle_epoch(sat), tle_epoch(sat) + timedelta(hours=7)]
    loc = EarthLocation.from_geodetic(BRISTOL.longitude_deg * u.deg,
                                      BRISTOL.latitude_deg * u.deg, BRISTOL.altitude_m * u.m)
    t = Time([x.replace(tzinfo=None) for x in times], scale="utc")
    alt = get_body("sun", t).transform_to(AltAz(obstime=t, location=loc)).alt.deg
    for i, x in enumerate(times):
        assert abs(observe(sat, BRISTOL, x).sun_elevation_deg - alt[i]) < 0.01


def test_iss_overhead_range_is_its_height(sat):
    t = tle_epoch(sat) + timedelta(hours=2)
    p, _ = object_and_sun_itrs_m(sat, [t])
    sub = EarthLocation.from_geocentric(*p[0], unit=u.m).to_geodetic("WGS84")
    under = Observer(float(sub.lat.deg), float(sub.lon.deg), 0.0)
    ob = observe(sat, under, t)
    assert ob.elevation_deg > 89.999
    assert abs(ob.range_m - sub.height.to_value(u.m)) < 1.0
    assert 300e3 < ob.range_m < 450e3  # the ISS in 2008 flew at ~350 km


def test_camera_frame_is_orthonormal_right_handed_and_phase_consistent(sat, best):
    t_best = parse_iso(best.time_utc)
    times = [t_best + timedelta(seconds=s) for s in (-200, -50, 0, 120)]
    p, s = object_and_sun_itrs_m(sat, times)
    o = wgs84_ecef_m(BRISTOL.latitude_deg, BRISTOL.longitude_deg, BRISTOL.altitude_m)
    up = ecef_to_enu_matrix(BRISTOL.latitude_deg, BRISTOL.longitude_deg)[2]
    for i, t in enumerate(times):
        ob = observe(sat, BRISTOL, t)
        basis = camera_basis(BRISTOL, p[i] - o)
        assert np.allclose(basis @ basis.T, np.eye(3), atol=1e-12)
        assert np.allclose(np.cross(basis[0], basis[1]), basis[2], atol=1e-12)
        # independent construction of the frame from the brief
        z = (p[i] - o) / np.linalg.norm(p[i] - o)
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        assert np.allclose(basis, [x, y, z], atol=1e-9)
        assert abs(x @ up) < 1e-12 and y @ up < 0  # x horizontal, y towards the ground
        cam = np.array(ob.sun_direction_cam)
        assert abs(np.linalg.norm(cam) - 1.0) < 1e-12
        to_sun = (s[i] - p[i]) / np.linalg.norm(s[i] - p[i])
        assert np.allclose(cam, [x @ to_sun, y @ to_sun, z @ to_sun], atol=1e-6)
        assert abs(angle_deg(cam, [0.0, 0.0, -1.0])[0] - ob.phase_angle_deg) < 1e-6


def test_camera_frame_at_horizon_north_and_zenith():
    east, north, up = ecef_to_enu_matrix(BRISTOL.latitude_deg, BRISTOL.longitude_deg)
    b = camera_basis(BRISTOL, north)
    assert np.allclose(b, [east, -up, north], atol=1e-12)
    b = camera_basis(BRISTOL, up)  # documented fallback: north plays the role of up
    assert np.allclose(b, [-east, -north, up], atol=1e-12)
    assert np.allclose(np.cross(b[0], b[1]), b[2])


def test_observation_to_dict_is_json(sat):
    ob = observe(sat, BRISTOL, "2008-09-20T13:00:00Z")
    d = json.loads(json.dumps(ob.to_dict()))
    assert d["time_utc"] == "2008-09-20T13:00:00Z"
    assert set(d) == {"time_utc", "range_m", "elevation_deg", "azimuth_deg",
                      "sun_elevation_deg", "sunlit", "phase_angle_deg", "sun_direction_cam"}
    assert isinstance(d["sunlit"], bool) and len(d["sun_direction_cam"]) == 3
    assert Observation(**{**d, "sun_direction_cam": tuple(d["sun_direction_cam"])}) == ob


def test_time_and_observer_validation(sat):
    with pytest.raises(SpecError) as info:
        observe(sat, BRISTOL, "20th of September")
    assert info.value.field == "orbit.time" and "20th of September" in str(info.value)
    # offsets are honoured; naive means UTC
    a = observe(sat, BRISTOL, "2008-09-20T14:00:00+01:00")
    b = observe(sat, BRISTOL, datetime(2008, 9, 20, 13, 0, 0))
    assert a == b
    for kwargs, field in (({"latitude_deg": 91.0}, "observer.latitude_deg"),
                          ({"longitude_deg": float("nan")}, "observer.longitude_deg"),
                          ({"altitude_m": "60"}, "observer.altitude_m")):
        args = {"latitude_deg": 51.5, "longitude_deg": -2.55, "altitude_m": 60.0, **kwargs}
        with pytest.raises(SpecError) as info:
            Observer(**args)
        assert info.value.field == field and field in str(info.value)


def test_propagation_failure_is_a_geometry_error(sat):
    with pytest.raises(GeometryError, match="decayed"):
        observe(sat, BRISTOL, "1975-06-01T00:00:00Z")


# ------------------------------------------------------------------ passes


def test_best_pass_meets_constraints_and_beats_a_brute_force_scan(sat, best):
    again = observe(sat, BRISTOL, best.time_utc)
    assert again == best
    assert best.elevation_deg > 10.0 and best.sunlit and best.sun_elevation_deg < -6.0
    epoch = tle_epoch(sat)
    t_best = parse_iso(best.time_utc)
    assert epoch <= t_best <= epoch + timedelta(days=3)

    # brute force: every 20 s over the window (independent of the search's grids)
    t0 = np.datetime64(epoch.replace(tzinfo=None), "us")
    grid = t0 + np.arange(0, 3 * 86400 + 1, 20).astype("timedelta64[s]")
    obs = observe_many(sat, BRISTOL, grid)
    el = np.array([o.elevation_deg for o in obs])
    ok = np.array([o.elevation_deg > 10.0 and o.sunlit and o.sun_elevation_deg < -6.0
                   for o in obs])
    assert ok.any()
    assert best.elevation_deg >= el[ok].max() - 1e-9
    # and it is the top of its pass, not far from the best grid moment
    assert best.elevation_deg - el[ok].max() < 1.0

    # shadow: agree with a spherical cylindrical shadow wherever radii 6356.75 km (inner)
    # and 6378.137 km (outer) give the same answer
    some = slice(None, None, 9)
    times = [parse_iso(o.time_utc) for o in obs[some]]
    p, s = object_and_sun_itrs_m(sat, times)
    shat = s / np.linalg.norm(s, axis=1, keepdims=True)
    along = np.sum(p * shat, axis=1)
    perp = np.linalg.norm(p - along[:, None] * shat, axis=1)
    lit_inner = (along > 0) | (perp > 6356.75e3)
    lit_outer = (along > 0) | (perp > 6378.137e3)
    sure = lit_inner == lit_outer
    ours = np.array([o.sunlit for o in obs[some]])
    assert sure.sum() > 0.95 * sure.size and 0.2 < ours.mean() < 0.9
    assert np.array_equal(ours[sure], lit_inner[sure])


def test_best_pass_from_a_start_time_and_short_window(sat, best):
    t_best = parse_iso(best.time_utc)
    again = find_best_pass(sat, BRISTOL, start_utc=t_best - timedelta(minutes=20), days=0.03)
    assert abs(again.elevation_deg - best.elevation_deg) < 1e-3
    assert abs((parse_iso(again.time_utc) - t_best).total_seconds()) < 0.1


def test_no_pass_from_the_pole_raises_geometry_error(sat):
    with pytest.raises(GeometryError) as info:
        find_best_pass(sat, Observer(89.0, 0.0, 0.0))
    msg = str(info.value)
    assert "never above 10 deg" in msg and "latitude 89 deg" in msg
    assert "2008-09-20T12:25:40Z" in msg and "2008-09-23T12:25:40Z" in msg
    assert "sun elevation < -6 deg" in msg


def test_no_pass_in_a_very_dark_sky_says_never_sunlit(sat):
    with pytest.raises(GeometryError, match="never sunlit in a dark sky"):
        find_best_pass(sat, BRISTOL, max_sun_elevation_deg=-30.0)


def test_find_best_pass_validates_arguments(sat):
    with pytest.raises(SpecError) as info:
        find_best_pass(sat, BRISTOL, days=0.0)
    assert info.value.field == "pass.days"
    with pytest.raises(SpecError) as info:
        find_best_pass(sat, BRISTOL, start_utc="soon")
    assert info.value.field == "pass.start_utc"


# ------------------------------------------------------------------ IERS / offline


def test_times_outside_the_iers_table_warn_once_and_work(sat):
    later = parse_tle(with_checksum(L1[:18] + "31" + L1[20:]), L2)  # epoch in 2031
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ob = observe(later, BRISTOL, tle_epoch(later))
    assert [w.category for w in caught] == [GeometryAccuracyWarning]
    assert "IERS" in str(caught[0].message)
    assert math.isfinite(ob.range_m)


def test_stale_bundled_table_does_not_fail_inside_it():
    # a TLE epoch after the bundled table's first prediction; with an age limit that
    # the table exceeds astropy alone would raise, rsobench must not (and not warn)
    recent = parse_tle(with_checksum(L1[:18] + "27" + L1[20:]), L2)
    with iers.conf.set_temp("auto_max_age", 10.0), warnings.catch_warnings():
        warnings.simplefilter("error")
        ob = observe(recent, BRISTOL, tle_epoch(recent))
    assert math.isfinite(ob.elevation_deg)


def test_no_download_and_no_warning_in_a_fresh_process():
    script = textwrap.dedent("""
        import socket, warnings
        warnings.simplefilter("error")
        def refuse(*args, **kwargs):
            raise RuntimeError("network access attempted")
        socket.socket.connect = refuse
        socket.create_connection = refuse
        import astropy.utils.data
        astropy.utils.data.conf.allow_internet = False
        import urllib.request
        urllib.request.urlopen = refuse
        from rsobench.sim.geometry import Observer, find_best_pass, observe, parse_tle
        sat = parse_tle(%r, %r)
        bristol = Observer(51.50, -2.55, 60.0)
        observe(sat, bristol, "2008-09-21T20:00:00Z")
        best = find_best_pass(sat, bristol)
        print("OK", best.time_utc)
    """ % (L1, L2))
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("OK ") and out.stderr == ""


# ------------------------------------------------------------------ optics


def test_pixel_scale_and_diffraction():
    assert pixel_scale_arcsec(23.2, 8.0) == pytest.approx(0.598, abs=5e-4)
    assert pixel_scale_arcsec(2.9 * 8, 8.0) == pytest.approx(23.2e-6 / 8.0 * 206264.806)
    assert diffraction_fwhm_arcsec(0.5) == pytest.approx(1.03 * 550e-9 / 0.5 * 206264.806)
    with pytest.raises(SpecError):
        pixel_scale_arcsec(-1.0, 8.0)


def test_airmass_follows_kasten_and_young():
    import math

    from rsobench.sim.units import airmass

    for elevation in (90.0, 60.0, 45.0):          # far from the horizon: the plane-parallel sec z
        assert airmass(elevation) == pytest.approx(1 / math.sin(math.radians(elevation)), rel=3e-3)
    assert airmass(10.0) == pytest.approx(5.6, abs=0.02)       # Kasten & Young (1989): 5.60 at 10 deg,
    assert airmass(10.0) < 1 / math.sin(math.radians(10.0))     # below sec z (5.76) near the horizon
    with pytest.raises(SpecError, match="elevation_deg"):
        airmass(-1.0)
