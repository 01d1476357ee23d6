"""The pose networks (:mod:`rsobench.learn.resnet`): a training step, inference, features.

For each case: ResNet18 as the ``cpu`` preset of ``resnet18-svd`` has it (what ``make
demo`` trains), and as that preset was before the pose recipe (``resnet18-cpu-1.0``: the
96 px crop as cut, 3-channel stem, batch 16; the ratio of the two is the recipe's speed-up
per image), and, marked ``slow`` (``pytest benchmarks -m slow``), ResNet18 on full 135 x
240 frames and ResNet50 (the paper's ``resnet50-svd``) on the crop and on full frames,
each with its preset's head and network input:

- ``test_pose_train``: one training step of the whole network (forward, rotation loss
  through SVD, backward, Adam inside Lookahead) on a batch of the preset's size (network
  inputs prepared once, with the training jitter), deterministic algorithms on as
  ``rsobench train`` sets them, oneDNN off (``deterministic``) and on (``onednn``, the
  ``cpu`` preset's default); the oneDNN / deterministic ratio is in the summary;
- ``test_pose_inference``: what ``rsobench evaluate resnet18-svd`` runs per batch of 32
  frames: network input (object centring, crop, square-root stretch), network, rotations;
- ``test_pose_features``: the backbone's features of a batch of 32 prepared inputs without
  gradients (what a frozen backbone computes once per split).
"""

from __future__ import annotations

import pytest

EVALUATE_BATCH = 32     # ResNetPose's batch_size and rsobench.learn.pose.FEATURE_BATCH
BEFORE_RECIPE = {"crop_px": 96, "input_px": 0, "channels": 3, "batch_size": 16, "lookahead_alpha": 0.5}
CASES = [pytest.param("resnet18-svd", {}, id="resnet18-cpu"),
         pytest.param("resnet18-svd", BEFORE_RECIPE, id="resnet18-cpu-1.0"),
         pytest.param("resnet18-svd", {"crop_px": 0, "input_px": 0}, id="resnet18-frame", marks=pytest.mark.slow),
         pytest.param("resnet50-svd", {"crop_px": 96}, id="resnet50-crop96", marks=pytest.mark.slow),
         pytest.param("resnet50-svd", {}, id="resnet50-frame", marks=pytest.mark.slow)]


def _model(method: str, overrides: dict, device):
    from rsobench.learn.resnet import PoseNet
    from rsobench.learn.train import seeded_model, train_settings

    overrides = dict(overrides)
    batch_size = overrides.pop("batch_size", None)
    settings = train_settings(method, {"weights": "none", "weights_file": "", **overrides}, batch_size=batch_size)
    build = lambda: PoseNet(settings.backbone, settings.rotation, settings.head, settings.channels)  # noqa: E731
    return settings, seeded_model(build, 0).to(device)


def _info(settings):
    spec = settings.network_input
    return {"backbone": settings.backbone, "crop_px": spec.crop_px, "input_px": spec.input_px,
            "channels": spec.channels, "head": settings.head, "rotation": settings.rotation}


@pytest.mark.benchmark(group="pose train")
@pytest.mark.parametrize("onednn", [False, True], ids=["deterministic", "onednn"])
@pytest.mark.parametrize("method, overrides", CASES)
def test_pose_train(benchmark, record_images, slow_rounds, torch_env, method, overrides, onednn, degraded):
    import numpy as np
    import torch
    from scipy.spatial.transform import Rotation

    from rsobench.learn.resnet import network_input
    from rsobench.learn.rotations import rotation_loss

    settings, model = _model(method, overrides, torch_env.device)
    batch = settings.batch_size
    jitter = settings.jitter_px if settings.crop_px else 0
    offsets = np.random.default_rng(0).integers(-jitter, jitter + 1, (batch, 2)) if jitter else None
    x = network_input(degraded[:batch], settings.network_input, offsets=offsets).to(torch_env.device)
    target = torch.from_numpy(Rotation.random(batch, random_state=0).as_matrix().astype(np.float32))
    target = target.to(torch_env.device)
    torch_env.time_training_step(benchmark, slow_rounds, model, settings,
                                 lambda net: rotation_loss(net(x), target, settings.rotation), onednn)
    record_images(batch, **_info(settings), **torch_env.info(onednn, True))


@pytest.mark.benchmark(group="pose inference")
@pytest.mark.parametrize("method, overrides", CASES)
def test_pose_inference(benchmark, record_images, slow_rounds, torch_env, method, overrides, degraded):
    import torch

    from rsobench.learn.resnet import network_input

    settings, model = _model(method, overrides, torch_env.device)
    model.eval()
    frames = degraded[:EVALUATE_BATCH]

    def infer():
        with torch.no_grad():
            rotations = model.rotations(model(network_input(frames, settings.network_input).to(torch_env.device))).cpu()
        return rotations

    with torch_env.mode(onednn=True, deterministic_algorithms=False):
        rotations = benchmark.pedantic(infer, rounds=slow_rounds, warmup_rounds=1)
    assert rotations.shape == (EVALUATE_BATCH, 3, 3)
    record_images(EVALUATE_BATCH, **_info(settings), **torch_env.info(True, False))


@pytest.mark.benchmark(group="pose features")
@pytest.mark.parametrize("method, overrides", CASES)
def test_pose_features(benchmark, record_images, slow_rounds, torch_env, method, overrides, degraded):
    import torch

    from rsobench.learn.resnet import network_input

    settings, model = _model(method, overrides, torch_env.device)
    model.eval()
    x = network_input(degraded[:EVALUATE_BATCH], settings.network_input).to(torch_env.device)

    def features():
        with torch.no_grad():
            out = model.backbone(x)
        torch_env.sync()
        return out

    with torch_env.mode(onednn=True, deterministic_algorithms=False):
        out = benchmark.pedantic(features, rounds=slow_rounds, warmup_rounds=1)
    assert out.shape[0] == EVALUATE_BATCH
    record_images(EVALUATE_BATCH, **_info(settings), **torch_env.info(True, False))
