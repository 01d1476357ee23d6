"""Scoring a file of predictions made outside rsobench (``rsobench score``).

Most users of a benchmark train in their own code and ask it to score a file, as BOP's
toolkit scores a CSV of estimates and the SPEED+ challenge a file of quaternions. This
module reads such a file, checks it against a split of a dataset and writes the same
per-sample table and record as :func:`rsobench.bench.evaluate.evaluate` (the same metric
functions), with ``method.kind = "submitted"``, the file's sha256 and the user's label.

Pose predictions: a CSV or Parquet table with ``sample_id`` and the rotation in exactly one
of the documented forms, body to camera as the index's labels (docs/conventions.md):
``r00``..``r22`` (row-major ``R``); ``qw, qx, qy, qz`` (scalar first, either sign; a norm
within :data:`QUATERNION_TOL` of 1 is normalised, another is a failed row); or
``euler_x, euler_y, euler_z`` (the dataset's Euler convention: ``R = camera_rotation_world
@ from_euler('xyz', euler)``). Or a SPEED+ label file as ``rsobench export --format
speedplus`` writes it (a JSON list of ``filename`` ``img<sample_id>.png`` and
``q_vbs2tango`` or ``q_vbs2tango_true``).

One rule for what a row holds, whatever form it came in: a row that is not a rotation (NaN
or infinite values, a zero or far-from-unit quaternion, a matrix that is not orthonormal
with det +1 within the metrics' tolerance) is a failed row with its reason, and a failed or
missing row is scored at the metric's worst value (an angular error of pi), as a built-in
method's is (:mod:`rsobench.bench.evaluate`): leaving out or spoiling the hardest images
never improves a score.

Recovery predictions: a folder of ``<sample_id>.npy``, ``.fits`` or 16-bit ``.png``
images on the photometric scale (a PNG holds ``round(65535 * value)``, as ``rsobench
export`` writes it), or one ``images.npy`` (N, H, W) with ``sample_ids.npy`` (N,). A
non-finite image is a failed row, scored at the worse of no recovery's value on that image
and the submission's own worst row.

Refused, with a one-line error (exit 2 in the CLI) and nothing written: a problem of the
file, not of a row: a sample id that is not in the dataset or is in another split, a
duplicate, a missing sample (unless ``allow_missing``: then a failed row "missing"), a file
of the wrong shape or columns.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..dataset.layout import ROTATION_COLUMNS, load_images
from ..errors import SpecError, require
from ..files import canonical_sha256, sha256_file, write_parquet
from ..methods.store import split_rows
from .evaluate import EvaluateResult, pose_metrics, pose_results, recovery_metrics, recovery_results
from .records import new_record, record_path, write_record

QUATERNION_TOL = 1e-3               # |‖q‖ - 1| up to which a quaternion is normalised
QUATERNION_COLUMNS = ["qw", "qx", "qy", "qz"]
EULER_COLUMNS = ["euler_x", "euler_y", "euler_z"]
SUBMITTED = "submitted"
_LABEL_RE = re.compile(r"^[a-z0-9][a-z0-9._-]*$")
_SPEEDPLUS_NAME = re.compile(r"^img(\d+)\.\w+$")
IMAGE_SUFFIXES = (".npy", ".fits", ".png")


class _Submitted:
    """What a record says of the method behind a submitted file: its name and sha256."""

    def __init__(self, path: Path):
        self.params = {"file": path.name, "sha256": sha256_file(path) if path.is_file() else _folder_sha256(path)}


def _folder_sha256(folder: Path) -> str:
    """sha256 of a folder's files: the canonical JSON of their names and sha256."""
    return canonical_sha256({p.name: sha256_file(p) for p in sorted(folder.iterdir()) if p.is_file()})


def score(dataset: str | Path, predictions: str | Path, task: str = "pose", split: str = "test",
          condition: str | None = None, label: str = SUBMITTED, out: str | Path = "results",
          allow_missing: bool = False) -> EvaluateResult:
    """Score a file (pose) or folder (recovery) of predictions on a split of a dataset.

    Parameters
    ----------
    dataset : path
        A finished dataset folder.
    predictions : path
        See the module docstring for the forms.
    task : {"pose", "recovery"}
    split, condition : str
        As :func:`rsobench.bench.evaluate.evaluate` (condition: the dataset's first by default).
    label : str
        The row's name in records and tables (lower-case letters, digits, '.', '_', '-').
    out : path
        Results folder.
    allow_missing : bool
        Score a file without some of the split's samples (each a failed row) instead of
        refusing it.

    Raises
    ------
    SpecError
        For every refusal of the module docstring, naming the field, the value and what is
        allowed.
    """
    wall = time.perf_counter()
    require(task in ("pose", "recovery"), "--task", task, "pose or recovery")
    require(bool(_LABEL_RE.match(label)), "--label", label,
            "lower-case letters, digits, '.', '_' and '-', starting with a letter or digit")
    path = Path(predictions)
    require(path.exists(), "PREDICTIONS", str(path), "an existing file (pose) or folder (recovery)")
    folder = Path(dataset)
    manifest, condition, rows = split_rows(folder, condition, split)
    if task == "pose":
        ids, values, failure = _read_pose(path, manifest)
    else:
        ids, values = _read_images(path)
        failure = np.array(["" if np.isfinite(v).all() else "non-finite values" for v in values], dtype=object)
    position = _match(ids, folder, condition, rows, split, allow_missing)
    n = len(rows)
    missing = np.setdiff1d(np.arange(n), position)
    full_failure = np.full(n, "", dtype=object)
    full_failure[position] = failure
    full_failure[missing] = "missing"
    method = _Submitted(path)
    if task == "pose":
        predicted = np.full((n, 3, 3), np.nan)
        predicted[position] = values
        table = pose_results(rows, predicted, full_failure)
        metrics = pose_metrics(table)
    else:
        clean = load_images(folder, rows.clean_path)
        images = np.full(clean.shape, np.nan, dtype=np.float32)
        shapes = {v.shape for v in values}
        require(shapes <= {clean.shape[1:]}, "PREDICTIONS", f"images of shape {sorted(shapes)}",
                f"images of the dataset's shape {clean.shape[1:]} (height, width)")
        if values:
            images[position] = np.stack(values)
        samples = pd.DataFrame({"sample_id": rows.sample_id, "failed": full_failure != "",
                                "failure": full_failure.astype(str)})
        table = recovery_results(rows, samples, images, clean, folder)
        metrics = recovery_metrics(table)
    succeeded = table[~table.failed.astype(bool)]
    record_file = record_path(out, manifest["dataset_id"], condition, split, task, label,
                              SUBMITTED if task == "pose" else None)
    samples_path = record_file.with_suffix(".parquet")
    write_parquet(samples_path, table)
    record = new_record(manifest, condition, split, task, SUBMITTED, label, method)
    record["method"].update({"kind": SUBMITTED, "class": None})
    record.update({"metrics": metrics, "metrics_succeeded": (pose_metrics if task == "pose" else recovery_metrics)(
                       succeeded), "samples": n, "failed": int(table.failed.sum()), "missing": len(missing),
                   "seconds_per_image": 0.0, "wall_seconds": time.perf_counter() - wall,
                   "inputs": {"noise": None, "kernel": None}, "results_file": samples_path.name})
    if task == "pose":
        record.update({"recovery": {"label": SUBMITTED, "name": SUBMITTED, "oracle": False, "params": {},
                                    "record": None, "record_sha256": None, "images_sha256": None},
                       "oracle": False, "fit": None})
    else:
        record["discrepancy_not_met"] = None
    write_record(record_file, record)
    return EvaluateResult(record, record_file, samples_path)


def _match(ids: np.ndarray, folder: Path, condition: str, rows: pd.DataFrame, split: str,
           allow_missing: bool) -> np.ndarray:
    """The positions in ``rows`` of the submitted ids; SpecError for an id of another split
    or dataset, a duplicate, or (without ``allow_missing``) a missing sample."""
    from ..dataset.layout import load_index

    ids = np.asarray(ids, dtype=np.int64)
    unique, counts = np.unique(ids, return_counts=True)
    require(not (counts > 1).any(), "sample_id", ", ".join(map(str, unique[counts > 1][:5])),
            "each sample once (these appear more than once)")
    where = {int(s): k for k, s in enumerate(rows.sample_id)}
    foreign = [int(s) for s in ids if int(s) not in where]
    if foreign:
        index = load_index(folder, condition)
        other = index[index.sample_id.isin(foreign)]
        if len(other):
            raise SpecError("sample_id", f"{int(other.sample_id.iloc[0])} (split {other.split.iloc[0]})",
                            f"samples of the {split} split ({len(foreign)} are of another split)")
        raise SpecError("sample_id", str(foreign[0]), f"sample ids of this dataset ({len(foreign)} are not in it: "
                                                      "a file for another dataset?)")
    missing = len(rows) - len(ids)
    require(allow_missing or missing == 0, "PREDICTIONS", f"{missing} of the {len(rows)} {split} samples missing",
            "every sample of the split, or --allow-missing (then each missing one is a failed row)")
    return np.array([where[int(s)] for s in ids], dtype=np.int64)


def _read_pose(path: Path, manifest: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sample ids, (N, 3, 3) rotations, failure reasons) of a pose predictions file."""
    suffix = path.suffix.lower()
    if suffix == ".json":
        return _read_speedplus(path)
    require(suffix in (".csv", ".parquet"), "PREDICTIONS", path.name,
            "a .csv or .parquet table, or a SPEED+ .json label file")
    table = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    require("sample_id" in table, "PREDICTIONS", f"columns {list(table.columns)[:12]}", "a sample_id column")
    forms = [name for name, columns in (("matrix", ROTATION_COLUMNS), ("quaternion", QUATERNION_COLUMNS),
                                        ("euler", EULER_COLUMNS)) if set(columns) <= set(table.columns)]
    require(len(forms) == 1, "PREDICTIONS", f"columns {list(table.columns)[:12]}",
            "exactly one rotation form: r00..r22, or qw,qx,qy,qz, or euler_x,euler_y,euler_z")
    ids = table.sample_id.to_numpy()
    require(np.isfinite(ids.astype(float)).all(), "sample_id", "NaN", "integer sample ids")
    if forms[0] == "matrix":
        values, failure = _finite(table[ROTATION_COLUMNS])
        values = values.reshape(-1, 3, 3)
    elif forms[0] == "quaternion":
        values, failure = _from_quaternions(*_finite(table[QUATERNION_COLUMNS]))
    else:
        from scipy.spatial.transform import Rotation

        angles, failure = _finite(table[EULER_COLUMNS])
        camera = np.asarray(manifest["camera_rotation_world"], dtype=np.float64)
        values = np.full((len(angles), 3, 3), np.nan)
        ok = failure == ""
        if ok.any():
            values[ok] = camera @ Rotation.from_euler("xyz", angles[ok]).as_matrix()
    return ids, values, failure


def _finite(columns: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The columns' values and a failure reason per row: "non-finite values" where a value
    is NaN or infinite ("" elsewhere)."""
    values = columns.to_numpy(np.float64)
    bad = ~np.isfinite(values).all(axis=1)
    return values, np.where(bad, "non-finite values", "").astype(object)


def _from_quaternions(q: np.ndarray, failure: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices of scalar-first quaternions; a row that already failed (``failure``)
    or whose norm is more than QUATERNION_TOL from 1 (a zero quaternion among them) is a
    failure (its matrix left NaN)."""
    from scipy.spatial.transform import Rotation

    failure = np.asarray(failure, dtype=object).copy()
    norms = np.linalg.norm(np.where(np.isfinite(q), q, 0.0), axis=1)
    off = (failure == "") & (np.abs(norms - 1) > QUATERNION_TOL)
    failure[off] = [f"quaternion norm {v:.6f} (allowed 1 +- {QUATERNION_TOL:g})" for v in norms[off]]
    ok = failure == ""
    matrices = np.full((len(q), 3, 3), np.nan)
    if ok.any():
        unit = q[ok] / norms[ok, None]
        matrices[ok] = Rotation.from_quat(unit[:, [1, 2, 3, 0]]).as_matrix()
    return matrices, failure


def _read_speedplus(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        entries = json.loads(path.read_text())
    except ValueError as exc:
        raise SpecError("PREDICTIONS", path.name, f"a JSON list of SPEED+ labels ({exc})") from None
    require(isinstance(entries, list) and all(isinstance(e, dict) for e in entries), "PREDICTIONS", path.name,
            "a JSON list of SPEED+ labels ({filename, q_vbs2tango})")
    ids, quaternions = [], []
    for entry in entries:
        match = _SPEEDPLUS_NAME.match(str(entry.get("filename", "")))
        require(match is not None, "filename", entry.get("filename"), "img<sample_id>.png as rsobench export names it")
        q = entry.get("q_vbs2tango", entry.get("q_vbs2tango_true"))
        require(isinstance(q, list) and len(q) == 4, "q_vbs2tango", q, "a list of 4 numbers (qw, qx, qy, qz)")
        ids.append(int(match.group(1)))
        quaternions.append(q)
    values, failure = _from_quaternions(*_finite(pd.DataFrame(quaternions, dtype=np.float64)))
    return np.array(ids, dtype=np.int64), values, failure


def _read_images(path: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """(sample ids, images) of a recovery predictions folder."""
    require(path.is_dir(), "PREDICTIONS", str(path), "a folder of <sample_id>.npy/.fits/.png images, or of "
                                                      "images.npy and sample_ids.npy")
    stacked = path / "images.npy"
    if stacked.is_file():
        require((path / "sample_ids.npy").is_file(), "PREDICTIONS", str(path),
                "sample_ids.npy beside images.npy (the sample id of each image, in order)")
        images, ids = np.load(stacked), np.load(path / "sample_ids.npy")
        require(images.ndim == 3 and ids.shape == (len(images),), "PREDICTIONS",
                f"images.npy {images.shape}, sample_ids.npy {ids.shape}", "(N, H, W) images and (N,) sample ids")
        return ids.astype(np.int64), [np.asarray(im, dtype=np.float32) for im in images]
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    require(bool(files), "PREDICTIONS", str(path), f"images named <sample_id>{'/'.join(IMAGE_SUFFIXES)}")
    ids, images = [], []
    for file in files:
        require(file.stem.isdigit(), "PREDICTIONS", file.name, "files named <sample_id>.npy, .fits or .png")
        ids.append(int(file.stem))
        images.append(_read_image(file))
    return np.array(ids, dtype=np.int64), images


def _read_image(file: Path) -> np.ndarray:
    suffix = file.suffix.lower()
    if suffix == ".npy":
        image = np.load(file)
    elif suffix == ".fits":
        from astropy.io import fits

        image = fits.getdata(file)
    else:
        from PIL import Image

        with Image.open(file) as png:
            require(png.mode in ("I;16", "I;16B", "I"), "PREDICTIONS", f"{file.name} (mode {png.mode})",
                    "16-bit greyscale PNG (round(65535 * value))")
            image = np.asarray(png, dtype=np.float64) / 65535.0
    image = np.asarray(image, dtype=np.float32)
    require(image.ndim == 2, "PREDICTIONS", f"{file.name} of shape {image.shape}", "one 2-D image per file")
    return image
