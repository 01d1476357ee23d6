"""Benchmark: training samples/s of ``resnet18-svd`` and ``unet`` (``cpu`` presets) as
shipped against today's float32 path, through rsobench's own jobs and trainer, in one run.

On real renders (a dataset made by ``rsobench generate``), for each method it builds the
job of each path once (:func:`rsobench.learn.train.job_class`, the dataset's first
condition, recovery ``none``) and times, alternating the paths, ``--repeats`` epochs of
``--steps`` training steps each: :func:`rsobench.learn.train.fit` from the same initial
weights into a fresh run folder, so with the val pass and the checkpoints of the epoch,
as ``rsobench train`` runs it (the default steps are one epoch of iss-small's 800 training
images). A one-step epoch of each path warms up first. The paths:

- ``shipped``: the preset as ``baselines/<method>.toml`` sets it (``--param`` over it, to
  try other settings);
- ``fp32``: the path of the presets before ``precision``, ``channels_last`` and
  ``fused_adam`` existed: ``precision = "fp32"``, ``channels_last = false``, ``fused_adam
  = false``, and for the U-Net ``deterministic = true`` (torch's own convolutions).

It prints each epoch's samples/s (end to end, and of the training steps alone), the
medians, and last the line ``resnet18 ratio R1, unet ratio R2``: the median over repeats
of the shipped / fp32 samples/s, end to end.

Usage: ``python benchmarks/bench_train.py [--dataset ~/.cache/rsobench/data/iss-small-1.0.0]
[--repeats 2] [--steps-resnet18 25] [--steps-unet 100] [--param KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
import tomllib
from dataclasses import asdict
from pathlib import Path

import torch

from rsobench.learn.train import LATER_SETTINGS, fit, job_class, train_settings

DEFAULT_DATASET = Path("~/.cache/rsobench/data/iss-small-1.0.0")
FP32 = {"resnet18-svd": dict(LATER_SETTINGS), "unet": {**LATER_SETTINGS, "deterministic": True}}
NAMES = {"resnet18-svd": "resnet18", "unet": "unet"}


def parse_params(items: list[str]) -> dict:
    """``key=value`` pairs, the values read as TOML (as ``rsobench train --param``)."""
    params = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            params[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            params[key.strip()] = value
    return params


class Variant:
    """One path of a method: its job (built once), its initial weights and its timings."""

    def __init__(self, method: str, params: dict, dataset: Path, results: Path):
        self.settings = train_settings(method, params, epochs=1)
        self.job = job_class(method)(method, self.settings, dataset, None, results, torch.device("cpu"), False,
                                     "none", {})
        self.initial = copy.deepcopy(self.job.model.state_dict())
        self.full_size = self.job.train_size
        self.rates, self.step_rates = [], []

    def epoch(self, steps: int, out: Path) -> tuple[float, float]:
        """samples/s of one epoch of ``steps`` steps, end to end and of the steps alone."""
        job = self.job
        job.model.load_state_dict(self.initial)
        job.train_size = min(steps * self.settings.batch_size, self.full_size)
        validate, val_seconds = job.validate, []

        def timed_validate():
            start = time.perf_counter()
            scores = validate()
            val_seconds.append(time.perf_counter() - start)
            return scores

        job.validate = timed_validate
        try:
            start = time.perf_counter()
            fit(job, Path(tempfile.mkdtemp(dir=out)), progress=False)
            seconds = time.perf_counter() - start
        finally:
            job.validate = validate
        return job.train_size / seconds, job.train_size / (seconds - val_seconds[0])


def bench(method: str, steps: int, repeats: int, params: dict, dataset: Path, out: Path) -> float:
    """Times both paths of ``method``; prints their rates and returns the median ratio."""
    paths = {"shipped": Variant(method, params, dataset, out / "results"),
             "fp32": Variant(method, FP32[method], dataset, out / "results")}
    for name, path in paths.items():
        changed = {k: v for k, v in asdict(path.settings).items() if k in FP32[method]}
        print(f"{method} {name}: {changed}, batch {path.settings.batch_size}, {steps} steps", flush=True)
        path.epoch(1, out)                                # warm-up: oneDNN's primitives, caches
    for repeat in range(repeats):
        for name, path in paths.items():
            rate, step_rate = path.epoch(steps, out)
            path.rates.append(rate)
            path.step_rates.append(step_rate)
            print(f"  {repeat + 1}/{repeats} {name}: {rate:.1f} samples/s end to end, "
                  f"{step_rate:.1f} in the training steps", flush=True)
    for name, path in paths.items():
        print(f"{method} {name}: median {statistics.median(path.rates):.1f} samples/s end to end, "
              f"{statistics.median(path.step_rates):.1f} in the training steps")
    return statistics.median(a / b for a, b in zip(paths["shipped"].rates, paths["fp32"].rates))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--steps-resnet18", type=int, default=25)
    parser.add_argument("--steps-unet", type=int, default=100)
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="a setting of the shipped path over the preset's (both methods)")
    args = parser.parse_args()
    dataset = args.dataset.expanduser()
    if not (dataset / "manifest.json").is_file():          # written last, by a finished generate
        sys.exit(f"--dataset {dataset}: no finished dataset there; make it with `rsobench generate --spec "
                 f"{dataset.name} --out {dataset.parent}` (a few minutes for iss-small-1.0.0 on 2 cores)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {dataset}", flush=True)
    ratios = {}
    with tempfile.TemporaryDirectory(prefix="rsobench-bench-train-") as out:
        for method, steps in (("resnet18-svd", args.steps_resnet18), ("unet", args.steps_unet)):
            ratios[method] = bench(method, steps, args.repeats, parse_params(args.param), dataset, Path(out))
    print(", ".join(f"{NAMES[m]} ratio {r:.2f}" for m, r in ratios.items()))


if __name__ == "__main__":
    main()
