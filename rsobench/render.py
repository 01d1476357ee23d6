"""The render task that runs on a worker: orientations in, clean EXR files out.

Each worker process keeps one Blender scene for its life (:func:`rsobench.scene.get_renderer`)
and only changes the object's orientation between frames. Frames whose file exists are
skipped, and each file is written under a temporary name and renamed, so a run killed at
any moment resumes without redoing finished frames or leaving broken files.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np

from .exr import write_exr
from .scene import SceneConfig, get_renderer

CLEAN_DIR = "clean"


def clean_relpath(sample_id: int) -> str:
    """Relative path of a sample's clean image inside the dataset folder."""
    return f"{CLEAN_DIR}/{sample_id:06d}.exr"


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
