"""Where pose errors come from: error rotations, their axes, viewing directions, chance.

Works on the per-sample results of a pose record (:mod:`rsobench.bench.evaluate`): the
true rotation ``r00``..``r22`` (row-major, body to camera: ``p_cam = R p_obj + t``,
OpenCV camera, z along the optical axis), the prediction ``r00_pred``..``r22_pred`` and
``angular_error`` (radians; NaN and ``failed`` for a failed image). The error rotation in
the body frame is ``E = R_est^T R``: a prediction off by a half-turn about a body axis
(the station's near-symmetries) has ``E`` a rotation by about pi about that axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from ..dataset.layout import ROTATION_COLUMNS
from ..figures import new_figure, save_figure

PRED_COLUMNS = [f"{c}_pred" for c in ROTATION_COLUMNS]
BODY_AXES = ("x", "y", "z")
AXIS_COLUMNS = [f"axis_{a}" for a in BODY_AXES]
LARGE_ERROR_DEG = 150.0
NEAR_AXIS_DEG = 20.0
MAX_FIGURE_RECORDS = 10


def _rows(samples: pd.DataFrame) -> pd.DataFrame:
    return samples[~samples["failed"].to_numpy(bool)]


def _share(mask) -> float:
    return float(np.mean(mask)) if len(mask) else float("nan")


def _matrices(rows: pd.DataFrame, columns: list[str]) -> np.ndarray:
    return rows[columns].to_numpy(np.float64).reshape(-1, 3, 3)


def error_rotations(samples: pd.DataFrame) -> np.ndarray:
    """The body-frame error rotation ``E = R_est^T R`` of each row that did not fail.

    Returns
    -------
    ndarray, shape (N, 3, 3)
    """
    rows = _rows(samples)
    return np.einsum("nki,nkj->nij", _matrices(rows, PRED_COLUMNS), _matrices(rows, ROTATION_COLUMNS))


def large_error_axes(samples: pd.DataFrame, threshold_deg: float = LARGE_ERROR_DEG) -> pd.DataFrame:
    """The rotation axis (body frame) of each error above ``threshold_deg``.

    Returns
    -------
    DataFrame
        ``sample_id``, ``angular_error`` and ``angle`` (radians, of ``E``), the unit axis
        ``axis_x``, ``axis_y``, ``axis_z`` with its largest component positive (a turn
        by about pi about ``a`` and about ``-a`` are the same), ``nearest_axis`` (x, y
        or z) and ``axis_offset_deg``, the angle between the axis and that body axis.
    """
    rows = _rows(samples)
    large = rows["angular_error"].to_numpy(np.float64) > np.radians(threshold_deg)
    if not large.any():
        return pd.DataFrame(columns=["sample_id", "angular_error", "angle", *AXIS_COLUMNS, "nearest_axis",
                                     "axis_offset_deg"])
    rotvec = Rotation.from_matrix(error_rotations(samples)[large]).as_rotvec()
    angle = np.linalg.norm(rotvec, axis=1)
    axis = rotvec / angle[:, None]
    axis *= np.sign(axis[np.arange(len(axis)), np.abs(axis).argmax(axis=1)])[:, None]
    nearest = axis.argmax(axis=1)
    frame = pd.DataFrame({"sample_id": rows["sample_id"].to_numpy()[large],
                          "angular_error": rows["angular_error"].to_numpy(np.float64)[large], "angle": angle})
    frame[AXIS_COLUMNS] = axis
    frame["nearest_axis"] = np.array(BODY_AXES)[nearest]
    frame["axis_offset_deg"] = np.degrees(np.arccos(np.clip(axis[np.arange(len(axis)), nearest], -1, 1)))
    return frame


def viewing_directions(samples: pd.DataFrame) -> np.ndarray:
    """The unit direction from the object to the camera in the body frame, every row:
    ``R^T (0, 0, -1)`` (the object lies near the optical axis), shape (N, 3)."""
    return -_matrices(samples, ROTATION_COLUMNS)[:, 2, :]


def azimuth_elevation(vectors) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth ``atan2(y, x)`` and elevation ``asin(z)`` (radians) of unit vectors (N, 3)."""
    v = np.asarray(vectors, dtype=np.float64)
    return np.arctan2(v[:, 1], v[:, 0]), np.arcsin(np.clip(v[:, 2], -1, 1))


def chance_cdf(t):
    """CDF of the geodesic angle of a uniform random rotation, ``(t - sin t) / pi`` on [0, pi]."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0, np.pi)
    return (t - np.sin(t)) / np.pi


def error_summary(samples: pd.DataFrame) -> dict:
    """How a pose record errs.

    Returns
    -------
    dict
        ``n`` (images with an error), ``above_150deg`` (share of them above 150 degrees),
        ``near_x``, ``near_y``, ``near_z`` (share of those large errors whose axis lies
        within 20 degrees of that body axis: flips about a body axis), ``near_none``, and
        ``angular_error_median`` (radians). Shares are NaN where there is nothing to share.
    """
    errors = _rows(samples)["angular_error"].to_numpy(np.float64)
    errors = errors[np.isfinite(errors)]
    axes = large_error_axes(samples, LARGE_ERROR_DEG)
    near = axes["axis_offset_deg"].to_numpy(np.float64) <= NEAR_AXIS_DEG
    return {"n": len(errors), "above_150deg": _share(errors > np.radians(LARGE_ERROR_DEG)),
            **{f"near_{a}": _share(near & (axes["nearest_axis"] == a).to_numpy()) for a in BODY_AXES},
            "near_none": _share(~near),
            "angular_error_median": float(np.median(errors)) if len(errors) else float("nan")}


def error_figure(samples_by_label: dict[str, pd.DataFrame], path: str | Path, title: str,
                 highlight: str | None = None) -> Path:
    """Three panels for one (dataset, condition, split), at most 10 pose records.

    The empirical CDF of angular error per record, with chance dashed; the body-frame
    axes of the errors above 150 degrees (azimuth, elevation) with the body axes marked;
    the error against the viewing direction in the body frame for ``highlight`` (a key of
    ``samples_by_label``, default the first).
    """
    labels = list(samples_by_label)[:MAX_FIGURE_RECORDS]
    fig = new_figure(15, 4.8, layout="constrained")
    ax_cdf, ax_axes, ax_view = fig.subplots(1, 3)
    for i, label in enumerate(labels):
        samples = samples_by_label[label]
        errors = np.sort(np.degrees(samples["angular_error"].dropna().to_numpy(np.float64)))
        if len(errors):
            ax_cdf.step(errors, np.arange(1, len(errors) + 1) / len(errors), where="post", color=f"C{i}", lw=1,
                        label=label)
        axes = large_error_axes(samples)
        if len(axes):
            az, el = azimuth_elevation(axes[AXIS_COLUMNS].to_numpy())
            ax_axes.scatter(np.degrees(az), np.degrees(el), s=12, color=f"C{i}", alpha=0.6, label=label)
    grid = np.linspace(0, np.pi, 181)
    ax_cdf.plot(np.degrees(grid), chance_cdf(grid), "k--", lw=1, label="chance (uniform rotation)")
    ax_cdf.set(xlim=(0, 180), ylim=(0, 1), xlabel="angular error (deg)", ylabel="share of images")
    ax_cdf.set_title("CDF of angular error", fontsize=9)
    ax_cdf.legend(fontsize=6, loc="best")

    for name, az in (("x", 0), ("y", 90)):
        ax_axes.plot(az, 0, "k+", ms=10)
        ax_axes.annotate(f"body {name}", (az, 0), xytext=(4, -10), textcoords="offset points", fontsize=7)
    ax_axes.axhline(90, color="k", lw=0.8, ls=":")
    ax_axes.annotate("body z (elevation 90, any azimuth)", (-175, 90), xytext=(0, -10), textcoords="offset points",
                     fontsize=7)
    ax_axes.set(xlim=(-180, 180), ylim=(-90, 95), xlabel="azimuth (deg)", ylabel="elevation (deg)")
    ax_axes.set_title(f"body-frame axis of errors > {LARGE_ERROR_DEG:.0f} deg", fontsize=9)
    if ax_axes.collections:
        ax_axes.legend(fontsize=6, loc="lower left")
    else:
        ax_axes.text(0, 0, f"no errors above {LARGE_ERROR_DEG:.0f} deg", ha="center", fontsize=8)

    shown = highlight if highlight in samples_by_label else labels[0]
    samples = _rows(samples_by_label[shown]).dropna(subset=["angular_error"])
    az, el = azimuth_elevation(viewing_directions(samples))
    points = ax_view.scatter(np.degrees(az), np.degrees(el), c=np.degrees(samples["angular_error"]), s=10,
                             cmap="viridis", vmin=0, vmax=180)
    fig.colorbar(points, ax=ax_view, label="angular error (deg)")
    ax_view.set(xlim=(-180, 180), ylim=(-90, 90), xlabel="azimuth (deg)", ylabel="elevation (deg)")
    ax_view.set_title(f"viewing direction (body frame): {shown}", fontsize=8)
    if len(samples_by_label) > len(labels):
        title += f" (first {len(labels)} of {len(samples_by_label)} records)"
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path, dpi=110)
