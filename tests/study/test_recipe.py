"""The pose recipe (rsobench.study.recipe): rows aggregate their seeds; a row trains, is
scored on val and test under its own folder, and the table is built from the board."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from rsobench.dataset.spec import find_spec, load_spec
from rsobench.study import recipe
from rsobench.study.engine import Sitting, Study, run_study
from rsobench.study.studies import recipe_stages


def _script():
    return recipe


def test_recipe_rows_are_the_mean_and_std_over_their_seeds():
    script = _script()
    runs = pd.DataFrame({"row": ["lookahead"] * 3 + ["preset"] * 3, "seed": [0, 1, 2] * 2,
                         "epochs": [20] * 3 + [50] * 3, "samples_seen": [16000] * 3 + [40000] * 3,
                         "train_minutes": [4.0, 5.0, 6.0, 9.0, 10.0, 11.0],
                         "mean": [0.9, 1.0, 1.1, 0.5, 0.6, 0.7], "median": [0.6, 0.7, 0.8, 0.3, 0.4, 0.5],
                         "acc_30deg": [0.5, 0.4, 0.3, 0.7, 0.6, 0.5]})
    reference = {"row": "nearest-train", "varies": "template", "settings": "-", "mean": 0.648, "median": 0.269,
                 "acc_30deg": 0.77}
    table = script.recipe_table(runs, reference)
    assert list(table.row) == ["preset", "lookahead", "nearest-train"]           # the order of ROWS
    preset = table.iloc[0]
    assert (preset["mean"], preset.mean_std, preset["median"]) == pytest.approx((0.6, np.std([0.5, 0.6, 0.7],
                                                                                             ddof=1), 0.4))
    assert (preset.seeds, preset.epochs, preset.train_minutes) == (3, 50, pytest.approx(10.0))
    assert table.iloc[1].settings == '{"lookahead_alpha": 0.5}'
    text = script.recipe_markdown(table, "title", {"lr": 3e-4})
    assert "| preset | the preset (50 epochs) | - | 3 | 50 | 40,000 | 10.0 | 0.600 | 0.100 | 0.400 | 60% | - | - | - | - |" in text
    assert "| nearest-train | template | - | - | - | - | - | 0.648 | - | 0.269 | 77% | - | - | - | - |" in text
    with_val = script.recipe_table(runs.assign(val_mean=[1.0, 1.1, 1.2, 0.6, 0.7, 0.8]), None)
    assert with_val.val_mean.tolist() == pytest.approx([0.7, 1.1])


def test_every_row_is_a_valid_setting_of_the_preset():
    from rsobench.learn.train import train_settings

    script = _script()
    names = [name for name, _, _ in script.ROWS]
    assert len(names) == len(set(names)) and names[:2] == ["preset", "epochs-20"]
    preset_epochs = train_settings(script.METHOD).epochs
    for name, _, params in script.ROWS:
        params, epochs, batch_size, at_test = script.row_settings(name, params)
        settings = train_settings(script.METHOD, params, epochs, batch_size)
        scores_the_preset = name == "preset" or (at_test and not params)      # a prediction row: the preset's runs
        named = dict(next(row for row in script.ROWS if row[0] == name)[2]).get("epochs")
        assert settings.epochs == (preset_epochs if scores_the_preset else named or script.ABLATION_EPOCHS)
        assert set(at_test) <= set(script.EVALUATION_PARAMS)


def test_paired_difference_to_the_reference_row_is_the_mean_over_images_and_seeds(tmp_path):
    script = _script()
    rng = np.random.default_rng(0)
    errors = {"epochs-20": rng.uniform(0.5, 1.5, size=(3, 40))}
    errors["no-shift"] = errors["epochs-20"] - 0.3 + rng.normal(0, 0.01, size=(3, 40))      # lower on every image
    errors["lookahead"] = errors["epochs-20"] + rng.normal(0, 0.5, size=(3, 40))            # noise about it
    lines = []
    for row, matrix in errors.items():
        for seed, per_image in enumerate(matrix):
            record = tmp_path / f"{row}-{seed}.json"
            pd.DataFrame({"sample_id": np.arange(40), "angular_error": per_image}).to_parquet(record.with_suffix(".parquet"))
            lines.append({"row": row, "seed": seed, "epochs": 20, "record": str(record)})
    paired = script.paired_to_reference(pd.DataFrame(lines)).set_index("row")
    assert set(paired.index) == {"no-shift", "lookahead"}        # epochs-20's reference, the preset, did not run
    assert (paired.loc["no-shift", "against"], paired.loc["no-shift", "verdict"]) == ("epochs-20", "better")
    assert paired.loc["no-shift", "difference"] == pytest.approx((errors["no-shift"] - errors["epochs-20"]).mean())
    assert paired.loc["no-shift", "high"] < 0
    assert paired.loc["lookahead", "low"] < paired.loc["lookahead", "difference"] < paired.loc["lookahead", "high"]
    assert script.compared_with("preset-no-shift", 50) == "preset" and script.compared_with("epochs-20", 20) == "preset"


def test_a_recipe_study_trains_its_rows_in_their_own_folders_and_tables_them(tiny_dataset, tmp_path):
    rows = [("preset", "the preset", {"epochs": 1}), ("no-shift", "no shift", {"epochs": 1, "jitter_px": 0})]
    study = Study("recipe-test", "two rows", "unused", (0,), lambda sitting: recipe_stages((0,), rows, "iss-tiny"))
    cache = tmp_path / "cache"
    shutil.copytree(tiny_dataset, cache / "data" / tiny_dataset.name)
    sitting = Sitting(study, tmp_path / "board", cache, (0,), "cpu", progress=False, echo=lambda _: None)
    result = run_study(study, sitting)
    assert len(result.ran) == 6          # the dataset card, two rows, nearest-train, the table, the report
    for row in ("preset", "no-shift"):
        for split in ("val", "test"):
            assert list((tmp_path / "board" / "records" / row / "iss-tiny-1.0.0" / "nominal" / split).rglob("*.json"))
    table = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-pose-recipe.csv")
    assert list(table.row) == ["preset", "no-shift", "nearest-train"]
    runs = recipe.recipe_runs(tmp_path / "board", load_spec(find_spec("iss-tiny")), ["preset", "no-shift"], (0,))
    record = json.loads(next((tmp_path / "board" / "records" / "no-shift").rglob("test/pose/none/*.json")).read_text())
    assert runs.set_index("row").loc["no-shift", "mean"] == record["metrics"]["angular_error"]["mean"]
    assert table.set_index("row").loc["no-shift", "mean"] == pytest.approx(record["metrics"]["angular_error"]["mean"])
    assert table.set_index("row").loc["no-shift", "against"] == "preset"
