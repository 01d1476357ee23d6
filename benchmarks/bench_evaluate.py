"""Benchmark: ``rsobench evaluate gk-tikhonov`` images/s in this process against a dask
LocalCluster of 2 workers, in one run.

It makes a dataset once (the ``iss-small`` spec with ``--frames`` uniform orientations at
4 spp: the render quality does not change the deconvolution's cost), then times, alternating,
``repeats`` times each: ``evaluate`` of the train split with ``workers=1`` (in this process)
and with ``workers=2`` (a LocalCluster started and closed by the call), each into a fresh
results folder so that the restoration runs. It reports the median images/s over the whole
call (cluster start-up included), the median start-up of an empty 2-worker LocalCluster,
the rate without it, and the ratio of 2 workers to 1.

Usage: ``python benchmarks/bench_evaluate.py [--repeats 3] [--frames 240]``
"""

from __future__ import annotations

import argparse
import copy
import shutil
import statistics
import tempfile
import time
import tomllib
from pathlib import Path

from rsobench.bench.evaluate import evaluate
from rsobench.dataset.generate import generate
from rsobench.dataset.spec import spec_from_dict

REPO = Path(__file__).resolve().parent.parent


def bench_dataset(frames: int, out: Path) -> Path:
    data = copy.deepcopy(tomllib.loads((REPO / "datasets" / "iss-small.toml").read_text()))
    data["name"] = f"bench-evaluate-{frames}"
    data["orientations"] = {"kind": "uniform", "count": frames}
    data["render"]["samples"] = 4
    return generate(spec_from_dict(data, base_dir=REPO / "datasets"), out=out, progress=False).folder


def time_evaluate(dataset: Path, workers: int) -> tuple[float, int]:
    """Seconds of one ``evaluate gk-tikhonov`` of the train split, and its image count."""
    results = Path(tempfile.mkdtemp(prefix="rsobench-bench-results-"))
    start = time.perf_counter()
    result = evaluate("gk-tikhonov", dataset, split="train", out=results, workers=workers, progress=False)
    elapsed = time.perf_counter() - start
    shutil.rmtree(results)
    return elapsed, result.record["samples"]


def cluster_startup_seconds(workers: int) -> float:
    from rsobench.dataset.cluster import dask_client

    start = time.perf_counter()
    with dask_client(workers) as client:
        client.wait_for_workers(workers)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--frames", type=int, default=240)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="rsobench-bench-") as out:
        dataset = bench_dataset(args.frames, Path(out))
        time_evaluate(dataset, 1)                       # warm-up: imports, caches
        seconds = {1: [], 2: []}
        startup = []
        for _ in range(args.repeats):
            for workers in (1, 2):
                elapsed, n = time_evaluate(dataset, workers)
                seconds[workers].append(elapsed)
                print(f"  workers={workers}: {n} images in {elapsed:.1f} s ({n / elapsed:.1f} images/s)", flush=True)
            startup.append(cluster_startup_seconds(2))
    one, two, up = statistics.median(seconds[1]), statistics.median(seconds[2]), statistics.median(startup)
    ratios = [a / b for a, b in zip(seconds[1], seconds[2])]
    print(f"\ngk-tikhonov on {n} images (240 x 135), medians over {args.repeats} repeats, this machine:")
    print(f"  1 worker (in process): {n / one:.1f} images/s")
    print(f"  2 workers (LocalCluster): {n / two:.1f} images/s with start-up, "
          f"{n / max(two - up, 1e-9):.1f} without (start-up {up:.1f} s)")
    print(f"  ratio 2 workers / 1: {statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
