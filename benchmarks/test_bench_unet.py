"""The U-Net presets (:mod:`rsobench.learn.unet`): a training step and inference.

- ``test_unet_train``: one training step (forward, MSE, backward, Adam inside Lookahead)
  on a batch of the preset's size, prepared once by ``rsobench train``'s own batch
  function (crops near the object and the random perspective; ``cpu``: 96 px crops,
  ``paper``: full frames), with deterministic algorithms on as ``rsobench train`` sets
  them, oneDNN off (``deterministic``, the presets' default: bit-identical resume) and on
  (``onednn``, ``--param deterministic=false``). The oneDNN / deterministic ratio is in
  the summary. Batch preparation is not timed.
- ``test_unet_inference``: restoring one evaluation batch of 8 full frames without
  gradients (what ``rsobench evaluate unet`` runs per batch).

The ``paper`` preset (31.0M parameters, for a GPU) is marked ``slow``: ``pytest benchmarks
-m slow`` runs it.
"""

from __future__ import annotations

import pytest

PRESETS = [pytest.param("cpu", id="cpu"), pytest.param("paper", id="paper", marks=pytest.mark.slow)]
EVALUATE_BATCH = 8      # UNetRecovery's batch_size


def _model(preset: str, device):
    from rsobench.learn.train import seeded_model, train_settings
    from rsobench.learn.unet import UNet

    settings = train_settings("unet", {"preset": preset})
    return settings, seeded_model(lambda: UNet(settings.model_config()), 0).to(device)


@pytest.mark.benchmark(group="unet train")
@pytest.mark.parametrize("onednn", [False, True], ids=["deterministic", "onednn"])
@pytest.mark.parametrize("preset", PRESETS)
def test_unet_train(benchmark, record_images, slow_rounds, torch_env, preset, onednn, clean, degraded):
    import numpy as np
    import torch

    from rsobench.learn.recovery import training_batch
    from rsobench.learn.unet import parameter_count
    from rsobench.methods.pose import object_centres

    settings, model = _model(preset, torch_env.device)
    index = np.arange(settings.batch_size)
    x, y = training_batch(torch.from_numpy(degraded), torch.from_numpy(clean), object_centres(clean), index,
                          settings, torch.Generator().manual_seed(0))
    x, y = x.to(torch_env.device), y.to(torch_env.device)
    torch_env.time_training_step(benchmark, slow_rounds, model, settings,
                                 lambda net: torch.nn.functional.mse_loss(net(x), y), onednn)
    record_images(settings.batch_size, preset=preset, input_shape=list(x.shape[-2:]),
                  parameters=parameter_count(model), **torch_env.info(onednn, True))


@pytest.mark.benchmark(group="unet inference")
@pytest.mark.parametrize("preset", PRESETS)
def test_unet_inference(benchmark, record_images, slow_rounds, torch_env, preset, degraded):
    import torch

    settings, model = _model(preset, torch_env.device)
    model.eval()
    x = torch.from_numpy(degraded[:EVALUATE_BATCH])[:, None].to(torch_env.device)

    def infer():
        with torch.no_grad():
            out = model(x)
        torch_env.sync()
        return out

    with torch_env.mode(onednn=True, deterministic_algorithms=False):
        out = benchmark.pedantic(infer, rounds=slow_rounds, warmup_rounds=1)
    assert out.shape == x.shape
    record_images(EVALUATE_BATCH, preset=preset, input_shape=list(x.shape[-2:]), **torch_env.info(True, False))
