"""Spec loading and validation: every error names the field, the value and what is allowed."""

from __future__ import annotations

import copy
import dataclasses

import pandas as pd
import pytest

from rsobench.errors import SpecError
from rsobench.dataset.spec import load_spec, spec_from_dict

from conftest import DATASETS, spec_dict


@pytest.mark.parametrize("name", ["iss-tiny", "iss-small", "iss-small-high", "sl16-small", "iss-paper",
                                  "iss-paper-random", "iss-ladder", "iss-ladder-low"])
def test_shipped_specs_load(name):
    spec = load_spec(DATASETS / f"{name}.toml")
    assert spec.name == name
    assert spec.resolution == (240, 135)
    assert len(spec.sha256()) == 64


def test_shipped_spec_sizes():
    assert load_spec(DATASETS / "iss-paper.toml").orientations.size == 13824
    assert load_spec(DATASETS / "iss-tiny.toml").orientations.size <= 32
    assert 300 <= load_spec(DATASETS / "iss-small.toml").orientations.size <= 1000


def test_hash_is_canonical_and_sensitive(tmp_path):
    data = spec_dict()
    a = spec_from_dict(data)
    reordered = dict(reversed(list(data.items())))
    assert spec_from_dict(reordered).sha256() == a.sha256()
    changed = copy.deepcopy(data)
    changed["render"]["samples"] = 17
    assert spec_from_dict(changed).sha256() != a.sha256()
    # splits and name change the dataset but not the renders
    split = copy.deepcopy(data)
    split["splits"]["method"] = "random"
    assert spec_from_dict(split).sha256() != a.sha256()
    assert spec_from_dict(split).render_sha256() == a.render_sha256()


def test_duplicates_policy_enters_the_hashes_only_when_not_the_default():
    """``render.duplicates`` came after spec schema 1: "each" (the default) leaves every
    earlier dataset's hashes as they were; "once" changes what is rendered."""
    data = spec_dict()
    each = spec_from_dict(data)
    assert "duplicates" not in each.resolved()["render"]
    data["render"]["duplicates"] = "each"
    assert spec_from_dict(data).sha256() == each.sha256()
    data["render"]["duplicates"] = "once"
    once = spec_from_dict(data)
    assert once.resolved()["render"]["duplicates"] == "once"
    assert once.sha256() != each.sha256() and once.render_sha256() != each.render_sha256()


def test_sampling_and_psf_model_enter_the_hashes_only_when_not_the_default():
    """Adaptive sampling (``render.adaptive_threshold`` above 0) and the exact long-exposure
    PSF (``stars.psf_model``) came after spec schema 1: their defaults leave every earlier
    dataset's hashes as they were. The sampling changes the renders; the PSF model changes the
    conditions, not the renders."""
    data = spec_dict()
    fixed = spec_from_dict(data)
    assert "adaptive_threshold" not in fixed.resolved()["render"]
    data["render"].update(adaptive_threshold=0.0, adaptive_min_samples=0)
    assert spec_from_dict(data).sha256() == fixed.sha256()
    data["render"].update(samples=256, adaptive_threshold=0.01, adaptive_min_samples=16)
    adaptive = spec_from_dict(data)
    assert adaptive.resolved()["render"]["adaptive_threshold"] == 0.01
    assert adaptive.render_sha256() != spec_from_dict({**spec_dict(), "render": {**spec_dict()["render"],
                                                                                 "samples": 256}}).render_sha256()
    conditions = spec_dict()
    name = next(iter(conditions["conditions"]))
    conditions["conditions"][name].setdefault("stars", {})["psf_model"] = "screens"
    assert spec_from_dict(conditions).sha256() == fixed.sha256()
    conditions["conditions"][name]["stars"]["psf_model"] = "long-exposure"
    exact = spec_from_dict(conditions)
    assert exact.sha256() != fixed.sha256() and exact.render_sha256() == fixed.render_sha256()


def test_ladder_versions_differ_only_where_they_say():
    """iss-ladder 1.1.0 is 1.0.0 with adaptive sampling: the same rotations, splits, conditions
    and seeds (so that every test image pairs with its twin), other renders; 1.2.0 is 1.1.0's
    renders with the exact long-exposure PSF (and, at 10 deg, a third night)."""
    for name in ("iss-ladder", "iss-ladder-low"):
        old, mid, new = (load_spec(DATASETS / f"{n}.toml") for n in (f"{name}-1.0.0", f"{name}-1.1.0", name))
        assert (old.version, mid.version, new.version) == ("1.0.0", "1.1.0", "1.2.0")
        a, b = mid.resolved(), old.resolved()
        for key in ("orientations", "splits", "conditions", "seed", "telescope", "observer", "orbit", "object"):
            assert a[key] == b[key], key
        assert old.render.adaptive_threshold == 0 < mid.render.adaptive_threshold
        assert {k: v for k, v in a["render"].items() if "samples" not in k and "adaptive" not in k} == \
            {k: v for k, v in b["render"].items() if "samples" not in k}
        assert mid.render_sha256() != old.render_sha256() and new.render_sha256() == mid.render_sha256()
        assert [c.name for c in new.conditions][:len(mid.conditions)] == [c.name for c in mid.conditions]
        for c in new.conditions:
            assert new.star_field(c).psf_model == "long-exposure"
        for c in mid.conditions:
            assert mid.star_field(c).psf_model == "screens"
            assert new.star_field(new.condition(c.name)) == \
                dataclasses.replace(mid.star_field(c), psf_model="long-exposure")
    assert [c.name for c in load_spec(DATASETS / "iss-ladder-low.toml").conditions] == \
        ["r0-105mm", "r0-50mm", "r0-33mm"]


def _error(mutate) -> SpecError:
    data = spec_dict()
    mutate(data)
    with pytest.raises(SpecError) as info:
        spec_from_dict(data)
    return info.value


def test_unknown_key_rejected():
    err = _error(lambda d: d["render"].update(smaples=8))
    assert err.field == "render.smaples"
    assert "unknown key" in str(err) and "samples" in str(err)
    err = _error(lambda d: d.update(colour="red"))
    assert err.field == "colour"


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["render"].update(samples=0), "render.samples"),
    (lambda d: d["render"].update(samples="many"), "render.samples"),
    (lambda d: d["render"].update(samples=True), "render.samples"),
    (lambda d: d.update(version="1.0"), "version"),
    (lambda d: d.update(name="ISS Tiny"), "name"),
    (lambda d: d["observer"].update(latitude_deg=95.0), "observer.latitude_deg"),
    (lambda d: d["orientations"].update(kind="spiral"), "orientations.kind"),
    (lambda d: d["orientations"].update(steps=[4, 4]), "orientations.steps"),
    (lambda d: d["splits"].update(train=0.9), "splits"),
    (lambda d: d["splits"].update(method="stratified"), "splits.method"),
    (lambda d: d["telescope"].update(sensor_px=[1920]), "telescope.sensor_px"),
    (lambda d: d["render"].update(resolution=[4000, 135]), "render.resolution"),
    (lambda d: d["render"].update(duplicates="twice"), "render.duplicates"),
    (lambda d: d["render"].update(adaptive_threshold=1.0), "render.adaptive_threshold"),
    (lambda d: d["render"].update(adaptive_threshold="low"), "render.adaptive_threshold"),
    (lambda d: d["render"].update(samples=64, adaptive_threshold=0.01, adaptive_min_samples=128),
     "render.adaptive_min_samples"),
    (lambda d: d["render"].update(adaptive_min_samples=8), "render.adaptive_min_samples"),
    (lambda d: d["orbit"].update(time="yesterday"), "orbit.time"),
    (lambda d: d.pop("seed"), "seed"),
])
def test_bad_values_name_the_field(mutate, field):
    err = _error(mutate)
    assert err.field == field
    assert field in str(err)


def test_bad_tle_checksum():
    def flip_checksum(d):
        line = d["orbit"]["tle"][1]
        d["orbit"]["tle"][1] = line[:-1] + str((int(line[-1]) + 1) % 10)
    err = _error(flip_checksum)
    assert err.field == "orbit.tle[1]"
    assert "checksum" in str(err)


def test_bad_tle_line():
    err = _error(lambda d: d["orbit"]["tle"].__setitem__(0, "1 25544U garbage"))
    assert err.field == "orbit.tle[0]"


def test_missing_model_file(tmp_path):
    err = _error(lambda d: d["object"].update(model="no/such/station.glb"))
    assert err.field == "object.model"
    assert "no such file" in str(err)
    (tmp_path / "station.fbx").write_text("x")
    err = _error(lambda d: d["object"].update(model=str(tmp_path / "station.fbx")))
    assert err.field == "object.model" and ".obj" in str(err)


def test_model_file_hash_in_spec(tmp_path):
    model = tmp_path / "plate.obj"
    model.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    data = spec_dict()
    data["object"]["model"] = "plate.obj"
    spec = spec_from_dict(data, base_dir=tmp_path)
    assert spec.model_path == model
    first = spec.sha256()
    model.write_text("v 0 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\n")
    assert spec_from_dict(data, base_dir=tmp_path).sha256() != first


def test_bad_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = \n")
    with pytest.raises(SpecError, match="valid TOML"):
        load_spec(path)


def test_iss_small_versions_share_renders_splits_and_the_nominal_condition():
    """1.1.0 adds conditions to 1.0.0's renders, splits and nominal degradation; the 1.0.0 spec
    kept beside it still has the hash of the dataset the committed tables were made on."""
    import json

    current, previous = load_spec(DATASETS / "iss-small.toml"), load_spec(DATASETS / "iss-small-1.0.0.toml")
    record = next((DATASETS.parent / "leaderboard" / "iss-small" / "records" / "iss-small-1.0.0").rglob("*.json"))
    assert previous.sha256() == json.loads(record.read_text())["dataset"]["spec_sha256"]
    assert (current.name, current.version, previous.version) == ("iss-small", "1.1.0", "1.0.0")
    assert current.render_sha256() == previous.render_sha256()
    assert (current.seed, current.splits) == (previous.seed, previous.splits)
    now, before = (spec.resolved()["conditions"]["nominal"] for spec in (current, previous))
    assert now.pop("psf_fwhm_arcsec") == 1.55 and now.pop("source")
    assert now == before
    names = [c.name for c in current.conditions]
    assert names == ["nominal", "good-seeing", "poor-seeing", "twilight", "faint"]
    nominal, twilight, faint = (current.condition(n) for n in ("nominal", "twilight", "faint"))
    assert twilight.sensor.sky_level == pytest.approx(10 * nominal.sensor.sky_level)
    assert twilight.stars.sky_e_per_px == 10 * nominal.stars.sky_e_per_px
    assert faint.sensor.signal_scale == 0.25 and faint.sensor.sky_level == pytest.approx(nominal.sensor.sky_level)
    assert faint.stars.exposure_s == 0.25 * nominal.stars.exposure_s
    assert all(c.source and c.psf_fwhm_arcsec for c in current.conditions)


def test_high_pass_shares_rotations_and_splits_at_its_own_geometry():
    """iss-small-high: iss-small's rotations and splits, at elevation >= 60 deg and about
    400-450 km, where the object is nearly twice as large."""
    from rsobench.dataset.generate import resolve_observation, sample_table

    small, high = load_spec(DATASETS / "iss-small.toml"), load_spec(DATASETS / "iss-small-high.toml")
    near = resolve_observation(high)
    assert near.elevation_deg >= 60 and 380e3 < near.range_m < 460e3 and near.sunlit
    assert near.sun_elevation_deg < -6
    assert small.render_sha256() != high.render_sha256()
    far = resolve_observation(small)
    assert 1.6 < far.range_m / near.range_m < 2.0
    a, b = sample_table(small, far), sample_table(high, near)
    a, b = a[a.condition == "nominal"], b[b.condition == "nominal"]
    columns = ["sample_id", "split", "rotation_group", "r00", "r11", "r22", "qw", "qx", "euler_z"]
    pd.testing.assert_frame_equal(a[columns].reset_index(drop=True), b[columns].reset_index(drop=True))


def test_rocket_body_spec_shares_rotations_splits_and_conditions():
    """sl16-small: iss-small's rotations, splits and conditions (the same ePSFs), its own
    object and orbit; the body spans a few pixels at its range."""
    from rsobench.dataset.generate import camera_model, resolve_observation, sample_table
    from rsobench.sim.models import SL16_LENGTH_M

    station, body = load_spec(DATASETS / "iss-small.toml"), load_spec(DATASETS / "sl16-small.toml")
    assert body.object.model == "sl16" and body.model_path is None
    assert [station.resolved_condition(c) for c in station.conditions] == \
        [body.resolved_condition(c) for c in body.conditions]
    seen = resolve_observation(body)
    assert seen.elevation_deg > 60 and 800e3 < seen.range_m < 1000e3 and seen.sunlit
    span_px = SL16_LENGTH_M / camera_model(body, seen)["metres_per_pixel_at_range"]
    assert 3.5 < span_px < 5.5
    a, b = sample_table(station, resolve_observation(station)), sample_table(body, seen)
    columns = ["sample_id", "condition", "split", "rotation_group", "r00", "r12", "qz"]
    pd.testing.assert_frame_equal(a[columns], b[columns])
