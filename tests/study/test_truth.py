"""The render-noise study: its stages (the ladder's screen and recovery rows on 1.1.0, each
dataset's stages after its render) and its comparison table against a direct computation
on made-up records of two boards."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.compare import paired_difference
from rsobench.dataset.spec import load_spec
from rsobench.methods.store import CLEAN
from rsobench.study.engine import Sitting
from rsobench.study.ladder import LADDER_SPECS, Rung
from rsobench.study.truth import TRUTH_SPECS, truth_frame, truth_stages, write_truth_tables

REPO = Path(__file__).resolve().parents[2]


def _specs(names):
    return {spec.name: spec for spec in (load_spec(REPO / "datasets" / f"{n}.toml") for n in names)}


def test_the_stages_screen_and_recovery_on_the_new_renders(tmp_path):
    from rsobench.study.studies import get_study

    sitting = Sitting(get_study("ladder-truth"), tmp_path, tmp_path / "cache", (0, 1, 2))
    stages = truth_stages(sitting, _specs(TRUTH_SPECS), _specs(LADDER_SPECS), tmp_path / "old")
    keys = [s.key for s in stages]
    assert all("1.0.0" not in k for k in keys)
    assert len([k for k in keys if k.startswith("train/") and "/resnet18-svd/none/" in k]) == 3 * 5
    assert len([k for k in keys if k.startswith("train/") and "/resnet18-svd/clean/" in k]) == 3 * 2
    assert not [k for k in keys if "/recipe/" in k or ("/resnet18-svd/gk-" in k) or "/resnet18-svd/unet" in k]
    assert len([k for k in keys if k.startswith("train/") and k.endswith("unet-cpu")]) == 2 * 5
    # each dataset's stages follow its render, so a sitting works on the first while the second waits
    low = keys.index("dataset/iss-ladder-low-1.1.0")
    assert keys[0] == "dataset/iss-ladder-1.1.0"
    assert all("iss-ladder-low-1.1.0" not in k for k in keys[:low])
    assert all("iss-ladder-low-1.1.0" in k for k in keys[low:-2])
    assert keys[-2:] == ["table/truth", "report/study"]


def _write(board: Path, relative: str, columns: dict) -> None:
    path = board / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"sample_id": np.arange(len(next(iter(columns.values())))), **columns}).to_parquet(
        path.with_suffix(".parquet"))
    path.write_text(json.dumps({"results_file": path.with_suffix(".parquet").name, "metrics": {}}))


def _boards(tmp_path: Path, images: int = 300):
    """Two boards of one rung: on the new renders the clean input helps more (headroom -0.30
    against -0.10) and gk-tikhonov's MSE falls further below none's."""
    rng = np.random.default_rng(11)
    base = rng.gamma(2.0, 0.5, images)
    rungs = {}
    for side, dataset_id, clean, floor in (("old", "iss-ladder-1.0.0", 0.9, 4e-4), ("new", "iss-ladder-1.1.0", 0.7, 1e-4)):
        board, rung = tmp_path / side, Rung(dataset_id, "r0-50mm")
        for name, level in (("none", 1.0), (CLEAN, clean)):
            for seed in range(3):
                relative = f"records/{dataset_id}/{name}/seed{seed}.json"
                _write(board, relative, {"angular_error": level * base + rng.normal(0, 0.05, images)})
                rung.pose.setdefault(name, []).append(relative)
            relative = f"records/{dataset_id}/{name}/nearest.json"
            _write(board, relative, {"angular_error": 0.8 * base + rng.normal(0, 0.05, images)})
            rung.nearest[name] = relative
        hard = rng.lognormal(-7, 0.4, images)
        for method, factor in (("none", 1.0), ("gk-tikhonov", 0.6 if side == "old" else 0.4)):
            mse = factor * hard + floor
            relative = f"records/{dataset_id}/recovery/{method}.json"
            _write(board, relative, {"mse_footprint": mse, "psnr_footprint": -10 * np.log10(mse),
                                     "ssim_footprint": 1 - 100 * mse})
            rung.recovery[method] = relative
        rungs[side] = rung
    return rungs


def _matrix(board: Path, paths: list[str], column: str = "angular_error") -> np.ndarray:
    return np.stack([pd.read_parquet((board / p).with_suffix(".parquet"))[column].to_numpy() for p in paths])


def test_the_comparison_matches_a_direct_computation(tmp_path):
    rungs = _boards(tmp_path)
    frame = truth_frame(tmp_path / "new", [rungs["new"]], tmp_path / "old", [rungs["old"]])
    pose = frame[frame.kind == "pose"].iloc[0]
    new, old = tmp_path / "new", tmp_path / "old"
    m = {(side, name): _matrix(b, r.pose[name]) for side, b, r in (("new", new, rungs["new"]), ("old", old, rungs["old"]))
         for name in ("none", CLEAN)}
    assert pose.rung == "iss-ladder/r0-50mm" and pose.preset_images == pose.nearest_images == 300
    assert pose.preset_clean_old == pytest.approx(m[("old", CLEAN)].mean())
    direct = paired_difference(m[("new", CLEAN)], m[("old", CLEAN)])
    assert (pose.preset_clean_change, pose.preset_clean_change_low) == pytest.approx((direct.mean, direct.low))
    headroom = {side: m[(side, CLEAN)].mean() - m[(side, "none")].mean() for side in ("old", "new")}
    assert pose.preset_gap_old == pytest.approx(headroom["old"]) and pose.preset_gap_new == pytest.approx(headroom["new"])
    assert pose.preset_gap_change == pytest.approx(headroom["new"] - headroom["old"])
    assert pose.preset_gap_change_high < 0 and pose.preset_gap_change_verdict == "helps"    # more headroom
    # the change's interval against a plain loop over the same two-level bootstrap
    rng, loop = np.random.default_rng(3), []
    rows = [m[("new", CLEAN)], m[("new", "none")], m[("old", CLEAN)], m[("old", "none")]]
    for _ in range(2000):
        images = rng.integers(0, 300, 300)
        means = [row[rng.integers(0, 3, 3)][:, images].mean() for row in rows]
        loop.append(means[0] - means[1] - means[2] + means[3])
    width = pose.preset_gap_change_high - pose.preset_gap_change_low
    assert pose.preset_gap_change_low == pytest.approx(np.quantile(loop, 0.025), abs=0.1 * width)
    gk = frame[(frame.kind == "recovery") & (frame.row == "gk-tikhonov")].iloc[0]
    mse = {side: _matrix(b, [r.recovery[k] for k in ("gk-tikhonov", "none")], "mse_footprint")
           for side, b, r in (("new", new, rungs["new"]), ("old", old, rungs["old"]))}
    assert gk.mse_footprint_change == pytest.approx(mse["new"][0].mean() - mse["old"][0].mean())
    assert gk.mse_footprint_change_verdict == "helps"
    assert gk.mse_ratio_to_none_new == pytest.approx(mse["new"][0].mean() / mse["new"][1].mean())
    assert gk.mse_ratio_to_none_new < gk.mse_ratio_to_none_old                    # the rows separate more
    assert gk.mse_footprint_median_new == pytest.approx(np.median(mse["new"][0]))
    assert gk.mse_footprint_vs_none_change == pytest.approx((mse["new"][0] - mse["new"][1]).mean()
                                                            - (mse["old"][0] - mse["old"][1]).mean())
    markdown = write_truth_tables(new, [rungs["new"]], old, [rungs["old"]])
    assert "| iss-ladder/r0-50mm | gk-tikhonov |" in markdown and (new / "iss-ladder-truth.csv").is_file()
    assert "| iss-ladder/r0-50mm | 300 |" in markdown
    assert "pending" not in markdown


def test_rows_missing_on_either_side_are_left_out(tmp_path):
    """A recovery row missing from either board is left out; the lookup's figures stand where
    its records are in both boards while the preset's are pending."""
    rungs = _boards(tmp_path, images=40)
    (tmp_path / "old" / rungs["old"].pose["none"][0]).unlink()
    (tmp_path / "new" / rungs["new"].recovery["gk-tikhonov"]).unlink()
    frame = truth_frame(tmp_path / "new", [rungs["new"]], tmp_path / "old", [rungs["old"]])
    assert list(frame.row) == ["screen", "none"]
    pose = frame.iloc[0]
    assert "preset_none_old" not in frame.columns and pose.nearest_images == 40
    markdown = write_truth_tables(tmp_path / "new", [rungs["new"]], tmp_path / "old", [rungs["old"]])
    line = next(x for x in markdown.splitlines() if x.startswith("| iss-ladder/r0-50mm | 40 |"))
    assert line.count("pending") == 5 and " -> " in line                 # the preset's five cells; the lookup's
    for side in ("old", "new"):
        for path in (tmp_path / side).rglob("*.json"):
            path.unlink()
    assert "| pending |" in write_truth_tables(tmp_path / "new", [rungs["new"]], tmp_path / "old", [rungs["old"]])
