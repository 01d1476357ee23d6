"""Checking a dataset copy (``rsobench verify``) and describing it (``rsobench info``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .croissant import CROISSANT_FILE, check_croissant
from .datasheet import DATASHEET_FILE
from .layout import INDEX_FILE, MANIFEST_FILE, ROTATION_COLUMNS, load_index, load_manifest
from ..files import sha256_file
from ..sim.units import airmass

LABEL_TOL = 1e-9


def verify(path: str | Path) -> list[str]:
    """Re-hash every file against the manifest and check the index and ``croissant.json``.

    A dataset made before rsobench wrote ``croissant.json`` and ``DATASHEET.md`` does not
    list them and passes without them.

    Returns
    -------
    list of str
        One line per problem; empty when the dataset is whole and consistent.
    """
    folder = Path(path)
    manifest = load_manifest(folder)
    problems = []
    files = manifest["files"]
    for rel, expected in files.items():
        file = folder / rel
        if not file.is_file():
            problems.append(f"missing file: {rel}")
        elif sha256_file(file) != expected:
            problems.append(f"changed file: {rel} (sha256 differs from the manifest)")
    listed = set(files) | {MANIFEST_FILE}
    for file in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = file.relative_to(folder).as_posix()
        if rel not in listed:
            problems.append(f"unlisted file: {rel}")
    if INDEX_FILE in files and (folder / INDEX_FILE).is_file():
        problems += check_index(load_index(folder), manifest)
        problems += check_croissant(folder, manifest)
    return problems


def check_index(index, manifest: dict) -> list[str]:
    """Consistency of the index with itself and the manifest (labels, groups, splits)."""
    problems = []
    files = manifest["files"]
    for column in ("clean", "degraded"):
        for rel, sha in zip(index[f"{column}_path"], index[f"{column}_sha256"]):
            if files.get(rel) != sha:
                problems.append(f"index row for {rel}: sha256 differs from the manifest")
    conditions = set(manifest["conditions"])
    if set(index.condition) != conditions:
        problems.append(f"index conditions {sorted(set(index.condition))} differ from the manifest's {sorted(conditions)}")
    per_sample = index.groupby("sample_id").condition.agg(["nunique", "size"])
    if not ((per_sample["nunique"] == len(conditions)) & (per_sample["size"] == len(conditions))).all():
        problems.append("index: not exactly one row per sample and condition")
    rotation = index[ROTATION_COLUMNS].to_numpy().reshape(-1, 3, 3)
    r_cam_world = np.array(manifest["camera_rotation_world"])
    expected = r_cam_world @ Rotation.from_euler("xyz", index[["euler_x", "euler_y", "euler_z"]].to_numpy()).as_matrix()
    bad = np.abs(rotation - expected).max(axis=(1, 2)) > 1e-9
    problems += [f"sample {s}: R differs from camera_rotation_world @ from_euler('xyz', euler)"
                 for s in index.sample_id[bad]]
    quat = index[["qx", "qy", "qz", "qw"]].to_numpy()
    from_q = Rotation.from_quat(quat).as_matrix()
    bad = (np.abs(from_q - rotation).max(axis=(1, 2)) > 1e-9) | (index.qw.to_numpy() < 0)
    problems += [f"sample {s}: quaternion does not match R or has qw < 0" for s in index.sample_id[bad]]
    for group, rows in index.groupby("rotation_group"):
        mats = rotation[rows.index.to_numpy()]
        if np.abs(mats - mats[0]).max() > 1e-6:
            problems.append(f"rotation_group {group}: holds different rotations")
    if manifest["splits"]["method"] == "grouped":
        spread = index.groupby("rotation_group").split.nunique()
        problems += [f"rotation_group {g}: in several splits of a grouped split" for g in spread.index[spread > 1]]
    samples = index.drop_duplicates("sample_id")
    counts = {name: int((samples.split == name).sum()) for name in ("train", "val", "test")}
    counts["total"] = len(samples)
    if counts != manifest["counts"]:
        problems.append(f"split counts {counts} differ from the manifest's {manifest['counts']}")
    return problems


def dataset_card(path: str | Path) -> str:
    """A short human-readable description of a dataset."""
    folder = Path(path)
    m = load_manifest(folder)
    spec, geo, cam, dup = m["spec"], m["geometry"], m["camera"], m["duplicates"]
    size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    orient = spec["orientations"]
    orient_text = (f"euler-grid {'x'.join(map(str, orient['steps']))}" if orient["kind"] == "euler-grid"
                   else f"uniform on SO(3), {orient['count']} rotations")
    split_text = ", ".join(f"{k} {m['counts'][k]}" for k in ("train", "val", "test"))
    flag = "  [FLAGGED: rotations leak across splits; for reproducing the paper only]" if m["splits"]["flagged"] else ""
    lines = [
        f"{m['dataset_id']}  (spec {m['spec_sha256'][:12]}, rsobench {m['rsobench_version']})",
        f"  {spec.get('description', '')}".rstrip(),
        f"  object       {spec['object']['model']}  ({m['model'].get('triangles', '?')} triangles)",
        f"  orientations {orient_text}: {dup['samples']} samples, {dup['distinct_rotations']} distinct rotations",
        f"  splits       {m['splits']['method']}: {split_text}{flag}",
        f"  images       {cam['width']} x {cam['height']} px, {cam['pixel_scale_arcsec']:.3f} arcsec/px, "
        + (f"adaptive sampling {spec['render'].get('adaptive_min_samples', 0)}-{spec['render']['samples']} spp "
           f"(threshold {spec['render']['adaptive_threshold']:g})" if spec["render"].get("adaptive_threshold")
           else f"{spec['render']['samples']} spp") + f", exposure {spec['render']['exposure']}",
        f"  geometry     {geo['time_utc']}: range {geo['range_m'] / 1e3:.1f} km, elevation "
        f"{geo['elevation_deg']:.1f} deg (airmass {airmass(geo['elevation_deg']):.2f}), sun phase angle "
        f"{geo['phase_angle_deg']:.1f} deg, "
        f"object ~{geo['object_span_px']:.0f} px across",
        *condition_lines(m),
        f"  files        {len(m['files'])} listed, {size / 1e6:.1f} MB on disk",
        metadata_line(folder),
    ]
    return "\n".join(line for line in lines if line.strip())


def metadata_line(folder: Path) -> str:
    """The dataset card's pointer at the Croissant metadata and the datasheet."""
    labels = {CROISSANT_FILE: "Croissant 1.0 metadata", DATASHEET_FILE: "datasheet"}
    present = [f"{name} ({label})" for name, label in labels.items() if (folder / name).is_file()]
    if not present:
        return f"  metadata     none (made before rsobench wrote {CROISSANT_FILE} and {DATASHEET_FILE})"
    return f"  metadata     {', '.join(present)}"


def condition_lines(manifest: dict) -> list[str]:
    """The dataset card's table of conditions: ePSF FWHM (built, and the figure the spec
    asks for), sky, signal, noise, range, object size and how many FWHMs of the built ePSF
    span the object, and where the figures come from."""
    geo, cam = manifest["geometry"], manifest["camera"]
    header = (f"  {'condition':<12} {'FWHM px':>7} {'arcsec':>6} {'(spec)':>6} {'sky e/px':>8} {'signal':>6} "
              f"{'noise sigma':>11} {'range km':>8} {'object px':>9} {'FWHMs across':>12}  source")
    lines = [header]
    for name, c in manifest["conditions"].items():
        spec = manifest["spec"]["conditions"].get(name, {})
        sensor = c["sensor"]
        fwhm_px = float(c["psf"].get("fwhm_px", float("nan")))
        target = spec.get("psf_fwhm_arcsec")
        psf_source = (f"ePSF of {c['psf']['n_stars']} stars" if "n_stars" in c["psf"] and c["psf"]["source"] != "file"
                      else c["psf"]["source"])
        source = "; ".join(x for x in (spec.get("source", ""), psf_source) if x)
        lines.append(f"  {name:<12} {fwhm_px:>7.2f} {fwhm_px * cam['pixel_scale_arcsec']:>6.2f} "
                     f"{(f'{target:.2f}' if target else '-'):>6} {sensor['sky_e']:>8.0f} "
                     f"{sensor.get('signal_scale', 1.0):>6.2f} {c['noise_sigma_true_median']:>11.2e} "
                     f"{geo['range_m'] / 1e3:>8.1f} {geo['object_span_px']:>9.0f} "
                     f"{geo['object_span_px'] / fwhm_px:>12.1f}  {source}")
    return lines

