"""rsobench reproduce end to end on the tiny grid under both protocols: the plan, the
stages, the report, the learning curve, a resumed run that recomputes nothing, and the
leakage figure against a direct count."""

from __future__ import annotations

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
    shutil.copytree(tiny_dataset, root / "data" / tiny_dataset.name)     # its renders are reused,
    shutil.copytree(tiny_dataset.parent / ".cache", root / "data" / ".cache")     # and its ePSF
    folders = dict(data=root / "data", results=root / "results", checkpoints=root / "ck", out=root / "board")
    lines: list[str] = []
    result = reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lambda text: lines.extend(text.splitlines()),
                       **folders, **TINY)
    return result, folders, lines


def test_the_plan_comes_first_and_every_stage_runs(run):
    result, folders, lines = run
    assert lines[0].startswith("rsobench reproduce: paper, rsobench; seeds 0; device cpu; 0 of ")
    assert any("dataset iss-tiny-random-1.0.0 (the renders reused)" in line for line in lines[:5])
    assert any(line.startswith("  to do: ") for line in lines) and any("not run here: resnet50-svd" in line
                                                                       for line in lines)
    keys = set(result.ran)
    random, grouped = "iss-tiny-random-1.0.0", "iss-tiny-grouped-1.0.0"
    assert {f"{random}/restore/gk-tikhonov/iterations=3", f"{grouped}/restore/gk-tikhonov", f"{random}/train/gk-unet",
            f"{grouped}/train/resnet18-svd/none/rotation=euler/seed0",
            f"{grouped}/evaluate/nearest-train/none/train_samples=6"} <= keys
    best_curve = [k for k in keys if "train_samples=6" in k and "/none/" not in k]
    assert best_curve, "the learning curve on the best variant, planned once the variants were scored"
    assert not result.reused and result.report == folders["out"] / "REPORT.md"


def test_the_report_has_every_claim_and_the_paper_protocol_is_the_papers(run):
    result, folders, _ = run
    report = result.report.read_text()
    rows = [line for line in report.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit()]
    assert [int(line.split("|")[1]) for line in rows] == list(range(1, 11))
    assert "Table 1" in report and "Table 3" in report and "## Stage times (measured)" in report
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


def test_a_resumed_run_recomputes_nothing_and_a_lost_output_only_its_stage(run):
    result, folders, _ = run
    again = reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lambda line: None, **folders, **TINY)
    assert again.ran == [] and len(again.reused) == len(result.ran)
    ledger = (folders["results"] / "reproduce-ledger.json").read_text()
    record = next((folders["results"] / "iss-tiny-grouped-1.0.0").rglob("pose/none/nearest-train.json"))
    record.unlink()
    lines: list[str] = []
    reproduce(("paper", "rsobench"), specs=tiny_specs(), echo=lines.append, plan_only=True, **folders, **TINY)
    todo = [line for line in lines[0].splitlines() if " to do, ~" in line]
    assert len(todo) == 1 and "nearest-train on none " in todo[0] and todo[0].lstrip().startswith("rsobench")
    assert len(ledger) > 1000


def test_another_grid_in_the_same_folders_reuses_none_of_its_stages(run):
    result, folders, _ = run
    other = tiny_specs("-other")
    lines: list[str] = []
    reproduce(("paper", "rsobench"), specs=other, echo=lines.append, plan_only=True, **folders, **TINY)
    assert " 0 of " in lines[0].splitlines()[0]
    stems = {p.name.split("-1.0.0-")[0] for p in folders["out"].glob("*.md") if "-1.0.0-" in p.name}
    assert stems == {"iss-tiny-random", "iss-tiny-grouped"}


def test_the_budgets_and_times_in_the_report_come_from_the_ledger(run):
    result, _, _ = run
    report = result.report.read_text()
    budgets = report.split("## Training budgets")[1].split("##")[0]
    assert "| rsobench | resnet18-svd (learning curve) |" in budgets and "| paper | unet |" in budgets
    times = report.split("## Stage times (measured)")[1].split("##")[0]
    assert f"| all |  | {len(result.ran)} |" in times


def test_the_leakage_figure_equals_a_direct_count(run):
    _, folders, _ = run
    for name, expect_leak in (("iss-tiny-random-1.0.0", True), ("iss-tiny-grouped-1.0.0", False)):
        index = load_index(folders["data"] / name, "nominal")
        train = index[index.split == "train"][ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
        test = index[index.split == "test"][ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
        seen = [any(np.allclose(r, t, atol=1e-6) for t in train) for r in test]
        assert leakage(folders["data"] / name) == pytest.approx(np.mean(seen))
        assert (np.mean(seen) > 0) == expect_leak


def test_bad_options_are_refused_before_any_work(tmp_path):
    with pytest.raises(SpecError, match="--protocol = 'both': one of paper, rsobench"):
        reproduce(("both",), data=tmp_path, results=tmp_path, echo=lambda line: None)
    with pytest.raises(SpecError, match="--seeds = 0: an integer from 1 to 100"):
        reproduce(seeds=0, data=tmp_path, results=tmp_path, echo=lambda line: None)
    with pytest.raises(SpecError, match="--grid = 1: an integer from 2 to 360"):
        protocol_spec("rsobench", 1)
    quick = protocol_spec("paper", 12)
    assert quick.name == "iss-paper-random-grid12" and quick.orientations.steps == (12, 12, 12)
    assert quick.render_sha256() == protocol_spec("rsobench", 12).render_sha256()     # rendered once
