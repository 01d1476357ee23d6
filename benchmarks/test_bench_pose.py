"""The pose networks (:mod:`rsobench.learn.resnet`): a training step, inference, features.

For each (backbone, crop): ResNet18 on the 96 px object-centred crop (``resnet18-svd``,
preset ``cpu``: what ``make demo`` trains), and, marked ``slow`` (``pytest benchmarks -m
slow``), ResNet18 on full 135 x 240 frames and ResNet50 (the paper's ``resnet50-svd``) on
both, with each preset's head:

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
CASES = [pytest.param("resnet18", 96, "resnet18-svd", id="resnet18-crop96"),
         pytest.param("resnet18", 0, "resnet18-svd", id="resnet18-frame", marks=pytest.mark.slow),
         pytest.param("resnet50", 96, "resnet50-svd", id="resnet50-crop96", marks=pytest.mark.slow),
         pytest.param("resnet50", 0, "resnet50-svd", id="resnet50-frame", marks=pytest.mark.slow)]


def _model(backbone: str, method: str, device):
    from rsobench.learn.resnet import PoseNet
    from rsobench.learn.train import seeded_model, train_settings

    settings = train_settings(method)
    return settings, seeded_model(lambda: PoseNet(backbone, settings.rotation, settings.head), 0).to(device)


def _info(backbone, crop, settings):
    return {"backbone": backbone, "crop_px": crop, "head": settings.head, "rotation": settings.rotation}


@pytest.mark.benchmark(group="pose train")
@pytest.mark.parametrize("onednn", [False, True], ids=["deterministic", "onednn"])
@pytest.mark.parametrize("backbone, crop, method", CASES)
def test_pose_train(benchmark, record_images, slow_rounds, torch_env, backbone, crop, method, onednn, degraded):
    import numpy as np
    import torch
    from scipy.spatial.transform import Rotation

    from rsobench.learn.resnet import network_input
    from rsobench.learn.rotations import rotation_loss

    settings, model = _model(backbone, method, torch_env.device)
    batch = settings.batch_size
    jitter = settings.jitter_px if crop else 0
    offsets = np.random.default_rng(0).integers(-jitter, jitter + 1, (batch, 2)) if jitter else None
    x = network_input(degraded[:batch], crop, offsets=offsets).to(torch_env.device)
    target = torch.from_numpy(Rotation.random(batch, random_state=0).as_matrix().astype(np.float32))
    target = target.to(torch_env.device)
    torch_env.time_training_step(benchmark, slow_rounds, model, settings,
                                 lambda net: rotation_loss(net(x), target, settings.rotation), onednn)
    record_images(batch, **_info(backbone, crop, settings), **torch_env.info(onednn, True))


@pytest.mark.benchmark(group="pose inference")
@pytest.mark.parametrize("backbone, crop, method", CASES)
def test_pose_inference(benchmark, record_images, slow_rounds, torch_env, backbone, crop, method, degraded):
    import torch

    from rsobench.learn.resnet import network_input

    settings, model = _model(backbone, method, torch_env.device)
    model.eval()
    frames = degraded[:EVALUATE_BATCH]

    def infer():
        with torch.no_grad():
            rotations = model.rotations(model(network_input(frames, crop).to(torch_env.device))).cpu()
        return rotations

    with torch_env.mode(onednn=True, deterministic_algorithms=False):
        rotations = benchmark.pedantic(infer, rounds=slow_rounds, warmup_rounds=1)
    assert rotations.shape == (EVALUATE_BATCH, 3, 3)
    record_images(EVALUATE_BATCH, **_info(backbone, crop, settings), **torch_env.info(True, False))


@pytest.mark.benchmark(group="pose features")
@pytest.mark.parametrize("backbone, crop, method", CASES)
def test_pose_features(benchmark, record_images, slow_rounds, torch_env, backbone, crop, method, degraded):
    import torch

    from rsobench.learn.resnet import network_input

    settings, model = _model(backbone, method, torch_env.device)
    model.eval()
    x = network_input(degraded[:EVALUATE_BATCH], crop).to(torch_env.device)

    def features():
        with torch.no_grad():
            out = model.backbone(x)
        torch_env.sync()
        return out

    with torch_env.mode(onednn=True, deterministic_algorithms=False):
        out = benchmark.pedantic(features, rounds=slow_rounds, warmup_rounds=1)
    assert out.shape[0] == EVALUATE_BATCH
    record_images(EVALUATE_BATCH, **_info(backbone, crop, settings), **torch_env.info(True, False))
