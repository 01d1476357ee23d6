"""The side-by-side table of two presets' ladders against a direct computation on fixed records."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.compare import paired_difference
from rsobench.methods.store import CLEAN
from rsobench.study.ladder import Rung
from rsobench.study.sidebyside import Preset, side_by_side_frame, write_side_by_side
from conftest import write_pose_record


def _card(board: Path, dataset_id: str, fwhms: dict[str, float]) -> None:
    path = board / "datasets" / f"{dataset_id}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"geometry": {}, "conditions": {c: {"fwhms_across": f} for c, f in fwhms.items()}}))


def _rung(board: Path, dataset_id: str, condition: str, levels: dict[str, float], rng, images=300) -> Rung:
    rung = Rung(dataset_id, condition)
    base = rng.gamma(2.0, 0.5, size=images)
    for name, level in levels.items():
        for seed in range(3):
            relative = f"records/{dataset_id}/{condition}/{name}/seed{seed}.json"
            write_pose_record(board, relative, level * base + rng.normal(0, 0.05, images) + 0.01 * seed)
            rung.pose.setdefault(name, []).append(relative)
    return rung


def _matrix(board: Path, rung: Rung, name: str) -> np.ndarray:
    return np.stack([pd.read_parquet((board / p).with_suffix(".parquet")).angular_error.to_numpy()
                     for p in rung.pose[name]])


def test_each_cell_is_the_paired_difference_of_its_board_s_records(tmp_path):
    rng = np.random.default_rng(11)
    still, learned, old = tmp_path / "still", tmp_path / "learned", tmp_path / "old"
    for board, version in ((still, "1.1.0"), (learned, "1.1.0"), (old, "1.0.0")):
        _card(board, f"iss-ladder-{version}", {"r0-105mm": 24.0, "r0-50mm": 12.0})
    still_rungs = (_rung(still, "iss-ladder-1.1.0", "r0-50mm", {"none": 1.0, CLEAN: 0.8}, rng),
                   _rung(still, "iss-ladder-1.1.0", "r0-105mm", {"none": 0.9, CLEAN: 0.85}, rng))
    old_rungs = (_rung(old, "iss-ladder-1.0.0", "r0-50mm", {"none": 1.0, CLEAN: 0.8, "gk-tikhonov": 0.9}, rng),)
    learned_rungs = (_rung(learned, "iss-ladder-1.1.0", "r0-105mm", {"none": 0.3, CLEAN: 0.3}, rng),
                     _rung(learned, "iss-ladder-1.1.0", "r0-50mm",
                           {"none": 0.5, CLEAN: 0.35, "gk-tikhonov": 0.45, "unet": 0.52}, rng))
    presets = [Preset("still learning", still, still_rungs, "40,000 samples", old, old_rungs),
               Preset("learned", learned, learned_rungs, "converged")]
    frame = side_by_side_frame(presets)
    assert list(zip(frame.rung, frame.preset)) == [
        ("iss-ladder/r0-105mm", "still learning"), ("iss-ladder/r0-105mm", "learned"),
        ("iss-ladder/r0-50mm", "still learning"), ("iss-ladder/r0-50mm", "learned")]      # most FWHMs first

    def line(rung, preset):
        return frame[(frame.rung == rung) & (frame.preset == preset)].iloc[0]

    for preset, board, rungs in (("still learning", still, still_rungs), ("learned", learned, learned_rungs)):
        for rung in rungs:
            row = line(f"iss-ladder/{rung.condition}", preset)
            direct = paired_difference(_matrix(board, rung, CLEAN), _matrix(board, rung, "none"))
            assert row.headroom == pytest.approx(direct.mean)
            assert (row.headroom_low, row.headroom_high) == pytest.approx((direct.low, direct.high))
            assert row.headroom_verdict == direct.verdict
            assert row.none_mean == pytest.approx(_matrix(board, rung, "none").mean())
    row = line("iss-ladder/r0-50mm", "still learning")        # the variants from the other board (1.0.0)
    direct = paired_difference(_matrix(old, old_rungs[0], "gk-tikhonov"), _matrix(old, old_rungs[0], "none"))
    assert row.variants_dataset_id == "iss-ladder-1.0.0" and row.dataset_id == "iss-ladder-1.1.0"
    assert row["gk-tikhonov_vs_none"] == pytest.approx(direct.mean)
    assert (row["gk-tikhonov_vs_none_low"], row["gk-tikhonov_vs_none_high"]) == pytest.approx((direct.low,
                                                                                              direct.high))
    row = line("iss-ladder/r0-50mm", "learned")
    rung = learned_rungs[1]
    for variant in ("gk-tikhonov", "unet"):
        direct = paired_difference(_matrix(learned, rung, variant), _matrix(learned, rung, "none"))
        assert row[f"{variant}_vs_none"] == pytest.approx(direct.mean) and row[f"{variant}_vs_none_verdict"] == \
            direct.verdict
    assert row["gk-tikhonov_vs_none_verdict"] == "helps" and row["unet_vs_none_verdict"] == "hurts"
    assert not np.isfinite(row["gk-unet_vs_none"])
    assert not np.isfinite(line("iss-ladder/r0-105mm", "learned")["gk-tikhonov_vs_none"])

    markdown = write_side_by_side(tmp_path / "side", presets)
    assert (tmp_path / "side.png").stat().st_size > 0
    assert pd.read_csv(tmp_path / "side.csv").shape[0] == 4
    learned_line = next(t for t in markdown.splitlines() if t.startswith("| iss-ladder/r0-50mm | 12.0 | learned |"))
    assert f"{row.headroom:+.3f} [{row.headroom_low:+.3f}, {row.headroom_high:+.3f}] helps" in learned_line
    assert "iss-ladder-1.1.0 (variants: iss-ladder-1.0.0)" in markdown
