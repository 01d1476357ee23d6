"""The ladder with the learned preset: the recipe's runs and ladder-truth's recovery rows
are the same stages (borrowed, not run again); every pose model is the learned preset's."""

from __future__ import annotations

from pathlib import Path

import pytest

from rsobench.dataset.spec import load_spec
from rsobench.study.converge import converge_stages
from rsobench.study.engine import Sitting
from rsobench.study.learned import LEARNED_ROW, learned_row, learned_stages, preset_text
from rsobench.study.ladder import LADDER_SPECS, RUNGS
from rsobench.study.studies import get_study
from rsobench.study.truth import TRUTH_SPECS, truth_stages

REPO = Path(__file__).resolve().parents[2]


def _specs(names):
    return {spec.name: spec for spec in (load_spec(REPO / "datasets" / f"{n}.toml") for n in names)}


@pytest.fixture(scope="module")
def specs():
    return _specs(TRUTH_SPECS), _specs(LADDER_SPECS)


def test_the_recipe_s_runs_and_ladder_truth_s_rows_are_the_same_stages(tmp_path, specs):
    new, old = specs
    stages = learned_stages(Sitting(get_study("ladder-learned"), tmp_path / "b", tmp_path / "c", (0, 1, 2)), new, old)
    by_key = {s.key: s for s in stages}
    recipe = [s for s in converge_stages(Sitting(get_study("ladder-recipe"), tmp_path / "r", tmp_path / "c",
                                                 (0, 1, 2)), new)
              if s.key.startswith("train/") and "object_px" in s.what]
    assert len(recipe) == 6 and all(by_key[s.key].outputs == s.outputs for s in recipe)
    truth = {s.key: s for s in truth_stages(Sitting(get_study("ladder-truth"), tmp_path / "t", tmp_path / "c",
                                                    (0, 1, 2)), new, old, tmp_path / "old")}
    shared = [k for k in by_key if k.startswith(("restore/", "evaluate/", "dataset/"))]
    assert shared and all(k in truth and truth[k].outputs == by_key[k].outputs for k in shared)
    pose = [s for s in stages if s.key.startswith("train/") and "resnet18-svd" in s.key]
    assert len(pose) == 3 * (2 + len(RUNGS))          # the screen: each pass's clean model and each rung's none
    row = learned_row()
    assert row.name == LEARNED_ROW and all("object_px=62.0" in s.what and "crop_px=80" in s.what and
                                           s.units == row.samples for s in pose)
    assert stages[-2].key == "table/learned" and stages[-1].key == "report/study"
    assert preset_text(row) == "`resnet18-svd` recipe row `span-tight-3x`: 120,000 training samples, crop_px = 80, " \
                               "object_px = 62"
