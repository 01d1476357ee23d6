"""PNG previews of a dataset: clean and degraded pairs side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import STRETCH, new_figure, save_figure, show_image
from .layout import load_index
from .exr import read_exr


def write_preview(path: str | Path, out: str | Path, condition: str | None = None, count: int = 8,
                  split: str | None = None) -> Path:
    """Write a grid of ``count`` clean / degraded pairs as PNG, on :data:`rsobench.figures.STRETCH`.

    Samples are spread evenly over the index (optionally one split); with several
    conditions each gets its own column of degraded images unless ``condition`` is given.
    """
    folder = Path(path)
    index = load_index(folder, condition)
    if split is not None:
        index = index[index.split == split]
    conditions = list(dict.fromkeys(index.condition))
    ids = index.sample_id.drop_duplicates().to_numpy()
    ids = ids[np.linspace(0, len(ids) - 1, min(count, len(ids))).round().astype(int)]
    fig = new_figure(2.6 * (1 + len(conditions)), 1.6 * len(ids) + 0.3, layout="constrained")
    axes = fig.subplots(len(ids), 1 + len(conditions), squeeze=False)
    for row, sample_id in zip(axes, ids):
        rows = index[index.sample_id == sample_id]
        first = rows.iloc[0]
        panels = [("clean", read_exr(folder / first.clean_path))]
        panels += [(r.condition, read_exr(folder / r.degraded_path)) for r in rows.itertuples()]
        for ax, (title, image) in zip(row, panels):
            show_image(ax, image, f"{sample_id}: {title}")
    fig.suptitle(STRETCH, fontsize=8)
    return save_figure(fig, out, dpi=110)
