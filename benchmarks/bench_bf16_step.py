"""Benchmark: one training step of the ``unet`` cpu preset's network in bfloat16 autocast
against float32, on this CPU, in one run: what ``precision = "auto"`` decides by.

A bare step (forward under the autocast, the MSE in float32, backward, Adam) of the
preset's U-Net (``baselines/unet.toml``: base filters, depth, residual; its batch and crop;
NHWC as the preset keeps it) on random 96 px crops, the two paths alternating after a
warm-up step, ``--repeats`` rounds of ``--steps`` steps each. It prints the median ms per
step of each path, the CPU's vector units (:func:`rsobench.machine.cpu_vector_units`),
what ``auto`` picks here, and last the line ``bf16 / fp32 step time R``: above 1, bfloat16
is emulated here and slower. No dataset needed; about a minute on 2 cores.

Usage: ``python benchmarks/bench_bf16_step.py [--repeats 3] [--steps 5]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from rsobench.learn.train import precision_on, train_settings
from rsobench.learn.unet import UNet
from rsobench.machine import cpu_vector_units


def step_seconds(precision: str, settings, steps: int) -> float:
    """Mean seconds of ``steps`` training steps in ``precision`` (after one warm-up step)."""
    torch.manual_seed(0)
    model = UNet(settings.model_config()).to(memory_format=torch.channels_last)
    adam = torch.optim.Adam(model.parameters(), lr=settings.lr)
    x = torch.randn(settings.batch_size, 1, settings.crop_px, settings.crop_px).to(memory_format=torch.channels_last)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = model(x)
        loss = torch.nn.functional.mse_loss(out.float(), x)
        adam.zero_grad()
        loss.backward()
        adam.step()

    step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=5)
    args = parser.parse_args()
    settings = train_settings("unet")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; CPU vector units {cpu_vector_units()}; "
          f"precision = 'auto' runs {precision_on(settings, torch.device('cpu'))} here")
    times = {"fp32": [], "bf16": []}
    for _ in range(args.repeats):
        for precision in times:
            times[precision].append(step_seconds(precision, settings, args.steps))
            print(f"  {precision}: {times[precision][-1] * 1000:.0f} ms/step", flush=True)
    medians = {k: statistics.median(v) for k, v in times.items()}
    print(f"medians: fp32 {medians['fp32'] * 1000:.0f} ms, bf16 {medians['bf16'] * 1000:.0f} ms")
    print(f"bf16 / fp32 step time {medians['bf16'] / medians['fp32']:.2f}")


if __name__ == "__main__":
    main()
