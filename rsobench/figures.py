"""Figure set-up shared by every picture rsobench draws (previews, ePSF, leaderboard).

Figures are matplotlib ``Figure`` objects on the Agg canvas, never pyplot: no global
state, no display needed, safe in worker processes. Images on the photometric scale are
shown with one stated stretch, :data:`STRETCH`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .files import atomic_write

STRETCH_MAX = 0.8
STRETCH = f"square-root stretch: sqrt(clip(image, 0, 1)), black 0, white {STRETCH_MAX}"


def new_figure(width_in: float, height_in: float, **kwargs):
    """A matplotlib Figure with an Agg canvas (``kwargs`` go to ``Figure``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), **kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | Path, dpi: int = 100) -> Path:
    """Write a figure as PNG atomically."""
    path = Path(path)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    return path


def show_image(ax, image: np.ndarray, title: str | None = None, fontsize: float = 7) -> None:
    """Draw a photometric-scale image with :data:`STRETCH`, no axes."""
    ax.imshow(np.sqrt(np.clip(image, 0, 1)), cmap="gray", vmin=0, vmax=STRETCH_MAX, interpolation="nearest")
    if title:
        ax.set_title(title, fontsize=fontsize)
    ax.set_axis_off()


def object_window(reference: np.ndarray, size: int) -> tuple[slice, slice]:
    """A ``size`` x ``size`` window (clipped to the frame) centred on the intensity
    centroid of ``reference`` (a clean image): most of a frame is empty sky."""
    image = np.clip(np.asarray(reference, dtype=np.float64), 0, None)
    h, w = image.shape
    total = image.sum()
    if total > 0:
        cy = float((image.sum(axis=1) * np.arange(h)).sum() / total)
        cx = float((image.sum(axis=0) * np.arange(w)).sum() / total)
    else:
        cy, cx = h / 2, w / 2
    sy, sx = min(size, h), min(size, w)
    y0 = int(np.clip(round(cy - sy / 2), 0, h - sy))
    x0 = int(np.clip(round(cx - sx / 2), 0, w - sx))
    return slice(y0, y0 + sy), slice(x0, x0 + sx)
