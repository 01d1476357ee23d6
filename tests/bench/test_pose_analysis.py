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

MANIFEST = {"name": "iss-synthetic", "version": "1.0.0", "dataset_id": "iss-synthetic-1.0.0", "spec_sha256": "ab" * 32,
            "files": {"clean/000000.exr": "cd" * 32}}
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
            "epoch": settings["epochs"], "best_epoch": 20, "best_val": 0.4, "settings": settings,
            "budget": {"epochs": settings["epochs"], "samples_seen": 800 * settings["epochs"],
                       "train_seconds": 12.0 * settings["epochs"]}}


N_IMAGES = 40
TRUTH = Rotation.random(N_IMAGES, random_state=np.random.default_rng(99)).as_matrix()   # one test split


def write_pose_record(results, name: str, label: str, recovery: str, ckpt: dict | None, seed: int,
                      flips: float, spread: float = 40.0) -> tuple[dict, pd.DataFrame]:
    """A pose record and its Parquet on the test split :data:`TRUTH`: a share ``flips`` of
    half-turns about body z, the rest off by turns up to ``spread`` degrees (``ckpt``
    None: uniform random predictions, the control)."""
    rng = np.random.default_rng(seed)
    if ckpt is None:
        predicted = Rotation.random(N_IMAGES, random_state=rng).as_matrix()
    else:
        turns = [body_turn([0, 0, 1], 179) if rng.random() < flips else
                 body_turn(rng.normal(size=3), rng.uniform(0, spread)) for _ in range(N_IMAGES)]
        predicted = TRUTH @ np.array(turns)
    samples = samples_frame(TRUTH, predicted, failed=np.arange(N_IMAGES) == 0)
    path = record_path(results, MANIFEST["dataset_id"], *SPLIT, "pose", label, recovery)
    write_parquet(path.with_suffix(".parquet"), samples)
    if ckpt is None:
        params = {"seed": seed}
    else:       # what TrainedMethod.params holds: the preset and the settings the run changed
        changed = {k: v for k, v in ckpt["settings"].items() if k not in ("preset", "epochs", "backbone", "weights",
                                                                          "finetune", "crop_px", "lr")}
        defaults = (("seed", 0), ("rotation", "svd"))
        params = {"preset": ckpt["settings"]["preset"],
                  **{k: v for k, v in changed.items() if (k, v) not in defaults}, "checkpoint": "best.pt"}
    record = new_record(MANIFEST, *SPLIT, "pose", name, label, FakePose(params, ckpt))
    oracle = recovery == "clean"
    record.update({"recovery": {"label": recovery, "name": recovery, "params": {}, "oracle": oracle},
                   "oracle": oracle, "inputs": {"noise": "estimated", "kernel": "epsf"},
                   "metrics": {"angular_error": pose_summary(samples.angular_error),
                               "rotation_mse": summarize(samples.rotation_mse),
                               "speed_score": summarize(samples.speed_score)},
                   "samples": N_IMAGES, "failed": int(samples.failed.sum()), "seconds_per_image": 1e-3,
                   "results_file": path.with_suffix(".parquet").name})
    write_record(path, record)
    return record, samples


SEED_LABELS = {0: "resnet18-svd-cpu", 1: "resnet18-svd-cpu-5eed0001", 2: "resnet18-svd-cpu-5eed0002"}


@pytest.fixture(scope="module")
def pose_board(tmp_path_factory):
    """Synthetic records: controls, a learned row of 3 seeds on none and on gk-tikhonov,
    2 seeds on the clean oracle, an ablation run (6d), a transfer result and a frozen
    ResNet50; the leaderboard built from them."""
    tmp = tmp_path_factory.mktemp("board")
    results, board = tmp / "results", tmp / "board"
    records = {}

    def add(name, label, recovery, ckpt, seed, flips, spread=40.0):
        records[label, recovery] = write_pose_record(results, name, label, recovery, ckpt, seed, flips, spread)

    add("random", "random", "none", None, 0, 0)
    add("nearest-train", "nearest-train", "none", None, 1, 0)
    add("nearest-train", "nearest-train", "clean", None, 1, 0)
    for seed, label in SEED_LABELS.items():
        add("resnet18-svd", label, "none", checkpoint(seed=seed), 10 + seed, 0.3)
        add("resnet18-svd", label, "gk-tikhonov", checkpoint("gk-tikhonov", seed=seed), 20 + seed, 0.2)
        if seed < 2:
            add("resnet18-svd", label, "clean", checkpoint("clean", seed=seed), 30 + seed, 0.0, 10.0)
    add("resnet18-svd", "resnet18-svd-cpu-6d000000", "none", checkpoint(rotation="6d"), 40, 0.1)
    add("resnet18-svd", "resnet18-svd-cpu", "unet-cpu", checkpoint(), 50, 0.2)                  # trained on none
    add("resnet50-svd", "resnet50-svd-paper", "gk-unet-cpu",
        checkpoint("gk-unet-cpu", preset="paper", backbone="resnet50", weights="imagenet", crop_px=0), 60, 0.0)
    text = build_leaderboard(results, board)
    return board, records, text


def _means(records, recovery, seeds=(0, 1, 2)):
    return np.array([records[SEED_LABELS[s], recovery][0]["metrics"]["angular_error"]["mean"] for s in seeds])


def test_leaderboard_pose_table_pools_seeds_and_flags_the_oracle(pose_board):
    board, records, text = pose_board
    for suffix in (".md", ".csv", ".tex", "-errors.md", "-errors.csv", "-errors.png", "-ablation.md",
                   "-ablation.csv", "-seeds.md", "-seeds.csv", "-violins.png", "-paired.md", "-paired.csv"):
        assert (board / f"{STEM}-pose{suffix}").is_file(), suffix
    assert (board / f"{STEM}-pose-violins.png").read_bytes()[:4] == b"\x89PNG"

    pose = pd.read_csv(board / f"{STEM}-pose.csv")
    assert list(pose.columns[:4]) == ["method", "recovery", "oracle", "model"]
    assert list(zip(pose.method, pose.recovery)) == [
        ("random", "none"), ("nearest-train", "none"), ("nearest-train", "clean"),
        ("resnet18-svd-cpu", "none"), ("resnet18-svd-cpu", "gk-tikhonov"),
        ("resnet18-svd-cpu (trained on none)", "unet-cpu"), ("resnet18-svd-cpu", "clean"),
        ("resnet50-svd-paper", "gk-unet-cpu")]                  # no hash, no ablation run; the oracle last
    rows = pose.set_index(["method", "recovery"])
    assert list(pose.oracle) == [r == "clean" for r in pose.recovery]
    for recovery, seeds in (("none", (0, 1, 2)), ("gk-tikhonov", (0, 1, 2)), ("clean", (0, 1))):
        row = rows.loc[("resnet18-svd-cpu", recovery)]
        means = _means(records, recovery, seeds)
        assert row.seeds == len(seeds)
        assert row.angular_error == pytest.approx(means.mean())
        assert row.angular_error_seed_std == pytest.approx(np.std(means, ddof=1))
        medians = [records[SEED_LABELS[s], recovery][0]["metrics"]["angular_error"]["median"] for s in seeds]
        assert row.angular_error_median == pytest.approx(np.mean(medians))
    none, gk, clean = (_means(records, r, s).mean() for r, s in (("none", (0, 1, 2)), ("gk-tikhonov", (0, 1, 2)),
                                                                  ("clean", (0, 1))))
    assert rows.loc[("resnet18-svd-cpu", "gk-tikhonov")].gap_closed == pytest.approx((none - gk) / (none - clean))
    assert np.isnan(rows.loc[("resnet18-svd-cpu", "none")].gap_closed)
    assert np.isnan(rows.loc[("resnet18-svd-cpu", "clean")].gap_closed)
    assert "| resnet18-svd-cpu | clean (oracle) |" in text and "never ranked" in text
    assert rows.loc[("resnet50-svd-paper", "gk-unet-cpu")].model == "resnet50, ImageNet frozen, full frame, svd"
    assert rows.loc[("resnet18-svd-cpu (trained on none)", "unet-cpu")].model.endswith("trained on none")


def test_leaderboard_seed_rows_are_the_records_and_aggregate_to_the_main_table(pose_board):
    board, records, _ = pose_board
    seeds = pd.read_csv(board / f"{STEM}-pose-seeds.csv")
    pose = pd.read_csv(board / f"{STEM}-pose.csv").set_index(["method", "recovery"])
    learned = {k: v for k, v in records.items() if v[0]["checkpoint"]}
    assert len(seeds) == len(learned)                # one row per learned record, ablation runs included
    for (method, recovery), group in seeds.groupby(["method", "recovery"]):
        if method.startswith("resnet18-svd-cpu ["):
            continue
        assert group.angular_error.mean() == pytest.approx(pose.loc[(method, recovery)].angular_error)
        assert group.acc_30deg.mean() == pytest.approx(pose.loc[(method, recovery)].acc_30deg)
    row = seeds[(seeds.method == "resnet18-svd-cpu") & (seeds.recovery == "none")].sort_values("seed")
    assert list(row.seed) == [0, 1, 2] and list(row.record_label) == list(SEED_LABELS.values())
    assert list(row.epochs) == [30] * 3 and list(row.train_minutes) == pytest.approx([6.0] * 3)


def test_leaderboard_paired_differences_are_computed_on_the_same_images(pose_board):
    from rsobench.bench.compare import error_matrix, paired_difference, shared_images

    board, records, text = pose_board
    paired = pd.read_csv(board / f"{STEM}-pose-paired.csv")
    got = {(r.method, r.recovery, r.reference): r for r in paired.itertuples()}
    assert set(got) == {("nearest-train", "clean", "none"), ("resnet18-svd-cpu", "gk-tikhonov", "none"),
                        ("resnet18-svd-cpu", "gk-tikhonov", "clean"), ("resnet18-svd-cpu", "clean", "none")}
    variant = [records[SEED_LABELS[s], "gk-tikhonov"][1] for s in (0, 1, 2)]
    reference = [records[SEED_LABELS[s], "none"][1] for s in (0, 1, 2)]
    ids = shared_images(variant, reference)
    assert len(ids) == N_IMAGES - 1                  # image 0 failed
    expected = paired_difference(error_matrix(variant, ids), error_matrix(reference, ids))
    row = got["resnet18-svd-cpu", "gk-tikhonov", "none"]
    assert (row.difference, row.low, row.high) == pytest.approx((expected.mean, expected.low, expected.high))
    assert (row.images, row.seeds, row.reference_seeds, row.verdict) == (39, 3, 3, expected.verdict)
    assert got["resnet18-svd-cpu", "clean", "none"].verdict == "helps"       # the oracle's errors are small
    assert "### Does recovery help pose?" in text


def test_leaderboard_errors_and_ablation_tables(pose_board):
    board, records, text = pose_board
    errors = pd.read_csv(board / f"{STEM}-pose-errors.csv")
    assert len(errors) == len(records)
    for _, row in errors.iterrows():
        assert row.n == N_IMAGES - 1
    flipped = errors[(errors.method == "resnet18-svd-cpu") & (errors.recovery == "none") & (errors.seed == 0)]
    error = records["resnet18-svd-cpu", "none"][1].angular_error.dropna().to_numpy()
    assert flipped.above_150deg.iloc[0] == pytest.approx(np.mean(error > np.radians(150)))
    assert flipped.near_z.iloc[0] == pytest.approx(1.0) and flipped.near_none.iloc[0] == 0   # flips about body z

    ablation = pd.read_csv(board / f"{STEM}-pose-ablation.csv")
    assert list(ablation.rotation) == ["svd", "6d"]
    assert list(ablation.method) == ["resnet18-svd-cpu", "resnet18-svd-cpu [rotation=6d]"]
    assert set(ablation.recovery) == {"none"} and set(ablation.family) == {"resnet18-svd"}
    for _, row in ablation.iterrows():
        label = "resnet18-svd-cpu" if row.rotation == "svd" else "resnet18-svd-cpu-6d000000"
        metrics = records[label, "none"][0]["metrics"]["angular_error"]
        assert (row.angular_error, row.angular_error_median, row.acc_30deg) == pytest.approx(
            (metrics["mean"], metrics["median"], metrics["acc_30deg"]))
    for name in ("Large pose errors", "Pose rotation representation", "Pose seeds"):
        assert f"### {name}: iss-synthetic-1.0.0, nominal, test" in text
    assert text.index("### Pose estimation") < text.index("### Large pose errors") < text.index("### Pose seeds")


def test_gap_closed_only_where_the_oracle_is_measurably_better():
    from rsobench.bench.leaderboard import measurable_gaps

    frame = pd.DataFrame({"method": ["a", "a", "b"], "recovery": ["gk", "clean", "gk"], "gap_closed": [0.5, np.nan, 1.7]})
    paired = pd.DataFrame({"method": ["a", "b"], "recovery": ["clean", "clean"], "reference": ["none", "none"],
                           "verdict": ["helps", "no measurable difference"]})
    out = measurable_gaps(frame, paired)
    assert out.gap_closed.iloc[0] == 0.5 and np.isnan(out.gap_closed.iloc[2])
    assert frame.gap_closed.iloc[2] == 1.7                      # the input is left as it was


def test_the_best_recovery_variant_is_compared_with_each_other_one_on_the_same_images():
    from rsobench.bench.compare import paired_difference
    from rsobench.bench.leaderboard import paired_frame

    rng = np.random.default_rng(7)
    ids = np.arange(50)
    offsets = {"none": 1.0, "gk-tikhonov": 0.8, "unet-cpu": 0.5, "gk-unet-cpu": 0.55, "clean": 0.3}
    groups, samples, errors = {}, {}, {}
    for recovery, offset in offsets.items():
        groups["m", recovery] = []
        errors[recovery] = offset + rng.uniform(0, 0.2, (3, len(ids)))
        for seed in range(3):
            record = {"method": {"label": f"m-{seed}"}, "recovery": {"label": recovery}}
            groups["m", recovery].append(record)
            samples[f"m-{seed}", recovery] = pd.DataFrame({"sample_id": ids, "angular_error": errors[recovery][seed]})
    paired = paired_frame(groups, samples).set_index(["recovery", "reference"])
    against_variants = paired[[r not in ("none", "clean") for r in paired.index.get_level_values("reference")]]
    assert set(against_variants.index) == {("unet-cpu", "gk-tikhonov"), ("unet-cpu", "gk-unet-cpu")}  # the best: unet
    row = paired.loc[("unet-cpu", "gk-unet-cpu")]
    direct = paired_difference(errors["unet-cpu"], errors["gk-unet-cpu"])
    assert (row.difference, row.low, row.high) == pytest.approx((direct.mean, direct.low, direct.high))
    assert row.verdict == direct.verdict
    assert row.difference == pytest.approx(-0.05, abs=0.03) and row.verdict == "helps"
    assert paired.loc[("unet-cpu", "none")].verdict == "helps"
