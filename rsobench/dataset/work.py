"""Work units of generation: render chunks and degrade chunks (on dask workers), and the
:class:`FrameStore` that writes and degrades the renders in the calling process.

Each worker process keeps one Blender scene for its life (:func:`rsobench.sim.scene.get_renderer`)
and only changes the object's orientation between frames. Output files that exist are
skipped, and each is written under a temporary name and renamed, so a run killed at any
moment resumes without redoing finished work or leaving broken files.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import copy_file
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
    """Render the ``(sample_id, euler_xyz)`` pairs of one chunk whose clean image is not
    in ``folder`` yet, and return the images (the caller writes them: :class:`FrameStore`).

    Returns
    -------
    (n_frames, result) : tuple
        How many frames the chunk covered; ``result["frames"]``, ``(sample_id, image)`` of
        the frames rendered now, and ``result["model"]``, the renderer's model facts.
    """
    folder = Path(folder)
    renderer = get_renderer(config, _scratch_dir())
    frames = []
    for sample_id, euler in chunk:
        if (folder / clean_relpath(sample_id)).exists():
            continue
        image = renderer.render(tuple(euler))
        if not np.all(np.isfinite(image)):
            raise RuntimeError(f"sample {sample_id}: render has non-finite pixels")
        frames.append((sample_id, image))
    return len(chunk), {"frames": frames, "model": renderer.model_info()}


def scene_info(config: SceneConfig) -> dict:
    """Model facts of a scene, building it on the worker if needed."""
    return get_renderer(config, _scratch_dir()).model_info()


def _scratch_dir() -> Path:
    """Where Blender writes each frame before it is read back and deleted (the file names
    hold the process id, so workers share the folder): in memory (``/dev/shm``) where
    there is one, else the system's temporary folder."""
    memory = Path("/dev/shm")
    return memory if memory.is_dir() and os.access(memory, os.W_OK) else Path(tempfile.gettempdir())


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
    """Degrade the clean images of ``sample_ids`` (read from the dataset folder) under one
    condition, in batches, skipping those already degraded."""
    folder = Path(job.folder)
    todo = [s for s in sample_ids if not (folder / degraded_relpath(job.condition, s)).exists()]
    for start in range(0, len(todo), DEGRADE_BATCH):
        batch = todo[start:start + DEGRADE_BATCH]
        degrade_images(batch, np.stack([read_exr(folder / clean_relpath(s)) for s in batch]), job)
    return len(sample_ids), None


def degrade_images(sample_ids: list[int], clean: np.ndarray, job: DegradeJob) -> None:
    """Degrade one batch of clean images under one condition and write them. Each image
    has its own generator and the blur does not depend on the batch, so an image comes
    out the same in any batch."""
    psf_path = Path(job.folder) / psf_relpath(job.condition)
    blur = _blur_for(str(psf_path), job.sensor, job.image_shape, psf_path.stat().st_mtime_ns)
    rngs = [condition_rng(job.root_seed, s, job.condition) for s in sample_ids]
    degraded, _ = degrade_batch(clean, blur, job.sensor, rngs)
    for s, image in zip(sample_ids, degraded):
        write_exr(Path(job.folder) / degraded_relpath(job.condition, s), image)


class FrameStore:
    """Write rendered frames and their degraded images as the renders arrive, in this
    process, on one thread at the lowest CPU priority.

    Rendering keeps every core busy except in its serial phases (scene sync, film
    read-out); a thread at ``nice`` 19, in a process apart from Blender's, runs almost
    only then. Measured here (2 cores, 16 spp): a degradation loop at nice 19 beside a
    render worker ran at ~160 images/s and slowed the renders by ~5%; at nice 0 it
    slowed them by ~75%, and on a thread of the render worker (which shares Blender's
    GIL) it gained nothing. ``os.nice`` in the thread lowers that thread alone (Linux);
    elsewhere it may lower the whole calling process, which only waits on the cluster.

    Use as a context manager: :meth:`submit` takes ``(sample_id, image)`` pairs; leaving
    the block waits for every submitted frame to be written (re-raising a failure), also
    when the block ends by an exception (Ctrl-C), so that what was rendered is kept.
    ``groups`` (``{sample id: sample ids}``, :func:`rsobench.dataset.generate.render_groups`)
    names the samples that a render's file is also given to (hard links) and degraded for.
    ``on_stored`` is called (on the same thread) after each batch is written: the render
    archive packs the blocks that batch completed (:mod:`rsobench.dataset.archive`).
    """

    def __init__(self, folder: str | Path, jobs: tuple[DegradeJob, ...], groups: dict[int, list[int]] | None = None,
                 on_stored: Callable[[], object] | None = None):
        self.folder = Path(folder)
        self.jobs = jobs
        self.groups = groups or {}
        self.on_stored = on_stored
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rsobench-store",
                                        initializer=_lowest_priority)
        self._futures: list[Future] = []

    def submit(self, frames: list[tuple[int, np.ndarray]]) -> None:
        if frames:
            self._futures.append(self._pool.submit(self._store, frames))

    def _store(self, rendered: list[tuple[int, np.ndarray]]) -> None:
        frames = []
        for sample_id, image in rendered:
            source = self.folder / clean_relpath(sample_id)
            write_exr(source, image)
            for other in self.groups.get(sample_id, [sample_id]):
                if other != sample_id:
                    copy_file(source, self.folder / clean_relpath(other), link=True)
                frames.append((other, image))
        for job in self.jobs:
            todo = [(s, image) for s, image in frames
                    if not (self.folder / degraded_relpath(job.condition, s)).exists()]
            for start in range(0, len(todo), DEGRADE_BATCH):
                batch = todo[start:start + DEGRADE_BATCH]
                degrade_images([s for s, _ in batch], np.stack([image for _, image in batch]), job)
        if self.on_stored is not None:
            self.on_stored()

    def __enter__(self) -> "FrameStore":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            for future in self._futures:
                future.result()
        finally:
            self._pool.shutdown(wait=True)


def _lowest_priority() -> None:
    """Run the calling thread only when a core is idle: ``SCHED_IDLE`` where the system
    has it (Linux), else ``nice`` 19."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)
