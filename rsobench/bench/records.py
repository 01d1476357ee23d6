"""Evaluation records: where they live, what every record holds, finding them again.

Results of a run live under ``<results>/<dataset_id>/<condition>/<split>/<task>/``:
recovery runs as ``recovery/<label>.{json,parquet,examples.npz}``, pose runs as
``pose/<recovery_label>/<label>.{json,parquet}`` (one per pose method and recovery
variant), so a pose record never overwrites a recovery record. Restored images are in
the store beside them (``restored/``, see :mod:`rsobench.methods.store`).

Every record holds: ``record_schema_version``, ``task``, ``dataset`` (name, version, id,
spec sha256), ``condition``, ``split``, ``method`` (name, label, class, resolved
parameters), metric summaries with the number of images they were taken over,
``samples``, ``failed``, time per image, ``hardware``, ``torch`` (version and device,
for a method that runs torch), ``checkpoint`` (path, sha256 and training provenance of
a learned method), ``rsobench_version``, ``git_commit`` (``-dirty`` when the
checkout had uncommitted changes), ``created_utc`` and ``results_file``.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from datetime import datetime, timezone
from pathlib import Path

from .. import __version__
from ..dataset.layout import files_sha256
from ..files import write_json
from ..machine import cpu_vector_units

RECORD_SCHEMA_VERSION = 2


def split_dir(results: str | Path, dataset_id: str, condition: str, split: str) -> Path:
    """``<results>/<dataset_id>/<condition>/<split>``."""
    return Path(results) / dataset_id / condition / split


def record_path(results: str | Path, dataset_id: str, condition: str, split: str, task: str, label: str,
                recovery_label: str | None = None) -> Path:
    """Where the record of a run goes (see the module docstring)."""
    folder = split_dir(results, dataset_id, condition, split) / task
    if task == "pose":
        folder = folder / recovery_label
    return folder / f"{label}.json"


def trained_elsewhere(instance, manifest: dict, condition: str) -> dict | None:
    """The domain a learned method learnt in, ``{"dataset_id", "condition"}``, when it is
    scored outside it (a dataset of another spec, or another condition); None in its own
    domain and for methods that do not learn."""
    training = getattr(instance, "training", None)
    if not training:
        return None
    if training["dataset"]["spec_sha256"] == manifest["spec_sha256"] and training["condition"] == condition:
        return None
    return {"dataset_id": training["dataset"]["dataset_id"], "condition": training["condition"]}


def record_label(label: str, trained_in: dict | None) -> str:
    """A run's label in records: ``label@<dataset_id>+<condition>`` for a transfer result
    (see :func:`trained_elsewhere`; ``+`` is in neither name), so that it never replaces
    the in-domain run's record."""
    return label if trained_in is None else f"{label}@{trained_in['dataset_id']}+{trained_in['condition']}"


def new_record(manifest: dict, condition: str, split: str, task: str, method: str, label: str, instance) -> dict:
    """The fields every record shares; the caller adds metrics, counts and times."""
    return {
        "record_schema_version": RECORD_SCHEMA_VERSION,
        "task": task,
        "dataset": {"name": manifest["name"], "version": manifest["version"], "dataset_id": manifest["dataset_id"],
                    "spec_sha256": manifest["spec_sha256"], "files_sha256": files_sha256(manifest)},
        "condition": condition,
        "split": split,
        "method": {"name": method, "label": label,
                   "class": f"{type(instance).__module__}.{type(instance).__qualname__}",
                   "params": dict(getattr(instance, "params", {}))},
        "hardware": hardware(),
        "torch": torch_info(instance),
        "checkpoint": getattr(instance, "checkpoint_info", None),
        "rsobench_version": __version__,
        "git_commit": git_commit(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="microseconds"),
    }


def write_record(path: Path, record: dict) -> None:
    """Write a record atomically."""
    write_json(path, record)


def load_record(path: str | Path) -> dict:
    """A record written by :func:`rsobench.bench.evaluate.evaluate`."""
    return json.loads(Path(path).read_text())


def find_records(results: str | Path) -> list[Path]:
    """Record files (JSON with ``record_schema_version``) under a folder."""
    found = []
    for path in sorted(Path(results).rglob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(data, dict) and "record_schema_version" in data:
            found.append(path)
    return found


def hardware() -> dict:
    """The machine a record was made on."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        memory = None
    return {"cpu": cpu, "cpu_vector_units": cpu_vector_units(), "cores": os.cpu_count(),
            "memory_gib": round(memory, 1) if memory else None, "machine": platform.machine(),
            "system": platform.system(), "python": platform.python_version()}


def torch_info(instance) -> dict | None:
    """torch's version and the device a torch method ran on, or None for a method that
    runs no torch. A torch method says so with a ``device`` attribute (``"cpu"``,
    ``"cuda:0"``, a ``torch.device``)."""
    device = getattr(instance, "device", None)
    if device is None:
        return None
    import torch

    return {"version": str(torch.__version__), "device": str(device), "cuda": torch.version.cuda}


def git_commit() -> str | None:
    """The commit of the rsobench checkout (``<sha>-dirty`` with uncommitted changes), or
    None outside a git checkout (an installed copy)."""
    package = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=package, capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return None
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=package, capture_output=True,
                             text=True, timeout=5).stdout.strip()
        if not top or Path(top).resolve() != package.parent:
            return None          # rsobench installed inside some other repository
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=package,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return head.stdout.strip() + ("-dirty" if dirty else "")
