"""Work units that run on dask workers: render chunks and degrade chunks.

Each worker process keeps one Blender scene for its life (:func:`rsobench.sim.scene.get_renderer`)
and only changes the object's orientation between frames. Output files that exist are
skipped, and each is written under a temporary name and renamed, so a run killed at any
moment resumes without redoing finished work or leaving broken files.
"""

from __future__ import annotations

import functools
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..seeds import condition_rng
from ..sim.blur import BlurOperator
from ..sim.degrade import SensorModel, degrade_batch, effective_kernel
from ..sim.kernel import read_psf_kernel
from ..sim.scene import SceneConfig, get_renderer
from .exr import read_exr, write_exr
from .layout import clean_relpath, degraded_relpath, psf_relpath

DEGRADE_BATCH = 16


def render_chunk(chunk: list[tuple[int, tuple[float, float, float]]], config: SceneConfig,
                 folder: str) -> tuple[int, dict]:
    """Render ``(sample_id, euler_xyz)`` pairs of one chunk into ``folder``.

    Returns
    -------
    (n_frames, info) : tuple
        How many frames the chunk covered, and the renderer's model facts.
    """
    folder = Path(folder)
    renderer = get_renderer(config, _scratch_dir())
    for sample_id, euler in chunk:
        path = folder / clean_relpath(sample_id)
        if path.exists():
            continue
        image = renderer.render(tuple(euler))
        if not np.all(np.isfinite(image)):
            raise RuntimeError(f"sample {sample_id}: render has non-finite pixels")
        write_exr(path, image)
    return len(chunk), renderer.model_info()


def scene_info(config: SceneConfig) -> dict:
    """Model facts of a scene, building it on the worker if needed."""
    return get_renderer(config, _scratch_dir()).model_info()


@functools.cache
def _scratch_dir() -> Path:
    """A scratch folder of this process for Blender's temporary output."""
    return Path(tempfile.mkdtemp(prefix="rsobench-render-"))


@dataclass(frozen=True)
class DegradeJob:
    """What a worker needs to degrade images under one condition."""

    folder: str
    condition: str
    sensor: SensorModel
    root_seed: int
    image_shape: tuple[int, int]


@functools.lru_cache(maxsize=4)
def _blur_for(psf_path: str, sensor: SensorModel, image_shape: tuple[int, int], mtime_ns: int) -> BlurOperator:
    return BlurOperator(effective_kernel(read_psf_kernel(Path(psf_path)), sensor), image_shape)


def degrade_chunk(sample_ids: list[int], job: DegradeJob) -> tuple[int, None]:
    """Degrade the clean images of ``sample_ids`` under one condition, in batches."""
    folder = Path(job.folder)
    psf_path = folder / psf_relpath(job.condition)
    blur = _blur_for(str(psf_path), job.sensor, job.image_shape, psf_path.stat().st_mtime_ns)
    todo = [s for s in sample_ids if not (folder / degraded_relpath(job.condition, s)).exists()]
    for start in range(0, len(todo), DEGRADE_BATCH):
        batch = todo[start:start + DEGRADE_BATCH]
        clean = np.stack([read_exr(folder / clean_relpath(s)) for s in batch])
        rngs = [condition_rng(job.root_seed, s, job.condition) for s in batch]
        degraded, _ = degrade_batch(clean, blur, job.sensor, rngs)
        for s, image in zip(batch, degraded):
            write_exr(folder / degraded_relpath(job.condition, s), image)
    return len(sample_ids), None
