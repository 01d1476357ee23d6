"""Every row of the leaderboard, trained and scored: what ``make demo`` and ``make leaderboard`` run.

Usage: python benchmarks/leaderboard_run.py --dataset data/iss-small-1.0.0 [--results results]
       [--checkpoints checkpoints] [--board results/leaderboard] [--seeds 0 1 2]
       [--unet-epochs N] [--pose-epochs N]

In order: the classical recovery baselines (``none``, ``arnoldi-tikhonov``, ``hgmres``,
``gk-tikhonov``); ``unet`` and ``gk-unet`` trained (seed 0) and scored; then for each pose
input (``none``, ``gk-tikhonov``, ``gk-unet``, ``unet`` and the clean-image oracle
``clean``) ``resnet18-svd`` trained once per seed and scored, and ``nearest-train``; the
``random`` control; and the leaderboard from every record under ``--results``.
``--unet-epochs`` and ``--pose-epochs`` shorten the presets' budgets (``make demo``: a
demo budget, which the pose table's Epochs column shows); without them each preset trains
as shipped. Every stage reuses what is done: a trained run resumes from its last epoch or
returns at once, and restorations come from the store, so the same command continues an
interrupted run. One line per stage says what it did and how long it took; the last line
gives the wall time of the whole run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rsobench.bench.evaluate import evaluate
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.study.protocols import CLASSICAL, POSE_INPUTS, POSE_METHOD, UNETS     # the rows of both runs
from rsobench.learn.train import train


def _line(stage: str, t0: float, what: str) -> None:
    print(f"[{time.perf_counter() - t0:7.0f} s] {stage}: {what}", flush=True)


def _recovery_line(record: dict) -> str:
    m = record["metrics"]
    return f"{record['method']['label']}: footprint MSE {m['mse_footprint']['mean']:.3e}, SSIM {m['ssim']['mean']:.4f}"


def _pose_line(record: dict) -> str:
    a = record["metrics"]["angular_error"]
    return (f"{record['method']['label']} after {record['recovery']['label']}: mean {a['mean']:.3f} rad, "
            f"median {a['median']:.3f}, within 30 deg {100 * a['acc_30deg']:.0f}%")


def run(dataset: Path, results: Path, checkpoints: Path, board: Path, seeds: list[int],
        unet_epochs: int | None, pose_epochs: int | None) -> None:
    t0 = time.perf_counter()
    common = {"out": results, "progress": False}
    for method in CLASSICAL:
        _line("recovery", t0, _recovery_line(evaluate(method, dataset, **common).record))
    unet_checkpoints = {}
    for method in UNETS:
        trained = train(method, dataset, epochs=unet_epochs, out=checkpoints, results=results, progress=False)
        unet_checkpoints[method] = str(trained.best)
        record = evaluate(method, dataset, params={"checkpoint": unet_checkpoints[method]}, **common).record
        _line("recovery", t0, f"{_recovery_line(record)} ({trained.epochs} epochs)")
    for recovery in POSE_INPUTS:
        recovery_params = {"checkpoint": unet_checkpoints[recovery]} if recovery in unet_checkpoints else {}
        for seed in seeds:
            trained = train(POSE_METHOD, dataset, epochs=pose_epochs, seed=seed, recovery=recovery,
                            recovery_params=recovery_params, out=checkpoints, results=results, progress=False)
            record = evaluate(POSE_METHOD, dataset, recovery=recovery, recovery_params=recovery_params,
                              params={"checkpoint": str(trained.best)}, **common).record
            _line("pose", t0, f"{_pose_line(record)} (seed {seed}, {trained.epochs} epochs)")
        record = evaluate("nearest-train", dataset, recovery=recovery, recovery_params=recovery_params,
                          **common).record
        _line("pose", t0, _pose_line(record))
    _line("pose", t0, _pose_line(evaluate("random", dataset, **common).record))
    print(build_leaderboard(results, board))
    _line("done", t0, f"leaderboard in {board}; wall time {(time.perf_counter() - t0) / 60:.1f} min")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, type=Path)
    parser.add_argument("--results", default="results", type=Path)
    parser.add_argument("--checkpoints", default="checkpoints", type=Path)
    parser.add_argument("--board", default="results/leaderboard", type=Path)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--unet-epochs", type=int, default=None, help="default: the presets'")
    parser.add_argument("--pose-epochs", type=int, default=None, help="default: the preset's")
    args = parser.parse_args()
    run(args.dataset, args.results, args.checkpoints, args.board, args.seeds, args.unet_epochs, args.pose_epochs)


if __name__ == "__main__":
    main()
