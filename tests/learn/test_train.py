"""rsobench train: learning, checkpoints, resume after a kill, bad checkpoints, and the
learned methods in evaluate and the leaderboard, on the real tiny dataset."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pandas as pd
import pytest
import torch

from rsobench.bench.evaluate import evaluate
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.dataset.layout import load_images, load_kernel
from rsobench.errors import SpecError
from rsobench.learn.checkpoint import load_checkpoint, save_checkpoint
from rsobench.learn.recovery import UNetRecovery, evaluate_loss
from rsobench.learn.train import train
from rsobench.methods.store import split_rows
from rsobench.study.transfer import write_transfer_tables

from conftest import REPO


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
    """unet (cpu preset) trained for 3 epochs on the tiny dataset."""
    out = tmp_path_factory.mktemp("checkpoints")
    result = train("unet", tiny_dataset, epochs=3, out=out, results=out / "results", progress=False)
    return result


def test_training_lowers_the_val_loss_and_logs_every_epoch(trained, tiny_dataset):
    log = pd.read_csv(trained.log)
    assert list(log.columns) == ["epoch", "train_loss", "val_loss", "val_psnr", "seconds"]
    assert list(log.epoch) == [1, 2, 3]
    _, _, val = split_rows(tiny_dataset, "nominal", "val")
    degraded, clean = load_images(tiny_dataset, val.degraded_path), load_images(tiny_dataset, val.clean_path)
    untrained = float(((degraded.astype(np.float64) - clean) ** 2).mean())   # the residual net starts as identity
    assert trained.best_val < untrained
    checkpoint = load_checkpoint(trained.best, method="unet")
    assert checkpoint["dataset"]["dataset_id"] == "iss-tiny-1.0.0" and checkpoint["condition"] == "nominal"
    assert checkpoint["split_sizes"] == {"train": 16, "val": 8}
    assert checkpoint["settings"]["preset"] == "cpu" and checkpoint["versions"]["torch"] == str(torch.__version__)
    assert len(checkpoint["val_curve"]) == checkpoint["best_epoch"]


def test_checkpoint_round_trip_gives_identical_outputs(trained, tiny_dataset, tmp_path):
    _, _, val = split_rows(tiny_dataset, "nominal", "val")
    degraded, clean = load_images(tiny_dataset, val.degraded_path), load_images(tiny_dataset, val.clean_path)
    method = UNetRecovery(checkpoint=str(trained.best), device="cpu")
    loss, _ = evaluate_loss(method.model, degraded, clean, "cpu", 8)
    assert loss == pytest.approx(load_checkpoint(trained.best)["best_val"], rel=1e-6)
    copy = tmp_path / "copy.pt"
    save_checkpoint(copy, {k: v for k, v in load_checkpoint(trained.best).items() if k != "format"})
    psf = load_kernel(tiny_dataset, "nominal")
    first = method.restore(degraded, psf, np.zeros(len(degraded)))
    again = UNetRecovery(checkpoint=str(copy), device="cpu").restore(degraded, psf, np.zeros(len(degraded)))
    np.testing.assert_array_equal(first, again)


@pytest.mark.parametrize("path", [{}, {"deterministic": True, "precision": "fp32", "channels_last": False,
                                      "fused_adam": False}], ids=["preset", "fp32-deterministic"])
def test_killed_run_resumes_to_the_same_weights(path, tiny_dataset, tmp_path):
    params = {"crop_px": 32, **path}
    whole = train("unet", tiny_dataset, epochs=5, params=params, out=tmp_path / "whole", results=tmp_path / "r",
                  progress=False)
    code = ("from rsobench.learn.train import train; "
            f"train('unet', {str(tiny_dataset)!r}, epochs=5, params={params!r}, out={str(tmp_path / 'killed')!r}, "
            f"results={str(tmp_path / 'r')!r}, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO)
    last = tmp_path / "killed" / whole.folder.relative_to(tmp_path / "whole") / "last.pt"
    deadline = time.time() + 120
    while not last.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert load_checkpoint(last)["epoch"] < 5           # killed mid-run, after at least one epoch
    resumed = train("unet", tiny_dataset, epochs=5, params=params, out=tmp_path / "killed", results=tmp_path / "r",
                    progress=False)
    assert resumed.resumed_from >= 1 and resumed.epochs == 5
    ours, theirs = load_checkpoint(resumed.last)["model_state"], load_checkpoint(whole.last)["model_state"]
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)
    assert list(tmp_path.rglob("*.tmp")) == []
    # a last.pt with the weights alone (slimmed to save disk) ends a finished run, and refuses to extend it
    slim = {k: v for k, v in load_checkpoint(resumed.last).items() if k not in ("optimizer_state", "format")}
    save_checkpoint(resumed.last, slim)
    again = train("unet", tiny_dataset, epochs=5, params=params, out=tmp_path / "killed", results=tmp_path / "r",
                  progress=False)
    assert again.resumed_from == 5 and again.epochs == 5
    with pytest.raises(SpecError, match="a last.pt that holds the optimiser's state, to resume or extend"):
        train("unet", tiny_dataset, epochs=6, params=params, out=tmp_path / "killed", results=tmp_path / "r",
              progress=False)


def test_bad_checkpoints_give_one_line_errors(trained, tmp_path, tiny_dataset):
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(trained.best.read_bytes()[:5000])
    with pytest.raises(SpecError, match="truncated or corrupted"):
        UNetRecovery(checkpoint=str(truncated))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(SpecError, match="--checkpoint = .*junk.pt.: a whole checkpoint written by rsobench train"):
        UNetRecovery(checkpoint=str(junk))
    data = {k: v for k, v in load_checkpoint(trained.best).items() if k != "format"}
    save_checkpoint(tmp_path / "other.pt", {**data, "method": "gk-unet"})
    with pytest.raises(SpecError, match="a checkpoint of unet \\(this one is of gk-unet\\)"):
        UNetRecovery(checkpoint=str(tmp_path / "other.pt"))
    save_checkpoint(tmp_path / "arch.pt", {**data, "model_config": {**data["model_config"], "base_filters": 8}})
    with pytest.raises(SpecError, match="weights of the architecture it names"):
        UNetRecovery(checkpoint=str(tmp_path / "arch.pt"))
    with pytest.raises(SpecError, match="a checkpoint of preset 'paper'"):
        UNetRecovery(preset="paper", checkpoint=str(trained.best))
    run = subprocess.run([sys.executable, "-m", "rsobench.cli", "evaluate", "unet", "--dataset", str(tiny_dataset),
                          "--checkpoint", str(truncated), "--out", str(tmp_path), "--no-progress"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "truncated or corrupted" in run.stderr
    with pytest.raises(SpecError, match="condition = 'cloudy'"):
        train("unet", tiny_dataset, condition="cloudy", out=tmp_path, progress=False)


def test_learned_method_in_evaluate_and_the_leaderboard(trained, tiny_dataset, tmp_path, monkeypatch):
    results = tmp_path / "results"
    evaluate("none", tiny_dataset, out=results, progress=False)
    record = evaluate("unet", tiny_dataset, out=results, params={"checkpoint": str(trained.best)},
                      progress=False).record
    assert record["method"]["label"] == "unet-cpu" and record["failed"] == 0
    assert record["checkpoint"]["sha256"] == __import__("rsobench.files", fromlist=["x"]).sha256_file(trained.best)
    assert record["checkpoint"]["dataset"]["dataset_id"] == "iss-tiny-1.0.0"
    assert record["torch"]["device"] == "cpu" and record["transfer"] is False
    other = evaluate("unet", tiny_dataset, condition="poor-seeing", out=results,
                     params={"checkpoint": str(trained.best)}, progress=False).record
    assert other["transfer"] is True        # trained on nominal, scored on poor-seeing
    assert other["trained_in"] == {"dataset_id": "iss-tiny-1.0.0", "condition": "nominal"}
    assert other["method"]["label"] == "unet-cpu@iss-tiny-1.0.0+nominal"
    with pytest.warns(UserWarning, match="the split this method learnt from"):
        evaluate("unet", tiny_dataset, split="train", out=results, params={"checkpoint": str(trained.best)},
                 progress=False)
    none_there = evaluate("none", tiny_dataset, condition="poor-seeing", out=results, progress=False).record
    build_leaderboard(results, tmp_path / "board")
    write_transfer_tables(results, tmp_path / "board")
    table = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-recovery.csv")
    assert list(table.method) == ["none", "unet-cpu"]
    elsewhere = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-poor-seeing-test-recovery.csv")
    assert list(elsewhere.method) == ["none", "unet-cpu@iss-tiny-1.0.0+nominal"]
    transfer = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-transfer.csv")
    assert (tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-transfer.png").is_file()
    cells = transfer[transfer.metric == "mse_footprint"].set_index(["row", "column"])
    row = "unet-cpu (trained in iss-tiny-1.0.0/nominal)"
    # the cells are the records' figures (to the CSV's 16 significant digits)
    assert cells.loc[(row, "iss-tiny-1.0.0/poor-seeing"), "value"] == pytest.approx(
        other["metrics"]["mse_footprint"]["mean"], rel=1e-14)
    assert cells.loc[(row, "iss-tiny-1.0.0/nominal"), "value"] == pytest.approx(
        record["metrics"]["mse_footprint"]["mean"], rel=1e-14)
    assert cells.loc[(row, "iss-tiny-1.0.0/poor-seeing"), "ratio"] == pytest.approx(
        other["metrics"]["mse_footprint"]["mean"] / none_there["metrics"]["mse_footprint"]["mean"])
    # paired on the same images: the transfer row against poor-seeing's only classical row, none
    paired = pd.read_csv(tmp_path / "board" / "iss-tiny-1.0.0-nominal-test-transfer-paired.csv")
    against_none = paired.set_index(["row", "column"]).loc[(row, "iss-tiny-1.0.0/poor-seeing")]
    assert against_none.against == "none" and against_none.images == other["samples"]
    assert against_none.difference == pytest.approx(other["metrics"]["mse_footprint"]["mean"]
                                                    - none_there["metrics"]["mse_footprint"]["mean"])
    monkeypatch.chdir(tmp_path)            # without --checkpoint: checkpoints/<dataset>/<condition>/unet-cpu/best.pt
    with pytest.raises(SpecError, match="rsobench train unet --dataset .* --condition nominal"):
        evaluate("unet", tiny_dataset, out=results, progress=False)
    target = tmp_path / "checkpoints" / "iss-tiny-1.0.0" / "nominal" / "unet-cpu"
    target.mkdir(parents=True)
    (target / "best.pt").write_bytes(trained.best.read_bytes())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        found = evaluate("unet", tiny_dataset, out=results, progress=False).record
    assert found["checkpoint"]["sha256"] == record["checkpoint"]["sha256"]


def test_gk_unet_trains_on_stored_gk_restorations(tiny_dataset, tmp_path):
    result = train("gk-unet", tiny_dataset, epochs=1, params={"crop_px": 32}, out=tmp_path / "ck",
                   results=tmp_path / "results", progress=False)
    checkpoint = load_checkpoint(result.best, method="gk-unet")
    assert checkpoint["input"]["recovery"] == "gk-tikhonov" and checkpoint["input"]["params"]["iterations"] == 10
    stored = list((tmp_path / "results" / "iss-tiny-1.0.0" / "nominal").glob("*/restored/gk-tikhonov-*/entry.json"))
    assert {p.parts[-4] for p in stored} == {"train", "val"}          # computed once into the store, reused later
    assert result.prepare_seconds > 0                                   # the restoring, which a study's rates keep apart
    record = evaluate("gk-unet", tiny_dataset, out=tmp_path / "results", params={"checkpoint": str(result.best)},
                      progress=False).record
    assert record["method"]["label"] == result.folder.name and record["failed"] == 0     # gk-unet-cpu-<hash>

    paper = train("gk-unet", tiny_dataset, epochs=1, params={"crop_px": 32}, recovery_params={"iterations": 3},
                  noise="oracle", out=tmp_path / "ck", results=tmp_path / "results", progress=False)
    checkpoint = load_checkpoint(paper.best, method="gk-unet")
    assert checkpoint["input"]["params"]["iterations"] == 3 and checkpoint["input"]["label"].endswith("-oracle-noise")
    assert paper.folder.name == f"{result.folder.name}-on-{checkpoint['input']['label']}"    # beside, not over it
    with pytest.raises(SpecError, match="--recovery-param = .*none: unet learns from the degraded images"):
        train("unet", tiny_dataset, epochs=1, recovery_params={"iterations": 3}, out=tmp_path / "ck",
              results=tmp_path / "results", progress=False)
    with pytest.raises(SpecError, match="--noise = 'true': one of estimated, oracle"):
        train("unet", tiny_dataset, epochs=1, noise="true", out=tmp_path / "ck", progress=False)


def test_learning_rate_schedules_depend_on_the_step_alone():
    from rsobench.learn.train import scheduled_lr, train_settings

    progress = np.linspace(0, 1, 11)[:-1]
    constant = train_settings("unet", epochs=4)
    assert [scheduled_lr(constant, t) for t in progress] == [1e-3] * 10
    cosine = train_settings("resnet18-svd", {"lr_schedule": "cosine", "lr": 1e-3}, epochs=4)
    np.testing.assert_allclose([scheduled_lr(cosine, t) for t in progress], 1e-3 * (1 + np.cos(np.pi * progress)) / 2)
    onecycle = train_settings("resnet18-svd", {"lr_schedule": "onecycle", "lr": 1e-3}, epochs=4)
    lrs = np.array([scheduled_lr(onecycle, t) for t in np.linspace(0, 1, 1001)[:-1]])
    assert lrs[0] == pytest.approx(1e-3 / 25) and lrs.max() == pytest.approx(1e-3, rel=1e-5)
    assert np.argmax(lrs) == 300 and lrs[-1] < 1e-7                 # peak at 30% of the steps, then down to ~0
    assert np.all(np.diff(lrs[:301]) > 0) and np.all(np.diff(lrs[300:]) < 0)
    with pytest.raises(SpecError, match="lr_schedule = 'linear': one of constant, cosine, onecycle"):
        train_settings("unet", {"lr_schedule": "linear"})
