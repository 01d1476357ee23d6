"""The recipe toward a converged pose preset: its stages (the ladder-truth screen's preset
stages borrowed by key, each target's dataset before its runs, the span rows where they
differ from the preset's crop) and its tables against their records."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.compare import paired_difference
from rsobench.dataset.spec import load_spec
from rsobench.study.converge import ROWS, SPAN_PX, TARGETS, converge_stages, write_converge_tables
from rsobench.study.engine import Sitting
from rsobench.study.truth import TRUTH_SPECS, truth_stages

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def specs():
    return {spec.name: spec for spec in (load_spec(REPO / "datasets" / f"{n}.toml") for n in TRUTH_SPECS)}


def test_the_stages_borrow_the_screen_and_run_each_target_after_its_render(tmp_path, specs):
    from rsobench.study.studies import get_study

    sitting = Sitting(get_study("ladder-recipe"), tmp_path, tmp_path / "cache", (0, 1, 2))
    stages = converge_stages(sitting, specs)
    keys = [s.key for s in stages]
    screen = {s.key: s.outputs for s in truth_stages(Sitting(get_study("ladder-truth"), tmp_path, tmp_path / "c",
                                                             (0, 1, 2)), specs, specs, tmp_path / "old")}
    presets = [s for s in stages if s.key.startswith("train/") and "/recipe/" not in s.key and "object_px" not in s.what]
    assert len(presets) == 3 * len(TARGETS)
    assert all(screen.get(s.key) == s.outputs for s in presets)          # the same stages: copied, not trained
    nominal = keys.index("dataset/iss-ladder-1.1.0")         # the 10 deg pass first (ladder-truth's last render)
    assert keys[0] == "dataset/iss-ladder-low-1.1.0" and all("iss-ladder-1.1.0" not in k for k in keys[:nominal])
    assert keys[-2:] == ["table/converge", "report/study"]
    recipe = [k for k in keys if "/recipe/" in k]
    per_target = {name: sum(name in row.datasets for row in ROWS if row.name != "preset" and not row.ladder)
                  for name, _ in TARGETS}
    assert len(recipe) == 3 * sum(per_target.values())
    assert not [k for k in recipe if "iss-ladder-1.1.0" in k and "/span-5x/" in k]       # the preset's crop there
    assert len([k for k in recipe if "iss-ladder-low-1.1.0/r0-105mm/recipe/span-5x/" in k]) == 3
    span = next(s for s in stages if s.key.endswith("recipe/span-tight-5x/seed0"))
    assert "50 epochs" in span.what and span.units == 50 * 4000
    ladder_rows = [s for s in stages if s.key.startswith("train/") and "/recipe/" not in s.key and "object_px" in s.what]
    assert len(ladder_rows) == 3 * len(TARGETS)                   # span-tight-3x: the ladder's own pose stages
    assert all("30 epochs" in s.what and s.units == 30 * 4000 for s in ladder_rows)


def test_span_rows_resample_the_ten_degree_object_to_the_nominal_size(specs):
    nominal = specs["iss-ladder"]
    params = next(row.params for row in ROWS if row.name == "span-5x")
    assert params["object_px"] == SPAN_PX
    from rsobench.dataset.generate import resolve_observation

    ranges = {name: resolve_observation(spec).range_m for name, spec in specs.items()}
    # the nominal object (62.2 px at 733 km) is the span: its crop stays the preset's 96 px
    box = sorted((63.6, 109.31, 74.4))
    focal_px = nominal.telescope.focal_length_m / (nominal.telescope.pixel_pitch_um * 1e-6)
    spans = {name: float(np.hypot(*box[-2:])) * focal_px / r for name, r in ranges.items()}
    assert round(96 * spans["iss-ladder"] / SPAN_PX) == 96
    assert 50 <= round(96 * spans["iss-ladder-low"] / SPAN_PX) <= 58          # ~35 px: a 54 px crop, resampled


def _write_pose(board: Path, relative: str, errors: np.ndarray, samples: int, seconds: float) -> None:
    path = board / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"sample_id": np.arange(errors.size), "angular_error": errors,
                  "failed": np.zeros(errors.size, bool)}).to_parquet(path.with_suffix(".parquet"))
    path.write_text(json.dumps({"results_file": path.with_suffix(".parquet").name,
                                "checkpoint": {"budget": {"samples_seen": samples, "epochs": samples // 4000,
                                                          "train_seconds": seconds}}}))


def test_the_tables_put_each_row_against_the_lookup_as_a_direct_computation(tmp_path, specs):
    rng = np.random.default_rng(3)
    base = rng.gamma(2.0, 0.3, 400)
    tests, matrices = {}, {}
    for row, level, samples in (("preset", 1.0, 40_000), ("budget-5x", 0.4, 200_000)):
        for seed in range(3):
            errors = level * base + rng.normal(0, 0.02, base.size)
            relative = f"records/{row}/seed{seed}.json"
            _write_pose(tmp_path, relative, errors, samples, 600.0 + seed * 60)
            tests.setdefault(row, []).append(relative)
            matrices.setdefault(row, []).append(errors)
    _write_pose(tmp_path, "records/nearest.json", 0.6 * base, 0, 0.0)
    text = write_converge_tables(tmp_path, specs["iss-ladder"], "r0-105mm", tests, "records/nearest.json")
    frame = pd.read_csv(tmp_path / "iss-ladder-1.1.0-r0-105mm-test-converge.csv").set_index("row")
    five = np.stack(matrices["budget-5x"])
    assert frame.loc["budget-5x", "mean"] == pytest.approx(five.mean())
    assert frame.loc["budget-5x", "median"] == pytest.approx(np.median(five))
    assert frame.loc["budget-5x", "vs_lookup_mean"] == pytest.approx(five.mean() - 0.6 * base.mean())
    assert frame.loc["budget-5x", "train_minutes"] == pytest.approx(11.0)
    assert frame.loc["budget-5x", "vs_lookup_mean_verdict"] == "helps"
    assert frame.loc["preset", "vs_lookup_mean_verdict"] == "hurts"
    changes = dict((row.name, row.changes) for row in ROWS)
    assert f"| budget-5x | {changes['budget-5x']} | 3 | 200,000 | 50 | 11.0 |" in text
    against = pd.read_csv(tmp_path / "iss-ladder-1.1.0-r0-105mm-test-converge-against.csv").set_index("row")
    direct = paired_difference(five, np.stack(matrices["preset"]))
    assert list(against.index) == ["budget-5x"] and against.loc["budget-5x", "against"] == "preset"
    assert (against.loc["budget-5x", "mean"], against.loc["budget-5x", "mean_low"]) == pytest.approx(
        (direct.mean, direct.low))
    assert against.loc["budget-5x", "median"] == pytest.approx(np.median(five) - np.median(matrices["preset"]))
    assert "| budget-5x | preset | 3 against 3 | " in text and "better" in text
    empty = write_converge_tables(tmp_path, specs["iss-ladder-low"], "r0-105mm", {}, "records/missing.json")
    assert "no records" in empty
