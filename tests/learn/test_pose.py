"""The pose half: ResNet + rotation head training, checkpoints, resume, ImageNet weights
(local file, frozen features, the missing-weights error), the nearest-train control and
pose records on recovery variants, on the real tiny dataset."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from rsobench.bench.evaluate import evaluate
from rsobench.bench.metrics import angular_error
from rsobench.dataset.layout import ROTATION_COLUMNS, load_images
from rsobench.errors import SpecError
from rsobench.files import sha256_file
from rsobench.learn.checkpoint import load_checkpoint, save_checkpoint
from rsobench.learn.pose import ResNetPose
from rsobench.learn.resnet import NetworkInput, PoseNet, backbone_weights, network_input
from rsobench.learn.train import train
from rsobench.methods.pose import NearestTrain, centred_crops, object_centres
from rsobench.methods.store import split_rows

from conftest import REPO

CHANCE = np.pi / 2 + 2 / np.pi
# torch's own float32 convolutions (bit-identical resume), the path before precision = "bf16" & co.
SMALL = {"crop_px": 64, "jitter_px": 2, "deterministic": True, "precision": "fp32", "channels_last": False,
         "fused_adam": False, "patience": 100}


@pytest.fixture(scope="module")
def pose_run(tiny_dataset, tmp_path_factory):
    """resnet18-svd trained for 25 epochs on the tiny dataset's degraded images."""
    out = tmp_path_factory.mktemp("pose")
    result = train("resnet18-svd", tiny_dataset, epochs=25, batch_size=8, params=SMALL, out=out / "checkpoints",
                   results=out / "results", progress=False)
    return result, out


def _rotations(rows) -> np.ndarray:
    return rows[ROTATION_COLUMNS].to_numpy(np.float64).reshape(-1, 3, 3)


def test_training_learns_the_rotations_it_is_shown(pose_run, tiny_dataset):
    """The tiny dataset's val rotations are never in its 16 training images (a grouped
    split), so only the fit of the training images can show learning at this size."""
    result, out = pose_run
    log = pd.read_csv(result.log)
    assert list(log.columns) == ["epoch", "train_loss", "val_angular_error", "val_median_error", "val_acc_30deg",
                                 "seconds"]
    assert result.selection == "val_angular_error"
    assert result.best_val == pytest.approx(log.val_angular_error.min(), rel=1e-5)
    assert log.train_loss.iloc[-5:].mean() < 0.5 * log.train_loss.iloc[:5].mean()
    with pytest.warns(UserWarning, match="the split this method learnt from"):
        fit = evaluate("resnet18-svd", tiny_dataset, split="train", out=out / "fit",
                       params={"checkpoint": str(result.last)}, progress=False).record
    assert fit["metrics"]["angular_error"]["mean"] < 0.5 * CHANCE
    assert result.folder.relative_to(out / "checkpoints").parts[:4] == ("iss-tiny-1.0.0", "nominal", "pose", "none")
    checkpoint = load_checkpoint(result.best, method="resnet18-svd")
    assert checkpoint["input"]["label"] == "none" and checkpoint["backbone_weights"] == {"weights": "none"}
    assert checkpoint["settings"]["rotation"] == "svd" and checkpoint["settings"]["crop_px"] == 64


def test_checkpoint_round_trip_predicts_what_validation_scored(pose_run, tiny_dataset):
    result, out = pose_run
    method = ResNetPose(checkpoint=str(result.best), device="cpu", tta_shift_px=0)     # validation: the crop alone
    _, _, val = split_rows(tiny_dataset, "nominal", "val")
    rotations = method.predict(load_images(tiny_dataset, val.degraded_path))
    errors = angular_error(rotations, _rotations(val))            # the harness's metric, not roma's
    assert errors.mean() == pytest.approx(load_checkpoint(result.best)["best_val"], abs=1e-5)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-6)


def test_test_time_shifts_average_the_five_crops_on_so3(pose_run, tiny_dataset):
    result, _ = pose_run
    _, _, val = split_rows(tiny_dataset, "nominal", "val")
    images = load_images(tiny_dataset, val.degraded_path)
    plain = ResNetPose(checkpoint=str(result.best), device="cpu", tta_shift_px=0)
    shifted = ResNetPose(checkpoint=str(result.best), device="cpu")          # the baseline's 2 px
    assert shifted.params.get("tta_shift_px") is None and plain.params["tta_shift_px"] == 0
    centres = object_centres(images)
    single = []
    with torch.no_grad():
        for offset in ((0, 0), (2, 0), (-2, 0), (0, 2), (0, -2)):
            x = network_input(images, plain.network_input, centres, np.tile(offset, (len(images), 1)))
            single.append(plain.model.rotations(plain.model(x)).double().numpy())
    np.testing.assert_allclose(plain.predict(images), single[0], atol=1e-6)
    u, _, vt = np.linalg.svd(np.mean(single, axis=0))          # the chordal L2 mean: the mean matrix on SO(3)
    flip = np.ones((len(images), 3))
    flip[:, 2] = np.sign(np.linalg.det(u @ vt))
    np.testing.assert_allclose(shifted.predict(images), (u * flip[:, None, :]) @ vt, atol=1e-5)
    with pytest.raises(SpecError, match="tta_shift_px = 17: .*16"):
        ResNetPose(checkpoint=str(result.best), device="cpu", tta_shift_px=17)


def test_an_extended_run_resumes_to_the_same_weights(tiny_dataset, tmp_path):
    """With a constant lr (a cosine or one-cycle schedule depends on the number of epochs,
    so an extended run follows another schedule than a run planned that long)."""
    settings = dict(epochs=3, batch_size=8, params={**SMALL, "lr_schedule": "constant"}, results=tmp_path / "r",
                    progress=False)
    whole = train("resnet18-svd", tiny_dataset, out=tmp_path / "whole", **settings)
    first = train("resnet18-svd", tiny_dataset, out=tmp_path / "parts", **{**settings, "epochs": 1})
    resumed = train("resnet18-svd", tiny_dataset, out=tmp_path / "parts", **settings)
    assert first.epochs == 1 and resumed.resumed_from == 1 and resumed.epochs == 3
    ours, theirs = load_checkpoint(resumed.last)["model_state"], load_checkpoint(whole.last)["model_state"]
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)
    target = resumed.folder.parent.parent / "gk-tikhonov" / resumed.folder.name      # another variant's run
    target.mkdir(parents=True)
    (target / "last.pt").write_bytes(resumed.last.read_bytes())
    with pytest.raises(SpecError, match="this last.pt is of other data or settings"):
        train("resnet18-svd", tiny_dataset, out=tmp_path / "parts", recovery="gk-tikhonov", **settings)


def test_missing_imagenet_weights_say_both_ways_to_provide_them(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty-cache"))
    with pytest.raises(SpecError) as error:
        backbone_weights("resnet50", "imagenet")
    message = str(error.value)
    assert "weights = 'imagenet'" in message and "resnet50-11ad3fa6.pth is not in torch's cache" in message
    assert "weights_file=PATH" in message and "weights=none" in message
    run = subprocess.run([sys.executable, "-m", "rsobench.cli", "train", "resnet50-svd", "--dataset", str(tiny_dataset),
                          "--out", str(tmp_path / "ck"), "--results", str(tmp_path / "r"), "--no-progress"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "weights_file=PATH" in run.stderr
    assert not (tmp_path / "r").exists()          # refused before any recovery ran


def _local_weights(tmp_path) -> str:
    """A resnet18 state dict saved as torchvision names its files: <arch>-<sha256 prefix>.pth."""
    import torchvision

    path = tmp_path / "weights.pth"
    with torch.random.fork_rng():
        torch.manual_seed(3)
        torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    named = tmp_path / f"resnet18-{sha256_file(path)[:8]}.pth"
    path.rename(named)
    return str(named)


def test_local_weights_file_is_checked_by_its_sha256_prefix(tmp_path):
    good = _local_weights(tmp_path)
    state, info = backbone_weights("resnet18", "imagenet", good)
    assert info["sha256"] == sha256_file(good) and info["official"] is False and "fc.weight" not in state
    bad = tmp_path / "resnet18-00000000.pth"
    bad.write_bytes(open(good, "rb").read())
    with pytest.raises(SpecError, match="sha256 begins with 00000000"):
        backbone_weights("resnet18", "imagenet", str(bad))
    with pytest.raises(SpecError, match="missing .* tensors"):
        backbone_weights("resnet50", "imagenet", good)
    with pytest.raises(SpecError, match="weights_file = .*: empty with weights = 'none'"):
        backbone_weights("resnet18", "none", good)


def test_frozen_pretrained_backbone_trains_the_head_on_cached_features(tiny_dataset, tmp_path):
    params = {"weights": "imagenet", "weights_file": _local_weights(tmp_path), "finetune": False, "crop_px": 64,
              "jitter_px": 0, "lr": 1e-3, "channels": 3}
    run = train("resnet18-svd", tiny_dataset, epochs=2, batch_size=8, params=params, out=tmp_path / "ck",
                results=tmp_path / "r", progress=False)
    cached = sorted((tmp_path / "r").rglob("features-*.npy"))
    assert len(cached) == 2 and {np.load(p).shape for p in cached} == {(16, 512), (8, 512)}
    start = load_checkpoint(run.best)["model_state"]
    state, _ = backbone_weights("resnet18", "imagenet", params["weights_file"])
    assert all(torch.equal(start[f"backbone.{k}"], v) for k, v in state.items())      # frozen: never changed
    stamps = [p.stat().st_mtime_ns for p in cached]
    train("resnet18-svd", tiny_dataset, epochs=1, batch_size=8, params=params, out=tmp_path / "ck2",
          results=tmp_path / "r", progress=False)
    assert [p.stat().st_mtime_ns for p in cached] == stamps                            # reused, not recomputed


def test_network_input_is_an_object_centred_sqrt_stretch(tiny_dataset):
    _, _, rows = split_rows(tiny_dataset, "nominal", "test")
    clean, degraded = load_images(tiny_dataset, rows.clean_path), load_images(tiny_dataset, rows.degraded_path)
    weights = np.clip(clean, 0, None)
    truth = np.stack([(weights.sum(2) * np.arange(clean.shape[1])).sum(1),
                      (weights.sum(1) * np.arange(clean.shape[2])).sum(1)], 1) / weights.sum((1, 2))[:, None]
    assert np.abs(object_centres(degraded) - truth).max() < 2.0          # found from the degraded image alone
    x = network_input(degraded, NetworkInput(64, 0, "sqrt", 3))
    assert x.shape == (len(rows), 3, 64, 64)
    torch.testing.assert_close(x[:, 0] * 0.229 + 0.485, x[:, 1] * 0.224 + 0.456)      # one channel, replicated
    crop = centred_crops(degraded, 64, object_centres(degraded))
    np.testing.assert_allclose(x[:, 0].numpy() * 0.229 + 0.485, np.sqrt(np.clip(crop, 0, 1)), atol=1e-6)
    edge = centred_crops(degraded[:1], 64, np.array([[0.0, 0.0]]))
    assert edge[0, 0, 0] == np.median(degraded[0]) and edge[0, -1, -1] == degraded[0, 31, 31]

    gray = network_input(degraded, NetworkInput(64, 32, "linear", 1))       # 1 channel, 2x2 area means
    mean, std = np.mean([0.485, 0.456, 0.406]), np.mean([0.229, 0.224, 0.225])
    area = np.clip(crop, 0, 1).reshape(len(rows), 32, 2, 32, 2).mean(axis=(2, 4))
    assert gray.shape == (len(rows), 1, 32, 32)
    np.testing.assert_allclose(gray[:, 0].numpy() * std + mean, area, atol=1e-6)
    with pytest.raises(SpecError, match="stretch = 'log': one of sqrt, linear"):
        NetworkInput(64, 0, "log", 3).validate()
    with pytest.raises(SpecError, match="input_px = 16: 0 \\(the crop as is\\) or at least 32"):
        NetworkInput(64, 16, "sqrt", 3).validate()


def test_augmentation_keeps_the_label_and_lighting(tiny_dataset):
    """Shift, scale and noise act on the image only: with all three at zero the training
    input is the evaluation input, a scale of 1 is the plain crop, noise is zero-mean with
    the requested level."""
    _, _, rows = split_rows(tiny_dataset, "nominal", "test")
    degraded = load_images(tiny_dataset, rows.degraded_path)
    spec = NetworkInput(64, 0, "linear", 1)
    centres = object_centres(degraded)
    plain = network_input(degraded, spec)
    zero = np.zeros(len(rows))
    torch.testing.assert_close(network_input(degraded, spec, centres, np.zeros((len(rows), 2), int), zero + 1.0,
                                             zero), plain)
    shifted = network_input(degraded, spec, centres, np.tile([[2, -3]], (len(rows), 1)))
    torch.testing.assert_close(shifted, network_input(degraded, spec, centres + [[2, -3]]))
    bigger = network_input(degraded, spec, centres, scales=zero + 2.0)            # a 128 px crop at 64 px
    wide = centred_crops(degraded, 128, centres)
    area = np.clip(wide, 0, 1).reshape(len(rows), 64, 2, 64, 2).mean(axis=(2, 4))
    np.testing.assert_allclose(bigger[:, 0].numpy() * spec_std() + spec_mean(), area, atol=1e-6)
    dark = np.full((2, 135, 240), 0.5, dtype=np.float32)
    dark += np.random.default_rng(0).normal(0, 0.01, dark.shape).astype(np.float32)
    noisy = network_input(dark, spec, noise=np.array([3.0, 3.0]), generator=torch.Generator().manual_seed(1))
    added = (noisy - network_input(dark, spec)).numpy() * spec_std()
    assert abs(added.mean()) < 1e-3 and added.std() == pytest.approx(0.03, rel=0.1)


def spec_mean():
    return np.mean([0.485, 0.456, 0.406])


def spec_std():
    return np.mean([0.229, 0.224, 0.225])


def test_pose_settings_name_the_field_the_value_and_what_is_allowed():
    from rsobench.learn.train import train_settings

    for params, message in (({"stretch": "log"}, "stretch = 'log': one of sqrt, linear"),
                            ({"channels": 2}, "channels = 2: 1 or 3"),
                            ({"input_px": 64, "crop_px": 0}, "input_px = 64: 0 \\(the crop as is\\)"),
                            ({"scale_jitter": 0.9}, "scale_jitter = 0.9"),
                            ({"lr_schedule": "step"}, "lr_schedule = 'step': one of constant, cosine, onecycle")):
        with pytest.raises(SpecError, match=message):
            train_settings("resnet18-svd", params)
    with pytest.raises(SpecError, match="0 with frozen features"):
        train_settings("resnet50-svd", {"noise_jitter": 1.0})
    assert train_settings("resnet18-svd").network_input == NetworkInput(96, 64, "sqrt", 1)


def test_a_one_channel_stem_from_rgb_weights_responds_as_the_replicated_image():
    from rsobench.learn.resnet import stem_weights

    torch.manual_seed(0)
    rgb, gray = PoseNet("resnet18", "svd", [], 3).eval(), PoseNet("resnet18", "svd", [], 1).eval()
    state = {k: v for k, v in rgb.backbone.state_dict().items()}
    gray.backbone.load_state_dict(stem_weights(state, 1))
    gray.head.load_state_dict(rgb.head.state_dict())
    x = torch.rand(2, 1, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(gray(x), rgb(x.expand(-1, 3, -1, -1)), rtol=1e-4, atol=1e-5)
    assert gray.backbone.conv1.in_channels == 1 and stem_weights(state, 3) is state


def test_pose_net_head_sizes_follow_the_representation():
    for rotation, size in (("svd", 9), ("6d", 6), ("quat", 4), ("euler", 3)):
        net = PoseNet("resnet18", rotation)
        assert [m.out_features for m in net.head if hasattr(m, "out_features")] == [384, 96, size]
        assert [m.out_features for m in PoseNet("resnet18", rotation, []).head] == [size]
    assert PoseNet("resnet50").head[0].in_features == 2048
    with pytest.raises(SpecError, match="backbone = 'vgg16': one of resnet18, resnet50"):
        PoseNet("vgg16")


def test_nearest_train_returns_the_rotation_of_a_copied_training_image(tiny_dataset):
    _, _, train_rows = split_rows(tiny_dataset, "nominal", "train")
    images, rotations = load_images(tiny_dataset, train_rows.degraded_path), _rotations(train_rows)
    method = NearestTrain().fit(images, rotations)
    np.testing.assert_array_equal(method.predict(images[[3, 7]]), rotations[[3, 7]])
    with pytest.raises(SpecError, match="one \\(3, 3\\) rotation per training image"):
        NearestTrain().fit(images, rotations[:3])
    with pytest.raises(SpecError, match="fit\\(train_images, train_rotations\\) before predict"):
        NearestTrain().predict(images)


def test_nested_subsets_are_nested_and_shared_by_learned_and_template_methods(tiny_dataset, tmp_path):
    from rsobench.dataset.layout import nested_subset

    small, large = nested_subset(1000, 100), nested_subset(1000, 400)
    assert len(small) == 100 and set(small) <= set(large) and np.all(np.diff(large) > 0)
    np.testing.assert_array_equal(nested_subset(5, 0), np.arange(5))
    for bad in (-1, 6, 2.5, True):
        with pytest.raises(SpecError, match="train_samples = .*an integer from 1 to the train split's 5 samples"):
            nested_subset(5, bad)

    _, _, train_rows = split_rows(tiny_dataset, "nominal", "train")
    kept = nested_subset(len(train_rows), 6)
    images, rotations = load_images(tiny_dataset, train_rows.degraded_path), _rotations(train_rows)
    method = NearestTrain(train_samples=6).fit(images, rotations)
    np.testing.assert_array_equal(method._rotations, rotations[kept])
    record = evaluate("nearest-train", tiny_dataset, params={"train_samples": 6}, out=tmp_path / "r",
                      progress=False).record
    assert record["method"]["params"]["train_samples"] == 6

    result = train("resnet18-svd", tiny_dataset, epochs=1, batch_size=8, params={**SMALL, "train_samples": 6},
                   out=tmp_path / "ck", results=tmp_path / "r", progress=False)
    checkpoint = load_checkpoint(result.best)
    assert checkpoint["split_sizes"]["train"] == 6 and checkpoint["settings"]["train_samples"] == 6
    whole = dict(epochs=1, batch_size=8, params=SMALL, out=tmp_path / "ck2", results=tmp_path / "r", progress=False)
    last = train("resnet18-svd", tiny_dataset, **whole).last
    older = load_checkpoint(last)
    del older["settings"]["train_samples"]              # a run from before the setting existed
    save_checkpoint(last, older)
    assert train("resnet18-svd", tiny_dataset, **whole).resumed_from == 1     # counts as train_samples = 0
    with pytest.raises(SpecError, match="train_samples = 17: an integer from 1 to the train split's 16 samples"):
        train("resnet18-svd", tiny_dataset, epochs=1, params={**SMALL, "train_samples": 17}, out=tmp_path / "ck",
              results=tmp_path / "r", progress=False)


def test_pose_records_on_recovery_variants_and_transfer(pose_run, tiny_dataset):
    result, out = pose_run
    results = out / "results"
    nearest = evaluate("nearest-train", tiny_dataset, out=results, recovery="gk-tikhonov", progress=False).record
    assert nearest["fit"]["split"] == "train" and nearest["fit"]["images"] == 16
    assert nearest["recovery"]["label"] == "gk-tikhonov" and nearest["failed"] == 0
    with pytest.warns(UserWarning, match="the split this method learnt from"):
        own_split = evaluate("nearest-train", tiny_dataset, split="train", out=results, progress=False).record
    assert own_split["metrics"]["angular_error"]["max"] < 1e-6      # its own templates: the training labels
    own = evaluate("resnet18-svd", tiny_dataset, out=results, params={"checkpoint": str(result.best)},
                   progress=False).record
    assert own["transfer"] is False and own["checkpoint"]["input"]["label"] == "none"
    assert own["method"]["label"].startswith("resnet18-svd-cpu-")          # changed settings: a hashed label
    other = evaluate("resnet18-svd", tiny_dataset, out=results, recovery="gk-tikhonov",
                     params={"checkpoint": str(result.best)}, progress=False).record
    assert other["transfer"] is True and other["recovery"]["label"] == "gk-tikhonov"
    samples = pd.read_parquet(results / "iss-tiny-1.0.0" / "nominal" / "test" / "pose" / "none"
                              / f"{own['method']['label']}.parquet")
    _, _, test_rows = split_rows(tiny_dataset, "nominal", "test")
    np.testing.assert_array_equal(samples[ROTATION_COLUMNS].to_numpy(), test_rows[ROTATION_COLUMNS].to_numpy())
    with pytest.raises(SpecError, match="none at checkpoints/iss-tiny-1.0.0/nominal/pose/gk-tikhonov/"
                                        "resnet18-svd-cpu/best.pt; train one with .* --recovery gk-tikhonov"):
        evaluate("resnet18-svd", tiny_dataset, out=results, recovery="gk-tikhonov", progress=False)


def test_the_clean_oracle_learns_from_and_is_scored_on_the_clean_renders(tiny_dataset, tmp_path):
    from rsobench.methods.store import restored_images

    results = tmp_path / "results"
    result = train("resnet18-svd", tiny_dataset, epochs=1, batch_size=8, params=SMALL, recovery="clean",
                   out=tmp_path / "ck", results=results, progress=False)
    assert load_checkpoint(result.best)["input"]["label"] == "clean"
    assert result.folder.relative_to(tmp_path / "ck").parts[:4] == ("iss-tiny-1.0.0", "nominal", "pose", "clean")
    _, _, train_rows = split_rows(tiny_dataset, "nominal", "train")
    stored = restored_images(tiny_dataset, "clean", "train", results=results, progress=False)
    np.testing.assert_array_equal(stored.images, load_images(tiny_dataset, train_rows.clean_path))
    assert stored.entry["oracle"] is True and stored.computed is False      # written once, by training

    record = evaluate("resnet18-svd", tiny_dataset, recovery="clean", out=results,
                      params={"checkpoint": str(result.best)}, progress=False).record
    assert record["oracle"] is True and record["transfer"] is False
    test_entry = restored_images(tiny_dataset, "clean", "test", results=results, progress=False)
    assert record["recovery"] == {"label": "clean", "name": "clean", "oracle": True, "params": {}, "record": None,
                                  "record_sha256": None, "images_sha256": test_entry.sha256}
    split = results / "iss-tiny-1.0.0" / "nominal" / "test"
    assert not (split / "recovery").exists()                   # the oracle is no recovery method: no record
    nearest = evaluate("nearest-train", tiny_dataset, recovery="clean", out=results, progress=False).record
    assert nearest["oracle"] is True and nearest["fit"]["images"] == len(train_rows)
    degraded = evaluate("nearest-train", tiny_dataset, out=results, progress=False).record
    assert degraded["oracle"] is False
    with pytest.raises(SpecError, match="--recovery-param = .*none with --recovery clean"):
        restored_images(tiny_dataset, "clean", "test", params={"iterations": 3}, results=results)
    with pytest.raises(SpecError, match="method = 'clean': one of"):
        evaluate("clean", tiny_dataset, out=results, progress=False)


def test_the_crop_follows_the_objects_span_from_its_range_not_its_label(tmp_path):
    """The station rendered at two ranges (650 and 1,300 km: ~58 and ~29 px across): with
    ``object_px`` the two network inputs agree up to resampling, where the fixed crop
    shows the far object at half the size. The spans come from the range and the model's
    size alone (:func:`apparent_spans` reads ``range_m`` and nothing of the label)."""
    from rsobench.methods.pose import apparent_spans
    from rsobench.sim.scene import SceneConfig, get_renderer, intrinsics

    euler, images, configs = (0.4, -0.3, 1.1), [], []
    for range_m in (650e3, 1300e3):
        config = SceneConfig(model="iss", model_scale=1.0, resolution=(240, 135), pixel_pitch_um=23.2,
                             focal_length_m=8.0, range_m=range_m, sun_direction_cam=(0.5, -0.4, -0.75), samples=16,
                             seed=3, exposure=0.5, threads=2)
        renderer = get_renderer(config, tmp_path / f"{range_m:.0f}")
        images.append(renderer.render(euler))
        size = sorted(renderer.model_info()["bbox_size_m"])[-2:]
        configs.append(config)
    span_650 = float(np.hypot(*size)) * intrinsics(configs[0])[0, 0] / 650e3
    manifest = {"geometry": {"object_span_px": span_650, "range_m": 650e3}}
    rows = pd.DataFrame({"range_m": [650e3, 1300e3]})
    spans = apparent_spans(manifest, rows)
    np.testing.assert_allclose(spans, [span_650, span_650 / 2])
    shuffled = rows.assign(**{c: np.random.default_rng(0).normal(size=2) for c in ROTATION_COLUMNS})
    np.testing.assert_array_equal(apparent_spans(manifest, shuffled), spans)      # labels change nothing
    np.testing.assert_array_equal(apparent_spans(manifest), [span_650])           # the dataset's one geometry

    images = np.stack(images)
    following = network_input(images, NetworkInput(64, 64, "linear", 1, object_px=40.0), spans=spans)[:, 0].numpy()
    fixed = network_input(images, NetworkInput(64, 64, "linear", 1))[:, 0].numpy()

    def correlation(a, b):
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    assert correlation(*following) > 0.9                        # the same input up to resampling
    assert correlation(*fixed) < correlation(*following) - 0.3
    with pytest.raises(SpecError, match="object_span_px = None: the object's apparent span"):
        network_input(images, NetworkInput(64, 64, "linear", 1, object_px=40.0))
    with pytest.raises(SpecError, match="object_px = 4: 0 .* or 8-4096"):
        NetworkInput(64, 64, "linear", 1, object_px=4).validate()
