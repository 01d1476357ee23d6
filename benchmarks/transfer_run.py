"""The transfer table's runs: methods learnt on the station's nominal condition, scored on every
(object, pass, condition), with in-domain references.

Usage: python benchmarks/transfer_run.py [--data data] [--results results-transfer]
       [--checkpoints checkpoints-transfer] [--board leaderboard/transfer] [--seeds 0 1 2]
       [--steps 1 2 3 4 5 6] [--in-domain COLUMN ...]

Columns: the five conditions of ``iss-small`` 1.1.0, the high pass (``iss-small-high``) and
the five conditions of the rocket body (``sl16-small``); each dataset is generated first
(``rsobench generate``; the renders and ePSFs are reused where they exist). In order:

1. the classical recovery rows (``none``, ``arnoldi-tikhonov``, ``hgmres``,
   ``gk-tikhonov``) on every column, each with that column's own ePSF;
2. ``unet`` and ``gk-unet`` trained on ``iss-small-1.1.0/nominal`` (one run a seed), scored
   on every column;
3. ``resnet18-svd`` on ``none`` trained there (a run a seed), scored on the station's
   columns (a pose means something only for the object it was learnt on), and
   ``nearest-train`` on each of them (it fits each column's own train split);
4. the same for the rocket body: ``resnet18-svd`` trained on ``sl16-small/nominal``,
   scored on its columns, and ``nearest-train`` on each;
5. ``unet`` and ``gk-unet`` retrained on every other column (or on the ``--in-domain``
   columns, named ``<dataset_id>/<condition>``; a run a seed), scored there: each column's
   in-domain reference;
6. the leaderboard of every record under ``--results``, in ``--board`` (its tables per
   dataset and condition, ``iss-small-1.1.0-nominal-test-transfer.{md,csv,png}`` and
   ``-transfer-paired.{md,csv}``).

``--steps`` runs some of the steps (the datasets are always generated or found first): for
example ``--steps 1 2 3 4 6`` leaves out the retrained references, ``--steps 5 6`` adds
them to a finished run. Every stage reuses what is done (trainings resume or return at
once, restorations come from the store), so the same command continues an interrupted
run. One line per stage; the last line gives the wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from leaderboard_run import _line, _pose_line, _recovery_line

from rsobench.bench.evaluate import evaluate
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.study.protocols import CLASSICAL, POSE_METHOD, UNETS
from rsobench.dataset.generate import dataset_folder, generate
from rsobench.dataset.spec import find_spec, load_spec
from rsobench.learn.train import train

STATION, HIGH_PASS, ROCKET_BODY = "iss-small", "iss-small-high", "sl16-small"
REFERENCE_CONDITION = "nominal"


def run(data: Path, results: Path, checkpoints: Path, board: Path, seeds: list[int], steps: set[int],
        in_domain: list[str] | None = None) -> None:
    t0 = time.perf_counter()
    specs = {name: load_spec(find_spec(name)) for name in (STATION, HIGH_PASS, ROCKET_BODY)}
    folders = {name: dataset_folder(spec, data) for name, spec in specs.items()}
    station = [(folders[name], c.name) for name in (STATION, HIGH_PASS) for c in specs[name].conditions]
    body = [(folders[ROCKET_BODY], c.name) for c in specs[ROCKET_BODY].conditions]
    reference = folders[STATION]
    retrained = [(folder, condition) for folder, condition in station + body
                 if (folder, condition) != (reference, REFERENCE_CONDITION)]
    if in_domain is not None:
        known = {f"{folder.name}/{condition}": (folder, condition) for folder, condition in retrained}
        unknown = [c for c in in_domain if c not in known]
        if unknown:
            raise SystemExit(f"error: --in-domain {' '.join(unknown)}: not a column to retrain in; "
                             f"allowed: {', '.join(known)}")
        retrained = [known[c] for c in in_domain]
    for name, spec in specs.items():
        if not (folders[name] / "manifest.json").is_file():
            generate(spec, out=data, progress=False)
        _line("dataset", t0, str(folders[name]))
    common = {"out": results, "progress": False}

    if 1 in steps:
        for folder, condition in station + body:
            for method in CLASSICAL:
                record = evaluate(method, folder, condition=condition, **common).record
                _line("recovery", t0, f"{folder.name}/{condition}: {_recovery_line(record)}")
    if 2 in steps:
        for method in UNETS:
            for seed in seeds:
                trained = train(method, reference, condition=REFERENCE_CONDITION, seed=seed, out=checkpoints,
                                results=results, progress=False)
                for folder, condition in station + body:
                    record = evaluate(method, folder, condition=condition, params={"checkpoint": str(trained.best)},
                                      **common).record
                    _line("recovery", t0, f"{folder.name}/{condition}: {_recovery_line(record)} (seed {seed})")
    for step, home, targets in ((3, reference, station), (4, folders[ROCKET_BODY], body)):
        if step not in steps:
            continue
        for seed in seeds:
            trained = train(POSE_METHOD, home, condition=REFERENCE_CONDITION, seed=seed, out=checkpoints,
                            results=results, progress=False)
            for folder, condition in targets:
                record = evaluate(POSE_METHOD, folder, condition=condition, params={"checkpoint": str(trained.best)},
                                  **common).record
                _line("pose", t0, f"{folder.name}/{condition}: {_pose_line(record)} (seed {seed}, "
                                  f"{trained.epochs} epochs)")
        for folder, condition in targets:
            record = evaluate("nearest-train", folder, condition=condition, **common).record
            _line("pose", t0, f"{folder.name}/{condition}: {_pose_line(record)}")
    if 5 in steps:
        for folder, condition in retrained:
            for method in UNETS:
                for seed in seeds:
                    trained = train(method, folder, condition=condition, seed=seed, out=checkpoints,
                                    results=results, progress=False)
                    record = evaluate(method, folder, condition=condition, params={"checkpoint": str(trained.best)},
                                      **common).record
                    _line("in domain", t0, f"{folder.name}/{condition}: {_recovery_line(record)} (seed {seed})")
    if 6 in steps:
        build_leaderboard(results, board)
        _line("done", t0, f"leaderboard in {board}; wall time {(time.perf_counter() - t0) / 60:.1f} min")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data", type=Path)
    parser.add_argument("--results", default="results-transfer", type=Path)
    parser.add_argument("--checkpoints", default="checkpoints-transfer", type=Path)
    parser.add_argument("--board", default="leaderboard/transfer", type=Path)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", nargs="+", type=int, choices=range(1, 7), default=list(range(1, 7)),
                        help="the steps to run (default all; see the usage above)")
    parser.add_argument("--in-domain", nargs="+", metavar="COLUMN",
                        help="step 5 on these columns only (<dataset_id>/<condition>; default every other column)")
    args = parser.parse_args()
    run(args.data, args.results, args.checkpoints, args.board, args.seeds, set(args.steps), args.in_domain)


if __name__ == "__main__":
    main()
