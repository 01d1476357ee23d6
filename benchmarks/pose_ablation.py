"""The pose ablations after ``make demo``: rotation representations and training seeds.

Usage: python benchmarks/pose_ablation.py [--dataset data/iss-small-1.0.0] [--recovery none]
       [--representations 6d quat euler] [--seeds 1 2] [--results results] [--checkpoints checkpoints]

Trains ``resnet18-svd`` (CPU defaults) on one recovery variant once per extra rotation
representation (seed 0) and once per extra seed (SVD head), evaluates each on the test
split and prints one line per run. ``make demo`` has already trained the default (SVD,
seed 0); ``rsobench leaderboard`` then writes the ablation and seed tables
(``-pose-ablation.md``, ``-pose-seeds.md``) from the records.
"""

from __future__ import annotations

import argparse
import time

from rsobench.bench.evaluate import evaluate
from rsobench.learn.train import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="data/iss-small-1.0.0")
    parser.add_argument("--recovery", default="none")
    parser.add_argument("--representations", nargs="*", default=["6d", "quat", "euler"])
    parser.add_argument("--seeds", nargs="*", type=int, default=[1, 2])
    parser.add_argument("--results", default="results")
    parser.add_argument("--checkpoints", default="checkpoints")
    args = parser.parse_args()
    runs = [({"rotation": r}, 0) for r in args.representations] + [({}, seed) for seed in args.seeds]
    for params, seed in runs:
        t0 = time.perf_counter()
        run = train("resnet18-svd", args.dataset, params=params, seed=seed, recovery=args.recovery,
                    out=args.checkpoints, results=args.results, progress=False)
        record = evaluate("resnet18-svd", args.dataset, recovery=args.recovery, out=args.results,
                          params={"checkpoint": str(run.best)}, progress=False).record
        error = record["metrics"]["angular_error"]
        print(f"{record['method']['label']} ({params or 'svd'}, seed {seed}) after {args.recovery}: test mean "
              f"{error['mean']:.3f} rad, median {error['median']:.3f}, within 30 deg {100 * error['acc_30deg']:.0f}%; "
              f"best val {run.best_val:.3f} at epoch {run.best_epoch}; {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
