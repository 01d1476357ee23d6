"""Headroom for pose: does the clean oracle measurably help a pose row here?

A claim that recovery helps pose is testable only where the pose model trained and scored
on the clean renders is measurably better than on ``none`` (DESIGN: "Headroom first"). The
severity ladder (:mod:`rsobench.study.ladder`) and the paper's study
(:mod:`rsobench.study.reproduce`) read it from a board's records to decide which recovery
variants are worth more seeds; until every record is in, the answer is unknown (None).
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ..bench.compare import PairedDifference, error_matrix, paired_difference, shared_images


def load_errors(board: Path, paths: list[str], every: bool = True) -> list[pd.DataFrame] | None:
    """The per-sample results of records (board-relative paths of their JSON files); None
    unless every one is in the board (``every``), else those that are (maybe none)."""
    frames = []
    for relative in paths:
        record_file = board / relative
        if not record_file.is_file():
            if every:
                return None
            continue
        record = json.loads(record_file.read_text())
        frames.append(pd.read_parquet(record_file.with_name(record["results_file"])))
    return frames


def headroom(board: Path, none: list[str], clean: list[str]) -> PairedDifference | None:
    """``clean - none`` in mean angular error, paired on the same test images with seeds and
    images resampled (:func:`rsobench.bench.compare.paired_difference`), from the records
    ``none`` and ``clean`` (one per seed); None while any of them is missing."""
    rows = [load_errors(board, paths) if paths else None for paths in (none, clean)]
    if not all(rows):
        return None
    ids = shared_images(*rows)
    return paired_difference(error_matrix(rows[1], ids), error_matrix(rows[0], ids))


def measurably_helps(difference: PairedDifference | None) -> bool:
    """Clean is measurably better than none (the interval of clean - none lies below 0)."""
    return difference is not None and difference.verdict == "helps"
