"""What the torch benchmarks share: the median rate of a step, timed on the CPU or a GPU."""

from __future__ import annotations

import statistics
import time

import torch


def sync(device) -> None:
    """Wait for the GPU's queued work (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize()


def median_rate(step, images: int, steps: int, repeats: int, device) -> float:
    """Median images/s of ``step()`` (``images`` each) over ``repeats`` runs of ``steps``
    steps, after one warm-up step."""
    step()
    rates = []
    for _ in range(repeats):
        sync(device)
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        sync(device)
        rates.append(images * steps / (time.perf_counter() - t0))
    return statistics.median(rates)
