"""Pose error analysis (error rotations, flip axes, viewing directions, chance) and the
leaderboard's pose tables built from it, on synthetic pose records."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from rsobench.bench.leaderboard import build_leaderboard
from rsobench.bench.metrics import pose_summary, summarize
from rsobench.bench.pose_analysis import (PRED_COLUMNS, azimuth_elevation, chance_cdf, error_figure, error_rotations,
                                          error_summary, large_error_axes, viewing_directions)
from rsobench.bench.records import new_record, record_path, write_record
from rsobench.dataset.layout import ROTATION_COLUMNS
from rsobench.files import write_parquet

MANIFEST = {"name": "iss-synthetic", "version": "1.0.0", "dataset_id": "iss-synthetic-1.0.0", "spec_sha256": "ab" * 32}
SPLIT = ("nominal", "test")
STEM = "iss-synthetic-1.0.0-nominal-test"


def samples_frame(truth: np.ndarray, predicted: np.ndarray, failed=None) -> pd.DataFrame:
    """Per-sample results as ``rsobench evaluate`` writes them for a pose record."""
    n = len(truth)
    failed = np.zeros(n, bool) if failed is None else np.asarray(failed, bool)
    predicted = np.where(failed[:, None, None], np.nan, predicted)
    error = np.full(n, np.nan)
    ok = ~failed
    error[ok] = (Rotation.from_matrix(predicted[ok]).inv() * Rotation.from_matrix(truth[ok])).magnitude()
    frame = pd.DataFrame({"sample_id": np.arange(n), "rotation_group": np.arange(n) % 4, "failed": failed,
                          "failure": np.where(failed, "recovery failed", ""), "angular_error": error,
                          "rotation_mse": ((predicted - truth) ** 2).mean(axis=(1, 2)), "speed_score": error})
    frame[ROTATION_COLUMNS] = truth.reshape(n, 9)
    frame[PRED_COLUMNS] = predicted.reshape(n, 9)
    return frame


def body_turn(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    return Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()


def test_error_rotations_are_the_body_frame_errors():
    rng = np.random.default_rng(0)
    truth, predicted = Rotation.random(6, random_state=rng), Rotation.random(6, random_state=rng)
    samples = samples_frame(truth.as_matrix(), predicted.as_matrix(), failed=[0, 0, 1, 0, 0, 1])
    expected = (predicted.inv() * truth).as_matrix()[[0, 1, 3, 4]]
    np.testing.assert_allclose(error_rotations(samples), expected, atol=1e-12)


def test_a_flip_about_body_y_has_axis_y_and_angle_pi():
    rng = np.random.default_rng(1)
    truth = Rotation.random(5, random_state=rng).as_matrix()
    turns = [body_turn([0, 1, 0], 180), body_turn([0, 1, 0], 179), body_turn([0.1, 1, 0], 175),
             body_turn([0, 0, 1], 5), body_turn([1, 0, 0], 180)]
    samples = samples_frame(truth, truth @ np.array(turns), failed=[0, 0, 0, 0, 1])   # R_est = R F
    axes = large_error_axes(samples)
    assert list(axes.sample_id) == [0, 1, 2]                 # the 5 degree error is small, the x flip failed
    assert list(axes.nearest_axis) == ["y", "y", "y"]
    np.testing.assert_allclose(axes.angle, np.radians([180, 179, 175]), atol=1e-9)
    np.testing.assert_allclose(axes.angle, axes.angular_error, atol=1e-9)
    # E = F^T turns about -y for the 179 degree flip: the sign makes the largest component positive
    np.testing.assert_allclose(axes[["axis_x", "axis_y", "axis_z"]].to_numpy()[:2], [[0, 1, 0]] * 2, atol=1e-7)
    np.testing.assert_allclose(axes.axis_offset_deg, [0, 0, np.degrees(np.arctan(0.1))], atol=1e-5)
    assert large_error_axes(samples, threshold_deg=179.5).sample_id.tolist() == [0]


def test_viewing_direction_is_the_camera_seen_from_the_body():
    truth = np.array([np.eye(3), body_turn([1, 0, 0], 90), body_turn([0, 1, 1], 130)])
    samples = samples_frame(truth, truth, failed=[0, 1, 0])            # every row: the truth is always known
    expected = Rotation.from_matrix(truth).inv().apply([0, 0, -1])
    directions = viewing_directions(samples)
    np.testing.assert_allclose(directions[0], [0, 0, -1])
    np.testing.assert_allclose(directions, expected, atol=1e-12)
    azimuth, elevation = azimuth_elevation([[0, 0, -1], [0, 1, 0], [-1, 0, 0]])
    np.testing.assert_allclose(np.degrees(elevation), [-90, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(azimuth[1:]), [90, 180], atol=1e-12)


def test_chance_cdf_matches_uniform_random_rotations():
    angles = Rotation.random(200_000, random_state=np.random.default_rng(2)).magnitude()
    grid = np.linspace(0, np.pi, 37)
    empirical = (angles[:, None] <= grid).mean(axis=0)
    assert np.abs(chance_cdf(grid) - empirical).max() < 0.005
    assert chance_cdf(0.0) == 0 and chance_cdf(np.pi) == pytest.approx(1) and chance_cdf(4.0) == pytest.approx(1)


def test_error_summary_counts_flips_about_each_body_axis():
    rng = np.random.default_rng(3)
    turns = ([body_turn([1, 0, 0], 178)] * 4 + [body_turn([0, 1, 0], 170)] * 2 + [body_turn([0, 0, 1], 160)]
             + [body_turn([1, 1, 1], 175)] + [body_turn(rng.normal(size=3), 20) for _ in range(10)]
             + [np.eye(3)] * 2)
    truth = Rotation.random(len(turns), random_state=rng).as_matrix()
    samples = samples_frame(truth, truth @ np.array(turns), failed=[0] * 18 + [1, 1])
    summary = error_summary(samples)
    errors = samples.angular_error.dropna().to_numpy()
    assert summary["n"] == 18
    assert summary["above_150deg"] == pytest.approx(8 / 18)
    assert [summary[f"near_{a}"] for a in ("x", "y", "z", "none")] == pytest.approx([4 / 8, 2 / 8, 1 / 8, 1 / 8])
    assert summary["angular_error_median"] == pytest.approx(np.median(errors))
    small = error_summary(samples.iloc[8:])
    assert small["above_150deg"] == 0 and np.isnan(small["near_x"])


def test_error_figure_without_large_errors(tmp_path):
    truth = Rotation.random(8, random_state=np.random.default_rng(4)).as_matrix()
    path = error_figure({"exact after none": samples_frame(truth, truth)}, tmp_path / "e.png", "title")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------- the leaderboard

class FakePose:
    """Stands in for a pose method when making a record: its params and checkpoint."""

    def __init__(self, params: dict, checkpoint_info: dict | None):
        self.params = params
        self.checkpoint_info = checkpoint_info


def checkpoint(input_label: str = "none", **changes) -> dict:
    settings = {"preset": "cpu", "backbone": "resnet18", "weights": "none", "finetune": False, "crop_px": 96,
                "rotation": "svd", "seed": 0, "epochs": 30, "lr": 1e-3, **changes}
    return {"path": "checkpoints/best.pt", "sha256": "0" * 64, "dataset": {k: MANIFEST[k] for k in
                                                                        ("dataset_id", "spec_sha256")},
            "condition": "nominal", "input": {"recovery": {"name": input_label, "params": {}}, "label": input_label},
            "epoch": settings["epochs"], "best_epoch": 20, "best_val": 0.4, "settings": settings}


def write_pose_record(results, name: str, label: str, recovery: str, ckpt: dict | None, seed: int,
                      flips: float) -> tuple[dict, pd.DataFrame]:
    """A pose record and its Parquet: a share ``flips`` of half-turns about body z, the
    rest off by small turns (``ckpt`` None: uniform random predictions, the control)."""
    rng = np.random.default_rng(seed)
    n = 40
    truth = Rotation.random(n, random_state=rng).as_matrix()
    if ckpt is None:
        predicted = Rotation.random(n, random_state=rng).as_matrix()
    else:
        turns = [body_turn([0, 0, 1], 179) if rng.random() < flips else
                 body_turn(rng.normal(size=3), rng.uniform(0, 40)) for _ in range(n)]
        predicted = truth @ np.array(turns)
    samples = samples_frame(truth, predicted, failed=np.arange(n) == 0)
    path = record_path(results, MANIFEST["dataset_id"], *SPLIT, "pose", label, recovery)
    write_parquet(path.with_suffix(".parquet"), samples)
    record = new_record(MANIFEST, *SPLIT, "pose", name, label, FakePose({"seed": seed} if ckpt is None else
                                                                         {"preset": "cpu"}, ckpt))
    record.update({"recovery": {"label": recovery, "name": recovery, "params": {}},
                   "inputs": {"noise": "estimated", "kernel": "epsf"},
                   "metrics": {"angular_error": pose_summary(samples.angular_error),
                               "rotation_mse": summarize(samples.rotation_mse),
                               "speed_score": summarize(samples.speed_score)},
                   "samples": n, "failed": int(samples.failed.sum()), "seconds_per_image": 1e-3,
                   "results_file": path.with_suffix(".parquet").name})
    write_record(path, record)
    return record, samples


def test_leaderboard_pose_tables_errors_ablation_and_seeds(tmp_path):
    results, board = tmp_path / "results", tmp_path / "board"
    runs = {   # (method label, recovery label): record, samples, expected model column
        ("random", "none"): (*write_pose_record(results, "random", "random", "none", None, 0, 0), "-"),
        ("resnet18-svd-cpu", "none"): (*write_pose_record(
            results, "resnet18-svd", "resnet18-svd-cpu", "none", checkpoint(), 1, 0.3),
            "resnet18, random init, crop 96 px, svd"),
        ("resnet18-svd-cpu-6d000000", "none"): (*write_pose_record(
            results, "resnet18-svd", "resnet18-svd-cpu-6d000000", "none", checkpoint(rotation="6d"), 2, 0.1),
            "resnet18, random init, crop 96 px, 6d"),
        ("resnet18-svd-cpu-5eed0001", "none"): (*write_pose_record(
            results, "resnet18-svd", "resnet18-svd-cpu-5eed0001", "none", checkpoint(seed=1, epochs=40), 3, 0.5),
            "resnet18, random init, crop 96 px, svd"),
        ("resnet18-svd-cpu", "gk-tikhonov"): (*write_pose_record(
            results, "resnet18-svd", "resnet18-svd-cpu", "gk-tikhonov", checkpoint(), 4, 0.2),
            "resnet18, random init, crop 96 px, svd, trained on none"),
        ("resnet50-svd-cpu", "gk-unet-cpu"): (*write_pose_record(
            results, "resnet50-svd", "resnet50-svd-cpu", "gk-unet-cpu",
            checkpoint("gk-unet-cpu", backbone="resnet50", weights="imagenet", crop_px=0), 5, 0.0),
            "resnet50, ImageNet frozen, full frame, svd"),
        ("resnet50-svd-cpu-f1e00000", "gk-unet-cpu"): (*write_pose_record(
            results, "resnet50-svd", "resnet50-svd-cpu-f1e00000", "gk-unet-cpu",
            checkpoint("gk-unet-cpu", backbone="resnet50", weights="imagenet", finetune=True, crop_px=0, lr=1e-4),
            6, 0.05), "resnet50, ImageNet fine-tuned, full frame, svd"),
    }
    text = build_leaderboard(results, board)

    for suffix in (".md", ".csv", ".tex", "-errors.md", "-errors.csv", "-errors.png", "-ablation.md",
                   "-ablation.csv", "-seeds.md", "-seeds.csv", "-violins.png"):
        assert (board / f"{STEM}-pose{suffix}").is_file(), suffix
    assert (board / f"{STEM}-pose-errors.png").read_bytes()[:4] == b"\x89PNG"

    pose = pd.read_csv(board / f"{STEM}-pose.csv", keep_default_na=False)
    assert list(pose.columns[:3]) == ["method", "recovery", "model"]
    assert sorted(zip(pose.method, pose.recovery)) == sorted(runs)
    for _, row in pose.iterrows():
        record, _, model = runs[row.method, row.recovery]
        assert row.angular_error == pytest.approx(record["metrics"]["angular_error"]["mean"])
        assert row.model == model
        assert f"| {row.method} | {row.recovery} | {model} |" in text
    assert "Model" in (board / f"{STEM}-pose.tex").read_text()

    errors = pd.read_csv(board / f"{STEM}-pose-errors.csv")
    assert sorted(zip(errors.method, errors.recovery)) == sorted(runs)
    for _, row in errors.iterrows():
        error = runs[row.method, row.recovery][1].angular_error.dropna().to_numpy()
        assert row.n == len(error)
        assert row.above_150deg == pytest.approx(np.mean(error > np.radians(150)))
    flipped = errors.set_index(["method", "recovery"]).loc[("resnet18-svd-cpu", "none")]
    assert flipped.near_z == pytest.approx(1.0) and flipped.near_none == 0      # every flip is about body z

    ablation = pd.read_csv(board / f"{STEM}-pose-ablation.csv")
    assert list(ablation.rotation) == ["svd", "6d"]
    assert list(ablation.method) == ["resnet18-svd-cpu", "resnet18-svd-cpu-6d000000"]
    assert set(ablation.recovery) == {"none"} and set(ablation.family) == {"resnet18-svd"}
    for _, row in ablation.iterrows():
        metrics = runs[row.method, "none"][0]["metrics"]["angular_error"]
        assert (row.angular_error, row.angular_error_median, row.acc_30deg) == pytest.approx(
            (metrics["mean"], metrics["median"], metrics["acc_30deg"]))

    seeds = pd.read_csv(board / f"{STEM}-pose-seeds.csv", dtype={"seed_values": str})
    assert len(seeds) == 1
    means = np.array([runs[label, "none"][0]["metrics"]["angular_error"]["mean"]
                      for label in ("resnet18-svd-cpu", "resnet18-svd-cpu-5eed0001")])
    row = seeds.iloc[0]
    assert (row.family, row.recovery, row.seeds, row.seed_values) == ("resnet18-svd", "none", 2, "0, 1")
    assert row.angular_error == pytest.approx(means.mean())
    assert row.angular_error_std == pytest.approx(np.std(means, ddof=1))
    assert [float(v) for v in row.per_seed_means.split(", ")] == pytest.approx(means, abs=1e-4)

    for name in ("Large pose errors", "Pose rotation representation", "Pose seeds"):
        assert f"### {name}: iss-synthetic-1.0.0, nominal, test" in text
    assert text.index("### Pose estimation") < text.index("### Large pose errors") < text.index("### Pose seeds")
