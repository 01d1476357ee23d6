"""Training precision and memory layout: the settings, bf16 runs that train and resume,
the rotation head in float32 under autocast, and checkpoints that predate the settings."""

from __future__ import annotations

import pandas as pd
import pytest
import torch

from rsobench.errors import SpecError
from rsobench.learn.checkpoint import load_checkpoint, save_checkpoint
from rsobench.learn.rotations import rotation_loss, to_rotation
from rsobench.learn.recovery import UNetRecovery
from rsobench.learn.train import LATER_SETTINGS, precision_on, run_label, train, train_settings

FP32 = {"precision": "fp32", "channels_last": False, "fused_adam": False}
BF16 = {"precision": "bf16", "channels_last": True, "fused_adam": True, "deterministic": False}


def test_precision_settings_name_the_field_the_value_and_what_is_allowed():
    with pytest.raises(SpecError, match="precision = 'fp16': 'fp32' \\(float32 throughout\\), 'bf16' .* or 'auto'"):
        train_settings("unet", {"precision": "fp16"})
    with pytest.raises(SpecError, match="channels_last = 'yes': true or false"):
        train_settings("resnet18-svd", {"channels_last": "yes"})
    with pytest.raises(SpecError, match="fused_adam = 1: true or false"):
        train_settings("unet", {"fused_adam": 1})
    paper = train_settings("resnet50-svd")        # a baseline file without the settings: the path before them
    assert {k: getattr(paper, k) for k in FP32} == FP32 == LATER_SETTINGS
    for method in ("unet", "resnet18-svd"):     # a preset's own value is not in the label
        preset = train_settings(method)
        assert run_label(method, train_settings(method, {"precision": preset.precision})) == f"{method}-cpu"
        other = "fp32" if preset.precision == "bf16" else "bf16"
        assert run_label(method, train_settings(method, {"precision": other})) != f"{method}-cpu"


def test_the_rotation_head_runs_in_float32_under_a_bf16_autocast():
    torch.manual_seed(0)
    outputs = torch.randn(16, 9)
    labels = to_rotation(torch.randn(16, 9), "svd")
    with torch.autocast("cpu", dtype=torch.bfloat16):
        rotations = to_rotation(outputs.bfloat16(), "svd")
        loss = rotation_loss(outputs, labels, "svd")
    assert rotations.dtype == torch.float32 and loss.dtype == torch.float32
    assert loss == rotation_loss(outputs, labels, "svd")           # the same figure as without autocast
    torch.testing.assert_close(rotations @ rotations.transpose(-1, -2), torch.eye(3).expand(16, 3, 3),
                               atol=1e-6, rtol=0)
    assert to_rotation(outputs.double(), "svd").dtype == torch.float64      # wider stays wider


@pytest.mark.parametrize("method, params", [("unet", {"crop_px": 32}),
                                            ("resnet18-svd", {"crop_px": 32, "input_px": 0, "jitter_px": 2, "patience": 100})],
                         ids=["unet", "resnet18"])
def test_a_bf16_run_trains_and_an_extended_one_resumes_to_the_same_weights(method, params, tiny_dataset, tmp_path):
    """Constant lr: an extended run then follows the schedule of a run planned that long."""
    settings = dict(batch_size=8, params={**params, **BF16, "lr_schedule": "constant"}, results=tmp_path / "r",
                    progress=False)
    whole = train(method, tiny_dataset, epochs=3, out=tmp_path / "whole", **settings)
    first = train(method, tiny_dataset, epochs=1, out=tmp_path / "parts", **settings)
    resumed = train(method, tiny_dataset, epochs=3, out=tmp_path / "parts", **settings)
    assert first.epochs == 1 and resumed.resumed_from == 1 and resumed.epochs == 3
    checkpoint = load_checkpoint(resumed.last)
    ours, theirs = checkpoint["model_state"], load_checkpoint(whole.last)["model_state"]
    assert all(v.dtype == torch.float32 for v in ours.values() if v.is_floating_point())    # fp32 weights
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)
    assert {k: checkpoint["settings"][k] for k in BF16} == BF16
    log = pd.read_csv(resumed.log)
    assert log.train_loss.iloc[-1] < log.train_loss.iloc[0]


def test_a_checkpoint_that_predates_the_settings_resumes_as_fp32(tiny_dataset, tmp_path):
    """It ran in float32, whatever the preset's default is now: refused by a bf16 run."""
    settings = dict(batch_size=8, results=tmp_path / "r", progress=False)
    first = train("unet", tiny_dataset, epochs=1, params={"crop_px": 32, **FP32}, out=tmp_path / "old", **settings)
    data = {k: v for k, v in load_checkpoint(first.last).items() if k != "format"}
    data["settings"] = {k: v for k, v in data["settings"].items() if k not in LATER_SETTINGS}
    save_checkpoint(first.last, data)
    resumed = train("unet", tiny_dataset, epochs=2, params={"crop_px": 32, **FP32}, out=tmp_path / "old", **settings)
    assert resumed.resumed_from == 1 and resumed.epochs == 2
    bf16 = train_settings("unet", {"crop_px": 32, **BF16})
    target = first.folder.parent / run_label("unet", bf16)
    target.mkdir()
    save_checkpoint(target / "last.pt", data)
    with pytest.raises(SpecError, match="other data or settings \\(.*precision = 'fp32'.* there\\); remove it"):
        train("unet", tiny_dataset, epochs=2, params={"crop_px": 32, **BF16}, out=tmp_path / "old", **settings)


def test_auto_precision_is_bf16_only_where_the_cpu_computes_it_natively_and_the_run_says_which(tiny_dataset,
                                                                                                 tmp_path):
    flags = next(line.split(":", 1)[1].split() for line in open("/proc/cpuinfo") if line.startswith("flags"))
    native = "avx512_bf16" in flags or "amx_bf16" in flags                  # read here, not through rsobench
    expected = "bf16" if native else "fp32"
    settings = train_settings("unet", {"crop_px": 32, "precision": "auto"})
    assert train_settings("unet").precision == "auto"                        # the cpu preset's
    assert precision_on(settings, torch.device("cpu")) == expected
    assert precision_on(train_settings("unet", {"precision": "bf16"}), torch.device("cpu")) == "bf16"   # forced
    common = dict(batch_size=8, params={"crop_px": 32, "precision": "auto"}, results=tmp_path / "r", progress=False)
    first = train("unet", tiny_dataset, epochs=1, out=tmp_path / "runs", **common)
    data = {k: v for k, v in load_checkpoint(first.last).items() if k != "format"}
    assert data["precision_ran"] == expected and data["settings"]["precision"] == "auto"
    assert UNetRecovery(checkpoint=str(first.best), device="cpu").checkpoint_info["precision_ran"] == expected
    other = "fp32" if native else "bf16"
    save_checkpoint(first.last, {**data, "precision_ran": other})            # as if trained on another machine
    with pytest.raises(SpecError, match=f"trained in {other} and this machine would go on in {expected}"):
        train("unet", tiny_dataset, epochs=2, out=tmp_path / "runs", **common)
