"""Shared fixtures: the tiny spec rendered once per test session, for real."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DATASETS = REPO / "datasets"


@pytest.fixture(scope="session")
def tiny_spec():
    from rsobench.dataset.spec import load_spec

    return load_spec(DATASETS / "iss-tiny.toml")


@pytest.fixture(scope="session")
def tiny_dataset(tiny_spec, tmp_path_factory):
    """The tiny dataset, generated once with one worker; tests must not modify it."""
    from rsobench.dataset.generate import generate

    out = tmp_path_factory.mktemp("tiny")
    result = generate(tiny_spec, out=out, workers=1, progress=False)
    return result.folder


@pytest.fixture(scope="session")
def tiny_board(tiny_dataset, tmp_path_factory):
    """The ``tiny`` study run once per session, its cache seeded with the session's tiny
    dataset (the same spec: the engine takes it as its own): (board, cache, result). Tests
    must not modify it (copy it first)."""
    from rsobench.study.engine import Sitting, run_study
    from rsobench.study.studies import get_study

    root = tmp_path_factory.mktemp("study")
    board, cache = root / "board", root / "cache"
    shutil.copytree(tiny_dataset, cache / "data" / tiny_dataset.name)
    shutil.copytree(tiny_dataset.parent / ".cache", cache / "data" / ".cache")
    study = get_study("tiny")
    result = run_study(study, Sitting(study, board, cache, study.seeds, "cpu", progress=False, echo=lambda _: None))
    assert result.ran and not result.done_before
    return board, cache, result


@pytest.fixture
def tiny_copy(tiny_dataset, tmp_path):
    """A private copy of the tiny dataset that a test may change."""
    target = tmp_path / tiny_dataset.name
    shutil.copytree(tiny_dataset, target)
    return target


def spec_dict(path: Path = DATASETS / "iss-tiny.toml") -> dict:
    import tomllib

    return tomllib.loads(path.read_text())


def write_pose_record(board: Path, relative: str, errors) -> None:
    """A pose record at ``board/relative`` whose per-sample results are ``errors`` (sample
    ids 0, 1, ...): what the study tables read, made up with known errors."""
    import json

    import numpy as np
    import pandas as pd

    path = board / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    results = path.with_suffix(".parquet")
    pd.DataFrame({"sample_id": np.arange(len(errors)), "angular_error": errors}).to_parquet(results)
    path.write_text(json.dumps({"record_schema_version": 3, "results_file": results.name, "metrics": {}}))
