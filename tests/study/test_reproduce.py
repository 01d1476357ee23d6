"""rsobench reproduce end to end on the tiny grid under both protocols: the plan, the
stages, the report, the learning curve, a resumed run that recomputes nothing, and the
leakage figure against a direct count."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rsobench.study.findings import leakage
from rsobench.study.reproduce import protocol_spec, reproduce
from rsobench.dataset.layout import ROTATION_COLUMNS, load_index
from rsobench.dataset.spec import spec_from_dict
from rsobench.errors import SpecError

from conftest import spec_dict

TINY = dict(seeds=1, device="cpu", progress=False, curve_sizes=(6,), pose_samples=16, unet_samples=16)


def tiny_specs(suffix: str = "") -> dict:
    """The tiny grid under each protocol's split (same renders as iss-tiny)."""
    grouped, random = spec_dict(), spec_dict()
    grouped["name"], random["name"] = f"iss-tiny-grouped{suffix}", f"iss-tiny-random{suffix}"
    random["splits"]["method"] = "random"
    return {"paper": spec_from_dict(random), "rsobench": spec_from_dict(grouped)}


@pytest.fixture(scope="module")
def run(tiny_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("reproduce")
    shutil.copytree(tiny_dataset, root / "cache" / "data" / tiny_dataset.name)     # its renders are reused,
    shutil.copytree(tiny_dataset.parent / ".cache", root / "cache" / "data" / ".cache")     # and its ePSF
    folders = dict(cache=root / "cache", out=root / "board")
    lines: list[str] = []
    result = reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lambda text: lines.extend(text.splitlines()),
                       **folders, **TINY)
    return result, folders, lines


def test_the_plan_comes_first_and_every_stage_runs(run):
    result, folders, lines = run
    assert lines[0].startswith("study paper: the paper's study.") and " 0 of " in lines[1]
    assert any(line.startswith("  pending: ") for line in lines) and any("not run here: resnet50-svd" in line
                                                                         for line in lines)
    random, grouped = "iss-tiny-random-1.0.0", "iss-tiny-grouped-1.0.0"
    records = folders["out"] / "records"
    assert (records / random / "nominal/test/recovery/gk-tikhonov-45fa1575-oracle-noise.json").is_file()
    assert (records / grouped / "nominal/test/recovery/gk-tikhonov.json").is_file()
    assert (folders["out"] / "checkpoints" / random / "nominal/gk-unet-cpu/best.pt").is_file()
    ran = [line for line in lines if line.startswith("[")]
    assert any(f"on none of {grouped}/nominal [rotation=euler]" in line for line in ran)
    curve = [line for line in ran if "[train_samples=6]" in line and " on none of " not in line]
    assert curve, "the learning curve on the best variant, planned once the variants were scored"
    assert not result.done_before and (folders["out"] / "REPORT.md").is_file()


def test_the_report_has_every_claim_and_the_paper_protocol_is_the_papers(run):
    result, folders, _ = run
    report = (folders["out"] / "REPORT.md").read_text()
    claims = report.split("## Claims")[1].split("\n## ")[0]
    rows = [line for line in claims.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit()]
    assert [int(line.split("|")[1]) for line in rows] == list(range(1, 11))
    assert "Table 1" in report and "Table 3" in report and "## Stage times (measured)" in report
    assert "In progress" not in report                  # every planned record is in the board
    board = folders["out"]
    assert (board / "iss-tiny-random-1.0.0-nominal-test-recovery.md").is_file()
    assert (board / "iss-tiny-grouped-1.0.0-nominal-test-pose.md").is_file()
    assert (board / "iss-tiny-grouped-1.0.0-nominal-test-pose-learning-curve.md").is_file()
    pose_main = (board / "iss-tiny-grouped-1.0.0-nominal-test-pose.md").read_text()
    errors = (board / "iss-tiny-grouped-1.0.0-nominal-test-pose-errors.md").read_text()
    assert "| nearest-train | none |" in pose_main and "nearest-train-" not in pose_main   # the curve's are not rows
    assert "| nearest-train [train_samples=6] | none |" in errors       # a control's change named, not hashed
    paper_gk = (board / "iss-tiny-random-1.0.0-nominal-test-recovery.md").read_text()
    assert "-oracle-noise" in paper_gk          # the paper protocol's recoveries get the true noise figure


def test_a_resumed_run_recomputes_nothing_and_a_lost_output_only_its_stage(run, tmp_path):
    result, folders, _ = run
    board = shutil.copytree(folders["out"], tmp_path / "board")
    again = reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lambda line: None, cache=tmp_path / "cache",
                      out=board, **TINY)
    assert again.ran == [] and len(again.done_before) >= len(result.ran)
    (board / "records/iss-tiny-grouped-1.0.0/nominal/test/pose/none/nearest-train.json").unlink()
    lines: list[str] = []
    reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lines.append, plan_only=True, cache=tmp_path / "cache",
              out=board, **TINY)
    todo = [line for line in lines[0].splitlines() if " pending (" in line]
    assert len(todo) == 2 and "nearest-train on none of iss-tiny-grouped-1.0.0/nominal " in todo[0]
    assert "REPORT.md" in todo[1] and "its inputs changed" in todo[1]
    (board / "REPORT.md").unlink()
    tables = reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lambda line: None, tables_only=True,
                       cache=tmp_path / "cache", out=board, **TINY)
    assert tables.ran == ["report/paper"] and (board / "REPORT.md").is_file()
    planned = sum(1 for _ in (folders["out"] / "records").rglob("*.json"))
    assert f"**In progress:** {planned - 1:,} of the {planned:,} records planned" in (board / "REPORT.md").read_text()
    assert not (board / "records/iss-tiny-grouped-1.0.0/nominal/test/pose/none/nearest-train.json").exists()


def test_another_grid_in_the_same_cache_reuses_none_of_its_stages(run, tmp_path):
    result, folders, _ = run
    lines: list[str] = []
    reproduce(("paper", "rsobench"), specs=tiny_specs("-other"), echo=lines.append, plan_only=True,
              cache=folders["cache"], out=tmp_path / "other", **TINY)
    assert " 0 of " in lines[0].splitlines()[1]


def test_the_budgets_and_times_in_the_report_come_from_the_ledger(run):
    result, folders, _ = run
    report = (folders["out"] / "REPORT.md").read_text()
    budgets = report.split("## Training budgets")[1].split("##")[0]
    assert "| rsobench | resnet18-svd (learning curve) |" in budgets and "| paper | unet |" in budgets
    times = report.split("## Stage times (measured)")[1].split("##")[0]
    assert f"| all |  | {len(result.ran) - 1} |" in times          # every stage but the report itself
    record = json.loads((folders["out"] / "records/iss-tiny-grouped-1.0.0/nominal/test/pose/none/"
                         "resnet18-svd-cpu.json").read_text())
    ran = f"{record['checkpoint']['precision_ran']} on cpu"        # what the checkpoint says it trained in
    assert f"| rsobench | resnet18-svd | " in budgets and all(f"| {ran} |" in line for line in budgets.splitlines()
                                                               if line.startswith("| rsobench | resnet18-svd |"))
    sittings = report.split("## Sittings")[1]
    assert "| 1 | " in sittings and f"| {len(result.ran) - 1} | " in sittings and "1 sitting," in sittings


def test_the_learning_curve_says_what_the_random_split_adds_against_a_direct_difference(run):
    import pandas as pd

    _, folders, _ = run
    board = folders["out"]
    stem = board / "iss-tiny-grouped-1.0.0-nominal-test-pose-learning-curve"
    curve = pd.read_csv(stem.with_name(stem.name + ".csv"))
    leaky = curve[curve.split_of == "iss-tiny-random-1.0.0"].set_index("method")
    assert set(leaky.index) == {"resnet18-svd", "nearest-train"}

    def errors(dataset: str, recovery: str, label: str) -> np.ndarray:
        folder = board / "records" / dataset / "nominal/test/pose" / recovery
        record = json.loads((folder / f"{label}.json").read_text())
        return pd.read_parquet(folder / record["results_file"]).angular_error.to_numpy()

    for method, label in (("resnet18-svd", "resnet18-svd-cpu"), ("nearest-train", "nearest-train")):
        direct = (errors("iss-tiny-random-1.0.0", "none-oracle-noise", label).mean()
                  - errors("iss-tiny-grouped-1.0.0", "none", label).mean())
        assert leaky.loc[method, "gain_difference"] == pytest.approx(direct)
        assert leaky.loc[method, "gain_low"] <= direct <= leaky.loc[method, "gain_high"]
    assert "What the random split adds" in stem.with_name(stem.name + ".md").read_text()
    report = (board / "REPORT.md").read_text().split("## The learning curve (rsobench protocol)")[1]
    grouped = curve[curve.split_of == "iss-tiny-grouped-1.0.0"]
    small = grouped[(grouped.method == "resnet18-svd") & (grouped.recovery == "none") & (grouped.train_images == 6)]
    assert f"6: {small.vs_nearest_difference.iloc[0]:+.3f}" in report.split("\n\n")[1]   # the crossing sentence
    assert "What the random split adds" in report


def test_the_leakage_figure_equals_a_direct_count(run):
    _, folders, _ = run
    for name, expect_leak in (("iss-tiny-random-1.0.0", True), ("iss-tiny-grouped-1.0.0", False)):
        index = load_index(folders["cache"] / "data" / name, "nominal")
        train = index[index.split == "train"][ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
        test = index[index.split == "test"][ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
        seen = [any(np.allclose(r, t, atol=1e-6) for t in train) for r in test]
        assert leakage(folders["cache"] / "data" / name) == pytest.approx(np.mean(seen))
        assert leakage(folders["out"] / "datasets" / f"{name}.json") == leakage(folders["cache"] / "data" / name)
        assert (np.mean(seen) > 0) == expect_leak


def test_the_quick_path_board_is_1_0_0_which_1_1_0_changes_only_by_rendering_duplicates_once():
    """The committed 12^3 board was made on iss-paper 1.0.0 (every sample rendered); 1.1.0
    renders each distinct rotation once and is otherwise the same spec."""
    import dataclasses
    from pathlib import Path

    board = Path(__file__).resolve().parents[2] / "leaderboard" / "paper-grid12" / "records"
    for protocol in ("paper", "rsobench"):
        spec = protocol_spec(protocol, 12)
        assert (spec.version, spec.render.duplicates) == ("1.1.0", "once")
        before = dataclasses.replace(spec, version="1.0.0", render=dataclasses.replace(spec.render, duplicates="each"))
        record = next((board / before.dataset_id).rglob("*.json"))
        assert json.loads(record.read_text())["dataset"]["spec_sha256"] == before.sha256() != spec.sha256()


def test_bad_options_are_refused_before_any_work(tmp_path):
    with pytest.raises(SpecError, match="--protocol = 'both': one of paper, rsobench"):
        reproduce(("both",), cache=tmp_path, out=tmp_path, echo=lambda line: None)
    with pytest.raises(SpecError, match="--seeds = 0: an integer from 1 to 100"):
        reproduce(seeds=0, cache=tmp_path, out=tmp_path, echo=lambda line: None)
    with pytest.raises(SpecError, match="--grid = 1: an integer from 2 to 360"):
        protocol_spec("rsobench", 1)
    quick = protocol_spec("paper", 12)
    assert quick.name == "iss-paper-random-grid12" and quick.orientations.steps == (12, 12, 12)
    assert quick.render_sha256() == protocol_spec("rsobench", 12).render_sha256()     # rendered once


def test_the_recovery_variants_get_every_seed_only_where_clean_measurably_helps(tmp_path):
    import json

    import pandas as pd

    from rsobench.study.engine import Sitting
    from rsobench.study.reproduce import paper_study

    specs = tiny_specs()
    study, _ = paper_study(specs, (0, 1, 2), False, 16, 16, (), "paper-test", tmp_path)
    sitting = Sitting(study, tmp_path, tmp_path / "cache", (0, 1, 2))

    def variant_seeds(stages, protocol):
        ds = specs[protocol].dataset_id
        return sorted(s.key for s in stages if s.key.startswith(f"train/{ds}/") and "/resnet18-svd/gk-tikhonov" in s.key)

    stages = study.stages(sitting)
    assert len(variant_seeds(stages, "rsobench")) == 1                  # headroom unknown: seed 0 alone
    rng = np.random.default_rng(0)
    base = rng.gamma(2.0, 0.5, 40)
    for stage in stages:        # made-up records: on rsobench's split clean is well below none for every seed
        ds = specs["rsobench"].dataset_id
        for variant, level in (("none", 1.0), ("clean", 0.5)):
            if stage.key.startswith(f"train/{ds}/") and f"/resnet18-svd/{variant}/" in stage.key \
                    and "train_samples" not in stage.what and "rotation" not in stage.what:
                record = tmp_path / next(o for o in stage.outputs if o.endswith(".json"))
                record.parent.mkdir(parents=True, exist_ok=True)
                pd.DataFrame({"sample_id": np.arange(40), "angular_error": level * base}).to_parquet(
                    record.with_suffix(".parquet"))
                record.write_text(json.dumps({"record_schema_version": 3, "results_file": record.stem + ".parquet"}))
    stages = study.stages(sitting)
    assert len(variant_seeds(stages, "rsobench")) == 3 and len(variant_seeds(stages, "paper")) == 1
