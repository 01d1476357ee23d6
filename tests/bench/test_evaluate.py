"""The method registry, rsobench evaluate and the leaderboard, on the real tiny dataset."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from rsobench.dataset.layout import load_index
from rsobench.errors import SpecError
from rsobench.bench.evaluate import evaluate
from rsobench.dataset.exr import read_exr
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.methods.registry import available_methods, get_method
from rsobench.bench.metrics import mse

from conftest import REPO


class Halve:
    """A user's method for the module:Class path: halves the image."""

    def __init__(self, factor: float = 0.5):
        self.params = {"factor": factor}

    def restore(self, images, psf, noise_sigma):
        return np.asarray(images) * self.params["factor"]


def test_registry_names_defaults_and_errors():
    assert {"none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov"} <= set(available_methods())
    assert get_method("gk-tikhonov").params == {"iterations": 10, "eta": 1.01,        # baselines/gk-tikhonov.toml
                                                "fft_precision": "float32"}
    assert get_method("arnoldi-tikhonov").params["iterations"] == 20
    assert get_method("hgmres", iterations=5).params["iterations"] == 5
    assert get_method("test_evaluate:Halve", factor=0.25).params == {"factor": 0.25}
    with pytest.raises(SpecError, match="method"):
        get_method("richardson-lucy")
    with pytest.raises(SpecError, match="iterations"):
        get_method("gk-tikhonov", iterations=0)
    with pytest.raises(SpecError, match="--param"):
        get_method("none", colour="red")


def test_evaluate_none_scores_the_degraded_images(tiny_dataset, tmp_path):
    result = evaluate("none", tiny_dataset, split="test", out=tmp_path, progress=False)
    record = result.record
    assert record["record_schema_version"] == 1 and record["samples"] == 8
    assert record["dataset"]["dataset_id"] == "iss-tiny-1.0.0" and record["condition"] == "nominal"
    assert {"mse", "psnr", "ssim", "mse_footprint"} <= set(record["metrics"])
    assert {"mean", "std", "median", "q1", "q3"} <= set(record["metrics"]["mse"])
    assert record["hardware"]["cores"] >= 1 and record["rsobench_version"]
    samples = pd.read_parquet(result.samples_path)
    index = load_index(tiny_dataset, "nominal").set_index("sample_id")
    row = samples.iloc[0]
    truth = read_exr(tiny_dataset / index.loc[row.sample_id].clean_path)
    degraded = read_exr(tiny_dataset / index.loc[row.sample_id].degraded_path)
    assert row.mse == pytest.approx(mse(degraded, truth), rel=1e-9)     # 'none' scores the degraded image
    assert json.loads(result.record_path.read_text()) == record


@pytest.mark.parametrize("method", ["gk-tikhonov", "arnoldi-tikhonov", "hgmres"])
def test_deconvolution_beats_no_recovery_on_the_footprint(tiny_dataset, tmp_path, method):
    none = evaluate("none", tiny_dataset, split="val", out=tmp_path, progress=False).record
    rec = evaluate(method, tiny_dataset, split="val", out=tmp_path, progress=False).record
    assert rec["metrics"]["mse_footprint"]["mean"] < none["metrics"]["mse_footprint"]["mean"]
    samples = pd.read_parquet(tmp_path / "iss-tiny-1.0.0" / "nominal" / "val" / f"{method}.parquet")
    assert {"regularization", "discrepancy_met"} <= set(samples.columns)


def test_leaderboard_tables_and_plots(tiny_dataset, tmp_path):
    results = tmp_path / "results"
    evaluate("none", tiny_dataset, split="test", out=results, progress=False)
    evaluate("test_evaluate:Halve", tiny_dataset, split="test", out=results, progress=False)
    evaluate("none", tiny_dataset, split="test", condition="poor-seeing", out=results, progress=False)
    text = build_leaderboard(results, tmp_path / "board")
    board = tmp_path / "board"
    for suffix in (".md", ".csv", ".tex", "-boxplots.png", "-examples.png"):
        assert (board / f"iss-tiny-1.0.0-nominal-test{suffix}").is_file()
    assert (board / "iss-tiny-1.0.0-poor-seeing-test.md").is_file()
    assert "| none |" in text and "test_evaluate-Halve" in text
    table = pd.read_csv(board / "iss-tiny-1.0.0-nominal-test.csv")
    assert list(table.method) == ["none", "test_evaluate-Halve"]
    assert (board / "records" / "iss-tiny-1.0.0" / "nominal" / "test" / "none.json").is_file()
    # a board inside the results folder, built twice, and a record seen twice: one row each
    build_leaderboard(results, results / "board")
    build_leaderboard(results, results / "board")
    build_leaderboard(tmp_path, tmp_path / "again")      # finds results/ and board/records copies
    again = pd.read_csv(tmp_path / "again" / "iss-tiny-1.0.0-nominal-test.csv")
    assert list(again.method) == ["none", "test_evaluate-Halve"]


def test_cli_evaluate_and_errors(tiny_dataset, tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "rsobench.cli", *a], capture_output=True, text=True,
                                    cwd=REPO, timeout=120)
    ok = run("evaluate", "none", "--dataset", str(tiny_dataset), "--out", str(tmp_path), "--no-progress")
    assert ok.returncode == 0, ok.stderr
    assert "PSNR" in ok.stdout and "record:" in ok.stdout
    bad = run("evaluate", "gk-tikhonov", "--dataset", str(tiny_dataset), "--param", "iterations=abc", "--no-progress")
    assert bad.returncode == 2 and "iterations" in bad.stderr and "Traceback" not in bad.stderr
    bad = run("evaluate", "none", "--dataset", str(tiny_dataset), "--condition", "cloudy")
    assert bad.returncode == 2 and "condition" in bad.stderr
    board = run("leaderboard", "--results", str(tmp_path), "--out", str(tmp_path / "board"))
    assert board.returncode == 0 and "| none |" in board.stdout
