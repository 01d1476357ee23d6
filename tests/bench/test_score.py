"""rsobench score: predictions made outside rsobench, scored exactly as evaluate scores them."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.evaluate import evaluate
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.bench.score import score
from rsobench.dataset.export import export
from rsobench.dataset.layout import ROTATION_COLUMNS, load_index
from rsobench.errors import SpecError
from rsobench.methods.store import restored_images

from conftest import REPO

PRED = [f"{c}_pred" for c in ROTATION_COLUMNS]


@pytest.fixture(scope="module")
def evaluated(tiny_dataset, tmp_path_factory):
    """nearest-train's own predictions on the test split, and their record."""
    results = tmp_path_factory.mktemp("results")
    result = evaluate("nearest-train", tiny_dataset, out=results, progress=False)
    return results, result.record, pd.read_parquet(result.samples_path)


def _matrix_file(table: pd.DataFrame, path):
    table[["sample_id", *PRED]].rename(columns=dict(zip(PRED, ROTATION_COLUMNS))).to_csv(path, index=False)
    return path


def test_pose_round_trip_equals_evaluate(tiny_dataset, evaluated, tmp_path):
    results, record, table = evaluated
    scored = score(tiny_dataset, _matrix_file(table, tmp_path / "mine.csv"), label="mine", out=results).record
    assert scored["metrics"] == record["metrics"]
    assert scored["method"]["kind"] == "submitted" and scored["method"]["label"] == "mine"
    assert len(scored["method"]["params"]["sha256"]) == 64 and scored["failed"] == 0
    parquet = tmp_path / "mine.parquet"
    table[["sample_id", *PRED]].rename(columns=dict(zip(PRED, ROTATION_COLUMNS))).to_parquet(parquet)
    assert score(tiny_dataset, parquet, label="mine-parquet", out=results).record["metrics"] == record["metrics"]
    # the leaderboard shows the row beside the built-in ones, marked
    build_leaderboard(results, tmp_path / "board")
    pose = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-pose.csv")
    mine = pose[pose.method == "mine"]
    assert len(mine) == 1 and mine.model.iloc[0].startswith("submitted: mine.csv")
    assert mine.angular_error.iloc[0] == pytest.approx(record["metrics"]["angular_error"]["mean"])


def test_quaternions_of_either_sign_euler_angles_and_speedplus_labels(tiny_dataset, tmp_path):
    test = load_index(tiny_dataset, "nominal").query("split == 'test'")
    q = test[["qw", "qx", "qy", "qz"]].to_numpy()
    flips = np.where(np.arange(len(q)) % 2 == 0, 1.0, -1.0)[:, None]
    plus, minus = tmp_path / "plus.csv", tmp_path / "minus.csv"
    pd.DataFrame({"sample_id": test.sample_id, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]}).to_csv(plus)
    pd.DataFrame({"sample_id": test.sample_id, **dict(zip(["qw", "qx", "qy", "qz"], (flips * q).T))}).to_csv(minus)
    a = score(tiny_dataset, plus, label="plus", out=tmp_path).samples_path
    b = score(tiny_dataset, minus, label="minus", out=tmp_path).samples_path
    errors = pd.read_parquet(a).angular_error.to_numpy()
    assert np.array_equal(errors, pd.read_parquet(b).angular_error.to_numpy()) and errors.max() < 1e-6
    euler = tmp_path / "euler.csv"
    test[["sample_id", "euler_x", "euler_y", "euler_z"]].to_csv(euler, index=False)
    assert score(tiny_dataset, euler, label="euler", out=tmp_path).record["metrics"]["angular_error"]["max"] < 1e-6
    exported = export(tiny_dataset, "speedplus", tmp_path / "export", progress=False).folder
    labels = next(exported.rglob("test.json"))
    record = score(tiny_dataset, labels, label="speedplus", out=tmp_path).record
    assert record["samples"] == len(test) and record["metrics"]["angular_error"]["max"] < 1e-6


def test_bad_rows_are_failures_with_their_reason_scored_at_the_worst_value(tiny_dataset, evaluated, tmp_path):
    _, _, table = evaluated
    path = _matrix_file(table, tmp_path / "bad.csv")
    frame = pd.read_csv(path)
    frame.loc[0, "r00"] += 0.5                                  # not orthonormal
    frame.loc[1, ROTATION_COLUMNS] = -frame.loc[1, ROTATION_COLUMNS]      # det -1
    frame.loc[2, "r11"] = np.nan                                # NaN: a failed row, as any other non-rotation
    frame.loc[3, "r02"] = np.inf
    frame.to_csv(path, index=False)
    result = score(tiny_dataset, path, label="bad", out=tmp_path)
    samples = pd.read_parquet(result.samples_path)
    assert result.record["failed"] == 4 and samples.failure.iloc[0].startswith("not a rotation")
    assert samples.failure.iloc[1].startswith("not a rotation") and samples.failed.iloc[1]
    assert list(samples.failure.iloc[2:4]) == ["non-finite values"] * 2
    assert (samples.angular_error.iloc[:4] == np.pi).all() and (samples.rotation_mse.iloc[:4] == 8 / 9).all()
    assert result.record["metrics"]["angular_error"]["n"] == len(samples)                 # every image counts
    assert result.record["metrics_succeeded"]["angular_error"]["n"] == len(samples) - 4   # the second figure
    for name, rows, reason in (("norm", {"qw": 1.5, "qx": 0.0}, "quaternion norm 1.5"),
                               ("zero", {"qw": 0.0, "qx": 0.0}, "quaternion norm 0.0"),
                               ("nan", {"qw": np.nan, "qx": 0.0}, "non-finite values")):
        q = tmp_path / f"{name}.csv"
        pd.DataFrame({"sample_id": table.sample_id, **rows, "qy": 0.0, "qz": 0.0}).to_csv(q, index=False)
        failures = pd.read_parquet(score(tiny_dataset, q, label=name, out=tmp_path).samples_path).failure
        assert failures.str.startswith(reason).all(), (name, failures.iloc[0])
    euler = tmp_path / "euler.csv"
    pd.DataFrame({"sample_id": table.sample_id, "euler_x": np.nan, "euler_y": 0.0, "euler_z": 0.0}).to_csv(euler)
    assert pd.read_parquet(score(tiny_dataset, euler, label="euler-nan", out=tmp_path).samples_path).failed.all()


def test_failing_the_hardest_images_never_ranks_above_answering_them(tiny_dataset, tmp_path):
    from scipy.spatial.transform import Rotation

    from rsobench.bench.compare import error_matrix, paired_difference, shared_images

    test = load_index(tiny_dataset, "nominal").query("split == 'test'")
    truth = test[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    errors = np.linspace(0.05, 1.5, len(test))                  # the last images are the hardest
    turns = Rotation.from_rotvec(errors[:, None] * np.array([[0.0, 0.0, 1.0]])).as_matrix()
    frame = pd.DataFrame((turns @ truth).reshape(-1, 9), columns=ROTATION_COLUMNS)
    frame.insert(0, "sample_id", test.sample_id.to_numpy())
    hardest = frame.sample_id.iloc[-3:].to_numpy()
    frame.to_csv(tmp_path / "answered.csv", index=False)
    spoiled = frame.copy()
    spoiled.loc[spoiled.sample_id.isin(hardest), "r00"] = np.nan
    spoiled.to_csv(tmp_path / "spoiled.csv", index=False)
    frame[~frame.sample_id.isin(hardest)].to_csv(tmp_path / "left-out.csv", index=False)
    full = score(tiny_dataset, tmp_path / "answered.csv", label="answered", out=tmp_path)
    assert full.record["metrics"]["angular_error"]["mean"] == pytest.approx(errors.mean())
    tries = [score(tiny_dataset, tmp_path / "spoiled.csv", label="spoiled", out=tmp_path),
             score(tiny_dataset, tmp_path / "left-out.csv", label="left-out", out=tmp_path, allow_missing=True)]
    reference = pd.read_parquet(full.samples_path)
    best = full.record["metrics"]
    for attempt in tries:
        metrics = attempt.record["metrics"]
        assert metrics["angular_error"]["mean"] > best["angular_error"]["mean"]
        assert metrics["angular_error"]["median"] >= best["angular_error"]["median"]
        assert metrics["angular_error"]["acc_30deg"] <= best["angular_error"]["acc_30deg"]
        assert metrics["rotation_mse"]["mean"] > best["rotation_mse"]["mean"]
        samples = pd.read_parquet(attempt.samples_path)
        ids = shared_images([samples], [reference])
        assert len(ids) == len(reference)                                  # failed rows are in every comparison
        d = paired_difference(error_matrix([samples], ids), error_matrix([reference], ids))
        assert d.mean > 0 and d.verdict != "helps"
        # the mean over the answered images alone, kept as a second, labelled figure, would have ranked it first
        assert attempt.record["metrics_succeeded"]["angular_error"]["mean"] < best["angular_error"]["mean"]


def test_refusals_write_nothing(tiny_dataset, evaluated, tmp_path):
    _, _, table = evaluated
    good = pd.read_csv(_matrix_file(table, tmp_path / "good.csv"))
    train_id = int(load_index(tiny_dataset, "nominal").query("split == 'train'").sample_id.iloc[0])
    cases = {
        "other-split": (good.assign(sample_id=[train_id, *good.sample_id[1:]]), "split train"),
        "other-dataset": (good.assign(sample_id=[10_000, *good.sample_id[1:]]), "not in it"),
        "duplicate": (good.assign(sample_id=[good.sample_id[1], *good.sample_id[1:]]), "more than once"),
        "missing": (good.iloc[1:], "missing"),
        "columns": (good.drop(columns=["r22"]), "exactly one rotation form"),
    }
    out = tmp_path / "results"
    for name, (frame, message) in cases.items():
        path = tmp_path / f"{name}.csv"
        frame.to_csv(path, index=False)
        with pytest.raises(SpecError, match=message):
            score(tiny_dataset, path, label=name, out=out)
    assert not out.exists()
    allowed = score(tiny_dataset, tmp_path / "missing.csv", label="some", out=out, allow_missing=True).record
    assert allowed["failed"] == 1 and allowed["missing"] == 1 and allowed["metrics"]["angular_error"]["n"] == len(good)
    assert allowed["metrics_succeeded"]["angular_error"]["n"] == len(good) - 1
    run = subprocess.run([sys.executable, "-m", "rsobench.cli", "score", str(tmp_path / "duplicate.csv"), "--dataset",
                          str(tiny_dataset), "--task", "pose", "--out", str(tmp_path / "cli")],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "more than once" in run.stderr
    assert not (tmp_path / "cli").exists()


def test_recovery_round_trip_equals_evaluate(tiny_dataset, tmp_path):
    results = tmp_path / "results"
    record = evaluate("gk-tikhonov", tiny_dataset, out=results, progress=False).record
    restored = restored_images(tiny_dataset, "gk-tikhonov", "test", results=results, progress=False)
    ids = restored.samples.sample_id.to_numpy()
    stacked = tmp_path / "stacked"
    stacked.mkdir()
    np.save(stacked / "images.npy", restored.images)
    np.save(stacked / "sample_ids.npy", ids)
    scored = score(tiny_dataset, stacked, task="recovery", label="mine", out=results).record
    assert scored["metrics"] == record["metrics"] and scored["method"]["kind"] == "submitted"
    files = tmp_path / "files"
    files.mkdir()
    for sample_id, image in zip(ids, restored.images):
        np.save(files / f"{sample_id}.npy", image)
    assert score(tiny_dataset, files, task="recovery", label="files", out=results).record["metrics"] == record["metrics"]
    (files / f"{ids[0]}.npy").unlink()
    np.save(files / f"{ids[0]}.npy", restored.images[0][:-1])
    with pytest.raises(SpecError, match="the dataset's shape"):
        score(tiny_dataset, files, task="recovery", label="shape", out=results)
    build_leaderboard(results, tmp_path / "board")
    methods = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-recovery.csv").method
    assert "mine (submitted)" in set(methods) and "gk-tikhonov" in set(methods)
