"""Tests of rsobench.sim.scene: real (tiny, low-sample) Cycles renders.

Checked against independent computations: the photometric scale (a white Lambertian plate
facing the sun reads ``exposure``), the label convention (a marker's image centroid is the
pinhole projection of ``R_CAM_WORLD @ from_euler('xyz', euler) @ p + t``), the sun
direction, determinism, the procedural ISS's size, the renderer cache and input errors.
"""

from __future__ import annotations

import base64
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rsobench.errors import SpecError
from rsobench.sim.scene import (
    R_CAM_WORLD,
    SceneConfig,
    SceneRenderer,
    get_renderer,
    intrinsics,
)

SUN_BEHIND_CAMERA = (0.0, 0.0, -1.0)  # from the object toward the sun, camera frame


# ----------------------------------------------------------------------------- helpers


def _config(model, **kw) -> SceneConfig:
    base = dict(
        model=str(model),
        model_scale=1.0,
        resolution=(32, 24),
        pixel_pitch_um=23.2,
        focal_length_m=8.0,
        range_m=650e3,
        sun_direction_cam=SUN_BEHIND_CAMERA,
        samples=4,
        seed=7,
        exposure=0.5,
        threads=2,
    )
    base.update(kw)
    return SceneConfig(**base)


def _uv_sphere(center, radius, n_seg=24, n_ring=12):
    """Vertices and (1-based) quad/triangle faces of a UV sphere, outward CCW."""
    center = np.asarray(center, float)
    verts = [center + (0, 0, -radius)]
    for k in range(1, n_ring):
        phi = -math.pi / 2 + math.pi * k / n_ring
        for i in range(n_seg):
            th = 2 * math.pi * i / n_seg
            verts.append(center + radius * np.array(
                [math.cos(phi) * math.cos(th), math.cos(phi) * math.sin(th), math.sin(phi)]))
    verts.append(center + (0, 0, radius))
    top = len(verts) - 1

    def ring(k, i):
        return 1 + k * n_seg + (i % n_seg)

    faces = [(0, ring(0, i + 1), ring(0, i)) for i in range(n_seg)]
    for k in range(n_ring - 2):
        faces += [(ring(k, i), ring(k, i + 1), ring(k + 1, i + 1), ring(k + 1, i))
                  for i in range(n_seg)]
    faces += [(ring(n_ring - 2, i), ring(n_ring - 2, i + 1), top) for i in range(n_seg)]
    return np.array(verts), faces


def _write_obj(path: Path, verts, faces, kd=(1.0, 1.0, 1.0)) -> Path:
    """OBJ (0-based faces given) with a white, specular-free (Lambertian) material."""
    mtl = path.with_suffix(".mtl")
    mtl.write_text(f"newmtl white\nKd {kd[0]} {kd[1]} {kd[2]}\nKs 0 0 0\nNs 0\nillum 1\n")
    lines = [f"mtllib {mtl.name}", "o part"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines.append("usemtl white")
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def _project(config: SceneConfig, euler, p_body, seq="xyz") -> np.ndarray:
    """Independent pinhole projection (u, v) of a body point, pixel centres at +0.5."""
    R = R_CAM_WORLD @ Rotation.from_euler(seq, euler).as_matrix()
    p = R @ np.asarray(p_body, float) + np.array([0.0, 0.0, config.range_m])
    f_px = config.focal_length_m / (config.pixel_pitch_um * 1e-6)
    w, h = config.resolution
    return np.array([f_px * p[0] / p[2] + w / 2, f_px * p[1] / p[2] + h / 2])


def _centroid(img: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroid (u, v), pixel (col, row) centred at (col+0.5, row+0.5)."""
    h, w = img.shape
    tot = img.sum()
    v, u = np.mgrid[0:h, 0:w]
    return np.array([((u + 0.5) * img).sum() / tot, ((v + 0.5) * img).sum() / tot])


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    # 30 m x 30 m plate in the body x-y plane, normal +z.
    plate = _write_obj(d / "plate.obj", [(-15, -15, 0), (15, -15, 0), (15, 15, 0), (-15, 15, 0)],
                       [(0, 1, 2, 3)])
    # A sphere marker off-centre, at a general body position.
    mv, mf = _uv_sphere(MARKER_P, 2.5)
    marker = _write_obj(d / "marker.obj", mv, mf)
    sv, sf = _uv_sphere((0, 0, 0), 10.0)
    sphere = _write_obj(d / "sphere.obj", sv, sf)
    return {"plate": plate, "marker": marker, "sphere": sphere, "dir": d}


MARKER_P = (40.0, 12.0, -8.0)  # body-frame position of the marker (m)


# ----------------------------------------------------------------------------- tests


def test_import_is_lazy():
    code = "import sys, rsobench.sim.scene; assert 'bpy' not in sys.modules, 'bpy imported'"
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


def test_photometric_scale_white_plate(models, tmp_path):
    cfg = _config(models["plate"], samples=8)
    r = SceneRenderer(cfg, tmp_path)
    try:
        # Body +z = world +z: the plate faces the camera (turned in its plane, so that no
        # triangle edge runs exactly through a sample position: there, a shadow ray can
        # hit the neighbouring coplanar triangle and one sample in one pixel goes dark).
        img = r.render((0.0, 0.0, 0.3))
        info = r.model_info()
    finally:
        r.close()
    assert img.dtype == np.float32 and img.shape == (24, 32) and img.flags.c_contiguous
    mat = info["materials"][0]
    assert mat["base_color"][:3] == [1.0, 1.0, 1.0] and mat["specular_ior_level"] == 0.0
    centre = img[12 - 4:12 + 4, 16 - 4:16 + 4]  # plate is ~16 px wide, centred
    np.testing.assert_allclose(centre, cfg.exposure, rtol=0.01)
    assert img[:2].max() == 0.0 and img[:, :2].max() == 0.0  # black sky
    # Total flux = exposure * plate area in pixels.
    px_m = cfg.range_m * cfg.pixel_pitch_um * 1e-6 / cfg.focal_length_m
    assert img.sum() == pytest.approx(cfg.exposure * (30.0 / px_m) ** 2, rel=0.01)


@pytest.fixture(scope="module")
def marker_renders(models, tmp_path_factory):
    # 0.58 m pixels: the 5 m marker is ~8.6 px across, 40 m off-centre is ~70 px.
    cfg = _config(models["marker"], resolution=(168, 168), range_m=200e3, samples=4)
    eulers = [
        (0.0, 0.0, 0.0),
        (0.3, -0.5, 1.2),
        (1.1, 0.4, -0.7),
        (2.0, 1.0, 0.5),
        (-2.6, 0.2, 2.9),
    ]
    r = SceneRenderer(cfg, tmp_path_factory.mktemp("marker"))
    try:
        imgs = [r.render(e) for e in eulers]
    finally:
        r.close()
    return cfg, eulers, imgs


def test_label_convention_marker_projection(marker_renders):
    cfg, eulers, imgs = marker_renders
    for e, img in zip(eulers, imgs):
        assert img.max() > 0.1, e
        got = _centroid(img)
        want = _project(cfg, e, MARKER_P)
        # Sub-pixel agreement also pins down the half-pixel convention (cx = W / 2).
        assert np.linalg.norm(got - want) < 0.3, (e, got, want)
    # The label R = R_CAM_WORLD @ from_euler('xyz', e) is not the intrinsic 'XYZ' nor 'zyx':
    e, img = eulers[2], imgs[2]
    got = _centroid(img)
    for seq in ("XYZ", "zyx"):
        assert np.linalg.norm(got - _project(cfg, e, MARKER_P, seq=seq)) > 5.0, seq


def test_euler_zero_image_axes(marker_renders):
    # euler 0: body = world; body +x -> image right, body +y -> image up (row 0 = top).
    cfg, _, imgs = marker_renders
    u, v = _centroid(imgs[0])
    w, h = cfg.resolution
    assert u > w / 2 + 50 and v < h / 2 - 15


def test_sun_direction_lights_the_right_side(models, tmp_path):
    def render(sun):
        cfg = _config(models["sphere"], resolution=(40, 40), range_m=200e3, samples=8,
                      sun_direction_cam=sun)
        with SceneRenderer(cfg, tmp_path) as r:
            return r.render((0.3, 0.2, 0.1))

    right = render((1.0, 0.0, 0.0))  # sun toward +x_cam (image right)
    left, right_half = right[:, :20].sum(), right[:, 20:].sum()
    assert right_half > 0 and left < 0.02 * right_half
    down = render((0.0, 1.0, 0.0))  # +y_cam is image down
    assert down[20:].sum() > 50 * down[:20].sum()
    front = render(SUN_BEHIND_CAMERA)  # full phase
    back = render((0.0, 0.0, 1.0))  # sun behind the object: we see the night side
    assert back.sum() < 0.01 * front.sum()
    # Lambert sphere phase law: flux(90 deg) / flux(0 deg) = 1 / pi.
    assert right.sum() / front.sum() == pytest.approx(1 / math.pi, rel=0.05)


def test_gltf_model_axes(models, tmp_path):
    """glTF: body coordinates are the file's coordinates (its Y-up is not rotated)."""
    mv, mf = _uv_sphere(MARKER_P, 2.5, n_seg=16, n_ring=8)
    tris = []
    for f in mf:
        tris += [(f[0], f[i], f[i + 1]) for i in range(1, len(f) - 1)]
    pos = mv.astype("<f4")
    idx = np.array(tris, dtype="<u4").reshape(-1)
    blob = pos.tobytes() + idx.tobytes()
    gltf = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(blob).decode()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
            {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": idx.nbytes},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
             "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
            {"bufferView": 1, "componentType": 5125, "count": len(idx), "type": "SCALAR"},
        ],
    }
    path = tmp_path / "marker.gltf"
    path.write_text(json.dumps(gltf))
    cfg = _config(path, resolution=(168, 168), range_m=200e3, samples=4)
    e = (0.3, -0.5, 1.2)
    with SceneRenderer(cfg, tmp_path) as r:
        img = r.render(e)
        info = r.model_info()
    np.testing.assert_allclose(info["bbox_min_m"], np.array(MARKER_P) - 2.5, atol=1e-3)
    assert np.linalg.norm(_centroid(img) - _project(cfg, e, MARKER_P)) < 0.3
    # model_scale scales the body coordinates.
    cfg2 = _config(path, resolution=(168, 168), range_m=200e3, samples=4, model_scale=0.5)
    with SceneRenderer(cfg2, tmp_path) as r:
        img2 = r.render(e)
    assert np.linalg.norm(_centroid(img2) - _project(cfg2, e, np.array(MARKER_P) * 0.5)) < 0.3


ISS_CFG = dict(model="iss", resolution=(240, 135), samples=4, seed=3,
               sun_direction_cam=(0.5, -0.4, -0.75))


@pytest.fixture(scope="module")
def iss(tmp_path_factory):
    cfg = _config(**ISS_CFG)
    r = get_renderer(cfg, tmp_path_factory.mktemp("iss"))
    yield r
    r.close()


def test_iss_renders_at_the_right_size(iss):
    info = iss.model_info()
    json.dumps(info)  # JSON-able
    sx, sy, sz = info["bbox_size_m"]
    assert 105 < sy < 112  # integrated truss
    assert 50 < sx < 70  # pressurized module stack
    assert 60 < sz < 80  # solar array wings (2 x ~35 m)
    assert 5_000 < info["triangles"] < 200_000
    names = {m["name"] for m in info["materials"]}
    assert {"iss_solar_cell", "iss_radiator_white", "iss_truss_metal"} <= names
    assert info["render"]["pixel_filter_type"] == "BOX"
    assert info["render"]["use_denoising"] is False
    # Rotate the truss (body y) onto the image x axis: world y -> -x.
    img = iss.render((0.0, 0.0, math.pi / 2))
    assert img.shape == (135, 240) and img.dtype == np.float32
    assert np.isfinite(img).all() and img.min() >= 0.0 and img.max() > 0.05
    cols = np.flatnonzero(img.max(axis=0) > 1e-3)
    span_px = cols[-1] - cols[0] + 1
    px_m = 650e3 * 23.2e-6 / 8.0
    assert span_px == pytest.approx(sy / px_m, abs=2.5)  # ~58 px
    assert 55 <= span_px <= 61
    # Centred on the optical axis (the truss is symmetric about the origin).
    assert (cols[0] + cols[-1] + 1) / 2 == pytest.approx(120, abs=1.5)


def test_iss_determinism_and_cache(iss, tmp_path):
    e = (0.4, -0.3, 1.1)
    a = iss.render(e)
    b = iss.render(e)
    assert np.array_equal(a, b)
    cfg = _config(**ISS_CFG)
    assert get_renderer(cfg, tmp_path) is iss  # an equal (not identical) config
    other = SceneRenderer(_config(**ISS_CFG), tmp_path)  # a second build
    try:
        c = other.render(e)
    finally:
        other.close()
    assert np.array_equal(a, c)
    # The first renderer's scene was replaced; it rebuilds and still agrees.
    assert np.array_equal(iss.render(e), a)
    d = SceneRenderer(_config(**{**ISS_CFG, "seed": 4}), tmp_path)
    try:
        assert not np.array_equal(d.render(e), a)  # the seed matters: there is noise
    finally:
        d.close()


ADAPTIVE = dict(samples=256, adaptive_threshold=0.01, adaptive_min_samples=16)
_RENDER_IN_A_PROCESS = """
import base64, sys
from rsobench.sim.scene import SceneConfig, SceneRenderer
cfg = SceneConfig(**eval(sys.argv[1]))
with SceneRenderer(cfg, sys.argv[2]) as r:
    print(base64.b64encode(r.render((0.4, -0.3, 1.1)).tobytes()).decode())
"""


def test_adaptive_sampling_is_deterministic(iss, tmp_path):
    """Adaptive sampling (a noise threshold, at least 16 and at most 256 samples) gives the
    same bytes twice, on one thread and on two, and in another process; it spends fewer
    samples than fixed sampling at its cap, so its image differs from that one's."""
    e = (0.4, -0.3, 1.1)
    adaptive = _config(**{**ISS_CFG, **ADAPTIVE})
    with SceneRenderer(adaptive, tmp_path) as r:
        a = r.render(e)
        assert np.array_equal(a, r.render(e))
        render = r.model_info()["render"]
    assert render["use_adaptive_sampling"] is True
    assert render["adaptive_threshold"] == pytest.approx(0.01) and render["adaptive_min_samples"] == 16
    with SceneRenderer(_config(**{**ISS_CFG, **ADAPTIVE, "threads": 1}), tmp_path) as one:
        assert np.array_equal(a, one.render(e))
    fields = {f: getattr(adaptive, f) for f in adaptive.__dataclass_fields__}
    out = subprocess.run([sys.executable, "-c", _RENDER_IN_A_PROCESS, repr(fields), str(tmp_path)],
                         check=True, capture_output=True, text=True).stdout.split()[-1]
    assert np.array_equal(np.frombuffer(base64.b64decode(out), dtype=np.float32).reshape(a.shape), a)
    with SceneRenderer(_config(**{**ISS_CFG, "samples": 256}), tmp_path) as fixed:
        f = fixed.render(e)
        assert fixed.model_info()["render"]["use_adaptive_sampling"] is False
        assert "adaptive_threshold" not in fixed.model_info()["render"]
    assert not np.array_equal(a, f)
    assert a.sum() == pytest.approx(f.sum(), rel=0.05)      # the same image, less the noise


def test_adaptive_config_errors():
    with pytest.raises(SpecError) as exc:
        _config("iss", adaptive_threshold=1.5)
    assert exc.value.field == "SceneConfig.adaptive_threshold"
    with pytest.raises(SpecError) as exc:
        _config("iss", samples=8, adaptive_threshold=0.01, adaptive_min_samples=16)
    assert exc.value.field == "SceneConfig.adaptive_min_samples"


def test_get_renderer_replaces_on_new_config(models, tmp_path):
    cfg1 = _config(models["plate"])
    r1 = get_renderer(cfg1, tmp_path)
    assert get_renderer(_config(models["plate"]), tmp_path) is r1
    r2 = get_renderer(_config(models["plate"], samples=5), tmp_path)
    assert r2 is not r1 and r1.closed and not r2.closed
    with pytest.raises(RuntimeError):
        r1.render((0.0, 0.0, 0.0))
    r2.close()


def test_model_errors(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(SpecError) as exc:
        SceneRenderer(_config(missing), tmp_path)
    assert exc.value.field == "object.model" and exc.value.value == str(missing)
    bad = tmp_path / "model.stl"
    bad.write_text("solid x\nendsolid x\n")
    with pytest.raises(SpecError) as exc:
        SceneRenderer(_config(bad), tmp_path)
    assert exc.value.field == "object.model" and ".obj" in exc.value.allowed
    with pytest.raises(SpecError):
        get_renderer(_config(tmp_path / "x.fbx"), tmp_path)


def test_config_validation():
    with pytest.raises(SpecError):
        _config("iss", samples=0)
    with pytest.raises(SpecError):
        _config("iss", resolution=(240,))
    with pytest.raises(SpecError):
        _config("iss", sun_direction_cam=(0, 0, 0))
    cfg = _config("iss", resolution=[240, 135], sun_direction_cam=[0, 0, -2])
    assert cfg.resolution == (240, 135) and cfg.sun_direction_cam == (0.0, 0.0, -1.0)
    assert cfg == _config("iss", resolution=(240, 135))
    K = intrinsics(_config("iss", resolution=(240, 135)))
    assert K[0, 0] == pytest.approx(8.0 / 23.2e-6) and K[0, 2] == 120 and K[1, 2] == 67.5


def test_object_size_follows_the_range_of_each_pass(models, tmp_path):
    """A 40 m sphere, lit from behind the camera, at the ranges of iss-small's pass and of the
    high pass: its disc's diameter scales as 1 / range (to 2%)."""
    from rsobench.dataset.generate import resolve_observation
    from rsobench.dataset.spec import load_spec
    from conftest import DATASETS

    ranges = [resolve_observation(load_spec(DATASETS / f"{name}.toml")).range_m
              for name in ("iss-small", "iss-small-high")]
    verts, faces = _uv_sphere((0, 0, 0), 40.0, n_seg=96, n_ring=48)
    sphere = _write_obj(tmp_path / "big-sphere.obj", verts, faces)
    diameters = []
    for range_m in ranges:
        with SceneRenderer(_config(sphere, range_m=range_m, resolution=(160, 160), samples=16), tmp_path) as renderer:
            img = renderer.render((0.0, 0.0, 0.0))
        diameters.append(2 * math.sqrt((img > 0.05 * img.max()).sum() / math.pi))   # the whole lit disc
    expected_px = [80.0 / (r * 23.2e-6 / 8.0) for r in ranges]
    assert diameters[1] / diameters[0] == pytest.approx(ranges[0] / ranges[1], rel=0.02)
    assert diameters == pytest.approx(expected_px, rel=0.03)


def _projected_area_m2(vertices: np.ndarray, faces, cell_m: float) -> float:
    """Area of the union of the faces projected along the world z axis (an independent
    rasterisation of the mesh: skimage's polygon fill on a fine grid)."""
    from skimage.draw import polygon

    lo = vertices[:, :2].min(axis=0) - 2 * cell_m
    shape = tuple(np.ceil((vertices[:, :2].max(axis=0) - lo) / cell_m).astype(int) + 4)
    covered = np.zeros(shape, dtype=bool)
    for face in faces:
        xy = (vertices[list(face), :2] - lo) / cell_m
        rr, cc = polygon(xy[:, 0], xy[:, 1], shape)
        covered[rr, cc] = True
    return float(covered.sum()) * cell_m**2


def test_rocket_body_silhouette_matches_its_projected_area(tmp_path):
    """The SL-16 seen broadside (euler 0: body x to image right, body z away from the camera)
    with the sun behind the camera: at one sample per pixel (BOX filter) the share of
    pixels that see the body is an unbiased estimate of its projected area (to 1%)."""
    from rsobench.sim.models import SL16_DIAMETER_M, SL16_LENGTH_M, sl16_geometry

    vertices, faces, _, _ = sl16_geometry()
    assert np.ptp(vertices[:, 0]) == pytest.approx(SL16_LENGTH_M)
    assert 2 * np.abs(vertices[:, 1:]).max() == pytest.approx(SL16_DIAMETER_M + 0.9, abs=0.05)   # raceway, boxes
    range_m = 6900.0                                   # 2.0 cm pixels
    config = _config("sl16", range_m=range_m, resolution=(640, 300), samples=1)
    with SceneRenderer(config, tmp_path) as renderer:
        image = renderer.render((0.0, 0.0, 0.0))
        info = renderer.model_info()
    assert info["model_source"].startswith("procedural sl16") and "raceway" in info["body_frame"]
    pixel_m = range_m * config.pixel_pitch_um * 1e-6 / config.focal_length_m
    seen = float((image > 0).sum()) * pixel_m**2
    assert seen == pytest.approx(_projected_area_m2(vertices, faces, 0.005), rel=0.01)
    # Body x runs along image columns: the silhouette is 11 m wide and ~4 m tall.
    cols, rows = np.flatnonzero(image.max(axis=0) > 0), np.flatnonzero(image.max(axis=1) > 0)
    assert (cols[-1] - cols[0] + 1) * pixel_m == pytest.approx(SL16_LENGTH_M, abs=2 * pixel_m)
    assert (rows[-1] - rows[0] + 1) * pixel_m < SL16_DIAMETER_M + 1.0
