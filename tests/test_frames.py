"""``rsobench restore`` and ``rsobench pose`` on a user's own frames (rsobench.frames,
rsobench.apply), on frames made from the real tiny dataset: a degraded test image written
as ADU in FITS (with GAIN, RDNOISE, SATURATE, EXPTIME) and in a 16-bit PNG restores to the
store's row and gives evaluate's rotation; the auto region of interest; bad frames."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import tifffile
from astropy.io import fits
from PIL import Image
from scipy.spatial.transform import Rotation

from rsobench.bench.evaluate import evaluate
from rsobench.cli import main
from rsobench.dataset.layout import ROTATION_COLUMNS, condition_sensor, load_images, load_kernel
from rsobench.files import sha256_file
from rsobench.frames import ReadoutOptions, read_frame, region_of_interest
from rsobench.learn.checkpoint import load_checkpoint
from rsobench.learn.train import train
from rsobench.methods.store import restored_images, split_rows
from rsobench.sim.blur import BlurOperator

from conftest import REPO

# one epoch, small crop, oneDNN: a checkpoint in seconds (what it predicts does not matter here)
POSE_PARAMS = {"crop_px": 32, "jitter_px": 0, "deterministic": False}
# The frames hold the same float32 input and get the same noise figure as the store's row
# (checked exactly below); the store restores 8 images per call and these run 1, and a
# batched FFT may round differently, so restorations are compared to 1e-6 on the
# photometric scale (0.06 electrons here, ~5e-6 of the peak) and rotations to 1e-5.
RESTORE_ATOL = 1e-6
ROTATION_ATOL = 1e-5


@pytest.fixture(scope="module")
def sample(tiny_dataset, tmp_path_factory):
    """The first test image as ADU: in FITS with its sensor in the header, and in a 16-bit PNG."""
    manifest, condition, rows = split_rows(tiny_dataset, None, "test")
    sensor = condition_sensor(manifest, condition)
    image = load_images(tiny_dataset, rows.degraded_path[:1])[0]
    clean = load_images(tiny_dataset, rows.clean_path[:1])[0]
    saturate = sensor.full_well_e / sensor.gain_e_per_adu          # 1.0 on the photometric scale, in ADU
    adu = np.round(image.astype(np.float64) * saturate)
    assert adu.max() < 2**16
    np.testing.assert_array_equal(np.clip(adu * (sensor.gain_e_per_adu / sensor.full_well_e), 0, 1)
                                  .astype(np.float32), image)      # whole ADU: the image is these counts
    folder = tmp_path_factory.mktemp("frames")
    hdu = fits.PrimaryHDU(adu.astype(np.uint16))
    hdu.header.update(GAIN=sensor.gain_e_per_adu, RDNOISE=sensor.read_noise_e, SATURATE=saturate, EXPTIME=1.0)
    hdu.writeto(folder / "sample.fits")
    Image.fromarray(adu.astype(np.uint16)).save(folder / "sample.png")
    options = ["--gain", str(sensor.gain_e_per_adu), "--read-noise", str(sensor.read_noise_e),
               "--saturate", str(saturate), "--sky-e", str(sensor.sky_e)]
    return SimpleNamespace(folder=folder, fits=folder / "sample.fits", png=folder / "sample.png", image=image,
                           clean=clean, adu=adu, sensor=sensor, options=options, rows=rows, manifest=manifest,
                           psf=str(tiny_dataset / "psf" / f"{condition}.fits"), kernel=load_kernel(tiny_dataset,
                                                                                                  condition))


@pytest.fixture(scope="module")
def big_frame(sample):
    """The sample inside a 700 x 500 frame of sky, with a star of 1.5 times its flux and a
    hot pixel at full scale elsewhere; and where the object's centroid lands."""
    rng = np.random.default_rng(0)
    h, w, y0, x0 = 500, 700, 300, 40
    sky = float(np.median(sample.image))
    frame = rng.normal(sky, 3e-4, (h, w))
    frame[y0:y0 + 135, x0:x0 + 240] = sample.image
    star = np.zeros((h, w))
    star[100, 550] = 1.5 * np.clip(sample.image - sky, 0, None).sum()
    frame = np.clip(frame + BlurOperator(sample.kernel, (h, w)).forward(star[None])[0], 0, 1)
    frame[50, 100] = 1.0
    weights = np.clip(sample.clean, 0, None)                 # the object's flux centroid, from the clean image
    centre = (float((weights.sum(1) * np.arange(135)).sum() / weights.sum()) + y0,
              float((weights.sum(0) * np.arange(240)).sum() / weights.sum()) + x0)
    path = sample.folder / "big.fits"
    hdu = fits.PrimaryHDU(np.round(frame * 40000).astype(np.uint16))
    hdu.header.update(GAIN=1.5, RDNOISE=5.0, SATURATE=40000)
    hdu.writeto(path)
    return SimpleNamespace(path=path, image=frame.astype(np.float32), centre=centre)


@pytest.fixture(scope="module")
def restored(sample, tmp_path_factory):
    """``rsobench restore`` of both frames with gk-tikhonov."""
    out = tmp_path_factory.mktemp("restored")
    assert main(["restore", str(sample.fits), str(sample.png), "--method", "gk-tikhonov", "--psf", sample.psf,
                 "--out", str(out), *sample.options]) == 0
    return out


def test_fits_and_png_frames_restore_to_the_store_row(sample, restored, tiny_dataset, tmp_path):
    store = restored_images(tiny_dataset, "gk-tikhonov", "test", results=tmp_path / "results", progress=False)
    assert store.samples.sample_id[0] == sample.rows.sample_id[0]
    for name in ("sample.fits", "sample.png"):
        with fits.open(restored / f"{name}.gk-tikhonov.fits") as hdul:
            header, restoration, region = hdul[0].header, hdul[0].data, hdul["INPUT"].data
        np.testing.assert_array_equal(region, sample.image)      # the photometric scale, bit for bit
        assert header["NOISESIG"] == pytest.approx(store.samples.noise_sigma_input[0], rel=1e-15)
        np.testing.assert_allclose(restoration, store.images[0], rtol=0, atol=RESTORE_ATOL)


def test_the_restoration_header_holds_its_provenance(sample, restored):
    with fits.open(restored / "sample.fits.gk-tikhonov.fits") as hdul:
        header = hdul[0].header
    assert header["METHOD"] == "gk-tikhonov" and header["MLABEL"] == "gk-tikhonov"
    assert json.loads(header["PARAMS"]) == {"iterations": 10, "eta": 1.01, "fft_precision": "float32"}
    assert header["CKPTSHA"] == "none"                         # not a learned method
    assert header["SRCFILE"] == "sample.fits" and header["SRCSHA"] == sha256_file(sample.fits)
    assert header["PSFSHA"] == sha256_file(sample.psf)
    assert [header[k] for k in ("ROI_X", "ROI_Y", "ROI_W", "ROI_H", "ROIMODE")] == [0, 0, 240, 135, "auto"]
    assert (header["GAIN"], header["RDNOISE"], header["SATURATE"], header["BIAS"]) == (1.5, 5.0, 40000.0, 0.0)
    assert header["FULLWELL"] == sample.sensor.full_well_e and header["SKY_E"] == sample.sensor.sky_e
    assert header["EXPTIME"] == 1.0 and header.comments["GAIN"] == "e/ADU (header)"
    assert isinstance(json.loads(header["INFO"])["discrepancy_met"], bool)
    with fits.open(restored / "sample.png.gk-tikhonov.fits") as hdul:
        png_header = hdul[0].header
    assert png_header.comments["GAIN"] == "e/ADU (option)" and png_header["SRCKIND"] == "png"
    assert "EXPTIME" not in png_header
    with Image.open(restored / "sample.fits.gk-tikhonov.png") as preview:
        assert preview.format == "PNG" and preview.width > 2 * preview.height
    assert not list(restored.glob("*.tmp"))


def test_bias_and_saturate_map_counts_to_the_photometric_scale(sample):
    path = sample.folder / "biased.fits"
    hdu = fits.PrimaryHDU((sample.adu + 1000).astype(np.int32))
    hdu.header.update(GAIN=1.5, RDNOISE=5.0, SATURATE=41000.0)     # saturation in raw counts, bias included
    hdu.writeto(path)
    frame = read_frame(path, ReadoutOptions(bias=1000.0))
    assert frame.readout.full_well_e == sample.sensor.full_well_e
    np.testing.assert_array_equal(frame.image, sample.image)
    sensor = frame.readout.sensor(frame.image)                    # the sky measured on the frame
    assert sensor.sky_e == pytest.approx(sample.sensor.sky_e, rel=0.05)


def test_auto_roi_centres_the_training_window_on_the_extended_object(sample, big_frame):
    roi = region_of_interest(big_frame.image, "auto", (135, 240), sample.kernel)
    assert (roi.width, roi.height, roi.mode) == (240, 135, "auto")
    assert np.allclose(roi.centre, big_frame.centre, atol=0.5)     # not the brighter star nor the hot pixel
    assert abs(roi.y + 67 - big_frame.centre[0]) <= 1 and abs(roi.x + 119.5 - big_frame.centre[1]) <= 1
    corner = region_of_interest(big_frame.image[250:, :200], "auto", (135, 240), sample.kernel)
    assert (corner.x, corner.width) == (0, 200) and corner.y + corner.height <= 250    # kept inside the frame
    assert str(region_of_interest(big_frame.image, "10,20,100,50", None, sample.kernel)) == "10,20,100,50"
    assert str(region_of_interest(big_frame.image, "auto", None, sample.kernel)) == "0,0,700,500"


@pytest.fixture(scope="module")
def pose_checkpoint(tiny_dataset, tmp_path_factory):
    """A one-epoch resnet18-svd on the degraded images, and evaluate's predictions on test."""
    out = tmp_path_factory.mktemp("pose")
    run = train("resnet18-svd", tiny_dataset, epochs=1, batch_size=16, params=POSE_PARAMS,
                out=out / "checkpoints", results=out / "results", progress=False)
    record = evaluate("resnet18-svd", tiny_dataset, out=out / "results", params={"checkpoint": str(run.best)},
                      progress=False)
    return run.best, pd.read_parquet(record.samples_path), out


def test_pose_of_the_frames_is_evaluates_rotation(sample, pose_checkpoint, capsys):
    checkpoint, predictions, out = pose_checkpoint
    assert load_checkpoint(checkpoint)["frame_size"] == [135, 240]
    path = out / "pose.json"
    assert main(["pose", str(sample.fits), str(sample.png), "--checkpoint", str(checkpoint), "--psf", sample.psf,
                 "--out", str(path), *sample.options]) == 0
    printed = capsys.readouterr().out.splitlines()
    result = json.loads(path.read_text())
    expected = predictions[[f"{c}_pred" for c in ROTATION_COLUMNS]].to_numpy(np.float64)[0].reshape(3, 3)
    assert predictions.sample_id[0] == sample.rows.sample_id[0]
    camera = np.array(sample.manifest["camera_rotation_world"])
    assert result["conventions"]["camera_rotation_world"] == camera.tolist()
    assert set(result["conventions"]) >= {"camera_frame", "body_frame", "R", "q", "euler"}
    assert result["method"]["checkpoint_sha256"] == sha256_file(checkpoint) and result["transfer"] is False
    for row, line in zip(result["frames"], printed):
        rotation, q, euler = np.array(row["R"]), np.array(row["q"]), np.array(row["euler"])
        np.testing.assert_allclose(rotation, expected, atol=ROTATION_ATOL)
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
        assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-6)
        x, y, z, w = Rotation.from_matrix(rotation).as_quat()
        assert q[0] >= 0 and np.allclose(q, np.sign(w) * np.array([w, x, y, z]), atol=1e-9)
        np.testing.assert_allclose(camera @ Rotation.from_euler("xyz", euler).as_matrix(), rotation, atol=1e-9)
        assert line.startswith(row["SRCFILE"]) and (row["ROI_W"], row["ROI_H"]) == (240, 135)


def test_a_learned_method_sees_its_training_frame_size_of_a_larger_frame(sample, big_frame, pose_checkpoint):
    checkpoint, _, out = pose_checkpoint
    path = out / "big.json"
    assert main(["pose", str(big_frame.path), "--checkpoint", str(checkpoint), "--psf", sample.psf,
                 "--out", str(path)]) == 0
    row = json.loads(path.read_text())["frames"][0]
    assert (row["ROI_W"], row["ROI_H"], row["ROIMODE"]) == (240, 135, "auto")
    assert np.allclose(row["roi_centre"], big_frame.centre, atol=1.0)
    assert row["SKY_E"] == pytest.approx(sample.sensor.sky_e, rel=0.05)     # measured on the region


def _text(folder):
    path = folder / "notes.fits"
    path.write_text("not an image at all\n")
    return path


def _fits(name, data, **header):
    def make(folder):
        hdu = fits.PrimaryHDU(data)
        hdu.header.update(header)
        hdu.writeto(folder / name)
        return folder / name
    return make


def _unparsable_gain(folder):
    path = _fits("card.fits", np.arange(600, dtype=np.uint16).reshape(20, 30), GAIN=1.5, RDNOISE=5.0,
                 SATURATE=600)(folder)
    raw = path.read_bytes()
    at = raw.index(b"GAIN    =")
    path.write_bytes(raw[:at] + b"GAIN    = 1.5.3 / typed by hand".ljust(80) + raw[at + 80:])
    return path


def _png(name, image):
    def make(folder):
        image.save(folder / name)
        return folder / name
    return make


def _float_tiff(folder):
    tifffile.imwrite(folder / "float.tif", np.linspace(0, 1, 600, dtype=np.float32).reshape(20, 30))
    return folder / "float.tif"


RAMP = np.arange(600, dtype=np.uint16).reshape(20, 30)
SENSOR = {"GAIN": 1.5, "RDNOISE": 5.0, "SATURATE": 600}
NAN = RAMP.astype(np.float32)
NAN[3, 4] = np.nan
BAD_FRAMES = {
    "not an image": (_text, "this file is none of them"),
    "missing": (lambda folder: folder / "absent.fits", "an existing file"),
    "NaN pixels": (_fits("nan.fits", NAN, **SENSOR), "1 NaN/inf pixels"),
    "empty": (_fits("empty.fits", None, **SENSOR), "holding a 2-D image; its HDUs hold [None]"),
    "all constant": (_fits("flat.fits", np.full((20, 30), 7, np.uint16), **SENSOR), "every pixel is 7"),
    "1-bit PNG": (_png("bits.png", Image.fromarray(RAMP.astype(np.uint8) > 100)), "an 8- or 16-bit PNG or TIFF"),
    "float TIFF": (_float_tiff, "32-bit float32 TIFF"),
    "RGB PNG": (_png("rgb.png", Image.new("RGB", (30, 20), (10, 20, 30))), "single-channel"),
    "header value not a number": (_fits("gain.fits", RAMP, **{**SENSOR, "GAIN": "fast"}),
                                  "header GAIN = 'fast': a number"),
    "unparsable header card": (_unparsable_gain, "Unparsable card (GAIN)"),
    "no gain anywhere": (_fits("nogain.fits", RAMP, RDNOISE=5.0, SATURATE=600), "in the FITS header, or --gain"),
}


@pytest.mark.parametrize("case", list(BAD_FRAMES))
def test_a_bad_frame_is_a_one_line_error(case, sample, tmp_path, capsys):
    make, message = BAD_FRAMES[case]
    path = make(tmp_path)
    code = main(["restore", str(path), "--method", "none", "--psf", sample.psf, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("rsobench: error: ") and err.count("\n") == 1, err
    assert message in err
    assert not (tmp_path / "out").exists()


def test_the_command_exits_2_with_one_line(sample, tmp_path):
    run = subprocess.run([sys.executable, "-m", "rsobench.cli", "pose", str(_text(tmp_path)), "--psf", sample.psf,
                          "--out", str(tmp_path / "pose.json")], capture_output=True, text=True, cwd=REPO,
                         timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "none of them" in run.stderr
