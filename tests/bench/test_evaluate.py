"""rsobench evaluate for both tasks, the restored-image store, records and the leaderboard,
on the real tiny dataset."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.evaluate import evaluate
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.bench.metrics import angular_error, mse
from rsobench.bench.records import git_commit
from rsobench.dataset.exr import read_exr
from rsobench.dataset.layout import ROTATION_COLUMNS, load_index
from rsobench.errors import SpecError
from rsobench.files import sha256_file
from rsobench.methods.store import restored_images

from conftest import REPO

SPLIT_DIR = ("iss-tiny-1.0.0", "nominal", "test")


class Halve:
    """A user's recovery method for the module:Class path: returns a plain array."""

    def __init__(self, factor: float = 0.5):
        self.params = {"factor": factor}

    def restore(self, images, psf, noise_sigma):
        return np.asarray(images) * self.params["factor"]


class FailsOnBright:
    """A user's recovery method that returns NaN for its hard (bright) images, and info."""

    task = "recovery"

    def __init__(self):
        self.params = {}

    def restore(self, images, psf, noise_sigma):
        images = np.array(images, dtype=np.float64)
        hard = images.sum(axis=(1, 2)) > np.median(images.sum(axis=(1, 2)))
        images[hard] = np.nan
        return images, {"hard": hard}


class Identity:
    """A user's pose method: always the identity (a valid rotation)."""

    task = "pose"

    def __init__(self):
        self.params = {}

    def predict(self, images):
        return np.repeat(np.eye(3)[None], len(images), axis=0)


class Shear:
    """A user's pose method whose output is not a rotation for every other image."""

    def __init__(self):
        self.params = {}

    def predict(self, images):
        out = np.repeat(np.eye(3)[None], len(images), axis=0)
        out[::2, 0, 1] = 0.3
        return out


def test_recovery_record_scores_the_degraded_images(tiny_dataset, tmp_path):
    result = evaluate("none", tiny_dataset, split="test", out=tmp_path, progress=False)
    record = result.record
    assert result.record_path == tmp_path.joinpath(*SPLIT_DIR, "recovery", "none.json")
    assert record["record_schema_version"] == 2 and record["task"] == "recovery" and record["samples"] == 8
    assert record["dataset"]["dataset_id"] == "iss-tiny-1.0.0" and record["condition"] == "nominal"
    assert record["failed"] == 0 and record["metrics"]["mse"]["n"] == 8
    assert {"mean", "std", "median", "q1", "q3"} <= set(record["metrics"]["mse"])
    assert record["inputs"] == {"noise": "estimated", "kernel": "epsf"}
    assert record["torch"] is None          # a classical method runs no torch
    samples = pd.read_parquet(result.samples_path)
    index = load_index(tiny_dataset, "nominal").set_index("sample_id")
    row = samples.iloc[0]
    truth = read_exr(tiny_dataset / index.loc[row.sample_id].clean_path)
    degraded = read_exr(tiny_dataset / index.loc[row.sample_id].degraded_path)
    assert row.mse == pytest.approx(mse(degraded, truth), rel=1e-9)     # 'none' scores the degraded image
    assert json.loads(result.record_path.read_text()) == record
    stored = tmp_path.joinpath(*SPLIT_DIR) / record["restored"]["entry"] / "images.npy"
    assert sha256_file(stored) == record["restored"]["images_sha256"]


@pytest.mark.parametrize("method", ["gk-tikhonov", "arnoldi-tikhonov", "hgmres"])
def test_deconvolution_beats_no_recovery_on_the_footprint(tiny_dataset, tmp_path, method):
    none = evaluate("none", tiny_dataset, split="val", out=tmp_path, progress=False).record
    result = evaluate(method, tiny_dataset, split="val", out=tmp_path, progress=False)
    assert result.record["metrics"]["mse_footprint"]["mean"] < none["metrics"]["mse_footprint"]["mean"]
    samples = pd.read_parquet(result.samples_path)
    assert {"regularization", "discrepancy_met", "noise_sigma_input", "failed"} <= set(samples.columns)
    if method == "hgmres":            # the regularization path over the 20 iterations, per image
        assert all(len(path) == 20 for path in samples.regularization_path)


def test_methods_get_an_estimated_noise_figure_unless_oracle(tiny_dataset, tmp_path):
    est = pd.read_parquet(evaluate("gk-tikhonov", tiny_dataset, split="test", out=tmp_path, progress=False)
                          .samples_path)
    oracle = evaluate("gk-tikhonov", tiny_dataset, split="test", out=tmp_path, noise="oracle", progress=False)
    assert oracle.record["method"]["label"] == "gk-tikhonov-oracle-noise"
    assert oracle.record["inputs"]["noise"] == "oracle"
    truth = pd.read_parquet(oracle.samples_path)
    np.testing.assert_allclose(truth.noise_sigma_input, truth.noise_sigma_true, rtol=1e-12)
    assert not np.allclose(est.noise_sigma_input, est.noise_sigma_true, rtol=1e-9)   # not the true figure...
    np.testing.assert_allclose(est.noise_sigma_input, est.noise_sigma_true, rtol=0.1)   # ... but close to it


def test_effective_kernel_is_a_recorded_oracle(tiny_dataset, tmp_path):
    result = evaluate("gk-tikhonov", tiny_dataset, split="test", out=tmp_path, kernel="effective", progress=False)
    assert result.record["method"]["label"] == "gk-tikhonov-effective-kernel"
    assert result.record["inputs"]["kernel"] == "effective"
    with pytest.raises(SpecError, match="--kernel = 'halo': one of epsf, effective"):
        evaluate("gk-tikhonov", tiny_dataset, out=tmp_path, kernel="halo", progress=False)
    with pytest.raises(SpecError, match="--noise = 'true': one of estimated, oracle"):
        evaluate("gk-tikhonov", tiny_dataset, out=tmp_path, noise="true", progress=False)


def test_store_is_reused_and_recomputed_when_damaged(tiny_dataset, tmp_path):
    first = restored_images(tiny_dataset, "gk-tikhonov", "test", results=tmp_path, progress=False)
    again = restored_images(tiny_dataset, "gk-tikhonov", "test", results=tmp_path, progress=False)
    assert first.computed and not again.computed and first.sha256 == again.sha256
    np.testing.assert_array_equal(first.images, again.images)
    other = restored_images(tiny_dataset, "gk-tikhonov", "test", params={"iterations": 5}, results=tmp_path,
                            progress=False)
    assert other.computed and other.folder != first.folder      # another key, another entry
    (first.folder / "images.npy").write_bytes(b"broken")
    repaired = restored_images(tiny_dataset, "gk-tikhonov", "test", results=tmp_path, progress=False)
    assert repaired.computed and repaired.sha256 == first.sha256   # deterministic: the same images again


def test_failures_are_counted_and_scored_at_the_worst_value(tiny_dataset, tmp_path):
    result = evaluate("test_evaluate:FailsOnBright", tiny_dataset, split="test", out=tmp_path, progress=False)
    samples = pd.read_parquet(result.samples_path)
    assert result.record["failed"] == int(samples.hard.sum()) == 4
    assert (samples.failed == samples.hard).all()
    assert samples.failure[samples.failed].str.contains("non-finite").all()
    none = pd.read_parquet(evaluate("none", tiny_dataset, split="test", out=tmp_path, progress=False).samples_path)
    none = none.set_index("sample_id").loc[samples.sample_id]
    ok, bad = ~samples.failed.to_numpy(), samples.failed.to_numpy()
    for metric, worse in (("mse", np.maximum), ("mse_footprint", np.maximum), ("psnr", np.minimum),
                          ("ssim_footprint", np.minimum)):
        own_worst = samples[metric][ok].max() if worse is np.maximum else samples[metric][ok].min()
        expected = worse(none[metric].to_numpy()[bad], own_worst)       # the worse of none's and its own worst row
        np.testing.assert_allclose(samples[metric].to_numpy()[bad], expected)
    assert result.record["metrics"]["mse"]["n"] == 8 and result.record["metrics_succeeded"]["mse"]["n"] == 4
    assert result.record["metrics"]["mse"]["mean"] >= result.record["metrics_succeeded"]["mse"]["mean"]


def test_user_recovery_returning_a_plain_array(tiny_dataset, tmp_path):
    result = evaluate("test_evaluate:Halve", tiny_dataset, split="test", params={"factor": 0.25}, out=tmp_path,
                      progress=False)
    assert result.record["method"]["label"].startswith("test_evaluate-Halve-")
    assert result.record["method"]["params"] == {"factor": 0.25} and result.record["failed"] == 0


def test_pose_on_a_recovery_names_its_upstream_record(tiny_dataset, tmp_path):
    result = evaluate("random", tiny_dataset, split="test", out=tmp_path, recovery="gk-tikhonov", progress=False)
    record = result.record
    assert result.record_path == tmp_path.joinpath(*SPLIT_DIR, "pose", "gk-tikhonov", "random.json")
    upstream = tmp_path.joinpath(*SPLIT_DIR) / record["recovery"]["record"]
    assert upstream == tmp_path.joinpath(*SPLIT_DIR, "recovery", "gk-tikhonov.json")   # evaluated on the way
    assert record["recovery"]["record_sha256"] == sha256_file(upstream)
    assert record["recovery"]["images_sha256"] == json.loads(upstream.read_text())["restored"]["images_sha256"]
    samples = pd.read_parquet(result.samples_path)
    index = load_index(tiny_dataset, "nominal").set_index("sample_id").loc[samples.sample_id]
    predicted = samples[[f"{c}_pred" for c in ROTATION_COLUMNS]].to_numpy().reshape(-1, 3, 3)
    truth = index[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    np.testing.assert_allclose(samples.angular_error, angular_error(predicted, truth))
    np.testing.assert_allclose(samples.rotation_mse, ((predicted - truth) ** 2).mean(axis=(1, 2)))
    assert {"acc_5deg", "acc_10deg", "acc_20deg", "acc_30deg", "median"} <= set(record["metrics"]["angular_error"])
    again = evaluate("random", tiny_dataset, split="test", out=tmp_path, recovery="gk-tikhonov", progress=False)
    pd.testing.assert_frame_equal(pd.read_parquet(again.samples_path), samples)       # seeded


def test_pose_outputs_that_are_not_rotations_fail(tiny_dataset, tmp_path):
    result = evaluate("test_evaluate:Shear", tiny_dataset, split="test", out=tmp_path, progress=False)
    samples = pd.read_parquet(result.samples_path)
    assert result.record["failed"] == 4 and (samples.angular_error[samples.failed] == np.pi).all()
    assert samples.failure[samples.failed].str.contains("not a rotation").all()
    with pytest.raises(SpecError, match="--recovery = 'gk-tikhonov': only with a pose method"):
        evaluate("none", tiny_dataset, out=tmp_path, recovery="gk-tikhonov", progress=False)
    with pytest.raises(SpecError, match="a recovery method"):
        evaluate("test_evaluate:Identity", tiny_dataset, out=tmp_path, recovery="random", progress=False)


def test_leaderboard_tables_match_the_records(tiny_dataset, tmp_path):
    results = tmp_path / "results"
    none = evaluate("none", tiny_dataset, split="test", out=results, progress=False)
    evaluate("test_evaluate:FailsOnBright", tiny_dataset, split="test", out=results, progress=False)
    evaluate("none", tiny_dataset, split="test", condition="poor-seeing", out=results, progress=False)
    evaluate("random", tiny_dataset, split="test", out=results, progress=False)
    old = evaluate("test_evaluate:Identity", tiny_dataset, split="test", out=results, progress=False)
    stale = dict(old.record, created_utc="2000-01-01T00:00:00+00:00")
    stale["metrics"] = {**old.record["metrics"], "angular_error": {**old.record["metrics"]["angular_error"],
                                                                   "mean": 99.0}}
    (old.record_path.parent / "copy").mkdir()
    (old.record_path.parent / "copy" / "Identity.json").write_text(json.dumps(stale))    # an older record
    board = tmp_path / "board"
    text = build_leaderboard(results, board)
    stem = "iss-tiny-1.0.0-nominal-test"
    for suffix in ("-recovery.md", "-recovery.csv", "-recovery.tex", "-recovery-boxplots.png",
                   "-recovery-examples.png", "-pose.md", "-pose.csv", "-pose.tex", "-pose-violins.png"):
        assert (board / f"{stem}{suffix}").is_file(), suffix
    assert (board / "iss-tiny-1.0.0-poor-seeing-test-recovery.md").is_file()
    recovery = pd.read_csv(board / f"{stem}-recovery.csv")
    assert list(recovery.method) == ["none", "test_evaluate-FailsOnBright"]
    assert list(recovery.failed) == [0, 4]
    assert recovery.mse[0] == pytest.approx(none.record["metrics"]["mse"]["mean"])
    per_image = pd.read_parquet(none.record_path.parent / none.record["results_file"]).mse_footprint
    assert recovery.mse_footprint_median[0] == pytest.approx(float(np.median(per_image)))
    assert f"{recovery.mse_footprint_median[0]:.3e}" in (board / f"{stem}-recovery.md").read_text()
    pose = pd.read_csv(board / f"{stem}-pose.csv")
    assert list(zip(pose.method, pose.recovery)) == [("random", "none"), ("test_evaluate-Identity", "none")]
    assert pose.angular_error[1] == pytest.approx(old.record["metrics"]["angular_error"]["mean"])   # newest wins
    assert "| random | none |" in text and "failed" in text
    assert (board / "records" / "iss-tiny-1.0.0" / "nominal" / "test" / "pose" / "none" / "random.json").is_file()
    # a row kept apart under the board's own records/<folder>/ (a recipe row), newer and with a
    # main row's label: it neither enters the main tables nor is copied over the main record
    main = board / "records" / "iss-tiny-1.0.0" / "nominal" / "test" / "pose" / "none"
    side = board / "records" / "some-row" / "iss-tiny-1.0.0" / "nominal" / "test" / "pose" / "none"
    side.mkdir(parents=True)
    before = (main / "random.json").read_bytes()
    newer = json.loads(before)
    newer["created_utc"] = "2999-01-01T00:00:00+00:00"
    newer["metrics"]["angular_error"]["mean"] = 42.0
    (side / "random.json").write_text(json.dumps(newer))
    shutil.copy(main / newer["results_file"], side / newer["results_file"])
    build_leaderboard(board / "records", board)
    assert (main / "random.json").read_bytes() == before
    assert 42.0 not in pd.read_csv(board / f"{stem}-pose.csv").angular_error.to_numpy()
    build_leaderboard(results, results / "board")          # a board inside the results folder, built twice
    build_leaderboard(results, results / "board")
    again = pd.read_csv(results / "board" / f"{stem}-recovery.csv")
    assert list(again.method) == ["none", "test_evaluate-FailsOnBright"]
    with pytest.raises(SpecError, match="--results"):
        build_leaderboard(tmp_path / "empty", tmp_path / "b2")


def test_classical_evaluation_imports_no_torch_bpy_or_astropy(tiny_dataset, tmp_path):
    code = ("import sys; from rsobench.cli import main; "
            f"code = main(['evaluate', 'gk-tikhonov', '--dataset', {str(tiny_dataset)!r}, '--out', {str(tmp_path)!r},"
            " '--no-progress']); "
            "print(sorted(m for m in ('torch', 'bpy', 'astropy') if m in sys.modules)); sys.exit(code)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines()[-1] == "[]"


def test_a_record_names_the_bytes_it_was_scored_on_and_the_cpus_vector_units(tiny_dataset, tmp_path):
    from rsobench.files import canonical_sha256

    record = evaluate("none", tiny_dataset, split="test", out=tmp_path, progress=False).record
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    on_disk = {rel: sha256_file(tiny_dataset / rel) for rel in manifest["files"]}     # hashed again, from the files
    assert record["dataset"]["files_sha256"] == canonical_sha256(on_disk)
    units = record["hardware"]["cpu_vector_units"]
    flags = next(line.split(":", 1)[1].split() for line in open("/proc/cpuinfo") if line.startswith("flags"))
    assert units == [u for u in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16")
                     if u in flags]


def test_git_commit_marks_a_dirty_tree():
    commit = git_commit()
    assert commit is None or re.fullmatch(r"[0-9a-f]{40}(-dirty)?", commit)


def test_cli_evaluate_and_errors(tiny_dataset, tmp_path):
    def run(*a):
        return subprocess.run([sys.executable, "-m", "rsobench.cli", *a], capture_output=True, text=True,
                              cwd=REPO, timeout=120)

    ok = run("evaluate", "none", "--dataset", str(tiny_dataset), "--out", str(tmp_path), "--no-progress")
    assert ok.returncode == 0, ok.stderr
    assert "PSNR" in ok.stdout and "record:" in ok.stdout
    pose = run("evaluate", "random", "--dataset", str(tiny_dataset), "--out", str(tmp_path), "--no-progress")
    assert pose.returncode == 0 and "angular error mean" in pose.stdout, pose.stderr
    bad = run("evaluate", "gk-tikhonov", "--dataset", str(tiny_dataset), "--param", "iterations=abc", "--no-progress")
    assert bad.returncode == 2 and "iterations = 'abc'" in bad.stderr and "Traceback" not in bad.stderr
    bad = run("evaluate", "none", "--dataset", str(tiny_dataset), "--condition", "cloudy")
    assert bad.returncode == 2 and "condition = 'cloudy'" in bad.stderr
    bad = run("evaluate", "random", "--dataset", str(tiny_dataset), "--recovery-param", "iterations")
    assert bad.returncode == 2 and "--recovery-param = 'iterations': key=value" in bad.stderr
    board = run("leaderboard", "--results", str(tmp_path), "--out", str(tmp_path / "board"))
    assert board.returncode == 0 and "| none |" in board.stdout and "| random | none |" in board.stdout
    empty = run("leaderboard", "--results", str(tmp_path / "nothing"), "--out", str(tmp_path / "b"))
    assert empty.returncode == 2 and "--results" in empty.stderr


def test_evaluate_on_a_local_cluster_gives_the_in_process_results(tiny_dataset, tmp_path):
    here = evaluate("gk-tikhonov", tiny_dataset, split="test", out=tmp_path / "here", batch_size=3, progress=False)
    there = evaluate("gk-tikhonov", tiny_dataset, split="test", out=tmp_path / "there", batch_size=3, workers=2,
                     progress=False)
    assert here.record["execution"]["recovery_ran_in"] == "process"
    assert there.record["execution"] == {"recovery_ran_in": "local-cluster", "workers": 2, "batch_size": 3}
    assert here.record["restored"]["images_sha256"] == there.record["restored"]["images_sha256"]
    timing = ["seconds"]           # the only column that depends on the run
    pd.testing.assert_frame_equal(pd.read_parquet(here.samples_path).drop(columns=timing),
                                  pd.read_parquet(there.samples_path).drop(columns=timing))
    assert not list(tmp_path.rglob("partial-*"))        # finished batches are gathered, then removed


class InterruptedAfterTwoBatches:
    """A user's recovery method that stops the run (Ctrl-C) at its third batch, once."""

    task = "recovery"
    calls = 0

    def __init__(self):
        self.params = {}

    def restore(self, images, psf, noise_sigma):
        type(self).calls += 1
        if type(self).calls == 3:
            raise KeyboardInterrupt
        return np.asarray(images) * 0.5


def test_interrupted_restore_resumes_from_its_finished_batches(tiny_dataset, tmp_path):
    name = "test_evaluate:InterruptedAfterTwoBatches"
    with pytest.raises(KeyboardInterrupt):
        restored_images(tiny_dataset, name, "test", results=tmp_path, batch_size=2, progress=False)
    partial = list(tmp_path.rglob("partial-b2/batch-*.npz"))
    assert len(partial) == 2 and not list(tmp_path.rglob("entry.json"))
    resumed = restored_images(tiny_dataset, name, "test", results=tmp_path, batch_size=2, progress=False)
    assert InterruptedAfterTwoBatches.calls == 3 + 2       # the 2 batches left of 4, not all 4 again
    degraded = np.stack([read_exr(tiny_dataset / p) for p in load_index(tiny_dataset, "nominal")
                         .query("split == 'test'").degraded_path])
    np.testing.assert_array_equal(resumed.images, (degraded * 0.5).astype(np.float32))
    assert not list(tmp_path.rglob("partial-*"))


class Cropped:
    """A user's recovery method that returns images one row short."""

    def __init__(self):
        self.params = {}

    def restore(self, images, psf, noise_sigma):
        return np.asarray(images)[:, 1:]


class TwoByTwo:
    """A user's pose method that returns (N, 2, 2)."""

    task = "pose"

    def __init__(self):
        self.params = {}

    def predict(self, images):
        return np.zeros((len(images), 2, 2))


def test_methods_that_return_the_wrong_shape_fail_every_image(tiny_dataset, tmp_path):
    recovery = evaluate("test_evaluate:Cropped", tiny_dataset, split="test", out=tmp_path, progress=False)
    samples = pd.read_parquet(recovery.samples_path)
    assert recovery.record["failed"] == 8 and samples.failed.all()
    assert (samples.failure == "output shape (8, 134, 240), expected (8, 135, 240)").all()
    none = pd.read_parquet(evaluate("none", tiny_dataset, split="test", out=tmp_path, progress=False).samples_path)
    np.testing.assert_allclose(samples.mse, none.set_index("sample_id").loc[samples.sample_id].mse)   # none's
    assert recovery.record["metrics_succeeded"]["mse"]["n"] == 0
    pose = evaluate("test_evaluate:TwoByTwo", tiny_dataset, split="test", out=tmp_path, progress=False)
    samples = pd.read_parquet(pose.samples_path)
    assert pose.record["failed"] == 8
    assert (samples.failure == "predict returned shape (8, 2, 2), expected (8, 3, 3)").all()


def test_bad_and_empty_splits(tiny_copy, tmp_path):
    from rsobench.files import write_parquet

    results = tmp_path / "results"
    with pytest.raises(SpecError, match="--split = 'holdout': one of train, val, test"):
        evaluate("none", tiny_copy, split="holdout", out=results, progress=False)
    index = load_index(tiny_copy)
    index.loc[index.split == "val", "split"] = "train"
    write_parquet(tiny_copy / "index.parquet", index)
    with pytest.raises(SpecError, match="--split = 'val': a split with samples"):
        evaluate("none", tiny_copy, split="val", out=results, progress=False)
    assert not results.exists()


def test_examples_are_the_best_and_worst_by_footprint_mse(tiny_dataset, tmp_path):
    result = evaluate("gk-tikhonov", tiny_dataset, split="test", out=tmp_path, progress=False)
    samples = pd.read_parquet(result.samples_path)
    examples = np.load(result.record_path.with_name("gk-tikhonov.examples.npz"))
    best, worst = samples.loc[samples.mse_footprint.idxmin()], samples.loc[samples.mse_footprint.idxmax()]
    assert list(examples["keys"]) == ["best", "worst"]
    assert list(examples["sample_ids"]) == [best.sample_id, worst.sample_id]
    np.testing.assert_array_equal(examples["values"], [best.mse_footprint, worst.mse_footprint])
    index = load_index(tiny_dataset, "nominal").set_index("sample_id")
    stored = restored_images(tiny_dataset, "gk-tikhonov", "test", results=tmp_path, progress=False)
    for k, sample in enumerate(examples["sample_ids"]):
        np.testing.assert_array_equal(examples["clean"][k], read_exr(tiny_dataset / index.loc[sample].clean_path))
        np.testing.assert_array_equal(examples["degraded"][k], read_exr(tiny_dataset / index.loc[sample].degraded_path))
        position = int(np.flatnonzero(stored.samples.sample_id == sample)[0])
        np.testing.assert_array_equal(examples["restored"][k], stored.images[position])
