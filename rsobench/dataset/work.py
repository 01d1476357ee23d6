"""Work units that run on dask workers: render chunks (which degrade what they render)
and degrade chunks (for renders made earlier or reused).

Each worker process keeps one Blender scene for its life (:func:`rsobench.sim.scene.get_renderer`)
and only changes the object's orientation between frames. Output files that exist are
skipped, and each is written under a temporary name and renamed, so a run killed at any
moment resumes without redoing finished work or leaving broken files.
"""

from __future__ import annotations

import functools
import tempfile
from concurrent.futures import ThreadPoolExecutor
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


def _job_blur(job: DegradeJob) -> BlurOperator:
    """The condition's blur operator (ePSF, halo), cached per process."""
    psf_path = Path(job.folder) / psf_relpath(job.condition)
    return _blur_for(str(psf_path), job.sensor, job.image_shape, psf_path.stat().st_mtime_ns)


def render_chunk(chunk: list[tuple[int, tuple[float, float, float]]], config: SceneConfig, folder: str,
                 degrade_jobs: tuple[DegradeJob, ...] = ()) -> tuple[int, dict]:
    """Render ``(sample_id, euler_xyz)`` pairs of one chunk into ``folder``, and degrade
    each frame under ``degrade_jobs``' conditions.

    Writing the clean EXR and degrading it run on one background thread while the next
    frame renders (Cycles leaves a core idle for part of each frame), so they are off the
    renderer's critical path; a frame's degraded image is the same as
    :func:`degrade_chunk` makes of it (each image has its own generator, and the blur
    does not depend on the batch).

    Returns
    -------
    (n_frames, info) : tuple
        How many frames the chunk covered, and the renderer's model facts.
    """
    folder = Path(folder)
    renderer = get_renderer(config, _scratch_dir())
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="rsobench-store") as store:
        stored = []
        for sample_id, euler in chunk:
            if (folder / clean_relpath(sample_id)).exists():
                continue
            image = renderer.render(tuple(euler))
            if not np.all(np.isfinite(image)):
                raise RuntimeError(f"sample {sample_id}: render has non-finite pixels")
            stored.append(store.submit(_store_frame, folder, sample_id, image, degrade_jobs))
        for future in stored:
            future.result()
    return len(chunk), renderer.model_info()


def _store_frame(folder: Path, sample_id: int, image: np.ndarray, degrade_jobs: tuple[DegradeJob, ...]) -> None:
    """Write a rendered frame, then its degraded images that are missing."""
    write_exr(folder / clean_relpath(sample_id), image)
    for job in degrade_jobs:
        target = folder / degraded_relpath(job.condition, sample_id)
        if not target.exists():
            degraded, _ = degrade_batch(image[None], _job_blur(job), job.sensor,
                                        [condition_rng(job.root_seed, sample_id, job.condition)])
            write_exr(target, degraded[0])


def scene_info(config: SceneConfig) -> dict:
    """Model facts of a scene, building it on the worker if needed."""
    return get_renderer(config, _scratch_dir()).model_info()


@functools.cache
def _scratch_dir() -> Path:
    """A scratch folder of this process for Blender's temporary output."""
    return Path(tempfile.mkdtemp(prefix="rsobench-render-"))


def degrade_chunk(sample_ids: list[int], job: DegradeJob) -> tuple[int, None]:
    """Degrade the clean images of ``sample_ids`` under one condition, in batches."""
    folder = Path(job.folder)
    blur = _job_blur(job)
    todo = [s for s in sample_ids if not (folder / degraded_relpath(job.condition, s)).exists()]
    for start in range(0, len(todo), DEGRADE_BATCH):
        batch = todo[start:start + DEGRADE_BATCH]
        clean = np.stack([read_exr(folder / clean_relpath(s)) for s in batch])
        rngs = [condition_rng(job.root_seed, s, job.condition) for s in batch]
        degraded, _ = degrade_batch(clean, blur, job.sensor, rngs)
        for s, image in zip(batch, degraded):
            write_exr(folder / degraded_relpath(job.condition, s), image)
    return len(sample_ids), None
