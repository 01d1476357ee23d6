"""Running the benchmark's methods on a user's own frames: ``rsobench restore`` and ``rsobench pose``.

Each frame is read, checked and put on the photometric scale by :mod:`rsobench.frames`;
then, as the restored-image store (:mod:`rsobench.methods.store`) runs a recovery method
on a dataset frame: the noise figure is
:func:`~rsobench.sim.degrade.estimate_noise_sigma` of the region of interest with the
frame's sensor model, the kernel is the user's ePSF (read and checked by
:func:`~rsobench.sim.kernel.read_psf_kernel`), the method's ``restore`` gets both, and a
restoration that is non-finite or of another shape is an error. A pose method's
``predict`` then gets the restoration in float32, as the store keeps it. A dataset frame
given back as a file therefore gets what ``evaluate`` gives it.

Methods are made as ``evaluate`` makes them (:func:`~rsobench.methods.registry.get_method`:
the baseline's defaults under the given parameters), but no dataset is there to fill in a
default checkpoint: a learned method needs its ``checkpoint``. A learned method sees a
window of its training frame size (the checkpoint's ``frame_size``; for checkpoints that
predate it, :data:`LEGACY_FRAME_SIZE`, the frame of every shipped spec) centred on the
object, unless the region of interest or ``crop_size`` says otherwise; other methods see
the whole frame by default.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .errors import SpecError
from .files import sha256_file, write_json
from .frames import (Frame, ReadoutOptions, Roi, parse_size, read_frame, region_of_interest, scale_cards,
                     write_restoration, write_side_by_side)
from .methods.base import method_task
from .methods.registry import get_method, method_class
from .methods.store import info_value, method_label, run_restore
from .sim.degrade import SensorModel, estimate_noise_sigma
from .sim.kernel import read_psf_kernel

LEGACY_FRAME_SIZE = (135, 240)     # (height, width) of iss-tiny, iss-small and iss-paper frames
POSE_SCHEMA = "rsobench-pose-frames-1"
CONVENTION_KEYS = ("camera_frame", "body_frame", "R", "q", "euler")


@dataclass(frozen=True)
class Restoration:
    """What a recovery method made of one frame's region of interest."""

    frame: Frame
    roi: Roi
    sensor: SensorModel        # the frame's, with the sky of the region
    noise_sigma: float         # what the method was given
    restored: np.ndarray       # (h, w) float32, photometric scale
    info: dict                 # the method's per-image info for this frame

    def cards(self) -> dict:
        """FITS cards {keyword: (value, comment)} of the source, scale, noise figure and region."""
        return scale_cards(self.frame, self.sensor, self.roi, self.noise_sigma)


@dataclass(frozen=True)
class RestoreOutput:
    """One frame restored by :func:`restore_frames`, and where it was written."""

    restoration: Restoration
    fits: Path
    png: Path


def make_method(name: str, task: str, params: dict | None, field: str = "--method"):
    """A method instance of ``task`` (its class is checked first, so a method of the other
    task is refused before it loads anything)."""
    found = method_task(method_class(name), name)
    if found != task:
        raise SpecError(field, name, f"a {task} method (it is a {found} method)")
    return get_method(name, task=task, **(params or {}))


def method_record(name: str, instance) -> dict:
    """A method's name, file label, class, resolved parameters and checkpoint sha256."""
    params = dict(getattr(instance, "params", {}))
    return {"name": name, "label": method_label(name, params),
            "class": f"{type(instance).__module__}.{type(instance).__qualname__}", "params": params,
            "checkpoint_sha256": getattr(instance, "checkpoint_sha256", None)}


def window_size(crop_size: str | None, *methods) -> tuple[int, int] | None:
    """The (height, width) of the ``auto`` window: ``crop_size`` (``WxH``), else the
    training frame size of the first learned method among ``methods``, else None (the
    whole frame)."""
    if crop_size is not None:
        return parse_size(crop_size)
    for method in methods:
        if getattr(method, "checkpoint_sha256", None) is None:
            continue
        size = getattr(method, "frame_size", None)
        if size is None:
            warnings.warn(f"the checkpoint of {type(method).__name__} does not record its training frame size "
                          f"(written before rsobench recorded it): taking {LEGACY_FRAME_SIZE[1]}x"
                          f"{LEGACY_FRAME_SIZE[0]}, the shipped specs' frame; pass --crop-size WxH to choose",
                          UserWarning, stacklevel=2)
            return LEGACY_FRAME_SIZE
        return tuple(int(n) for n in size)
    return None


def restore_frame(frame: Frame, method, psf: np.ndarray, roi: str = "auto",
                  size: tuple[int, int] | None = None) -> Restoration:
    """Restore one frame's region of interest with a recovery method instance.

    Raises
    ------
    SpecError
        For a region that is not allowed, or a restoration that is non-finite or not of
        the region's shape.
    """
    region = region_of_interest(frame.image, roi, size, psf)
    crop = region.crop(frame.image)
    sensor = frame.readout.sensor(crop)
    degraded = crop.astype(np.float64)[None]
    sigma = estimate_noise_sigma(degraded, sensor)
    restored, info = run_restore(method, degraded, psf, sigma)
    where = f"restoration of {frame.path.name}"
    if restored.shape != degraded.shape:
        raise SpecError(where, f"shape {restored.shape}", f"the region's shape {degraded.shape}")
    bad = int(np.count_nonzero(~np.isfinite(restored)))
    if bad:
        raise SpecError(where, f"{bad} non-finite pixels", "a finite restoration")
    return Restoration(frame, region, sensor, float(sigma[0]), restored[0].astype(np.float32),
                       {name: info_value(values[0]) for name, values in info.items()})


def restore_frames(paths, method: str, params: dict | None, psf: str | Path, out: str | Path, roi: str = "auto",
                   crop_size: str | None = None, options: ReadoutOptions = ReadoutOptions()) -> list[RestoreOutput]:
    """``rsobench restore``: restore frames and write ``<out>/<name>.<label>.fits`` and
    ``.png``, ``<name>`` being the frame's file name (``m31.fits.gk-tikhonov.fits``).

    Parameters
    ----------
    paths : sequence of path
        FITS, PNG or TIFF frames (all are read and checked before any is restored).
    method : str
        A recovery method (registered name or ``module:Class``).
    params : dict, optional
        Its parameters over the baseline's defaults (learned methods: ``checkpoint``).
    psf : path
        The ePSF kernel FITS (``rsobench psf build``).
    out : path
        Output folder.
    roi : str
        ``auto``, ``full`` or ``x,y,w,h`` (:func:`rsobench.frames.region_of_interest`).
    crop_size : str, optional
        ``WxH`` of the ``auto`` window (default: a learned method's training frame size).
    options : ReadoutOptions
        Sensor figures that the frames' headers lack.
    """
    frames = _read_frames(paths, options)
    kernel = read_psf_kernel(Path(psf))
    instance = make_method(method, "recovery", params)
    record = method_record(method, instance)
    size = window_size(crop_size, instance)
    cards = {"ORIGIN": (f"rsobench {__version__}", "rsobench restore"), **_method_cards(record),
             **_psf_cards(psf)}
    results = []
    for frame in frames:
        restoration = restore_frame(frame, instance, kernel, roi, size)
        region = restoration.roi.crop(frame.image)
        base = Path(out) / f"{frame.path.name}.{record['label']}"
        fits_path = write_restoration(base.with_name(base.name + ".fits"), restoration.restored, region,
                                      {**cards, **restoration.cards(),
                                       "INFO": (json.dumps(restoration.info, sort_keys=True),
                                                "the method's per-image info (JSON)")})
        png_path = write_side_by_side(base.with_name(base.name + ".png"), region, restoration.restored,
                                      (f"input: {frame.path.name}, ROI {restoration.roi} ({restoration.roi.mode})",
                                       f"restored: {record['label']}"))
        results.append(RestoreOutput(restoration, fits_path, png_path))
    return results


def rotation_angles(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The quaternion (qw, qx, qy, qz; qw >= 0) and the dataset's Euler angles of a label
    ``R``: ``R == R_CAM_WORLD @ from_euler('xyz', euler)``."""
    from scipy.spatial.transform import Rotation

    from .sim.orientations import canonical_quaternions
    from .sim.scene import R_CAM_WORLD

    rotation = np.asarray(rotation, dtype=np.float64)
    return canonical_quaternions(rotation[None])[0], Rotation.from_matrix(R_CAM_WORLD.T @ rotation).as_euler("xyz")


def pose_conventions() -> dict:
    """The dataset's conventions for R, q and the Euler angles, and how frames are oriented."""
    from .dataset.generate import CONVENTIONS
    from .sim.scene import R_CAM_WORLD

    return {**{k: CONVENTIONS[k] for k in CONVENTION_KEYS}, "camera_rotation_world": R_CAM_WORLD.tolist(),
            "frame_axes": "arrays as stored: column index along camera +x, row index along camera +y (row 0, "
                          "the file's first row, at the top)",
            "t": "not estimated (the dataset's t = (0, 0, range_m))"}


def pose_frames(paths, method: str, params: dict | None, psf: str | Path, out: str | Path,
                recovery: str = "none", recovery_params: dict | None = None, roi: str = "auto",
                crop_size: str | None = None, options: ReadoutOptions = ReadoutOptions()) -> dict:
    """``rsobench pose``: the rotation of the object in each frame, written as JSON.

    Each frame's region of interest is restored by ``recovery`` (default ``none``) and
    given to the pose method, which must need no training images (``fit``). Parameters
    as :func:`restore_frames`; ``out`` is the JSON file. Returns what it wrote: the
    conventions, both methods (and ``transfer``: whether the pose checkpoint was trained
    on another recovery variant), the PSF, and per frame its source, scale and region
    (the keywords of the ``restore`` FITS header), ``R`` (row-major), ``q`` and ``euler``.
    """
    from .bench.metrics import check_rotations

    frames = _read_frames(paths, options)
    kernel = read_psf_kernel(Path(psf))
    restorer = make_method(recovery, "recovery", recovery_params, "--recovery")
    pose = make_method(method, "pose", params)
    if callable(getattr(pose, "fit", None)):
        raise SpecError("--method", method, "a pose method that needs no training images (this one fits the train "
                                            "split of a dataset: use rsobench evaluate)")
    pose_info, recovery_info = method_record(method, pose), method_record(recovery, restorer)
    training = getattr(pose, "training", None)
    if training:
        pose_info["training"] = {k: training[k] for k in ("dataset", "condition", "input")}
    size = window_size(crop_size, pose, restorer)
    rows = []
    for frame in frames:
        restoration = restore_frame(frame, restorer, kernel, roi, size)
        rotation = check_rotations(pose.predict(restoration.restored[None]), f"{method} on {frame.path.name}")[0]
        q, euler = rotation_angles(rotation)
        rows.append({"file": str(frame.path), **{k: v for k, (v, _) in restoration.cards().items()},
                     "roi_centre": restoration.roi.centre, "recovery_info": restoration.info,
                     "R": rotation.tolist(), "q": q.tolist(), "euler": euler.tolist()})
    result = {"schema": POSE_SCHEMA, "rsobench_version": __version__, "conventions": pose_conventions(),
              "method": pose_info, "recovery": recovery_info,
              "transfer": None if not training else training["input"]["label"] != recovery_info["label"],
              "psf": {"file": str(psf), "sha256": sha256_file(psf)}, "frames": rows}
    write_json(out, result)
    return result


def _read_frames(paths, options: ReadoutOptions) -> list[Frame]:
    """Every frame, read and checked; their file names must differ (outputs are named by them)."""
    frames = [read_frame(p, options) for p in paths]
    names = [f.path.name for f in frames]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SpecError("FRAME", ", ".join(twice), "frames with different file names (outputs are named by them)")
    return frames


def _method_cards(record: dict) -> dict:
    return {"METHOD": (record["name"], "rsobench recovery method"),
            "MLABEL": (record["label"], "its label (name, preset, parameter hash)"),
            "MCLASS": (record["class"], "its class"),
            "PARAMS": (json.dumps(record["params"], sort_keys=True), "its resolved parameters (JSON)"),
            "CKPTSHA": (record["checkpoint_sha256"] or "none", "sha256 of its checkpoint (learned methods)")}


def _psf_cards(psf: str | Path) -> dict:
    return {"PSFFILE": (Path(psf).name, "deconvolution kernel (ePSF FITS)"),
            "PSFSHA": (sha256_file(psf), "sha256 of the kernel file")}

