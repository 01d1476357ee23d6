"""The severity ladder: its specs against an independent computation, shared rotations and
splits, FWHMs across from the built ePSFs, the gate, and the table's intervals."""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.compare import gap_closed, paired_difference
from rsobench.dataset.generate import resolve_observation, sample_table
from rsobench.dataset.spec import load_spec
from rsobench.sim.epsf import kernel_fwhm_px
from rsobench.study.engine import Sitting, dataset_card
from rsobench.study.ladder import CLEAN, LADDER_SPECS, RUNGS, Rung, ladder_frame, ladder_stages, write_ladder_tables
from conftest import write_pose_record

REPO = Path(__file__).resolve().parents[2]
ISS_SPAN_M = math.hypot(109.0, 73.0)     # NASA's published size of the station: 109 m (truss) by 73 m


@pytest.fixture(scope="module")
def specs():
    return {spec.name: spec for spec in (load_spec(REPO / "datasets" / f"{name}.toml") for name in LADDER_SPECS)}


def _independent_geometry(spec) -> tuple[float, float]:
    """Range (m) and elevation (deg) from sgp4 and textbook frames: TEME rotated by GMST
    (IAU 1982) into Earth-fixed axes, the observer on the WGS84 ellipsoid; neither polar
    motion nor nutation (metres at this range)."""
    from sgp4.api import Satrec, jday

    when = datetime.fromisoformat(spec.orbit.time.replace("Z", "+00:00")).astimezone(timezone.utc)
    sat = Satrec.twoline2rv(*spec.orbit.tle)
    jd, fr = jday(when.year, when.month, when.day, when.hour, when.minute, when.second + when.microsecond / 1e6)
    error, r_teme, _ = sat.sgp4(jd, fr)
    assert error == 0
    t = ((jd - 2451545.0) + fr) / 36525.0
    gmst = math.radians((67310.54841 + (876600 * 3600 + 8640184.812866) * t + 0.093104 * t**2
                         - 6.2e-6 * t**3) % 86400 / 240.0)
    c, s = math.cos(gmst), math.sin(gmst)
    sat_ecef = np.array([c * r_teme[0] + s * r_teme[1], -s * r_teme[0] + c * r_teme[1], r_teme[2]]) * 1e3
    a, f = 6378137.0, 1 / 298.257223563
    lat, lon, h = (math.radians(spec.observer.latitude_deg), math.radians(spec.observer.longitude_deg),
                   spec.observer.altitude_m)
    e2 = f * (2 - f)
    n = a / math.sqrt(1 - e2 * math.sin(lat) ** 2)
    site = np.array([(n + h) * math.cos(lat) * math.cos(lon), (n + h) * math.cos(lat) * math.sin(lon),
                     (n * (1 - e2) + h) * math.sin(lat)])
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    los = sat_ecef - site
    distance = float(np.linalg.norm(los))
    return distance, math.degrees(math.asin(float(up @ los) / distance))


@pytest.mark.parametrize("name, elevation", [("iss-ladder", 26.2), ("iss-ladder-low", 10.0)])
def test_each_render_is_where_an_independent_computation_puts_it(specs, name, elevation):
    spec = specs[name]
    obs = resolve_observation(spec)
    distance, independent_elevation = _independent_geometry(spec)
    assert obs.range_m == pytest.approx(distance, rel=0.02)
    assert obs.elevation_deg == pytest.approx(independent_elevation, rel=0.02)
    assert obs.elevation_deg == pytest.approx(elevation, abs=0.1)
    assert obs.sunlit
    focal_px = spec.telescope.focal_length_m / (spec.telescope.pixel_pitch_um * 1e-6)
    # the object's size in pixels, as the manifest computes it from the model's box, against
    # the station's published size through the telescope's plate scale
    box = sorted((63.6, 109.31, 74.4))           # the procedural model's bounding box (m), in every manifest
    assert math.hypot(*box[-2:]) * focal_px / obs.range_m == pytest.approx(ISS_SPAN_M * focal_px / distance,
                                                                          rel=0.02)


def test_the_two_renders_share_rotations_and_splits(specs):
    tables = []
    for spec in specs.values():
        tables.append(sample_table(spec, resolve_observation(spec)).drop_duplicates("sample_id")
                      .set_index("sample_id"))
    columns = ["split", "rotation_group", "euler_x", "euler_y", "euler_z", "qw", "qx", "qy", "qz",
               *(f"r{i}{j}" for i in range(3) for j in range(3))]
    pd.testing.assert_frame_equal(tables[0][columns], tables[1][columns])
    assert tables[0].split.value_counts().to_dict() == {"train": 4000, "val": 500, "test": 1000}
    assert tables[0].range_m.iloc[0] < 0.6 * tables[1].range_m.iloc[0]


def test_fwhms_across_come_from_the_built_epsfs(tiny_dataset):
    card = dataset_card(tiny_dataset)
    span = card["geometry"]["object_span_px"]
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert span == pytest.approx(manifest["geometry"]["object_span_px"])
    for name, facts in card["conditions"].items():
        kernel = np.load(tiny_dataset / "psf" / f"{name}.npy")
        assert facts["fwhm_px"] == pytest.approx(kernel_fwhm_px(kernel), rel=1e-4)   # the header keeps 4 decimals
        assert facts["fwhms_across"] == pytest.approx(span / kernel_fwhm_px(kernel), rel=1e-4)


# ----------------------------------------------------------------------------------------
# records on a board, made up with known errors


def _rung_with_records(board: Path, rng, none=1.0, clean=0.7, gk=0.85, seeds=3, images=400) -> Rung:
    rung = Rung("iss-ladder-1.0.0", "r0-50mm")
    base = rng.gamma(2.0, 0.5, size=images)            # per-image difficulty, shared by every input
    for name, level in (("none", none), ("gk-tikhonov", gk), (CLEAN, clean)):
        for seed in range(seeds):
            relative = f"records/{name}/seed{seed}.json"
            write_pose_record(board, relative, level * base + rng.normal(0, 0.05, images) + 0.02 * seed)
            rung.pose.setdefault(name, []).append(relative)
    relative = "records/none/nearest-train.json"
    write_pose_record(board, relative, 0.9 * base + rng.normal(0, 0.05, images))
    rung.nearest["none"] = relative
    return rung


def _bootstrap_loop(rows: list[np.ndarray], statistic, replicates: int, rng) -> np.ndarray:
    """A plain loop: images drawn once for all rows, each row's seeds drawn on their own."""
    n = rows[0].shape[1]
    out = np.empty(replicates)
    for b in range(replicates):
        images = rng.integers(0, n, n)
        means = [row[rng.integers(0, len(row), len(row))][:, images].mean() for row in rows]
        out[b] = statistic(*means)
    return out


def test_the_table_headroom_and_gap_closed_match_a_direct_computation(tmp_path):
    rng = np.random.default_rng(7)
    rung = _rung_with_records(tmp_path, rng)
    frame = ladder_frame(tmp_path, [rung])
    row = frame.iloc[0]
    m = {name: np.stack([pd.read_parquet((tmp_path / p).with_suffix(".parquet")).angular_error.to_numpy()
                         for p in rung.pose[name]]) for name in ("none", "gk-tikhonov", CLEAN)}
    assert row.none_mean == pytest.approx(m["none"].mean())
    assert row.none_seed_std == pytest.approx(m["none"].mean(axis=1).std(ddof=1))
    assert row.headroom == pytest.approx(m[CLEAN].mean() - m["none"].mean())
    direct = paired_difference(m[CLEAN], m["none"])
    assert (row.headroom_low, row.headroom_high) == pytest.approx((direct.low, direct.high))
    assert row.headroom_verdict == "helps"
    share = (m["none"].mean() - m["gk-tikhonov"].mean()) / (m["none"].mean() - m[CLEAN].mean())
    assert row["gk-tikhonov_gap"] == pytest.approx(share)
    loop = _bootstrap_loop([m["none"], m["gk-tikhonov"], m[CLEAN]], lambda n, v, c: (n - v) / (n - c), 3000,
                           np.random.default_rng(1))
    low, high = np.quantile(loop, [0.025, 0.975])
    width = high - low
    assert row["gk-tikhonov_gap_low"] == pytest.approx(low, abs=0.1 * width)
    assert row["gk-tikhonov_gap_high"] == pytest.approx(high, abs=0.1 * width)
    assert row["gk-tikhonov_gap_low"] < share < row["gk-tikhonov_gap_high"]
    lookup = pd.read_parquet(tmp_path / "records/none/nearest-train.parquet").angular_error.to_numpy()[None]
    assert row.learned_vs_lookup_none_mean == pytest.approx(m["none"].mean() - lookup.mean())
    assert row.learned_vs_lookup_none_median == pytest.approx(np.median(m["none"]) - np.median(lookup))
    assert row.learned_vs_lookup_none_median_low < row.learned_vs_lookup_none_median < \
        row.learned_vs_lookup_none_median_high
    loop = _bootstrap_loop([m[CLEAN], m["none"]], lambda c, n: c - n, 3000, np.random.default_rng(2))
    assert direct.low == pytest.approx(np.quantile(loop, 0.025), abs=0.1 * (direct.high - direct.low))


def test_no_headroom_no_gap_and_the_table_files(tmp_path):
    rung = _rung_with_records(tmp_path, np.random.default_rng(3), none=1.0, clean=1.0, gk=1.0, images=60)
    markdown = write_ladder_tables(tmp_path, [rung], (0, 1, 2))
    row = pd.read_csv(tmp_path / "iss-ladder-test-ladder.csv").iloc[0]
    assert row.headroom_verdict == "no measurable difference"
    assert "no measurable difference" in markdown and "pending" in markdown    # unet, gk-unet: no records
    assert (tmp_path / "iss-ladder-test-ladder.png").stat().st_size > 10_000
    direct = gap_closed(np.ones((2, 5)), np.ones((2, 5)), np.ones((2, 5)))
    assert math.isnan(direct.share)


def test_the_recovery_cells_give_the_mean_and_the_median_of_the_records(tmp_path):
    from rsobench.bench.metrics import summarize

    rng = np.random.default_rng(5)
    rung = _rung_with_records(tmp_path, rng, images=50)
    per_image = {}
    for method in ("none", "gk-tikhonov"):
        mse = rng.lognormal(-7, 0.5, 50)
        mse[3] = 2.5                                    # one saturated glint sets the mean
        per_image[method] = mse
        relative = f"records/recovery/{method}.json"
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text(json.dumps({"metrics": {
            "mse_footprint": summarize(mse), "ssim_footprint": summarize(1 - mse), "samples": 50}}))
        rung.recovery[method] = relative
    markdown = write_ladder_tables(tmp_path, [rung], (0, 1, 2))
    row = pd.read_csv(tmp_path / "iss-ladder-test-ladder.csv").iloc[0]
    for method, mse in per_image.items():
        assert row[f"mse_fp_{method}"] == pytest.approx(mse.mean())
        assert row[f"mse_fp_median_{method}"] == pytest.approx(np.median(mse))
        assert row[f"ssim_fp_{method}"] == pytest.approx(1 - mse.mean())
        assert f"{mse.mean():.3e}; {np.median(mse):.3e} ({1 - mse.mean():.4f})" in markdown
    assert math.isnan(row["mse_fp_median_unet"])


def test_recovery_pose_stages_join_only_rungs_with_headroom(tmp_path, specs):
    from rsobench.study.studies import get_study

    sitting = Sitting(get_study("ladder"), tmp_path, tmp_path / "cache", (0, 1, 2))
    keys = [s.key for s in ladder_stages(sitting, specs)]
    assert not [k for k in keys if "/gk-tikhonov/" in k and k.startswith("train/")]
    assert len([k for k in keys if k.startswith("train/") and "/resnet18-svd/none/" in k]) == 3 * len(RUNGS)
    assert len([k for k in keys if k.startswith("train/") and "/resnet18-svd/clean/" in k]) == 3 * len(LADDER_SPECS)
    assert [k for k in keys if "/recipe/" in k] == [f"train/iss-ladder-1.0.0/r0-105mm/recipe/{row}/seed{seed}"
                                                    for row in ("no-shift", "budget-4x") for seed in (0, 1, 2)]
    # made-up headroom records on the second rung: clean well below none for every seed
    stages = {s.key: s for s in ladder_stages(sitting, specs)}
    rng = np.random.default_rng(0)
    base = rng.gamma(2.0, 0.5, 1000)
    for key, stage in stages.items():
        if key.startswith("train/iss-ladder-1.0.0/r0-50mm/resnet18-svd/none/") or (
                key.startswith("train/iss-ladder-1.0.0/r0-105mm/resnet18-svd/clean/")):
            level = 0.6 if "/clean/" in key else 1.0
            write_pose_record(tmp_path, next(o for o in stage.outputs if o.endswith(".json")),
                        level * base + rng.normal(0, 0.05, 1000))
    keys = [s.key for s in ladder_stages(sitting, specs)]
    gated = [k for k in keys if k.startswith("train/") and any(f"/resnet18-svd/{v}" in k for v in
                                                                ("gk-tikhonov", "unet-cpu", "gk-unet-cpu"))]
    assert len(gated) == 9 and all(k.startswith("train/iss-ladder-1.0.0/r0-50mm/") for k in gated)
    stages = {s.key: s for s in ladder_stages(sitting, specs)}
    def restoring(key: str) -> tuple:
        return tuple(p for p in stages[key].prepare if p[0].startswith("results:"))

    restorations = {restoring(k) for k in gated}                    # one a variant, its 3 seeds share it
    assert {p[0][2] for p in restorations} == {"restore:gk-tikhonov", "restore:unet", "restore:gk-unet"}
    assert len(restorations) == 3 and all(len(p) == 2 for p in restorations)          # its train and val splits
    assert not any(restoring(k) for k in keys if "/resnet18-svd/none/" in k or "/resnet18-svd/clean/" in k)
    assert all(stages[k].prepare[0][0].startswith("data:") for k in gated)          # the dataset, where the cache lacks it


def test_the_table_shows_the_seeds_in_the_board_so_far(tmp_path):
    rung = _rung_with_records(tmp_path, np.random.default_rng(5), images=50)
    for relative in rung.pose["none"][1:] + rung.pose[CLEAN][2:]:          # seed 0 of none, seeds 0-1 of clean
        (tmp_path / relative).unlink()
    row = ladder_frame(tmp_path, [rung]).iloc[0]
    assert row.none_seeds == 1 and row.clean_seeds == 2 and math.isfinite(row.none_mean)
    assert math.isfinite(row.nearest_none_mean) and math.isfinite(row.headroom)


def test_the_learning_table_against_the_lookup_matches_a_direct_computation(tmp_path):
    from rsobench.bench.compare import median_difference
    from rsobench.study.ladder import LOOKUP_ROWS, learning_frame, learning_markdown

    rng = np.random.default_rng(11)
    base = rng.gamma(2.0, 0.3, 300)
    rows, m = {}, {}
    for name, level, samples in (("preset", 1.0, 40_000), ("budget-4x", 0.5, 160_000), ("no-shift", 0.9, 40_000)):
        seeds = 1 if name == "no-shift" else 3
        for seed in range(seeds):
            relative = f"records/{name}/seed{seed}.json"
            errors = level * base + rng.normal(0, 0.03, base.size) + 0.01 * seed
            write_pose_record(tmp_path, relative, errors)
            record = json.loads((tmp_path / relative).read_text())
            record["checkpoint"] = {"budget": {"samples_seen": samples, "epochs": samples // 4000,
                                               "train_seconds": 60.0 * (seed + 1)}}
            (tmp_path / relative).write_text(json.dumps(record))
            rows.setdefault(name, []).append(relative)
            m.setdefault(name, []).append(errors)
    rows["budget-4x"].append("records/budget-4x/seed3.json")           # not in the board yet: left out
    write_pose_record(tmp_path, "records/nearest.json", 0.7 * base)
    frame = learning_frame(tmp_path, rows, "records/nearest.json").set_index("row")
    m = {name: np.stack(errors) for name, errors in m.items()}
    lookup = 0.7 * base[None]
    assert list(frame.index) == ["preset", "budget-4x", "no-shift", "nearest-train"]
    four = frame.loc["budget-4x"]
    assert four.seeds == 3 and four.samples_seen == 160_000 and four.train_minutes == pytest.approx(2.0)
    assert four["mean"] == pytest.approx(m["budget-4x"].mean())
    assert four.seed_std == pytest.approx(m["budget-4x"].mean(axis=1).std(ddof=1))
    assert four["median"] == pytest.approx(np.median(m["budget-4x"]))
    direct = paired_difference(m["budget-4x"], lookup)
    assert (four.vs_lookup_mean, four.vs_lookup_mean_low, four.vs_lookup_mean_high) == pytest.approx(
        (direct.mean, direct.low, direct.high))
    assert four.vs_lookup_mean_verdict == "helps" and frame.loc["preset"].vs_lookup_mean_verdict == "hurts"
    direct = median_difference(m["preset"], lookup)
    assert frame.loc["preset"].vs_lookup_median == pytest.approx(np.median(m["preset"]) - np.median(lookup))
    assert frame.loc["preset"].vs_lookup_median_low == pytest.approx(direct.low)
    assert four.vs_preset == pytest.approx(m["budget-4x"].mean() - m["preset"].mean())
    assert four.vs_preset_verdict == "helps" and frame.loc["preset"].vs_preset_verdict == "-"
    assert math.isnan(frame.loc["no-shift"].seed_std)
    assert frame.loc["nearest-train"]["mean"] == pytest.approx(lookup.mean())
    text = learning_markdown(frame.reset_index(), "iss-ladder-1.0.0/r0-105mm")
    assert "| budget-4x | " + dict((r, w) for r, w, _, _ in LOOKUP_ROWS)["budget-4x"] in text
    assert "learned better" in text and "lookup better" in text
    assert learning_frame(tmp_path, rows, "records/missing.json").empty


def test_the_main_leaderboard_shares_the_nominal_rungs_stages_with_the_ladder(tmp_path, specs):
    """The leaderboard copies what the ladder ran (and the reverse): the stages both declare
    must have the same keys and the same outputs, or a borrow finds nothing."""
    from rsobench.study.studies import get_study

    board = get_study("leaderboard")
    assert "leaderboard/ladder" in board.borrows and "leaderboard" in get_study("ladder").borrows
    main = {s.key: s for s in board.stages(Sitting(board, tmp_path / "main", tmp_path / "cache", (0, 1, 2)))}
    ladder = {s.key: s for s in ladder_stages(Sitting(get_study("ladder"), tmp_path / "ladder", tmp_path / "cache",
                                                      (0, 1, 2)), specs)}
    shared = sorted(k for k in set(main) & set(ladder) if not main[k].inputs)
    nominal = "iss-ladder-1.0.0/r0-105mm"
    expected = ([f"train/{nominal}/resnet18-svd/{v}/" for v in ("none", CLEAN)]
                + [f"evaluate/{nominal}/nearest-train/{v}/" for v in ("none", CLEAN)]
                + [f"restore/{nominal}/{m}" for m in ("none", "gk-tikhonov", "unet-cpu", "gk-unet-cpu")]
                + [f"train/{nominal}/{m}-cpu" for m in ("unet", "gk-unet")])
    for prefix in expected:
        assert any(k.startswith(prefix) for k in shared), prefix
    assert len([k for k in shared if "/resnet18-svd/" in k]) == 6          # none and clean, 3 seeds each
    for key in shared:                        # the same files, and the same budget (epochs are not in a label)
        assert (main[key].outputs, main[key].units, main[key].what) == (
            ladder[key].outputs, ladder[key].units, ladder[key].what), key
    assert {s.split("/")[2] for s in main if s.startswith(("train/", "evaluate/", "restore/"))} == {"r0-105mm"}
