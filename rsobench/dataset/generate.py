"""Dataset generation: spec -> geometry -> renders -> PSFs -> degradation -> index + manifest.

The files of a dataset and how to read them are in :mod:`rsobench.dataset.layout`. The
manifest, written last, holds the spec and its hash, versions, the camera and geometry,
the conditions, counts, duplicate-rotation statistics and the sha256 of every file.

Stages run in order: geometry, renders reused from a finished dataset under the same
``out`` whose renders have the same ``render_sha256``, PSFs (built once per star-field
setting and cached under ``<out>/.cache``), the other renders (on the workers, each distinct
rotation once where ``render.duplicates = "once"``; each chunk written and degraded as it
arrives, in this process at low priority: :class:`~rsobench.dataset.work.FrameStore`), then
degradation on the workers of the frames not yet degraded (reused or older renders). Re-running resumes: files that
exist are not made again. A spec with another hash never writes into an
existing folder.
"""

from __future__ import annotations

import json
import math
import platform
import time
import warnings
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import DatasetError, GeometryError, SpecError
from ..files import canonical_sha256, copy_file, sha256_file, write_json, write_npy, write_parquet
from ..seeds import condition_key, condition_rng
from ..sim.degrade import draw_noise_scale
from ..sim.geometry import Observation, Observer, find_best_pass, observe, parse_tle, pixel_scale_arcsec
from ..sim.orientations import (assign_splits, canonical_quaternions, duplicate_statistics, orientation_set,
                                rotation_groups, split_leakage)
from ..sim.epsf import build_epsf, write_psf_fits
from ..sim.kernel import read_psf_kernel
from ..sim.scene import R_CAM_WORLD, SceneConfig
from ..sim.stars import simulate_star_frames
from .cluster import chunked, cpu_count, dask_client, run_chunks
from .archive import RenderArchive
from .croissant import CROISSANT_FILE, write_croissant
from .datasheet import DATASHEET_FILE, write_datasheet
from .exr import read_exr
from .layout import (INDEX_FILE, MANIFEST_FILE, ROTATION_COLUMNS, SPEC_FILE, clean_relpath, degraded_relpath,
                     load_manifest, psf_relpath)
from .spec import ConditionSpec, DatasetSpec, parse_utc
from .work import DegradeJob, FrameStore, degrade_chunk, render_chunk, scene_info

MANIFEST_SCHEMA_VERSION = 2   # 2: noise_sigma_true, psf/<condition>.npy
CACHE_DIR = ".cache"
DEFAULT_CUTOUT_PX = 25      # the ePSF's star cutouts; a larger kernel_px widens them
DEPENDENCIES = ("bpy", "numpy", "scipy", "pyarrow", "pandas", "astropy", "photutils", "sgp4", "OpenEXR",
                "distributed")

CONVENTIONS = {
    "camera_frame": "OpenCV: x right, y down, z along the optical axis into the scene",
    "body_frame": "the model's own axes (model.body_frame says them; procedural ISS: x along the pressurized "
                  "modules, y along the truss, z completing a right-handed frame; procedural SL-16: x along the "
                  "axis toward the payload adapter, z toward the cable raceway)",
    "R": "r00..r22 row-major; maps body to camera: p_cam = R p_obj + t, t = (0, 0, range_m)",
    "q": "qw, qx, qy, qz: unit quaternion of R, scalar first, qw >= 0",
    "euler": "euler_x, euler_y, euler_z: radians given to Blender rotation_euler in mode 'XYZ' "
             "(scipy from_euler('xyz', ...)); R == camera.rotation_world @ from_euler('xyz', euler)",
    "image": "single-channel float32, photometric scale: 1.0 = sensor full scale; a white "
             "Lambertian plate facing the sun reads render.exposure",
    "degraded": "what the sensor reads (PSF + halo, bloom, sky, shot and read noise, whole ADU, "
                "bias removed; the sky background stays, sky_level), clipped to [0, 1]",
    "seeds": "sample i under condition c uses SeedSequence(seed, spawn_key=(i, crc32(c)))",
}


@dataclass(frozen=True)
class GenerateResult:
    """What :func:`generate` did."""

    folder: Path
    samples: int
    rendered: int              # renders made now
    reused: int                # samples whose clean image was there before (a resumed run, shared renders)
    seconds: float
    counts: dict
    shared: int = 0            # samples given the render of another with their rotation (render.duplicates)
    restored: int = 0          # renders taken from the render archive (counted in ``reused`` too)


def dataset_folder(spec: DatasetSpec, out: str | Path) -> Path:
    """``<out>/<name>-<version>``."""
    return Path(out) / spec.dataset_id


def resolve_observation(spec: DatasetSpec) -> Observation:
    """The observation geometry of a spec: range, elevation and sun direction.

    Raises
    ------
    GeometryError
        When the object is not visible (below the horizon or in shadow) at an explicit
        time, or no moment qualifies in the ``auto`` search window.
    """
    sat = parse_tle(*spec.orbit.tle)
    observer = Observer(spec.observer.latitude_deg, spec.observer.longitude_deg, spec.observer.altitude_m)
    if spec.orbit.time == "auto":
        return find_best_pass(sat, observer, days=spec.orbit.search_days,
                              min_elevation_deg=spec.orbit.min_elevation_deg,
                              max_sun_elevation_deg=spec.orbit.max_sun_elevation_deg)
    obs = observe(sat, observer, parse_utc(spec.orbit.time, "orbit.time"))
    if obs.elevation_deg < spec.orbit.min_elevation_deg:
        raise GeometryError(
            f"orbit.time = {spec.orbit.time!r}: the object is at elevation {obs.elevation_deg:.1f} deg, "
            f"below orbit.min_elevation_deg = {spec.orbit.min_elevation_deg:g}; use time = 'auto' to find a pass")
    if not obs.sunlit:
        raise GeometryError(f"orbit.time = {spec.orbit.time!r}: the object is in the Earth's shadow "
                            "and would render black; use time = 'auto' to find a sunlit pass")
    return obs


def scene_config(spec: DatasetSpec, obs: Observation, threads: int = 0) -> SceneConfig:
    """The renderer's settings for a spec and its observation."""
    model_path = spec.model_path
    return SceneConfig(
        model=spec.object.model if model_path is None else str(model_path),
        model_scale=spec.object.scale,
        resolution=spec.resolution,
        pixel_pitch_um=spec.telescope.pixel_pitch_um,
        focal_length_m=spec.telescope.focal_length_m,
        range_m=obs.range_m,
        sun_direction_cam=tuple(float(v) for v in obs.sun_direction_cam),
        samples=spec.render.samples,
        adaptive_threshold=spec.render.adaptive_threshold,
        adaptive_min_samples=spec.render.adaptive_min_samples,
        seed=spec.render.seed,
        exposure=spec.render.exposure,
        threads=threads,
    )


def camera_model(spec: DatasetSpec, obs: Observation) -> dict:
    """Pinhole intrinsics and the fixed camera pose, for the manifest."""
    width, height = spec.resolution
    focal_px = spec.telescope.focal_length_m / (spec.telescope.pixel_pitch_um * 1e-6)
    return {
        "model": "pinhole",
        "width": width,
        "height": height,
        "fx": focal_px,
        "fy": focal_px,
        "cx": width / 2,
        "cy": height / 2,
        "pixel_scale_arcsec": pixel_scale_arcsec(spec.telescope.pixel_pitch_um, spec.telescope.focal_length_m),
        "metres_per_pixel_at_range": obs.range_m / focal_px,
        "rotation_world": R_CAM_WORLD.tolist(),
        "translation_m": [0.0, 0.0, obs.range_m],
    }


def sample_table(spec: DatasetSpec, obs: Observation) -> pd.DataFrame:
    """The per-sample labels, groups and splits of a spec (no files)."""
    euler, r_obj = orientation_set(spec.orientations, spec.seed)
    rotation = R_CAM_WORLD @ r_obj
    groups = rotation_groups(rotation)
    splits = assign_splits(groups, spec.splits, spec.seed)
    quats = canonical_quaternions(rotation)
    n = len(euler)
    columns = {
        "sample_id": np.arange(n, dtype=np.int64),
        "split": splits.astype(str),
        "rotation_group": groups,
        "group_size": np.bincount(groups)[groups].astype(np.int64),
        "euler_x": euler[:, 0], "euler_y": euler[:, 1], "euler_z": euler[:, 2],
    }
    flat = rotation.reshape(n, 9)
    columns.update({name: flat[:, k] for k, name in enumerate(ROTATION_COLUMNS)})
    columns.update({name: quats[:, k] for k, name in enumerate(("qw", "qx", "qy", "qz"))})
    columns["range_m"] = np.full(n, obs.range_m)
    columns["clean_path"] = [clean_relpath(i) for i in range(n)]
    samples = pd.DataFrame(columns)
    return pd.concat([_condition_columns(spec, c, samples) for c in spec.conditions], ignore_index=True)


def _condition_columns(spec: DatasetSpec, condition: ConditionSpec, samples: pd.DataFrame) -> pd.DataFrame:
    """The samples' rows under one condition, with their degradation parameters.

    The parameters are the first draws of each sample's condition stream, so they are
    known without degrading (the worker draws them the same way).
    """
    rows = samples.copy()
    sensor = condition.sensor
    scales = np.array([draw_noise_scale(sensor, condition_rng(spec.seed, int(i), condition.name))
                       for i in rows.sample_id])
    rows["condition"] = condition.name
    rows["degraded_path"] = [degraded_relpath(condition.name, int(i)) for i in rows.sample_id]
    rows["noise_scale"] = scales
    rows["noise_sigma_sky"] = [sensor.noise_sigma(x) for x in scales]
    rows["sky_level"] = sensor.sky_level
    rows["seed_spawn_key"] = [f"{int(i)},{condition_key(condition.name)}" for i in rows.sample_id]
    return rows


def claim_folder(folder: Path, spec: DatasetSpec) -> None:
    """Create the dataset folder for this spec, or check that it already is this spec's."""
    spec_sha = spec.sha256()
    claim = folder / SPEC_FILE
    if claim.exists():
        try:
            existing = json.loads(claim.read_text())["spec_sha256"]
        except (ValueError, KeyError):
            raise DatasetError(f"{claim} is unreadable: remove the folder {folder} or choose another --out") from None
        if existing != spec_sha:
            raise DatasetError(
                f"{folder} holds dataset {spec.dataset_id} of another spec (spec_sha256 {existing[:12]}, "
                f"this spec {spec_sha[:12]}): bump the spec's version or choose another --out")
        return
    if folder.exists() and any(folder.iterdir()):
        raise DatasetError(f"{folder} exists and is not an rsobench dataset folder (no {SPEC_FILE})")
    folder.mkdir(parents=True, exist_ok=True)
    write_json(claim, {"spec_sha256": spec_sha, "spec": spec.resolved()})


def generate(spec: DatasetSpec, out: str | Path = "data", workers: int = 1, scheduler: str | None = None,
             chunk_size: int | None = None, progress: bool = True, archive: str | Path | None = None
             ) -> GenerateResult:
    """Make a spec's dataset in ``<out>/<name>-<version>``, resuming finished work.

    Parameters
    ----------
    spec : DatasetSpec
        From :func:`rsobench.dataset.spec.load_spec`.
    out : path
        Parent folder of datasets (and of the ``.cache`` of star frames and ePSFs).
    workers : int
        Worker processes of the LocalCluster; each keeps one Blender scene.
    scheduler : str, optional
        Address of an existing dask scheduler to use instead of a LocalCluster.
    chunk_size : int, optional
        Frames per task (default: about 20 tasks per worker, at most 16 frames each).
    progress : bool
        Show progress bars.
    archive : path, optional
        A render archive's folder (:mod:`rsobench.dataset.archive`): the renders it holds are
        restored before any is rendered, and every block of new renders is packed into it as
        soon as it is full.
    """
    start = time.perf_counter()
    if workers < 1:
        raise SpecError("--workers", workers, "an integer of at least 1")
    obs = resolve_observation(spec)
    folder = dataset_folder(spec, out)
    claim_folder(folder, spec)
    _remove_partial_files(folder)
    table = sample_table(spec, obs)
    samples = table.drop_duplicates("sample_id")
    renders = None if archive is None else RenderArchive(archive, spec.dataset_id, spec.render_sha256(),
                                                          samples.sample_id)
    restored = renders.restore(folder) if renders is not None else 0
    pack_blocks = (lambda: renders.pack(folder)) if renders is not None else (lambda: None)
    pack_blocks()
    manifest_path = folder / MANIFEST_FILE
    missing = [p for p in (*samples.clean_path, *table.degraded_path) if not (folder / p).exists()]
    if not missing and manifest_path.exists():
        manifest = load_manifest(folder)
        return GenerateResult(folder, len(samples), 0, len(samples), time.perf_counter() - start, manifest["counts"])

    reuse_renders(spec, folder, Path(out))
    threads = 0 if scheduler else max(1, cpu_count() // workers)
    config = scene_config(spec, obs, threads)
    groups = render_groups(samples, spec.render.duplicates)
    done_before = sum((folder / p).exists() for p in samples.clean_path)
    share_renders(folder, groups)
    euler = samples.set_index("sample_id")[["euler_x", "euler_y", "euler_z"]]
    todo = [(first, tuple(map(float, euler.loc[first]))) for first in groups
            if not (folder / clean_relpath(first)).exists()]
    shared = len(samples) - done_before - len(todo)
    psf_info = {c.name: ensure_psf(spec, c, folder, Path(out), progress) for c in spec.conditions}
    for c in spec.conditions:
        check_psf_fwhm(spec, c, psf_info[c.name])
    size = chunk_size or max(1, min(16, math.ceil(len(samples) / (20 * workers))))
    jobs = {c.name: DegradeJob(str(folder), c.name, c.sensor, spec.seed, spec.resolution[::-1])
            for c in spec.conditions}
    with dask_client(workers, scheduler) as client:
        if todo:
            try:
                with FrameStore(folder, tuple(jobs.values()), groups, on_stored=pack_blocks) as store:
                    models = run_chunks(client, render_chunk, chunked(todo, size), config, str(folder),
                                        description=f"render {spec.dataset_id}", unit="frame", total=len(groups),
                                        initial=len(groups) - len(todo), progress=progress,
                                        on_result=lambda result: store.submit(result["frames"]) or result["model"])
            except BaseException:            # Ctrl-C, a failed chunk: the archive keeps what was rendered
                if renders is not None:
                    renders.pack(folder, flush=True)
                raise
            model = models[0]
            pack_blocks()
        else:
            model = client.submit(scene_info, config, pure=False).result()
        add_noise_sigma(table, spec, folder)
        for condition in spec.conditions:     # what the renders did not degrade (reused or older renders)
            ids = table.sample_id[table.condition == condition.name].tolist()
            pending = [i for i in ids if not (folder / degraded_relpath(condition.name, i)).exists()]
            if pending:
                run_chunks(client, degrade_chunk, chunked(pending, 4 * size), jobs[condition.name],
                           description=f"degrade {condition.name}", unit="image",
                           total=len(ids), initial=len(ids) - len(pending), progress=progress)
    _remove_partial_files(folder)         # what a worker lost mid-run was writing

    hashes = {p: sha256_file(folder / p) for p in (*samples.clean_path, *table.degraded_path)}
    table["clean_sha256"] = table.clean_path.map(hashes)
    table["degraded_sha256"] = table.degraded_path.map(hashes)
    write_parquet(folder / INDEX_FILE, table)
    counts = {name: int((samples.split == name).sum()) for name in ("train", "val", "test")}
    counts["total"] = len(samples)
    manifest = build_manifest(spec, obs, table, model, psf_info, folder, counts)
    docs = {CROISSANT_FILE: write_croissant(folder, manifest), DATASHEET_FILE: write_datasheet(folder, manifest)}
    manifest["files"] = dict(sorted({**manifest["files"], **docs}.items()))    # hashed like every other file
    write_json(manifest_path, manifest)
    return GenerateResult(folder, len(samples), len(todo), done_before, time.perf_counter() - start, counts,
                          shared, restored)


def render_groups(samples: pd.DataFrame, duplicates: str) -> dict[int, list[int]]:
    """Which samples each render gives its clean image: ``{first sample id: sample ids}``.

    With ``duplicates = "each"`` every sample is rendered for itself; with ``"once"`` the
    first sample of each rotation group (:func:`rsobench.sim.orientations.rotation_groups`)
    is rendered and the group's other samples get its file. Renders of two Euler triples
    of one rotation differ only by Monte Carlo noise (Blender builds each matrix in float32).
    """
    if duplicates == "each":
        return {int(i): [int(i)] for i in samples.sample_id}
    return {int(ids.iloc[0]): ids.astype(int).tolist()
            for _, ids in samples.sort_values("sample_id").groupby("rotation_group", sort=False).sample_id}


def share_renders(folder: Path, groups: dict[int, list[int]]) -> None:
    """Give every sample of a group whose render exists that render (hard links where the
    file system allows, each written atomically): what a killed run or reused renders left."""
    for members in groups.values():
        if len(members) == 1:
            continue
        paths = [folder / clean_relpath(m) for m in members]
        source = next((p for p in paths if p.exists()), None)
        for path in paths if source is not None else ():
            if not path.exists():
                copy_file(source, path, link=True)


def add_noise_sigma(table: pd.DataFrame, spec: DatasetSpec, folder: Path) -> None:
    """Add ``noise_sigma_true``: each degraded image's rms per-pixel noise over the whole frame.

    It follows from the sensor model, the sample's noise scale and the clean image's mean
    (the blur conserves flux), so ``noise_sigma_true * sqrt(H * W)`` is the expected noise norm
    ``||e||`` of the image, the ``delta`` of a discrepancy principle. It uses the clean
    image and the drawn noise scale, which no observer has: it is kept for analysis and
    for the ``oracle`` noise mode; methods get :func:`rsobench.sim.degrade.estimate_noise_sigma`.
    """
    means = {p: float(read_exr(folder / p).mean()) for p in table.clean_path.unique()}
    sensors = {c.name: c.sensor for c in spec.conditions}
    table["noise_sigma_true"] = [sensors[c].noise_sigma(s, means[p])
                            for c, s, p in zip(table.condition, table.noise_scale, table.clean_path)]


def reuse_renders(spec: DatasetSpec, folder: Path, out: Path) -> int:
    """Link (or copy) clean renders from a finished dataset under ``out`` with the same renders.

    Changing only the degradation, the splits or the metadata changes the spec's hash but
    not its ``render_sha256``: the renders are then taken from the other dataset, each
    checked against that dataset's manifest, instead of rendered again.
    """
    render_sha = spec.render_sha256()
    reused = 0
    for other in sorted(out.glob(f"*/{MANIFEST_FILE}")):
        source = other.parent
        if source == folder:
            continue
        try:
            manifest = json.loads(other.read_text())
        except ValueError:
            continue
        if manifest.get("render_sha256") != render_sha:
            continue
        for rel, sha in manifest["files"].items():
            target = folder / rel
            if not rel.startswith("clean/") or target.exists() or sha256_file(source / rel) != sha:
                continue
            copy_file(source / rel, target, link=True)
            reused += 1
    return reused


def ensure_psf(spec: DatasetSpec, condition: ConditionSpec, folder: Path, out: Path, progress: bool) -> dict:
    """Put a condition's ePSF (FITS, preview and kernel array) into the dataset folder;
    return its facts.

    From ``psf_file`` when given (checked by :func:`rsobench.sim.kernel.read_psf_kernel`), else
    built by Anderson's method from simulated star frames, in star cutouts of the kernel's
    size (at least :data:`DEFAULT_CUTOUT_PX`). Star frames and the built ePSF
    are cached under ``<out>/.cache/epsf/<hash>`` so that datasets sharing a star-field
    setting build it once.
    """
    target = folder / psf_relpath(condition.name)
    target.parent.mkdir(parents=True, exist_ok=True)
    if condition.psf_file is not None:
        source = condition.psf_path(spec.base_dir)
        read_psf_kernel(source)
        if not target.exists():
            copy_file(source, target)
        _write_kernel_array(target, folder / psf_relpath(condition.name, ".npy"))
        return {"source": "file", "file": condition.psf_file, **_psf_header(target)}
    stars = spec.star_field(condition)
    build = {"oversampling": condition.epsf_oversampling, "maxiters": condition.epsf_max_iters,
             "kernel_px": condition.kernel_px}
    cutout_px = max(DEFAULT_CUTOUT_PX, condition.kernel_px)
    if cutout_px != DEFAULT_CUTOUT_PX:          # keyed only where it differs: older caches stay valid
        build["cutout_px"] = cutout_px
    key = canonical_sha256({"stars": spec.resolved_condition(condition)["stars"], "build": build})
    cache = out / CACHE_DIR / "epsf" / key[:16]
    cached_fits, cached_png = cache / "epsf.fits", cache / "epsf.png"
    if not cached_fits.exists():
        frames = simulate_star_frames(stars, cache / "frames", progress=progress)
        result = build_epsf(frames, oversampling=build["oversampling"], cutout_px=cutout_px,
                            kernel_px=build["kernel_px"], maxiters=build["maxiters"], progress=progress)
        write_psf_fits(result, cached_fits, preview=cached_png)
    for source, dest in ((cached_fits, target), (cached_png, folder / psf_relpath(condition.name, ".png"))):
        if not dest.exists():
            copy_file(source, dest)
    _write_kernel_array(target, folder / psf_relpath(condition.name, ".npy"))
    return {"source": "simulated star frames", "star_field_sha256": key, **_psf_header(target)}


PSF_FWHM_TOLERANCE = 0.05


def check_psf_fwhm(spec: DatasetSpec, condition: ConditionSpec, facts: dict) -> None:
    """Add the ePSF's FWHM in arcsec to ``facts``; warn when it misses the condition's
    ``psf_fwhm_arcsec`` by more than :data:`PSF_FWHM_TOLERANCE` (the star field's seeing
    then wants retuning)."""
    if "fwhm_px" not in facts:
        return
    scale = pixel_scale_arcsec(spec.telescope.pixel_pitch_um, spec.telescope.focal_length_m)
    facts["fwhm_arcsec"] = round(float(facts["fwhm_px"]) * scale, 4)
    target = condition.psf_fwhm_arcsec
    if target is not None and abs(facts["fwhm_arcsec"] / target - 1) > PSF_FWHM_TOLERANCE:
        warnings.warn(f"conditions.{condition.name}: the built ePSF's FWHM is {facts['fwhm_arcsec']:.3f} arcsec, "
                      f"{100 * (facts['fwhm_arcsec'] / target - 1):+.1f}% from psf_fwhm_arcsec = {target:g}",
                      stacklevel=2)


def _write_kernel_array(fits_path: Path, npy_path: Path) -> None:
    """The checked kernel of a PSF FITS file as ``.npy``: what methods read, without astropy."""
    if not npy_path.exists():
        write_npy(npy_path, read_psf_kernel(fits_path))


def _psf_header(path: Path) -> dict:
    from astropy.io import fits

    header = fits.getheader(path)
    facts = {"kernel_px": int(header.get("NAXIS1", 0))}
    for key, name in (("NSTARS", "n_stars"), ("OVERSAMP", "oversampling"), ("FWHMPX", "fwhm_px")):
        if key in header:
            facts[name] = header[key]
    return facts


def build_manifest(spec: DatasetSpec, obs: Observation, table: pd.DataFrame, model: dict, psf_info: dict,
                   folder: Path, counts: dict) -> dict:
    """The manifest of a finished dataset (see the module docstring)."""
    samples = table.drop_duplicates("sample_id")
    groups = samples.rotation_group.to_numpy()
    splits = samples.split.to_numpy()
    files = {p: h for p, h in zip(samples.clean_path, samples.clean_sha256)}
    files.update(zip(table.degraded_path, table.degraded_sha256))
    extra = [SPEC_FILE, INDEX_FILE]
    for c in spec.conditions:
        extra += [p for p in (psf_relpath(c.name, suffix) for suffix in (".fits", ".png", ".npy"))
                  if (folder / p).exists()]
    for name in extra:
        files[name] = sha256_file(folder / name)
    conditions = {}
    for c in spec.conditions:
        rows = table[table.condition == c.name]
        conditions[c.name] = {
            "psf": {"path": psf_relpath(c.name), **psf_info[c.name]},
            "sensor": spec.resolved_condition(c)["sensor"],
            "noise_scale_median": float(rows.noise_scale.median()),
            "noise_sigma_true_median": float(rows.noise_sigma_true.median()),
        }
    camera = camera_model(spec, obs)
    span_m = float(np.hypot(*sorted(model.get("bbox_size_m", [0, 0, 0]))[-2:]))
    return {
        "manifest_schema_version": MANIFEST_SCHEMA_VERSION,
        "name": spec.name,
        "version": spec.version,
        "dataset_id": spec.dataset_id,
        "spec_sha256": spec.sha256(),
        "render_sha256": spec.render_sha256(),
        "spec": spec.resolved(),
        "rsobench_version": __version__,
        "versions": _versions(),
        "conventions": CONVENTIONS,
        "camera_rotation_world": R_CAM_WORLD.tolist(),
        "camera": camera,
        "geometry": {**obs.to_dict(), "object_span_px": span_m / camera["metres_per_pixel_at_range"]},
        "model": model,
        "conditions": conditions,
        "counts": counts,
        "duplicates": duplicate_statistics(groups),
        "splits": {"method": spec.splits.method,
                   "flagged": spec.splits.method == "random",
                   **split_leakage(groups, splits)},
        "files": dict(sorted(files.items())),
    }


def _versions() -> dict:
    versions = {"python": platform.python_version()}
    for name in DEPENDENCIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _remove_partial_files(folder: Path) -> None:
    """Delete ``*.tmp`` files that a killed run left behind."""
    for tmp in folder.rglob("*.tmp"):
        tmp.unlink(missing_ok=True)
