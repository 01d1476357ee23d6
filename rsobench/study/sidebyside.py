"""What recovery is worth to pose, for two pose presets side by side.

The severity ladder (:mod:`rsobench.study.ladder`) measures, per rung, the headroom
(``clean - none``: what a perfect recovery could give the pose model) and each recovery
variant's difference from ``none``. It measured them for a preset still learning; a study
of another preset on the same rungs (another board) measures them again. This module puts
the two in one table and one figure, rung by rung (rungs matched by dataset name and
condition, whatever the datasets' versions), each cell read from its board's records by
:func:`rsobench.study.ladder.ladder_frame`: the same paired differences on the same test
images, seeds pooled, with 95% intervals over images and seeds.

A :class:`Preset` names a board, the rungs its records are declared for and what it is,
e.g. ``Preset("still learning", Path("leaderboard/ladder-truth"), rungs, "40,000 samples")``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..figures import new_figure, save_figure
from ..files import atomic_write
from .ladder import VARIANTS, Rung, ladder_frame

@dataclass(frozen=True)
class Preset:
    """One pose preset's ladder: its label, its board, the rungs its records are declared
    for (:class:`rsobench.study.ladder.Rung`; a variant's records may be on another board,
    ``variants_board``) and a line on what it is."""

    label: str
    board: Path
    rungs: tuple[Rung, ...]
    about: str
    variants_board: Path | None = None
    variant_rungs: tuple[Rung, ...] = ()


def rung_key(rung: Rung) -> str:
    """``<dataset name>/<condition>``: the rung whatever its dataset's version."""
    return f"{rung.dataset_id.rsplit('-', 1)[0]}/{rung.condition}"


def side_by_side_frame(presets: list[Preset]) -> pd.DataFrame:
    """One line per rung and preset (rungs in the first preset's order by FWHMs across,
    most first): the rung, its FWHMs across and the datasets the cells come from, the
    preset's mean error on ``none`` and ``clean`` (seeds counted) and ``nearest-train``'s on
    none, the headroom ``clean - none`` and per variant its difference from ``none``, each
    with its 95% interval and verdict, and the gap it closes. A cell whose records are not
    in the board is NaN."""
    def rows(board: Path, rungs) -> dict[str, pd.Series]:
        frame = ladder_frame(board, list(rungs))
        return {rung_key(Rung(r.dataset_id, r.condition)): r for _, r in frame.iterrows()}

    found = {p.label: rows(p.board, p.rungs) for p in presets}
    variants_found = {p.label: rows(p.variants_board, p.variant_rungs) if p.variants_board is not None
                      else found[p.label] for p in presets}
    lines = []
    for key in found[presets[0].label]:                   # ladder_frame's order: most FWHMs across first
        for preset in presets:
            row = found[preset.label].get(key)
            if row is None:
                continue
            variants = variants_found[preset.label].get(key, row)
            line = {"rung": key, "preset": preset.label, "dataset_id": row.dataset_id,
                    "variants_dataset_id": variants.dataset_id, "fwhms_across": row.fwhms_across,
                    "none_mean": row.none_mean, "none_seeds": row.none_seeds, "clean_mean": row.clean_mean,
                    "clean_seeds": row.clean_seeds, "nearest_none_mean": row.nearest_none_mean,
                    "headroom": row.headroom, "headroom_low": row.headroom_low, "headroom_high": row.headroom_high,
                    "headroom_verdict": row.headroom_verdict}
            for variant in VARIANTS:
                for suffix in ("", "_low", "_high", "_verdict"):
                    line[f"{variant}_vs_none{suffix}"] = variants[f"{variant}_vs_none{suffix}"]
                line[f"{variant}_seeds"] = variants[f"{variant}_seeds"]
                line[f"{variant}_gap"] = variants[f"{variant}_gap"]
            lines.append(line)
    return pd.DataFrame(lines)


def _interval(row, key: str) -> str:
    value = row[key]
    if not isinstance(value, float) or not math.isfinite(value):
        return "-"
    return f"{value:+.3f} [{row[key + '_low']:+.3f}, {row[key + '_high']:+.3f}] {row[key + '_verdict']}"


def side_by_side_markdown(frame: pd.DataFrame, presets: list[Preset]) -> str:
    """The table: per rung, a line per preset."""
    lines = ["# What recovery is worth to pose: " + " and ".join(f"the {p.label} preset" for p in presets), "",
             *[f"- **{p.label}**: {p.about}" for p in presets], "",
             "Mean angular error (rad) on the test images; *headroom* is clean - none and each variant's column "
             "its error - none's, paired on the same test images with seeds and images resampled (95% interval; "
             "negative: lower error than none). Recovery can help pose only where the headroom is measurably below "
             "0; `-`: not measured (a variant's pose models run only where the headroom is).", "",
             "| Rung | FWHMs across | Preset | Renders | none | clean | headroom clean - none | "
             + " | ".join(f"{v} - none" for v in VARIANTS) + " |",
             "|---|---:|---|---|---:|---:|---|" + "---|" * len(VARIANTS)]
    for _, row in frame.iterrows():
        renders = row.dataset_id if row.variants_dataset_id == row.dataset_id else \
            f"{row.dataset_id} (variants: {row.variants_dataset_id})"
        mean = (lambda name: f"{row[f'{name}_mean']:.3f} ({int(row[f'{name}_seeds'])})"
                if math.isfinite(row[f"{name}_mean"]) else "-")
        fwhms = f"{row.fwhms_across:.1f}" if math.isfinite(row.fwhms_across) else "-"
        lines.append(f"| {row.rung} | {fwhms} | {row.preset} | {renders} | {mean('none')} | {mean('clean')} | "
                     f"{_interval(row, 'headroom')} | " + " | ".join(_interval(row, f"{v}_vs_none") for v in VARIANTS)
                     + " |")
    return "\n".join(lines) + "\n"


def side_by_side_figure(frame: pd.DataFrame, path: str | Path) -> None:
    """Against FWHMs across the object (log axis), a line per preset (style) and pass
    (marker; rungs of two ranges differ in object size and phase angle as well as seeing,
    so their points are not joined): left, the headroom with its interval; right, each
    variant's difference from ``none`` (colour). The presets' points are set a little apart
    so that their intervals can be told apart."""
    from matplotlib.ticker import FuncFormatter

    fig = new_figure(11, 4.2)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    styles, markers = ["-", "--", ":", "-."], "os^Dv"
    colours = dict(zip(VARIANTS, ("#1f77b4", "#2ca02c", "#9467bd")))
    passes = list(dict.fromkeys(frame.rung.str.split("/").str[0])) if len(frame) else []
    presets = list(dict.fromkeys(frame.preset)) if len(frame) else []
    for number, label in enumerate(presets):
        nudge = 1 + 0.03 * (number - (len(presets) - 1) / 2)
        for p_number, name in enumerate(passes):
            part = frame[(frame.preset == label) & (frame.rung.str.split("/").str[0] == name)]
            part = part.sort_values("fwhms_across")
            x = part.fwhms_across.to_numpy(float) * nudge
            for ax, key, colour, what in [(left, "headroom", "#d62728", "headroom"),
                                          *[(right, f"{v}_vs_none", colours[v], v) for v in VARIANTS]]:
                y = part[key].to_numpy(float)
                ok = np.isfinite(x) & np.isfinite(y)
                if not ok.any():
                    continue
                low, high = part[key + "_low"].to_numpy(float)[ok], part[key + "_high"].to_numpy(float)[ok]
                ax.errorbar(x[ok], y[ok], yerr=np.vstack([y[ok] - low, high - y[ok]]), ls=styles[number % 4],
                            marker=markers[p_number % len(markers)], ms=4, capsize=2, color=colour, lw=1.2,
                            label=f"{what}, {label}" if p_number == 0 else None)
    x = frame.fwhms_across.to_numpy(float) if len(frame) else np.array([])
    for ax, title in ((left, "Headroom: clean - none"), (right, "Each recovery variant - none")):
        ax.axhline(0, color="black", lw=0.8)
        for p_number, name in enumerate(passes):
            ax.plot([], [], marker=markers[p_number % len(markers)], ls="none", color="black", label=name)
        ax.set_xscale("log")
        ax.set_xlabel("seeing FWHMs across the object")
        ax.set_ylabel("difference in mean angular error (rad)")
        ax.set_title(title, fontsize=9)
        if np.isfinite(x).any():
            ax.set_xticks([t for t in (3, 4, 6, 8, 12, 16, 24, 32) if np.nanmin(x) * 0.8 <= t <= np.nanmax(x) * 1.25])
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def write_side_by_side(out_stem: str | Path, presets: list[Preset]) -> str:
    """``<out_stem>.{md,csv,png}``; returns the Markdown."""
    stem = Path(out_stem)
    frame = side_by_side_frame(presets)
    markdown = side_by_side_markdown(frame, presets)
    atomic_write(stem.with_suffix(".md"), lambda tmp: tmp.write_text(markdown))
    atomic_write(stem.with_suffix(".csv"), lambda tmp: frame.to_csv(tmp, index=False))
    side_by_side_figure(frame, stem.with_suffix(".png"))
    return markdown
