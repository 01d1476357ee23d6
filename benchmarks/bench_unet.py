"""Training and inference speed of the U-Net presets, in images per second (medians).

Usage: python benchmarks/bench_unet.py [--repeats 5] [--steps 4] [--device auto]

For each preset (cpu: 16 base filters on 96 px crops; paper: 64 base filters on full
135 x 240 frames), times training steps (forward, MSE, backward, Adam inside Lookahead)
with the preset's batch size, in torch's deterministic mode (oneDNN off, the default of
``rsobench train``) and with oneDNN on, and inference on full frames without gradients.
Each figure is the median over ``--repeats`` runs of ``--steps`` steps after one
warm-up step, on random inputs of the dataset's shape. Runs on the GPU when one is there
(``--device auto``); quote ratios measured in the same run.
"""

from __future__ import annotations

import argparse

import torch

from rsobench.learn.lookahead import Lookahead
from rsobench.learn.train import resolve_device, train_settings
from rsobench.learn.unet import UNet, parameter_count
from timing import median_rate

FRAME = (135, 240)


def train_rate(model, optimizer, shape, batch: int, steps: int, repeats: int, device) -> float:
    x = torch.rand(batch, 1, *shape, device=device)
    y = torch.rand(batch, 1, *shape, device=device)

    def step():
        loss = torch.nn.functional.mse_loss(model(x), y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    model.train()
    return median_rate(step, batch, steps, repeats, device)


def inference_rate(model, batch: int, steps: int, repeats: int, device) -> float:
    x = torch.rand(batch, 1, *FRAME, device=device)
    model.eval()
    with torch.no_grad():
        return median_rate(lambda: model(x), batch, steps, repeats, device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--presets", nargs="*", default=["cpu", "paper"])
    args = parser.parse_args()
    device = resolve_device(args.device)
    print(f"device {device}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    for preset in args.presets:
        settings = train_settings("unet", {"preset": preset})
        model = UNet(settings.model_config()).to(device)
        optimizer = Lookahead(torch.optim.Adam(model.parameters(), lr=settings.lr), k=6)
        shape = (settings.crop_px, settings.crop_px) if settings.crop_px else FRAME
        rates = {}
        for deterministic in (True, False):
            torch.backends.mkldnn.enabled = not deterministic
            rates[deterministic] = train_rate(model, optimizer, shape, settings.batch_size, args.steps,
                                              args.repeats, device)
        torch.backends.mkldnn.enabled = True
        infer = inference_rate(model, settings.batch_size, args.steps, args.repeats, device)
        print(f"{preset}: {parameter_count(model) / 1e6:.2f}M parameters; training on {shape[0]} x {shape[1]}: "
              f"{rates[True]:.1f} images/s deterministic, {rates[False]:.1f} with oneDNN "
              f"({rates[False] / rates[True]:.2f}x); inference on {FRAME[0]} x {FRAME[1]}: {infer:.1f} images/s")


if __name__ == "__main__":
    main()
