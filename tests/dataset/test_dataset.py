"""End to end: the tiny spec rendered for real, its index, manifest, resume and verify."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

import rsobench
from rsobench.dataset.datasheet import DATASHEET_FILE
from rsobench.dataset.generate import generate
from rsobench.dataset.layout import ROTATION_COLUMNS, load_index, load_manifest
from rsobench.errors import DatasetError, GeometryError
from rsobench.dataset.exr import read_exr
from rsobench.dataset.spec import spec_from_dict
from rsobench.dataset.verify import verify

from conftest import DATASETS, REPO, spec_dict

REQUIRED_COLUMNS = ["sample_id", "split", "rotation_group", "euler_x", "euler_y", "euler_z", *ROTATION_COLUMNS,
                    "qw", "qx", "qy", "qz", "range_m", "clean_path", "clean_sha256"]


def test_index_columns_and_counts(tiny_dataset, tiny_spec):
    everything = load_index(tiny_dataset)
    assert isinstance(everything, pd.DataFrame)
    assert len(everything) == 32 * 2          # one row per sample and condition
    index = load_index(tiny_dataset, "nominal")
    assert set(REQUIRED_COLUMNS) <= set(index.columns)
    assert len(index) == tiny_spec.orientations.size == 32
    manifest = load_manifest(tiny_dataset)
    assert manifest["counts"]["total"] == 32
    assert sum(manifest["counts"][k] for k in ("train", "val", "test")) == 32
    assert manifest["spec_sha256"] == tiny_spec.sha256()


@pytest.fixture(scope="module")
def rocket_body_dataset(tmp_path_factory):
    """iss-tiny's spec with the SL-16 rocket body, a 2 x 2 x 2 grid and one condition."""
    from rsobench.dataset.generate import generate
    from rsobench.dataset.spec import spec_from_dict

    data = spec_dict()
    data.update(name="sl16-tiny", object={"model": "sl16"})
    data["orientations"]["steps"] = [2, 2, 2]
    data["conditions"] = {"nominal": data["conditions"]["nominal"]}
    return generate(spec_from_dict(data), out=tmp_path_factory.mktemp("sl16"), progress=False).folder


def test_labels_against_independent_computation(tiny_dataset):
    _check_grid_labels(tiny_dataset, (4, 4, 2))


def test_rocket_body_labels_round_trip_as_the_station_s(rocket_body_dataset):
    _check_grid_labels(rocket_body_dataset, (2, 2, 2))
    manifest = load_manifest(rocket_body_dataset)
    assert manifest["model"]["model"] == "sl16" and "raceway" in manifest["model"]["body_frame"]
    assert manifest["model"]["bbox_size_m"][0] == pytest.approx(11.0)


def _check_grid_labels(folder, steps):
    index = load_index(folder, "nominal")
    manifest = load_manifest(folder)
    # the grid, rebuilt by hand: steps of 360 / n degrees on each axis, x slowest
    ex, ey, ez = np.meshgrid(*(np.arange(n) * 2 * np.pi / n for n in steps), indexing="ij")
    np.testing.assert_allclose(index[["euler_x", "euler_y", "euler_z"]].to_numpy(),
                               np.stack([ex.ravel(), ey.ravel(), ez.ravel()], 1), atol=1e-12)
    # Blender camera at +z with identity rotation, expressed in the OpenCV frame (y down, z forward)
    r_cam_world = np.array(manifest["camera_rotation_world"])
    np.testing.assert_allclose(r_cam_world, np.diag([1.0, -1.0, -1.0]))
    R = index[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    for row, r in zip(index.itertuples(), R):
        rx, ry, rz = (Rotation.from_rotvec(a * axis).as_matrix()
                      for a, axis in zip((row.euler_x, row.euler_y, row.euler_z), np.eye(3)))
        np.testing.assert_allclose(r, r_cam_world @ rz @ ry @ rx, atol=1e-12)
        q = np.array([row.qw, row.qx, row.qy, row.qz])
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        # quaternion -> matrix by the textbook formula
        w, x, y, z = q
        from_q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                           [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                           [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(from_q, r, atol=1e-12)
    assert (index.range_m == manifest["geometry"]["range_m"]).all()
    assert len(index) == int(np.prod(steps))


def test_rotation_groups_and_grouped_split(tiny_dataset):
    index = load_index(tiny_dataset, "nominal")
    R = index[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    same = np.abs(R[:, None] - R[None]).max(axis=(2, 3)) < 1e-9
    groups = index.rotation_group.to_numpy()
    assert np.array_equal(same, groups[:, None] == groups[None])
    assert index.groupby("rotation_group").split.nunique().max() == 1
    assert set(index.split) == {"train", "val", "test"}
    manifest = load_manifest(tiny_dataset)
    assert manifest["duplicates"]["distinct_rotations"] == 16
    assert manifest["splits"]["rotations_in_several_splits"] == 0


def test_renders_are_real_and_groups_look_alike(tiny_dataset):
    index = load_index(tiny_dataset, "nominal")
    images = {row.sample_id: read_exr(tiny_dataset / row.clean_path) for row in index.itertuples()}
    first = images[0]
    assert first.shape == (135, 240) and first.dtype == np.float32
    for image in images.values():
        assert np.isfinite(image).all() and image.min() >= 0
        assert (image > 1e-3).sum() > 100        # the station is in view
    # the same rotation reached by different Euler angles renders the same picture
    for _, rows in index.groupby("rotation_group"):
        a, b = (images[s] for s in rows.sample_id)
        assert np.abs(a - b).mean() < 0.02 * np.abs(a).mean() + 1e-6
    # different rotations look different
    assert np.abs(images[0] - images[1]).mean() > 0.1 * np.abs(images[0]).mean()


def test_duplicates_once_renders_each_rotation_once_and_resumes(tiny_dataset, tmp_path):
    """``render.duplicates = "once"``: one render per rotation group, the group's other
    samples get the same file, each sample keeps its own degradation; a killed run's gaps
    (a render, a copy) are filled without rendering more than what is missing."""
    data = spec_dict()
    data.update(name="iss-tiny-once")
    data["render"]["duplicates"] = "once"
    data["conditions"] = {"nominal": data["conditions"]["nominal"]}
    spec = spec_from_dict(data)
    result = generate(spec, out=tmp_path, workers=1, progress=False)
    index = load_index(result.folder, "nominal")
    assert (result.samples, result.rendered, result.shared, result.reused) == (32, 16, 16, 0)
    assert index.rotation_group.nunique() == 16
    each = load_index(tiny_dataset, "nominal").set_index("sample_id")
    for _, rows in index.groupby("rotation_group"):
        first, second = rows.sort_values("sample_id").itertuples()
        clean = (result.folder / first.clean_path).read_bytes()
        assert (result.folder / second.clean_path).read_bytes() == clean
        # the render is the one "each" makes of the group's first sample, byte for byte
        assert clean == (tiny_dataset / each.clean_path[first.sample_id]).read_bytes()
        assert first.clean_sha256 == second.clean_sha256
        assert not np.array_equal(read_exr(result.folder / first.degraded_path),
                                  read_exr(result.folder / second.degraded_path))
    assert load_manifest(result.folder)["spec"]["render"]["duplicates"] == "once"
    assert "Each distinct rotation is rendered once" in (result.folder / DATASHEET_FILE).read_text()
    files = load_manifest(result.folder)["files"]

    groups = index.sort_values("sample_id").groupby("rotation_group").clean_path.apply(list)
    (result.folder / groups.iloc[0][0]).unlink()            # a group's render and its copy
    (result.folder / groups.iloc[0][1]).unlink()
    (result.folder / groups.iloc[1][1]).unlink()            # another group's copy alone
    (result.folder / "manifest.json").unlink()
    again = generate(spec, out=tmp_path, workers=1, progress=False)
    assert (again.rendered, again.shared, again.reused) == (1, 2, 29)
    assert load_manifest(result.folder)["files"] == files
    assert verify(result.folder) == []


def test_same_spec_twice_gives_identical_dataset(tiny_dataset, tiny_spec, tmp_path):
    again = generate(tiny_spec, out=tmp_path, workers=1, progress=False).folder
    assert (again / "index.parquet").read_bytes() == (tiny_dataset / "index.parquet").read_bytes()
    first, second = load_manifest(tiny_dataset), load_manifest(again)
    assert first["files"] == second["files"]
    assert (again / "manifest.json").read_bytes() == (tiny_dataset / "manifest.json").read_bytes()


def test_resume_renders_only_missing_frames(tiny_copy, tiny_spec, tiny_dataset):
    original = load_manifest(tiny_dataset)["files"]
    index = load_index(tiny_copy, "nominal")
    for rel in (*index.clean_path[:5], *index.degraded_path[3:8]):
        (tiny_copy / rel).unlink()
    (tiny_copy / "manifest.json").unlink()
    (tiny_copy / "index.parquet").unlink()
    (tiny_copy / "clean" / "000010.exr.tmp").write_bytes(b"half a file")
    result = generate(tiny_spec, out=tiny_copy.parent, workers=1, progress=False)
    assert (result.rendered, result.reused) == (5, 27)
    assert load_manifest(tiny_copy)["files"] == original
    assert not list(tiny_copy.rglob("*.tmp"))
    assert verify(tiny_copy) == []


def test_complete_dataset_is_not_rendered_again(tiny_copy, tiny_spec):
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in tiny_copy.rglob("*.exr")}
    result = generate(tiny_spec, out=tiny_copy.parent, workers=1, progress=False)
    assert (result.rendered, result.reused) == (0, 32)
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in tiny_copy.rglob("*.exr")} == before
    assert verify(tiny_copy) == []


def test_killed_run_leaves_no_broken_file_and_resumes(tiny_dataset, tmp_path):
    cmd = [sys.executable, "-m", "rsobench.cli", "generate", "--spec", str(DATASETS / "iss-tiny.toml"),
           "--out", str(tmp_path), "--chunk-size", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    clean = tmp_path / "iss-tiny-1.0.0" / "clean"
    deadline = time.time() + 120            # kill at the first finished frame: mid-run on any machine
    while time.time() < deadline and not any(clean.glob("*.exr")) and proc.poll() is None:
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = list(clean.glob("*.exr"))
    assert 0 < len(done) < 32, "the kill should land mid-run"
    for path in done:
        read_exr(path)            # every finished file is whole
    assert not (tmp_path / "iss-tiny-1.0.0" / "manifest.json").exists()
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert f"{32 - len(done)} rendered" in result.stdout
    assert load_manifest(tmp_path / "iss-tiny-1.0.0")["files"] == load_manifest(tiny_dataset)["files"]


def test_other_spec_never_writes_into_existing_folder(tiny_copy):
    data = spec_dict()
    data["render"]["samples"] = 8
    other = spec_from_dict(data)
    before = sorted(p.name for p in (tiny_copy / "clean").iterdir())
    with pytest.raises(DatasetError, match="another spec"):
        generate(other, out=tiny_copy.parent, progress=False)
    assert sorted(p.name for p in (tiny_copy / "clean").iterdir()) == before


def test_observer_who_never_sees_the_iss():
    data = spec_dict()
    data["observer"]["latitude_deg"] = 89.0
    with pytest.raises(GeometryError, match=r"latitude 89 deg.*the object is never above 10 deg"):
        generate(spec_from_dict(data), out="/nonexistent-never-written", progress=False)
    assert not Path("/nonexistent-never-written").exists()


def test_verify_catches_changed_missing_and_unlisted_files(tiny_copy):
    assert verify(tiny_copy) == []
    target = tiny_copy / "clean" / "000003.exr"
    data = bytearray(target.read_bytes())
    data[-1] ^= 0xFF
    target.write_bytes(bytes(data))
    (tiny_copy / "clean" / "000004.exr").unlink()
    (tiny_copy / "stray.txt").write_text("x")
    problems = verify(tiny_copy)
    assert any("changed file: clean/000003.exr" in p for p in problems)
    assert any("missing file: clean/000004.exr" in p for p in problems)
    assert any("unlisted file: stray.txt" in p for p in problems)


def test_verify_catches_inconsistent_labels(tiny_copy):
    from rsobench.files import write_json, write_parquet
    from rsobench.files import sha256_file

    index = load_index(tiny_copy)
    index.loc[2, "r00"] += 0.1
    write_parquet(tiny_copy / "index.parquet", index)
    manifest = load_manifest(tiny_copy)
    manifest["files"]["index.parquet"] = sha256_file(tiny_copy / "index.parquet")
    write_json(tiny_copy / "manifest.json", manifest)
    problems = verify(tiny_copy)
    assert any("sample 2: R differs" in p for p in problems)


def _cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "rsobench.cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=REPO, **kwargs)


def test_cli_verify_info_and_errors(tiny_copy, tmp_path):
    ok = _cli("verify", str(tiny_copy))
    assert ok.returncode == 0 and "OK" in ok.stdout
    info = _cli("info", str(tiny_copy))
    assert info.returncode == 0 and "iss-tiny-1.0.0" in info.stdout and "distinct rotations" in info.stdout
    manifest = load_manifest(tiny_copy)
    rows = {line.split()[0]: line.split() for line in info.stdout.splitlines() if line.split()[:1] in
            (["nominal"], ["poor-seeing"])}
    poor = manifest["conditions"]["poor-seeing"]
    fwhm_px, fwhm_arcsec, spec_fwhm, sky_e, signal = rows["poor-seeing"][1:6]
    assert float(fwhm_px) == pytest.approx(poor["psf"]["fwhm_px"], abs=0.005)
    assert float(fwhm_arcsec) == pytest.approx(poor["psf"]["fwhm_px"] * manifest["camera"]["pixel_scale_arcsec"], abs=0.005)
    assert (spec_fwhm, float(sky_e), float(signal)) == ("2.20", 100.0, 0.5)
    assert rows["nominal"][3] == "-" and float(rows["nominal"][5]) == 1.0
    assert float(rows["poor-seeing"][7]) == pytest.approx(manifest["geometry"]["range_m"] / 1e3, abs=0.05)
    assert "half the exposure" in info.stdout
    (tiny_copy / "clean" / "000001.exr").write_bytes(b"broken")
    bad = _cli("verify", str(tiny_copy))
    assert bad.returncode == 1 and "changed file: clean/000001.exr" in bad.stdout
    spec = tmp_path / "bad.toml"
    spec.write_text((DATASETS / "iss-tiny.toml").read_text().replace("samples = 16", "samples = -3"))
    err = _cli("generate", "--spec", str(spec), "--out", str(tmp_path))
    assert err.returncode == 2
    assert err.stderr.strip().count("\n") == 0 and "render.samples" in err.stderr and "Traceback" not in err.stderr
    missing = _cli("info", str(tmp_path / "nothing"))
    assert missing.returncode == 2 and "not an rsobench dataset" in missing.stderr
    helptext = _cli("generate", "--help")
    assert helptext.returncode == 0 and "default: iss-small" in helptext.stdout


def test_python_api_reads_the_index(tiny_dataset):
    import duckdb

    assert rsobench.load_index is load_index
    counts = duckdb.sql(f"select split, count(*) n from '{tiny_dataset / 'index.parquet'}' group by split").df()
    assert counts.n.sum() == 64     # 32 samples x 2 conditions


def test_cli_preview_and_psf_commands(tiny_dataset, tmp_path):
    preview = _cli("preview", str(tiny_dataset), "--out", str(tmp_path / "p.png"), "--count", "3")
    assert preview.returncode == 0 and (tmp_path / "p.png").stat().st_size > 1000
    spec = tmp_path / "stars.toml"
    spec.write_text((DATASETS / "iss-tiny.toml").read_text().replace("frames = 3", "frames = 1"))
    sim = _cli("psf", "simulate", "--spec", str(spec), "--out", str(tmp_path / "frames"), "--no-progress")
    assert sim.returncode == 0, sim.stderr
    frames = sorted(str(p) for p in (tmp_path / "frames").glob("*.fits"))
    assert len(frames) == 1
    build = _cli("psf", "build", *frames, "--out", str(tmp_path / "epsf.fits"), "--max-iters", "3", "--no-progress")
    assert build.returncode == 0, build.stderr
    assert (tmp_path / "epsf.fits").is_file() and (tmp_path / "epsf.png").is_file()
    from rsobench.sim.kernel import read_psf_kernel
    assert read_psf_kernel(tmp_path / "epsf.fits").shape == (25, 25)
    bad = _cli("psf", "build", str(tmp_path / "p.png"), "--out", str(tmp_path / "x.fits"), "--no-progress")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and bad.stderr.count("\n") == 1


def _swap_group(index):
    """Sample 0 moved into the rotation group of a sample with another rotation."""
    other = index.rotation_group[index.sample_id == 1].iloc[0]
    index.loc[index.sample_id == 0, "rotation_group"] = other


def _leak_group(index):
    """One member of a two-sample rotation group moved to another split."""
    pair = index[index.group_size == 2].iloc[0]
    rows = (index.sample_id == pair.sample_id)
    index.loc[rows, "split"] = next(s for s in ("train", "val", "test") if s != pair.split)


def _negate_quaternion(index):
    index.loc[index.sample_id == 3, ["qw", "qx", "qy", "qz"]] *= -1     # the same rotation, qw < 0


@pytest.mark.parametrize("change, problem", [
    (lambda index: index.__setitem__("qx", index.qx.where(index.sample_id != 2, index.qx + 0.1)),
     "sample 2: quaternion does not match R"),
    (_negate_quaternion, "sample 3: quaternion does not match R or has qw < 0"),
    (_swap_group, "holds different rotations"),
    (_leak_group, "in several splits of a grouped split"),
    (_leak_group, "split counts"),
    (lambda index: index.__setitem__("clean_sha256", index.clean_sha256.where(index.sample_id != 5, "0" * 64)),
     "index row for clean/000005.exr: sha256 differs from the manifest"),
])
def test_each_index_check_fires(tiny_dataset, change, problem):
    from rsobench.dataset.verify import check_index

    index, manifest = load_index(tiny_dataset), load_manifest(tiny_dataset)
    assert check_index(index, manifest) == []
    change(index)
    problems = check_index(index, manifest)
    assert any(problem in p for p in problems), problems


def test_verify_a_folder_that_is_not_a_dataset(tmp_path):
    from rsobench.errors import DatasetError

    with pytest.raises(DatasetError, match="is not an rsobench dataset \\(no manifest.json\\)"):
        verify(tmp_path)


def test_info_flags_a_random_split(tiny_dataset, tmp_path):
    import shutil

    shutil.copytree(tiny_dataset.parent / ".cache", tmp_path / ".cache")
    shutil.copytree(tiny_dataset, tmp_path / tiny_dataset.name)
    data = spec_dict()
    data["name"], data["splits"]["method"] = "iss-tiny-random", "random"
    result = generate(spec_from_dict(data), out=tmp_path, progress=False)
    assert (result.rendered, result.reused) == (0, 32)        # the renders are taken from iss-tiny
    info = _cli("info", str(result.folder))
    assert info.returncode == 0 and "splits       random" in info.stdout and "[FLAGGED: rotations leak" in info.stdout
    grouped = _cli("info", str(tiny_dataset))
    assert "FLAGGED" not in grouped.stdout
