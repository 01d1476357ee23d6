"""Single-channel float32 OpenEXR images, written atomically.

Clean and degraded images are stored as one channel ``Y`` of 32-bit floats on the
photometric scale (1.0 = sensor full scale), ZIP-compressed (lossless), top row first.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

from ..files import atomic_write

CHANNEL = "Y"


def write_exr(path: str | Path, image: np.ndarray) -> None:
    """Write a (H, W) image as float32 EXR via a temporary name and an atomic rename.

    A run killed half way leaves at most a ``*.tmp`` file, never a broken ``.exr``.
    """
    path = Path(path)
    data = np.ascontiguousarray(image, dtype=np.float32)
    if data.ndim != 2:
        raise ValueError(f"image must be 2-D (H, W), got shape {data.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {CHANNEL: data}) as exr:
        atomic_write(path, lambda tmp: exr.write(str(tmp)))


def read_exr(path: str | Path) -> np.ndarray:
    """Read a single-channel EXR written by :func:`write_exr` as (H, W) float32."""
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if CHANNEL not in channels:
            raise ValueError(f"{path}: no '{CHANNEL}' channel (has {sorted(channels)})")
        return np.array(channels[CHANNEL].pixels, dtype=np.float32)
