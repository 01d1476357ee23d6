"""A datasheet for a dataset (``DATASHEET.md``), written from its manifest.

The questions are those of Gebru et al. (2021), grouped as they group them: motivation,
composition, collection process, preprocessing and labelling, uses, distribution and
maintenance, with a section on the splits (the leakage the paper's random split had is
the one thing a user of these data most needs to know). Every figure is read from the
manifest, so the datasheet is true of every dataset, and two runs of one spec write the
same bytes.

References
----------
Gebru, T., Morgenstern, J., Vecchione, B., Vaughan, J. W., Wallach, H., Daumé III, H. and
Crawford, K. (2021). Datasheets for Datasets. Communications of the ACM 64(12), 86-92.
"""

from __future__ import annotations

from pathlib import Path

from ..files import atomic_write, sha256_file
from .croissant import CROISSANT_FILE, LICENSE_URL, PAPER

DATASHEET_FILE = "DATASHEET.md"
SPLIT_NAMES = ("train", "val", "test")


def _fmt(value, digits: int = 3) -> str:
    """A number in a short, stable form (``g`` with ``digits`` significant figures)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return f"{value:.{digits}g}" if isinstance(value, float) else f"{value:,}"


def _table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return lines


def _fwhm(manifest: dict, psf: dict) -> tuple[str, str]:
    """An ePSF's FWHM in pixels and arcsec (from the pixel scale where the manifest lacks it)."""
    if "fwhm_px" not in psf:
        return "-", "-"
    px = float(psf["fwhm_px"])
    arcsec = psf.get("fwhm_arcsec", px * manifest["camera"]["pixel_scale_arcsec"])
    return f"{px:.2f}", f"{float(arcsec):.2f}"


def counts_table(manifest: dict) -> list[str]:
    """Images per split: the clean renders, and the degraded images of each condition."""
    counts = manifest["counts"]
    header = ["images", *SPLIT_NAMES, "total"]
    rows = [["clean", *(_fmt(counts[s]) for s in SPLIT_NAMES), _fmt(counts["total"])]]
    rows += [[f"degraded, {name}", *(_fmt(counts[s]) for s in SPLIT_NAMES), _fmt(counts["total"])]
             for name in manifest["conditions"]]
    return _table(header, rows)


def conditions_table(manifest: dict) -> list[str]:
    """Each condition's ePSF and sensor model, as the manifest records them."""
    header = ["condition", "ePSF source", "FWHM px", "FWHM arcsec", "spec FWHM arcsec", "r0 (cm)",
              "halo (share, FWHM px)", "bloom (threshold, sigma px)", "sky e/px", "read noise e", "gain e/ADU",
              "full well e", "noise scale", "signal scale", "median noise sigma"]
    rows = []
    for name, c in manifest["conditions"].items():
        spec = manifest["spec"]["conditions"].get(name, {})
        psf, sensor = c["psf"], c["sensor"]
        stars = spec.get("stars") or {}
        if psf.get("source") == "file":
            source = f"file {psf.get('file', '')}".strip()
        else:
            n = f"{psf['n_stars']} stars, " if "n_stars" in psf else ""
            source = (f"Anderson ePSF of {n}{stars.get('frames', '?')} simulated frames"
                      if stars else psf.get("source", "?"))
        px, arcsec = _fwhm(manifest, psf)
        target = spec.get("psf_fwhm_arcsec")
        low, high = sensor["noise_scale"]
        rows.append([
            name, source, px, arcsec, f"{target:.2f}" if target else "-",
            f"{100 * stars['r0_m']:.1f}" if "r0_m" in stars else "-",
            f"{_fmt(sensor['halo_fraction'])}, {_fmt(sensor['halo_fwhm_px'])}",
            f"{_fmt(sensor['bloom_threshold'])}, {_fmt(sensor['bloom_sigma_px'])}",
            _fmt(sensor["sky_e"], 6), _fmt(sensor["read_noise_e"], 6), _fmt(sensor["gain_e_per_adu"], 6),
            _fmt(sensor["full_well_e"], 6), f"{_fmt(low)}-{_fmt(high)}", _fmt(sensor.get("signal_scale", 1.0)),
            f"{c['noise_sigma_true_median']:.2e}",
        ])
    return _table(header, rows)


def datasheet(manifest: dict) -> str:
    """The datasheet of a dataset as Markdown, after Gebru et al. (2021).

    Parameters
    ----------
    manifest : dict
        The dataset's manifest (``files`` is not read).

    Returns
    -------
    str
        Markdown: motivation, composition, collection process, preprocessing and
        labelling, splits, uses, known limits, distribution, maintenance.

    References
    ----------
    Gebru, T. et al. (2021). Datasheets for Datasets. CACM 64(12), 86-92.
    """
    m = manifest
    spec, geo, cam, model = m["spec"], m["geometry"], m["camera"], m["model"]
    counts, dup, splits = m["counts"], m["duplicates"], m["splits"]
    tele, obs, orbit, render = spec["telescope"], spec["observer"], spec["orbit"], spec["render"]
    orient = spec["orientations"]
    conventions = m.get("conventions", {})
    n_cond = len(m["conditions"])
    model_source = model.get("model_source", spec["object"]["model"])
    orient_text = (f"an XYZ Euler grid of {' x '.join(map(str, orient['steps']))} steps"
                   if orient["kind"] == "euler-grid" else f"{orient['count']:,} rotations drawn uniformly on SO(3)")
    fractions = ", ".join(f"{s} {spec['splits'][s]:g}" for s in SPLIT_NAMES)
    bbox = model.get("bbox_size_m")
    size_text = f", bounding box {' x '.join(f'{v:.1f}' for v in bbox)} m" if bbox else ""
    regen = f"rsobench generate --spec {m['name']}"
    use_denoising = model.get("render", {}).get("use_denoising")
    denoise = ", no denoising" if use_denoising is False else ""
    models = {c.get("stars", {}).get("psf_model", "screens") for c in spec["conditions"].values() if "stars" in c}
    star_psf = ("whose stars have the exact long-exposure von Karman PSF" if models == {"long-exposure"} else
                "through von Karman phase screens" if models <= {"screens"} else
                "through von Karman phase screens or with the exact long-exposure PSF (per condition)")
    sampling = (f"adaptive sampling (Cycles' noise threshold {render['adaptive_threshold']:g}, from "
                f"{render.get('adaptive_min_samples', 0) or 'automatic'} to {render['samples']} samples per pixel, "
                "spent where the render noise is)" if render.get("adaptive_threshold") else
                f"{render['samples']} samples per pixel")
    if splits["method"] == "grouped":
        split_text = (
            f"The split is **grouped**: every rotation group (samples with the same rotation) lies in one split, "
            f"so no test rotation is seen in training. Here {splits['rotations_in_several_splits']} rotations lie "
            f"in several splits, and the share of val and test samples whose rotation is also in train is "
            f"{splits['val_samples_with_rotation_in_train']:.1%} and {splits['test_samples_with_rotation_in_train']:.1%}.")
    else:
        split_text = (
            f"**FLAGGED: this dataset uses a {splits['method']} split, for reproducing the paper's numbers only.** "
            f"{splits['rotations_in_several_splits']} rotations lie in several splits; "
            f"{splits['val_samples_with_rotation_in_train']:.1%} of val and "
            f"{splits['test_samples_with_rotation_in_train']:.1%} of test samples have their rotation in train, "
            "so a pose method can score by memorising training rotations.")
    lines = [
        f"# Datasheet: {m['dataset_id']}",
        "",
        f"After Gebru et al. (2021), *Datasheets for Datasets*, CACM 64(12). Written by rsobench "
        f"{m['rsobench_version']} from this dataset's `manifest.json` (spec `{m['name']}` version {m['version']}, "
        f"spec sha256 `{m['spec_sha256']}`); machine-readable metadata: `{CROISSANT_FILE}` (Croissant 1.0).",
        "",
        "## Motivation",
        "",
        "- **For what purpose was the dataset created?** To benchmark image recovery (deconvolution and "
        "denoising of ground-based telescope images) and pose estimation of resident space objects "
        f"(satellites, stations, debris). It reproduces, and fixes, the data of {PAPER}.",
        f"- **Who created it?** It was generated by the rsobench software, version {m['rsobench_version']}, "
        f"from the spec `{m['name']}` ({spec.get('description', '')}).",
        "- **Who funded it?** Not recorded in the dataset.",
        "",
        "## Composition",
        "",
        f"- **What do the instances represent?** One sample is one orientation of {model_source} "
        f"({model.get('triangles', '?')} triangles{size_text}): a clean render, one degraded image under each of "
        f"the {n_cond} observing condition(s), and its pose labels.",
        f"- **How many instances are there?** {counts['total']:,} samples ({dup['distinct_rotations']:,} distinct "
        f"rotations), so {counts['total']:,} clean and {counts['total'] * n_cond:,} degraded images. "
        "`index.parquet` holds one row per sample and condition "
        f"({counts['total'] * n_cond:,} rows). Images per split:",
        "",
        *counts_table(m),
        "",
        f"- **Is it a sample of a larger set?** The orientations are {orient_text} (spec seed {spec['seed']}); "
        f"{dup['samples_sharing_a_rotation']:,} samples share their rotation with another (at most "
        f"{dup['max_samples_per_rotation']} per rotation).",
        f"- **What data does each instance consist of?** Images: {cam['width']} x {cam['height']} px, "
        "OpenEXR, one float32 channel 'Y'. Clean renders: "
        f"{conventions.get('image', '')}; noise-free, blur-free, unclipped. Degraded images: "
        f"{conventions.get('degraded', '')}.",
        "- **Is there a label or target?** The rotation of the object in the camera frame, exact by construction: "
        f"`r00`..`r22` ({conventions.get('R', '')}), `qw, qx, qy, qz` ({conventions.get('q', '')}), "
        f"`euler_x, euler_y, euler_z` ({conventions.get('euler', '')}). Camera frame: "
        f"{conventions.get('camera_frame', '')}. Body frame: {model.get('body_frame', conventions.get('body_frame', ''))}. "
        "For recovery, the target of a degraded image is its clean render (`clean_path`).",
        "- **Is any information missing?** No: every sample has every condition's image "
        "(`rsobench verify` checks it), and every file's sha256 is in the manifest.",
        f"- **Are there recommended splits?** Yes, the `split` column ({fractions}); see *Splits* below.",
        "- **Errors, noise, redundancies?** The noise is simulated on purpose (per-image `noise_scale`, "
        "`noise_sigma_true`); samples of one `rotation_group` show the same rotation.",
        f"- **Is it self-contained?** Yes. The object model is {model_source}; the spec (`spec.json`) holds "
        "everything that made the data, a user model file by its sha256.",
        "- **Confidential data, data about people, offensive content?** None: the images are simulated, of a "
        "spacecraft model, with no people.",
        "",
        "## Collection process",
        "",
        f"- **How was the data acquired?** Simulated. Geometry: the TLE of the object propagated with SGP4 "
        f"(`orbit.time = {orbit['time']}`) for an observer at {obs['latitude_deg']:g} deg latitude, "
        f"{obs['longitude_deg']:g} deg longitude, {obs['altitude_m']:g} m; at {geo['time_utc']} the object is at "
        f"range {geo['range_m'] / 1e3:.1f} km, elevation {geo['elevation_deg']:.1f} deg, azimuth "
        f"{geo['azimuth_deg']:.1f} deg, sunlit, with the sun at {geo['sun_elevation_deg']:.1f} deg elevation for "
        f"the observer and a phase angle of {geo['phase_angle_deg']:.1f} deg; "
        f"sun direction in the camera frame ({', '.join(f'{v:.4f}' for v in geo['sun_direction_cam'])}). "
        f"All samples share this geometry; the object spans ~{geo['object_span_px']:.0f} px.",
        f"- **Camera**: a {tele['aperture_m']:g} m telescope, focal length {tele['focal_length_m']:g} m, "
        f"{tele['pixel_size_um']:g} um pixels binned {tele['binning']}x; pinhole model, fx = fy = "
        f"{cam['fx']:.1f} px, {cam['pixel_scale_arcsec']:.3f} arcsec/px, {cam['metres_per_pixel_at_range']:.3f} "
        "m/px at the object's range.",
        f"- **Rendering**: Blender Cycles (bpy {m.get('versions', {}).get('bpy', '?')}), {sampling}, "
        f"fixed seed {render['seed']}, exposure {render['exposure']:g} (a white Lambertian "
        f"plate facing the sun reads it){denoise}; renders are bit-identical across runs."
        + (" Each distinct rotation is rendered once (`render.duplicates = \"once\"`): samples that share a "
           "rotation share one clean file, and each is degraded with its own noise."
           if render.get("duplicates") == "once" else ""),
        "- **Degradation**: per condition, the render is blurred by an effective PSF (ePSF) built with "
        f"Anderson's method (photutils) from simulated star frames {star_psf} (or read from "
        "a PSF file), plus a wide Moffat halo; then bloom, sky background, shot and read noise scaled by a "
        "per-image `noise_scale`, whole ADU, bias removed, clipped:",
        "",
        *conditions_table(m),
        "",
        "- **Over what timeframe?** The observation is simulated at the time above; the generation date is "
        "not recorded (the files depend only on the spec).",
        "- **Ethical review?** Not applicable: no human subjects and no personal data.",
        "",
        "## Preprocessing, cleaning, labelling",
        "",
        "- Labels are not annotated: they are the rotations given to the renderer, so they are exact. "
        "`rotation_group` groups samples whose rotations agree (quaternions compared with a tolerance far below any "
        "grid step).",
        "- Clean renders are kept unclipped and noise-free (the raw data); degraded images are derived from them "
        "with a per-sample seed (`seed_spawn_key`), so any image can be regenerated.",
        f"- Software: rsobench {m['rsobench_version']}; "
        + ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items() if v) + ".",
        "",
        "## Splits",
        "",
        f"- Method `{splits['method']}`, fractions {fractions}: {counts['train']:,} train, {counts['val']:,} val, "
        f"{counts['test']:,} test samples.",
        f"- {split_text}",
        "- Why: an Euler grid holds many poses of one rotation (gimbal lock and the symmetry of the angles), and "
        "the paper's random split put the rotation of ~80% of its test images into train; a pose score on such a "
        "split measures memorisation. rsobench splits by rotation group unless a spec asks for `random`, which the "
        "manifest and `rsobench info` flag.",
        "",
        "## Uses",
        "",
        "- **Intended**: comparing image-recovery methods (MSE, PSNR, SSIM against the clean render) and pose "
        "estimators (angular error) on the test split (`rsobench evaluate`); studying how methods hold up across "
        "observing conditions.",
        "- **Not intended**: inferring the performance of a method on real telescope images without validation on "
        "real data; operational decisions about real objects.",
        "- **Known limits**: the images are simulated, not observed; one model per object (one mesh, rigid, with "
        "fixed materials; no model-to-model variation, no articulated arrays); one observation geometry (one "
        "range, elevation and sun direction for all samples); the atmosphere enters only through the simulated "
        "ePSF, one spatially invariant PSF per condition, with no atmosphere-induced variability beyond it "
        "(no frame-to-frame seeing, scintillation or anisoplanatism); a uniform sky with no stars or Earthshine "
        "in the object frames; the sensor model has shot and read noise, gain, full well and bloom, but no hot "
        "pixels, cosmic rays or flat-field errors.",
        "",
        "## Distribution",
        "",
        f"- **Licence**: Creative Commons Attribution 4.0 ({LICENSE_URL}).",
        f"- **How**: this folder as it is: images, `index.parquet`, `manifest.json` (sha256 of every file), "
        f"`spec.json`, `{CROISSANT_FILE}` and this datasheet. Cite the rsobench dataset `{m['dataset_id']}` and "
        f"{PAPER} (BibTeX in `{CROISSANT_FILE}`, `citeAs`).",
        "",
        "## Maintenance",
        "",
        f"- **Regenerate**: `{regen}` while the shipped spec `{m['name']}` is at version {m['version']}, or "
        "`rsobench generate --spec FILE.toml` with a spec of the same `spec_sha256` (`spec.json` holds it "
        "resolved). The same spec gives the same files; a spec of another hash never writes into this folder, "
        "and a changed spec needs a new `version`.",
        f"- **Check a copy**: `rsobench verify <folder>` re-hashes every file against the manifest and checks the "
        f"index and `{CROISSANT_FILE}`; `rsobench info <folder>` prints a card.",
        "- **Errata and updates**: a change to the data is a new spec version, a new folder; older versions stay "
        "reproducible from their specs.",
        "",
    ]
    return "\n".join(lines)


def write_datasheet(folder: str | Path, manifest: dict) -> str:
    """Write ``DATASHEET.md`` atomically into a dataset folder; return its sha256."""
    path = Path(folder) / DATASHEET_FILE
    text = datasheet(manifest)
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return sha256_file(path)
